"""A world-model-free way to choose among the base policy's samples (issue 18): the consensus
plan, the sample nearest the samples' mean over the steps that will run.

It is the baseline steering has to beat to show that imagination, not mere mode-seeking, picks
the better plan: a Diffusion Policy's samples scatter around what it believes, and the one in
their middle is the policy's own best guess, found without a world model or a value. For squared
distances the sample nearest the mean is also the medoid (the one with the least summed squared
distance to all others), so this is both.
"""

from __future__ import annotations

import numpy as np


def medoid_index(plans: np.ndarray, steps: int) -> int:
    """The index of the sample in `plans` (`[B, H, A]`) whose first `steps` actions lie nearest
    (squared distance, summed over steps and action values) the mean of all samples' first
    `steps`; ties go to the lower index."""
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 3 or plans.shape[0] == 0:
        raise ValueError(f"plans must be [B >= 1, H, A], got shape {plans.shape}")
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    head = plans[:, : min(steps, plans.shape[1])].reshape(plans.shape[0], -1)
    return int(np.argmin(((head - head.mean(0)) ** 2).sum(1)))

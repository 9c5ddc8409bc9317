"""Wrap any policy so lps picks which of its sampled plans to execute."""

from __future__ import annotations

from typing import Callable, Mapping, Optional

import numpy as np

from lps_client.client import Client, SteerResult
from lps_client.convert import Image


class SteeredPolicy:
    """``sample_fn(observation) -> plan [H, A]`` (one per call) or ``-> plans [B, H, A]``
    (``batched=True``), called until ``num_samples`` plans are collected; ``images_fn`` maps the
    observation to ``{camera: HxWx3 uint8 or PNG/JPEG bytes}`` (default: the observation already
    is that mapping). Calling the steered policy returns the chosen plan. The last
    :class:`SteerResult` is kept in ``last``."""

    def __init__(self, sample_fn: Callable, client: Client, num_samples: int = 16, images_fn: Optional[Callable[[object], Mapping[str, Image]]] = None, batched: bool = False) -> None:
        self.sample_fn, self.client = sample_fn, client
        self.images_fn = images_fn if images_fn is not None else (lambda observation: observation)
        self.num_samples, self.batched = num_samples, batched
        self.last: SteerResult | None = None

    def sample(self, observation) -> np.ndarray:
        """The ``[B, H, A]`` candidate plans for one observation."""
        if self.batched:
            plans = np.asarray(self.sample_fn(observation))
            if plans.ndim != 3:
                raise ValueError(f"a batched sample_fn must return [B, H, A], got shape {plans.shape}")
            return plans
        return np.stack([np.asarray(self.sample_fn(observation)) for _ in range(self.num_samples)])

    def __call__(self, observation) -> np.ndarray:
        self.last = self.client.steer(self.images_fn(observation), self.sample(observation))
        return self.last.best_plan

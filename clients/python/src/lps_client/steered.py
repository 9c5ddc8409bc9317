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
    is that mapping). Calling the steered policy returns the chosen plan; with ``fallback=True``
    it returns the base policy's first sample instead when the answer carries ``fallback`` (the
    server's ``--fallback-below``: the model cannot tell the plans apart). The last
    :class:`SteerResult` is kept in ``last``, and ``fell_back`` says whether the last call fell
    back; :meth:`report_outcome` tells a logging server what came of it. For a bundle with proprioception (``ModelInfo.proprio``), ``proprio_fn`` maps the
    observation to its ``[P]`` robot state in the bundle's key order."""

    def __init__(self, sample_fn: Callable, client: Client, num_samples: int = 16, images_fn: Optional[Callable[[object], Mapping[str, Image]]] = None, batched: bool = False, fallback: bool = False,
                 proprio_fn: Optional[Callable[[object], np.ndarray]] = None) -> None:
        self.sample_fn, self.client = sample_fn, client
        self.images_fn = images_fn if images_fn is not None else (lambda observation: observation)
        self.proprio_fn = proprio_fn
        self.num_samples, self.batched, self.fallback = num_samples, batched, fallback
        self.last: SteerResult | None = None
        self.fell_back = False

    def sample(self, observation) -> np.ndarray:
        """The ``[B, H, A]`` candidate plans for one observation."""
        if self.batched:
            plans = np.asarray(self.sample_fn(observation))
            if plans.ndim != 3:
                raise ValueError(f"a batched sample_fn must return [B, H, A], got shape {plans.shape}")
            return plans
        return np.stack([np.asarray(self.sample_fn(observation)) for _ in range(self.num_samples)])

    def __call__(self, observation) -> np.ndarray:
        plans = self.sample(observation)
        proprio = self.proprio_fn(observation) if self.proprio_fn is not None else None
        self.last = self.client.steer(self.images_fn(observation), plans, proprio=proprio)
        self.fell_back = self.fallback and self.last.confidence.fallback
        return np.asarray(plans[0], dtype=np.float32) if self.fell_back else self.last.best_plan

    def report_outcome(self, reward: float) -> None:
        """Reports ``reward`` for the last call's decision to a server with a decision log
        (``lps serve --decision-log``), naming the plan actually returned (the policy's first
        sample when it fell back)."""
        if self.last is None or self.last.decision_id == 0:
            raise ValueError("no logged decision to report: call the policy first, on a server started with --decision-log")
        self.client.report_outcome(self.last.decision_id, reward, executed_index=0 if self.fell_back else None)

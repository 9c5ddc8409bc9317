"""An ensemble of served bundles: several lps servers, each with its own world model and value
function, score the same plans, and the plan with the best mean standardized score is chosen.

Each member's scores are standardized over the request's plans (minus their mean, over their
standard deviation) before they are averaged, so a member whose scores spread wider (another
value scale, an action prior's weight) counts no more than the others. A member whose scores
are all equal contributes nothing to the choice. Independently trained world models make
different errors; averaging them is the usual remedy for a planner that picks the plan its one
model overrates most (PETS, Chua et al. 2018). On Lift it did not steer better than the
default bundle alone (58.9% against 59.0% over 800 paired episodes; BENCHMARKS.md, "an ensemble
of the two Lift bundles").

The members are asked in parallel (one thread each), so the ensemble's latency is its slowest
member's, not their sum.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np

from lps_client.client import Client, Image, ScoreResult


def standardized(scores: np.ndarray) -> np.ndarray:
    """``scores`` minus their mean over their standard deviation; zeros when they are all equal."""
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or scores.size == 0:
        raise ValueError(f"scores must be a non-empty vector, got shape {scores.shape}")
    if not np.all(np.isfinite(scores)):
        raise ValueError("scores must be finite")
    spread = scores.std()
    return np.zeros_like(scores) if spread == 0.0 else (scores - scores.mean()) / spread


def checked_weights(weights: Optional[Sequence[float]], members: int) -> np.ndarray:
    """``weights`` as an array, one per member (all 1 when ``None``), or a ``ValueError``
    saying what is wrong with them."""
    weights = np.ones(members) if weights is None else np.asarray(weights, dtype=np.float64)
    if weights.shape != (members,) or not np.all(np.isfinite(weights)) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError(f"weights must be {members} finite numbers >= 0, not all zero; got {weights.tolist()}")
    return weights


def combine(member_scores: Sequence[np.ndarray], weights: Optional[Sequence[float]] = None) -> np.ndarray:
    """The weighted mean of the members' standardized scores (equal weights unless given)."""
    if not member_scores:
        raise ValueError("an ensemble needs at least one member's scores")
    sizes = {len(s) for s in member_scores}
    if len(sizes) != 1:
        raise ValueError(f"the members scored different numbers of plans: {sorted(sizes)}")
    weights = checked_weights(weights, len(member_scores))
    stacked = np.stack([standardized(s) for s in member_scores])
    return (weights[:, None] * stacked).sum(axis=0) / weights.sum()


@dataclass(frozen=True)
class EnsembleResult:
    """The plan the ensemble chose, its combined scores, and each member's own answer."""

    best_index: int
    best_plan: np.ndarray
    scores: np.ndarray
    members: tuple[ScoreResult, ...]


class Ensemble:
    """Blocking clients of several lps servers, asked together. ``weights``: each member's share
    of the combined score (equal unless given)."""

    def __init__(self, clients: Sequence[Client], weights: Optional[Sequence[float]] = None) -> None:
        if not clients:
            raise ValueError("an ensemble needs at least one client")
        self.clients = list(clients)
        self.weights = checked_weights(weights, len(self.clients))
        self.pool = ThreadPoolExecutor(max_workers=len(self.clients), thread_name_prefix="lps-ensemble")

    def steer(self, images: Mapping[str, Image], plans: np.ndarray, proprio: Optional[Sequence[Optional[np.ndarray]]] = None, timeout: Optional[float] = None) -> EnsembleResult:
        """The best of ``plans`` ``[B, H, A]`` by the members' mean standardized score.
        ``proprio``: one robot state per member (``None`` for a member whose bundle reads none),
        since each bundle names its own keys (``ModelInfo.proprio``)."""
        proprio = [None] * len(self.clients) if proprio is None else list(proprio)
        if len(proprio) != len(self.clients):
            raise ValueError(f"proprio must hold one entry per member ({len(self.clients)}), got {len(proprio)}")
        asked = [self.pool.submit(c.score, images, plans, timeout=timeout, proprio=p) for c, p in zip(self.clients, proprio)]
        members = tuple(f.result() for f in asked)
        scores = combine([m.scores for m in members], self.weights)
        best = int(np.argmax(scores))
        return EnsembleResult(best, np.asarray(plans[best], dtype=np.float32), scores, members)

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        for client in self.clients:
            client.close()

    def __enter__(self) -> "Ensemble":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

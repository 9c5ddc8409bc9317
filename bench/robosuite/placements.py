"""The object placements a few-demo policy was trained on, and how far an episode's object starts
from them.

A state DP trained on a few demos reaches where the object starts near one of its training
placements (`reach.py` measures it); `ranking.py label --placements` uses the same distance to
label only the episodes a ranker can matter on.
"""

from __future__ import annotations

import sys

import h5py
import numpy as np


def training_placements(path: str, count: int) -> np.ndarray:
    """The x, y object placements of the first `count` demos of `path` (demo-number order, the
    demos `dp.py train --demos count` trains on), `[count, 2]`."""
    with h5py.File(path, "r") as f:
        names = sorted(f["data"].keys(), key=lambda name: int(name.split("_")[1]))
        if len(names) < count:
            sys.exit(f"{path} holds {len(names)} demos, fewer than --count {count}")
        poses = []
        for name in names[:count]:
            pose = f["data"][name].attrs.get("object_pose")
            if pose is None:
                sys.exit(f"{path}: {name} has no object_pose attribute (made by an expert.py older than the attribute: record the demos again)")
            poses.append(np.asarray(pose, dtype=np.float64)[:2])
    return np.stack(poses)


def nearest_distance(placements: np.ndarray, start) -> float:
    """The x, y distance from an object start (a pose: x, y first) to the nearest placement."""
    return float(np.min(np.linalg.norm(placements - np.asarray(start[:2], dtype=np.float64), axis=1)))

"""A world-model-free way to choose among the base policy's samples (issue 18): the consensus
plan, the sample nearest the samples' mean over the steps that will run.

It is the baseline steering has to beat to show that imagination, not mere mode-seeking, picks
the better plan: a Diffusion Policy's samples scatter around what it believes, and the one in
their middle is the policy's own best guess, found without a world model or a value. For squared
distances the sample nearest the mean is also the medoid (the one with the least summed squared
distance to all others), so this is both.

As a ranker on true-outcome labels (`ranking.py label` files), each candidate scored by minus its
squared distance to the candidates' mean over its first STEPS actions, written in `ranking.py
rank --scores-out`'s format, so `ranking.py paired` compares it with a bundle:

  python consensus.py scores --labels L1.hdf5 [L2.hdf5 ...] --steps 16 --out scores.json
"""

from __future__ import annotations

import argparse
import json
import pathlib

import h5py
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
    return int(np.argmax(closeness(plans, steps)))


def closeness(plans: np.ndarray, steps: int) -> np.ndarray:
    """Each sample's minus squared distance to the samples' mean over the first `steps` actions
    (`[B]`; the highest is `medoid_index`'s choice)."""
    plans = np.asarray(plans, dtype=np.float64)
    head = plans[:, : min(steps, plans.shape[1])].reshape(plans.shape[0], -1)
    return -((head - head.mean(0)) ** 2).sum(1)


def scores(args) -> None:
    """The consensus scores of every labelled state's candidates, one file for all label files."""
    out = {}
    for path in args.labels:
        with h5py.File(path, "r") as f:
            if "states" not in f:
                raise SystemExit(f"{path}: not a label file (no `states` group)")
            for name, state in f["states"].items():
                out[f"{pathlib.Path(path).name}:{name}"] = closeness(state["plans"][:], args.steps).tolist()
    pathlib.Path(args.out).write_text(json.dumps({"bundle": "consensus", "labels": args.labels, "scores": out}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sc = sub.add_parser("scores", help="score labelled candidates by their closeness to the candidates' mean")
    sc.add_argument("--labels", nargs="+", required=True)
    sc.add_argument("--steps", type=int, default=16, help="actions compared (those that run)")
    sc.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.steps < 1:
        parser.error("--steps must be at least 1")
    scores(args)


if __name__ == "__main__":
    main()

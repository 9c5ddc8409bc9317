"""How a served bundle's plan scores respond to perturbing the demonstrated action chunk.

For every 10th step of the first demos of a robomimic file: the demonstrated 16-step chunk plus
uniform noise of amplitude 0, 1/63, ..., 1 (64 plans, clipped to [-1, 1]) goes to the real
server's Score through the Python client. Prints the mean Spearman correlation between the
perturbation amplitude and the score (negative = the value prefers plans close to the demos,
what steering needs; positive = it prefers perturbed ones), and the spread of scores across the
plans of one state next to the spread of the mean score across states (how much the actions
move the score at all).

  scripts/with-server.sh BUNDLE -- bash -c 'python bench/robosuite/probe.py ${LPS_CLIENT_ADDR#http://} DATA.hdf5'
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import h5py
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))


def ranks(values: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(values)).astype(np.float64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("addr")
    parser.add_argument("data")
    parser.add_argument("--demos", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=16)
    parser.add_argument("--plans", type=int, default=64)
    args = parser.parse_args()

    from lps_client import Client

    client = Client(args.addr, timeout=30.0)
    cameras = client.model_info().cameras
    rng = np.random.default_rng(0)
    amplitudes = np.linspace(0.0, 1.0, args.plans)
    correlations, within, means = [], [], []
    with h5py.File(args.data, "r") as f:
        names = sorted(f["data"], key=lambda n: int(n.split("_")[-1]))[: args.demos]
        for name in names:
            demo = f["data"][name]
            steps = demo["actions"].shape[0]
            for t in range(0, steps - args.horizon, 10):
                images = {c: np.asarray(demo["obs"][c][t]) for c in cameras}
                chunk = np.asarray(demo["actions"][t : t + args.horizon], dtype=np.float32)
                plans = np.stack([np.clip(chunk + a * rng.uniform(-1, 1, chunk.shape), -1, 1) for a in amplitudes]).astype(np.float32)
                scores = np.asarray(client.score(images, plans).scores, dtype=np.float64)
                correlations.append(np.corrcoef(ranks(amplitudes), ranks(scores))[0, 1])
                within.append(scores.std())
                means.append(scores.mean())
    client.close()
    print(
        f"{len(correlations)} states of {len(names)} demos: Spearman(perturbation, score) mean {np.mean(correlations):+.3f} "
        f"(share of states below 0: {np.mean(np.asarray(correlations) < 0):.0%}); score std across plans {np.mean(within):.4f}, "
        f"std of the mean score across states {np.std(means):.4f}"
    )


if __name__ == "__main__":
    main()

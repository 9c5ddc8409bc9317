"""Steering within a compute budget (issue 23): how often successive halving over the horizon
chooses what exact scoring chooses, how much score it gives up, and what it saves, as a curve
over the budget, through a real lps server.

  python bench/budget.py --addr 127.0.0.1:50051 --bundle NAME \\
      [--labels target/steer/Lift/chunk-pos-7100.hdf5] [--demos ../shared/data/robosuite/lift_panda_5.hdf5] \\
      [--plans 64] [--states 60] [--fractions 0.75 0.5 0.35 0.25 0.15] [--out results.jsonl]

Request sets: `--labels` (ranking.py label files: DP-visited states and the DP's own
candidates, what steering sees in deployment) and `--demos` (robomimic demos: the recorded
chunk among `--plans - 1` perturbed copies, as `lps client --observations` builds them). For
every request: one exact Score, then one per fraction (in the same order, so each fraction
meets the same machine state as the exact call beside it). Reported per set and fraction:
agreement of the choice with the exact argmax, regret (exact best score minus the exact score
of the budgeted choice, over the exact scores' spread), the work the server reports, and the
server's model time relative to the exact call's (median of per-request ratios).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import h5py
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
sys.path.insert(0, str(ROOT / "bench" / "robosuite"))


def label_requests(path: str, limit: int):
    """(images, plans, proprio values by key) of the states of a ranking.py label file."""
    from label_file import read_states

    _, states = read_states(path)
    for s in states[:limit]:
        yield s["images"], np.asarray(s["plans"], np.float32), s["proprio"]


def demo_requests(path: str, info, plans: int, limit: int, seed: int = 17):
    """The recorded chunk among `plans - 1` copies with uniform noise of amplitude 5%..100% of
    the bundle's action range (clamped to it), at states spread through the demos."""
    rng = np.random.default_rng(seed)
    shift, scale = np.asarray(info.normalization_shift), np.asarray(info.normalization_scale)
    with h5py.File(path, "r") as f:
        demos = sorted(f["data"], key=lambda n: int(n.rsplit("_", 1)[1]))
        for i in range(limit):
            demo = f["data"][demos[i % len(demos)]]
            actions = np.asarray(demo["actions"], np.float32)
            steps = len(actions)
            t = (i // len(demos) * 7 + i * 3) % steps
            chunk = actions[np.minimum(np.arange(t, t + info.horizon), steps - 1)]
            amplitude = 0.05 + 0.95 * np.arange(plans) / max(plans - 1, 1)
            noise = rng.uniform(-1, 1, size=(plans,) + chunk.shape) * amplitude[:, None, None] * scale
            candidates = np.clip(chunk[None] + noise, shift - scale, shift + scale).astype(np.float32)
            candidates[i % plans] = chunk
            images = {c: np.asarray(demo["obs"][c][t]) for c in info.cameras}
            proprio = {k: np.asarray(demo["obs"][k][t], np.float32) for k, _ in info.proprio if k in demo["obs"]}
            yield images, candidates, proprio


def measure(client, info, requests, fractions):
    keys = [k for k, _ in info.proprio]
    rows = {f: {"agree": [], "regret": [], "work": [], "time_ratio": []} for f in fractions}
    exact_ms = []
    for images, candidates, proprio in requests:
        vector = np.concatenate([proprio[k] for k in keys]) if keys else None
        exact = client.score(images, candidates, proprio=vector)
        scores = np.asarray(exact.scores, np.float64)
        spread = float(scores.max() - scores.min())
        exact_ms.append(exact.timing.model_seconds * 1e3)
        for f in fractions:
            got = client.score(images, candidates, proprio=vector, work_fraction=f)
            rows[f]["agree"].append(got.best_index == exact.best_index)
            rows[f]["regret"].append((scores.max() - scores[got.best_index]) / spread if spread > 0 else 0.0)
            rows[f]["work"].append(got.work.fraction if got.work is not None else 1.0)
            rows[f]["time_ratio"].append(got.timing.model_seconds / max(exact.timing.model_seconds, 1e-9))
    return rows, exact_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--addr", required=True)
    parser.add_argument("--bundle", required=True, help="the bundle's name in the results")
    parser.add_argument("--labels", nargs="*", default=[])
    parser.add_argument("--demos", nargs="*", default=[])
    parser.add_argument("--plans", type=int, default=64, help="plans per demo request")
    parser.add_argument("--states", type=int, default=60, help="requests per set")
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.75, 0.5, 0.35, 0.25, 0.15])
    parser.add_argument("--out")
    args = parser.parse_args()
    from lps_client import Client

    client = Client(args.addr, timeout=120)
    info = client.model_info()
    sets = [(f"DP candidates, {pathlib.Path(p).name}", label_requests(p, args.states)) for p in args.labels]
    sets += [(f"demonstrated + {args.plans - 1} perturbed, {pathlib.Path(p).name}", demo_requests(p, info, args.plans, args.states)) for p in args.demos]
    lines = []
    for name, requests in sets:
        started = time.time()
        rows, exact_ms = measure(client, info, requests, args.fractions)
        for f in args.fractions:
            r = rows[f]
            line = {"kind": "budget", "bundle": args.bundle, "set": name, "requests": len(r["agree"]), "work_fraction": f,
                    "work_done": float(np.mean(r["work"])), "agreement": float(np.mean(r["agree"])),
                    "regret_mean": float(np.mean(r["regret"])), "regret_p95": float(np.quantile(r["regret"], 0.95)),
                    "model_time_ratio_median": float(np.median(r["time_ratio"])), "exact_model_ms_median": float(np.median(exact_ms)),
                    "wall_s": round(time.time() - started, 1)}
            print(json.dumps(line), flush=True)
            lines.append(line)
    if args.out:
        with open(args.out, "a") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")
        md = pathlib.Path(args.out).with_suffix(".md")
        every = [json.loads(l) for l in open(args.out) if l.strip()]
        table = ["| bundle | request set | requests | budget | work done | same choice as exact | regret / spread (mean, p95) | model time / exact (median) |",
                 "|---|---|---|---|---|---|---|---|"]
        for l in every:
            table.append(f"| {l['bundle']} | {l['set']} | {l['requests']} | {l['work_fraction']:.2f} | {l['work_done']:.3f} | {100 * l['agreement']:.1f}% | "
                         f"{100 * l['regret_mean']:.2f}%, {100 * l['regret_p95']:.2f}% | {l['model_time_ratio_median']:.2f} (exact {l['exact_model_ms_median']:.1f} ms) |")
        md.write_text("\n".join(table) + "\n")


if __name__ == "__main__":
    main()

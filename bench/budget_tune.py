"""Which statistic should successive halving keep plans by? Replays the budgeted choice offline
on exact step values fetched from a real server (one Score with step values per request), for
three statistics of a plan's imagined prefix (and, with the first, two-stage schedules: all
plans for the first 2, 4 or 6 steps, then as many as the budget allows to the end):

  prefix:      its weighted value over the steps imagined (what the server shipped first);
  last:        the value of its last imagined state;
  extrapolate: the weighted average with the steps not yet imagined filled in by the last value
               (an estimate of the full-horizon score).

  python bench/budget_tune.py --addr HOST:PORT [--labels FILE] [--demos FILE --plans 400 --skip 60] --states N

Run it on tuning states only (the label seed 7000, demo states past --skip): the choice made
here is then measured on the reported states by bench/budget.py.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pathlib
import subprocess
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from budget import demo_requests, label_requests  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))


LPS = os.environ.get("LPS", str(ROOT / "target" / "release" / "lps"))


@functools.lru_cache(maxsize=None)
def schedule(plans: int, horizon: int, fraction: float):
    """The server's own rule, asked of the binary (`lps schedule`): [(plans, steps)] segments."""
    out = subprocess.run([LPS, "schedule", "--plans", str(plans), "--horizon", str(horizon), f"--work-fraction={fraction}"],
                         check=True, capture_output=True, text=True).stdout
    return [tuple(segment) for segment in json.loads(out)["segments"]]


def statistic(name: str, values: np.ndarray, m: int, w: np.ndarray) -> np.ndarray:
    """[plans] statistic of the first m of each row of `values` [plans, H]."""
    done = (values[:, :m] * w[:m]).sum(1)
    if name == "prefix":
        return done / w[:m].sum()
    if name == "last":
        return values[:, m - 1]
    return (done + values[:, m - 1] * w[m:].sum()) / w.sum()


def two_stage(plans: int, horizon: int, fraction: float, first: int):
    """All plans for `first` steps, then as many as fit the budget for the rest."""
    kept = int((fraction * plans * horizon - plans * first) // (horizon - first))
    return [(plans, first), (max(1, min(plans, kept)), horizon - first)]


SCHEDULES = {"halving": schedule, **{f"two-stage-{k}": (lambda k: lambda b, h, f: two_stage(b, h, f, k))(k) for k in (2, 4, 6)}}


def choose(values: np.ndarray, w: np.ndarray, fraction: float, stat: str, rule: str = "halving") -> int:
    b, h = values.shape
    alive, done = np.arange(b), 0
    plan = SCHEDULES[rule](b, h, fraction)
    for i, (_, steps) in enumerate(plan):
        done += steps
        if i + 1 < len(plan):
            s = statistic(stat, values[alive], done, w)
            order = np.lexsort((alive, -s))
            alive = np.sort(alive[order[: plan[i + 1][0]]])
    full = (values[alive] * w).sum(1)
    return int(alive[np.argmax(full)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--addr", required=True)
    parser.add_argument("--labels", nargs="*", default=[])
    parser.add_argument("--demos", nargs="*", default=[])
    parser.add_argument("--plans", type=int, default=400)
    parser.add_argument("--skip", type=int, default=60, help="demo states skipped (bench/budget.py reports on the first ones)")
    parser.add_argument("--states", type=int, default=60)
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.5, 0.35, 0.25])
    parser.add_argument("--out")
    args = parser.parse_args()
    from lps_client import Client

    client = Client(args.addr, timeout=120)
    info = client.model_info()
    # The plan weights (src/steer/weights.rs): w_k = discount^(H - k), the last step weighs 1.
    w = np.asarray([info.plan_discount ** (info.horizon - k) for k in range(1, info.horizon + 1)])
    sets = [(f"DP candidates, {pathlib.Path(p).name}", list(label_requests(p, args.states))) for p in args.labels]
    for p in args.demos:
        requests = list(demo_requests(p, info, args.plans, args.skip + args.states))[args.skip:]
        sets.append((f"demonstrated + {args.plans - 1} perturbed, {pathlib.Path(p).name}, states {args.skip}+", requests))
    keys = [k for k, _ in info.proprio]
    for name, requests in sets:
        tallies = {}
        for images, candidates, proprio in requests:
            vector = np.concatenate([proprio[k] for k in keys]) if keys else None
            got = client.score(images, candidates, proprio=vector, step_values=True)
            values = np.asarray(got.step_values, np.float64)
            exact = (values * w).sum(1) / w.sum()
            spread = exact.max() - exact.min()
            for f in args.fractions:
                for stat, rule in [(s, "halving") for s in ("prefix", "last", "extrapolate")] + [("prefix", r) for r in SCHEDULES if r != "halving"]:
                    c = choose(values, w, f, stat, rule)
                    t = tallies.setdefault((f, stat, rule), {"agree": [], "regret": []})
                    t["agree"].append(c == int(np.argmax(exact)))
                    t["regret"].append((exact.max() - exact[c]) / spread if spread > 0 else 0.0)
        for (f, stat, rule), t in tallies.items():
            line = {"kind": "budget_tuning", "set": name, "requests": len(t["agree"]), "work_fraction": f, "statistic": stat, "schedule": rule,
                    "agreement": float(np.mean(t["agree"])), "regret_mean": float(np.mean(t["regret"]))}
            print(json.dumps(line), flush=True)
            if args.out:
                with open(args.out, "a") as fh:
                    fh.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()

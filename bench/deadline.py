"""Issue 23: is a compute budget in milliseconds (`compute_budget_ms`) honoured? Through a real
server, at B plans of the shared Panda demos (the recorded chunk among perturbed copies): every
state is first scored exactly (which also keeps the server's cost fit current), then steered
within a budget of a share of the exact call's median model time. Per share: the model time the
call took over its budget (median, p95, how often it ran over by more than 10%), the work done,
the model time the server predicted, and how often the choice equals the exact one.

  python bench/deadline.py --addr HOST:PORT --bundle NAME [--plans 400] [--states 40] [--shares 0.25 0.5 0.75 1.5] --out RESULTS.jsonl
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
sys.path.insert(0, str(ROOT / "bench"))
from budget import demo_requests  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "robosuite" / "lift_panda_5.hdf5"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--addr", required=True)
    parser.add_argument("--bundle", required=True)
    parser.add_argument("--demos", default=str(SHARED))
    parser.add_argument("--plans", type=int, default=400)
    parser.add_argument("--states", type=int, default=40)
    parser.add_argument("--shares", type=float, nargs="+", default=[0.25, 0.5, 0.75, 1.5])
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    from lps_client import Client

    client = Client(args.addr, timeout=120)
    info = client.model_info()
    keys = [k for k, _ in info.proprio]
    requests = list(demo_requests(args.demos, info, args.plans, args.states))

    def vector(proprio):
        return np.concatenate([proprio[k] for k in keys]) if keys else None

    # The exact calls first: their median model time sets the budgets.
    exact = []
    for images, candidates, proprio in requests:
        got = client.score(images, candidates, proprio=vector(proprio))
        exact.append((np.asarray(got.scores), got.timing.model_seconds * 1e3))
    exact_ms = float(np.median([ms for _, ms in exact]))
    rows = []
    for share in args.shares:
        budget = share * exact_ms
        over, work, predicted, agree = [], [], [], []
        for (images, candidates, proprio), (scores, _) in zip(requests, exact):
            # An exact call beside each budgeted one keeps the fit on this size current.
            client.score(images, candidates, proprio=vector(proprio))
            got = client.steer(images, candidates, proprio=vector(proprio), budget_ms=budget)
            over.append(got.timing.model_seconds * 1e3 / budget)
            work.append(got.work.fraction if got.work else 1.0)
            predicted.append(got.work.predicted_ms / budget if got.work and got.work.predicted_ms else float("nan"))
            agree.append(got.best_index == int(np.argmax(scores)))
        row = {"kind": "deadline", "bundle": args.bundle, "plans": args.plans, "states": len(requests),
               "exact_model_ms_p50": round(exact_ms, 2), "budget_share": share, "budget_ms": round(budget, 2),
               "time_over_budget_p50": round(float(np.median(over)), 3), "time_over_budget_p95": round(float(np.quantile(over, 0.95)), 3),
               "over_budget_by_10pct": round(float(np.mean(np.asarray(over) > 1.1)), 3),
               "work_fraction_mean": round(float(np.mean(work)), 3), "exact_answers": int(sum(w == 1.0 for w in work)),
               "predicted_over_budget_p50": round(float(np.nanmedian(predicted)), 3) if not np.all(np.isnan(predicted)) else None,
               "same_choice_as_exact": round(float(np.mean(agree)), 3)}
        rows.append(row)
        print(json.dumps(row), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
    md = pathlib.Path(args.out).with_suffix(".md")
    with open(md, "w") as f:
        f.write(f"Budget in milliseconds, {args.bundle}, B = {args.plans}, {len(requests)} states of {pathlib.Path(args.demos).name}; "
                f"exact model time p50 {exact_ms:.1f} ms.\n\n")
        f.write("| budget (share of exact p50) | budget ms | model time / budget, p50 | p95 | runs over by >10% | work done (mean) | exact answers | predicted / budget, p50 | same choice as exact |\n")
        f.write("|---|---|---|---|---|---|---|---|---|\n")
        for r in rows:
            f.write(f"| {r['budget_share']} | {r['budget_ms']} | {r['time_over_budget_p50']} | {r['time_over_budget_p95']} | "
                    f"{100 * r['over_budget_by_10pct']:.0f}% | {r['work_fraction_mean']} | {r['exact_answers']} of {r['states']} | "
                    f"{r['predicted_over_budget_p50']} | {100 * r['same_choice_as_exact']:.0f}% |\n")
    print(md.read_text())


if __name__ == "__main__":
    main()

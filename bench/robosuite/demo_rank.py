"""Where a served bundle ranks the demonstrated chunk among perturbed copies of it (the main
job's check, `lps client --observations DATA --json`), kept per request so that two bundles can
be compared on the same requests.

  python demo_rank.py record --client-json CLIENT.json --bundle NAME --data DATA --out results.jsonl
  python demo_rank.py paired --a A.json --b B.json --out results.jsonl   # b minus a, same requests
  python demo_rank.py report results.jsonl                               # Markdown tables

Rank shares are 0 for the best plan and 1 for the worst (chance 0.5). `paired` takes the
difference per request (demo loop step), a 95% bootstrap interval of its mean and a two-sided
sign-flip permutation p-value: a negative difference means b ranks the demonstrated chunk better.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

RESAMPLES = 10_000


def client_summary(path: str) -> dict:
    """The last JSON line that `lps client --json` printed (its summary)."""
    lines = [line for line in pathlib.Path(path).read_text().splitlines() if line.startswith("{")]
    if not lines:
        raise SystemExit(f"{path}: no JSON summary line (run lps client with --json)")
    summary = json.loads(lines[-1])
    if not summary.get("replay"):
        raise SystemExit(f"{path}: the summary has no replay (run lps client with --observations)")
    return summary


def per_request(summary: dict) -> dict[int, float]:
    return {int(r["step"]): float(r["rank_share"]) for r in summary["replay"]["per_request"]}


def append(out: str, row: dict) -> None:
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row))


def record(args: argparse.Namespace) -> None:
    summary = client_summary(args.client_json)
    shares = np.array(list(per_request(summary).values()))
    replay = summary["replay"]
    append(args.out, {
        "kind": "demo_rank", "bundle": args.bundle, "data": args.data, "plans": summary.get("plans"),
        "requests": replay["requests"], "mean_rank_share": round(float(shares.mean()), 4),
        "best_quarter_share": round(float((shares < 0.25).mean()), 4), "chosen": replay["chosen"],
        "client_json": args.client_json,
    })


def paired(args: argparse.Namespace) -> None:
    a, b = per_request(client_summary(args.a)), per_request(client_summary(args.b))
    steps = sorted(set(a) & set(b))
    if not steps:
        raise SystemExit(f"{args.a} and {args.b} share no request")
    diff = np.array([b[s] - a[s] for s in steps])
    rng = np.random.default_rng(0)
    boots = diff[rng.integers(0, len(diff), (RESAMPLES, len(diff)))].mean(axis=1)
    flips = rng.choice([-1.0, 1.0], (RESAMPLES, len(diff)))
    null = np.abs((flips * diff).mean(axis=1))
    p = (1 + int((null >= abs(diff.mean()) - 1e-12).sum())) / (RESAMPLES + 1)
    append(args.out, {
        "kind": "demo_rank_paired", "a": args.a, "b": args.b, "requests": len(steps),
        "b_minus_a": round(float(diff.mean()), 4),
        "b_minus_a_ci95": [round(float(np.quantile(boots, 0.025)), 4), round(float(np.quantile(boots, 0.975)), 4)],
        "p_two_sided": round(p, 4),
    })


def report(args: argparse.Namespace) -> None:
    rows = [json.loads(line) for line in pathlib.Path(args.results).read_text().splitlines() if line.strip()]
    ranks = [r for r in rows if r.get("kind") == "demo_rank"]
    pairs = [r for r in rows if r.get("kind") == "demo_rank_paired"]
    if ranks:
        print("| bundle | demos | requests x plans | mean rank of the demonstrated chunk (share of B) | in the best quarter | chosen |")
        print("|---|---|---|---|---|---|")
        for r in ranks:
            print(f"| {r['bundle']} | {pathlib.Path(r['data']).name} | {r['requests']} x {r['plans']} | "
                  f"{100 * r['mean_rank_share']:.1f}% | {100 * r['best_quarter_share']:.0f}% | {r['chosen']} |")
        print()
    if pairs:
        print("| a | b | requests | b minus a (rank share, points) | p (two-sided) |")
        print("|---|---|---|---|---|")
        for r in pairs:
            lo, hi = r["b_minus_a_ci95"]
            print(f"| {pathlib.Path(r['a']).stem} | {pathlib.Path(r['b']).stem} | {r['requests']} | "
                  f"{100 * r['b_minus_a']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] | {r['p_two_sided']:.4f} |")
        print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("record")
    r.add_argument("--client-json", required=True)
    r.add_argument("--bundle", required=True)
    r.add_argument("--data", required=True)
    r.add_argument("--out", required=True)
    p = sub.add_parser("paired")
    p.add_argument("--a", required=True)
    p.add_argument("--b", required=True)
    p.add_argument("--out", required=True)
    t = sub.add_parser("report")
    t.add_argument("results")
    args = parser.parse_args()
    {"record": record, "paired": paired, "report": report}[args.command](args)


if __name__ == "__main__":
    main()

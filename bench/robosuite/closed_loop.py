"""Paired closed-loop report (issue 18, item 6): DP against LPS-DP on the same initial states.

Reads evaluate.py's JSON lines (one per arm and seed) from RESULTS, pairs the arms' episodes by
(seed, episode), refuses pairs whose logged initial object positions differ (the pairing would
be a claim, not a fact), and writes the one-sided exact McNemar p (H1: the steered arm succeeds
more often; fixed before the run) as a JSON line and a markdown table; the JSON line also holds
the two-sided p, which the table shows instead with --two-sided.

  python closed_loop.py report RESULTS [--baseline DP] [--arms A,B] [--two-sided] > results.md
  python closed_loop.py report A.jsonl B.jsonl --baseline DP --arms LPS-DP --out pooled.jsonl > pooled.md

--arms keeps only those steered variants (an ablation table pairs each arm with the ablation).
Several RESULTS pool their episodes (runs on other seeds of the same arms). The same line read
from two files counts once; an episode (seed, index) that two lines of one variant record
differently (two runs of one arm on one seed) is refused, so one cannot silently replace the other.
--out writes the episode lines it paired and the summaries to a new file (needed with several
RESULTS); without it the summaries are appended to RESULTS.
"""

from __future__ import annotations

import argparse
import json
from math import comb
from pathlib import Path


def p_text(p: float) -> str:
    """A p-value for a table: three decimals, or two significant digits below 0.001 (never 0.000)."""
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


def one_sided_mcnemar(won: int, lost: int) -> float:
    """P(Binomial(won + lost, 1/2) >= won): the chance of this many wins or more if the arms tie."""
    n = won + lost
    return sum(comb(n, i) for i in range(won, n + 1)) / 2**n if n else 1.0


def two_sided_mcnemar(won: int, lost: int) -> float:
    """Twice the smaller binomial tail, at most 1: for a difference whose direction is not fixed before the run."""
    return min(1.0, 2 * min(one_sided_mcnemar(won, lost), one_sided_mcnemar(lost, won)))


def pair(rows: list[dict], baseline: str, arms: set[str] | None = None) -> list[dict]:
    """One summary per steered variant: its episodes paired with the baseline's."""
    by_variant: dict[str, dict[tuple[int, int], tuple[int, list[float]]]] = {}
    meta: dict[str, dict] = {}
    for r in rows:
        if "outcomes" not in r:
            continue
        episodes = by_variant.setdefault(r["variant"], {})
        meta.setdefault(r["variant"], r)
        for i, (outcome, pose) in enumerate(zip(r["outcomes"], r["object_poses"])):
            if episodes.get((r["seed"], i), (outcome, pose)) != (outcome, pose):
                raise SystemExit(f"{r['variant']}: episode {i} of seed {r['seed']} is in the results twice, recorded differently")
            episodes[(r["seed"], i)] = (outcome, pose)
    if baseline not in by_variant:
        raise SystemExit(f"no {baseline!r} episodes in the results")
    base = by_variant[baseline]
    summaries = []
    for variant, episodes in by_variant.items():
        if variant == baseline or (arms is not None and variant not in arms):
            continue
        keys = sorted(set(base) & set(episodes))
        moved = [k for k in keys if max(abs(a - b) for a, b in zip(base[k][1], episodes[k][1])) > 1e-4]
        if moved:
            raise SystemExit(f"{variant}: {len(moved)} episodes start from other object positions than {baseline}'s, e.g. {moved[0]}")
        won = sum(1 for k in keys if episodes[k][0] and not base[k][0])
        lost = sum(1 for k in keys if base[k][0] and not episodes[k][0])
        summaries.append({
            "kind": "closed_loop_paired", "baseline": baseline, "variant": variant, "task": meta[variant]["task"],
            "plans": meta[variant]["plans"], "pairs": len(keys), "seeds": sorted({k[0] for k in keys}),
            "baseline_success": sum(base[k][0] for k in keys) / max(len(keys), 1),
            "variant_success": sum(episodes[k][0] for k in keys) / max(len(keys), 1),
            "won": won, "lost": lost, "p_one_sided": one_sided_mcnemar(won, lost), "p_two_sided": two_sided_mcnemar(won, lost),
            "steer_p50_ms": [r["steer_p50_ms"] for r in rows if "outcomes" in r and r["variant"] == variant],
        })
    return summaries


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    report = sub.add_parser("report")
    report.add_argument("results", nargs="+", help="evaluate.py results files (several pool their episodes)")
    report.add_argument("--out", help="write the paired episode lines and the summaries here instead of appending to RESULTS")
    report.add_argument("--baseline", default="DP")
    report.add_argument("--arms", help="comma-separated steered variants to pair (default: all)")
    report.add_argument("--two-sided", action="store_true", help="the table's p is two-sided (a comparison of base-policy settings, no direction fixed)")
    args = parser.parse_args()
    if len(args.results) > 1 and not args.out:
        parser.error("several RESULTS need --out (the pooled file)")
    if args.out and Path(args.out).resolve() in {Path(r).resolve() for r in args.results}:
        parser.error("--out must be a new file, not one of RESULTS")
    # A line found in several files (a pooled file beside its per-seed files) counts once.
    rows = list({line.strip(): json.loads(line) for path in args.results for line in open(path) if line.strip()}.values())
    arms = set(args.arms.split(",")) if args.arms else None
    summaries = pair(rows, args.baseline, arms)
    if arms and len(summaries) != len(arms):
        found = {s["variant"] for s in summaries}
        raise SystemExit(f"no episodes of {sorted(arms - found)} in the results")
    if args.out:
        paired = {args.baseline} | {s["variant"] for s in summaries}
        kept = list({json.dumps(r): r for r in rows if "outcomes" in r and r["variant"] in paired}.values())
        with open(args.out, "w") as f:
            for r in kept + summaries:
                f.write(json.dumps(r) + "\n")
    else:
        with open(args.results[0], "a") as f:
            for s in summaries:
                f.write(json.dumps(s) + "\n")
    sided = "two" if args.two_sided else "one"
    print(f"| task | arm | B | pairs (seeds) | {args.baseline} success | arm success | won / lost | {sided}-sided exact McNemar p | Steer p50 ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in summaries:
        latency = "/".join(f"{v:.1f}" for v in s["steer_p50_ms"] if v is not None)
        print(f"| {s['task']} | {s['variant']} | {s['plans']} | {s['pairs']} ({', '.join(map(str, s['seeds']))}) | "
              f"{100 * s['baseline_success']:.1f}% | {100 * s['variant_success']:.1f}% | {s['won']} / {s['lost']} | {p_text(s[f'p_{sided}_sided'])} | {latency} |")


if __name__ == "__main__":
    main()

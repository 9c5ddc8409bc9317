"""Choose one bundle among candidates by their ranking on tuning labels (issue 18).

Reads `ranking.py rank` lines of a results file and, for each candidate bundle, the mean of its
per-seed AUC (score against success, over mixed states) over the tuning label seeds; the
candidate with the highest mean is chosen (ties: the one named first, so list the baseline
first). Every candidate must have a row on every tuning seed. Prints the chosen bundle's name and
appends one `choice` JSON line to `--out` (once: a rerun that chooses the same adds none), so that what was chosen, and on what, is in the
results beside the rows it was chosen from.

  python choose.py --results tuning.jsonl --bundles base g0.99 g0.997 --seeds 7000 7100 7300 --out tuning.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys


def mean_aucs(rows: list[dict], bundles: list[str], seeds: list[int]) -> dict[str, float]:
    """Each bundle's AUC averaged over `seeds` (one rank row per bundle and seed: the last one
    written, where a seed was ranked twice)."""
    found: dict[tuple[str, int], float] = {}
    for r in rows:
        if r.get("kind") == "ranking" and r["bundle"] in bundles and len(r["label_seeds"]) == 1:
            found[r["bundle"], int(r["label_seeds"][0])] = r["auc"]
    means = {}
    for bundle in bundles:
        missing = [s for s in seeds if (bundle, s) not in found]
        if missing:
            sys.exit(f"{bundle} has no ranking row on label seed(s) {missing}")
        values = [found[bundle, s] for s in seeds]
        if any(v is None for v in values):
            sys.exit(f"{bundle} has no AUC on some of {seeds} (no mixed state)")
        means[bundle] = sum(values) / len(values)
    return means


def choose(means: dict[str, float]) -> str:
    """The bundle with the highest mean AUC; the first named among equals."""
    best = max(means.values())
    return next(b for b, v in means.items() if v == best)


def record(out: str, line: dict) -> None:
    """Appends the choice `line` to `out`, unless the same choice is already there (a rerun over
    the same rows chooses the same again)."""
    text = json.dumps(line)
    try:
        with open(out) as f:
            if any(existing.strip() == text for existing in f):
                return
    except FileNotFoundError:
        pass
    with open(out, "a") as f:
        f.write(text + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", required=True, help="a results file holding the candidates' rank rows")
    parser.add_argument("--bundles", required=True, nargs="+", help="the candidates' names (baseline first)")
    parser.add_argument("--seeds", required=True, nargs="+", type=int, help="the tuning label seeds")
    parser.add_argument("--out")
    args = parser.parse_args()
    with open(args.results) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    means = mean_aucs(rows, args.bundles, args.seeds)
    chosen = choose(means)
    if args.out:
        record(args.out, {"kind": "choice", "by": "mean AUC over tuning seeds", "seeds": args.seeds,
                          "mean_auc": {b: round(v, 4) for b, v in means.items()}, "chosen": chosen})
    print(chosen)


if __name__ == "__main__":
    main()

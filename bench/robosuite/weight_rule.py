"""The decision rule of a weight sweep (action_prior.sh, similarity_weight.sh, shift_weight.sh).

Fixed before those runs (issue 18, eighth pass): among the arms W > 0, the candidate is the one
with the lowest mean rank of the demonstrated chunk on the tuning requests, among those whose
tuning Spearman with the chunk-end reward is at least W = 0's minus 0.03. It is adopted only
if, paired with W = 0 on the same tuning requests, it ranks the demonstrated chunk better with
p < 0.05 and its paired Spearman on the tuning labels is not lower with p < 0.05.

  python weight_rule.py RESULTS   # appends the decision to RESULTS, prints the candidate (or "")
"""

from __future__ import annotations

import argparse
import json
import sys

RULE = (
    "lowest tuning demo rank among W > 0 within 0.03 of W = 0's tuning Spearman; "
    "adopted if paired rank gain p < 0.05 and Spearman not significantly lower"
)
SPEARMAN_MARGIN = 0.03
ALPHA = 0.05


def decide(rows: list[dict], baseline: str = "w0", tuning_labels: str = "chunk-pos-7000.hdf5", exclude: tuple = ()) -> dict:
    """The decision over a sweep's result rows: `demo_rank` and `ranking` rows per arm, and the
    `demo_rank_paired` / `paired` rows of each arm against the sweep's control on the tuning
    data. `baseline` is the arm whose Spearman sets the margin (never a candidate itself);
    `exclude` names further arms that are not candidates (shift_weight.sh's shipped default)."""
    tune_rank = {r["bundle"]: r["mean_rank_share"] for r in rows if r["kind"] == "demo_rank"}
    spear = {r["bundle"]: r["spearman_chunk"] for r in rows if r["kind"] == "ranking"}
    if baseline not in tune_rank or baseline not in spear:
        raise ValueError(f"the results hold no demo_rank and ranking rows of the baseline arm {baseline!r}")
    missing = sorted(a for a in tune_rank if a not in spear)
    if missing:
        raise ValueError(f"arms with a demo rank but no ranking row: {missing}")
    eligible = [a for a in tune_rank if a != baseline and a not in exclude and spear[a] >= spear[baseline] - SPEARMAN_MARGIN]
    best = min(eligible, key=lambda a: tune_rank[a]) if eligible else None
    adopt = False
    if best:
        rank_pair = next(
            (r for r in rows if r["kind"] == "demo_rank_paired" and r["b"].endswith(f"demo-rank-{best}-tune.json")), None
        )
        spear_pair = next(
            (r for r in rows if r["kind"] == "paired" and r["b"] == best and r["labels"][0].endswith(tuning_labels)), None
        )
        if rank_pair is None or spear_pair is None:
            raise ValueError(f"the results hold no paired tuning rows of the candidate {best!r}")
        worse = spear_pair["spearman_chunk_b_minus_a"] < 0 and spear_pair["spearman_chunk_p_two_sided"] < ALPHA
        adopt = rank_pair["b_minus_a"] < 0 and rank_pair["p_two_sided"] < ALPHA and not worse
    return {
        "kind": "decision",
        "rule": RULE,
        "eligible": eligible,
        "candidate": best,
        "adopted": adopt,
        "tuning_mean_rank": tune_rank,
        "tuning_spearman": spear,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", help="the sweep's JSON lines; the decision is appended to it")
    args = parser.parse_args()
    with open(args.results) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    try:
        decision = decide(rows)
    except ValueError as err:
        sys.exit(f"{args.results}: {err}")
    with open(args.results, "a") as f:
        f.write(json.dumps(decision) + "\n")
    print(json.dumps(decision), file=sys.stderr)
    print(decision["candidate"] or "")


if __name__ == "__main__":
    main()

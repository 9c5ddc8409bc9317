#!/usr/bin/env bash
# Issue 18, eighth pass (and issue 23's distance to the data): the shift penalty at inference.
# The default bundle gets a data bank (`lps data-bank`: 1024 states imagined 16 steps under the
# recorded actions from frames of the 50 training demos, panda.hdf5), and the server adds
# W (similarity - 1) / 2 to each plan's score, similarity being the largest cosine of the plan's
# imagined end state with the bank (`lps serve --similarity-weight W`). Does that rank the
# demonstrated chunk above perturbed copies (the main job's check) without ranking the DP's own
# candidates worse (the chunk-end labels)?
#   bash bench/robosuite/similarity_weight.sh [--out DIR] [--results FILE]
# Needs shift_weight.sh's data (DIR/Lift: panda.hdf5, heldout.hdf5, chunk-pos-7000/7100.hdf5).
# Arms: W = 0 (the default as shipped), 1, 4, 16, 64, the same bundle and bank for all.
# Tuning (chooses): the demonstrated chunk's mean rank among 399 perturbed copies on the 10
# held-out demos (heldout.hdf5, 40 requests) and the Spearman with the chunk-end reward on seed
# 7000. Decision rule, fixed before the run: the candidate is the W > 0 with the lowest tuning
# mean rank among those whose tuning Spearman is at least W = 0's minus 0.03; it is adopted
# (bank shipped in the default bundle, `make run` serving with it) only if, paired with W = 0 on
# the same tuning requests, it ranks the demonstrated chunk better with p < 0.05 and its paired
# Spearman on 7000 is not lower with p < 0.05. Reported, not used to choose: the candidate
# against W = 0 on the shared lift_panda_5.hdf5 demos (another expert; 40 requests) and on seed
# 7100. Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/similarity-weight.jsonl}"
source bench/robosuite/common.sh
P8="$out/p8"
source bench/robosuite/weight_sweep.sh
banked_default "$P8" lift-panda-small+bank
weights=(0 1 4 16 64)
: > "$results"
weight_sweep --similarity-weight "$P8" "$bundle" "${weights[@]}"
# Knowing when not to steer (issue 23): the W = 0 rankings carry the chosen plan's data
# similarity per state; fall back to the DP's first sample below a threshold (chosen on 7000,
# read on 7100 at the same threshold).
fallback_table() {
  "$py" - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print("| bundle | label seed | steering gain vs base | steering hurts | Spearman(similarity, gain) | similarity when it hurts / helps | gain with fallback below 0.6 / 0.65 / 0.7 / 0.75 (fallback rate) |")
print("|---|---|---|---|---|---|---|")
for r in rows:
    if r.get("kind") != "ranking" or r.get("bundle") != "w0" or "similarity_fallback_curve" not in r:
        continue
    seed = r["labels"][0].rsplit("-", 1)[-1].removesuffix(".hdf5")
    curve = {round(c["threshold"], 2): c for c in r["similarity_fallback_curve"]}
    cells = " / ".join(f'{curve[t]["gain_vs_base"]:+.4f} ({100 * curve[t]["fallback_rate"]:.0f}%)' for t in (0.6, 0.65, 0.7, 0.75))
    print(f'| w0 | {seed} | {r["steer_gain_vs_base"]:+.4f} | {100 * r["steer_hurts_share"]:.0f}% | {r["similarity_spearman_with_gain"]:+.3f} | '
          f'{r["similarity_when_steering_hurts"]} / {r["similarity_when_steering_helps"]} | {cells} |')
PY
}
{ "$py" "$here/ranking.py" report "$results"; "$py" "$here/demo_rank.py" report "$results"; echo; fallback_table; } > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

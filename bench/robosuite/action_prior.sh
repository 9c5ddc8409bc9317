#!/usr/bin/env bash
# Issue 18, item 7 (the main job's check) and the off-distribution optimism of item 7's demo
# oracle: an action prior at inference. The world model imagines the main job's perturbed
# copies ending about as well as the demonstration (eighth pass: in its latent too), so the
# default bundle gets a data bank (`lps data-bank`: 1024 windows of the 50 training demos,
# panda.hdf5, each with its recorded 16-step action chunk) and the server subtracts W * d from
# each plan's score, d the plan's mean squared difference per normalized action value from the
# nearest recorded chunk (`lps serve --action-prior-weight W`). Does that rank the demonstrated
# chunk above its perturbed copies, pick plans that truly end better among them, and leave the
# ranking of the DP's own candidates (the chunk-end labels) unharmed?
#   bash bench/robosuite/action_prior.sh [--out DIR] [--results FILE]
# Needs shift_weight.sh's data (DIR/Lift: panda.hdf5, heldout.hdf5, chunk-pos-7000/7100.hdf5).
# Arms: W = 0 (the default as shipped), 1, 2, 4, 8, 16, the same bundle and bank for all.
# Tuning (chooses): the demonstrated chunk's mean rank among 399 perturbed copies on the 10
# held-out demos of the training expert (heldout.hdf5, 40 requests) and the Spearman with the
# chunk-end reward on seed 7000. Decision rule, fixed before the run (the eighth pass's rule,
# its 0.03 margin unchanged): the candidate is the W > 0 with the lowest tuning mean rank among
# those whose tuning Spearman is at least W = 0's minus 0.03; it is adopted (the bank and the
# weight recorded in bundles/lift-panda-small, so `make run` serves with it) only if, paired
# with W = 0 on the same tuning requests, it ranks the demonstrated chunk better with p < 0.05
# and its paired Spearman on 7000 is not lower with p < 0.05. Reported, not used to choose: the
# candidate against W = 0 on the shared lift_panda_5.hdf5 demos (40 requests; the main job's
# check) and on seed 7100, and on lift_panda_5 the plans replayed in robosuite
# (demo_oracle.py, the demonstrated chunk and 100 other plans per request): Spearman of the
# served scores with the true chunk-end reward, and the true chunk-end reward of the top pick
# minus the mean. Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/action-prior.jsonl}"
source bench/robosuite/common.sh
P="$out/p11"
source bench/robosuite/weight_sweep.sh
banked_default "$P" lift-panda-small+actions
weights=(0 1 2 4 8 16)
: > "$results"
weight_sweep --action-prior-weight "$P" "$bundle" "${weights[@]}"
if [ -n "$candidate" ]; then
  echo "== reported: lift_panda_5's plans in the simulator ($(date +%T))"
  records=()
  for w in 0 "${candidate#w}"; do
    record="$P/record-w$w.jsonl"
    [ -f "$record" ] || LPS="$lps" bash scripts/with-server.sh "$bundle" --action-prior-weight "$w" -- \
      "$lps" client --observations "$shared" --plans 400 --requests 40 --record "$record.part" > /dev/null
    [ -f "$record" ] || mv "$record.part" "$record"
    records+=("prior-w$w=$record")
  done
  "$py" "$here/demo_oracle.py" run --records "${records[@]}" --data "$shared" --subsample 100 --out "$P/oracle.jsonl" > /dev/null
  cat "$P/oracle.jsonl" >> "$results"
fi
adopted=$("$py" -c 'import json,sys; print(next(r for r in map(json.loads, open(sys.argv[1])) if r["kind"] == "decision")["adopted"])' "$results")
if [ "$adopted" = True ]; then
  echo "== adopted: ${candidate} recorded in bundles/lift-panda-small ($(date +%T))"
  "$lps" data-bank --model bundles/lift-panda-small --data "$L/panda.hdf5" --entries 1024 --horizon 16 --seed 0 \
    --action-prior-weight "${candidate#w}"
fi
{ "$py" "$here/ranking.py" report "$results"; "$py" "$here/demo_rank.py" report "$results"; echo; if [ -f "$P/oracle.jsonl" ]; then "$py" "$here/demo_oracle.py" report "$P/oracle.jsonl"; fi; } > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

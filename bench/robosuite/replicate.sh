#!/usr/bin/env bash
# Issue 18, item 6: the closed loop replicated on fresh environment seeds (8200, 8300: never used
# to tune, choose or report anything before), so the main effect is not a property of the seeds
# it was found on. Arms, each 200 episodes paired on the same initial states:
#   DP             the 3-demo state DP alone;
#   LPS-DP         the same DP steered by bundles/lift-panda-small-ol at B = 64, as in the first
#                  closed loop (closed-loop-2026-12-18: +7.0 points, 25 / 11, p = 0.014);
#   LPS-DP-B128    the same bundle at B = 128 (more candidates per replanning step).
#   bash bench/robosuite/replicate.sh [--out DIR] [--results FILE]
# Needs steering.sh's DP (DIR/Lift/dp3.pt). Stated before the run:
# - Primary test: LPS-DP against DP on the fresh seeds, one-sided exact McNemar (H1: the steered
#   arm succeeds more often), alpha 0.05. Power (power.py's model at the first run's rates, 12.5%
#   won / 5.5% lost): 0.72 at 200 pairs, 0.95 at 400.
# - Secondary: LPS-DP-B128 against DP (same test), and LPS-DP-B128 against LPS-DP (H1: B = 128
#   succeeds more often); and the pooled LPS-DP against DP over all 400 pairs (8000-8300), with
#   the first run's arms, reported beside the fresh-seed test and never in its place.
# - Nothing is chosen from this run: it reports.
# Results: FILE (evaluate.py's lines + the paired summaries) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/closed-loop-replicate.jsonl}"
source bench/robosuite/common.sh
bundle="$root/bundles/lift-panda-small-ol"
# The whole run uses one copy of the binary (the arms start servers over an hour).
pin_binary "$out/replicate"
fresh="8200 8300"
for arm in LPS-DP:64 LPS-DP-B128:128; do
  name="${arm%%:*}" plans="${arm#*:}"
  echo "== closed loop, $name, B = $plans, seeds $fresh ($(date +%T))"
  LPS_BENCH_LANES=2 bash bench/robosuite/closed_loop.sh --out "$out" --bundle "$bundle" --name "$name" --plans "$plans" \
    --seeds "$fresh" --results "$out/closed-loop-replicate-$name.jsonl" > /dev/null
done
: > "$results"
for f in "$out"/closed-loop/{DP,LPS-DP,LPS-DP-B128}-{8200,8300}.json; do tail -n 1 "$f" >> "$results"; done
pooled="${results%.jsonl}-pooled.jsonl"
: > "$pooled"
for f in "$out"/closed-loop/{DP,LPS-DP}-{8000,8100,8200,8300}.json; do tail -n 1 "$f" >> "$pooled"; done
md="${results%.jsonl}.md"
{
  echo "Fresh seeds 8200, 8300, against the base policy:"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP
  echo
  echo "B = 128 against B = 64 (H1: B = 128 succeeds more often):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline LPS-DP --arms LPS-DP-B128
  echo
  echo "Pooled with the first run (seeds 8000-8300), LPS-DP against DP:"
  echo
  "$py" "$here/closed_loop.py" report "$pooled" --baseline DP --arms LPS-DP
} > "$md"
cat "$md"

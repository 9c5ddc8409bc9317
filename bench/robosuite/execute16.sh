#!/usr/bin/env bash
# Issue 18: the base policy and the closed loop with the DP's whole 16-step plan executed (Lift).
# One 8-step chunk decides little of Lift's outcome (label-noise ceiling 0.659); executing all 16
# steps of every plan raised it to 0.971 on 4 mixed states, 0.702 on 27 fresh ones (BENCHMARKS
# 2026-12-24). Arms, EPISODES each, paired on the same initial states (the two seeds, half each;
# the logged cube positions checked):
#   DP-x8    the 3-demo state DP, 8 actions per plan (the closed loop's base policy so far);
#   DP       the same DP running all 16 actions of each plan;
#   LPS-DP   the DP at 16 steered by BUNDLE (default bundles/lift-panda-small-ol, the closed
#            loop's) at B = 64, through a real server.
#   bash bench/robosuite/execute16.sh [--out DIR] [--results FILE] [--episodes N] [--seeds "S1 S2"]
#                                     [--bundle DIR] [--progress-dir DIR]
# --progress-dir: where each arm's per-episode progress file goes (default OUT/closed-loop); the
# same command with bench/robosuite/results there goes on from a committed, unfinished run.
# Needs steering.sh's DP (DIR/Lift/dp3.pt; bench/robosuite/policies/lift-dp3.pt is the one of the
# committed run). Fixed before the run (BENCHMARKS.md, "Lift's 16-step labels on fresh seeds"):
# - DP at 16 against DP-x8: two-sided exact McNemar (a setting of the base policy, no direction
#   fixed); 200 pairs resolve about 10 points.
# - LPS-DP against DP, both at 16: one-sided exact McNemar (H1: steered succeeds more often),
#   alpha 0.05.
# Results: FILE (evaluate.py's lines + the paired summaries) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
episodes=200
seeds="9600 9700"
bundle="$root/bundles/lift-panda-small-ol"
progress_dir=""
source bench/robosuite/args.sh
bench_args out results episodes seeds bundle progress-dir -- "$@"
results="${results:-$out/execute16.jsonl}"
require_files "run bench/robosuite/steering.sh first" "$out/Lift/dp3.pt"
source bench/robosuite/common.sh
read -r -a seed_list <<< "$seeds"
[ "${#seed_list[@]}" -eq 2 ] || { echo "--seeds needs two environment seeds, got '$seeds'" >&2; exit 2; }
half=$(( (episodes + 1) / 2 ))
# The arms start servers over an hour: one copy of the binary for all of them.
pin_binary "$out/execute16"
progress_dir="${progress_dir:-$out/closed-loop}"
mkdir -p "$out/closed-loop" "$progress_dir"
# The 8-step DP arm runs here (closed_loop.sh would run a steered arm at 8 beside it).
dp8() {
  local line="$out/closed-loop/DP-x8-$1.json"
  [ -s "$line" ] && return 0
  "$py" "$here/evaluate.py" --task Lift --policy "$out/Lift/dp3.pt" --episodes "$half" --seed "$1" --execute 8 --horizon 200 \
    --variant DP-x8 --progress "$progress_dir/closed-loop-DP-x8-$1.progress.jsonl" > "$line.part" 2> "$line.log"
  mv "$line.part" "$line"
}
echo "== the DP at 8 executed steps, seeds $seeds ($(date +%T))"
for seed in "${seed_list[@]}"; do spawn dp8 "$seed"; done
join
echo "== the closed loop at 16 executed steps ($(date +%T))"
LPS_BENCH_LANES=2 bash bench/robosuite/closed_loop.sh --out "$out" --bundle "$bundle" --name LPS-DP --seeds "$seeds" \
  --episodes "$episodes" --execute 16 --progress-dir "$progress_dir" --results "$out/closed-loop-x16.jsonl" > /dev/null
: > "$results"
for seed in "${seed_list[@]}"; do
  for f in "$out"/closed-loop/{DP-x8,x16-DP,x16-LPS-DP}-"$seed".json; do tail -n 1 "$f" >> "$results"; done
done
md="${results%.jsonl}.md"
{
  echo "The DP at 16 executed steps (arm DP) against the same DP at 8 (DP-x8), two-sided:"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP-x8 --arms DP --two-sided
  echo
  echo "The closed loop at 16 executed steps, LPS-DP against DP (H1: steered succeeds more often):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP --arms LPS-DP
  echo
  echo "Descriptive, not fixed before the first run: LPS-DP at 16 against the DP at 8 (the base policy of the closed loops so far):"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP-x8 --arms LPS-DP
} > "$md"
cat "$md"

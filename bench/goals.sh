#!/usr/bin/env bash
# Issue 10's latency goals, measured ROUNDS times in alternation (this VM's speed drifts by up
# to 2x within minutes, so one run says little): per round, in-process Score (`lps bench`) and
# end-to-end gRPC Steer from a loopback client (`lps client`, C = 1) for `small` and `paper`,
# B = 400, H = 16, bf16 and f32, 1 and 2 threads, fused rollout. Prints every round's p50s,
# then the minimum and median p50 of each row.
# Usage: bench/goals.sh [rounds, default 5] [iters per point, default 10]
set -euo pipefail
cd "$(dirname "$0")/.."
. bench/stats.sh
rounds=${1:-5}
iters=${2:-10}
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
lps=./target/release/lps
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for preset in small paper; do
  $lps init --preset "$preset" --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$work/$preset" >/dev/null
done
: > "$work/rows"
for round in $(seq 1 "$rounds"); do
  $lps bench --presets small,paper --batches 400 --horizons 16 --threads 1,2 --precisions f32,bf16 --iters "$iters" 2>/dev/null \
    | awk -F'|' '/ fused /{gsub(/ /,"",$2); gsub(/ /,"",$5); gsub(/ /,"",$6); gsub(/ /,"",$9); print "score", $2, $5, "threads=" $6, $9}' >> "$work/rows"
  for preset in small paper; do
    for dtype in f32 bf16; do
      for threads in 1 2; do
        p50=$(bash scripts/with-server.sh "$work/$preset" --dtype "$dtype" --threads "$threads" -- $lps client --plans 400 --requests "$iters" 2>/dev/null | sed -n 's/.*latency p50 \([0-9.]*\).*/\1/p')
        echo "steer $preset $dtype threads=$threads $p50" >> "$work/rows"
      done
    done
  done
  echo "round $round:"; tail -n 16 "$work/rows" | sed 's/^/  /'
done
echo
echo "| call | preset | precision | threads | rounds | min p50 ms | median p50 ms |"
echo "|---|---|---|---|---|---|---|"
sort "$work/rows" | awk '{key=$1" "$2" "$3" "$4; v[key]=v[key]" "$5} END {for (k in v) print k, v[k]}' | sort | while read -r call preset dtype threads values; do
  read -r count median min <<< "$(count_median_min "$values")"
  echo "| $call | $preset | $dtype | ${threads#threads=} | $count | $min | $median |"
done

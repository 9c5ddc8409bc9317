#!/usr/bin/env bash
# Two lps binaries side by side (say, two commits' builds): ROUNDS alternating rounds of the
# in-process Score benchmark for each, then per row the median and minimum p50 of each binary
# and their ratio. This VM's speed drifts by up to 2x within minutes, so only alternating
# rounds compare fairly.
# Usage: bench/ab.sh A_BINARY B_BINARY [rounds, default 6] [lps bench args...]
#   default bench args: --presets small,paper --batches 400 --horizons 16 --threads 1,2
#                       --precisions bf16 --rollouts fused --iters 10
set -euo pipefail
. "$(dirname "$0")/stats.sh"
a=$1
b=$2
rounds=${3:-6}
shift $(( $# < 3 ? $# : 3 ))
args=("$@")
if [ ${#args[@]} -eq 0 ]; then
  args=(--presets small,paper --batches 400 --horizons 16 --threads 1,2 --precisions bf16 --rollouts fused --iters 10)
fi
rows=$(mktemp)
trap 'rm -f "$rows"' EXIT
for round in $(seq 1 "$rounds"); do
  for side in A B; do
    bin=$a; [ "$side" = B ] && bin=$b
    # Table rows: | preset | params | rollout | precision | threads | B | H | p50 | ...
    "$bin" bench "${args[@]}" 2>/dev/null | awk -F'|' -v side="$side" 'NF > 10 && $9 ~ /^ *[0-9.]+ *$/ {for (i = 2; i <= 9; i++) gsub(/ /, "", $i); print side, $2 "/" $4 "/" $5 "/threads=" $6 "/B=" $7 "/H=" $8, $9}' >> "$rows"
  done
  echo "round $round done" >&2
done
echo "| row | A median p50 ms | B median p50 ms | A min | B min | B / A (medians) |"
echo "|---|---|---|---|---|---|"
awk '{v[$2" "$1] = v[$2" "$1] " " $3; keys[$2] = 1} END {for (k in keys) print k, v[k" A"], "|", v[k" B"]}' "$rows" | sort | while read -r key rest; do
  left=${rest%%|*}
  right=${rest#*|}
  read -r _ am amin <<< "$(count_median_min "$left")"
  read -r _ bm bmin <<< "$(count_median_min "$right")"
  echo "| $key | $am | $bm | $amin | $bmin | $(awk -v a="$am" -v b="$bm" 'BEGIN {printf "%.2f", b / a}') |"
done

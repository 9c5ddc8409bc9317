#!/usr/bin/env bash
# Two lps binaries side by side end to end (say, two commits' builds): ROUNDS alternating
# rounds, each starting a server of A then of B on a fresh untrained bundle of each preset and
# timing `lps client --plans 400` against it (C = 1), then per preset both binaries' per-round
# p50s and medians. The in-process counterpart is bench/ab.sh; this VM's speed drifts, so only
# alternating rounds compare fairly.
# Usage: bench/steer_ab.sh A_BINARY B_BINARY [rounds, default 5] [dtype, default bf16]
#        [threads, default 2] [requests per run, default 20]
set -euo pipefail
cd "$(dirname "$0")/.."
. bench/stats.sh
a=$1
b=$2
rounds=${3:-5}
dtype=${4:-bf16}
threads=${5:-2}
requests=${6:-20}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for preset in small paper; do
  "$b" init --preset "$preset" --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$work/$preset" >/dev/null
done
: > "$work/rows"
for round in $(seq 1 "$rounds"); do
  for side in A B; do
    bin=$a
    [ "$side" = B ] && bin=$b
    for preset in paper small; do
      p50=$(LPS="$bin" bash scripts/with-server.sh "$work/$preset" --dtype "$dtype" --threads "$threads" -- "$bin" client --plans 400 --requests "$requests" 2>/dev/null | sed -n 's/.*latency p50 \([0-9.]*\).*/\1/p')
      echo "$side $preset $p50" >> "$work/rows"
    done
  done
  echo "round $round done" >&2
done
echo "| preset | A per-round p50 ms | B per-round p50 ms | A median | B median | B / A |"
echo "|---|---|---|---|---|---|"
for preset in paper small; do
  av=$(awk -v p="$preset" '$1 == "A" && $2 == p {printf "%s ", $3}' "$work/rows")
  bv=$(awk -v p="$preset" '$1 == "B" && $2 == p {printf "%s ", $3}' "$work/rows")
  read -r _ am _ <<< "$(count_median_min "$av")"
  read -r _ bm _ <<< "$(count_median_min "$bv")"
  echo "| $preset ($dtype, $threads threads) | $av| $bv| $am | $bm | $(awk -v x="$am" -v y="$bm" 'BEGIN {printf "%.2f", y / x}') |"
done

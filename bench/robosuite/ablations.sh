#!/usr/bin/env bash
# Issue 18, item 6's ablations at the main effect's size: the value head of
# bundles/lift-panda-small-ol trained again on the same world model (wm-ol) with the same recipe
# but one part of Alg. 1 removed, `--no-robust` (V on the dataset's imagined states only) and
# `--no-shift-penalty` (r' = r), each steering the same 200 paired episodes as closed_loop.sh's
# DP and LPS-DP arms (seeds 8000, 8100; the initial object positions checked by the report).
#   bash bench/robosuite/ablations.sh [--out DIR] [--results FILE]
# Needs imagined.sh's wm-ol and proprio_ro.sh's data (DIR/p9, DIR/p6) and closed_loop.sh's DP
# and LPS-DP arms (DIR/closed-loop; run closed_loop.sh --bundle bundles/lift-panda-small-ol
# --name LPS-DP first). Stated before the run: each ablation against DP and against the full
# LPS-DP, one-sided exact McNemar (H1: the arm named first in the pair succeeds more often),
# alpha 0.05. Power (power.py): 200 pairs resolve about a 10-point difference at 80%; the main
# effect is 7 points, so a full-vs-ablation difference smaller than that is expected to read as
# not significant, and is reported as measured.
# Results: FILE (evaluate.py's lines + the paired summaries) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/closed-loop-ablations.jsonl}"
source bench/robosuite/common.sh
P6="$out/p6" P9="$out/p9"
require_files "run imagined.sh and closed_loop.sh --bundle bundles/lift-panda-small-ol first" "$P9/wm-ol/model.safetensors" "$P6/panda+ro6100.hdf5" "$P6/samples-dp3-panda+ro6100.hdf5" \
  "$out/closed-loop/DP-8000.json" "$out/closed-loop/DP-8100.json" "$out/closed-loop/LPS-DP-8000.json" "$out/closed-loop/LPS-DP-8100.json"
# The whole run uses one copy of the binary (the arms start servers over an hour).
pin_binary "$out/ablations"
echo "== value heads ($(date +%T))"
# v-ol-probs's recipe (imagined.sh), which made bundles/lift-panda-small-ol, plus one flag.
recipe=(--data "$P6/panda+ro6100.hdf5" --samples "$P6/samples-dp3-panda+ro6100.hdf5" --horizon 16 --steps 1000
  --gamma 0.95 --data-returns episode-absorbing --imagine probs --threads 1)
for ablation in norobust:--no-robust noshift:--no-shift-penalty; do
  name="${ablation%%:*}" flag="${ablation#*:}"
  [ -f "$P9/v-ol-$name/model.safetensors" ] || spawn "$LPS_BIN" train-value --model "$P9/wm-ol" --out "$P9/v-ol-$name" "${recipe[@]}" "$flag"
done
join
for name in norobust noshift; do
  echo "== closed loop, LPS-DP-$name ($(date +%T))"
  LPS_BENCH_LANES=2 bash bench/robosuite/closed_loop.sh --out "$out" --bundle "$root/$P9/v-ol-$name" --name "LPS-DP-$name" \
    --results "$out/closed-loop-$name.jsonl" > /dev/null
done
: > "$results"
for f in "$out"/closed-loop/{DP,LPS-DP,LPS-DP-norobust,LPS-DP-noshift}-{8000,8100}.json; do tail -n 1 "$f" >> "$results"; done
md="${results%.jsonl}.md"
{
  echo "Against the base policy:"
  echo
  "$py" "$here/closed_loop.py" report "$results" --baseline DP
  for name in norobust noshift; do
    echo
    echo "The full value head against LPS-DP-$name (H1: the full one succeeds more often):"
    echo
    "$py" "$here/closed_loop.py" report "$results" --baseline "LPS-DP-$name" --arms LPS-DP
  done
} > "$md"
cat "$md"

#!/usr/bin/env bash
# Training throughput on this CPU: `lps pretrain` on the shared robosuite Lift data (IIWA +
# UR5e, two cameras) for a few steps per preset; prints steps/s from losses.jsonl, plus
# `lps flow` frame pairs/s. Batch x sequence per preset is what fits in a few minutes here:
# tiny and small at the Dreamer default 16 x 64, paper at 4 x 16 (stated in the output).
set -euo pipefail
cd "$(dirname "$0")/.."
LPS=./target/release/lps
DATA="${DATA:-../shared/data/robosuite}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
for size in 64; do
  "$LPS" flow "$DATA/lift_iiwa_5.hdf5" "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --image-size "$size" --flow-cache "$work/flow" --threads 1
done
run() {
  local preset=$1 batch=$2 seq=$3 steps=$4 threads=$5
  "$LPS" pretrain --data "$DATA/lift_iiwa_5.hdf5" --data "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --preset "$preset" --image-size 64 \
    --out "$work/$preset-$threads" --steps "$steps" --batch "$batch" --seq-len "$seq" --log-every "$steps" --checkpoint-every 100000 \
    --flow-cache "$work/flow" --threads "$threads" > /dev/null
  python3 - "$preset" "$batch" "$seq" "$threads" "$work/$preset-$threads/losses.jsonl" <<'PY'
import json, sys
preset, batch, seq, threads, log = sys.argv[1:]
last = [json.loads(l) for l in open(log)][-1]
print(f"| {preset} | {batch} x {seq} | {threads} | {last['steps_per_second']:.2f} | {last['steps_per_second'] * int(batch) * int(seq):.0f} |")
PY
}
echo "| preset | batch x seq | threads | steps/s | frames/s |"
echo "|---|---|---|---|---|"
for threads in 1 2; do
  run tiny 16 64 20 "$threads"
  run small 16 64 4 "$threads"
  run paper 4 16 3 "$threads"
done

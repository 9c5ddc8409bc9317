#!/usr/bin/env bash
# Issue 19: does training throughput grow linearly with the batch? `lps pretrain --preset small`
# on the shared IIWA + UR5e Lift data (two 64x64 cameras, sequence 64) at batches 2..16, one
# process per batch, each step timed on its own (`--log-every 1`); the first step (warm-up) is
# left out and the median of the rest kept. Fits seconds per step = fixed + per_sequence *
# batch and prints frames/s per batch and the fixed part's share of a batch-16 step.
# Usage: bench/train_scaling.sh [STEPS=5] [THREADS=2] [PRECISION=bf16] [RESULTS.jsonl]
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-5}
threads=${2:-2}
precision=${3:-bf16}
results=${4:-target/train-scaling.jsonl}
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
LPS=./target/release/lps
DATA="${DATA:-../shared/data/robosuite}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
"$LPS" flow "$DATA/lift_iiwa_5.hdf5" "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --image-size 64 --flow-cache "$work/flow" --threads 1 > /dev/null
: > "$results"
for batch in 2 4 8 16; do
  out="$work/b$batch"
  "$LPS" pretrain --data "$DATA/lift_iiwa_5.hdf5" --data "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --preset small --image-size 64 \
    --out "$out" --steps "$steps" --batch "$batch" --seq-len 64 --log-every 1 --checkpoint-every 100000 \
    --flow-cache "$work/flow" --threads "$threads" --precision "$precision" > /dev/null
  python3 - "$out/losses.jsonl" "$batch" "$threads" "$precision" >> "$results" <<'PY'
import json, statistics, sys
lines = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
seconds = [1 / l["steps_per_second"] for l in lines[1:]]
print(json.dumps({"kind": "train_scaling", "preset": "small", "seq_len": 64, "batch": int(sys.argv[2]), "threads": int(sys.argv[3]),
                  "precision": sys.argv[4], "steps_timed": len(seconds), "seconds_per_step_median": round(statistics.median(seconds), 4)}))
PY
done
python3 - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
b = [r["batch"] for r in rows]; t = [r["seconds_per_step_median"] for r in rows]
n = len(b); mb, mt = sum(b) / n, sum(t) / n
slope = sum((x - mb) * (y - mt) for x, y in zip(b, t)) / sum((x - mb) ** 2 for x in b)
fixed = mt - slope * mb
pred = [fixed + slope * x for x in b]
r2 = 1 - sum((y - p) ** 2 for y, p in zip(t, pred)) / sum((y - mt) ** 2 for y in t)
print(f"small, sequence 64, {rows[0]['threads']} threads, {rows[0]['precision']}: seconds/step = {fixed:.3f} + {slope:.4f} x batch (R^2 {r2:.4f}); "
      f"the fixed part is {fixed / (fixed + 16 * slope):.1%} of a batch-16 step")
print("| batch | s/step (median) | frames/s | frames/s per sequence of the batch |")
print("|---|---|---|---|")
for r in rows:
    fps = r["batch"] * r["seq_len"] / r["seconds_per_step_median"]
    print(f"| {r['batch']} | {r['seconds_per_step_median']:.3f} | {fps:.0f} | {fps / r['batch']:.1f} |")
with open(sys.argv[1], "a") as f:
    f.write(json.dumps({"kind": "train_scaling_fit", "fixed_seconds": round(fixed, 4), "seconds_per_sequence": round(slope, 5), "r2": round(r2, 4),
                        "fixed_share_at_16": round(fixed / (fixed + 16 * slope), 4)}) + "\n")
PY

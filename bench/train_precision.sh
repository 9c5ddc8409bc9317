#!/usr/bin/env bash
# Does bf16 training learn the same model as f32 (issue 19)? `lps pretrain --preset small` on the
# shared Lift data (IIWA + UR5e, two 64x64 cameras) for STEPS steps in f32 and in bf16, same seed
# and data order; prints the loss curves side by side (mean of each tenth of the run) and the
# final open-loop error of each against the copy-last-frame baseline, and writes them as JSON
# lines to OUT/precision.jsonl.
# Usage: bench/train_precision.sh [STEPS=2000] [BATCH=8] [SEQ=32] [THREADS=1] [OUT=target/precision]
# Resumable: rerun the same command and each run continues from its checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-2000}
batch=${2:-8}
seq=${3:-32}
threads=${4:-1}
out=${5:-target/precision}
data=${DATA:-../shared/data/robosuite}
LPS=./target/release/lps
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
mkdir -p "$out"
"$LPS" flow "$data/lift_iiwa_5.hdf5" "$data/lift_ur5e_5.hdf5" "${cams[@]}" --image-size 64 --flow-cache "$out/flow" --threads "$threads" >/dev/null
for precision in f32 bf16; do
  "$LPS" pretrain --data "$data/lift_iiwa_5.hdf5" --data "$data/lift_ur5e_5.hdf5" "${cams[@]}" --preset small --image-size 64 \
    --out "$out/$precision" --steps "$steps" --batch "$batch" --seq-len "$seq" --log-every 20 --checkpoint-every 200 \
    --flow-cache "$out/flow" --threads "$threads" --precision "$precision" --resume > "$out/$precision.txt"
done
python3 - "$out" <<'PY'
import json, pathlib, re, sys
out = pathlib.Path(sys.argv[1])
rows = {}
for precision in ["f32", "bf16"]:
    log = [json.loads(l) for l in open(out / precision / "losses.jsonl")]
    text = (out / f"{precision}.txt").read_text()
    m = re.search(r"open-loop MSE ([0-9.]+) \(copy-last-frame baseline ([0-9.]+)\)", text)
    tenth = max(1, len(log) // 10)
    curve = [sum(r["loss"] for r in log[i:i + tenth]) / len(log[i:i + tenth]) for i in range(0, len(log), tenth)]
    rows[precision] = {"precision": precision, "steps": log[-1]["step"], "curve": curve,
                       "final_loss": curve[-1], "open_loop_mse": float(m.group(1)), "copy_last_mse": float(m.group(2)),
                       "steps_per_second": sum(r["steps_per_second"] for r in log) / len(log)}
with open(out / "precision.jsonl", "w") as f:
    for r in rows.values():
        f.write(json.dumps(r) + "\n")
print("| tenth of the run | f32 loss | bf16 loss | bf16 / f32 |")
print("|---|---|---|---|")
for i, (a, b) in enumerate(zip(rows["f32"]["curve"], rows["bf16"]["curve"])):
    print(f"| {i + 1} | {a:.1f} | {b:.1f} | {b / a:.3f} |")
for r in rows.values():
    print(f"{r['precision']}: final loss {r['final_loss']:.1f}, open-loop MSE {r['open_loop_mse']:.5f} "
          f"(copy-last {r['copy_last_mse']:.5f}), {r['steps_per_second']:.2f} steps/s")
ratio = rows["bf16"]["open_loop_mse"] / rows["f32"]["open_loop_mse"]
print(f"open-loop MSE bf16 / f32 = {ratio:.3f} (goal: within 10%, i.e. 0.9-1.1)")
PY

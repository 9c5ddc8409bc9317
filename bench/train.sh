#!/usr/bin/env bash
# Training throughput on this CPU, lps beside PyTorch in one run (issue 19): `lps pretrain` on the
# shared robosuite Lift data (IIWA + UR5e, two 64x64 cameras) and bench/pytorch/train_step.py
# (the same network and losses in PyTorch, eager, f32 and bf16 autocast), for the `small` preset
# at 16 x 64 and `paper` at 4 x 16 (what fits in a few minutes here), 1 and 2 threads, f32 and
# bf16. Prints one table: steps/s, frames/s, lps / PyTorch bf16, and the fraction of the matmul
# peak each achieves (FLOPs counted on the PyTorch twin; the peak is a 1024^3 product in the same
# precision and threads). Also `lps flow` frame pairs/s. Not in CI: it needs the torch venv.
# Usage: bench/train.sh [STEPS_SMALL=4] [STEPS_PAPER=3]
set -euo pipefail
cd "$(dirname "$0")/.."
steps_small=${1:-4}
steps_paper=${2:-3}
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
LPS=./target/release/lps
DATA="${DATA:-../shared/data/robosuite}"
py="${LPS_BENCH_VENV:-${LPS_DEPS:-$HOME/.cache/lps}/bench-venv}/bin/python"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
"$LPS" flow "$DATA/lift_iiwa_5.hdf5" "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --image-size 64 --flow-cache "$work/flow" --threads 1
rows="$work/rows.jsonl"
lps_run() {
  local preset=$1 batch=$2 seq=$3 steps=$4 threads=$5 precision=$6
  local out="$work/$preset-$threads-$precision"
  "$LPS" pretrain --data "$DATA/lift_iiwa_5.hdf5" --data "$DATA/lift_ur5e_5.hdf5" "${cams[@]}" --preset "$preset" --image-size 64 \
    --out "$out" --steps "$steps" --batch "$batch" --seq-len "$seq" --log-every "$steps" --checkpoint-every 100000 \
    --flow-cache "$work/flow" --threads "$threads" --precision "$precision" > /dev/null
  python3 -c "import json,sys; r=[json.loads(l) for l in open(sys.argv[1])][-1]; print(json.dumps({'impl':'lps','preset':sys.argv[2],'precision':sys.argv[3],'threads':int(sys.argv[4]),'batch':int(sys.argv[5]),'seq_len':int(sys.argv[6]),'steps_per_second':r['steps_per_second']}))" \
    "$out/losses.jsonl" "$preset" "$precision" "$threads" "$batch" "$seq" >> "$rows"
}
for threads in 1 2; do
  for spec in "small 16 64 $steps_small" "paper 4 16 $steps_paper"; do
    set -- $spec
    for precision in f32 bf16; do
      lps_run "$1" "$2" "$3" "$4" "$threads" "$precision"
    done
    "$py" bench/pytorch/train_step.py --preset "$1" --batch "$2" --seq-len "$3" --threads "$threads" --steps "$4" >> "$rows" 2>/dev/null
  done
done
python3 - "$rows" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
def find(impl, preset, precision, threads):
    return next((r for r in rows if r["impl"].startswith(impl) and r["preset"] == preset and r["precision"] == precision and r["threads"] == threads), None)
print("| preset | batch x seq | threads | impl | precision | steps/s | frames/s | / PyTorch bf16 | GFLOP/s | of matmul peak |")
print("|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    twin = find("pytorch", r["preset"], r["precision"], r["threads"])
    ref = find("pytorch", r["preset"], "bf16", r["threads"])
    sps = r["steps_per_second"]
    gflops = twin["gflops_per_step"] * sps if twin else float("nan")
    peak = twin["matmul_peak_gflops"] if twin else float("nan")
    print(f"| {r['preset']} | {r['batch']} x {r['seq_len']} | {r['threads']} | {r['impl']} | {r['precision']} | {sps:.2f} | {sps * r['batch'] * r['seq_len']:.0f} | "
          f"{sps / ref['steps_per_second']:.2f} | {gflops:.0f} | {gflops / peak:.1%} |")
PY

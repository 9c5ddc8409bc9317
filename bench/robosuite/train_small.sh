#!/usr/bin/env bash
# The `small` Lift bundles of issue 18, resumable: a `small` world model trained from scratch
# on the 50 Panda demos of bench/robosuite/steering.sh (run that first, or point DATA at any
# robomimic file), then the robust value function and its ablations on the 3-demo DP's samples.
#   bench/robosuite/train_small.sh [--out DIR] [--wm-steps N] [--device cpu|cuda] [--threads N]
# Every stage resumes from its checkpoint (SIGINT/SIGTERM save one) and skips what is done, so
# the same command continues a run in a later session or on a GPU machine (--device cuda).
# Outputs: DIR/wm (world model), DIR/v-lps (robust value, gamma 0.95: chosen on the tuning
# labels, BENCHMARKS.md), DIR/v-g997 (the paper's gamma 0.997), DIR/v-no-robust, DIR/v-no-shift,
# DIR/v-context8 (start state filtered over 8 frames).
set -euo pipefail
cd "$(dirname "$0")/../.."
out=target/steer
wm_steps=2000
device=cpu
threads=1
source bench/robosuite/args.sh
bench_args out wm-steps device threads -- "$@"
root=$(pwd)
source bench/robosuite/common.sh
data="${DATA:-$out/Lift/panda.hdf5}"
samples="$out/Lift/samples-dp3.hdf5"
[ -f "$data" ] || { echo "no demos at $data: run bench/robosuite/steering.sh --scale cpu first" >&2; exit 1; }
[ -f "$samples" ] || "$py" "$here/dp.py" samples --policy "$out/Lift/dp3.pt" --data "$data" --out "$samples" --per-step 4
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
common=(--device "$device" --threads "$threads")
if ! grep -q '"phase": "finetune"' "$out/wm/config.json" 2>/dev/null; then
  resume=(); [ -f "$out/wm/checkpoint/state.json" ] && resume=(--resume)
  "$lps" finetune --from-scratch --preset small "${cams[@]}" --image-size 64 --action-dim 7 --data "$data" --out "$out/wm" \
    --steps "$wm_steps" --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 250 --log-every 25 "${resume[@]}" "${common[@]}"
fi
value() {
  local name="$1"; shift
  grep -q '"phase": "value"' "$out/$name/config.json" 2>/dev/null && return 0
  local resume=(); [ -f "$out/$name/checkpoint/state.json" ] && resume=(--resume)
  "$lps" train-value --model "$out/wm" --data "$data" --samples "$samples" --out "$out/$name" --steps 1000 --horizon 16 "$@" "${resume[@]}" "${common[@]}"
}
value v-lps --gamma 0.95
value v-g997 --gamma 0.997
value v-no-robust --gamma 0.95 --no-robust
value v-no-shift --gamma 0.95 --no-shift-penalty
value v-context8 --gamma 0.95 --context 8

#!/usr/bin/env bash
# Does a longer-trained world model rank chunks better? (issue 18, third pass; made affordable by
# issue 19's bf16 training.) Continues value_variants.sh's wm-ro (the small WM finetuned 600
# steps on the 50 demos + 80 DP rollouts) for 2400 more steps in bf16 (wm-ro3k: 3000 in all),
# trains the same value head as v-ro-ab95 on it (episode-absorbing returns, gamma 0.95, 1000
# steps, f32), and ranks both side by side through a real server on the chunk-end labels:
# chunk-7000 to decide (tuning), chunk-7100 to report. Pre-declared decision: wm-ro3k replaces
# wm-ro only if its Spearman on chunk-7000 is above v-ro-ab95's and its CI excludes 0.
#   bench/robosuite/longer_wm.sh [--out DIR] [--threads N]
# Resumable: the finetune continues from its checkpoint; finished stages are skipped.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
threads=1
source bench/robosuite/args.sh
bench_args out threads -- "$@"
source bench/robosuite/common.sh
L="$out/Lift"
results="$out/longer-wm.jsonl"
require_files "run value_variants.sh first" "$out/wm-ro/model.safetensors" "$out/v-ro-ab95/model.safetensors" "$L/panda+rollouts.hdf5" "$L/samples-dp3-panda+rollouts.hdf5" "$L/chunk-7000.hdf5" "$L/chunk-7100.hdf5"
[ -f "$out/wm-ro3k/model.safetensors" ] || "$lps" finetune --from "$out/wm-ro" --data "$L/panda+rollouts.hdf5" --out "$out/wm-ro3k" \
  --steps 2400 --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 200 --log-every 25 --threads "$threads" --precision bf16 --resume
[ -f "$out/v-ro3k-ab95/model.safetensors" ] || "$lps" train-value --model "$out/wm-ro3k" --data "$L/panda+rollouts.hdf5" \
  --samples "$L/samples-dp3-panda+rollouts.hdf5" --out "$out/v-ro3k-ab95" --horizon 16 --threads "$threads" \
  --steps 1000 --gamma 0.95 --data-returns episode-absorbing
: > "$results"
for labels in chunk-7000 chunk-7100; do
  for name in v-ro-ab95 v-ro3k-ab95; do
    LPS="$lps" bash scripts/with-server.sh "$out/$name" -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/ranking.py" --labels "$L/$labels.hdf5" --bundle "$name" --history -1 --out "$results"
  done
done
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

#!/usr/bin/env bash
# Does a value function that sees the base policy's failures rank better? (issue 18, second pass)
#   bench/robosuite/value_variants.sh [--out DIR] [--results FILE]
# Needs the outputs of `steering.sh --scale cpu` and `train_small.sh` in DIR (target/steer).
# 1. the 3-demo DP's own episodes, failures kept (rollouts.py, seeds 6000 and 6100: apart from
#    the headroom 5000+, label 7000-7200 and noise 7300+ seeds), once with task-success rewards
#    and once with robosuite's dense shaped reward; merged with the 50 demos (merge.py) and the
#    DP's samples at every step (dp.py samples);
# 2. the small world model finetuned 600 more steps on demos + rollouts (wm-ro);
# 3. value variants on the demo-only world model (wm-*) and on wm-ro (ro-*): TD lambda-returns
#    (Alg. 1) or the recorded episodes' returns-to-go (--data-returns episode, or
#    episode-absorbing: the last state held forever), gamma 0.95/0.99,
#    with and without the robust term, and on shaped rewards (sh-*);
# 4. each ranked through a real server on the tuning labels (seed 7000), the best on tuning also
#    on the reported seeds (7100, 7200); the same on steering.sh's chunk-end labels (chunk-7000
#    tuning, chunk-7100 reported; chosen on Spearman with the chunk-end shaped reward), with
#    the shipped default bundle beside it; label noise from steering.sh's noise labels.
# Every stage skips what exists, so a rerun only re-ranks. Results: FILE (+ .md via report).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
results=""
source bench/robosuite/args.sh
bench_args out results -- "$@"
results="${results:-$out/value-variants.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
require_files "run steering.sh --scale cpu and train_small.sh first" "$L/panda.hdf5" "$L/dp3.pt" "$L/labels-7000.hdf5" "$out/wm/model.safetensors"
for s in 6000 6100; do
  [ -f "$L/rollouts-dp3-$s.hdf5" ] || spawn "$py" "$here/rollouts.py" --policy "$L/dp3.pt" --episodes 40 --seed "$s" --out "$L/rollouts-dp3-$s.hdf5"
done
join
for s in 6000 6100; do
  [ -f "$L/rollouts-dp3-$s-shaped.hdf5" ] || spawn "$py" "$here/rollouts.py" --policy "$L/dp3.pt" --episodes 40 --seed "$s" --reward shaped --out "$L/rollouts-dp3-$s-shaped.hdf5"
done
[ -f "$L/panda-shaped.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot Panda --episodes 50 --seed 13 --horizon 200 --reward shaped --out "$L/panda-shaped.hdf5"
join
[ -f "$L/panda+rollouts.hdf5" ] || "$py" "$here/merge.py" --out "$L/panda+rollouts.hdf5" "$L/panda.hdf5" "$L/rollouts-dp3-6000.hdf5" "$L/rollouts-dp3-6100.hdf5"
[ -f "$L/panda+rollouts-shaped.hdf5" ] || "$py" "$here/merge.py" --out "$L/panda+rollouts-shaped.hdf5" "$L/panda-shaped.hdf5" "$L/rollouts-dp3-6000-shaped.hdf5" "$L/rollouts-dp3-6100-shaped.hdf5"
# The same episodes either way (seeded expert and DP), so one samples file serves both.
samples="$L/samples-dp3-panda+rollouts.hdf5"
[ -f "$samples" ] || "$py" "$here/dp.py" samples --policy "$L/dp3.pt" --data "$L/panda+rollouts.hdf5" --out "$samples" --per-step 4
[ -f "$out/wm-ro/model.safetensors" ] || "$lps" finetune --from "$out/wm" --data "$L/panda+rollouts.hdf5" --out "$out/wm-ro" --steps 600 --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 200 --log-every 25 --threads 1
value() {
  local name="$1" wm="$2" data="$3"; shift 3
  [ -f "$out/$name/model.safetensors" ] || "$lps" train-value --model "$wm" --data "$data" --samples "$samples" --out "$out/$name" --horizon 16 --threads 1 "$@"
}
# rank NAME LABELS [DIR]: the bundle DIR (default $out/NAME) scores LABELS through a real server.
rank() {
  local name="$1" labels="$2" dir="${3:-$out/$1}"
  LPS="$lps" bash scripts/with-server.sh "$dir" -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
    "$py" "$here/ranking.py" --labels "$L/$labels.hdf5" --bundle "$name" --history -1 --out "$results"
}
: > "$results"
names=()
for wm in wm ro; do
  model="$out/wm"; [ "$wm" = ro ] && model="$out/wm-ro"
  data="$L/panda+rollouts.hdf5"
  value "v-$wm-td95" "$model" "$data" --steps 1000 --gamma 0.95
  value "v-$wm-ep95" "$model" "$data" --steps 1000 --gamma 0.95 --data-returns episode
  value "v-$wm-ep99" "$model" "$data" --steps 1000 --gamma 0.99 --data-returns episode
  value "v-$wm-ep99-nr" "$model" "$data" --steps 1000 --gamma 0.99 --data-returns episode --no-robust
  value "v-$wm-ep99-3k" "$model" "$data" --steps 3000 --gamma 0.99 --data-returns episode
  names+=("v-$wm-td95" "v-$wm-ep95" "v-$wm-ep99" "v-$wm-ep99-nr" "v-$wm-ep99-3k")
done
shaped="$L/panda+rollouts-shaped.hdf5"
value v-sh-td95 "$out/wm" "$shaped" --steps 1000 --gamma 0.95
value v-sh-ep95 "$out/wm" "$shaped" --steps 1000 --gamma 0.95 --data-returns episode
value v-sh-td80 "$out/wm" "$shaped" --steps 1000 --gamma 0.8
value v-sh-td95-nr "$out/wm" "$shaped" --steps 1000 --gamma 0.95 --no-robust
names+=(v-sh-td95 v-sh-ep95 v-sh-td80 v-sh-td95-nr)
# Each episode's last state absorbing (a recorded success keeps its worth to its last step).
value v-ro-ab95 "$out/wm-ro" "$L/panda+rollouts.hdf5" --steps 1000 --gamma 0.95 --data-returns episode-absorbing
value v-ro-ab99 "$out/wm-ro" "$L/panda+rollouts.hdf5" --steps 1000 --gamma 0.99 --data-returns episode-absorbing
value v-sh-ab95 "$out/wm" "$shaped" --steps 1000 --gamma 0.95 --data-returns episode-absorbing
names+=(v-ro-ab95 v-ro-ab99 v-sh-ab95)
for name in "${names[@]}"; do rank "$name" labels-7000; done
# The best AUC on the tuning seed, reported on the other seeds.
pick() {
  "$py" -c "import json,sys; r=[json.loads(l) for l in open(sys.argv[1]) if '\"ranking\"' in l and sys.argv[2] in l]; print(max(r, key=lambda x: x[sys.argv[3]] or -1)['bundle'])" "$results" "$1" "$2"
}
best=$(pick labels-7000 auc)
rank "$best" labels-7100
rank "$best" labels-7200
# The same on the chunk-end labels (steering.sh's chunk-7000 tuning, chunk-7100 reported), with
# the shipped default bundle beside the variant chosen on Spearman with the chunk-end reward.
if [ -f "$L/chunk-7000.hdf5" ] && [ -f "$L/chunk-7100.hdf5" ]; then
  for name in "${names[@]}"; do rank "$name" chunk-7000; done
  best=$(pick chunk-7000 spearman_chunk)
  rank "$best" chunk-7100
  for labels in chunk-7000 chunk-7100; do rank lift-panda-small "$labels" "$root/bundles/lift-panda-small"; done
fi
noise=("$L"/noise-73*.hdf5 "$L"/noise-74*.hdf5)
[ -e "${noise[0]}" ] && "$py" "$here/ranking.py" noise --labels "${noise[@]}" --out "$results"
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

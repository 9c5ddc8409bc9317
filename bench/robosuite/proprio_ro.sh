#!/usr/bin/env bash
# Issue 18, sixth pass: the fifth pass's proprioceptive world model with the default bundle's
# failure-aware value recipe, imagined with the class probabilities. Does it rank one state's
# DP candidates better than the default bundle?
#   bash bench/robosuite/proprio_ro.sh [--out DIR] [--steps N] [--results FILE]
# Needs the data of resolution.sh (DIR/Lift: panda.hdf5,
# dp3.pt, chunk-pos-7000/7100.hdf5, samples-dp3.hdf5). Resumable: every stage skips what exists
# and a killed world-model run continues from its checkpoint.
# 1. the 3-demo DP's own episodes, failures kept (rollouts.py seed 6100, 40 episodes; apart from
#    the label seeds 7000/7100), merged after the 50 demos (merge.py), and the DP's samples at
#    their states merged after the demos' (the value's perturbed plans);
# 2. a `small` world model from scratch on demos + rollouts, with proprio.sh's chosen recipe
#    (eef position + quaternion + gripper, weight 100; batch 16 x 32, lr 3e-4, one thread), N
#    steps (default 1200): wm-p100-ro. From scratch, not finetuned from wm-p100: the DP turns the
#    gripper (quaternion spread 0.15-0.18 in its rollouts against 0.002-0.02 in the scripted
#    demos), so wm-p100's demo statistics put rollout states 100 spreads away and its
#    proprioception loss rose from 0.17 to ~7000 in a first try;
# 3. two robust value heads on it with the default bundle's recipe (episode-absorbing
#    returns-to-go, gamma 0.95, 1000 updates, shift penalty on): one imagining with the mode
#    (v-ro-mode, served as is), one with the class probabilities (v-ro-probs, trained and served
#    with --imagine probs);
# 4. resolution.py on wm-p100-ro (within-state end-effector R^2, mode and probs; fit 7000, eval
#    7100) and both heads ranked through a real server on 7000 (tuning) and 7100 (reported),
#    each paired with the default bundle (served as shipped) on both seeds.
# Decision rule, fixed before the run: the head with the higher Spearman on the tuning seed 7000
# is the candidate; it replaces the default bundle only if its paired Spearman gain over the
# default on 7000 has p < 0.05 (the figures on 7100 are reported, not used to choose).
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
steps=1200
results=""
source bench/robosuite/args.sh
bench_args out steps results -- "$@"
results="${results:-$out/proprio-ro.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
P="$out/p5"
P6="$out/p6"
require_files "run bench/robosuite/resolution.sh and proprio.sh first" "$L/panda.hdf5" "$L/dp3.pt" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5" 
mkdir -p "$P6"
proprio=(--proprio robot0_eef_pos:3 --proprio robot0_eef_quat:4 --proprio robot0_gripper_qpos:2)
echo "== data: demos + the DP's rollouts ($(date +%T))"
rollouts="$L/rollouts-dp3-6100.hdf5"
[ -f "$rollouts" ] || "$py" "$here/rollouts.py" --policy "$L/dp3.pt" --episodes 40 --seed 6100 --out "$rollouts"
data="$P6/panda+ro6100.hdf5"
[ -f "$data" ] || "$py" "$here/merge.py" --out "$data" "$L/panda.hdf5" "$rollouts"
[ -f "$L/samples-dp3.hdf5" ] || "$py" "$here/dp.py" samples --policy "$L/dp3.pt" --data "$L/panda.hdf5" --out "$L/samples-dp3.hdf5" --per-step 4
ro_samples="$P6/samples-dp3-ro6100.hdf5"
samples="$P6/samples-dp3-panda+ro6100.hdf5"
echo "== world model and the rollouts' samples, side by side ($(date +%T))"
wm="$P6/wm-p100-ro"
if [ ! -f "$wm/model.safetensors" ]; then
  resume=(); [ -f "$wm/checkpoint/state.json" ] && resume=(--resume)
  spawn "$lps" finetune --from-scratch --preset small --camera agentview_image --camera robot0_eye_in_hand_image \
    --image-size 64 --action-dim 7 "${proprio[@]}" --proprio-weight 100 --data "$data" --out "$wm" \
    --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 100 --log-every 25 --threads 1 "${resume[@]}"
fi
[ -f "$ro_samples" ] || spawn "$py" "$here/dp.py" samples --policy "$L/dp3.pt" --data "$rollouts" --out "$ro_samples" --per-step 4
join
[ -f "$samples" ] || "$py" "$here/merge.py" --samples --out "$samples" "$L/samples-dp3.hdf5" "$ro_samples"
echo "== value heads ($(date +%T))"
recipe=(--data "$data" --samples "$samples" --horizon 16 --steps 1000 --gamma 0.95 --data-returns episode-absorbing)
[ -f "$P6/v-ro-mode/model.safetensors" ] || spawn "$lps" train-value --model "$wm" --out "$P6/v-ro-mode" --threads 1 "${recipe[@]}"
[ -f "$P6/v-ro-probs/model.safetensors" ] || spawn "$lps" train-value --model "$wm" --out "$P6/v-ro-probs" --threads 1 --imagine probs "${recipe[@]}"
join
: > "$results"
echo "== the gate: within-state resolution ($(date +%T))"
for stoch in mode probs; do
  "$py" "$here/resolution.py" --bundle "$wm" --name wm-p100-ro --stoch "$stoch" --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
done
echo "== ranking ($(date +%T))"
# NAME=BUNDLE[=SERVE FLAG]
for entry in "v-ro-mode=$P6/v-ro-mode" "v-ro-probs=$P6/v-ro-probs=--imagine probs" "lift-panda-small=$root/bundles/lift-panda-small"; do
  name="${entry%%=*}"; rest="${entry#*=}"; bundle="${rest%%=*}"; flags=""
  [ "$rest" != "$bundle" ] && flags="${rest#*=}"
  for seed in 7000 7100; do
    scores="$P6/scores-$name-$seed.json"
    # shellcheck disable=SC2086 # the flags are words
    LPS="$lps" bash scripts/with-server.sh "$bundle" $flags -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/ranking.py" --labels "$L/chunk-pos-$seed.hdf5" --bundle "$name" --history 0 --out "$results" \
      --scores-out "$scores"
  done
done
for seed in 7000 7100; do
  for b in v-ro-mode v-ro-probs; do
    "$py" "$here/ranking.py" paired --a "$P6/scores-lift-panda-small-$seed.json" --b "$P6/scores-$b-$seed.json" --out "$results"
  done
done
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

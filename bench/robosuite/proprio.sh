#!/usr/bin/env bash
# Issue 18, fifth pass: does a world model that reads and reconstructs the robot's
# proprioception tell one state's candidates apart, and does it rank them?
#   bash bench/robosuite/proprio.sh [--out DIR] [--steps N] [--results FILE]
# Needs resolution.sh's data in DIR/Lift (panda.hdf5, dp3.pt, chunk-pos-7000/7100.hdf5 labelled
# by a ranking.py that stores the robot state). Resumable: every stage skips what exists and a
# killed world-model run continues from its checkpoint.
# 1. two `small` world models from scratch on the 50 Panda demos, as the default bundle's first
#    phase (batch 16 x 32, lr 3e-4, seed 0) but reading eef position + quaternion + gripper
#    (9 values) and reconstructing them with weight 1 (DreamerV3's unit weight) and 100; run side
#    by side, one thread each;
# 2. resolution.py on each (the world-model gate: imagined state after the 8 executed steps ->
#    where the end effector ends, within a state), twice: fitted on 7100 and evaluated on the
#    tuning seed 7000 (the choice between the weights is made on this), and fitted on 7000 and
#    evaluated on 7100 (reported); then, as an experiment, the same probes with imagination
#    reading the stochastic state's class probabilities instead of its mode (resolution.py
#    --stoch probs), on the chosen model and on the default bundle;
# 3. on the chosen world model, the robust value head with the default bundle's value recipe
#    (episode-absorbing returns-to-go on demos + the 3-demo DP's 80 rollouts when
#    panda+rollouts.hdf5 is there, gamma 0.95, 1000 updates, shift penalty on), else Alg. 1's TD
#    targets on the demos;
# 4. that bundle ranked through a real server on 7000 and 7100, and so is the default bundle,
#    served as it is (mode) and with soft imagination (lps serve --imagine probs); both paired
#    with the default on 7100 (sign-flip test over states).
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
steps=1000
results=""
source bench/robosuite/args.sh
bench_args out steps results -- "$@"
results="${results:-$out/proprio.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
P="$out/p5"
require_files "run bench/robosuite/resolution.sh first" "$L/panda.hdf5" "$L/dp3.pt" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5"
mkdir -p "$P"
proprio=(--proprio robot0_eef_pos:3 --proprio robot0_eef_quat:4 --proprio robot0_gripper_qpos:2)
echo "== world models with proprioception ($(date +%T))"
for w in 1 100; do
  dir="$P/wm-p$w"
  [ -f "$dir/model.safetensors" ] && continue
  resume=(); [ -f "$dir/checkpoint/state.json" ] && resume=(--resume)
  spawn "$lps" finetune --from-scratch --preset small --camera agentview_image --camera robot0_eye_in_hand_image \
    --image-size 64 --action-dim 7 "${proprio[@]}" --proprio-weight "$w" --data "$L/panda.hdf5" --out "$dir" \
    --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 200 --log-every 25 --threads 1 "${resume[@]}"
done
join
: > "$results"
echo "== the gate: within-state resolution ($(date +%T))"
tuning="$P/choice.jsonl"
: > "$tuning"
for w in 1 100; do
  "$py" "$here/resolution.py" --bundle "$P/wm-p$w" --name "wm-p$w" --fit "$L/chunk-pos-7100.hdf5" --eval "$L/chunk-pos-7000.hdf5" --out "$tuning"
  "$py" "$here/resolution.py" --bundle "$P/wm-p$w" --name "wm-p$w" --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
done
chosen=$("$py" -c '
import json, sys
lines = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
best = max((l for l in lines if l.get("stoch", "mode") == "mode"), key=lambda l: l["targets"]["eef"]["within"]["r2"])
print(best["bundle"])' "$tuning")
echo "chosen on the tuning seed 7000 (within-state end-effector R^2): $chosen"
for entry in "$chosen=$P/$chosen" "lift-panda-small=$root/bundles/lift-panda-small"; do
  "$py" "$here/resolution.py" --bundle "${entry#*=}" --name "${entry%%=*}" --stoch probs --fit "$L/chunk-pos-7100.hdf5" --eval "$L/chunk-pos-7000.hdf5" --out "$tuning"
  "$py" "$here/resolution.py" --bundle "${entry#*=}" --name "${entry%%=*}" --stoch probs --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
done
"$py" "$here/ranking.py" report "$tuning" > "${tuning%.jsonl}.md"
echo "== value head on $chosen ($(date +%T))"
value="$P/v-$chosen"
if [ ! -f "$value/model.safetensors" ]; then
  if [ -f "$L/panda+rollouts.hdf5" ] && [ -f "$L/samples-dp3-panda+rollouts.hdf5" ]; then
    "$lps" train-value --model "$P/$chosen" --data "$L/panda+rollouts.hdf5" --samples "$L/samples-dp3-panda+rollouts.hdf5" \
      --out "$value" --horizon 16 --threads 2 --steps 1000 --gamma 0.95 --data-returns episode-absorbing
  else
    [ -f "$L/samples-dp3.hdf5" ] || "$py" "$here/dp.py" samples --policy "$L/dp3.pt" --data "$L/panda.hdf5" --out "$L/samples-dp3.hdf5" --per-step 4
    "$lps" train-value --model "$P/$chosen" --data "$L/panda.hdf5" --samples "$L/samples-dp3.hdf5" \
      --out "$value" --horizon 16 --threads 2 --steps 1000 --gamma 0.95
  fi
fi
# The same value head trained with soft imagination (lps train-value --imagine probs), served
# the same way: does a head that learned on the probabilities read them better?
soft="$value-probs"
if [ ! -f "$soft/model.safetensors" ]; then
  [ -f "$L/samples-dp3.hdf5" ] || "$py" "$here/dp.py" samples --policy "$L/dp3.pt" --data "$L/panda.hdf5" --out "$L/samples-dp3.hdf5" --per-step 4
  "$lps" train-value --model "$P/$chosen" --data "$L/panda.hdf5" --samples "$L/samples-dp3.hdf5" \
    --out "$soft" --horizon 16 --threads 1 --steps 1000 --gamma 0.95 --imagine probs
fi
echo "== ranking ($(date +%T))"
# NAME=BUNDLE[=SERVE FLAG]: the default bundle also served with soft imagination (--imagine probs).
for entry in "v-$chosen=$value" "v-$chosen-probs=$soft=--imagine probs" "lift-panda-small=$root/bundles/lift-panda-small" "lift-panda-small-probs=$root/bundles/lift-panda-small=--imagine probs"; do
  name="${entry%%=*}"; rest="${entry#*=}"; bundle="${rest%%=*}"; flags=""
  [ "$rest" != "$bundle" ] && flags="${rest#*=}"
  for seed in 7000 7100; do
    # shellcheck disable=SC2086 # the flags are words
    LPS="$lps" bash scripts/with-server.sh "$bundle" $flags -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/ranking.py" --labels "$L/chunk-pos-$seed.hdf5" --bundle "$name" --history 0 --out "$results" \
      --scores-out "$P/scores-$name-$seed.json"
  done
done
"$py" "$here/resolution.py" --bundle "$value" --name "v-$chosen" --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
for b in "v-$chosen" lift-panda-small-probs; do
  "$py" "$here/ranking.py" paired --a "$P/scores-lift-panda-small-7100.json" --b "$P/scores-$b-7100.json" --out "$results"
done
"$py" "$here/ranking.py" paired --a "$P/scores-v-$chosen-7100.json" --b "$P/scores-v-$chosen-probs-7100.json" --out "$results"
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

#!/usr/bin/env bash
# Issue 18: the recipe of bundles/lift-panda-small-ol (the bundle that steered Lift's closed loop)
# made for any task, so that the ranking metric and the closed loop can be measured there
# (PickPlaceCan first), then the bundle's gates and its ranking of the base policy's candidates.
#   bash bench/robosuite/task_bundle.sh --task PickPlaceCan --dp N [--out DIR] [--results FILE]
#        [--wm-steps 1200] [--imagined-steps 400] [--value-steps 1000] [--rollouts 40]
#        [--label-episodes 20] [--image-size 64] [--wm-threads 1] [--labels "FILE..."]
# Needs steering.sh's demos and DPs for the task (DIR/TASK: panda.hdf5, heldout.hdf5, dpN.pt;
# `steering.sh --scale cpu --tasks TASK --stop-after headroom` makes them, and its headroom
# says which N has something to steer). Resumable: every stage keeps its output in DIR/TASK-ol
# and skips what exists; a killed world-model run continues from its checkpoint.
# 1. data: the N-demo DP's own episodes, failures kept (rollouts.py, seed 6100, apart from the
#    label seeds), merged after the demos, and the DP's 4 samples per step at every state of
#    both (the robust value's perturbed plans);
# 2. chunk labels with chunk-end positions (ranking.py label: 16 candidates of the N-demo DP at 5
#    states per episode from replanning step 2) on the tuning seed 7000 and the reported seed
#    7100, made beside the world model;
# 3. a `small` world model from scratch on demos + rollouts (two 64x64 cameras, end-effector
#    position + quaternion + gripper at weight 100, batch 16 x 32, lr 3e-4, one thread), then
#    more steps with the imagination objective (weight 1, 16 open-loop steps, seed 9): wm-ol;
# 4. its value head as lift-panda-small-ol's (episode-absorbing returns-to-go, gamma 0.95, shift
#    penalty on, imagining and served with the class probabilities): v-ol-probs;
# 5. the world-model gates on the held-out demos (lps gates), the within-state probes
#    (resolution.py, fit on 7000, read on 7100), and the ranking through a real server on 7000
#    and 7100. Nothing is chosen here: it reports.
# --image-size N other than 64 trains the models at NxN (the data's cameras are 84x84) in
# DIR/TASK-ol/pxN, from the same data, samples and labels; --wm-threads: the world models'
# threads. --labels: success-label files (ranking.py label) ranked too, through rank_outcomes.sh.
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
task=""
dp=""
results=""
wm_steps=1200
imagined_steps=400
value_steps=1000
rollouts=40
label_episodes=20
image_size=64
wm_threads=1
labels=""
source bench/robosuite/args.sh
bench_args out task dp results wm-steps imagined-steps value-steps rollouts label-episodes image-size wm-threads \
  labels -- "$@"
[ -n "$task" ] && [ -n "$dp" ] || { echo "--task and --dp are needed (the DP with headroom: steering.sh --stop-after headroom)" >&2; exit 2; }
T="$out/$task"
B="$out/$task-ol"
# M: the models' directory (B itself at the recipe's 64x64), name: theirs in the results.
M="$B"
name="$task-ol"
# The resolution rows keep the name they had before --image-size (the task alone) at 64 x 64.
resolution_name="$task"
[ "$image_size" = 64 ] || { M="$B/px$image_size"; name="$task-ol-px$image_size"; resolution_name="$name"; }
results="${results:-$out/$name.jsonl}"
source bench/robosuite/common.sh
require_files "run bench/robosuite/steering.sh --scale cpu --tasks $task --stop-after headroom first" "$T/panda.hdf5" "$T/heldout.hdf5" "$T/dp$dp.pt"
mkdir -p "$B" "$M"
horizon=$([ "$task" = Lift ] && echo 200 || echo 400)
policy="$T/dp$dp.pt"
proprio=(--proprio robot0_eef_pos:3 --proprio robot0_eef_quat:4 --proprio robot0_gripper_qpos:2)
echo "== data: demos + the DP's episodes ($(date +%T))"
episodes="$B/rollouts-dp$dp-6100.hdf5"
[ -f "$episodes" ] || spawn "$py" "$here/rollouts.py" --task "$task" --policy "$policy" --episodes "$rollouts" --seed 6100 \
  --horizon "$horizon" --out "$episodes"
demo_samples="$B/samples-dp$dp-demos.hdf5"
[ -f "$demo_samples" ] || spawn "$py" "$here/dp.py" samples --policy "$policy" --data "$T/panda.hdf5" --out "$demo_samples" --per-step 4
join
data="$B/panda+ro6100.hdf5"
[ -f "$data" ] || "$py" "$here/merge.py" --out "$data" "$T/panda.hdf5" "$episodes"
echo "== world model beside the labels and the episodes' samples ($(date +%T))"
# world_model NAME STEPS ARGS...: one resumable training in a lane.
world_model() {
  local wm="$M/$1" steps="$2"
  shift 2
  [ -f "$wm/model.safetensors" ] && return 0
  local resume=(); [ -f "$wm/checkpoint/state.json" ] && resume=(--resume)
  "$lps" finetune "$@" --data "$data" --out "$wm" --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 \
    --checkpoint-every 50 --log-every 25 --threads "$wm_threads" "${resume[@]}"
}
models() {
  world_model wm "$wm_steps" --from-scratch --preset small --camera agentview_image --camera robot0_eye_in_hand_image \
    --image-size "$image_size" --action-dim 7 "${proprio[@]}" --proprio-weight 100
  world_model wm-ol "$imagined_steps" --from "$M/wm" --proprio-weight 100 --imagined-weight 1 --imagined-horizon 16 --seed 9
}
spawn models
ro_samples="$B/samples-dp$dp-ro6100.hdf5"
labels() {
  [ -f "$ro_samples" ] || "$py" "$here/dp.py" samples --policy "$policy" --data "$episodes" --out "$ro_samples" --per-step 4
  local seed
  for seed in 7000 7100; do
    [ -f "$B/chunk-pos-$seed.hdf5" ] || "$py" "$here/ranking.py" label --task "$task" --policy "$policy" --seed "$seed" \
      --first-replan 2 --every 1 --episodes "$label_episodes" --candidates 16 --states-per-episode 5 --max-steps 1 \
      --horizon "$horizon" --out "$B/chunk-pos-$seed.hdf5"
  done
}
spawn labels
join
samples="$B/samples-dp$dp-panda+ro6100.hdf5"
[ -f "$samples" ] || "$py" "$here/merge.py" --samples --out "$samples" "$demo_samples" "$ro_samples"
echo "== value head ($(date +%T))"
head="$M/v-ol-probs"
task_value_head "$M/wm-ol" "$head" "$data" "$samples" "$value_steps"
: > "$results"
echo "== gates, resolution and ranking ($(date +%T))"
task_gates "$head" "$T" "$name (v-ol-probs)" "$task" "$results"
for stoch in mode probs; do
  # The value head's bundle (the same world model as wm-ol), so that its plan-score row is the
  # served score's, not an untrained head's constant.
  "$py" "$here/resolution.py" --bundle "$head" --name "wm-ol + v-ol-probs ($resolution_name)" --stoch "$stoch" \
    --fit "$B/chunk-pos-7000.hdf5" --eval "$B/chunk-pos-7100.hdf5" --out "$results"
done
for seed in 7000 7100; do
  served_ranking "$head" --imagine probs -- --labels "$B/chunk-pos-$seed.hdf5" --bundle "$name (v-ol-probs)" \
    --history 0 --out "$results" --scores-out "$M/scores-v-ol-probs-$seed.json" > /dev/null
done
[ -z "$labels" ] || bash "$here/rank_outcomes.sh" --bundle "$head" --name "$name" --labels "$labels" \
  --results "$results" --flags "--imagine probs" > /dev/null
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

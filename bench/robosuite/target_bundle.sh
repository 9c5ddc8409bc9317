#!/usr/bin/env bash
# Issue 18: the task bundle's world model (task_bundle.sh's wm-ol, through its value head's
# bundle, which holds the same weights) grown a decoder of the object's pose: robomimic
# `obs/object`, a training-only reconstruction target (`lps finetune --target object:DIM`), so
# the latent has to carry the object that the 64x64 cameras show in a few pixels (the Can
# bundle's object probe was R^2 0.33, its end effector's 0.92). It is finetuned STEPS more steps
# with task_bundle.sh's objective plus that reconstruction (in the imagination objective too),
# its value head trained as v-ol-probs' was, then the same gates, within-state probes and
# success-label ranking as task_bundle.sh. `--target-weight 0` is the control: the same steps
# from the same start with the decoder untaught (more training alone).
#   bash bench/robosuite/target_bundle.sh --task PickPlaceCan --dp N [--out DIR] [--results FILE]
#        [--steps 400] [--target-weight 100] [--value-steps 1000] [--labels "FILE..."]
# Needs task_bundle.sh's outputs in DIR/TASK-ol. --labels: success-label files for
# rank_outcomes.sh (default: DIR/TASK/labels-dpN-7000.hdf5 (tuning) and -7100 (reported)).
# Resumable: each stage keeps its output in DIR/TASK-ol/target-wW and skips what exists.
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
task=""
dp=""
results=""
steps=400
target_weight=100
value_steps=1000
labels=""
source bench/robosuite/args.sh
bench_args out task dp results steps target-weight value-steps labels -- "$@"
[ -n "$task" ] && [ -n "$dp" ] || { echo "--task and --dp are needed" >&2; exit 2; }
T="$out/$task"
B="$out/$task-ol"
W="$B/target-w$target_weight"
results="${results:-$W/results.jsonl}"
labels="${labels:-$T/labels-dp$dp-7000.hdf5 $T/labels-dp$dp-7100.hdf5}"
require_files "run bench/robosuite/task_bundle.sh --task $task --dp $dp first" "$B/v-ol-probs/model.safetensors" "$B/panda+ro6100.hdf5" "$B/samples-dp$dp-panda+ro6100.hdf5" \
  "$B/chunk-pos-7000.hdf5" "$B/chunk-pos-7100.hdf5" "$T/heldout.hdf5" "$T/panda.hdf5"
source bench/robosuite/common.sh
mkdir -p "$W"
data="$B/panda+ro6100.hdf5"
object_dim=$("$py" -c 'import h5py, sys
f = h5py.File(sys.argv[1], "r")
print(f["data"][sorted(f["data"])[0]]["obs/object"].shape[1])' "$data")
echo "== world model with the object ($object_dim values) as a reconstruction target, weight $target_weight ($(date +%T))"
wm="$W/wm"
if [ ! -f "$wm/model.safetensors" ]; then
  resume=(); [ -f "$wm/checkpoint/state.json" ] && resume=(--resume)
  "$lps" finetune --from "$B/v-ol-probs" --target "object:$object_dim" --target-weight "$target_weight" \
    --data "$data" --out "$wm" --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 --proprio-weight 100 \
    --imagined-weight 1 --imagined-horizon 16 --seed 9 --checkpoint-every 50 --log-every 25 --threads 1 "${resume[@]}"
fi
echo "== value head ($(date +%T))"
head="$W/v-probs"
task_value_head "$wm" "$head" "$data" "$B/samples-dp$dp-panda+ro6100.hdf5" "$value_steps"
name="$task-ol-target-w$target_weight"
: > "$results"
echo "== gates, resolution and ranking ($(date +%T))"
task_gates "$head" "$T" "$name" "$task" "$results"
"$py" "$here/resolution.py" --bundle "$head" --name "$name" --stoch probs \
  --fit "$B/chunk-pos-7000.hdf5" --eval "$B/chunk-pos-7100.hdf5" --out "$results"
bash "$here/rank_outcomes.sh" --bundle "$head" --name "$name" --labels "$labels" --results "$results" \
  --flags "--imagine probs"

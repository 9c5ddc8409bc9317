#!/usr/bin/env bash
# Issue 18, goal "pretraining beats scratch on the ranking metric": the sixth pass's world model
# (wm-p100-ro, `small`, trained from scratch) made again from an embodiment-agnostic pretrained
# start, everything else equal, and both ranked on the same held-out states.
#   bash bench/robosuite/pretrained.sh [--out DIR] [--pre-steps N] [--steps N] [--threads N] [--results FILE]
# Needs proprio_ro.sh's outputs (DIR/p6: panda+ro6100.hdf5, samples-dp3-panda+ro6100.hdf5,
# wm-p100-ro, v-ro-probs) and resolution.sh's labels (DIR/Lift/chunk-pos-7000/7100.hdf5).
# Resumable: every stage skips what exists and a killed training continues from its checkpoint.
# 1. pretraining video, as run.sh's cpu scale makes it: scripted Lift experts on IIWA, UR5e and
#    Kinova3 (20 episodes each, seed 11) + 5 play episodes each (seed 12), no Panda;
# 2. `lps pretrain` (optical flow as the transition input, no actions, no proprioception: the
#    encoder reads zeros for it) of a `small` model with wm-p100-ro's shapes (two 64x64
#    cameras, the same three proprioception keys), N steps (default 600), batch 16 x 32,
#    lr 3e-4: pre;
# 3. `lps finetune --from pre` with wm-p100-ro's recipe unchanged (the 50 Panda demos + the
#    3-demo DP's 40 episodes, proprioception weight 100, 1200 steps, batch 16 x 32, lr 3e-4,
#    seed 0): wm-pre-ro;
# 4. the value head with v-ro-probs's recipe unchanged (episode-absorbing returns-to-go, gamma
#    0.95, 1000 updates, shift penalty on, imagining with the class probabilities): v-pre-probs;
# 5. both heads (v-pre-probs and the scratch v-ro-probs, ranked afresh by this build) through a
#    real server on the held-out label seeds 7000 and 7100, paired per state.
# Training runs with --threads libtorch threads (default 1, as the scratch arm was trained; the
# thread count changes float summation order only). Two threads ran ~9x slower than solo once a
# simulator shared the 2 vCPUs with them (OpenMP's team waits on a busy core): the run of
# 2026-12-18 pretrained steps 100-200 with one thread (resumed from its checkpoint) and the rest
# with two, on an otherwise quiet machine.
# The test, fixed before the run: on the reported seed 7100, H1: pretraining raises the Spearman
# of the served scores with the true chunk-end reward (paired over states, ranking.py paired);
# one-sided p = half the two-sided p when the gain is positive, alpha 0.05. Seed 7000 is
# reported beside it; nothing is chosen from this run, and no bundle is replaced by it.
# Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
pre_steps=600
steps=1200
threads=1
results=""
source bench/robosuite/args.sh
bench_args out pre-steps steps threads results -- "$@"
results="${results:-$out/pretrained.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
P6="$out/p6"
P="$out/p10"
require_files "run bench/robosuite/resolution.sh and proprio_ro.sh first" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5" "$P6/panda+ro6100.hdf5" \
  "$P6/samples-dp3-panda+ro6100.hdf5" "$P6/v-ro-probs/model.safetensors"
mkdir -p "$P"
cams=(--camera agentview_image --camera robot0_eye_in_hand_image)
proprio=(--proprio robot0_eef_pos:3 --proprio robot0_eef_quat:4 --proprio robot0_gripper_qpos:2)
echo "== pretraining video ($(date +%T))"
video=()
for robot in IIWA UR5e Kinova3; do
  [ -f "$P/$robot.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot "$robot" --episodes 20 --seed 11 --horizon 200 --out "$P/$robot.hdf5"
  [ -f "$P/$robot-play.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot "$robot" --episodes 5 --seed 12 --play --horizon 80 --out "$P/$robot-play.hdf5"
  video+=("$P/$robot.hdf5" "$P/$robot-play.hdf5")
done
join
"$lps" flow "${cams[@]}" --image-size 64 --flow-cache "$P/flow" --threads "$threads" "${video[@]}"
echo "== pretraining ($(date +%T))"
pre="$P/pre"
if [ ! -f "$pre/model.safetensors" ]; then
  resume=(); [ -f "$pre/checkpoint/state.json" ] && resume=(--resume)
  data=(); for v in "${video[@]}"; do data+=(--data "$v"); done
  "$lps" pretrain "${data[@]}" --preset small "${cams[@]}" --image-size 64 --action-dim 7 "${proprio[@]}" \
    --proprio-weight 100 --out "$pre" --steps "$pre_steps" --batch 16 --seq-len 32 --lr 3e-4 \
    --flow-cache "$P/flow" --checkpoint-every 100 --log-every 25 --threads "$threads" "${resume[@]}"
fi
echo "== finetuning ($(date +%T))"
wm="$P/wm-pre-ro"
if [ ! -f "$wm/model.safetensors" ]; then
  resume=(); [ -f "$wm/checkpoint/state.json" ] && resume=(--resume)
  "$lps" finetune --from "$pre" --proprio-weight 100 --data "$P6/panda+ro6100.hdf5" --out "$wm" \
    --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 100 --log-every 25 --threads "$threads" "${resume[@]}"
fi
echo "== value head ($(date +%T))"
[ -f "$P/v-pre-probs/model.safetensors" ] || "$lps" train-value --model "$wm" --out "$P/v-pre-probs" \
  --data "$P6/panda+ro6100.hdf5" --samples "$P6/samples-dp3-panda+ro6100.hdf5" --horizon 16 --steps 1000 \
  --gamma 0.95 --data-returns episode-absorbing --imagine probs --threads "$threads"
: > "$results"
echo "== the gate: within-state resolution ($(date +%T))"
for name in wm-pre-ro:"$wm" wm-p100-ro:"$P6/wm-p100-ro"; do
  "$py" "$here/resolution.py" --bundle "${name#*:}" --name "${name%%:*}" --stoch probs \
    --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
done
echo "== ranking ($(date +%T))"
for entry in "v-ro-probs (scratch)=$P6/v-ro-probs" "v-pre-probs (pretrained)=$P/v-pre-probs"; do
  name="${entry%%=*}"; bundle="${entry#*=}"; tag="${name%% *}"
  for seed in 7000 7100; do
    served_ranking "$bundle" --imagine probs -- --labels "$L/chunk-pos-$seed.hdf5" --bundle "$name" \
      --history 0 --out "$results" --scores-out "$P/scores-$tag-$seed.json" > /dev/null
  done
done
for seed in 7000 7100; do
  "$py" "$here/ranking.py" paired --a "$P/scores-v-ro-probs-$seed.json" --b "$P/scores-v-pre-probs-$seed.json" --out "$results" > /dev/null
done
echo "== the test ($(date +%T))"
"$py" - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
pair = next(r for r in rows if r["kind"] == "paired" and r["labels"][0].endswith("chunk-pos-7100.hdf5"))
gain, p2 = pair["spearman_chunk_b_minus_a"], pair["spearman_chunk_p_two_sided"]
test = {"kind": "test", "test": "H1: pretraining raises the Spearman with the chunk-end reward on seed 7100 (paired over states)",
        "gain": gain, "p_one_sided": p2 / 2 if gain > 0 else 1 - p2 / 2, "alpha": 0.05}
test["pretraining_beats_scratch"] = test["p_one_sided"] < 0.05
with open(sys.argv[1], "a") as f:
    f.write(json.dumps(test) + "\n")
print(json.dumps(test))
PY
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

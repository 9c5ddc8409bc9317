#!/usr/bin/env bash
# Issue 18, ninth pass: the imagination objective (`lps finetune --imagined-weight`). The
# proprioceptive world model wm-p100-ro (sixth pass) continues on the same data for N steps
# twice, side by side, one thread each: with the objective (weight 1, 16 open-loop steps from
# every frame's one-frame start state: wm-ol) and without it (wm-ctl, the control for the extra
# training). Each gets the sixth pass's best value recipe (episode-absorbing returns-to-go,
# gamma 0.95, 1000 updates, shift penalty, imagining and served with the class probabilities).
#   bash bench/robosuite/imagined.sh [--out DIR] [--steps N] [--results FILE]
# Needs proprio_ro.sh's outputs (DIR/p6: panda+ro6100.hdf5, samples-dp3-panda+ro6100.hdf5,
# wm-p100-ro, scores-v-ro-probs-*.json, scores-lift-panda-small-*.json) and resolution.sh's
# labels (DIR/Lift/chunk-pos-7000/7100.hdf5). Resumable: every stage skips what exists and a
# killed world-model run continues from its checkpoint.
# The gate: resolution.py's within-state end-effector R^2 of both world models (fit on 7000,
# read on 7100). The ranking: both heads through a real server on 7000 (tuning) and 7100
# (reported), each paired with the default bundle as shipped before this pass (w16-dp, the
# seventh pass's, bundles/lift-panda-small at 6b79616, ranked afresh here) and with the sixth
# pass's v-ro-probs. (The first run of this script paired with the sixth pass's scores of the
# default before that, v-ro3k-ab95, by mistake; the rule below was then evaluated again against
# w16-dp, and both evaluations are in BENCHMARKS.md.)
# Decision rule, fixed before the run: v-ol-probs replaces the default bundle only if, on the
# tuning seed 7000, its paired Spearman gain over the default has p < 0.05 and its paired gain
# over the control v-ctl-probs is positive (so that the gain is the objective's, not the extra
# steps'). Seed 7100 and the main job's check (held-out demos and the shared lift_panda_5) are
# reported, not used to choose. Results: FILE (JSON lines) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
steps=400
results=""
source bench/robosuite/args.sh
bench_args out steps results -- "$@"
results="${results:-$out/imagined.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
P6="$out/p6"
P9="$out/p9"
require_files "run bench/robosuite/resolution.sh, proprio_ro.sh and shift_weight.sh first" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5" "$L/heldout.hdf5" "$P6/panda+ro6100.hdf5" \
  "$P6/samples-dp3-panda+ro6100.hdf5" "$P6/wm-p100-ro/model.safetensors"
mkdir -p "$P9"
data="$P6/panda+ro6100.hdf5"
# The reference: the default bundle as shipped before this pass, kept apart from
# bundles/lift-panda-small, which this pass may replace.
default="$P9/w16-dp"
shipped_default 6b79616 "$default"
echo "== world models, side by side ($(date +%T))"
# world_model NAME WEIGHT: wm-p100-ro continued N steps with the imagination objective at WEIGHT.
world_model() {
  local wm="$P9/$1"
  [ -f "$wm/model.safetensors" ] && return 0
  local resume=(); [ -f "$wm/checkpoint/state.json" ] && resume=(--resume)
  spawn "$lps" finetune --from "$P6/wm-p100-ro" --proprio-weight 100 --imagined-weight "$2" --imagined-horizon 16 \
    --data "$data" --out "$wm" --steps "$steps" --batch 16 --seq-len 32 --lr 3e-4 --seed 9 \
    --checkpoint-every 50 --log-every 10 --threads 1 "${resume[@]}"
}
world_model wm-ol 1
world_model wm-ctl 0
join
echo "== value heads ($(date +%T))"
recipe=(--data "$data" --samples "$P6/samples-dp3-panda+ro6100.hdf5" --horizon 16 --steps 1000 --gamma 0.95
  --data-returns episode-absorbing --imagine probs --threads 1)
for name in ol ctl; do
  [ -f "$P9/v-$name-probs/model.safetensors" ] || spawn "$lps" train-value --model "$P9/wm-$name" --out "$P9/v-$name-probs" "${recipe[@]}"
done
join
: > "$results"
echo "== the gate: within-state resolution ($(date +%T))"
for name in ol ctl; do
  for stoch in mode probs; do
    "$py" "$here/resolution.py" --bundle "$P9/wm-$name" --name "wm-$name" --stoch "$stoch" \
      --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
  done
done
echo "== ranking ($(date +%T))"
for seed in 7000 7100; do
  served_ranking "$default" -- --labels "$L/chunk-pos-$seed.hdf5" --bundle "lift-panda-small (w16-dp)" \
    --history 0 --out "$results" --scores-out "$P9/scores-default-$seed.json" > /dev/null
done
for name in ol ctl; do
  for seed in 7000 7100; do
    served_ranking "$P9/v-$name-probs" --imagine probs -- --labels "$L/chunk-pos-$seed.hdf5" --bundle "v-$name-probs" \
      --history 0 --out "$results" --scores-out "$P9/scores-v-$name-probs-$seed.json" > /dev/null
  done
done
for seed in 7000 7100; do
  for a in "$P9/scores-default-$seed.json" "$P6/scores-v-ro-probs-$seed.json" "$P9/scores-v-ctl-probs-$seed.json"; do
    "$py" "$here/ranking.py" paired --a "$a" --b "$P9/scores-v-ol-probs-$seed.json" --out "$results" > /dev/null
  done
done
echo "== the main job's check ($(date +%T))"
shared="$root/../shared/data/robosuite/lift_panda_5.hdf5"
for tag in tune report; do
  demos="$L/heldout.hdf5"; [ "$tag" = report ] && demos="$shared"
  served_demo_rank "$P9/demo-rank-default-$tag.json" "lift-panda-small (w16-dp, $tag)" "$demos" "$results" "$default"
  served_demo_rank "$P9/demo-rank-v-ol-probs-$tag.json" "v-ol-probs ($tag)" "$demos" "$results" "$P9/v-ol-probs" --imagine probs
  "$py" "$here/demo_rank.py" paired --a "$P9/demo-rank-default-$tag.json" --b "$P9/demo-rank-v-ol-probs-$tag.json" --out "$results" > /dev/null
done
echo "== the decision ($(date +%T))"
"$py" - "$results" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
def pair(a, seed):
    return next(r for r in rows if r["kind"] == "paired" and r["b"] == "v-ol-probs" and r["a"] == a
                and r["labels"][0].endswith(f"chunk-pos-{seed}.hdf5"))
default, control = pair("lift-panda-small (w16-dp)", 7000), pair("v-ctl-probs", 7000)
adopt = (default["spearman_chunk_b_minus_a"] > 0 and default["spearman_chunk_p_two_sided"] < 0.05
         and control["spearman_chunk_b_minus_a"] > 0)
decision = {"kind": "decision", "rule": "v-ol-probs replaces the default if on 7000 its paired Spearman gain over the default has p < 0.05 and its gain over v-ctl-probs is positive",
            "gain_over_default_7000": default["spearman_chunk_b_minus_a"], "p_over_default_7000": default["spearman_chunk_p_two_sided"],
            "gain_over_control_7000": control["spearman_chunk_b_minus_a"], "p_over_control_7000": control["spearman_chunk_p_two_sided"],
            "adopted": adopt}
with open(sys.argv[1], "a") as f:
    f.write(json.dumps(decision) + "\n")
print(json.dumps(decision))
PY
{ "$py" "$here/ranking.py" report "$results"; "$py" "$here/demo_rank.py" report "$results"; } > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

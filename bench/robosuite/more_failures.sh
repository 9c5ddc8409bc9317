#!/usr/bin/env bash
# Issue 18: the default bundle's value head retrained on six times as many of the base policy's
# own episodes. The default's head learned what failure looks like from 40 episodes of the
# 3-demo DP (seed 6100, beside the 50 scripted demos); this one is shown those 40 and EPISODES x
# 2 more (seeds 6200 and 6300, failures kept, each plan's 16 actions executed as the closed loop
# executes them). Everything else is the default's: its world model (unchanged, so its data
# bank, rebuilt here by the same command, is its own), episode-absorbing returns-to-go, gamma
# 0.95, 1000 updates of 32 windows, one-frame start state, the DP's 4 samples per step for the
# shift penalty, --shift-weight 16, served with the action prior at weight 16.
# --wm-steps N (N > 0) also makes lift-panda-small-mfwm: the default's world model finetuned N
# more steps on the same data (batch 16 x 32, lr 3e-4, bf16, one thread, as its last 2400 steps
# were), then the same value head on it and its own data bank.
#   bash bench/robosuite/more_failures.sh [--out DIR] [--episodes 100] [--wm-steps 0]
#        [--labels "FILE..."] [--results FILE]
# --labels: true-outcome label files (ranking.py label) on which the new head and the default
# are ranked through a real server, paired (a lead, not the test: the closed loop is).
# Resumable: every stage keeps its output in DIR and skips what exists.
# Output: DIR/mf/lift-panda-small-mf, a bundle to serve or copy into bundles/.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
episodes=100
wm_steps=0
labels=""
results=""
source bench/robosuite/args.sh
bench_args out episodes wm-steps labels results -- "$@"
case "$wm_steps" in ''|*[!0-9]*) echo "--wm-steps takes a whole number of steps" >&2; exit 2 ;; esac
source bench/robosuite/common.sh
L="$out/Lift"
M="$out/mf"
results="${results:-$M/results.jsonl}"
policy="$root/bench/robosuite/policies/lift-dp3.pt"
mkdir -p "$L" "$M"
echo "== data: the demos, the default's 40 DP episodes and 2 x $episodes more ($(date +%T))"
[ -f "$L/panda.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot Panda --episodes 50 --seed 13 --horizon 200 --out "$L/panda.hdf5"
[ -f "$L/rollouts-dp3-6100.hdf5" ] || spawn "$py" "$here/rollouts.py" --policy "$policy" --episodes 40 --seed 6100 --out "$L/rollouts-dp3-6100.hdf5"
for seed in 6200 6300; do
  f="$M/rollouts-dp3-x16-$seed.hdf5"
  [ -f "$f" ] || spawn "$py" "$here/rollouts.py" --policy "$policy" --episodes "$episodes" --seed "$seed" --execute 16 --out "$f"
done
join
echo "== the DP's samples at every recorded state ($(date +%T))"
sources=("$L/panda.hdf5" "$L/rollouts-dp3-6100.hdf5" "$M/rollouts-dp3-x16-6200.hdf5" "$M/rollouts-dp3-x16-6300.hdf5")
sample_files=()
for f in "${sources[@]}"; do
  s="$M/samples-$(basename "$f")"
  sample_files+=("$s")
  [ -f "$s" ] || spawn "$py" "$here/dp.py" samples --policy "$policy" --data "$f" --out "$s" --per-step 4
done
join
data="$M/panda+ro6100+x16.hdf5"
samples="$M/samples-panda+ro6100+x16.hdf5"
[ -f "$data" ] || "$py" "$here/merge.py" --out "$data" "${sources[@]}"
[ -f "$samples" ] || "$py" "$here/merge.py" --samples --out "$samples" "${sample_files[@]}"
echo "== the value head on the default's world model ($(date +%T))"
# value_bundle MODEL OUT: the default's value recipe on this data, on MODEL's world model, with
# a data bank of its demos imagined by that world model; skipped when OUT holds a model.
value_bundle() {
  [ -f "$2/model.safetensors" ] && return 0
  "$lps" train-value --model "$1" --data "$data" --samples "$samples" --horizon 16 --steps 1000 \
    --gamma 0.95 --data-returns episode-absorbing --shift-weight 16 --threads 2 --out "$2.part"
  "$lps" data-bank --model "$2.part" --data "$L/panda.hdf5" --entries 1024 --horizon 16 --seed 0 --action-prior-weight 16
  rm -rf "$2" && mv "$2.part" "$2"
}
bundle="$M/lift-panda-small-mf"
value_bundle bundles/lift-panda-small "$bundle"
if cmp -s "$bundle/data_bank.safetensors" bundles/lift-panda-small/data_bank.safetensors; then
  echo "data bank: byte for byte the default's (the demos regenerated exactly)"
else
  echo "data bank: differs from the default's" >&2
fi
arms=("lift-panda-small=$root/bundles/lift-panda-small" "lift-panda-small-mf=$bundle")
if [ "$wm_steps" -gt 0 ]; then
  echo "== the world model $wm_steps steps more on this data, and its value head ($(date +%T))"
  wm="$M/wm-mf$wm_steps"
  [ -f "$wm/model.safetensors" ] || "$lps" finetune --from bundles/lift-panda-small --data "$data" --out "$wm" \
    --steps "$wm_steps" --batch 16 --seq-len 32 --lr 3e-4 --checkpoint-every 100 --log-every 25 --threads 1 --precision bf16 --resume
  value_bundle "$wm" "$M/lift-panda-small-mfwm"
  arms+=("lift-panda-small-mfwm=$M/lift-panda-small-mfwm")
fi
[ -n "$labels" ] || exit 0
echo "== the lead: the bundles ranked on the labels, each paired with the default ($(date +%T))"
: > "$results"
# scores_of NAME: bundle NAME's per-state score files, one per label file, where
# rank_outcomes.sh keeps them.
scores_of() { local f; for f in $labels; do outcome_scores "$results" "$1" "$f"; done; }
for f in $labels; do
  for entry in "${arms[@]}"; do
    name="${entry%%=*}"
    scores=$(outcome_scores "$results" "$name" "$f")
    [ -f "$scores" ] || served_ranking "${entry#*=}" -- --labels "$f" --bundle "$name" --history 0 \
      --out "$M/rank-$name-$(basename "$f" .hdf5).jsonl" --scores-out "$scores" > /dev/null
  done
done
mapfile -t a < <(scores_of lift-panda-small)
for entry in "${arms[@]:1}"; do
  mapfile -t b < <(scores_of "${entry%%=*}")
  "$py" "$here/ranking.py" paired --a "${a[@]}" --b "${b[@]}" --out "$results"
done

#!/usr/bin/env bash
# Issue 18: the task bundle's value head at longer discounts, chosen on tuning labels only.
#   bash bench/robosuite/value_gamma.sh --tuning "FILE..." [--report "FILE..."] [--out DIR]
#        [--task PickPlaceCan] [--dp 3] [--gammas "0.99 0.997"] [--results FILE]
# Needs task_bundle.sh's outputs in DIR/TASK-ol (its world model wm-ol, value head v-ol-probs,
# data and samples). For each gamma: the same value recipe (common.sh task_value_head, 1000
# updates) on the same world model, into DIR/TASK-ol/v-ol-probs-gGAMMA. Every head, v-ol-probs
# (gamma 0.95) first, is ranked on each --tuning label file through a real server
# (rank_outcomes.sh); choose.py picks the best mean AUC over the tuning seeds (ties: gamma 0.95).
# With --report, the chosen head and v-ol-probs are ranked on those files too and compared state
# by state (ranking.py paired, pooled over the files); nothing is chosen there.
# Results: FILE (default DIR/TASK-value-gamma.jsonl) and its .md, per-state scores beside it.
# A rerun ranks only what has no scores yet, so the --report files can come later.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer-can5
task=PickPlaceCan
dp=3
gammas="0.99 0.997"
tuning=""
report=""
results=""
source bench/robosuite/args.sh
bench_args out task dp gammas tuning report results -- "$@"
[ -n "$tuning" ] || { echo "--tuning \"FILE...\" is needed: the label files the discount is chosen on" >&2; exit 2; }
results="${results:-$out/$task-value-gamma.jsonl}"
source bench/robosuite/common.sh
B="$out/$task-ol"
data="$B/panda+ro6100.hdf5"
samples="$B/samples-dp$dp-panda+ro6100.hdf5"
require_files "run task_bundle.sh --task $task --dp $dp --out $out first" "$B/wm-ol/model.safetensors" "$B/v-ol-probs/model.safetensors" "$data" "$samples"
mkdir -p "$(dirname "$results")"
names=("$task-ol")
dirs=("$B/v-ol-probs")
for gamma in $gammas; do
  echo "== value head at gamma $gamma ($(date +%T))"
  task_value_head "$B/wm-ol" "$B/v-ol-probs-g$gamma" "$data" "$samples" 1000 "$gamma"
  names+=("$task-ol-g$gamma")
  dirs+=("$B/v-ol-probs-g$gamma")
done
# rank NAME DIR FILES: one head on label files, each file its own rows and scores; a file it
# was ranked on before (its scores exist) is not ranked again, so a rerun with --report only adds.
rank() {
  local f
  for f in $3; do
    [ -f "$(outcome_scores "$results" "$1" "$f")" ] && continue
    bash "$here/rank_outcomes.sh" --bundle "$2" --name "$1" --labels "$f" --results "$results" --flags "--imagine probs" > /dev/null
  done
}
for i in "${!names[@]}"; do
  rank "${names[$i]}" "${dirs[$i]}" "$tuning"
done
read -r -a tuning_files <<< "$tuning"
seeds=$("$py" -c 'import sys, h5py; print(" ".join(str(int(h5py.File(p, "r").attrs["seed"])) for p in sys.argv[1:]))' "${tuning_files[@]}")
# shellcheck disable=SC2086 # the seeds are words
chosen=$("$py" "$here/choose.py" --results "$results" --bundles "${names[@]}" --seeds $seeds --out "$results")
echo "== chosen on seeds $seeds: $chosen"
if [ -n "$report" ]; then
  read -r -a report_files <<< "$report"
  for i in "${!names[@]}"; do
    [ "${names[$i]}" = "$task-ol" ] || [ "${names[$i]}" = "$chosen" ] || continue
    rank "${names[$i]}" "${dirs[$i]}" "$report"
  done
  if [ "$chosen" != "$task-ol" ]; then
    scores() { local f; for f in "${report_files[@]}"; do outcome_scores "$results" "$1" "$f"; done; }
    # shellcheck disable=SC2046 # one path per line, no spaces
    "$py" "$here/ranking.py" paired --a $(scores "$task-ol") --b $(scores "$chosen") --out "$results" > /dev/null
  fi
fi
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

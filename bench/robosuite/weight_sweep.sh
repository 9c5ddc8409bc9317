# Sourced by action_prior.sh and similarity_weight.sh (after common.sh): one serve-time weight
# swept on the default bundle, tuned on the held-out demos and seed 7000, reported on the shared
# lift_panda_5 demos and seed 7100. Defines banked_default and weight_sweep.
# banked_default DIR NAME: checks shift_weight.sh's Lift data (sets L, $out/Lift) and makes
# DIR/NAME, the default bundle with a data bank of its 50 training demos (`lps data-bank`: 1024
# windows, 16 steps, seed 0), once. Sets bundle.
banked_default() {
  L="$out/Lift"
  require_files "run bench/robosuite/shift_weight.sh first" "$L/panda.hdf5" "$L/heldout.hdf5" "$L/chunk-pos-7000.hdf5" "$L/chunk-pos-7100.hdf5"
  mkdir -p "$1"
  bundle="$1/$2"
  if [ ! -f "$bundle/data_bank.safetensors" ]; then
    rm -rf "$bundle" && mkdir -p "$bundle"
    cp bundles/lift-panda-small/config.json bundles/lift-panda-small/model.safetensors "$bundle/"
    "$lps" data-bank --model "$bundle" --data "$L/panda.hdf5" --entries 1024 --horizon 16 --seed 0
  fi
}
# weight_sweep FLAG DIR BUNDLE W...: the arms `lps serve FLAG W` of BUNDLE, their files in DIR,
# their rows in $results; the tuning stage, weight_rule.py's decision, then the reported stage
# (W = 0 and the candidate). Needs $L (the Lift data), $results, $lps, $py, $here, $root. Sets
# candidate (the chosen arm's name, "wW", or "") and shared (the reported demos).
weight_sweep() {
  local flag="$1" dir="$2" bundle="$3" w
  shift 3
  local weights=("$@")
  # demo_rank W DATA TAG: the main job's check, kept per request.
  demo_rank() {
    served_demo_rank "$dir/demo-rank-w$1-$3.json" "w$1" "$2" "$results" "$bundle" "$flag" "$1"
  }
  # rank W SEED: the chunk-end labels through a real server.
  rank() {
    served_ranking "$bundle" "$flag" "$1" -- --labels "$L/chunk-pos-$2.hdf5" --bundle "w$1" --history 0 \
      --out "$results" --scores-out "$dir/scores-w$1-$2.json" > /dev/null
  }
  echo "== tuning: held-out demos of the same expert, seed 7000 ($(date +%T))"
  for w in "${weights[@]}"; do
    demo_rank "$w" "$L/heldout.hdf5" tune
    rank "$w" 7000
  done
  for w in "${weights[@]:1}"; do
    "$py" "$here/demo_rank.py" paired --a "$dir/demo-rank-w0-tune.json" --b "$dir/demo-rank-w$w-tune.json" --out "$results" > /dev/null
    "$py" "$here/ranking.py" paired --a "$dir/scores-w0-7000.json" --b "$dir/scores-w$w-7000.json" --out "$results" > /dev/null
  done
  echo "== the decision ($(date +%T))"
  candidate=$("$py" "$here/weight_rule.py" "$results")
  echo "== reported: lift_panda_5 (another expert), seed 7100 ($(date +%T))"
  shared="$root/../shared/data/robosuite/lift_panda_5.hdf5"
  local report=(0)
  [ -n "$candidate" ] && report+=("${candidate#w}")
  for w in "${report[@]}"; do
    demo_rank "$w" "$shared" report
    rank "$w" 7100
  done
  if [ -n "$candidate" ]; then
    "$py" "$here/demo_rank.py" paired --a "$dir/demo-rank-w0-report.json" --b "$dir/demo-rank-$candidate-report.json" --out "$results" > /dev/null
    "$py" "$here/ranking.py" paired --a "$dir/scores-w0-7100.json" --b "$dir/scores-$candidate-7100.json" --out "$results" > /dev/null
  fi
}

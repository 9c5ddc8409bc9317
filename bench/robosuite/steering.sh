#!/usr/bin/env bash
# Does steering pick better plans? The fast signals of issue 18, one command per scale:
#   bench/robosuite/steering.sh --scale smoke|cpu [--out DIR] [--tasks "Lift PickPlaceCan"]
#                               [--bundles "NAME=DIR[@HISTORY] ..."] [--skip-headroom]
#                               [--stop-after headroom] [--head-plans "32 64"]
#                               [--dp-sets "3 10 50"] [--head-lookahead STEPS]
# (--stop-after headroom ends each task after stage 2: a new task's headroom before any world
# model exists for it; --head-plans overrides the scale's B values for the oracle, the first of
# them for every DP, all of them for the DP with the least data; --dp-sets overrides which
# demo counts get a DP (the first of them also labels the ranking states); --head-lookahead
# lets the DP carry each simulated branch on for that many steps before the oracle judges it,
# its results kept in headroom-dpN-lookaheadSTEPS.jsonl beside the greedy oracle's.)
# (NAME=DIR@0 scores DIR without history even if it was trained with a context.)
# 1. Panda demos from the scripted expert (expert.py) and state Diffusion Policies trained on
#    the first 3, 10 and 50 of them (dp.py; `smoke`: one tiny DP);
# 2. that a simulator branch replays exactly (replay_check.py), then headroom (headroom.py):
#    each DP alone against the oracle that simulates each of B = 32 (and 64 for the 3-demo DP)
#    samples, on the tuning seeds (5000+);
# 3. true-outcome labels (ranking.py label) on held-out episodes: seed 7000's states are the
#    ones modelling choices are tuned on, 7100's and 7200's are only reported; the 3-demo DP's
#    candidates (16 at `cpu`) at each visited state, each branched and carried on by the DP to
#    success, the episode's end or a 120-step cap;
#    Label noise on seeds 7300+ (ranking.py label --continuations R, then ranking.py noise): how
#    much of a single run's outcome the candidate decides, and the AUC ceiling it leaves; and
#    chunk labels on 7000 (tuning) and 7100 (reported): the shaped reward where each chunk ends;
# 4. every bundle scores the same candidates through a real server (ranking.py rank), the
#    world-model gates on held-out demos (lps gates), and the within-state probes of its
#    imagination (resolution.py);
# 5. on Lift, the main job's check (`lps client --observations` on the shared Panda demos) with
#    every request's plans replayed in the simulator (demo_oracle.py): the demonstrated chunk's
#    rank by its true outcome beside the served rank, and the Spearman of the served scores with
#    the true chunk-end reward;
# Results: $OUT/results.jsonl and $OUT/results.md (ranking.py report). `smoke` checks that every
# stage runs (a minute or two; CI); `cpu` is sized for this 2-core machine (hours).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
scale=smoke
out=""
tasks="Lift"
bundles="lift-panda-tiny=$root/bundles/lift-panda-tiny"
headroom=1
stop_after=""
head_plans_flag=""
dp_sets_flag=""
head_lookahead=0
source bench/robosuite/args.sh
bench_args scale out tasks bundles skip-headroom:headroom=0 stop-after head-plans=head_plans_flag dp-sets=dp_sets_flag head-lookahead -- "$@"
case "$stop_after" in ""|headroom) ;; *) echo "--stop-after takes only headroom" >&2; exit 2 ;; esac
out="${out:-$root/target/steering-$scale}"
case "$scale" in
  smoke) demos=3; dp_sets="3"; dp_steps=30; head_episodes=1; head_plans="4"; label_seeds="7000"; label_episodes=1; states=2; first=0; candidates=4; max_steps=0; horizon=40; gate_windows=8
         oracle_requests=2; oracle_plans=8; oracle_subsample=3
         noise_seeds="7300"; noise_episodes=1; noise_states=1; noise_candidates=2; noise_runs=2; chunk_seeds="7000"; chunk_episodes=1 ;;
  cpu)   demos=50; dp_sets="3 10 50"; dp_steps=3000; head_episodes=10; head_plans="32 64"; label_seeds="7000 7100 7200"; label_episodes=20; states=5; first=2; candidates=16; max_steps=120; horizon=0; gate_windows=128
         oracle_requests=40; oracle_plans=400; oracle_subsample=100
         noise_seeds="7300 7400"; noise_episodes=4; noise_states=4; noise_candidates=8; noise_runs=4; chunk_seeds="7000 7100"; chunk_episodes=20 ;;
  *) echo "--scale must be smoke or cpu" >&2; exit 2 ;;
esac
[ -z "$head_plans_flag" ] || head_plans="$head_plans_flag"
[ -z "$dp_sets_flag" ] || dp_sets="$dp_sets_flag"
case "$head_lookahead" in ''|*[!0-9]*) echo "--head-lookahead takes a whole number of steps" >&2; exit 2 ;; esac
# A lookahead oracle's results are kept apart from the greedy oracle's.
head_suffix=$([ "$head_lookahead" = 0 ] && echo "" || echo "-lookahead$head_lookahead")
source bench/robosuite/common.sh
# make_labels PREFIX "SEEDS" ARGS...: `ranking.py label ARGS` for each seed whose
# $d/PREFIX-SEED.hdf5 is missing (the task's label DP, states from replanning step $first on,
# every step), run in lanes and waited for; the files, made or already there, are left in `made`.
make_labels() {
  local prefix="$1" seeds="$2" seed
  shift 2
  made=()
  for seed in $seeds; do
    made+=("$d/$prefix-$seed.hdf5")
    [ -f "$d/$prefix-$seed.hdf5" ] || spawn "$py" "$here/ranking.py" label --task "$task" --policy "$d/dp$label_dp.pt" --seed "$seed" \
        --first-replan "$first" --every 1 --horizon "$horizon" --out "$d/$prefix-$seed.hdf5" "$@"
  done
  join
}
mkdir -p "$out"
: > "$out/results.jsonl"

for task in $tasks; do
  d="$out/$task"
  mkdir -p "$d"
  echo "== $task: demos and base policies ($(date +%T))"
  task_horizon=$([ "$task" = Lift ] && echo 200 || echo 400)
  # Demos (seed 13, as run.sh) and held-out demos for the gates (seed 17, never trained on).
  [ -f "$d/panda.hdf5" ] || spawn "$py" "$here/expert.py" --task "$task" --robot Panda --episodes "$demos" --seed 13 --horizon "$task_horizon" --out "$d/panda.hdf5"
  [ -f "$d/heldout.hdf5" ] || spawn "$py" "$here/expert.py" --task "$task" --robot Panda --episodes "$([ "$scale" = smoke ] && echo 1 || echo 10)" --seed 17 --horizon "$task_horizon" --out "$d/heldout.hdf5"
  join
  for n in $dp_sets; do
    [ -f "$d/dp$n.pt" ] || spawn "$py" "$here/dp.py" train --data "$d/panda.hdf5" --out "$d/dp$n.pt" --obs state --demos "$n" --steps "$dp_steps" --batch 128 --lr 3e-4
  done
  join
  # Every oracle and label below trusts that a branch replays exactly; checked first (seconds).
  "$py" "$here/replay_check.py" --task "$task"
  if [ "$headroom" = 1 ]; then
    echo "== $task: headroom on the tuning seeds ($(date +%T))"
    # B = 64 only for the DP with the least data (the others run B = 32); a finished run is kept
    # in $d/headroom-dpN.jsonl and not repeated.
    first_dp=$(echo $dp_sets | awk '{print $1}')
    for n in $dp_sets; do
      plans_here=$([ "$n" = "$first_dp" ] && echo "$head_plans" || echo "$head_plans" | awk '{print $1}')
      [ -s "$d/headroom-dp$n$head_suffix.jsonl" ] || spawn "$py" "$here/headroom.py" --task "$task" --policy "$d/dp$n.pt" --name "state DP, $n demos" --episodes "$head_episodes" --seed 5000 --plans $plans_here --horizon "$horizon" \
          --lookahead "$head_lookahead" --out "$d/headroom-dp$n$head_suffix.jsonl"
    done
    join
    for n in $dp_sets; do cat "$d/headroom-dp$n$head_suffix.jsonl" >> "$out/results.jsonl"; done
  fi
  [ "$stop_after" != headroom ] || continue
  # Labels come from the DP with the least training data (the most to gain), on held-out seeds.
  label_dp=$(echo $dp_sets | awk '{print $1}')
  echo "== $task: true-outcome labels, held-out seeds ($(date +%T))"
  make_labels labels "$label_seeds" --episodes "$label_episodes" --candidates "$candidates" --states-per-episode "$states" --max-steps "$max_steps"
  labels=("${made[@]}")
  # Label noise (seeds 7300+, apart from the ranking seeds): each candidate carried on by the DP
  # several times from its chunk's end, to measure how much of one run's outcome the candidate
  # decides (ICC) and the AUC ceiling of any ranker against single-run labels.
  echo "== $task: label noise ($(date +%T))"
  # `smoke` labels them only where the object starts near a training placement (--placements),
  # so that path runs in the real simulator too.
  near=()
  [ "$scale" != smoke ] || near=(--placements "$d/panda.hdf5" --placement-count "$label_dp" --within 0.05)
  make_labels noise "$noise_seeds" --episodes "$noise_episodes" --candidates "$noise_candidates" --states-per-episode "$noise_states" --max-steps "$max_steps" \
      --continuations "$noise_runs" --history 0 "${near[@]}"
  "$py" "$here/ranking.py" noise --labels "${made[@]}" --out "$out/results.jsonl"
  # Chunk labels: the shaped reward where each candidate's chunk ends (deterministic, what the
  # headroom oracle maximizes); one step of carrying on only, so they are quick.
  echo "== $task: chunk-end labels ($(date +%T))"
  make_labels chunk "$chunk_seeds" --episodes "$chunk_episodes" --candidates "$candidates" --states-per-episode "$states" --max-steps 1
  chunks=("${made[@]}")
  echo "== $task: ranking and gates per bundle ($(date +%T))"
  records=() shared_demos="$root/../shared/data/robosuite/lift_panda_5.hdf5"
  for entry in $bundles; do
    name="${entry%%=*}"; bundle="${entry#*=}"; history=-1
    case "$bundle" in *@*) history="${bundle##*@}"; bundle="${bundle%@*}" ;; esac
    # One line per label seed: the first seed's states are the ones choices are tuned on, the
    # others are reported.
    for lf in "${labels[@]}" "${chunks[@]}"; do
      LPS="$lps" bash scripts/with-server.sh "$bundle" -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
        "$py" "$here/ranking.py" --labels "$lf" --bundle "$name" --history "$history" --out "$out/results.jsonl"
    done
    gates=$("$lps" gates --model "$bundle" --data "$d/heldout.hdf5" --probe-data "$d/panda.hdf5" --windows "$gate_windows" --json)
    echo "{\"kind\": \"gates\", \"task\": \"$task\", \"bundle\": \"$name\", \"gates\": $gates}" >> "$out/results.jsonl"
    # Can the imagination tell one state's candidates apart (resolution.py)? Probes fitted on
    # the first chunk-label seed, evaluated on the last (the same file at smoke scale).
    "$py" "$here/resolution.py" --bundle "$bundle" --name "$name" --fit "${chunks[0]}" --eval "${chunks[-1]}" --out "$out/results.jsonl"
    if [ "$task" = Lift ]; then
      served_demo_record "$bundle" "$shared_demos" "$oracle_requests" "$oracle_plans" "$d/demo-oracle-$name-record.jsonl"
      records+=("$name=$d/demo-oracle-$name-record.jsonl")
    fi
  done
  if [ "$task" = Lift ]; then
    echo "== $task: the main job's check in the simulator ($(date +%T))"
    "$py" "$here/demo_oracle.py" run --records "${records[@]}" --data "$shared_demos" --subsample "$oracle_subsample" --out "$out/results.jsonl" > /dev/null
  fi
done
"$py" "$here/ranking.py" report "$out/results.jsonl" > "$out/results.md"
if grep -q '"kind": "demo_oracle"' "$out/results.jsonl"; then
  { echo; "$py" "$here/demo_oracle.py" report "$out/results.jsonl"; } >> "$out/results.md"
fi
cat "$out/results.md"
if [ "$stop_after" = headroom ]; then
  grep -q '"kind": "headroom"' "$out/results.jsonl" || { echo "no headroom result was written" >&2; exit 1; }
  exit 0
fi
grep -q '"kind": "ranking"' "$out/results.jsonl" || { echo "no ranking result was written" >&2; exit 1; }
case " $tasks " in
  *" Lift "*) grep -q '"kind": "demo_oracle"' "$out/results.jsonl" || { echo "no demo_oracle result was written" >&2; exit 1; } ;;
esac

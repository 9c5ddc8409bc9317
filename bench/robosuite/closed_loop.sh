#!/usr/bin/env bash
# Issue 18, item 6: the closed loop at the size the issue asks for. The 3-demo state DP on Lift
# (the configuration with headroom: DP 60% -> oracle 90%, first pass) alone against the same DP
# steered by a bundle through a real server (B plans per replanning step, --execute actions run
# per plan, 8 unless told), EPISODES paired episodes per arm on environment seeds apart from
# every tuning seed (8000, 8100: half each), the initial object positions logged and checked by
# the report.
#   bash bench/robosuite/closed_loop.sh [--out DIR] [--bundle DIR] [--name NAME] [--flags "SERVE FLAGS"]
#                                       [--episodes N] [--plans B] [--results FILE] [--fallback]
#                                       [--seeds "S1 S2"] [--task TASK --dp N] [--progress-dir DIR]
#                                       [--execute N] [--ensemble BUNDLE2] [--select consensus]
# --fallback: the steered arm runs the DP's first sample where the answer says `fallback`
# (serve with --flags "--fallback-below T"). --seeds: the two environment seeds (default 8000
# 8100; replicate.sh's fresh ones are 8200 8300). --task / --dp: another task's N-demo state DP
# (default Lift and 3; episodes of 200 steps on Lift, 400 elsewhere), for its bundle made by
# task_bundle.sh. --progress-dir: where each arm's per-episode progress file goes (default
# OUT/closed-loop; bench/robosuite/results keeps a run that must outlive a session resumable
# from a commit). --execute: actions run open loop per plan, in both arms (default 8; the DP's
# plans are 16 long, and 16 makes one chunk decide more of the outcome: BENCHMARKS 2026-12-24).
# --ensemble: the steered arm asks a second server too, serving BUNDLE2 (without --flags), and
# runs the plan with the best mean standardized score of the two (`lps_client.ensemble`).
# --select consensus: the second arm runs no server; it samples B plans and runs the one nearest
# their mean (`consensus.py`), the world-model-free choice steering has to beat.
# Needs steering.sh's DP (DIR/TASK/dpN.pt). Stated before the run (power.py): a +10-point effect
# needs 100-200 pairs and a +6-point one 190-260 for 80% power at one-sided alpha 0.05; the test
# is the one-sided exact McNemar (H1: the steered arm succeeds more often), alpha 0.05.
# Results: FILE (evaluate.py's lines + the paired summary) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
bundle="$root/bundles/lift-panda-small"
name=LPS-DP
flags=""
episodes=200
plans=64
results=""
fallback=""
seeds="8000 8100"
task=Lift
dp=3
progress_dir=""
execute=8
ensemble=""
select=""
source bench/robosuite/args.sh
bench_args out bundle name flags episodes plans results fallback:fallback=--fallback seeds task dp progress-dir execute ensemble select -- "$@"
case "$select" in ''|consensus) ;; *) echo "--select takes consensus, got '$select'" >&2; exit 2 ;; esac
[ -z "$select" ] || [ -z "$ensemble$fallback$flags" ] || { echo "--select runs no server: --ensemble, --fallback and --flags do not apply" >&2; exit 2; }
[ -z "$ensemble" ] || [ -z "$fallback" ] || { echo "--fallback reads one server's confidence; --ensemble has none" >&2; exit 2; }
results="${results:-$out/closed-loop.jsonl}"
source bench/robosuite/common.sh
L="$out/$task"
[ -f "$L/dp$dp.pt" ] || { echo "missing $L/dp$dp.pt: run bench/robosuite/steering.sh first" >&2; exit 1; }
horizon=$([ "$task" = Lift ] && echo 200 || echo 400)
# Lift's files keep their names of the first runs; another task's name it.
tag=$([ "$task" = Lift ] && echo "" || echo "$task-")
# An arm with other than 8 executed steps names it, so it never reuses an 8-step arm's line.
[ "$execute" = 8 ] || tag="${tag}x$execute-"
read -r -a seed_list <<< "$seeds"
[ "${#seed_list[@]}" -eq 2 ] || { echo "--seeds needs two environment seeds, got '$seeds'" >&2; exit 2; }
half=$(( (episodes + 1) / 2 ))
progress_dir="${progress_dir:-$out/closed-loop}"
mkdir -p "$out/closed-loop" "$progress_dir"
# arm NAME SEED [BUNDLE [SELECT]]: one evaluate.py run, its JSON line kept in its own file
# (reused), its finished episodes in a progress file beside it (a killed arm goes on from there);
# no BUNDLE: no server, the DP's first sample or, with SELECT, evaluate.py's --select SELECT.
arm() {
  local line="$out/closed-loop/$tag$1-$2.json"
  local args=(--task "$task" --policy "$L/dp$dp.pt" --episodes "$half" --seed "$2" --plans "$plans" --execute "$execute" --horizon "$horizon"
    --variant "$1" --progress "$progress_dir/closed-loop-$tag$1-$2.progress.jsonl" ${fallback:+"$fallback"} ${4:+--select "$4"})
  [ -s "$line" ] && return 0
  if [ -z "${3:-}" ]; then
    "$py" "$here/evaluate.py" "${args[@]}" > "$line.part" 2> "$line.log"
  elif [ -n "$ensemble" ]; then
    # shellcheck disable=SC2086 # the flags are words
    LPS="$lps" bash scripts/with-server.sh "$3" $flags -- env LPS="$lps" bash scripts/with-server.sh "$ensemble" -- \
      bash -c 'for a in $LPS_CLIENT_ADDRS; do set -- "$@" --lps "${a#http://}"; done; exec "$0" "$@"' \
      "$py" "$here/evaluate.py" "${args[@]}" > "$line.part" 2> "$line.log"
  else
    # shellcheck disable=SC2086 # the flags are words
    LPS="$lps" bash scripts/with-server.sh "$3" $flags -- bash -c '"$0" "$1" --lps "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/evaluate.py" "${args[@]}" > "$line.part" 2> "$line.log"
  fi
  mv "$line.part" "$line"
}
echo "== $episodes paired episodes per arm, B = $plans, $execute executed steps, seeds $seeds ($(date +%T))"
for seed in "${seed_list[@]}"; do
  spawn arm DP "$seed"
  if [ -n "$select" ]; then spawn arm "$name" "$seed" "" "$select"; else spawn arm "$name" "$seed" "$bundle"; fi
done
join
: > "$results"
for seed in "${seed_list[@]}"; do
  for f in "$out/closed-loop/${tag}DP-$seed.json" "$out/closed-loop/$tag$name-$seed.json"; do tail -n 1 "$f" >> "$results"; done
done
"$py" "$here/closed_loop.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

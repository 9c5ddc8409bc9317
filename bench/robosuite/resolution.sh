#!/usr/bin/env bash
# Issue 18, fourth pass: can the world model tell one state's candidates apart, and is the
# bundle's score better or worse than a linear read-out of the same imagination?
#   bash bench/robosuite/resolution.sh [--out DIR] [--bundles "NAME=DIR ..."] [--results FILE]
# Resumable (every stage's output is kept in $out/Lift and not made again):
# 1. the data of steering.sh --scale cpu that the chunk labels need, with its seeds: 50 scripted
#    Panda Lift demos (seed 13), the 3-demo state Diffusion Policy (3000 steps);
# 2. chunk labels (the shaped reward where each of 16 DP candidates' 8 executed steps end, and
#    where they leave the end effector, the gripper and the cube) on the tuning seed 7000 and the
#    reported seed 7100, 20 held-out episodes each, 5 states per episode from replanning step 2;
# 3. per bundle: ranking.py rank through a real server (per-state scores kept), then
#    resolution.py (probes fitted on 7000, evaluated on 7100), then every bundle paired against
#    the first one on 7100.
# Results: $results (JSON lines) and its .md (ranking.py report + the resolution table).
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
bundles="lift-panda-small=$root/bundles/lift-panda-small lift-panda-tiny=$root/bundles/lift-panda-tiny"
results=""
source bench/robosuite/args.sh
bench_args out bundles results -- "$@"
results="${results:-$out/resolution.jsonl}"
source bench/robosuite/common.sh
L="$out/Lift"
mkdir -p "$L"
echo "== data ($(date +%T))"
[ -f "$L/panda.hdf5" ] || spawn "$py" "$here/expert.py" --task Lift --robot Panda --episodes 50 --seed 13 --horizon 200 --out "$L/panda.hdf5"
join
[ -f "$L/dp3.pt" ] || spawn "$py" "$here/dp.py" train --data "$L/panda.hdf5" --out "$L/dp3.pt" --obs state --demos 3 --steps 3000 --batch 128 --lr 3e-4
join
echo "== chunk labels with chunk-end positions ($(date +%T))"
for seed in 7000 7100; do
  f="$L/chunk-pos-$seed.hdf5"
  [ -f "$f" ] || spawn "$py" "$here/ranking.py" label --task Lift --policy "$L/dp3.pt" --seed "$seed" --first-replan 2 --every 1 \
      --episodes 20 --candidates 16 --states-per-episode 5 --max-steps 1 --out "$f"
done
join
: > "$results"
first=""
for entry in $bundles; do
  name="${entry%%=*}"; bundle="${entry#*=}"
  echo "== $name ($(date +%T))"
  for seed in 7000 7100; do
    LPS="$lps" bash scripts/with-server.sh "$bundle" -- bash -c '"$0" "$1" rank --addr "${LPS_CLIENT_ADDR#http://}" "${@:2}"' \
      "$py" "$here/ranking.py" --labels "$L/chunk-pos-$seed.hdf5" --bundle "$name" --history 0 --out "$results" \
      --scores-out "$out/scores-$name-$seed.json"
  done
  "$py" "$here/resolution.py" --bundle "$bundle" --name "$name" --fit "$L/chunk-pos-7000.hdf5" --eval "$L/chunk-pos-7100.hdf5" --out "$results"
  if [ -z "$first" ]; then
    first="$name"
  else
    "$py" "$here/ranking.py" paired --a "$out/scores-$first-7100.json" --b "$out/scores-$name-7100.json" --out "$results"
  fi
done
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

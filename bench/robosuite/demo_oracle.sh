#!/usr/bin/env bash
# Issue 18, item 7, against the simulator's truth: the main job's check (`lps client
# --observations ../shared/data/robosuite/lift_panda_5.hdf5 --plans 400`, the demonstrated chunk
# among 399 perturbed copies) for the bundles below, each request's plans replayed in robosuite
# from the demo's recorded state (demo_oracle.py). It answers two questions the served rank alone
# cannot: how high would a perfect ranker by the task's own dense reward put the demonstrated
# chunk (the ceiling of the goal "at most 25% of B"), and how well do the served scores order the
# plans by their true outcome.
#   bash bench/robosuite/demo_oracle.sh [--out DIR] [--requests N] [--subsample N] [--results FILE]
# Bundles: the default (bundles/lift-panda-small) and the closed loop's (lift-panda-small-ol).
# The plans and scores of every request are kept in DIR/demo-oracle/NAME-record.jsonl.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
out=target/steer
requests=40
subsample=100
results=""
source bench/robosuite/args.sh
bench_args out requests subsample results -- "$@"
results="${results:-$out/demo-oracle.jsonl}"
source bench/robosuite/common.sh
data="$root/../shared/data/robosuite/lift_panda_5.hdf5"
[ -f "$data" ] || { echo "missing $data (../shared beside the checkout)" >&2; exit 1; }
mkdir -p "$out/demo-oracle"
: > "$results"
records=()
for entry in lift-panda-small=bundles/lift-panda-small lift-panda-small-ol=bundles/lift-panda-small-ol; do
  name="${entry%%=*}"
  echo "== $name ($(date +%T))"
  served_demo_record "$root/${entry#*=}" "$data" "$requests" 400 "$out/demo-oracle/$name-record.jsonl"
  records+=("$name=$out/demo-oracle/$name-record.jsonl")
done
echo "== the plans in the simulator ($(date +%T))"
"$py" "$here/demo_oracle.py" run --records "${records[@]}" --data "$data" --subsample "$subsample" --out "$results" > /dev/null
"$py" "$here/demo_oracle.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

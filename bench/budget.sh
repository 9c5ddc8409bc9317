#!/usr/bin/env bash
# Issue 23: the deadline-steering curve of a trained bundle through a real server.
#   bash bench/budget.sh [BUNDLE] [RESULTS.jsonl]
# Sets: the DP's own candidates at the 94 DP-visited states of the reported label seed (when
# bench/robosuite/resolution.sh's labels are in target/steer/Lift), and the shared Panda demos'
# recorded chunk among 63 and among 399 perturbed copies (60 states each). With the labels, also
# the ranking metric (ranking.py rank) exact and at half the work, beside each other, into
# RESULTS-ranking.jsonl and its .md.
set -euo pipefail
cd "$(dirname "$0")/.."
bundle="${1:-bundles/lift-panda-small}"
results="${2:-target/budget.jsonl}"
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
py="${LPS_PYTHON:-${LPS_DEPS:-$HOME/.cache/lps}/venv/bin/python}"
labels=()
[ -f target/steer/Lift/chunk-pos-7100.hdf5 ] && labels=(--labels target/steer/Lift/chunk-pos-7100.hdf5)
: > "$results"
name=$(basename "$bundle")
LPS=target/release/lps bash scripts/with-server.sh "$bundle" -- bash -c '
  set -e
  py="$0"; name="$1"; results="$2"; shift 2
  addr="${LPS_CLIENT_ADDR#http://}"
  "$py" bench/budget.py --addr "$addr" --bundle "$name" --states 94 "$@" --out "$results"
  for plans in 64 400; do
    "$py" bench/budget.py --addr "$addr" --bundle "$name" --demos ../shared/data/robosuite/lift_panda_5.hdf5 --plans "$plans" --states 60 --out "$results"
  done
  if [ $# -gt 0 ]; then
    ranking="${results%.jsonl}-ranking.jsonl"
    : > "$ranking"
    for f in 0 0.5; do
      "$py" bench/robosuite/ranking.py rank --addr "$addr" --labels "$2" --bundle "$name (work fraction $f)" --history 0 --work-fraction "$f" --out "$ranking"
    done
    "$py" bench/robosuite/ranking.py report "$ranking" > "${ranking%.jsonl}.md"
  fi' "$py" "$name" "$results" "${labels[@]}"
cat "${results%.jsonl}.md"
if [ ${#labels[@]} -gt 0 ]; then cat "${results%.jsonl}-ranking.md"; fi

#!/usr/bin/env bash
# Issue 18, item 2: one bundle's ranking of the base policy's candidates against their true
# outcomes (success labels made by `ranking.py label`: each candidate's chunk run in the
# simulator, then the DP to the end), through a real `lps serve` of the bundle. Each label file
# (one environment seed) is ranked on its own, so tuning and reported seeds stay apart; nothing
# is chosen here.
#   bash bench/robosuite/rank_outcomes.sh --bundle DIR --name NAME --labels "FILE..." --results FILE
#        [--flags "SERVE FLAGS"] [--history N]
# --history: the history steps sent with each state (default 0, the one-frame request; states
# taken at the first replanning step have none). Results: FILE (ranking.py's JSON lines, with
# every state's scores in FILE's directory as scores-NAME-LABELS.json) and its .md.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
bundle=""
name=""
labels=""
results=""
flags=""
history=0
source bench/robosuite/args.sh
bench_args bundle name labels results flags history -- "$@"
[ -n "$bundle" ] && [ -n "$name" ] && [ -n "$labels" ] && [ -n "$results" ] \
  || { echo "--bundle, --name, --labels and --results are needed" >&2; exit 2; }
read -r -a files <<< "$labels"
require_files "" "${files[@]}" "$bundle/config.json"
source bench/robosuite/common.sh
mkdir -p "$(dirname "$results")"
for f in "${files[@]}"; do
  echo "== $name on $f ($(date +%T))"
  # shellcheck disable=SC2086 # the flags are words
  served_ranking "$bundle" $flags -- --labels "$f" --bundle "$name" --history "$history" --out "$results" \
    --scores-out "$(outcome_scores "$results" "$name" "$f")" > /dev/null
done
"$py" "$here/ranking.py" report "$results" > "${results%.jsonl}.md"
cat "${results%.jsonl}.md"

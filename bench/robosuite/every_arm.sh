#!/usr/bin/env bash
# Issue 18, item 6: every 16-step closed-loop arm of Lift against one baseline arm, on every seed
# pair the two share. Reads every `closed-loop-x16-*.jsonl` that closed_loop.sh and its reports
# wrote into bench/robosuite/results (an episode found in several files counts once: closed_loop.py
# keys it by environment seed and index, and stops if two files record it differently), pairs
# each arm's episodes with BASELINE's (the object poses checked), and writes OUT and its .md.
# Descriptive: the p values are two-sided and no test was fixed for this table; each arm's own
# test is in its section of BENCHMARKS.md.
#   bash bench/robosuite/every_arm.sh [--baseline NAME] [--out FILE] [--arms A,B,...]
# Default: the world-model-free consensus (DP-consensus) against every other arm found.
set -euo pipefail
cd "$(dirname "$0")/../.."
baseline=DP-consensus
out=bench/robosuite/results/closed-loop-x16-every-arm-vs-consensus.jsonl
arms=""
source bench/robosuite/args.sh
bench_args baseline out arms -- "$@"
results=bench/robosuite/results
out=$(realpath -m "$out")
mapfile -t files < <(find "$results" -maxdepth 1 -name 'closed-loop-x16-*.jsonl' ! -name "$(basename "$out")" -printf '%f\n' | sort)
[ "${#files[@]}" -gt 0 ] || { echo "no closed-loop-x16 results in $results" >&2; exit 1; }
# Every arm of those files but the baseline (closed_loop.py's default), unless --arms names them
# (the oldest 16-step arm, LPS-DP, was an earlier bundle; it is listed too).
(cd "$results" && python3 ../closed_loop.py report "${files[@]}" --baseline "$baseline" ${arms:+--arms "$arms"} --two-sided --out "$out") > "${out%.jsonl}.md"
cat "${out%.jsonl}.md"

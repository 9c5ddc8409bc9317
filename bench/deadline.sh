#!/usr/bin/env bash
# Issue 23: is a budget in milliseconds honoured? bench/deadline.py through a real server.
#   bash bench/deadline.sh [BUNDLE] [RESULTS.jsonl] [PLANS]
set -euo pipefail
cd "$(dirname "$0")/.."
bundle="${1:-bundles/lift-panda-small}"
results="${2:-target/deadline.jsonl}"
plans="${3:-400}"
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
py="${LPS_PYTHON:-${LPS_DEPS:-$HOME/.cache/lps}/venv/bin/python}"
: > "$results"
LPS=target/release/lps bash scripts/with-server.sh "$bundle" -- bash -c \
  '"$0" bench/deadline.py --addr "${LPS_CLIENT_ADDR#http://}" --bundle "$1" --plans "$2" --out "$3"' \
  "$py" "$(basename "$bundle")" "$plans" "$results"

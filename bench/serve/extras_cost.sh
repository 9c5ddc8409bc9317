#!/usr/bin/env bash
# What issue 23's serving extras cost per Steer, side by side on one machine: the default bundle
# plain, with the decision log on (`--decision-log`), and with a data bank (similarity to the
# data computed for every plan); B = 400 plans of the shared Panda demos, 40 requests each,
# alternating ROUNDS times.
#   bash bench/serve/extras_cost.sh [ROUNDS]
# The bank bundle is similarity_weight.sh's (target/steer/p8/lift-panda-small+bank). Prints one
# JSON line per run: arm, round, p50_ms, model_p50_ms.
set -euo pipefail
cd "$(dirname "$0")/../.."
eval "$(bash scripts/setup.sh)"
rounds="${1:-3}"
lps=target/release/lps
data=../shared/data/robosuite/lift_panda_5.hdf5
bank=target/steer/p8/lift-panda-small+bank
[ -f "$bank/data_bank.safetensors" ] || { echo "missing $bank: run bench/robosuite/similarity_weight.sh first" >&2; exit 1; }
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
run() { # ARM BUNDLE [serve flags]
  local arm="$1" bundle="$2"; shift 2
  LPS="$lps" bash scripts/with-server.sh "$bundle" "$@" -- "$lps" client --observations "$data" --plans 400 --requests 40 --json 2>/dev/null \
    | grep '^{' | tail -n 1 | python3 -c "import json,sys; d=json.load(sys.stdin); print(json.dumps({'arm': '$arm', 'round': $round, 'p50_ms': round(d['p50_ms'], 2), 'model_p50_ms': round(d['model_p50_ms'], 2)}))"
}
for round in $(seq 1 "$rounds"); do
  run plain bundles/lift-panda-small
  run decision-log bundles/lift-panda-small --decision-log "$work/log-$round"
  run data-bank "$bank"
done

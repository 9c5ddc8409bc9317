#!/usr/bin/env bash
# What the serving extras cost per Steer, side by side on one machine: the default bundle's
# model plain (its data bank left out), with the decision log on (`--decision-log`), with its
# data bank (similarity to the data computed for every plan, the action prior off), and as
# shipped (the bank and the action prior, issue 18); B = 400 plans of the shared Panda demos,
# 40 requests each, alternating ROUNDS times.
#   bash bench/serve/extras_cost.sh [ROUNDS]
# Prints one JSON line per run: arm, round, p50_ms, model_p50_ms.
set -euo pipefail
cd "$(dirname "$0")/../.."
eval "$(bash scripts/setup.sh)"
rounds="${1:-3}"
lps=target/release/lps
data=../shared/data/robosuite/lift_panda_5.hdf5
shipped=bundles/lift-panda-small
[ -f "$shipped/data_bank.safetensors" ] || { echo "missing $shipped/data_bank.safetensors" >&2; exit 1; }
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
plain="$work/plain"
mkdir -p "$plain" && cp "$shipped/model.safetensors" "$plain/"
# The shipped config without its action prior (which needs the bank).
python3 -c "import json,sys; c=json.load(open(sys.argv[1])); c.pop('action_prior_weight', None); json.dump(c, open(sys.argv[2], 'w'))" \
  "$shipped/config.json" "$plain/config.json"
run() { # ARM BUNDLE [serve flags]
  local arm="$1" bundle="$2"; shift 2
  LPS="$lps" bash scripts/with-server.sh "$bundle" "$@" -- "$lps" client --observations "$data" --plans 400 --requests 40 --json 2>/dev/null \
    | grep '^{' | tail -n 1 | python3 -c "import json,sys; d=json.load(sys.stdin); print(json.dumps({'arm': '$arm', 'round': $round, 'p50_ms': round(d['p50_ms'], 2), 'model_p50_ms': round(d['model_p50_ms'], 2)}))"
}
for round in $(seq 1 "$rounds"); do
  run plain "$plain"
  run decision-log "$plain" --decision-log "$work/log-$round"
  run data-bank "$shipped" --action-prior-weight 0
  run action-prior "$shipped"
done

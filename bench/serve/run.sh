#!/usr/bin/env bash
# Issue 22's hostile-load measurements against a real `lps serve` of the default bundle:
#   bash bench/serve/run.sh bombs [--seconds S]     # PNG bombs beside well-behaved clients
#   bash bench/serve/run.sh soak [--minutes M]      # the mixed-load soak, drawn as one PNG
# Results are appended to bench/results/hostile-DATE.jsonl (the soak's samples and PNG beside
# it). The soak draws with matplotlib, from a venv of its own (~/.cache/lps/plot-venv).
set -euo pipefail
cd "$(dirname "$0")/../.."
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
mode="${1:?bombs or soak}"; shift
day=$(date +%F)
results="bench/results/hostile-$day.jsonl"
bundle="${BUNDLE:-bundles/lift-panda-small}"
case "$mode" in
  bombs)
    # Twice: the bomb clients at the lowest CPU priority in their own process (the server's
    # behaviour), and at normal priority (what sharing these 2 cores with them costs).
    for nice in 19 0; do
      bash scripts/with-server.sh "$bundle" -- "$LPS_PYTHON" bench/serve/hostile.py bombs --bomber-nice "$nice" --out "$results" "$@"
    done ;;
  soak)
    plot="${LPS_DEPS:-$HOME/.cache/lps}/plot-venv"
    want="grpcio==1.86.0 protobuf==7.37.0 numpy==2.4.6 matplotlib==3.10.8"
    if [ "$(cat "$plot/.requirements" 2>/dev/null)" != "$want" ]; then
      rm -rf "$plot" && python3 -m venv "$plot" && "$plot/bin/pip" install -q $want && echo "$want" > "$plot/.requirements"
    fi
    bash scripts/with-server.sh "$bundle" -- "$plot/bin/python" bench/serve/hostile.py soak --out "bench/results/soak-$day.jsonl" \
      --png "bench/results/soak-$day.png" "$@" | tee -a "$results" ;;
  *) echo "mode must be bombs or soak" >&2; exit 2 ;;
esac

#!/usr/bin/env bash
# Issue 22's RSS drift, the allocator's heaps side by side: two `lps serve` of the default
# bundle at once, one with glibc's own heap cap (`--malloc-arenas 0`, 8 per core) and one with
# the server's default cap (`--malloc-arenas 2`), each under its own copy of the mixed-load soak
# (`hostile.py soak`), for the same minutes on the same machine, so both see the same load.
#   bash bench/serve/soak_arenas.sh [--minutes M]
# Samples and plots: bench/results/soak-arenas{0,2}-DATE.{jsonl,png}; the two summary lines
# are appended to bench/results/hostile-DATE.jsonl.
set -euo pipefail
cd "$(dirname "$0")/../.."
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
day=$(date +%F)
bundle="${BUNDLE:-bundles/lift-panda-small}"
plot="${LPS_DEPS:-$HOME/.cache/lps}/plot-venv"
want="grpcio==1.86.0 protobuf==7.37.0 numpy==2.4.6 matplotlib==3.10.8"
if [ "$(cat "$plot/.requirements" 2>/dev/null)" != "$want" ]; then
  rm -rf "$plot" && python3 -m venv "$plot" && "$plot/bin/pip" install -q $want && echo "$want" > "$plot/.requirements"
fi
pids=()
for arenas in 0 2; do
  bash scripts/with-server.sh "$bundle" --malloc-arenas "$arenas" -- "$plot/bin/python" bench/serve/hostile.py soak \
    --out "bench/results/soak-arenas$arenas-$day.jsonl" --png "bench/results/soak-arenas$arenas-$day.png" "$@" \
    | sed "s/^{/{\"malloc_arenas\": $arenas, /" >> "bench/results/hostile-$day.jsonl" &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=$?; done
tail -n 2 "bench/results/hostile-$day.jsonl"
exit "$status"

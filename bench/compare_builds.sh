#!/usr/bin/env bash
# Two builds side by side: in-process Score (`lps bench`, fused rollout, B = 400, H = 16, one
# thread) for `small` and `paper` in f32 and bf16, the two binaries alternating for ROUNDS
# rounds (this VM drifts within minutes: compare ratios within a round). Prints a Markdown table
# of the median p50 of each and the median per-round ratio.
#   bench/compare_builds.sh OLD_LPS NEW_LPS [ROUNDS, default 8] [ITERS, default 8]
# PRECISIONS=f32 limits the rows to f32 (on a CPU without bf16 instructions the bf16 rows run
# emulated, ten times slower, and say nothing about the code).
set -euo pipefail
old="$1"; new="$2"; rounds="${3:-8}"; iters="${4:-8}"; precisions="${PRECISIONS:-f32,bf16}"
rows=$(mktemp)
for round in $(seq "$rounds"); do
  for which in old new; do
    bin="$old"; [ "$which" = new ] && bin="$new"
    "$bin" bench --presets small,paper --batches 400 --horizons 16 --threads 1 --precisions "$precisions" --iters "$iters" 2>/dev/null \
      | grep -E '^\| (small|paper)' | awk -F'|' -v w="$which" -v r="$round" '{gsub(/ /,"",$2); gsub(/ /,"",$5); gsub(/ /,"",$9); print w, r, $2, $5, $9}' >> "$rows"
  done
done
python3 - "$rows" <<'PY'
import collections, statistics, sys
d = collections.defaultdict(dict)
for line in open(sys.argv[1]):
    which, r, preset, precision, ms = line.split()
    d[(preset, precision)].setdefault(r, {})[which] = float(ms)
print("| preset | precision | rounds | median p50 old ms | median p50 new ms | median new/old per round |")
print("|---|---|---|---|---|---|")
for (preset, precision), by_round in d.items():
    pairs = [v for v in by_round.values() if len(v) == 2]
    ratios = [v["new"] / v["old"] for v in pairs]
    print(f"| {preset} | {precision} | {len(pairs)} | {statistics.median(v['old'] for v in pairs):.1f} | "
          f"{statistics.median(v['new'] for v in pairs):.1f} | {statistics.median(ratios):.3f} (range {min(ratios):.2f}-{max(ratios):.2f}) |")
PY

#!/usr/bin/env bash
# Latency vs B and vs H, with the linear fits (intercept = fixed overhead, slope = cost per
# plan or per step) of BENCHMARKS.md, and the 1- vs 2-thread and OpenMP wait-policy comparison
# for the fused and the op-by-op (reference) rollout.
# Usage: bench/scaling.sh [presets, default small] [iters, default 15]
set -euo pipefail
cd "$(dirname "$0")/.."
presets=${1:-small}
iters=${2:-15}
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
lps=./target/release/lps
echo "## latency vs B (H = 16) and vs H (B = 400)"
$lps bench --presets "$presets" --batches 16,64,256,400,1024 --horizons 16 --threads 1 --precisions f32,bf16 --iters "$iters"
$lps bench --presets "$presets" --batches 400 --horizons 4,8,12,16,20,24 --threads 1 --precisions f32,bf16 --iters "$iters"
echo "## threads: 1 vs 2, OpenMP default vs OMP_WAIT_POLICY=PASSIVE (B = 400, H = 16)"
for policy in default PASSIVE; do
  if [ "$policy" = default ]; then unset OMP_WAIT_POLICY; else export OMP_WAIT_POLICY=$policy; fi
  echo "### OMP_WAIT_POLICY=$policy"
  $lps bench --presets "$presets" --batches 400 --horizons 16 --threads 1,2 --precisions f32,bf16 --rollouts fused,reference --iters "$iters"
done

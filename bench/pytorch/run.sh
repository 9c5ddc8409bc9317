#!/usr/bin/env bash
# PyTorch beside lps in one run, on the same machine and the same network (issue 10's table):
# makes a bundle of PRESET (default paper), checks the PyTorch rebuild against the real server,
# times PyTorch eager/compile f32/bf16, then `lps bench` and a loopback gRPC Steer run.
# Not in CI: it installs PyPI's torch 2.13.0 (a ~2.7 GB download) into $LPS_DEPS/torch-venv.
# Usage: bench/pytorch/run.sh [preset] [B] [iters]
set -euo pipefail
cd "$(dirname "$0")/../.."
preset=${1:-paper}
batch=${2:-400}
iters=${3:-10}
eval "$(bash scripts/setup.sh)"
cargo build --release --locked -q
venv="${LPS_DEPS:-$HOME/.cache/lps}/torch-venv"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import torch, grpc' 2>/dev/null; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q torch==2.13.0 numpy==2.4.6 grpcio==1.86.0 protobuf
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
./target/release/lps init --preset "$preset" --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$work/bundle" >/dev/null
echo "## PyTorch (same network, same machine)"
"$venv/bin/python" bench/pytorch/side_by_side.py --bundle "$work/bundle" --batch "$batch" --iters "$iters"
echo "## lps in-process Score (includes encoder + posterior step)"
./target/release/lps bench --presets "$preset" --batches "$batch" --horizons 16 --threads 1,2 --precisions f32,bf16 --rollouts fused,reference --iters "$iters"
echo "## lps end-to-end gRPC Steer on loopback"
for dtype in f32 bf16; do
  for threads in 1 2; do
    bash scripts/with-server.sh "$work/bundle" --dtype "$dtype" --threads "$threads" -- \
      ./target/release/lps client --plans "$batch" --requests "$iters" 2>/dev/null | sed "s/^/$dtype threads=$threads: /"
  done
done

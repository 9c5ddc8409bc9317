#!/usr/bin/env bash
# End-to-end gRPC Steer latency from a client process on loopback vs the server's own model
# time: B in {16, 64, 400}, H = 16, `small` preset, 1 libtorch thread. Prints one line per B.
set -euo pipefail
cd "$(dirname "$0")/.."
LPS=./target/release/lps
bundle=target/bench-small
[ -f "$bundle/config.json" ] || "$LPS" init --preset small --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$bundle" >/dev/null
REQUESTS="${REQUESTS:-40}"
bash scripts/with-server.sh "$bundle" --threads 1 -- bash -c "
  for B in 16 64 400; do \"$LPS\" client --plans \$B --horizon 16 --requests $REQUESTS; done"

#!/usr/bin/env bash
# Put lps between a robot's openpi client and a real openpi policy server.
#   examples/openpi_proxy.sh ws://GPU_HOST:8000 127.0.0.1:50051
# The robot then connects to ws://THIS_HOST:8001 instead of the policy server. Camera mapping:
# LPS_CAMERA=path/in/the/openpi/observation (edit to match your policy's observation keys).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
PYTHONPATH="$here/src${PYTHONPATH:+:$PYTHONPATH}" exec "${PYTHON:-python3}" -m lps_client.openpi_proxy \
  --openpi "${1:?ws://openpi-host:port}" --lps "${2:-127.0.0.1:50051}" --listen 0.0.0.0:8001 --samples 16 \
  --camera agentview_image=observation/exterior_image_1_left --camera robot0_eye_in_hand_image=observation/wrist_image_left

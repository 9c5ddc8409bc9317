#!/usr/bin/env bash
# The main job: serve the bundled default model and steer with it from a client loop.
#
# Until a trained bundle exists the default is an UNTRAINED `small` bundle (random weights;
# the chosen plans mean nothing), written by `lps init` into target/default-bundle.
# Starts `lps serve` on free loopback ports, runs 20 Steer calls of 400 plans x 16 steps on
# fresh observations, printing each step's chosen plan, score and latency, then stops the
# server with SIGTERM (it drains and exits 0).
set -euo pipefail
cd "$(dirname "$0")/.."
LPS=./target/release/lps
BUNDLE="${BUNDLE:-target/default-bundle}"
PRESET="${PRESET:-small}"
if [ ! -f "$BUNDLE/config.json" ]; then
  "$LPS" init --preset "$PRESET" --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$BUNDLE"
fi
"$LPS" inspect "$BUNDLE"
LPS_SHOW_SERVER_LOG=1 bash scripts/with-server.sh "$BUNDLE" --threads 1 -- \
  "$LPS" client --plans 400 --requests 20 --print-steps

#!/usr/bin/env bash
# The main job: serve the bundled default model and steer with it from a client loop.
#
# The default is the trained `small` Panda Lift bundle in bundles/lift-panda-small (a 3.5 M
# parameter world model trained from scratch on 50 scripted Panda demos, robust value head from
# a 3-demo Diffusion Policy's samples; made by bench/robosuite/train_small.sh, see
# bundles/README.md and its training record). BUNDLE=DIR serves
# another; if the default is missing, an UNTRAINED `small` bundle (random weights; the chosen
# plans mean nothing) is written by `lps init` into target/default-bundle.
#
# Starts `lps serve` on free loopback ports and runs 20 Steer calls of 400 plans x 16 steps,
# printing each step's chosen plan, score and latency, then stops the server with SIGTERM (it
# drains and exits 0). The observations are the real frames of ../shared/data's Panda Lift
# demos (OBSERVATIONS=FILE for another robomimic file; none there = synthetic noise images),
# each request holding the demonstrated action chunk among 399 perturbed copies, and the client
# reports where the model ranked the demonstrated one.
set -euo pipefail
cd "$(dirname "$0")/.."
LPS=./target/release/lps
BUNDLE="${BUNDLE:-bundles/lift-panda-small}"
OBSERVATIONS="${OBSERVATIONS:-../shared/data/robosuite/lift_panda_5.hdf5}"
if [ ! -f "$BUNDLE/config.json" ]; then
  echo "no bundle at $BUNDLE: using an UNTRAINED small bundle in target/default-bundle" >&2
  BUNDLE=target/default-bundle
  [ -f "$BUNDLE/config.json" ] || "$LPS" init --preset small --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$BUNDLE"
fi
observe=()
if [ -f "$OBSERVATIONS" ]; then
  observe=(--observations "$OBSERVATIONS")
else
  echo "no dataset at $OBSERVATIONS: sending synthetic observations" >&2
fi
"$LPS" inspect "$BUNDLE"
LPS_SHOW_SERVER_LOG=1 bash scripts/with-server.sh "$BUNDLE" --threads 1 -- \
  "$LPS" client --plans 400 --requests 20 --print-steps "${observe[@]}"

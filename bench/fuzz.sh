#!/usr/bin/env bash
# Fuzzes the service's hostile-input paths with libFuzzer (cargo fuzz) for a fixed budget each:
#   decode_request: proto bytes -> Score/Steer request -> the server's validation
#   bundle_config:  config.json bytes -> a validated bundle config
# and prints executions and findings per target. Needs a nightly toolchain (cargo fuzz's
# instrumentation flags); not part of CI (the bounded proptest of the same path is).
# Usage: bench/fuzz.sh [seconds per target, default 60]
set -euo pipefail
cd "$(dirname "$0")/.."
budget=${1:-60}
eval "$(bash scripts/setup.sh)"
command -v cargo-fuzz >/dev/null 2>&1 || cargo install cargo-fuzz --locked
rustup toolchain list | grep -q nightly || rustup toolchain install nightly --profile minimal
export LD_LIBRARY_PATH="$LIBTORCH/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

# Seeds: a valid Steer request and a valid bundle config, so mutations start from real shapes.
mkdir -p fuzz/corpus/decode_request fuzz/corpus/bundle_config
PYTHONPATH=clients/python/src "$LPS_PYTHON" - <<'PY'
import numpy as np
from lps_client.convert import observation, plans_tensor
from lps_client._proto.lps.v1 import lps_pb2 as pb
images = {c: np.zeros((4, 4, 3), np.uint8) for c in ("agentview_image", "robot0_eye_in_hand_image")}
request = pb.SteerRequest(observation=observation(images), plans=plans_tensor(np.zeros((2, 3, 7), np.float32)))
open("fuzz/corpus/decode_request/valid_steer", "wb").write(request.SerializeToString())
PY
cargo build --release --locked -q
seed_bundle=$(mktemp -d)
./target/release/lps init --preset tiny --action-dim 7 --camera cam --out "$seed_bundle/b" >/dev/null
cp "$seed_bundle/b/config.json" fuzz/corpus/bundle_config/tiny
rm -rf "$seed_bundle"

cd fuzz
for target in decode_request bundle_config; do
  log=$(mktemp)
  set +e
  cargo +nightly fuzz run "$target" -s none --release -- -max_total_time="$budget" -rss_limit_mb=4096 -max_len=65536 -print_final_stats=1 >"$log" 2>&1
  status=$?
  set -e
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || true)
  done_line=$(grep -E '^#[0-9]+\s+DONE' "$log" | tail -1 || true)
  crashes=$(ls artifacts/"$target" 2>/dev/null | wc -l)
  echo "fuzz $target: ${budget}s, exit $status, executions ${execs:-?}, ${done_line:-no DONE line}, artifacts (crashes/OOMs/timeouts) $crashes"
  [ "$status" -eq 0 ] || tail -40 "$log"
  rm -f "$log"
done

#!/usr/bin/env bash
# Throughput and latency with dynamic batching on and off, side by side in one run.
# `small` preset, H = 16, C in {1, 4, 16} concurrent clients x B in {16, 64} plans, REQUESTS
# Steer calls per client. Modes:
#   off      --max-batch-plans B (one request per model call)
#   on       --max-batch-plans 1024 --max-batch-delay-ms 0 (whatever queued while the model ran)
#   on+2ms   --max-batch-plans 1024 --max-batch-delay-ms 2 (the oldest waits up to 2 ms for company)
# Prints a Markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
LPS=./target/release/lps
bundle=target/bench-small
[ -f "$bundle/config.json" ] || "$LPS" init --preset small --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$bundle" >/dev/null
REQUESTS="${REQUESTS:-30}"
echo "| C | B | mode | ok | errors | req/s | plans/s | p50 ms | p95 ms | p99 ms | model p50 ms | queue p50 ms | mean requests/batch |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
for B in 16 64; do
  for C in 1 4 16; do
    for mode in off on on+2ms; do
      case "$mode" in
        off) flags=(--max-batch-plans "$B" --max-batch-delay-ms 0) ;;
        on) flags=(--max-batch-plans 1024 --max-batch-delay-ms 0) ;;
        on+2ms) flags=(--max-batch-plans 1024 --max-batch-delay-ms 2) ;;
      esac
      json="$(bash scripts/with-server.sh "$bundle" --threads 1 --max-queued-requests 1024 "${flags[@]}" -- \
        "$LPS" client --plans "$B" --horizon 16 --requests "$REQUESTS" --concurrency "$C" --json 2>/dev/null | tail -n 1)"
      python3 - "$mode" "$json" <<'PY'
import json, sys
mode, r = sys.argv[1], json.loads(sys.argv[2])
errors = sum(r["errors"].values())
print(f"| {r['concurrency']} | {r['plans']} | {mode} | {r['ok']} | {errors} | {r['requests_per_second']:.1f} | {r['plans_per_second']:.0f} | "
      f"{r['p50_ms']:.1f} | {r['p95_ms']:.1f} | {r['p99_ms']:.1f} | {r['model_p50_ms']:.1f} | {r['queue_p50_ms']:.2f} | {r['mean_batch_requests']:.2f} |")
PY
    done
  done
done

#!/usr/bin/env bash
# Runs a command against a temporary `lps serve`.
#   scripts/with-server.sh BUNDLE [serve flags...] -- COMMAND [ARGS...]
# The server binds free loopback ports; COMMAND sees LPS_CLIENT_ADDR (the gRPC URL, which
# `lps client` reads), LPS_METRICS_URL and LPS_SERVER_PID, and LPS_CLIENT_ADDRS: the gRPC URLs of
# every server of nested calls, outermost first, space-separated (an ensemble:
# `with-server.sh A -- scripts/with-server.sh B -- CMD`). The server is stopped with SIGTERM afterwards and
# its log printed to stderr when LPS_SHOW_SERVER_LOG=1. Exits with COMMAND's status, or the
# server's if COMMAND succeeded and the server did not exit 0.
set -euo pipefail
LPS="${LPS:-./target/release/lps}"
bundle="$1"; shift
serve_args=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do serve_args+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
work="$(mktemp -d)"
"$LPS" serve --model "$bundle" --addr 127.0.0.1:0 --metrics-addr 127.0.0.1:0 --ready-file "$work/ready.json" "${serve_args[@]}" 2> "$work/server.log" &
pid=$!
trap 'kill -TERM $pid 2>/dev/null || true; rm -rf "$work"' EXIT
for _ in $(seq 1 1200); do
  [ -f "$work/ready.json" ] && break
  kill -0 "$pid" 2>/dev/null || { cat "$work/server.log" >&2; echo "lps serve died" >&2; exit 1; }
  sleep 0.05
done
export LPS_CLIENT_ADDR="http://$(sed -E 's/.*"grpc":"([^"]+)".*/\1/' "$work/ready.json")"
export LPS_CLIENT_ADDRS="${LPS_CLIENT_ADDRS:+$LPS_CLIENT_ADDRS }$LPS_CLIENT_ADDR"
export LPS_METRICS_URL="http://$(sed -E 's/.*"metrics":"([^"]+)".*/\1/' "$work/ready.json")/metrics"
export LPS_SERVER_PID="$pid"
echo "lps serve (pid $pid) on $LPS_CLIENT_ADDR, metrics at $LPS_METRICS_URL" >&2
status=0
"$@" || status=$?
kill -TERM "$pid"
server_status=0
wait "$pid" || server_status=$?
trap 'rm -rf "$work"' EXIT
if [ "${LPS_SHOW_SERVER_LOG:-0}" = 1 ]; then echo "--- server log ---" >&2; cat "$work/server.log" >&2; fi
echo "lps serve exited with status $server_status" >&2
[ "$status" -ne 0 ] && exit "$status"
exit "$server_status"

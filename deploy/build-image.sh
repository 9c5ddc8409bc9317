#!/usr/bin/env bash
# Builds and checks the lps container image on a machine with podman and no registry access:
#   1. builds lps on the host (scripts/setup.sh + cargo build --release);
#   2. makes a Debian bookworm base with debootstrap (from Debian's mirror) and `podman import`s it
#      as lps-base:bookworm (once; cached in target/image);
#   3. builds lps:latest from deploy/Dockerfile.runtime (the binary + libtorch's libraries, a
#      non-root user, health check, SIGTERM as the stop signal);
#   4. runs it with a bundle mounted read-only, checks grpc health and a real Steer from the
#      host, then `podman stop`s it (SIGTERM) and checks it drained and exited 0.
# Elsewhere `docker build -f deploy/Dockerfile .` does the whole build in containers instead.
set -euo pipefail
cd "$(dirname "$0")/.."
eval "$(bash scripts/setup.sh)"
command -v podman >/dev/null && command -v debootstrap >/dev/null || { apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q podman debootstrap runc; }
cargo build --release --locked
PODMAN=(podman --cgroup-manager cgroupfs --runtime /usr/sbin/runc)
work=target/image
mkdir -p "$work"
if ! "${PODMAN[@]}" image exists lps-base:bookworm; then
  if [ ! -f "$work/rootfs/.complete" ]; then
    rm -rf "$work/rootfs"
    debootstrap --variant=minbase --include=libgomp1,libhdf5-103-1,ca-certificates bookworm "$work/rootfs" http://deb.debian.org/debian
    touch "$work/rootfs/.complete"
  fi
  tar -C "$work/rootfs" --exclude=./.complete -c . | "${PODMAN[@]}" import - lps-base:bookworm
fi
ctx="$work/context"
rm -rf "$ctx" && mkdir -p "$ctx/lib"
cp target/release/lps "$ctx/lps"
cp -a "$LIBTORCH/lib/." "$ctx/lib/"
"${PODMAN[@]}" build --format docker --ulimit nofile=1024:1024 -f deploy/Dockerfile.runtime -t lps:latest "$ctx"

bundle="$work/bundle"
[ -f "$bundle/config.json" ] || ./target/release/lps init --preset tiny --action-dim 7 --camera agentview_image --camera robot0_eye_in_hand_image --out "$bundle"
chmod -R a+rX "$bundle"
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
metrics=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
name="lps-check-$$"
"${PODMAN[@]}" run -d --name "$name" --network host --ulimit nofile=1024:1024 --ulimit nproc=4096:4096 -v "$PWD/$bundle:/models/bundle:ro" lps:latest \
  serve --model /models/bundle --addr "127.0.0.1:$port" --metrics-addr "127.0.0.1:$metrics" >/dev/null
trap '"${PODMAN[@]}" rm -f "$name" >/dev/null 2>&1 || true' EXIT
for _ in $(seq 1 100); do ./target/release/lps health --addr "http://127.0.0.1:$port" >/dev/null 2>&1 && break; sleep 0.2; done
./target/release/lps health --addr "http://127.0.0.1:$port"
./target/release/lps client --addr "http://127.0.0.1:$port" --plans 64 --requests 5
"${PODMAN[@]}" exec "$name" /opt/lps/bin/lps health --addr "http://127.0.0.1:$port"
"${PODMAN[@]}" stop -t 30 "$name" >/dev/null
code=$("${PODMAN[@]}" inspect -f '{{.State.ExitCode}}' "$name")
user=$("${PODMAN[@]}" inspect -f '{{.Config.User}}' lps:latest)
"${PODMAN[@]}" logs "$name" 2>&1 | tail -n 3
echo "container ran as user $user, exited with $code after SIGTERM"
[ "$code" = 0 ]

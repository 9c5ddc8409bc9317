#!/usr/bin/env bash
# Builds and checks the lps container image on a machine with podman and no registry access:
#   1. builds lps on the host (scripts/setup.sh + cargo build --release);
#   2. makes a Debian bookworm base with debootstrap (from Debian's mirror) and `podman import`s it
#      as lps-base:bookworm (once; cached in target/image);
#   3. builds lps:latest from deploy/Dockerfile.runtime (the binary + libtorch's libraries, a
#      non-root user, health check, SIGTERM as the stop signal);
#   4. runs its default command (secure by default) with a bundle mounted read-only and fresh
#      secrets at /run/secrets (a CA and a server certificate for 127.0.0.1, the robots' token,
#      a separate scraper token): health on the plaintext health-only port, a real Steer over TLS
#      with the token, the same Steer refused without it, /metrics refused without the scraper
#      token and served with it; then `podman stop`s it (SIGTERM) and checks it drained and
#      exited 0.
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
# Fresh secrets: a CA, a server certificate for 127.0.0.1 signed by it, two tokens.
secrets="$work/secrets"
rm -rf "$secrets" && mkdir -p "$secrets"
openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj "/CN=lps check CA" -keyout "$secrets/ca.key" -out "$secrets/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=127.0.0.1" -keyout "$secrets/lps_tls_key" -out "$secrets/server.csr" 2>/dev/null
printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n' > "$secrets/ext"
openssl x509 -req -in "$secrets/server.csr" -CA "$secrets/ca.pem" -CAkey "$secrets/ca.key" -CAcreateserial -days 2 -extfile "$secrets/ext" -out "$secrets/lps_tls_cert" 2>/dev/null
robot_token=$(openssl rand -hex 16); scraper_token=$(openssl rand -hex 16)
echo "$robot_token" > "$secrets/lps_tokens"
echo "$scraper_token" > "$secrets/lps_metrics_token"
chmod a+r "$secrets"/*
name="lps-check-$$"
# The image's own command: TLS + tokens on 50051, /metrics with its token on 9464, health on 50052.
"${PODMAN[@]}" run -d --name "$name" --network host --ulimit nofile=1024:1024 --ulimit nproc=4096:4096 \
  -v "$PWD/$bundle:/models/bundle:ro" -v "$PWD/$secrets:/run/secrets:ro" lps:latest >/dev/null
trap '"${PODMAN[@]}" rm -f "$name" >/dev/null 2>&1 || true' EXIT
for _ in $(seq 1 100); do ./target/release/lps health --addr http://127.0.0.1:50052 >/dev/null 2>&1 && break; sleep 0.2; done
./target/release/lps health --addr http://127.0.0.1:50052
LPS_TOKEN="$robot_token" ./target/release/lps client --addr https://127.0.0.1:50051 --tls-ca "$secrets/ca.pem" --plans 64 --requests 5
if ./target/release/lps client --addr https://127.0.0.1:50051 --tls-ca "$secrets/ca.pem" --plans 4 --requests 1 >/dev/null 2>&1; then
  echo "a Steer without the token was served" >&2; exit 1
fi
echo "a Steer without the token was refused"
[ "$(curl -s -o /dev/null -w '%{http_code}' http://127.0.0.1:9464/metrics)" = 401 ] || { echo "/metrics answered without the scraper token" >&2; exit 1; }
[ "$(curl -s -o /dev/null -w '%{http_code}' -H "Authorization: Bearer $robot_token" http://127.0.0.1:9464/metrics)" = 401 ] || { echo "/metrics opened with a robot's token" >&2; exit 1; }
curl -sf -H "Authorization: Bearer $scraper_token" http://127.0.0.1:9464/metrics | grep '^lps_requests_total{method="Steer",status="Ok"}'
"${PODMAN[@]}" exec "$name" /opt/lps/bin/lps health --addr http://127.0.0.1:50052
"${PODMAN[@]}" stop -t 30 "$name" >/dev/null
code=$("${PODMAN[@]}" inspect -f '{{.State.ExitCode}}' "$name")
user=$("${PODMAN[@]}" inspect -f '{{.Config.User}}' lps:latest)
"${PODMAN[@]}" logs "$name" 2>&1 | tail -n 3
echo "container ran as user $user, exited with $code after SIGTERM"
[ "$code" = 0 ]

#!/usr/bin/env bash
# Idempotent set-up for a fresh machine of this project's kind (Debian 12, x86_64, no GPU).
#
# Installs what building and testing lps needs and nothing else:
#   * Debian packages: patchelf (to make libtorch CPU-only), libhdf5-dev + pkg-config
#     (robomimic datasets), python3-venv (the Python client's tests), prometheus (+ promtool:
#     the dashboard and rules tests run a real Prometheus), openssl (the Python TLS test makes
#     its certificates with it).
#   * A CPU-only libtorch 2.13.0 (what tch 0.26 is built against), assembled from PyPI wheels
#     into $LPS_DEPS/libtorch-2.13.0-cpu (default ~/.cache/lps). Only the CPU libraries are
#     taken; libtorch.so's dependency on libtorch_cuda.so is removed, so torch-sys links CPU only.
#   * A Python venv in $LPS_DEPS/venv with pinned grpcio/grpcio-tools/numpy/h5py/pytest, for
#     the tests (they put clients/python/src on PYTHONPATH)
#     that drive the server from Python.
#   * A second venv, $LPS_DEPS/openpi-venv, with PyPI's openpi-client 0.1.2 (the real openpi
#     robot client the proxy's tests drive; it needs numpy < 2).
#   * With --lerobot (the tests do it): a third venv, $LPS_DEPS/lerobot-venv, with PyPI's
#     lerobot 0.4.4 (it wants torch < 2.11: torch 2.10 with its CUDA wheels, ~8 GB, ~5 min on
#     first use), plus the client's grpcio and protobuf (installed over lerobot's protobuf 6:
#     only wandb, which steering does not import, declares protobuf < 7), and h5py for the
#     LeRobot dataset converter (lps_client.lerobot_dataset).
#   * protoc comes from the protoc-bin-vendored crate at build time; nothing to install.
#
# A second run finds everything in place and does nothing. Prints `export LIBTORCH=...` lines
# for `eval`; see the Makefile.
set -euo pipefail

TORCH_VERSION=2.13.0
DEPS="${LPS_DEPS:-$HOME/.cache/lps}"
LIBTORCH_DIR="$DEPS/libtorch-${TORCH_VERSION}-cpu"

log() { echo "[setup] $*" >&2; }

need_apt=()
command -v patchelf >/dev/null 2>&1 || need_apt+=(patchelf)
pkg-config --exists hdf5 2>/dev/null || need_apt+=(libhdf5-dev pkg-config)
command -v unzip >/dev/null 2>&1 || need_apt+=(unzip)
python3 -c 'import ensurepip, venv' 2>/dev/null || need_apt+=(python3-venv)
command -v prometheus >/dev/null 2>&1 || need_apt+=(prometheus)
command -v openssl >/dev/null 2>&1 || need_apt+=(openssl)
if [ ${#need_apt[@]} -gt 0 ]; then
  log "installing Debian packages: ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >&2
  apt-get install -y -q --no-install-recommends "${need_apt[@]}" >&2
fi

if [ ! -f "$LIBTORCH_DIR/.complete" ]; then
  log "assembling CPU-only libtorch $TORCH_VERSION in $LIBTORCH_DIR"
  wheels="$DEPS/wheels"
  mkdir -p "$wheels"
  pip download -q --no-deps -d "$wheels" "torch==$TORCH_VERSION" \
    nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85 >&2
  tmp="$(mktemp -d "$DEPS/libtorch.XXXXXX")"
  trap 'rm -rf "$tmp"' EXIT
  torch_whl="$(ls "$wheels"/torch-"$TORCH_VERSION"-*.whl | head -n1)"
  unzip -q "$torch_whl" 'torch/include/*' 'torch/share/*' 'torch/lib/libc10.so' \
    'torch/lib/libtorch_cpu.so' 'torch/lib/libtorch.so' 'torch/lib/libshm.so' \
    'torch/lib/libgomp*' -d "$tmp/whl" >&2
  mkdir -p "$tmp/libtorch/lib"
  mv "$tmp/whl/torch/include" "$tmp/whl/torch/share" "$tmp/libtorch/"
  mv "$tmp/whl/torch/lib/"* "$tmp/libtorch/lib/"
  for w in "$wheels"/nvidia_cuda_runtime-*.whl "$wheels"/nvidia_cuda_cupti-*.whl; do
    unzip -q -o "$w" -d "$tmp/nv" >&2
  done
  find "$tmp/nv" \( -name 'libcudart.so.13*' -o -name 'libcupti.so.13*' \) -exec cp {} "$tmp/libtorch/lib/" \;
  # libgomp ships with a hashed name in the wheel; expose the soname the libraries ask for.
  if [ ! -e "$tmp/libtorch/lib/libgomp.so.1" ]; then
    gomp="$(ls "$tmp/libtorch/lib"/libgomp*.so* | head -n1)"
    ln -s "$(basename "$gomp")" "$tmp/libtorch/lib/libgomp.so.1"
  fi
  patchelf --remove-needed libtorch_cuda.so "$tmp/libtorch/lib/libtorch.so"
  rm -rf "$LIBTORCH_DIR"
  mv "$tmp/libtorch" "$LIBTORCH_DIR"
  touch "$LIBTORCH_DIR/.complete"
  log "libtorch ready ($(du -sh "$LIBTORCH_DIR" | cut -f1))"
fi

# venv DIR WHAT REQUIREMENTS: (re)creates the venv DIR with exactly REQUIREMENTS, unless it
# already holds them (recorded in DIR/.requirements).
# OVERRIDES, if given, are installed after REQUIREMENTS without their dependencies.
venv() {
  local dir="$1" what="$2" requirements="$3" overrides="${4:-}"
  local record="$requirements${overrides:+ $overrides}"
  if [ "$(cat "$dir/.requirements" 2>/dev/null)" != "$record" ]; then
    log "creating the $what venv $dir ($requirements${overrides:+; then $overrides})"
    rm -rf "$dir"
    python3 -m venv "$dir" >&2
    "$dir/bin/pip" install -q $requirements >&2
    [ -z "$overrides" ] || "$dir/bin/pip" install -q --no-deps $overrides >&2
    echo "$record" > "$dir/.requirements"
  fi
}

# Python for the client tests: grpcio (the real Python client stack) in a venv of our own.
VENV="$DEPS/venv"
PY_REQUIREMENTS="grpcio==1.86.0 grpcio-tools==1.86.0 grpcio-reflection==1.85.1 numpy==2.4.6 h5py==3.16.0 pytest==9.2.0 websockets==17.4 msgpack==1.2.4 kubernetes-validate==1.37.0"
venv "$VENV" Python "$PY_REQUIREMENTS"
# openpi's real robot-side client for the proxy's tests, in a venv of its own: openpi-client
# 0.1.2 pins numpy < 2 (the main venv has numpy 2), and imports typing_extensions without
# declaring it, so that is pinned here too.
OPENPI_VENV="$DEPS/openpi-venv"
OPENPI_REQUIREMENTS="openpi-client==0.1.2 numpy==1.26.4 websockets==15.0.1 msgpack==1.1.1 dm-tree==0.1.9 pillow==11.3.0 typing_extensions==4.15.0"
venv "$OPENPI_VENV" "openpi client" "$OPENPI_REQUIREMENTS"
if [ "${1:-}" = --lerobot ]; then
  LEROBOT_VENV="$DEPS/lerobot-venv"
  venv "$LEROBOT_VENV" LeRobot "lerobot==0.4.4" "grpcio==1.86.0 protobuf==7.37.0 h5py==3.16.0"
  echo "export LPS_LEROBOT_PYTHON=$LEROBOT_VENV/bin/python"
fi
echo "export LIBTORCH=$LIBTORCH_DIR"
echo "export LPS_OPENPI_PYTHON=$OPENPI_VENV/bin/python"
echo "export LPS_PYTHON=$VENV/bin/python"
echo "export LD_LIBRARY_PATH=$LIBTORCH_DIR/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"

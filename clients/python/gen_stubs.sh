#!/usr/bin/env bash
# Regenerates the committed gRPC stubs from ../../proto with the pinned grpcio-tools.
# CI checks that running this changes nothing (tests/test_stubs.py).
set -euo pipefail
cd "$(dirname "$0")"
PY="${LPS_PYTHON:-python3}"
"$PY" -c 'import grpc_tools, sys; v = __import__("importlib.metadata").metadata.version("grpcio-tools"); sys.exit(0 if v == "1.86.0" else f"grpcio-tools {v}; the stubs are pinned to 1.86.0")'
out=src/lps_client/_proto
rm -rf "$out/lps"
"$PY" -m grpc_tools.protoc -I ../../proto --python_out="$out" --grpc_python_out="$out" lps/v1/lps.proto
sed -i 's/^from lps\.v1 import lps_pb2/from lps_client._proto.lps.v1 import lps_pb2/' "$out/lps/v1/lps_pb2_grpc.py"
touch "$out/lps/__init__.py" "$out/lps/v1/__init__.py"

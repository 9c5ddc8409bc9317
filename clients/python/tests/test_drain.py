"""Drain as load balancers see it, on the real binary: after SIGTERM, health turns NOT_SERVING
while Steer still answers for --drain-delay-s, then a health Watch stream ends cleanly (OK, not
cut off), the listener closes, and the process exits 0."""

import json
import signal
import subprocess
import time

import grpc
import numpy as np

from conftest import CAMERAS, LPS
from lps_client import Client

SERVING, NOT_SERVING = b"\x08\x01", b"\x08\x02"  # grpc.health.v1.HealthCheckResponse.status


def test_sigterm_reports_not_serving_keeps_serving_for_the_delay_then_ends_watch_streams(bundle, tmp_path):
    ready = tmp_path / "ready.json"
    delay = 1.5
    proc = subprocess.Popen([LPS, "serve", "--model", str(bundle), "--addr", "127.0.0.1:0", "--metrics-addr", "127.0.0.1:0", "--ready-file", str(ready), "--drain-delay-s", str(delay)], stderr=open(tmp_path / "server.log", "w"))
    try:
        deadline = time.time() + 30
        while not ready.exists():
            assert proc.poll() is None and time.time() < deadline, "lps serve did not bind"
            time.sleep(0.02)
        address = json.loads(ready.read_text())["grpc"]
        rng = np.random.default_rng(0)
        images = {c: rng.integers(0, 256, (20, 20, 3), dtype=np.uint8) for c in CAMERAS}
        plans = rng.uniform(-1, 1, (8, 16, 7)).astype(np.float32)
        with grpc.insecure_channel(address) as channel, Client(address) as client:
            client.steer(images, plans)  # the model is loaded and SERVING
            watch = channel.unary_stream("/grpc.health.v1.Health/Watch", request_serializer=lambda b: b, response_deserializer=lambda b: b)
            updates = watch(b"", timeout=30)  # service "": the whole server
            assert next(updates) == SERVING
            proc.send_signal(signal.SIGTERM)
            signalled = time.monotonic()
            assert next(updates) == NOT_SERVING
            steered = client.steer(images, plans)  # still answered during the drain delay
            assert time.monotonic() - signalled < delay, "the Steer must land inside the delay"
            assert steered.best_plan.shape == (16, 7)
            rest = list(updates)  # ends without an error once the delay is over
            assert time.monotonic() - signalled >= delay * 0.9
            assert rest == [] or all(r == NOT_SERVING for r in rest)
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()

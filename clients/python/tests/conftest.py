"""Fixtures: the real lps binary serving a fresh tiny bundle on 127.0.0.1 (port 0)."""

import contextlib
import json
import os
import pathlib
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "clients" / "python" / "src"))
LPS = os.environ.get("LPS_BIN", str(ROOT / "target" / "release" / "lps"))
CAMERAS = ["agentview_image", "robot0_eye_in_hand_image"]


def lps(*args: str) -> str:
    done = subprocess.run([LPS, *args], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.fixture(scope="session")
def bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    lps("init", "--preset", "tiny", "--action-dim", "7", "--camera", CAMERAS[0], "--camera", CAMERAS[1], "--out", str(out))
    return out


@contextlib.contextmanager
def start_server(bundle, work, *flags):
    """Runs `lps serve` on `bundle` with `flags`; yields its gRPC address; SIGTERMs it after."""
    ready = work / "ready.json"
    log = open(work / "server.log", "w")
    proc = subprocess.Popen([LPS, "serve", "--model", str(bundle), "--addr", "127.0.0.1:0", "--metrics-addr", "127.0.0.1:0", "--ready-file", str(ready), *flags], stderr=log)
    deadline = time.time() + 30
    while not ready.exists():
        assert proc.poll() is None, "lps serve died"
        assert time.time() < deadline, "lps serve did not bind"
        time.sleep(0.02)
    try:
        yield json.loads(ready.read_text())["grpc"]
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0


@pytest.fixture(scope="session")
def server(bundle, tmp_path_factory):
    with start_server(bundle, tmp_path_factory.mktemp("server")) as address:
        yield address

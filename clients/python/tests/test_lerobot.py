"""Steering a real LeRobot Diffusion Policy (PyPI ``lerobot`` 0.4.4, in its own venv:
``LPS_LEROBOT_PYTHON``, made by ``scripts/setup.sh --lerobot``) through the real lps binary:
K samples drawn in one batched call are distinct, and the steered plan is lps's argmax of
exactly those samples (``lerobot_steering.py`` checks both and prints the step timings)."""

import json
import os
import pathlib
import subprocess

HERE = pathlib.Path(__file__).resolve().parent


def test_a_lerobot_diffusion_policy_is_steered_with_k_samples_from_one_batched_call(server):
    python = os.environ.get("LPS_LEROBOT_PYTHON")
    assert python and os.path.exists(python), "LPS_LEROBOT_PYTHON (the venv with PyPI's lerobot, made by scripts/setup.sh --lerobot) is not set"
    done = subprocess.run([python, str(HERE / "lerobot_steering.py"), server, "--steps", "1"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    line = json.loads(done.stdout.strip().splitlines()[-1])
    assert line["kind"] == "lerobot_batched_sampling" and line["k"] == 16
    print(line)

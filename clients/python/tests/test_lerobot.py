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


def test_a_dataset_the_real_lerobot_wrote_converts_and_finetunes_a_bundle(tmp_path):
    """PyPI's lerobot writes parquet + mp4; lps_client.lerobot_dataset converts it (through
    lerobot's own reader) into the robomimic layout: same episodes, actions, proprioception
    slice, rewards and dones, frames close to what was encoded (AV1 is lossy); lps finetune then
    trains a bundle on it from scratch."""
    import h5py
    import numpy as np

    from conftest import CAMERAS, lps

    python = os.environ.get("LPS_LEROBOT_PYTHON")
    assert python and os.path.exists(python), "LPS_LEROBOT_PYTHON (the venv with PyPI's lerobot, made by scripts/setup.sh --lerobot) is not set"
    done = subprocess.run([python, str(HERE / "lerobot_dataset_roundtrip.py"), str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    line = json.loads(done.stdout.strip().splitlines()[-1])
    assert line["kind"] == "lerobot_conversion" and line["episodes"] == 3 and line["frames"] == 60
    assert line["rewards_from"] == "next.reward"
    actions, states = np.array(line["actions"], np.float32), np.array(line["states"], np.float32)
    with h5py.File(tmp_path / "converted.hdf5") as f:
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
        for e in range(3):
            demo = f["data"][f"demo_{e}"]
            np.testing.assert_array_equal(demo["actions"][()], actions[e * 20:(e + 1) * 20])
            np.testing.assert_array_equal(demo["obs/robot0_eef_pos"][()], states[e * 20:(e + 1) * 20, :3])
            assert demo["rewards"][()].tolist() == [0.0] * 19 + [1.0]
            assert demo["dones"][()].tolist() == [0.0] * 19 + [1.0]
            frames = demo[f"obs/{CAMERAS[0]}"][()]
            assert frames.shape == (20, 32, 32, 3) and frames.dtype == np.uint8
            # The bright square is where it was drawn, after AV1 round trip.
            t = 5
            x = (t + 4 * e) % 24
            assert frames[t, 8:16, x:x + 8].mean() > 150 and frames[t, 24:, :].mean() < 80
    out = tmp_path / "bundle"
    lps("finetune", "--data", str(tmp_path / "converted.hdf5"), "--from-scratch", "--preset", "tiny", "--camera", CAMERAS[0],
        "--camera", CAMERAS[1], "--image-size", "16", "--action-dim", "7", "--out", str(out), "--steps", "2", "--batch", "2", "--seq-len", "8",
        "--threads", "1")
    assert (out / "model.safetensors").exists()

"""The chunk-end references (bench/robosuite/chunk_reference.py) on labels with known answers."""

import json
import pathlib
import subprocess
import sys

import h5py
import numpy as np
import pytest

HERE = pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"
sys.path.insert(0, str(HERE))
import chunk_reference  # noqa: E402


def write_labels(path, states, task="Lift", chunk_end=True, runs=None):
    """A label file; `states`: per state (distance of each candidate's gripper from the cube where
    its chunk ends, chunk-end shaped reward, success); `runs`: per state `[C, R]` success_runs."""
    with h5py.File(path, "w") as f:
        f.attrs.update({"task": task, "robot": "Panda", "seed": 1, "candidates": len(states[0][0])})
        for k, (distance, reward, success) in enumerate(states):
            c = len(distance)
            g = f.create_group(f"states/state_{k:05d}")
            g.create_dataset("images/cam", data=np.zeros((4, 4, 3), np.uint8))
            g.create_dataset("plans", data=np.zeros((c, 2, 1), np.float32))
            g.create_dataset("success", data=np.asarray(success, np.int8))
            g.create_dataset("shaped", data=np.zeros(c, np.float32))
            g.create_dataset("chunk_shaped", data=np.asarray(reward, np.float32))
            if runs is not None:
                g.create_dataset("success_runs", data=np.asarray(runs[k], np.int8))
            if chunk_end:
                eef = np.zeros((c, 3), np.float32)
                cube = np.c_[np.asarray(distance), np.zeros(c), np.full(c, 0.82)].astype(np.float32)
                g.create_dataset("chunk_end/robot0_eef_pos", data=eef)
                g.create_dataset("chunk_end/cube_pos", data=cube)
                g.create_dataset("chunk_end/robot0_gripper_qpos", data=np.full((c, 2), 0.02, np.float32))
    return str(path)


def states(rng, n, near_succeeds=True):
    """`n` states of 6 candidates: success where the gripper ends near the cube (or far, with
    `near_succeeds=False`); the shaped reward falls with the distance in both."""
    out = []
    for _ in range(n):
        distance = rng.permutation(np.linspace(0.01, 0.11, 6))
        success = (distance < 0.05) if near_succeeds else (distance > 0.05)
        out.append((distance, -distance, success.astype(int)))
    return out


def run(*args):
    return subprocess.run([sys.executable, str(HERE / "chunk_reference.py"), *args], capture_output=True, text=True)


def test_the_shaped_reference_and_the_probe_find_a_success_the_positions_decide(tmp_path):
    rng = np.random.default_rng(0)
    fit = write_labels(tmp_path / "fit.hdf5", states(rng, 10))
    labels = write_labels(tmp_path / "labels.hdf5", states(rng, 8))
    out = tmp_path / "out.jsonl"
    done = run("--labels", labels, "--fit", fit, "--out", str(out))
    assert done.returncode == 0, done.stderr
    refs = json.loads(out.read_text())["references"]
    assert refs["chunk-end shaped reward"]["auc"] == pytest.approx(1.0)
    assert refs["chunk-end probe"]["auc"] == pytest.approx(1.0)
    # Success is 2 of 6 at each state (0.01 and 0.03 from the cube): picking the best gains 66.7 points.
    assert refs["chunk-end probe"]["top1_minus_mean_points"] == pytest.approx(100 * (1 - 2 / 6), abs=1e-3)
    report = run("report", str(out))
    assert report.returncode == 0 and "| chunk-end probe | 8 (8) | 1.000" in report.stdout


def test_the_probe_learns_the_fit_seeds_direction_not_the_reward(tmp_path):
    # Far chunk ends succeed in both files: the shaped reward ranks backwards, and the probe,
    # which learns success from the fit file, ranks right.
    rng = np.random.default_rng(1)
    fit = write_labels(tmp_path / "fit.hdf5", states(rng, 10, near_succeeds=False))
    tasks, loaded = chunk_reference.load([write_labels(tmp_path / "labels.hdf5", states(rng, 8, near_succeeds=False))])
    refs = chunk_reference.references(loaded, chunk_reference.load([fit])[1])
    assert tasks == {"Lift"}
    assert refs["chunk-end shaped reward"]["auc"] == pytest.approx(0.0)
    assert refs["chunk-end probe"]["auc"] == pytest.approx(1.0)


def test_the_probe_learns_from_the_success_rate_over_continuations(tmp_path):
    # The fit file's first run says near chunk ends succeed; its four runs say far ones do 3
    # times in 4. The probe must follow the rate, which the scored file's labels agree with.
    rng = np.random.default_rng(4)
    near = states(rng, 10)
    runs = [np.stack([s, 1 - s, 1 - s, 1 - s], axis=1) for _, _, s in near]
    fit = write_labels(tmp_path / "fit.hdf5", near, runs=runs)
    _, loaded = chunk_reference.load([write_labels(tmp_path / "labels.hdf5", states(rng, 8, near_succeeds=False))])
    refs = chunk_reference.references(loaded, chunk_reference.load([fit])[1])
    assert refs["chunk-end probe"]["auc"] == pytest.approx(1.0)


def test_without_fit_files_only_the_shaped_reference_is_read(tmp_path):
    rng = np.random.default_rng(2)
    _, loaded = chunk_reference.load([write_labels(tmp_path / "labels.hdf5", states(rng, 4))])
    assert list(chunk_reference.references(loaded, [])) == ["chunk-end shaped reward"]


def test_refusals_name_what_is_wrong(tmp_path):
    rng = np.random.default_rng(3)
    labels = write_labels(tmp_path / "labels.hdf5", states(rng, 4))
    same = run("--labels", labels, "--fit", labels)
    assert same.returncode != 0 and "share" in same.stderr
    can = write_labels(tmp_path / "can.hdf5", states(rng, 4), task="PickPlaceCan")
    mixed = run("--labels", labels, "--fit", can)
    assert mixed.returncode != 0 and "mix tasks" in mixed.stderr
    bare = write_labels(tmp_path / "bare.hdf5", states(rng, 4), chunk_end=False)
    old = run("--labels", bare)
    assert old.returncode != 0 and "no chunk-end labels" in old.stderr
    all_succeed = [(d, r, np.ones(6, int)) for d, r, _ in states(rng, 4)]
    unmixed = run("--labels", labels, "--fit", write_labels(tmp_path / "unmixed.hdf5", all_succeed))
    assert unmixed.returncode != 0 and "no state with mixed outcomes" in unmixed.stderr

"""picks.py: what a bundle's top pick looks like where its chunk ends, on labels with known answers."""

import json
import pathlib
import sys

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import picks  # noqa: E402


def write(tmp_path, states):
    """A label file and one bundle's scores: per state (gripper heights, cube heights, successes, scores)."""
    labels = tmp_path / "labels.hdf5"
    scores = {}
    with h5py.File(labels, "w") as f:
        f.attrs.update({"task": "Lift", "robot": "Panda", "seed": 1, "candidates": 4, "execute": 2})
        for k, (eef_z, cube_z, success, score) in enumerate(states):
            g = f.create_group(f"states/state_{k:05d}")
            g.create_dataset("images/cam", data=np.zeros((4, 4, 3), np.uint8))
            plans = np.zeros((4, 3, 7), np.float32)
            plans[:, :2, -1] = np.asarray(success, np.float32)[:, None]  # the successes close the gripper
            plans[:, 2, -1] = -5.0  # past the executed chunk: must not count
            g.create_dataset("plans", data=plans)
            g.create_dataset("success", data=np.asarray(success, np.int8))
            g.create_dataset("shaped", data=np.zeros(4, np.float32))
            g.create_dataset("chunk_shaped", data=np.zeros(4, np.float32))
            g.create_dataset("chunk_end/robot0_eef_pos", data=np.c_[np.zeros((4, 2)), eef_z].astype(np.float32))
            g.create_dataset("chunk_end/cube_pos", data=np.c_[np.zeros((4, 2)), cube_z].astype(np.float32))
            g.create_dataset("chunk_end/robot0_gripper_qpos", data=np.zeros((4, 2), np.float32))
            scores[f"labels.hdf5:state_{k:05d}"] = list(score)
    path = tmp_path / "scores.json"
    path.write_text(json.dumps({"bundle": "b", "labels": [str(labels)], "scores": scores}))
    return str(labels), str(path)


def test_the_top_pick_and_success_are_described_apart(tmp_path):
    # The bundle always picks the lowest gripper (candidate 0), which presses the cube down and
    # fails; the success is candidate 2, whose gripper stays a little higher and lifts the cube.
    eef = [0.80, 0.82, 0.81, 0.84]
    cube = [0.79, 0.80, 0.81, 0.80]
    mixed = (eef, cube, [0, 0, 1, 0], [4.0, 2.0, 3.0, 1.0])
    settled = (eef, cube, [0, 0, 0, 0], [4.0, 2.0, 3.0, 1.0])
    labels, scores = write(tmp_path, [mixed, mixed, settled])
    bundle, execute, states = picks.scored_states([labels], [scores])
    assert (bundle, execute) == ("b", 2)
    out = picks.describe(states, execute)
    assert out["mixed_states"] == 2
    height = out["features"]["object height"]
    assert height["top_minus_mean"]["mean"] == pytest.approx(0.79 - 0.80, abs=1e-5)
    assert height["success_minus_failure"]["mean"] == pytest.approx(0.81 - np.mean([0.79, 0.80, 0.80]), abs=1e-5)
    # Object minus gripper z of the top pick against the state's mean.
    rel = np.array(cube) - np.array(eef)
    assert out["features"]["object-gripper z"]["top_minus_mean"]["mean"] == pytest.approx(rel[0] - rel.mean(), abs=1e-5)
    # Only the executed part of the plan counts: the success's command minus the failures' is 1.
    assert out["features"][picks.GRIPPER_COMMAND]["success_minus_failure"]["mean"] == pytest.approx(1.0)
    assert out["features"][picks.GRIPPER_COMMAND]["top_minus_mean"]["mean"] == pytest.approx(-0.25)


def test_scores_must_cover_every_state_and_states_must_be_mixed(tmp_path):
    eef, cube = [0.80, 0.82, 0.81, 0.84], [0.79, 0.80, 0.81, 0.80]
    labels, scores = write(tmp_path, [(eef, cube, [0, 0, 0, 0], [1.0, 2.0, 3.0, 4.0])])
    _, execute, states = picks.scored_states([labels], [scores])
    with pytest.raises(ValueError, match="no state with mixed outcomes"):
        picks.describe(states, execute)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"bundle": "b", "labels": [labels], "scores": {}}))
    with pytest.raises(SystemExit, match="no scores for labels.hdf5:state_00000"):
        picks.scored_states([labels], [str(other)])

"""The consensus plan (bench/robosuite/consensus.py): the sample in the middle of the others,
on candidates whose answer is known."""

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import consensus  # noqa: E402


def plans_of(points, horizon=4):
    """One plan per point: the point's coordinates repeated at every step, `[B, horizon, 2]`."""
    return np.repeat(np.asarray(points, dtype=np.float64)[:, None, :], horizon, axis=1)


def test_the_sample_in_the_middle_is_chosen_not_the_first_or_an_outlier():
    plans = plans_of([[-1.0, 0.0], [0.1, 0.1], [1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert consensus.medoid_index(plans, steps=4) == 1


def test_an_outlier_pulls_the_mean_but_the_choice_is_a_real_sample():
    plans = plans_of([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0], [9.0, 0.0]])
    # mean x = 2.4: the sample at 0.4 is nearest it; none of the samples is the mean itself
    assert consensus.medoid_index(plans, steps=4) == 2


def test_only_the_steps_that_run_count():
    plans = np.zeros((3, 4, 1))
    plans[0, :2, 0], plans[1, :2, 0], plans[2, :2, 0] = -1.0, 0.1, 1.0
    plans[1, 2:, 0] = 50.0  # sample 1 diverges after the executed steps
    assert consensus.medoid_index(plans, steps=2) == 1
    assert consensus.medoid_index(plans, steps=4) != 1


def test_ties_go_to_the_lower_index():
    assert consensus.medoid_index(plans_of([[1.0, 0.0], [-1.0, 0.0]]), steps=4) == 0


@pytest.mark.parametrize("plans, steps", [(np.zeros((0, 4, 2)), 4), (np.zeros((3, 2)), 4), (np.zeros((3, 4, 2)), 0)])
def test_bad_input_is_refused_by_name(plans, steps):
    with pytest.raises(ValueError, match="plans must be|steps must be"):
        consensus.medoid_index(plans, steps)


def test_scores_of_a_label_file_rank_the_middle_sample_first(tmp_path):
    import h5py
    import json
    import subprocess

    labels = tmp_path / "labels.hdf5"
    with h5py.File(labels, "w") as f:
        f.create_dataset("states/state_00000/plans", data=plans_of([[-1.0, 0.0], [0.1, 0.1], [1.0, 0.0]]).astype(np.float32))
        f.create_dataset("states/state_00001/plans", data=plans_of([[5.0, 5.0], [0.0, 0.0], [0.4, 0.4], [0.2, 0.2]]).astype(np.float32))
    out = tmp_path / "scores.json"
    script = pathlib.Path(consensus.__file__)
    subprocess.run([sys.executable, str(script), "scores", "--labels", str(labels), "--steps", "4", "--out", str(out)], check=True)
    written = json.loads(out.read_text())
    assert written["bundle"] == "consensus" and written["labels"] == [str(labels)]
    assert np.argmax(written["scores"]["labels.hdf5:state_00000"]) == 1
    assert np.argmax(written["scores"]["labels.hdf5:state_00001"]) == 2


def test_scores_refuse_a_file_that_is_not_a_label_file(tmp_path):
    import h5py
    import subprocess

    bad = tmp_path / "demos.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_dataset("data/demo_0/actions", data=np.zeros((3, 7)))
    run = subprocess.run([sys.executable, str(pathlib.Path(consensus.__file__)), "scores", "--labels", str(bad), "--out", str(tmp_path / "s.json")],
                         capture_output=True, text=True)
    assert run.returncode != 0 and "not a label file" in run.stderr

"""`ranking.py label --near-demos FILE --within M`: which episodes it keeps, on starts with
known distances to the training placements."""

import argparse
import pathlib
import sys

import h5py
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import ranking  # noqa: E402


class ScriptedStarts:
    """The two calls reset_within makes, over a fixed sequence of object starts: `env.reset()`
    and `sim.object_pose(env, task)`."""

    def __init__(self, starts):
        self.starts, self.resets = list(starts), 0

    def reset(self):
        self.resets += 1
        return {"reset": self.resets}

    def object_pose(self, env, task):
        return self.starts[self.resets - 1]


def demos(path, poses):
    with h5py.File(path, "w") as f:
        for i, pose in enumerate(poses):
            f.create_group(f"data/demo_{i}").attrs["object_pose"] = pose
    return str(path)


def args(**kw):
    base = {"near_demos": None, "near_count": 3, "within": None}
    return argparse.Namespace(**(base | kw))


def test_starts_beyond_reach_are_skipped_and_counted(tmp_path):
    # Training placements (0, 0) and (1, 0); demo_2 at (0.5, 0.5) is not one of the first two.
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8], [1.0, 0.0, 0.8], [0.5, 0.5, 0.8]])
    within = ranking.within_reach(args(near_demos=path, near_count=2, within=0.07))
    starts = ScriptedStarts([[0.5, 0.5, 0.8], [0.2, 0.0, 0.8], [0.95, 0.03, 0.8], [0.0, 0.0, 0.8]])
    obs, pose, skipped = ranking.reset_within(starts, "PickPlaceCan", within, starts)
    assert (obs, pose, skipped) == ({"reset": 3}, [0.95, 0.03, 0.8], 2)
    # The next kept episode continues the same sequence.
    assert ranking.reset_within(starts, "PickPlaceCan", within, starts)[1:] == ([0.0, 0.0, 0.8], 0)


def test_without_a_reach_every_start_is_kept():
    starts = ScriptedStarts([[5.0, 5.0, 0.8]])
    assert ranking.reset_within(starts, "Lift", ranking.within_reach(args()), starts)[2] == 0


def test_a_reach_needs_both_its_demos_and_a_positive_distance(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8]])
    with pytest.raises(SystemExit, match="go together"):
        ranking.within_reach(args(within=0.07))
    with pytest.raises(SystemExit, match="positive"):
        ranking.within_reach(args(near_demos=path, within=0.0))
    with pytest.raises(SystemExit, match="fewer than --near-count 3"):
        ranking.within_reach(args(near_demos=path, near_count=3, within=0.07))


def test_an_empty_band_ends_with_a_clear_error(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8]])
    within = ranking.within_reach(args(near_demos=path, near_count=1, within=0.01))
    starts = ScriptedStarts([[1.0, 1.0, 0.8]] * ranking.MAX_RESETS)
    with pytest.raises(SystemExit, match="no object start within 0.01 m"):
        ranking.reset_within(starts, "PickPlaceCan", within, starts)

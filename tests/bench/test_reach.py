"""The reach split (bench/robosuite/reach.py) on placements with known distances."""

import json
import pathlib
import sys

import h5py
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import placements  # noqa: E402
import reach  # noqa: E402


def demos(path, poses):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        # Written out of order: the split must read demo numbers, not the file's order.
        for i in reversed(range(len(poses))):
            demo = data.create_group(f"demo_{i}")
            if poses[i] is not None:
                demo.attrs["object_pose"] = poses[i]
    return str(path)


def row(poses, dp, oracle, lookahead=48):
    return {"kind": "headroom", "task": "PickPlaceCan", "policy": "dp", "lookahead": lookahead, "object_poses": poses,
            "dp_outcomes": dp, "oracle": {"16": {"outcomes": oracle}}}


def test_only_the_first_count_demos_are_training_placements(tmp_path):
    # demo_2 sits exactly on the far test pose: counted, it would move that episode to the first band.
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8], [1.0, 0.0, 0.8], [0.5, 0.5, 0.8]])
    trained_on = placements.training_placements(path, 2)
    assert trained_on.tolist() == [[0.0, 0.0], [1.0, 0.0]]


def test_episodes_fall_in_the_band_of_their_nearest_placement(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8], [1.0, 0.0, 0.8], [0.5, 0.5, 0.8]])
    poses = [[0.05, 0.0, 0.8], [1.0, 0.1, 0.8], [0.9, 0.0, 0.8], [0.5, 0.5, 0.8], [0.0, -0.03, 0.8]]
    rows = [row(poses[:3], [1, 0, 0], [1, 1, 0]), row(poses[3:], [1, 1], [0, 1])]
    table = reach.split(rows, placements.training_placements(path, 2), [0.07, 0.12])
    by_band = {r["band"]: r for r in table}
    assert set(by_band) == {"< 7 cm", "7-12 cm", ">= 12 cm"}
    near, mid, far = by_band["< 7 cm"], by_band["7-12 cm"], by_band[">= 12 cm"]
    # near: (0.05, 0) dp 1 oracle 1 and (0, -0.03) dp 1 oracle 1
    assert (near["pairs"], near["dp_success"], near["oracle_success"], near["won"], near["lost"]) == (2, 1.0, 1.0, 0, 0)
    # mid: (1, 0.1) and (0.9, 0) are 0.1 from (1, 0): dp 0, 0; oracle 1, 0
    assert (mid["pairs"], mid["dp_success"], mid["oracle_success"], mid["won"], mid["lost"]) == (2, 0.0, 0.5, 1, 0)
    # far: (0.5, 0.5) is 0.71 from both: dp 1, oracle 0
    assert (far["pairs"], far["won"], far["lost"]) == (1, 0, 1)


def test_configurations_are_kept_apart(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8]])
    rows = [row([[0.0, 0.0, 0.8]], [0], [1], lookahead=0), row([[0.0, 0.0, 0.8]], [0], [0], lookahead=48)]
    table = reach.split(rows, placements.training_placements(path, 1), [0.07])
    assert [(r["lookahead"], r["won"]) for r in table] == [(0, 1), (48, 0)]


def test_demos_without_poses_or_too_few_are_refused_by_name(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8], None])
    with pytest.raises(SystemExit, match="demo_1 has no object_pose"):
        placements.training_placements(path, 2)
    with pytest.raises(SystemExit, match="fewer than --count 3"):
        placements.training_placements(path, 3)


def test_shares_count_each_placement_once_against_the_first_demos(tmp_path):
    path = demos(tmp_path / "d.hdf5", [[0.0, 0.0, 0.8], [1.0, 0.0, 0.8]])
    # (0.9, 0) twice (two runs of one seed): counted once; it is 0.9 from demo 0, 0.1 from demo 1.
    rows = [row([[0.05, 0.0, 0.8], [0.9, 0.0, 0.8]], [1, 0], [1, 0]), row([[0.9, 0.0, 0.8]], [0], [1])]
    one, two = reach.shares(rows, placements.training_placements(path, 2), [1, 2], [0.07, 0.12])
    assert one == {"count": 1, "placements": 2, "shares": {"< 7 cm": 0.5, "7-12 cm": 0.0, ">= 12 cm": 0.5}}
    assert two["shares"] == {"< 7 cm": 0.5, "7-12 cm": 0.5, ">= 12 cm": 0.0}


def test_the_nearest_distance_is_to_the_closest_placement_in_x_and_y():
    trained_on = np.array([[0.0, 0.0], [1.0, 0.0]])
    # z and the orientation are not part of the reach.
    assert placements.nearest_distance(trained_on, [0.9, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0]) == pytest.approx(0.1)
    assert placements.nearest_distance(trained_on, [0.0, -0.03, 5.0]) == pytest.approx(0.03)


def labels(path, states, seed=7000, where=True):
    """A `ranking.py label` file: (episode, t, object start, candidates' successes) per state,
    with the datasets `label_file.read_states` reads; `where=False` leaves out the state's episode,
    step and object start (a file from before they were written)."""
    with h5py.File(path, "w") as f:
        f.attrs.update({"seed": seed, "first_replan": 2, "execute": 8})
        for i, (episode, t, pose, success) in enumerate(states):
            g = f.create_group(f"states/state_{i:05d}")
            if where:
                g.attrs.update({"episode": episode, "t": t, "object_pose": json.dumps(pose)})
            g.create_dataset("images/cam", data=np.zeros((4, 4, 3), np.uint8))
            g.create_dataset("plans", data=np.zeros((len(success), 2, 1), np.float32))
            g.create_dataset("success", data=np.array(success, dtype=np.int8))
            g.create_dataset("shaped", data=np.zeros(len(success), np.float32))
    return str(path)


def test_labeled_states_count_as_mixed_in_the_band_of_their_episodes_start(tmp_path):
    trained_on = np.array([[0.0, 0.0]])
    near, far = [0.03, 0.0, 0.8], [0.2, 0.0, 0.8]
    a = labels(tmp_path / "a.hdf5", [(0, 16, near, [1, 0, 0]), (0, 24, near, [0, 0, 0]), (1, 16, far, [1, 1, 1])])
    # Another file's episode 0 is another episode; its first labeled state is t = 24.
    b = labels(tmp_path / "b.hdf5", [(0, 24, far, [0, 1, 0]), (0, 32, far, [1, 0, 0])], seed=7100)
    states, metas = reach.label_states([a, b])
    assert [int(m["seed"]) for m in metas] == [7000, 7100]
    table = reach.label_split(states, trained_on, [0.07, 0.12])
    assert [(r["band"], r["episodes"], r["states"], r["mixed"], r["first_states"], r["first_mixed"]) for r in table] == [
        ("< 7 cm", 1, 2, 1, 1, 1),
        (">= 12 cm", 2, 3, 2, 2, 1),
    ]
    assert table[0]["success"] == pytest.approx(1 / 6)


def test_label_files_without_where_each_state_was_taken_are_refused_by_name(tmp_path):
    old = labels(tmp_path / "old.hdf5", [(0, 16, [0.0, 0.0, 0.8], [1, 0])], where=False)
    with pytest.raises(SystemExit, match="old.hdf5: state state_00000 has no object_pose"):
        reach.label_states([old])

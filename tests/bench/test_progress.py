"""Resuming a long simulator run (bench/robosuite/progress.py) from its per-episode records."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import progress  # noqa: E402

CONFIG = {"task": "PickPlaceCan", "policy": "dp5", "seed": 5000, "lookahead": 48, "plans": [16]}


def test_a_run_finds_its_own_episodes_and_not_another_configurations(tmp_path):
    path = str(tmp_path / "progress.jsonl")
    other = dict(CONFIG, lookahead=80)
    progress.append(path, CONFIG, 3, [0.1, -0.2, 0.86], {"0": 0, "16": 1})
    progress.append(path, other, 4, [0.2, -0.3, 0.86], {"0": 1, "16": 1})
    progress.append(path, CONFIG, 5, [0.0, -0.1, 0.86], {"0": 1, "16": 0})
    done = progress.recorded(path, CONFIG)
    assert sorted(done) == [3, 5]
    assert done[3]["outcomes"] == {"0": 0, "16": 1} and done[5]["outcomes"] == {"0": 1, "16": 0}
    assert sorted(progress.recorded(path, other)) == [4]


def test_no_file_means_nothing_recorded(tmp_path):
    assert progress.recorded(str(tmp_path / "absent.jsonl"), CONFIG) == {}
    assert progress.recorded(None, CONFIG) == {}


def test_a_resumed_episode_from_another_pose_is_refused(tmp_path):
    path = str(tmp_path / "progress.jsonl")
    progress.append(path, CONFIG, 2, [0.1, -0.2, 0.86], {"0": 0, "16": 1})
    entry = progress.recorded(path, CONFIG)[2]
    progress.check_pose(path, 2, entry, [0.1, -0.2, 0.86])
    with pytest.raises(SystemExit, match="episode 2 was recorded from object pose"):
        progress.check_pose(path, 2, entry, [0.1, -0.25, 0.86])


def test_a_malformed_line_is_named(tmp_path):
    path = tmp_path / "progress.jsonl"
    path.write_text('{"kind": "progress"}\n{not json\n')
    with pytest.raises(SystemExit, match="progress.jsonl:2: not a JSON line"):
        progress.recorded(str(path), CONFIG)


def test_a_policy_is_named_by_its_content(tmp_path):
    a, b, c = tmp_path / "a.pt", tmp_path / "b.pt", tmp_path / "c.pt"
    a.write_bytes(b"weights one")
    b.write_bytes(b"weights one")
    c.write_bytes(b"weights two")
    assert progress.sha256(str(a)) == progress.sha256(str(b)) != progress.sha256(str(c))


def test_a_run_keeps_its_own_fields_per_episode(tmp_path):
    path = str(tmp_path / "progress.jsonl")
    progress.append(path, CONFIG, 0, [0.1, -0.2, 0.86], {"success": 1}, {"steps": 212, "latencies_ms": [41.5, 40.2]})
    entry = progress.recorded(path, CONFIG)[0]
    assert entry["outcomes"] == {"success": 1}
    assert entry["steps"] == 212 and entry["latencies_ms"] == [41.5, 40.2]
    assert entry["object_pose"] == [0.1, -0.2, 0.86] and entry["config"] == CONFIG

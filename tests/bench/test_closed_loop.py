"""The closed-loop report's pairing and test (bench/robosuite/closed_loop.py) on known cases."""

import json
import pathlib
import subprocess
import sys

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite" / "closed_loop.py"
sys.path.insert(0, str(SCRIPT.parent))
import closed_loop  # noqa: E402


def arm(variant, seed, outcomes, poses=None):
    poses = poses or [[0.01 * i, 0.0, 0.8] for i in range(len(outcomes))]
    return {"variant": variant, "task": "Lift", "plans": 64, "seed": seed, "outcomes": outcomes,
            "object_poses": poses, "steer_p50_ms": None if variant == "DP" else 9.5}


def test_the_one_sided_mcnemar_p_is_the_binomial_tail():
    assert closed_loop.one_sided_mcnemar(6, 0) == pytest.approx(1 / 64)
    assert closed_loop.one_sided_mcnemar(0, 6) == pytest.approx(1.0)
    # 3 wins of 4 discordant pairs: P(Bin(4, 1/2) >= 3) = 5/16
    assert closed_loop.one_sided_mcnemar(3, 1) == pytest.approx(5 / 16)
    assert closed_loop.one_sided_mcnemar(0, 0) == 1.0


def test_a_small_p_keeps_its_digits_in_the_table():
    assert closed_loop.p_text(0.0499) == "0.050"
    assert closed_loop.p_text(closed_loop.one_sided_mcnemar(39, 12)) == "9.9e-05"
    assert closed_loop.p_text(1.0) == "1.000"


def test_the_two_sided_mcnemar_p_doubles_the_smaller_tail_either_way():
    assert closed_loop.two_sided_mcnemar(6, 0) == pytest.approx(2 / 64)
    assert closed_loop.two_sided_mcnemar(0, 6) == pytest.approx(2 / 64)
    assert closed_loop.two_sided_mcnemar(3, 1) == pytest.approx(10 / 16)
    assert closed_loop.two_sided_mcnemar(2, 2) == 1.0


def test_episodes_pair_by_seed_and_index_and_only_wins_and_losses_count():
    rows = [arm("DP", 1, [1, 0, 0, 1]), arm("DP", 2, [0, 0]),
            arm("LPS", 2, [1, 0]), arm("LPS", 1, [1, 1, 0, 0])]
    (s,) = closed_loop.pair(rows, "DP")
    assert (s["variant"], s["pairs"], s["seeds"]) == ("LPS", 6, [1, 2])
    # seed 1: (1,1) tie, (0,1) won, (0,0) tie, (1,0) lost; seed 2: (0,1) won, (0,0) tie
    assert (s["won"], s["lost"]) == (2, 1)
    assert s["baseline_success"] == pytest.approx(2 / 6) and s["variant_success"] == pytest.approx(3 / 6)
    assert s["p_one_sided"] == pytest.approx(4 / 8)


def test_arms_that_started_from_other_object_positions_are_refused():
    moved = [[0.0, 0.0, 0.8], [0.5, 0.0, 0.8]]
    rows = [arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1], poses=moved)]
    with pytest.raises(SystemExit, match="other object positions"):
        closed_loop.pair(rows, "DP")


def test_arms_filter_the_variants_and_summary_lines_are_not_read_as_episodes():
    rows = [arm("DP", 1, [1, 0, 0]), arm("LPS", 1, [1, 1, 0]), arm("LPS-ablated", 1, [0, 1, 1])]
    # A report appends its summaries to the results file; a second report reads them back.
    rows += closed_loop.pair(rows, "DP")
    (s,) = closed_loop.pair(rows, "LPS-ablated", arms={"LPS"})
    assert (s["variant"], s["baseline"], s["pairs"]) == ("LPS", "LPS-ablated", 3)
    # (0,1) won at episode 0, (1,0) lost at episode 2
    assert (s["won"], s["lost"]) == (1, 1)
    assert s["steer_p50_ms"] == [9.5]


def test_an_episode_recorded_twice_differently_is_refused_and_the_same_line_twice_counts_once():
    rows = [arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1]), arm("LPS", 1, [0, 1])]
    with pytest.raises(SystemExit, match="episode 0 of seed 1 is in the results twice, recorded differently"):
        closed_loop.pair(rows, "DP")
    # the baseline's line read from two files (each run's results holds it) is one set of episodes
    (s,) = closed_loop.pair([arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1]), arm("DP", 1, [1, 0])], "DP")
    assert (s["pairs"], s["won"], s["lost"]) == (2, 1, 0)


def write(path, rows):
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_several_results_files_pool_into_the_out_file(tmp_path):
    first, second, pooled = tmp_path / "a.jsonl", tmp_path / "b.jsonl", tmp_path / "pooled.jsonl"
    # the first file holds an arm the pooled report leaves out and an old summary line
    write(first, [arm("DP-x8", 1, [0, 0]), arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1])])
    first.write_text(first.read_text() + json.dumps(closed_loop.pair([arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1])], "DP")[0]) + "\n")
    write(second, [arm("DP", 2, [0, 0, 1]), arm("LPS", 2, [1, 0, 0])])
    run = subprocess.run([sys.executable, str(SCRIPT), "report", str(first), str(second), "--arms", "LPS", "--out", str(pooled)],
                         capture_output=True, text=True, check=True)
    lines = [json.loads(line) for line in pooled.read_text().splitlines()]
    assert [(r["variant"], r["seed"]) for r in lines[:-1]] == [("DP", 1), ("LPS", 1), ("DP", 2), ("LPS", 2)]
    summary = lines[-1]
    # seed 1: (1,1) tie, (0,1) won; seed 2: (0,1) won, (0,0) tie, (1,0) lost
    assert (summary["pairs"], summary["seeds"], summary["won"], summary["lost"]) == (5, [1, 2], 2, 1)
    assert "| 5 (1, 2) |" in run.stdout
    # a second run's file holding the same baseline line again adds nothing, and the line is kept once
    third, again = tmp_path / "c.jsonl", tmp_path / "again.jsonl"
    write(third, [arm("DP", 2, [0, 0, 1]), arm("LPS-B128", 2, [0, 1, 1])])
    subprocess.run([sys.executable, str(SCRIPT), "report", str(second), str(third), "--out", str(again)], check=True, capture_output=True)
    rows = [json.loads(line) for line in again.read_text().splitlines()]
    assert [(r["variant"], r["seed"]) for r in rows if "outcomes" in r] == [("DP", 2), ("LPS", 2), ("LPS-B128", 2)]
    assert {r["variant"]: r["pairs"] for r in rows if "pairs" in r} == {"LPS": 3, "LPS-B128": 3}
    # the inputs are left as they were
    assert len(second.read_text().splitlines()) == 2


def test_several_results_files_without_out_are_refused(tmp_path):
    first, second = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    write(first, [arm("DP", 1, [1])])
    write(second, [arm("DP", 2, [1])])
    run = subprocess.run([sys.executable, str(SCRIPT), "report", str(first), str(second)], capture_output=True, text=True)
    assert run.returncode == 2 and "several RESULTS need --out" in run.stderr


def test_an_out_file_that_is_one_of_the_results_under_another_spelling_is_refused(tmp_path):
    first = tmp_path / "a.jsonl"
    write(first, [arm("DP", 1, [1, 0]), arm("LPS", 1, [1, 1])])
    before = first.read_text()
    run = subprocess.run([sys.executable, str(SCRIPT), "report", str(first), "--out", f"{tmp_path}/./a.jsonl"],
                         capture_output=True, text=True)
    assert run.returncode == 2 and "--out must be a new file" in run.stderr
    assert first.read_text() == before


def test_a_steered_line_in_several_files_reports_its_latency_once(tmp_path):
    per_seed, pooled, out = tmp_path / "a.jsonl", tmp_path / "pooled.jsonl", tmp_path / "out.jsonl"
    slow = dict(arm("LPS", 2, [1, 0]), steer_p50_ms=31.5)
    write(per_seed, [arm("DP", 1, [0, 0]), arm("LPS", 1, [1, 0])])
    # a pooled file holds the first file's lines again, beside another seed's
    write(pooled, [arm("DP", 1, [0, 0]), arm("LPS", 1, [1, 0]), arm("DP", 2, [0, 1]), slow])
    run = subprocess.run([sys.executable, str(SCRIPT), "report", str(per_seed), str(pooled), "--out", str(out)],
                         capture_output=True, text=True, check=True)
    (summary,) = [json.loads(line) for line in out.read_text().splitlines() if "pairs" in json.loads(line)]
    assert (summary["pairs"], summary["won"], summary["lost"]) == (4, 2, 1)
    assert summary["steer_p50_ms"] == [9.5, 31.5]
    assert "| 9.5/31.5 |" in run.stdout

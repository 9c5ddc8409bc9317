"""The demo oracle's arithmetic (bench/robosuite/demo_oracle.py) on cases with known answers."""

import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import demo_oracle  # noqa: E402


def test_rank_share_is_zero_for_the_best_and_one_for_the_worst():
    values = np.array([0.3, 0.9, 0.1, 0.5])
    assert demo_oracle.rank_share(values, 1) == 0.0
    assert demo_oracle.rank_share(values, 2) == 1.0
    assert demo_oracle.rank_share(values, 3) == 1 / 3


def test_rank_share_halves_ties():
    # Three plans alike: the middle of ranks 0..2, i.e. rank 1 of 0..3.
    assert demo_oracle.rank_share(np.array([0.5, 0.5, 0.5, 0.1]), 0) == 1 / 3
    assert demo_oracle.rank_share(np.array([0.2, 0.2]), 1) == 0.5


def test_report_prints_one_row_per_summary(tmp_path, capsys):
    summary = {"kind": "demo_oracle", "bundle": "b", "data": "/x/lift_panda_5.hdf5", "requests": 4, "plans": 400, "plans_simulated": 101,
               "replay_drift_max": {"cube_pos": 0.001, "robot0_eef_pos": 0.002}}
    summary["better_than_demo_share"], summary["tied_with_demo_share"] = 0.1, 0.3
    for key in ("oracle_rank_share", "model_rank_share", "spearman_end", "top1_minus_mean_end", "best_minus_mean_end"):
        summary[key], summary[key + "_ci"] = 0.25, [0.2, 0.3]
    rec = {"step": 0, "demo": "demo_0", "t": 3, "demonstrated": 0, "shape": [3, 2, 7], "scores": [0.5, 0.1, 0.2]}
    solved = demo_oracle.request_row("b", rec, {"chosen": [0, 1, 2], "end": [1.0, 1.0, 0.4], "mean": [1.0, 1.0, 0.4], "success": [1, 1, 0], "drift": None})
    unsolved = demo_oracle.request_row("b", rec, {"chosen": [0, 1, 2], "end": [0.3, 0.6, 0.1], "mean": [0.3, 0.6, 0.1], "success": [0, 0, 0], "drift": None})
    results = tmp_path / "r.jsonl"
    results.write_text("".join(json.dumps(r) + "\n" for r in (solved, unsolved, summary)))

    class Args:
        pass

    args = Args()
    args.results = str(results)
    demo_oracle.report(args)
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| b |")]
    # The phase table: the unsolved request (the demo 2nd of 3 by truth, 1st by score) and the
    # solved one (tied with one copy, better than the other).
    assert rows[1:] == ["| b | not yet solved | 1 | 50.0% / 0.0% | 50.0% / 0.0% | -0.500 | -0.033 | +0.267 |",
                        "| b | solved (chunk-end reward 1) | 1 | 25.0% / 0.0% | 0.0% / 50.0% | +0.000 | +0.200 | +0.200 |"]
    assert rows[:1] == ["| b | lift_panda_5.hdf5 | 4 | 400 (101) | 25.0% [20.0, 30.0] | 25.0% [20.0, 30.0] | 10.0% / 30.0% | +0.250 [+0.200, +0.300] | "
                    "+0.250 [+0.200, +0.300] | +0.250 [+0.200, +0.300] | 0.0010 / 0.0020 |"]


def test_a_request_row_ranks_the_demonstrated_plan_by_truth_and_by_score():
    # Plan 1 is demonstrated; simulated: 1 (first), then 0, 2, 3. Truth: plan 3 best, 2 tied.
    rec = {"step": 4, "demo": "demo_0", "t": 7, "demonstrated": 1, "shape": [4, 2, 7], "scores": [0.1, 0.3, 0.2, 0.9]}
    outcomes = {"chosen": [1, 0, 2, 3], "end": [0.5, 0.2, 0.5, 0.8], "mean": [0.5, 0.2, 0.5, 0.8], "success": [0, 0, 0, 1], "drift": None}
    row = demo_oracle.request_row("b", rec, outcomes)
    # Truth: one better (0.8), one tied (0.5): rank (1 + 0.5) / 3.
    assert row["oracle_rank_share"] == 0.5
    assert (row["better_than_demo_share"], row["tied_with_demo_share"]) == (1 / 3, 1 / 3)
    # Scores: only plan 3 (0.9) beats the demonstrated 0.3.
    assert row["model_rank_share"] == 1 / 3
    # The served top plan is 3, the truly best: its gain over the mean is the best gain.
    assert row["top1_minus_mean_end"] == row["best_minus_mean_end"] == 0.8 - 0.5
    assert row["spearman_end"] > 0.9

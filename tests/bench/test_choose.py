"""Choosing a bundle by its mean AUC over tuning seeds (bench/robosuite/choose.py)."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import choose  # noqa: E402


def row(bundle, seed, auc):
    return {"kind": "ranking", "bundle": bundle, "label_seeds": [seed], "auc": auc}


def test_the_best_mean_over_seeds_wins_not_the_best_single_seed():
    rows = [row("base", 1, 0.60), row("base", 2, 0.60), row("spiky", 1, 0.90), row("spiky", 2, 0.20),
            row("steady", 1, 0.65), row("steady", 2, 0.62), row("steady", 3, 0.10)]
    means = choose.mean_aucs(rows, ["base", "spiky", "steady"], [1, 2])
    assert means == pytest.approx({"base": 0.60, "spiky": 0.55, "steady": 0.635})
    assert choose.choose(means) == "steady"


def test_ties_go_to_the_first_named_and_a_rerun_row_replaces_the_earlier():
    rows = [row("base", 1, 0.50), row("other", 1, 0.40), row("other", 1, 0.50)]
    assert choose.choose(choose.mean_aucs(rows, ["base", "other"], [1])) == "base"
    assert choose.choose(choose.mean_aucs(rows, ["other", "base"], [1])) == "other"


def test_a_candidate_missing_a_seed_or_its_auc_is_refused_by_name():
    with pytest.raises(SystemExit, match=r"late has no ranking row on label seed\(s\) \[2\]"):
        choose.mean_aucs([row("late", 1, 0.7)], ["late"], [1, 2])
    with pytest.raises(SystemExit, match="flat has no AUC"):
        choose.mean_aucs([row("flat", 1, None)], ["flat"], [1])


def test_a_choice_is_recorded_once_however_often_it_is_made_again(tmp_path):
    out = tmp_path / "results.jsonl"
    first = {"kind": "choice", "seeds": [1], "mean_auc": {"a": 0.6, "b": 0.5}, "chosen": "a"}
    choose.record(str(out), first)
    choose.record(str(out), first)
    # A different choice (new rows moved the means) is recorded beside it.
    choose.record(str(out), {**first, "mean_auc": {"a": 0.6, "b": 0.7}, "chosen": "b"})
    assert [line.count('"chosen"') for line in out.read_text().splitlines()] == [1, 1]
    assert '"chosen": "b"' in out.read_text().splitlines()[1]

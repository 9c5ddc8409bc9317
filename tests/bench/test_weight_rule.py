"""The serve-time weight sweep's decision rule (bench/robosuite/weight_rule.py) on rows with a
known answer, and on the committed sweeps, whose recorded decisions it must reproduce."""

import json
import pathlib
import subprocess
import sys

import pytest

HERE = pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"
sys.path.insert(0, str(HERE))
import weight_rule  # noqa: E402


def sweep(arms, paired=None, spear_paired=None):
    """Rows of a sweep: `arms` maps an arm to (tuning mean rank share, tuning Spearman);
    `paired` an arm to (rank b - a, p) and `spear_paired` an arm to (Spearman b - a, p)."""
    rows = []
    for arm, (rank, spear) in arms.items():
        rows.append({"kind": "demo_rank", "bundle": arm, "mean_rank_share": rank})
        rows.append({"kind": "ranking", "bundle": arm, "spearman_chunk": spear, "labels": ["x/chunk-pos-7000.hdf5"]})
    for arm, (diff, p) in (paired or {}).items():
        rows.append({"kind": "demo_rank_paired", "b": f"d/demo-rank-{arm}-tune.json", "b_minus_a": diff, "p_two_sided": p})
    for arm, (diff, p) in (spear_paired or {}).items():
        rows.append({"kind": "paired", "b": arm, "labels": ["x/chunk-pos-7000.hdf5"],
                     "spearman_chunk_b_minus_a": diff, "spearman_chunk_p_two_sided": p})
    return rows


def test_picks_the_lowest_rank_among_arms_that_keep_the_spearman():
    # w8 ranks the demonstration best but loses 0.05 of Spearman: out; w4 is the best left.
    rows = sweep({"w0": (0.5, 0.20), "w2": (0.4, 0.19), "w4": (0.3, 0.175), "w8": (0.1, 0.15)},
                 paired={"w4": (-0.2, 0.01)}, spear_paired={"w4": (-0.025, 0.4)})
    decision = weight_rule.decide(rows)
    assert decision["eligible"] == ["w2", "w4"]
    assert decision["candidate"] == "w4"
    assert decision["adopted"] is True


@pytest.mark.parametrize("paired,spear_paired", [
    ((-0.2, 0.2), (0.0, 0.9)),    # the rank gain is not significant
    ((0.1, 0.01), (0.0, 0.9)),    # significant, but the demonstration ranks worse
    ((-0.2, 0.01), (-0.02, 0.01)),  # the Spearman is significantly lower
])
def test_the_candidate_is_adopted_only_when_the_paired_tests_say_so(paired, spear_paired):
    rows = sweep({"w0": (0.5, 0.2), "w4": (0.3, 0.2)}, paired={"w4": paired}, spear_paired={"w4": spear_paired})
    decision = weight_rule.decide(rows)
    assert decision["candidate"] == "w4"
    assert decision["adopted"] is False


def test_no_arm_keeps_the_spearman():
    decision = weight_rule.decide(sweep({"w0": (0.5, 0.3), "w4": (0.1, 0.2)}))
    assert decision["candidate"] is None and decision["adopted"] is False


def test_refuses_results_without_the_baseline_or_the_pairs():
    with pytest.raises(ValueError, match="baseline arm 'w0'"):
        weight_rule.decide(sweep({"w4": (0.1, 0.2)}))
    with pytest.raises(ValueError, match="no paired tuning rows of the candidate 'w4'"):
        weight_rule.decide(sweep({"w0": (0.5, 0.2), "w4": (0.3, 0.2)}))


@pytest.mark.parametrize("name", ["action-prior-2026-12-18.jsonl", "similarity-weight-2026-12-17.jsonl"])
def test_reproduces_the_committed_decisions(name):
    rows = [json.loads(line) for line in open(HERE / "results" / name) if line.strip()]
    at = next(i for i, r in enumerate(rows) if r["kind"] == "decision")
    assert weight_rule.decide(rows[:at]) == rows[at]


def test_an_excluded_arm_is_never_the_candidate():
    # The shipped default ranks the demonstration best, but it is what the sweep would replace.
    rows = sweep({"w1": (0.5, 0.2), "default": (0.05, 0.3), "w4": (0.3, 0.2)},
                 paired={"w4": (-0.2, 0.01), "default": (-0.4, 0.01)}, spear_paired={"w4": (0.0, 0.9), "default": (0.1, 0.2)})
    decision = weight_rule.decide(rows, baseline="w1", exclude=("default",))
    assert decision["eligible"] == ["w4"] and decision["candidate"] == "w4"
    assert weight_rule.decide(rows, baseline="w1")["candidate"] == "default"


def test_reproduces_the_committed_shift_weight_decision():
    # shift_weight.sh: w1-dp sets the margin, the shipped default v-ro3k-ab95 is no candidate.
    rows = [json.loads(line) for line in open(HERE / "results" / "shift-weight-2026-12-17.jsonl") if line.strip()]
    recorded = next(r for r in rows if r["kind"] == "decision" and "eligible" in r)
    at = next(i for i, r in enumerate(rows) if r["kind"] == "decision")
    decision = weight_rule.decide(rows[:at], baseline="w1-dp", exclude=("v-ro3k-ab95",))
    assert decision["eligible"] == recorded["eligible"]
    assert decision["candidate"] == recorded["candidate"]
    assert decision["adopted"] == recorded["replaces_default"]
    assert decision["tuning_mean_rank"] == recorded["tuning_mean_rank"]
    assert decision["tuning_spearman"] == recorded["tuning_spearman"]


def test_the_command_appends_the_decision_and_prints_the_candidate(tmp_path):
    results = tmp_path / "sweep.jsonl"
    rows = sweep({"w0": (0.5, 0.2), "w4": (0.3, 0.2)}, paired={"w4": (-0.2, 0.01)}, spear_paired={"w4": (0.0, 0.9)})
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    run = subprocess.run([sys.executable, str(HERE / "weight_rule.py"), str(results)], capture_output=True, text=True, check=True)
    assert run.stdout.strip() == "w4"
    last = json.loads(results.read_text().splitlines()[-1])
    assert last["kind"] == "decision" and last["adopted"] is True
    bad = tmp_path / "bad.jsonl"
    bad.write_text(json.dumps({"kind": "demo_rank", "bundle": "w4", "mean_rank_share": 0.1}) + "\n")
    run = subprocess.run([sys.executable, str(HERE / "weight_rule.py"), str(bad)], capture_output=True, text=True)
    assert run.returncode != 0 and "bad.jsonl" in run.stderr and "baseline" in run.stderr
    assert len(bad.read_text().splitlines()) == 1

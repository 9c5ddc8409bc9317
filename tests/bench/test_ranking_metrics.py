"""The ranking metric's arithmetic (bench/robosuite/ranking.py) on cases with known answers."""

import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import ranking  # noqa: E402
import ranking_report  # noqa: E402
import ranking_stats  # noqa: E402


def test_auc_is_one_when_every_success_outscores_every_failure():
    scores = np.array([0.9, 0.1, 0.8, 0.2])
    success = np.array([1, 0, 1, 0])
    assert ranking_stats.auc(scores, success) == 1.0
    assert ranking_stats.auc(-scores, success) == 0.0


def test_auc_counts_ties_half():
    assert ranking_stats.auc(np.array([0.5, 0.5]), np.array([1, 0])) == 0.5
    # one success above one failure and tied with the other: (1 + 0.5) / 2
    assert ranking_stats.auc(np.array([0.5, 0.1, 0.5]), np.array([1, 0, 0])) == 0.75


def test_top_gain_is_the_chosen_success_minus_the_mean_in_points():
    success = np.array([0, 0, 1, 0])
    assert ranking_stats.top_gain(np.array([0.1, 0.2, 0.9, 0.3]), success) == pytest.approx(75.0)
    assert ranking_stats.top_gain(np.array([0.9, 0.2, 0.1, 0.3]), success) == pytest.approx(-25.0)
    # a tie at the top takes the mean of the tied candidates
    assert ranking_stats.top_gain(np.array([0.9, 0.2, 0.9, 0.3]), success) == pytest.approx(25.0)


def test_spearman_uses_average_ranks():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    assert ranking_stats.spearman(a, a * 10) == pytest.approx(1.0)
    assert ranking_stats.spearman(a, -a) == pytest.approx(-1.0)
    assert ranking_stats.average_ranks(np.array([3.0, 1.0, 3.0])).tolist() == [1.5, 0.0, 1.5]
    assert ranking_stats.spearman(a, np.ones(4)) == 0.0


def test_metrics_keep_only_mixed_states_for_auc_and_gain():
    states = [
        {"success": np.array([1.0, 0.0]), "shaped": np.array([1.0, 0.0]), "score": np.array([2.0, 1.0])},
        {"success": np.array([1.0, 1.0]), "shaped": np.array([0.5, 0.5]), "score": np.array([2.0, 1.0])},
    ]
    m = ranking_stats.metrics(states, "score")
    assert (m["states"], m["mixed_states"], m["varied_states"]) == (2, 1, 1)
    assert m["auc"] == 1.0
    assert m["top1_minus_mean_points"] == pytest.approx(50.0)
    assert m["top1_minus_mean_all_states_points"] == pytest.approx(25.0)
    assert m["spearman_shaped"] == pytest.approx(1.0)


def test_label_noise_is_none_when_the_candidate_decides_the_outcome():
    # Candidates 0 and 2 always succeed, 1 and 3 never: every run agrees.
    decided = np.array([[1, 1, 1, 1], [0, 0, 0, 0], [1, 1, 1, 1], [0, 0, 0, 0]], dtype=float)
    figures = ranking_stats.noise_figures([decided, decided[::-1]])
    assert figures["icc"] == pytest.approx(1.0)
    assert figures["ceiling_auc"] == pytest.approx(1.0)
    assert figures["mixed_states"] == 2


def test_label_noise_ceiling_is_chance_when_outcomes_ignore_the_candidate():
    # Each run a coin flip for every candidate alike: the other runs say nothing about this one.
    rng = np.random.default_rng(3)
    runs = [np.tile(rng.integers(0, 2, size=(1, 6)), (8, 1)).astype(float) for _ in range(200)]
    figures = ranking_stats.noise_figures(runs)
    assert figures["ceiling_auc"] is None, "no run is mixed across candidates"
    noisy = [rng.integers(0, 2, size=(8, 6)).astype(float) for _ in range(300)]
    figures = ranking_stats.noise_figures(noisy)
    assert abs(figures["ceiling_auc"] - 0.5) < 0.03
    assert abs(figures["icc"]) < 0.05


def test_chunk_metrics_reward_the_ranker_that_orders_chunk_rewards():
    chunk = np.array([0.1, 0.5, 0.3, 0.9])
    states = [{"chunk_shaped": chunk, "good": chunk * 2, "bad": -chunk}, {"chunk_shaped": np.ones(4), "good": chunk, "bad": chunk}]
    good = ranking_stats.chunk_metrics(states, "good")
    bad = ranking_stats.chunk_metrics(states, "bad")
    assert good["chunk_states"] == 1, "a state whose chunks all end alike says nothing"
    assert good["spearman_chunk"] == pytest.approx(1.0) and bad["spearman_chunk"] == pytest.approx(-1.0)
    assert good["chunk_top1_minus_mean"] == pytest.approx(0.9 - chunk.mean())
    assert bad["chunk_top1_minus_mean"] == pytest.approx(0.1 - chunk.mean())
    assert ranking_stats.chunk_metrics([{"chunk_shaped": None, "good": chunk}], "good")["spearman_chunk"] is None


def test_fallback_metrics_measure_steering_against_the_base_policys_first_sample():
    # State A: steering picks candidate 2 (chunk reward 1.0 vs the base's 0.0), confident.
    # State B: steering picks candidate 1 (0.0 vs the base's 0.5): it hurts, and the margin is low.
    states = [
        {"score": np.array([0.0, 0.1, 0.9]), "chunk_shaped": np.array([0.0, 0.2, 1.0]), "m": 0.8},
        {"score": np.array([0.4, 0.5, 0.45]), "chunk_shaped": np.array([0.5, 0.0, 0.5]), "m": 0.05},
    ]
    out = ranking_stats.fallback_metrics(states, "score", "m")
    assert out["steer_gain_vs_base"] == pytest.approx((1.0 - 0.5) / 2)
    assert out["steer_hurts_share"] == 0.5
    assert out["margin_spearman_with_gain"] == pytest.approx(1.0)
    curve = {c["threshold"]: c for c in out["fallback_curve"]}
    assert curve[0.0]["gain_vs_base"] == pytest.approx(0.25) and curve[0.0]["fallback_rate"] == 0.0
    # Falling back below 0.1 drops state B's loss: (1.0 + 0) / 2.
    assert curve[0.1]["gain_vs_base"] == pytest.approx(0.5) and curve[0.1]["fallback_rate"] == 0.5
    # At 0.5 still only state B (margin 0.05) falls back; A (0.8) is steered.
    assert curve[0.5]["fallback_rate"] == 0.5


def _labels(path, chunk_rewards, successes=None):
    """A label file of states whose candidates' chunk-end rewards are `chunk_rewards[s]` (and
    successes `successes[s]`, all failures where not given)."""
    import h5py

    with h5py.File(path, "w") as f:
        f.attrs.update({"task": "Lift", "robot": "Panda", "seed": 1, "candidates": len(chunk_rewards[0])})
        for k, rewards in enumerate(chunk_rewards):
            g = f.create_group(f"states/state_{k:05d}")
            g.create_dataset("images/cam", data=np.zeros((4, 4, 3), np.uint8))
            g.create_dataset("plans", data=np.zeros((len(rewards), 2, 1), np.float32))
            success = np.zeros(len(rewards)) if successes is None else np.asarray(successes[k])
            g.create_dataset("success", data=success.astype(np.int8))
            g.create_dataset("shaped", data=np.zeros(len(rewards), np.float32))
            g.create_dataset("chunk_shaped", data=np.asarray(rewards, np.float32))


def test_paired_comparison_finds_the_better_ranker_state_by_state(tmp_path, capsys):
    import argparse
    import json

    rng = np.random.default_rng(3)
    rewards = [rng.permutation(6).astype(float) for _ in range(12)]
    labels = tmp_path / "labels.hdf5"
    _labels(labels, rewards)
    key = lambda k: f"labels.hdf5:state_{k:05d}"  # noqa: E731
    # B orders every state's chunks right, A backwards.
    for name, sign in (("a", -1.0), ("b", 1.0)):
        (tmp_path / f"{name}.json").write_text(json.dumps({"bundle": name, "labels": [str(labels)],
                                                           "scores": {key(k): (sign * r).tolist() for k, r in enumerate(rewards)}}))
    out = tmp_path / "paired.jsonl"
    ranking.paired(argparse.Namespace(a=[str(tmp_path / "a.json")], b=[str(tmp_path / "b.json")], out=str(out)))
    line = json.loads(out.read_text())
    assert line["states"] == 12
    assert line["spearman_chunk_b_minus_a"] == pytest.approx(2.0)
    assert line["chunk_top1_minus_mean_b_minus_a"] == pytest.approx(5.0)
    assert line["spearman_chunk_p_two_sided"] < 0.001
    # Opposite orders on every state: agreement -1, never the same first candidate.
    assert line["score_spearman_a_b"] == pytest.approx(-1.0) and line["same_top1_share"] == 0.0
    # The same scores on both sides: no difference, p = 1.
    ranking.paired(argparse.Namespace(a=[str(tmp_path / "b.json")], b=[str(tmp_path / "b.json")], out=None))
    same = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert same["spearman_chunk_b_minus_a"] == 0.0
    assert same["spearman_chunk_p_two_sided"] == pytest.approx(1.0)
    assert same["score_spearman_a_b"] == pytest.approx(1.0) and same["same_top1_share"] == 1.0


def test_paired_comparison_on_success_pools_label_files_counts_mixed_states_and_tests_one_side(tmp_path):
    import argparse
    import json

    # Two label files: ten mixed states (one success among four), two where every candidate fails.
    successes = [np.roll([1, 0, 0, 0], k) for k in range(10)] + [np.zeros(4)] * 2
    files = {"one": successes[:6], "two": successes[6:]}
    paths = {}
    for part, part_successes in files.items():
        _labels(tmp_path / f"{part}.hdf5", [np.zeros(4)] * len(part_successes), part_successes)
        for name, sign in (("a", -1.0), ("b", 1.0)):
            # B puts the success first on every state; A puts it last.
            scores = {f"{part}.hdf5:state_{k:05d}": (sign * np.asarray(v, float)).tolist() for k, v in enumerate(part_successes)}
            paths[name, part] = tmp_path / f"{name}-{part}.json"
            paths[name, part].write_text(json.dumps({"bundle": name, "labels": [str(tmp_path / f"{part}.hdf5")], "scores": scores}))
    a, b = [str(paths["a", part]) for part in files], [str(paths["b", part]) for part in files]
    out = tmp_path / "paired.jsonl"
    ranking.paired(argparse.Namespace(a=a, b=b, out=str(out)))
    line = json.loads(out.read_text())
    assert line["mixed_states"] == 10 and line["states"] == 0
    assert line["auc_b_minus_a"] == pytest.approx(1.0)
    # B's top pick succeeds (100), A's top picks are the three failures (0): 100 points apart.
    assert line["top1_points_b_minus_a"] == pytest.approx(100.0)
    assert line["top1_points_p_b_greater"] < 0.01
    # Swapped, B is worse: the one-sided p says no.
    ranking.paired(argparse.Namespace(a=b, b=a, out=str(out)))
    worse = json.loads(out.read_text().splitlines()[-1])
    assert worse["top1_points_b_minus_a"] == pytest.approx(-100.0)
    assert worse["top1_points_p_b_greater"] > 0.99
    # One side's files must be one bundle's.
    with pytest.raises(SystemExit, match="different bundles"):
        ranking.paired(argparse.Namespace(a=[a[0], b[1]], b=b, out=None))
    # Both sides must cover the same label files.
    with pytest.raises(SystemExit, match="different label files"):
        ranking.paired(argparse.Namespace(a=a[:1], b=b, out=None))


def test_headroom_pools_runs_of_one_configuration_and_keeps_lookaheads_apart():
    def run(lookahead, dp, oracle, first=0):
        return {"kind": "headroom", "task": "PickPlaceCan", "policy": "state DP, 5 demos", "lookahead": lookahead, "first_episode": first,
                "dp_outcomes": dp, "oracle": {"32": {"outcomes": oracle}}}

    pooled = ranking_report.headroom_pairs([
        run(0, [1, 1, 0], [0, 0, 0]),
        run(16, [1, 1, 0], [1, 1, 1]),
        run(16, [0, 1], [1, 1], first=3),
    ])
    greedy = pooled[("PickPlaceCan", "state DP, 5 demos", 0, "32")]
    assert (greedy["pairs"], greedy["won"], greedy["lost"]) == (3, 0, 2)
    assert greedy["p"] == 1.0
    ahead = pooled[("PickPlaceCan", "state DP, 5 demos", 16, "32")]
    assert (ahead["pairs"], ahead["won"], ahead["lost"]) == (5, 2, 0)
    assert ahead["dp"] == pytest.approx(60.0) and ahead["oracle"] == pytest.approx(100.0)
    # two wins and no loss: the exact one-sided p is 1/4
    assert ahead["p"] == pytest.approx(0.25)


def test_the_command_line_runs_a_subcommand(tmp_path):
    import json
    import subprocess

    results = tmp_path / "results.jsonl"
    results.write_text(json.dumps({"kind": "choice", "by": "mean AUC over tuning seeds", "seeds": [7000], "mean_auc": {"a": 0.6}, "chosen": "a"}) + "\n")
    script = pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite" / "ranking.py"
    done = subprocess.run([sys.executable, str(script), "report", str(results)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "Chosen by mean AUC over tuning seeds (7000): **a** (of a 0.600)." in done.stdout


def test_label_noise_is_broken_down_by_the_step_states_were_taken_at(tmp_path):
    import argparse
    import json

    import h5py

    # Step 16: the candidate decides (half always succeed); step 24: every run a coin flip.
    rng = np.random.default_rng(5)
    decided = np.repeat(np.array([[1], [0], [1], [0]], float), 3, axis=1)
    path = tmp_path / "noise.hdf5"
    with h5py.File(path, "w") as f:
        for k in range(40):
            g = f.create_group(f"states/state_{k:05d}")
            g.attrs["t"] = 16 if k % 2 == 0 else 24
            g.create_dataset("success_runs", data=(decided if k % 2 == 0 else rng.integers(0, 2, size=(4, 3))).astype(np.int8))
    out = tmp_path / "noise.jsonl"
    ranking.noise(argparse.Namespace(labels=[str(path)], out=str(out)))
    line = json.loads(out.read_text())
    assert line["states"] == 40
    early, late = line["by_step"]["16"], line["by_step"]["24"]
    assert early["states"] == late["states"] == 20
    assert early["icc"] == pytest.approx(1.0) and early["ceiling_auc"] == pytest.approx(1.0)
    assert late["icc"] < 0.5 and late["ceiling_auc"] < 0.8
    # One step only: no breakdown.
    with h5py.File(path, "a") as f:
        for g in f["states"].values():
            g.attrs["t"] = 16
    ranking.noise(argparse.Namespace(labels=[str(path)], out=str(out)))
    assert "by_step" not in json.loads(out.read_text().splitlines()[-1])


def test_step_metrics_split_the_ranking_by_the_step_states_were_taken_at():
    # At t = 24 the score puts the success first, at t = 32 last.
    good = {"t": 24, "success": np.array([1.0, 0.0, 0.0]), "shaped": np.zeros(3), "score": np.array([3.0, 2.0, 1.0])}
    bad = {"t": 32, "success": np.array([1.0, 0.0, 0.0]), "shaped": np.zeros(3), "score": np.array([1.0, 2.0, 3.0])}
    by_step = ranking_stats.step_metrics([good, bad, dict(good)], "score")
    assert set(by_step) == {"24", "32"}
    assert by_step["24"]["states"] == 2 and by_step["24"]["auc"] == 1.0
    assert by_step["32"]["auc"] == 0.0 and by_step["32"]["top1_minus_mean_points"] == pytest.approx(-100 / 3, abs=1e-3)
    assert ranking_stats.step_metrics([good, dict(good)], "score") == {}, "one step: nothing to split"


def test_label_noise_pools_states_carried_on_a_different_number_of_times():
    decided3 = np.repeat(np.array([[1], [0], [1], [0]], float), 3, axis=1)
    decided4 = np.repeat(np.array([[0], [1], [1], [0]], float), 4, axis=1)
    figures = ranking_stats.noise_figures([decided3, decided4])
    assert figures["continuations"] == "3-4" and figures["candidates"] == 4
    assert figures["mixed_states"] == 2 and figures["icc"] == pytest.approx(1.0)
    assert figures["ceiling_auc"] == pytest.approx(1.0)


def test_concordance_with_success_rates_orders_candidates_by_their_rate():
    rates = np.array([1.0, 2 / 3, 1 / 3, 0.0])
    assert ranking_stats.concordance(np.array([4.0, 3.0, 2.0, 1.0]), rates) == 1.0
    assert ranking_stats.concordance(np.array([1.0, 2.0, 3.0, 4.0]), rates) == 0.0
    # Binary rates: the AUC.
    success = np.array([1.0, 0.0, 1.0, 0.0])
    scores = np.array([0.5, 0.1, 0.2, 0.3])
    assert ranking_stats.concordance(scores, success) == ranking_stats.auc(scores, success)
    with pytest.raises(ValueError, match="same success rate"):
        ranking_stats.concordance(scores, np.ones(4))


def test_rate_metrics_read_the_success_rate_over_continuations():
    runs = np.array([[1, 1, 1], [1, 0, 0], [0, 0, 0]], float)
    good = {"success_runs": runs, "score": np.array([3.0, 2.0, 1.0])}
    flat = {"success_runs": np.ones((3, 3)), "score": np.array([3.0, 2.0, 1.0])}
    out = ranking_stats.rate_metrics([good, flat], "score")
    assert out["rate_states"] == 1 and out["rate_concordance"] == 1.0
    assert out["rate_top1_minus_mean_points"] == pytest.approx(100 * (1 - 4 / 9), abs=1e-3)
    assert ranking_stats.rate_metrics([{"success_runs": None, "score": np.zeros(3)}], "score") == {}


def test_the_ensemble_subcommand_writes_the_members_mean_standardized_scores(tmp_path):
    import json
    from types import SimpleNamespace

    # Plan 3 is both members' second choice; A's scale is 1000 times B's. The ensemble file
    # must rank plan 3 first, as the standardized mean does and a raw sum would not.
    a = {"bundle": "a", "labels": ["l.hdf5"], "scores": {"l.hdf5:s0": [1000.0, 0.0, 900.0, 950.0]}}
    b = {"bundle": "b", "labels": ["l.hdf5"], "scores": {"l.hdf5:s0": [0.0, 1.0, 0.9, 0.95]}}
    for name, member in (("a", a), ("b", b)):
        (tmp_path / f"{name}.json").write_text(json.dumps(member))
    out = tmp_path / "ab.json"
    ranking.ensemble(SimpleNamespace(members=[str(tmp_path / "a.json"), str(tmp_path / "b.json")], bundle="a+b", out=str(out)))
    written = json.loads(out.read_text())
    assert written["bundle"] == "a+b" and written["members"] == ["a", "b"] and written["labels"] == ["l.hdf5"]
    assert int(np.argmax(written["scores"]["l.hdf5:s0"])) == 3
    b["scores"] = {"l.hdf5:s1": [0.0, 1.0, 0.9, 0.95]}
    (tmp_path / "b.json").write_text(json.dumps(b))
    with pytest.raises(SystemExit, match="different states"):
        ranking.ensemble(SimpleNamespace(members=[str(tmp_path / "a.json"), str(tmp_path / "b.json")], bundle="a+b", out=str(out)))

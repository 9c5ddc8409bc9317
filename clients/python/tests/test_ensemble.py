"""The ensemble of served bundles: its combination rule on known scores, and two real `lps serve`
processes (different bundles, one reading proprioception) asked together."""

import numpy as np
import pytest

from conftest import CAMERAS, lps, start_server
from lps_client import Client
from lps_client.ensemble import Ensemble, combine, standardized


def test_the_combination_standardizes_each_member_so_a_wide_scale_does_not_decide():
    # Member A prefers plan 0 on a scale 1000 times wider than B, which prefers plan 1; both
    # rank plan 3 second. A raw sum picks plan 0; the standardized mean picks plan 3, the plan
    # both rank high.
    a = np.array([1.0, 0.0, 0.9, 0.95]) * 1000.0
    b = np.array([0.0, 1.0, 0.9, 0.95])
    assert int(np.argmax(a + b)) == 0
    combined = combine([a, b])
    assert int(np.argmax(combined)) == 3
    np.testing.assert_allclose(combined, ((a - a.mean()) / a.std() + (b - b.mean()) / b.std()) / 2)
    # Weights shift the choice: all on A, A's own best.
    assert int(np.argmax(combine([a, b], weights=[1.0, 0.0]))) == 0


def test_a_member_whose_scores_are_all_equal_leaves_the_choice_to_the_others():
    b = np.array([0.2, -0.1, 0.7, 0.3])
    np.testing.assert_array_equal(standardized(np.full(4, 5.0)), np.zeros(4))
    np.testing.assert_allclose(combine([np.full(4, 5.0), b]), standardized(b) / 2)


def test_bad_member_scores_and_weights_are_refused_with_what_was_wrong():
    with pytest.raises(ValueError, match="different numbers of plans"):
        combine([np.zeros(3), np.zeros(4)])
    with pytest.raises(ValueError, match="finite"):
        combine([np.array([0.0, np.nan])])
    with pytest.raises(ValueError, match="weights"):
        combine([np.zeros(2), np.zeros(2)], weights=[1.0, -1.0])
    with pytest.raises(ValueError, match="weights"):
        Ensemble([Client("127.0.0.1:1")], weights=[1.0, 1.0])
    with pytest.raises(ValueError, match="at least one"):
        combine([])


def test_two_real_servers_with_different_bundles_choose_by_their_mean_standardized_score(tmp_path):
    plain, proprio = tmp_path / "plain", tmp_path / "proprio"
    cameras = ["--camera", CAMERAS[0], "--camera", CAMERAS[1]]
    lps("init", "--preset", "tiny", "--action-dim", "7", *cameras, "--seed", "1", "--out", str(plain))
    lps("init", "--preset", "tiny", "--action-dim", "7", *cameras, "--seed", "2", "--proprio", "robot0_eef_pos:3", "--out", str(proprio))
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    rng = np.random.default_rng(3)
    images = {c: rng.integers(0, 256, size=(20, 20, 3), dtype=np.uint8) for c in CAMERAS}
    plans = rng.uniform(-1, 1, size=(24, 16, 7))
    state = np.array([0.1, -0.2, 1.0])
    with start_server(plain, tmp_path / "a") as first, start_server(proprio, tmp_path / "b") as second:
        with Client(first) as a, Client(second) as b:
            alone = [a.score(images, plans).scores, b.score(images, plans, proprio=state).scores]
        assert not np.allclose(standardized(alone[0]), standardized(alone[1])), "the two bundles scored alike"
        expected = sum((s - s.mean()) / s.std() for s in (x.astype(np.float64) for x in alone)) / 2
        with Ensemble([Client(first), Client(second)]) as ensemble:
            result = ensemble.steer(images, plans, proprio=[None, state])
            with pytest.raises(ValueError, match="one entry per member"):
                ensemble.steer(images, plans, proprio=[state])
        for member, own in zip(result.members, alone):
            np.testing.assert_array_equal(member.scores, own)
        np.testing.assert_allclose(result.scores, expected, rtol=1e-6, atol=1e-9)
        assert result.best_index == int(np.argmax(expected))
        np.testing.assert_array_equal(result.best_plan, plans[result.best_index].astype(np.float32))

"""The exact power of the one-sided McNemar test (bench/robosuite/power.py) at known answers."""

import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite"))
import power  # noqa: E402


def test_power_is_exact_where_the_answer_is_known():
    # Every pair won: 5 of 5 rejects at 0.05 (1/32), 4 of 4 cannot (1/16).
    assert power.power(5, 1.0, 0.0, 0.05) == pytest.approx(1.0)
    assert power.power(4, 1.0, 0.0, 0.05) == pytest.approx(0.0)
    # Half the pairs won, none lost, n = 5: only all five discordant rejects, 1/32 of the time.
    assert power.power(5, 0.5, 0.0, 0.05) == pytest.approx(1 / 32)
    # No effect: the test holds its level.
    assert power.power(50, 0.2, 0.2, 0.05) <= 0.05


def test_power_at_thousands_of_pairs_is_finite_and_near_the_normal_approximation():
    # 2000 pairs at 7.75% won / 5.25% lost: about 260 discordant pairs, W ~ N(155, 7.9), and the
    # one-sided 5% test rejects above about 143 of them: power near Phi(1.48) = 0.93.
    assert power.power(2000, 0.0775, 0.0525, 0.05) == pytest.approx(0.93, abs=0.03)
    assert power.power(1000, 0.0775, 0.0525, 0.05) < power.power(2000, 0.0775, 0.0525, 0.05)

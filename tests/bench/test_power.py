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

"""studies.montecarlo.report: Wilson intervals, ranks/Spearman, failure masks, worst ordering."""

from __future__ import annotations

import math

import numpy as np
import pytest

from studies.montecarlo.report import failure_masks, ranks, spearman, wilson, worst_indices


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    # Wilson score interval at z = 1.96, worked by hand from its formula
    [(0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0), (5, 10, 0.2366, 0.7634), (1, 2000, 0.0000883, 0.002827)],
)
def test_wilson(k: int, n: int, lo: float, hi: float) -> None:
    a, b = wilson(k, n)
    assert a == pytest.approx(lo, abs=2e-4 if n < 100 else 2e-6)
    assert b == pytest.approx(hi, abs=2e-4 if n < 100 else 2e-6)


def test_ranks_average_ties_and_put_inf_last() -> None:
    assert ranks(np.array([3.0, 1.0, 2.0, 1.0, np.inf])).tolist() == [4.0, 1.5, 3.0, 1.5, 5.0]


def test_spearman() -> None:
    x = np.arange(20.0)
    assert spearman(x, x**3) == pytest.approx(1.0)
    assert spearman(x, -np.exp(x)) == pytest.approx(-1.0)
    # textbook: d^2 sum = 2 for 5 items with one swapped pair -> 1 - 6*2/(5*24) = 0.9
    assert spearman(np.array([1.0, 2, 3, 4, 5]), np.array([2.0, 1, 3, 4, 5])) == pytest.approx(0.9)
    assert math.isnan(spearman(x, np.ones(20)))


def test_failure_masks_and_worst() -> None:
    figs = {
        "rms_position_error_m": np.array([0.002, 0.02, np.nan, 0.005]),
        "time_saturated_s": np.array([0.0, 0.0, 0.0, 0.7]),
        "diverged": np.array([False, False, True, False]),
        "diverged_at_s": np.array([np.nan, np.nan, 1.5, np.nan]),
    }
    m = failure_masks(figs)
    assert m["rms_above_1cm"].tolist() == [False, True, True, False]
    assert m["saturated_over_0_5s"].tolist() == [False, False, True, True]
    assert m["any"].tolist() == [False, True, True, True]
    assert worst_indices(figs, 3) == [2, 1, 3]

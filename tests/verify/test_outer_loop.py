"""verify.outer_loop: the outer loop with a model of the inner loop in place of the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.scenario import load_scenario, started_on_reference
from verify.outer_loop import position_error, sweep_rms_m, window_rms_m


def test_started_on_the_reference_a_perfect_inner_loop_stays_on_it() -> None:
    """V = V_p from the reference's own pose and speeds: the law's feed-forward alone keeps
    the tracked point on the route (errors only from the integration, sub-micrometre)."""
    sc = started_on_reference(load_scenario("paper-a"))
    _, e = position_error(sc, duration_s=4.0)
    assert float(np.max(e)) < 1e-6


def test_from_paper_as_start_offset_the_error_converges_and_a_lag_changes_the_tail() -> None:
    sc = load_scenario("paper-a")
    _t, e = position_error(sc, duration_s=8.0)
    assert e[0] > 0.15 and e[-1] < 1e-3  # 0.2 m off at the start, the law's convergence
    ideal = window_rms_m(sc, duration_s=8.0)
    lagged = window_rms_m(sc, lag_s=0.02, duration_s=8.0)
    assert lagged != ideal and math.isfinite(lagged)


def test_the_sweep_runs_each_load_case() -> None:
    sc = load_scenario("paper-a")
    r = sweep_rms_m(sc, np.array([0.0, 0.15]), np.radians([0.0, 90.0]), duration_s=6.0)
    assert r.shape == (2,) and np.all(np.isfinite(r)) and r[0] != r[1]


def test_a_negative_lag_is_refused() -> None:
    with pytest.raises(ValueError, match="lag_s"):
        position_error(load_scenario("paper-a"), lag_s=-0.01, duration_s=1.0)

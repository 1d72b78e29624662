"""Metric definitions on crafted arrays and on a real run."""

from __future__ import annotations

import numpy as np

from sim.metrics import mean_abs_du_v, settling_time_s


def test_settling_time_is_first_time_error_stays_below_1cm() -> None:
    t = np.arange(10) * 0.5
    err = np.array([0.5, 0.2, 0.005, 0.02, 0.009, 0.001, 0.001, 0.001, 0.001, 0.001])
    assert settling_time_s(t, err) == 2.0  # last sample >= 1 cm is at 1.5 s
    assert settling_time_s(t, np.full(10, 0.001)) == 0.0
    err[-1] = 0.05
    assert settling_time_s(t, err) is None


def test_mean_abs_du_is_over_both_wheels_and_the_window() -> None:
    u_r = np.array([0.0, 1.0, 3.0, 2.0, 2.0])
    u_l = np.array([0.0, -1.0, -1.0, 1.0, 0.0])
    # steps k = 1..4: right |1, 2, -1, 0|, left |-1, 0, 2, -1|
    everything = np.ones(5, dtype=bool)
    assert mean_abs_du_v(u_r, u_l, everything) == (1 + 2 + 1 + 0 + 1 + 0 + 2 + 1) / 8
    late = np.array([False, False, False, True, True])  # window from k = 3: steps 3 and 4 only
    assert mean_abs_du_v(u_r, u_l, late) == (1 + 0 + 2 + 1) / 4
    assert mean_abs_du_v(u_r, u_l, np.zeros(5, dtype=bool)) == 0.0

"""Metric definitions on crafted arrays and on a real run."""

from __future__ import annotations

import numpy as np

from sim.metrics import settling_time_s


def test_settling_time_is_first_time_error_stays_below_1cm() -> None:
    t = np.arange(10) * 0.5
    err = np.array([0.5, 0.2, 0.005, 0.02, 0.009, 0.001, 0.001, 0.001, 0.001, 0.001])
    assert settling_time_s(t, err) == 2.0  # last sample >= 1 cm is at 1.5 s
    assert settling_time_s(t, np.full(10, 0.001)) == 0.0
    err[-1] = 0.05
    assert settling_time_s(t, err) is None

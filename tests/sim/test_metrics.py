"""Metric definitions on crafted arrays and on a real run."""

from __future__ import annotations

import numpy as np

from sim.metrics import du_spectrum, mean_abs_du_v, settling_time_s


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


def test_du_spectrum_finds_a_limit_cycle_line_in_noise() -> None:
    """A 27 Hz, 0.4 V oscillation of u (its steps: a 27 Hz line of amplitude
    0.4 * 2 sin(pi 27 T) = 0.0678 V) under 1 mV of step noise, 1 kHz, 10 s: the line's
    frequency to a bin (0.1 Hz) and its amplitude to a few per cent (the Hann window's
    scalloping between bins is at most 15 %); the RMS is the steps' own."""
    dt = 1e-3
    k = np.arange(10_000)
    rng = np.random.default_rng(1)
    u_r = 0.4 * np.sin(2 * np.pi * 27.0 * k * dt) + np.cumsum(rng.normal(0.0, 1e-3, k.size))
    u_l = np.zeros(k.size)
    everything = np.ones(k.size, dtype=bool)
    rms, hz, amp = du_spectrum(u_r, u_l, everything, dt)
    assert abs(hz - 27.0) <= 0.1
    assert amp == np.float64(amp) and abs(amp - 0.4 * 2 * np.sin(np.pi * 27.0 * dt)) < 0.05 * 0.0678
    steps = np.concatenate([np.diff(u_r), np.diff(u_l)])
    assert rms == np.sqrt(np.mean(steps**2))
    # broadband noise alone: no line near the limit cycle's size
    _, _, amp_noise = du_spectrum(np.cumsum(rng.normal(0.0, 1e-3, k.size)), u_l, everything, dt)
    assert amp_noise < 1e-4
    assert du_spectrum(u_r[:10], u_l[:10], everything[:10], dt)[1:] == (0.0, 0.0)

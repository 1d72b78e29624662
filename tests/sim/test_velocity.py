"""sim.velocity: the wheel-speed estimators fed with real encoder counts.

The counts come from sim.encoder (floor of the angle, uint24 wrap, wrap-safe difference),
exactly as the controllers see them. Bounds are derived, not fitted: the PLL's angle
state q stays within a few counts, so over a window of W ticks the mean speed estimate
differs from the true mean by at most (|q_end - q_start| + 1 count) / W.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from sim.controller_api import ENCODER_MODULUS
from sim.encoder import count_delta, counts_from_angle
from sim.scenario import SCENARIO_DIR, load_scenario
from sim.velocity import CountDifference, PllChannel, make_wheel_estimator

T_S = 1e-3


def _run(est: PllChannel | CountDifference, phi: Callable[[float], float], cpr: int, n: int,
         offset_counts: int = 0) -> np.ndarray:
    """Speed estimates [rad/s] for the angle phi(t) [rad], counts offset (wrapped) by offset_counts."""
    out = np.zeros(n)
    prev = 0
    for k in range(n):
        c = (counts_from_angle(phi(k * T_S), cpr) + offset_counts) % ENCODER_MODULUS
        dc = count_delta(c, prev) if k else 0
        prev = c
        out[k] = est.update(dc) * 2.0 * math.pi / cpr / T_S
    return out


@pytest.mark.parametrize("cpr", [1024, 4096, 65536])
def test_pll_converges_to_a_constant_speed_with_zero_steady_error(cpr: int) -> None:
    om = 3.3  # rad/s (0.4 m/s on a 0.12 m wheel)
    est = PllChannel(bandwidth_radps=300.0, dt_s=T_S)
    w = _run(est, lambda t: 0.2 + om * t, cpr, 3000)
    tail = w[1000:]  # 1 s after 1 s of settling (time constant 1/bw = 3.3 ms)
    lsb = 2.0 * math.pi / cpr / T_S  # one count per tick [rad/s]: the count difference's step
    assert abs(tail.mean() - om) <= 3.0 * lsb / tail.size  # zero steady error (window bound)
    # and far smoother than the count difference, whose samples jump by a whole lsb
    assert np.abs(tail - om).max() < 0.35 * lsb
    cd = _run(CountDifference(), lambda t: 0.2 + om * t, cpr, 3000)[1000:]
    assert np.sqrt(np.mean((tail - om) ** 2)) < 0.3 * np.sqrt(np.mean((cd - om) ** 2))


@pytest.mark.parametrize("accel", [20.0, -35.0])
def test_pll_follows_a_speed_ramp_with_its_derived_constant_lag(accel: float) -> None:
    """Constant angular acceleration: a type-2 loop (kp, ki on the angle) follows a speed
    ramp with a constant speed error kp/ki alpha = 2 alpha / bw (its integrator needs a
    constant phase error e = alpha/ki, which the kp branch turns into that offset), and no
    drift; the angle error is constant too. Measured here, not assumed zero."""
    cpr = 4096
    bw = 300.0
    est = PllChannel(bandwidth_radps=bw, dt_s=T_S)
    w = _run(est, lambda t: 1.0 * t + 0.5 * accel * t * t, cpr, 2000)
    t = np.arange(2000) * T_S
    true = 1.0 + accel * t
    lsb = 2.0 * math.pi / cpr / T_S
    err = w - true
    expected = -2.0 * accel / bw
    for part in (slice(500, 1250), slice(1250, 2000)):  # the same constant in both halves: no drift
        assert abs(err[part].mean() - expected) <= 3.0 * lsb / 750 + abs(accel) * T_S
    assert np.abs(err[500:] - expected).max() < 0.5 * lsb


@pytest.mark.parametrize("speed", [40.0, -40.0])
def test_pll_unwraps_the_24_bit_count(speed: float) -> None:
    """Counts that wrap past 2^24 (or below 0) give the very same estimates as unwrapped ones."""
    cpr = 65536
    n = 600  # 600 ms at 40 rad/s: ~250,000 counts, crossing the wrap
    start = ENCODER_MODULUS - 100_000 if speed > 0 else 100_000
    a = _run(PllChannel(bandwidth_radps=300.0, dt_s=T_S), lambda t: speed * t, cpr, n, offset_counts=start)
    b = _run(PllChannel(bandwidth_radps=300.0, dt_s=T_S), lambda t: speed * t, cpr, n, offset_counts=0)
    np.testing.assert_array_equal(a, b)
    assert abs(a[-100:].mean() - speed) < 0.01


def test_count_difference_is_the_difference() -> None:
    est = CountDifference()
    assert [est.update(d) for d in (0, 5, -3)] == [0.0, 5.0, -3.0]


@pytest.mark.parametrize(("bw_t", "stable"), [(0.80, True), (0.82, True), (0.84, False), (0.9, False)])
def test_forward_euler_stability_boundary_is_where_derived(bw_t: float, stable: bool) -> None:
    """docs/ALGORITHM.md: with ki = kp^2/4 the error recursion is stable iff bw T < 2(sqrt 2 - 1)
    = 0.828 (the configuration allows bw T <= 0.5). Built directly, past the guard."""
    est = PllChannel(bandwidth_radps=bw_t / T_S, dt_s=T_S)
    est.ticks = 2  # past the seeding ticks
    est.q_counts = 1.0
    for _ in range(3000):
        est.update(0)
    assert (abs(est.q_counts) < 1e-6) == stable


def test_guard_names_the_field_and_the_range() -> None:
    with pytest.raises(ConfigError, match=r"estimator.bandwidth_radps = 501.*\(0, 500\] rad/s at rates.inner_hz = 1000"):
        make_wheel_estimator("pll", bandwidth_radps=501.0, inner_hz=1000)
    make_wheel_estimator("pll", bandwidth_radps=500.0, inner_hz=1000)  # kp T = 1: allowed
    make_wheel_estimator("count-difference", bandwidth_radps=1e4, inner_hz=1000)  # unused there
    with pytest.raises(ConfigError, match=r"estimator\.kind = 'kalman'"):
        make_wheel_estimator("kalman", bandwidth_radps=300.0, inner_hz=1000)


@pytest.mark.parametrize(
    ("section", "needle"),
    [
        ('[estimator]\nbandwidth_radps = 600.0\n', "x.toml:estimator.bandwidth_radps = 600.0"),
        ('[rates]\ninner_hz = 500\n', "x.toml:estimator.bandwidth_radps = 300.0"),  # default bw, slower loop
        ('[estimator]\nkind = "pll2"\n', "x.toml:estimator.kind = 'pll2'"),
        ('[estimator]\nbandwidth_radps = -1\n', "x.toml:estimator.bandwidth_radps = -1.0"),
        ('[estimator]\ngain = 3\n', "x.toml:estimator.gain"),
    ],
)
def test_scenario_estimator_section_errors(tmp_path: Path, section: str, needle: str) -> None:
    text = (SCENARIO_DIR / "paper-a.toml").read_text(encoding="utf-8").replace("[load]", section + "\n[load]")
    p = tmp_path / "x.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_scenario(p)
    assert needle in str(exc.value)


def test_scenario_estimator_section_is_read(tmp_path: Path) -> None:
    text = (SCENARIO_DIR / "paper-a.toml").read_text(encoding="utf-8").replace(
        "[load]", '[estimator]\nkind = "count-difference"\n\n[load]')
    p = tmp_path / "x.toml"
    p.write_text(text, encoding="utf-8")
    assert load_scenario(p).estimator.kind == "count-difference"
    assert load_scenario("paper-a").estimator.kind == "pll"
    assert load_scenario("paper-a").estimator.bandwidth_radps == 300.0

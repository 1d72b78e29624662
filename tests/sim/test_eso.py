"""The ESO (8)-(9) converges on a known disturbance."""

from __future__ import annotations

import math

import pytest

from sim.eso import EsoChannel
from sim.params import EsoGains


def _run(f0, t_end: float = 3.0, hz: int = 1000) -> tuple[list[float], list[float]]:  # type: ignore[no-untyped-def]
    """x1dot = f0(t) + b0 u integrated finely between ESO samples; returns (f0, x2hat)."""
    b0, dt = 1.16, 1.0 / hz
    eso = EsoChannel(EsoGains(), b0=b0, dt_s=dt)
    x1, sub = 0.3, 20
    truth, est = [], []
    for k in range(int(t_end * hz)):
        t = k * dt
        u = 2.0 * math.sin(3.0 * t)
        eso.update(x1, u)
        truth.append(f0(t))
        est.append(eso.x2hat)
        for j in range(sub):  # midpoint integration of the true system under ZOH u
            tm = t + (j + 0.5) * dt / sub
            x1 += dt / sub * (f0(tm) + b0 * u)
    return truth, est


def test_eso_converges_on_constant_disturbance() -> None:
    truth, est = _run(lambda t: -5.0)
    assert est[0] == 0.0
    tail = [abs(e - f) for e, f in zip(est[-1000:], truth[-1000:], strict=True)]
    assert max(tail) < 1e-6  # exact in the limit: a constant is in the observer model


def test_eso_tracks_slow_sinusoidal_disturbance() -> None:
    truth, est = _run(lambda t: 4.0 * math.sin(2 * math.pi * 0.5 * t))
    tail = [abs(e - f) for e, f in zip(est[-1500:], truth[-1500:], strict=True)]
    assert max(tail) < 0.05 * 4.0  # lag of a 0.5 Hz signal behind ~150 rad/s poles


def test_eso_first_update_only_initialises() -> None:
    eso = EsoChannel(EsoGains(), b0=1.0, dt_s=1e-3)
    eso.update(0.42, 10.0)
    assert (eso.x1hat, eso.x2hat, eso.started) == (0.42, 0.0, True)
    eso.update(0.42, 0.0)
    assert eso.x1hat == pytest.approx(0.42)


def test_eso_at_100_hz_limit_cycles_on_small_disturbances_and_diverges_on_large_ones() -> None:
    """The paper's T = 0.01 s gives beta1 T = 3, past forward Euler's limit of 2: inside fal's
    linear zone the observer is unstable, so it settles into a bounded limit cycle with a
    disturbance estimate off by a few m/s^2 whatever the disturbance's size, and diverges
    when the disturbance is large. At 200 Hz (beta1 T = 1.5) the same cases converge."""
    for amp in (0.01, 1.0):
        truth, est = _run(lambda t, a=amp: a * math.sin(2 * math.pi * 0.5 * t), t_end=30.0, hz=100)
        tail = [abs(e - f) for e, f in zip(est[-1000:], truth[-1000:], strict=True)]
        assert all(math.isfinite(e) for e in est) and max(tail) < 10.0  # bounded
        assert max(tail) > 1.0  # but not converging: a limit cycle
        truth, est = _run(lambda t, a=amp: a * math.sin(2 * math.pi * 0.5 * t), t_end=30.0, hz=200)
        assert max(abs(e - f) for e, f in zip(est[-1000:], truth[-1000:], strict=True)) < 0.05 * amp
    _, est = _run(lambda t: 100.0 * math.sin(2 * math.pi * 0.5 * t), t_end=30.0, hz=100)
    assert not all(math.isfinite(e) and abs(e) < 1e6 for e in est)  # diverged

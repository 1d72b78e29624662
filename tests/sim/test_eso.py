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

"""firmware.fixed_controller: the firmware model behind the Controller boundary, against the float."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from firmware.fixed_controller import FixedPointController, fixed_config
from firmware_model.qformats import FRAC_INT
from sim.closed_loop import simulate
from sim.controller_api import RefSample
from sim.controllers import EsoSmcController, make_controller
from sim.scenario import Scenario, load_scenario


def test_closed_loop_tracks_the_float_within_a_millimetre() -> None:
    sc = load_scenario("paper-a")
    rf = simulate(sc, make_controller("eso-smc", sc), duration_s=3.0)
    fx = FixedPointController(sc)
    rx = simulate(sc, fx, duration_s=3.0)
    dev = np.hypot(rf.x_m - rx.x_m, rf.y_m - rx.y_m)
    assert dev.max() < 1e-3
    assert rx.controller == "fixed"
    assert fx.fm.diag.total == 0  # no overflow events


def test_same_counts_give_nearly_the_same_voltages() -> None:
    """Open loop: replay the float run's counts and references into both controllers."""
    sc = load_scenario("paper-b")
    rf = simulate(sc, make_controller("eso-smc", sc), duration_s=2.0)
    from sim.controller_api import RefSample

    fl = make_controller("eso-smc", sc)
    fx = FixedPointController(sc)
    pose0 = (sc.initial.x_m, sc.initial.y_m, sc.initial.theta_rad)
    for c in (fl, fx):
        c.reset(pose0=pose0, enc_r0=int(rf.enc_r[0]), enc_l0=int(rf.enc_l[0]))
    du = []
    dv = []
    for k in range(len(rf.t_s)):
        ref = RefSample(
            x_m=float(rf.x_ref_m[k]), y_m=float(rf.y_ref_m[k]), theta_rad=float(rf.theta_ref_rad[k]),
            v_mps=float(rf.v_ref_mps[k]), w_radps=float(rf.w_ref_radps[k]),
        )
        a = fl.step(int(rf.enc_r[k]), int(rf.enc_l[k]), ref)
        b = fx.step(int(rf.enc_r[k]), int(rf.enc_l[k]), ref)
        du.append(max(abs(a[0] - b[0]), abs(a[1] - b[1])))
        ta, tb = fl.telemetry(), fx.telemetry()
        dv.append(abs(ta.x_odo_m - tb.x_odo_m) + abs(ta.y_odo_m - tb.y_odo_m))
    # Replayed counts do not respond to the voltages, so ESO + SMC have a neutral direction
    # (x2hat + b0 u is fixed by the measurements, the split between them is not): rounding
    # differences integrate and the voltages drift apart after ~0.2 s. Compare before that;
    # the closed loop test above is the real check.
    assert max(du[:100]) < 1e-3
    assert max(dv) < 2e-6  # odometry: same counts, 1 um Q11.20 output resolution


def test_quantizer_error_becomes_config_error() -> None:
    sc = load_scenario("paper-a")
    bad = dataclasses.replace(sc, gains=dataclasses.replace(sc.gains, kinematic=dataclasses.replace(sc.gains.kinematic, k1_per_s=5000.0)))
    with pytest.raises(ConfigError, match=r"gains\.kinematic\.k1_per_s = 5000\.0.*Q10\.21"):
        fixed_config(bad)


def test_telemetry_and_status_counts() -> None:
    sc = load_scenario("paper-a")
    fx = FixedPointController(sc, instrumented=True)
    simulate(sc, fx, duration_s=0.5)
    t = fx.telemetry()
    assert abs(t.x_odo_m - 3.0) < 0.5 and abs(t.theta_odo_rad) < 1.5
    assert sum(fx.status_counts) == 500


STALLED = Path(__file__).resolve().parents[1] / "data" / "stalled-drive.toml"


def _integrals(ctl: FixedPointController | EsoSmcController,
               sc: Scenario) -> list[tuple[float, float]]:
    """Both SMC integrals after every tick of a closed-loop run of `sc`."""
    rows: list[tuple[float, float]] = []
    step = ctl.step

    def recording_step(enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = step(enc_r, enc_l, ref)
        if isinstance(ctl, FixedPointController):
            rows.append((ctl.fm.smc_v.integ / 2**FRAC_INT, ctl.fm.smc_w.integ / 2**FRAC_INT))
        else:
            rows.append((ctl.smc_v.integral, ctl.smc_w.integral))
        return u

    ctl.step = recording_step  # type: ignore[method-assign]
    simulate(sc, ctl)
    return rows


def test_stalled_drive_clamps_the_integrals_as_the_float_does() -> None:
    """tests/data/stalled-drive.toml (the plant's motor at 1 % torque) drives both SMC
    integrals into their clamp: the model's integral reaches exactly +limit (Q4.27), never
    passes it, and agrees with the float controller's tick by tick."""
    sc = load_scenario(STALLED)
    lim = sc.gains.smc.integral_limit
    fx = FixedPointController(sc)
    fixed = _integrals(fx, sc)
    flt = _integrals(EsoSmcController(sc), sc)
    assert fx.fm.diag.total == 0
    assert fx.config.ilim_q27 == lim * 2**FRAC_INT
    for ch in (0, 1):
        seq = [r[ch] for r in fixed]
        assert max(abs(i) for i in seq) == lim
        first = seq.index(lim)
        assert all(i == lim for i in seq[first:])  # held there to the end of the run
        assert len(seq) - first > 300
        assert max(abs(a[ch] - b[ch]) for a, b in zip(fixed, flt, strict=True)) < 1e-4
        assert [r[ch] == lim for r in flt] == [i == lim for i in seq]

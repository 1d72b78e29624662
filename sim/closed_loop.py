"""The closed loop at the inner rate: plant + reference + any Controller -> SimResult.

Per inner tick k: sample the plant's encoder counts at t_k, give them and the reference
sample to the controller, log, then hold its voltages over [t_k, t_k + T) in the plant.
The HIL loop runs the same sequence with a CAN bus between controller and plant, so
`SimResult.enc_r/enc_l/u_r/u_l` are the sequences it compares bit for bit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from common.errors import SimulationDiverged
from sim.controller_api import Controller
from sim.plant import Plant
from sim.reference import build_reference
from sim.scenario import Scenario

F64 = NDArray[np.float64]
ProgressFn = Callable[[float], None]


@dataclass(frozen=True, kw_only=True)
class SimResult:
    """Time series (one row per inner tick t_k) and the parameters used."""

    scenario: Scenario
    controller: str
    t_s: F64
    # plant truth at t_k (tracked point, body velocities)
    x_m: F64
    y_m: F64
    theta_rad: F64
    v_mps: F64
    w_radps: F64
    # reference robot at t_k
    x_ref_m: F64
    y_ref_m: F64
    theta_ref_rad: F64
    v_ref_mps: F64
    w_ref_radps: F64
    # controller telemetry after its step at t_k
    v_cmd_mps: F64
    w_cmd_radps: F64
    v_meas_mps: F64
    w_meas_radps: F64
    x_odo_m: F64
    y_odo_m: F64
    theta_odo_rad: F64
    f0hat_v_mps2: F64
    f0hat_w_radps2: F64
    # the boundary signals: counts in, voltages out (bit-exact sequences for the HIL)
    enc_r: NDArray[np.int64]
    enc_l: NDArray[np.int64]
    u_r_v: F64
    u_l_v: F64
    saturated: NDArray[np.bool_]
    # plant's true f0 = Vdot - b0 u at t_k with the voltages held over the last period
    f0_true_v_mps2: F64
    f0_true_w_radps2: F64
    wall_time_s: float = field(default=0.0)
    # (right, left) plant time over the whole run at the drive's current limit and slipping
    # (sim.plant; zero with the limits off)
    time_current_limited_s: tuple[float, float] = (0.0, 0.0)
    time_slipping_s: tuple[float, float] = (0.0, 0.0)

    @property
    def position_error_m(self) -> F64:
        return np.hypot(self.x_m - self.x_ref_m, self.y_m - self.y_ref_m)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every time series by name (for .npz / .csv)."""
        skip = {"scenario", "controller", "wall_time_s", "time_current_limited_s", "time_slipping_s"}
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    def io_sequences(self) -> tuple[NDArray[np.int64], NDArray[np.int64], F64, F64]:
        """(enc_r, enc_l, u_r, u_l): what crossed the controller boundary, tick by tick."""
        return self.enc_r, self.enc_l, self.u_r_v, self.u_l_v


def simulate(
    scenario: Scenario,
    controller: Controller,
    *,
    duration_s: float | None = None,
    progress: ProgressFn | None = None,
) -> SimResult:
    """Run `controller` against the plant of `scenario` for duration_s (default: the scenario's).

    Raises SimulationDiverged if the voltages or the velocities become non-finite."""
    t_wall = time.perf_counter()
    dur = scenario.duration_s if duration_s is None else duration_s
    dt = scenario.rates.inner_dt_s
    n = max(1, round(dur / dt))
    plant = Plant(scenario)
    refs = build_reference(scenario, n)
    samples = refs.samples()
    ini = scenario.initial
    enc_r0, enc_l0 = plant.encoder_counts()
    controller.reset(pose0=(ini.x_m, ini.y_m, ini.theta_rad), enc_r0=enc_r0, enc_l0=enc_l0)

    cols: dict[str, list[float]] = {
        k: [0.0] * n
        for k in (
            "x", "y", "th", "v", "w", "vc", "wc", "vm", "wm", "xo", "yo", "tho",
            "f1h", "f2h", "ur", "ul", "f1", "f2",
        )
    }
    er = [0] * n
    el = [0] * n
    sat = [False] * n
    c = cols
    every = max(1, n // 100)
    for k in range(n):
        st = plant.state
        c_r, c_l = plant.encoder_counts()
        u_r, u_l = controller.step(c_r, c_l, samples[k])
        if not math.isfinite(u_r + u_l + st[3] + st[4]):
            raise SimulationDiverged(k * dt, f"u = ({u_r}, {u_l}) V, V = ({st[3]}, {st[4]})")
        tel = controller.telemetry()
        f1, f2 = plant.f0_true()
        c["x"][k], c["y"][k], c["th"][k], c["v"][k], c["w"][k] = st[0], st[1], st[2], st[3], st[4]
        c["vc"][k], c["wc"][k], c["vm"][k], c["wm"][k] = tel.v_cmd_mps, tel.w_cmd_radps, tel.v_meas_mps, tel.w_meas_radps
        c["xo"][k], c["yo"][k], c["tho"][k] = tel.x_odo_m, tel.y_odo_m, tel.theta_odo_rad
        c["f1h"][k], c["f2h"][k], c["f1"][k], c["f2"][k] = tel.f0hat_v_mps2, tel.f0hat_w_radps2, f1, f2
        c["ur"][k], c["ul"][k] = u_r, u_l
        er[k], el[k], sat[k] = c_r, c_l, tel.saturated
        plant.advance(u_r, u_l, dt)
        if progress is not None and k % every == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)

    a = {k: np.asarray(v, dtype=np.float64) for k, v in cols.items()}
    return SimResult(
        scenario=scenario, controller=controller.name, t_s=refs.t_s[:n],
        x_m=a["x"], y_m=a["y"], theta_rad=a["th"], v_mps=a["v"], w_radps=a["w"],
        x_ref_m=refs.x_m[:n], y_ref_m=refs.y_m[:n], theta_ref_rad=refs.theta_rad[:n],
        v_ref_mps=refs.v_mps[:n], w_ref_radps=refs.w_radps[:n],
        v_cmd_mps=a["vc"], w_cmd_radps=a["wc"], v_meas_mps=a["vm"], w_meas_radps=a["wm"],
        x_odo_m=a["xo"], y_odo_m=a["yo"], theta_odo_rad=a["tho"],
        f0hat_v_mps2=a["f1h"], f0hat_w_radps2=a["f2h"],
        enc_r=np.asarray(er, dtype=np.int64), enc_l=np.asarray(el, dtype=np.int64),
        u_r_v=a["ur"], u_l_v=a["ul"], saturated=np.asarray(sat, dtype=np.bool_),
        f0_true_v_mps2=a["f1"], f0_true_w_radps2=a["f2"],
        wall_time_s=time.perf_counter() - t_wall,
        time_current_limited_s=(plant.time_current_limited_r_s, plant.time_current_limited_l_s),
        time_slipping_s=(plant.time_slipping_r_s, plant.time_slipping_l_s),
    )

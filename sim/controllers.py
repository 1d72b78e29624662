"""The float controllers: the paper's ESO + SMC cascade and a conventional PI cascade.

Both run exactly the per-tick sequence of docs/ALGORITHM.md (steps 1-3 and 6 shared;
4-5 differ), so the fixed-point firmware model can be compared with them tick by tick.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from common.errors import ConfigError
from sim.controller_api import Controller, RefSample, Telemetry
from sim.encoder import count_delta
from sim.eso import EsoChannel
from sim.kinematic import kinematic_law, tracking_errors
from sim.odometry import Odometry
from sim.params import nominal_b0
from sim.smc import SmcChannel
from sim.velocity import make_wheel_estimator

if TYPE_CHECKING:
    from sim.scenario import Scenario

CONTROLLER_NAMES: tuple[str, ...] = ("eso-smc", "baseline")


class _Cascade:
    """Steps 1-3 (velocity estimate, odometry, outer loop) and 6 (voltages, saturation) of the contract."""

    name = "cascade"

    def __init__(self, scenario: Scenario) -> None:
        robot = scenario.robot
        self.r_m = robot.r_m
        self.b_m = robot.b_m
        self.d_m = scenario.load.d_m
        self.kin = scenario.gains.kinematic
        self.supply_v = scenario.drive.supply_v
        self.dt_s = scenario.rates.inner_dt_s
        self.outer_dt_s = scenario.rates.outer_dt_s
        self.n_inner = scenario.rates.inner_per_outer
        self.rad_per_count = 2.0 * math.pi / scenario.drive.encoder_cpr
        self.odo = Odometry(
            r_m=robot.r_m, b_m=robot.b_m, d_m=scenario.load.d_m,
            alpha_rad=scenario.load.alpha_rad, cpr=scenario.drive.encoder_cpr,
        )
        est = scenario.estimator
        est.validate(inner_hz=scenario.rates.inner_hz)
        self.est_r = make_wheel_estimator(est.kind, bandwidth_radps=est.bandwidth_radps, inner_hz=scenario.rates.inner_hz)
        self.est_l = make_wheel_estimator(est.kind, bandwidth_radps=est.bandwidth_radps, inner_hz=scenario.rates.inner_hz)
        self.prev_r = 0
        self.prev_l = 0
        self.k = 0
        self.v_p = 0.0
        self.w_p = 0.0
        self.vdot_p = 0.0
        self.wdot_p = 0.0
        self.u_r = 0.0
        self.u_l = 0.0
        self.saturated_prev = False
        self.v_meas = 0.0
        self.w_meas = 0.0
        self.om_r = 0.0
        self.om_l = 0.0

    def reset(self, *, pose0: tuple[float, float, float], enc_r0: int, enc_l0: int) -> None:
        self.prev_r = enc_r0
        self.prev_l = enc_l0
        self.odo.reset(pose0)
        self.est_r.reset()
        self.est_l.reset()
        self.k = 0
        self.v_p = self.w_p = self.vdot_p = self.wdot_p = 0.0
        self.u_r = self.u_l = 0.0
        self.saturated_prev = False
        self.v_meas = self.w_meas = self.om_r = self.om_l = 0.0
        self._reset_inner()

    def _reset_inner(self) -> None:
        raise NotImplementedError

    def _inner(self) -> tuple[float, float]:
        """Steps 4-5: return the unclamped wheel voltages (u_r, u_l) [V]."""
        raise NotImplementedError

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        k = self.k
        # 1. wrap-safe count differences (0 at k = 0: no difference yet), then each wheel's
        # speed estimate from them (sim.velocity), in counts per tick
        if k == 0:
            dc_r = dc_l = 0
        else:
            dc_r = count_delta(enc_r, self.prev_r)
            dc_l = count_delta(enc_l, self.prev_l)
        self.prev_r = enc_r
        self.prev_l = enc_l
        self.om_r = self.est_r.update(dc_r) * self.rad_per_count / self.dt_s
        self.om_l = self.est_l.update(dc_l) * self.rad_per_count / self.dt_s
        self.v_meas = self.r_m * (self.om_r + self.om_l) / 2.0
        self.w_meas = self.r_m * (self.om_r - self.om_l) / (2.0 * self.b_m)
        # 2. odometry
        self.odo.update(dc_r, dc_l)
        # 3. outer loop every N inner ticks; V_p and Vdot_p held in between
        if k % self.n_inner == 0:
            errors = tracking_errors(
                self.odo.com_pose(), (ref.x_m, ref.y_m, ref.theta_rad), self.d_m
            )
            v_new, w_new = kinematic_law(errors, ref.v_mps, ref.w_radps, self.kin)
            if k == 0:
                self.vdot_p = self.wdot_p = 0.0
            else:
                self.vdot_p = (v_new - self.v_p) / self.outer_dt_s
                self.wdot_p = (w_new - self.w_p) / self.outer_dt_s
            self.v_p = v_new
            self.w_p = w_new
        self.k = k + 1
        if k == 0:
            self._start_inner()
            self.u_r = self.u_l = 0.0
            self.saturated_prev = False
            return 0.0, 0.0
        u_r, u_l = self._inner()
        # 6. wheel voltages, clamped to the supply
        lim = self.supply_v
        sat = False
        if u_r > lim:
            u_r, sat = lim, True
        elif u_r < -lim:
            u_r, sat = -lim, True
        if u_l > lim:
            u_l, sat = lim, True
        elif u_l < -lim:
            u_l, sat = -lim, True
        self.saturated_prev = sat
        self.u_r = u_r
        self.u_l = u_l
        return u_r, u_l

    def _start_inner(self) -> None:
        """Hook for k = 0 (the ESO skips this tick)."""

    def _f0hat(self) -> tuple[float, float]:
        return 0.0, 0.0

    def telemetry(self) -> Telemetry:
        x, y, th = self.odo.com_pose()
        f1, f2 = self._f0hat()
        return Telemetry(
            v_meas_mps=self.v_meas, w_meas_radps=self.w_meas,
            v_cmd_mps=self.v_p, w_cmd_radps=self.w_p,
            f0hat_v_mps2=f1, f0hat_w_radps2=f2,
            x_odo_m=x, y_odo_m=y, theta_odo_rad=th, saturated=self.saturated_prev,
        )


class EsoSmcController(_Cascade):
    """The paper's double closed loop: kinematic law (15), ESO (8)-(9), integral SMC (17)."""

    name = "eso-smc"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        b01, b02 = nominal_b0(scenario.robot)
        g = scenario.gains
        self.eso_v = EsoChannel(g.eso, b0=b01, dt_s=self.dt_s)
        self.eso_w = EsoChannel(g.eso, b0=b02, dt_s=self.dt_s)
        self.smc_v = SmcChannel(g.smc, b0=b01, dt_s=self.dt_s)
        self.smc_w = SmcChannel(g.smc, b0=b02, dt_s=self.dt_s)

    def _reset_inner(self) -> None:
        self.eso_v.reset()
        self.eso_w.reset()
        self.smc_v.reset()
        self.smc_w.reset()

    def _inner(self) -> tuple[float, float]:
        # 4. ESO from the voltages applied over the last period (after saturation)
        self.eso_v.update(self.v_meas, self.u_r + self.u_l)
        self.eso_w.update(self.w_meas, self.u_r - self.u_l)
        # 5. SMC on the measured velocity
        sat = self.saturated_prev
        u1 = self.smc_v.update(self.v_p - self.v_meas, self.vdot_p, self.eso_v.x2hat, sat)
        u2 = self.smc_w.update(self.w_p - self.w_meas, self.wdot_p, self.eso_w.x2hat, sat)
        # 6. u_r = (u1 + u2)/2, u_l = (u1 - u2)/2 (clamped by the caller)
        return (u1 + u2) / 2.0, (u1 - u2) / 2.0

    def _f0hat(self) -> tuple[float, float]:
        return self.eso_v.x2hat, self.eso_w.x2hat


class BaselineController(_Cascade):
    """Conventional cascade standing in for the paper's unidentified method [16].

    Same kinematic law (15); each wheel's speed is held by a PI loop, u = kp e + ki I_e,
    e = om_ref - om_meas with om_ref = (v_p +/- b w_p)/r; I_e frozen while the previous
    output saturated. No feed-forward and no disturbance estimate.
    """

    name = "baseline"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self.kp = scenario.gains.baseline.kp_v_per_radps
        self.ki = scenario.gains.baseline.ki_v_per_rad
        self.int_r = 0.0
        self.int_l = 0.0

    def _reset_inner(self) -> None:
        self.int_r = 0.0
        self.int_l = 0.0

    def _inner(self) -> tuple[float, float]:
        e_r = (self.v_p + self.b_m * self.w_p) / self.r_m - self.om_r
        e_l = (self.v_p - self.b_m * self.w_p) / self.r_m - self.om_l
        if not self.saturated_prev:
            self.int_r += self.dt_s * e_r
            self.int_l += self.dt_s * e_l
        u_r = self.kp * e_r + self.ki * self.int_r
        u_l = self.kp * e_l + self.ki * self.int_l
        return u_r, u_l


def make_controller(name: str, scenario: Scenario) -> Controller:
    """Build a float controller by name: "eso-smc" (the paper's) or "baseline" (PI cascade)."""
    if name == "eso-smc":
        return EsoSmcController(scenario)
    if name == "baseline":
        return BaselineController(scenario)
    raise ConfigError("controller", name, f"one of {', '.join(CONTROLLER_NAMES)}")

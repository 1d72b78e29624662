"""The firmware model behind the sim.controller_api.Controller boundary (name "fixed").

Quantises the scenario's float parameters with firmware_model.config (FixedConfigError is
re-raised as common.errors.ConfigError so the CLI prints it), converts each outer tick's
RefSample to the integer reference at the boundary, runs the integer step and converts
(u_r, u_l) and the telemetry back to SI floats. Used by sim.closed_loop.simulate,
`ddmr compare` and the HIL controller node.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from common.errors import ConfigError, DdmrError
from firmware_model import qformats as qf
from firmware_model.boundary import angle_to_bam, angle_to_turns48, from_q, to_q32, turns48_to_angle
from firmware_model.config import FixedConfig, FloatParams, quantize_config
from firmware_model.controller import FmController, Status
from firmware_model.errors import FixedConfigError
from firmware_model.instrument import InstrumentedFmController
from sim.controller_api import RefSample, Telemetry
from sim.params import nominal_b0

if TYPE_CHECKING:
    from sim.scenario import Scenario


def float_params(scenario: Scenario) -> FloatParams:
    """The firmware's float parameters from a scenario (b0 from sim.params.nominal_b0)."""
    r, ld, g, rt, dr = scenario.robot, scenario.load, scenario.gains, scenario.rates, scenario.drive
    b01, b02 = nominal_b0(r)
    return FloatParams(
        r_m=r.r_m, b_m=r.b_m, encoder_cpr=dr.encoder_cpr, supply_v=dr.supply_v,
        inner_hz=rt.inner_hz, outer_hz=rt.outer_hz, d_m=ld.d_m, alpha_rad=ld.alpha_rad,
        k1_per_s=g.kinematic.k1_per_s, k2_per_m2=g.kinematic.k2_per_m2, k3_per_m=g.kinematic.k3_per_m,
        beta1_per_s=g.eso.beta1_per_s, beta2_per_s2=g.eso.beta2_per_s2,
        eso_sigma=g.eso.sigma, eso_delta=g.eso.delta,
        h1=g.smc.h1, h2_per_s=g.smc.h2_per_s, h3=g.smc.h3, smc_sigma=g.smc.sigma,
        smc_delta=g.smc.delta, integral_limit=g.smc.integral_limit, b0_v=b01, b0_w=b02,
        estimator=scenario.estimator.kind, pll_bandwidth_radps=scenario.estimator.bandwidth_radps,
        smc_boundary=g.smc.boundary_layer,
    )


def fixed_config(scenario: Scenario) -> FixedConfig:
    """Quantise a scenario; a parameter that does not fit raises common.errors.ConfigError."""
    try:
        return quantize_config(float_params(scenario))
    except FixedConfigError as exc:
        raise ConfigError(exc.field, exc.value, f"{exc.allowed} (fixed-point firmware)") from exc


class FixedPointController:
    """sim.controller_api.Controller running the integer firmware model."""

    name = "fixed"

    def __init__(self, scenario: Scenario, *, instrumented: bool = False) -> None:
        self.config = fixed_config(scenario)
        self.instrumented = instrumented
        self.fm: FmController = self._make_fm(self.config)
        self.last_status = Status.OK
        self.status_counts = [0] * len(Status)

    def _make_fm(self, cfg: FixedConfig) -> FmController:
        return InstrumentedFmController(cfg) if self.instrumented else FmController(cfg)

    def bind_config(self, cfg: FixedConfig) -> None:
        """A committed parameter set (the controller node's parameter service, while the
        drive is disabled): the controller starts again on it; reset() follows before a step."""
        self.config = cfg
        self.fm = self._make_fm(cfg)

    def reset(self, *, pose0: tuple[float, float, float], enc_r0: int, enc_l0: int) -> None:
        x0, y0, th0 = pose0
        turns, frac = angle_to_turns48(th0)
        self.fm.reset(
            x0_q20=to_q32(x0, qf.FRAC_POS), y0_q20=to_q32(y0, qf.FRAC_POS),
            th0_frac48=frac, th0_turns=turns, enc_r0=enc_r0, enc_l0=enc_l0,
        )
        self.last_status = Status.OK
        self.status_counts = [0] * len(Status)

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        fm = self.fm
        if fm.outer_due():
            fm.set_reference(
                to_q32(ref.x_m, qf.FRAC_POS), to_q32(ref.y_m, qf.FRAC_POS), angle_to_bam(ref.theta_rad),
                to_q32(ref.v_mps, qf.FRAC_VEL), to_q32(ref.w_radps, qf.FRAC_VEL),
            )
        st = fm.step(enc_r, enc_l)
        self.last_status = st
        self.status_counts[st] += 1
        return from_q(fm.u_r, qf.FRAC_VOLT), from_q(fm.u_l, qf.FRAC_VOLT)

    def telemetry(self) -> Telemetry:
        fm = self.fm
        fm.update_com_pose()
        return Telemetry(
            v_meas_mps=from_q(fm.v_meas, qf.FRAC_VEL), w_meas_radps=from_q(fm.w_meas, qf.FRAC_VEL),
            v_cmd_mps=from_q(fm.v_p, qf.FRAC_VEL), w_cmd_radps=from_q(fm.w_p, qf.FRAC_VEL),
            f0hat_v_mps2=from_q(fm.eso_v.x2hat, qf.FRAC_ACC),
            f0hat_w_radps2=from_q(fm.eso_w.x2hat, qf.FRAC_ACC),
            x_odo_m=from_q(fm.x_com, qf.FRAC_POS), y_odo_m=from_q(fm.y_com, qf.FRAC_POS),
            theta_odo_rad=turns48_to_angle(fm.turns, fm.th_frac), saturated=fm.saturated,
        )


def quantizer_accepts(scenario: Scenario) -> str | None:
    """None if the fixed-point firmware's quantizer takes the scenario's gains, else why not
    (studies.tune's `accept`: a tuned gain the firmware cannot hold is never proposed)."""
    try:
        fixed_config(scenario)
    except DdmrError as exc:
        return str(exc)
    return None

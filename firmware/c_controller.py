"""The C firmware behind the sim.controller_api.Controller boundary (name "c").

`CFirmwareController` is firmware.fixed_controller.FixedPointController with the integer step
run by the C code (firmware/, through firmware.cbind) instead of the Python model:
same quantisation, same boundary conversions, same telemetry. `LockstepController` runs
both side by side on the same inputs and counts every tick whose outputs or state words
differ (the bit-exact check of `ddmr firmware report` and tests/firmware).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from typing import TYPE_CHECKING

from common.errors import DdmrError
from firmware import cbind, cbuild, ctrace
from firmware.fixed_controller import FixedPointController
from firmware_model import qformats as qf
from firmware_model.boundary import angle_to_bam, angle_to_turns48, to_q32
from firmware_model.controller import FmController
from sim.controller_api import RefSample, Telemetry

if TYPE_CHECKING:
    from firmware_model.fixed_config import FixedConfig
    from sim.scenario import Scenario


class FirmwareUnavailable(DdmrError):
    """The C firmware's host library could not be built or loaded."""


@lru_cache(maxsize=1)
def host_library() -> ctypes.CDLL:
    """Build (if stale) and load build/firmware/host/libfm.so once per process."""
    try:
        art = cbuild.build(("host",))
        return cbind.load_library(art.host_lib)
    except (cbuild.FirmwareBuildError, OSError, RuntimeError) as exc:
        raise FirmwareUnavailable(f"C firmware host build: {exc}") from exc


class CFirmwareController(FixedPointController):
    """sim.controller_api.Controller running the C firmware (bit-exact with "fixed")."""

    name = "c"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)

    def _make_fm(self, cfg: FixedConfig) -> FmController:
        return cbind.CController(host_library(), cfg)  # type: ignore[return-value]


class LockstepController:
    """Runs the Python model and the C firmware on the same inputs; returns the model's
    outputs and counts the ticks where any output or state word differs."""

    name = "lockstep"

    def __init__(self, scenario: Scenario) -> None:
        self.model = FixedPointController(scenario)
        self.c = CFirmwareController(scenario)
        self.ticks = 0
        self.mismatched_ticks = 0
        self.first_mismatch: tuple[int, list[tuple[int, int, int]]] | None = None

    def reset(self, *, pose0: tuple[float, float, float], enc_r0: int, enc_l0: int) -> None:
        self.model.reset(pose0=pose0, enc_r0=enc_r0, enc_l0=enc_l0)
        self.c.reset(pose0=pose0, enc_r0=enc_r0, enc_l0=enc_l0)
        self.ticks = 0
        self.mismatched_ticks = 0
        self.first_mismatch = None

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        u = self.model.step(enc_r, enc_l, ref)
        self.c.step(enc_r, enc_l, ref)
        fm: FmController = self.model.fm
        wm = cbind.model_state_words(fm)
        wc = self.c.fm.state_words()  # type: ignore[attr-defined]
        if wm != wc or self.model.last_status != self.c.last_status:
            self.mismatched_ticks += 1
            if self.first_mismatch is None:
                diff = [(i, a, b) for i, (a, b) in enumerate(zip(wm, wc, strict=True)) if a != b]
                self.first_mismatch = (self.ticks, diff[:8])
        self.ticks += 1
        return u

    def telemetry(self) -> Telemetry:
        # telemetry() refreshes the COM pose words (update_com_pose): do it on both sides.
        self.c.telemetry()
        return self.model.telemetry()


class RecordingController(FixedPointController):
    """The firmware model that records its integer inputs as a firmware.ctrace.Trace."""

    name = "fixed"

    def __init__(self, scenario: Scenario) -> None:
        super().__init__(scenario)
        self._reset: ctrace.Reset | None = None
        self._enc: list[tuple[int, int]] = []
        self._refs: list[ctrace.Ref] = []

    def reset(self, *, pose0: tuple[float, float, float], enc_r0: int, enc_l0: int) -> None:
        super().reset(pose0=pose0, enc_r0=enc_r0, enc_l0=enc_l0)
        x0, y0, th0 = pose0
        turns, frac = angle_to_turns48(th0)
        self._reset = ctrace.Reset(
            x0_q20=to_q32(x0, qf.FRAC_POS), y0_q20=to_q32(y0, qf.FRAC_POS), th0_frac48=frac, th0_turns=turns,
            enc_r0=enc_r0, enc_l0=enc_l0,
        )
        self._enc = []
        self._refs = []

    def step(self, enc_r: int, enc_l: int, ref: RefSample) -> tuple[float, float]:
        if self.fm.outer_due():
            words: ctrace.Ref = (
                to_q32(ref.x_m, qf.FRAC_POS), to_q32(ref.y_m, qf.FRAC_POS), angle_to_bam(ref.theta_rad),
                to_q32(ref.v_mps, qf.FRAC_VEL), to_q32(ref.w_radps, qf.FRAC_VEL),
            )
        else:
            words = ctrace.NO_REF
        self._enc.append((enc_r, enc_l))
        self._refs.append(words)
        return super().step(enc_r, enc_l, ref)

    def trace(self) -> ctrace.Trace:
        assert self._reset is not None, "reset() first"
        return ctrace.Trace(cfg=self.config, reset=self._reset, enc=tuple(self._enc), refs=tuple(self._refs))


def record_closed_loop(scenario_name: str, duration_s: float) -> ctrace.Trace:
    """The integer trace of a closed-loop run of the firmware model on a built-in scenario."""
    from sim.closed_loop import simulate
    from sim.scenario import load_scenario

    sc = load_scenario(scenario_name)
    rec = RecordingController(sc)
    simulate(sc, rec, duration_s=duration_s)
    return rec.trace()


def lockstep_closed_loop(scenario_name: str, duration_s: float) -> LockstepController:
    """A closed-loop run with model and C side by side; the result holds the tick counts."""
    from sim.closed_loop import simulate
    from sim.scenario import load_scenario

    sc = load_scenario(scenario_name)
    lc = LockstepController(sc)
    simulate(sc, lc, duration_s=duration_s)
    return lc

"""The host that drives a controller over CAN: the reference stream out, the state stream in
(protocol RefSample / VelocitySetpoint and StatePose / StateHeading / StateWheels /
StateEso, docs/PROTOCOL.md "Reference and state streams"). What `ddmr hil run --reference
host` runs as a third node and what `ddmr ros` drives; a planner on a real robot does the
same from the protocol document.

- Trajectory mode, `follow(samples)`: one reference sample per outer tick, quantised as the
  controller's own boundary does (firmware.fixed_controller: to_q32, angle_to_bam), so a
  controller given these words runs exactly as with the in-process reference. The host
  streams LEAD_TICKS outer ticks ahead of the controller's outer tick as its StateHeading
  frames report it (before the first: ticks 0 .. LEAD_TICKS - 1 at once).
- Velocity mode, `set_velocity(v, w)`: a VelocitySetpoint now and every VELOCITY_PERIOD_S
  (the controller stops the robot after 500 ms without one).
- `state`: the latest complete state (the four frames of one outer tick: same counter).
  Wheel positions are the unwrapped 16-bit counts; wheel speeds their change between two
  states over the outer ticks between them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from common.errors import ConfigError
from firmware_model.boundary import angle_to_bam, to_q32
from hil.host_link import HELLO_PERIOD_S, SILENT_S, HostLink
from protocol.codec import (
    DEFAULT_NODE_ID,
    ENCODER_MODULUS,
    REF_PARTS,
    CmdId,
    ControllerState,
    DriveState,
    RefMode,
    RefSample,
    StateEso,
    StateHeading,
    StatePose,
    StateWheels,
    VelocitySetpoint,
    encode_ref_sample,
    encode_velocity_setpoint,
    frame_id,
    new_session,
    wrap_diff,
)
from sim.controller_api import RefSample as RefPoint
from sim.scenario import Scenario

LEAD_TICKS = 8  # outer ticks streamed ahead (the controller takes up to 15)
VELOCITY_PERIOD_S = 0.05  # VelocitySetpoint repeat while in velocity mode (the controller's timeout: 0.5 s)
_STATE_CMDS = (CmdId.STATE_POSE, CmdId.STATE_HEADING, CmdId.STATE_WHEELS, CmdId.STATE_ESO)


REF_COORD_MAX_M = 2048.0  # x_r, y_r are Q11.20 on the wire
REF_SPEED_MAX = 16.0  # |v_r| [m/s], |w_r| [rad/s]: what the controller takes (firmware_model.refstream)


def quantise_sample(ref: RefPoint, where: str = "reference") -> tuple[int, int, int, int, int]:
    """A float reference sample as the controller's words (x_r, y_r Q11.20, th_r BAM32 as the
    int32 of its bits, v_r, w_r Q7.24): the fixed-point controller's own quantiser. A value
    the words cannot carry raises ConfigError naming it (never a silent clamp)."""
    for name, v, lim in (("x_m", ref.x_m, REF_COORD_MAX_M), ("y_m", ref.y_m, REF_COORD_MAX_M),
                         ("v_mps", ref.v_mps, REF_SPEED_MAX), ("w_radps", ref.w_radps, REF_SPEED_MAX)):
        if not (math.isfinite(v) and -lim <= v < lim):
            raise ConfigError(f"{where}.{name}", v, f"a finite number in [-{lim:g}, {lim:g})")
    if not math.isfinite(ref.theta_rad):
        raise ConfigError(f"{where}.theta_rad", ref.theta_rad, "a finite angle")
    th = angle_to_bam(ref.theta_rad)
    return (to_q32(ref.x_m, 20), to_q32(ref.y_m, 20), th - (1 << 32) if th >> 31 else th,
            to_q32(ref.v_mps, 24), to_q32(ref.w_radps, 24))


@dataclass(frozen=True, kw_only=True)
class RobotState:
    """The controller's state at one outer tick, in SI units."""

    outer_index: int  # the controller's outer tick (unwrapped; 0 at its tick 0)
    t_s: float  # outer_index x the outer period
    x_m: float  # odometry pose of the COM point (1 mm on the wire)
    y_m: float
    theta_rad: float  # (one turn / 65536 on the wire), in (-pi, pi]
    v_mps: float  # from the wheel speeds
    w_radps: float
    wheel_pos_r_rad: float  # unwrapped counts
    wheel_pos_l_rad: float
    omega_r_radps: float  # count change since the last state
    omega_l_radps: float
    f0hat_v_mps2: float  # the ESO's estimates
    f0hat_w_radps2: float
    saturated: bool
    mode: str  # idle | trajectory | velocity | stopping
    extrapolated: bool  # this tick's sample was missing
    ref_missing: int  # missing samples since tick 0 (mod 256 on the wire, unwrapped here)
    controller: str  # the controller's state: init | running | hold | safe_stop
    drive: str  # the drive's, as the controller last heard it: init | ready | running | fault
    drive_fault: bool  # the drive's last DriveStatus had fault flags set

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class HostNode(HostLink):
    """The host side of one controller's reference and state streams on `bus`."""

    def __init__(self, bus: can.BusABC, scenario: Scenario, *, node_id: int = DEFAULT_NODE_ID,
                 session: int | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(bus, node_id=node_id, session=session, clock=clock)
        r = scenario.rates
        self.outer_dt_s = 1.0 / r.outer_hz
        self.n_per_outer = r.inner_hz // r.outer_hz
        self.cpr = int(scenario.drive.encoder_cpr)
        self.r_m = scenario.robot.r_m
        self.b_m = scenario.robot.b_m
        self.id_ref = frame_id(node_id, CmdId.REF_SAMPLE)
        self.id_vel = frame_id(node_id, CmdId.VELOCITY_SETPOINT)
        self._samples: list[tuple[int, int, int, int, int]] = []
        self._j0 = 0  # the outer tick of _samples[0]
        self._sent_upto = 0  # outer ticks below this were sent
        self._vel: tuple[int, int] | None = None
        self._next_vel_s = 0.0
        self._parts: dict[int, dict[int, Any]] = {}  # counter -> cmd -> message (one outer tick's state)
        self._j_ctrl = -1  # the controller's outer tick (unwrapped), -1 before its first state
        self._pos: tuple[int, int] | None = None  # unwrapped wheel counts
        self._raw = (0, 0)
        self._missing = 0
        self.state: RobotState | None = None
        self._next_hello_s = 0.0
        self.states = 0  # complete states received
        self.samples_sent = 0  # reference samples sent (five frames each)
        self.setpoints_sent = 0

    # --- the reference ----------------------------------------------------------------

    def follow(self, samples: Sequence[RefPoint], *, start_outer: int | None = None) -> int:
        """Trajectory mode: samples[i] is the reference for outer tick start + i. The start:
        `start_outer`, else 0 before the controller's first state, else its outer tick +
        LEAD_TICKS (the earliest it can take in time). Returns the start."""
        j0 = start_outer if start_outer is not None else (0 if self._j_ctrl < 0 else self._j_ctrl + LEAD_TICKS)
        self._samples = [quantise_sample(s, f"samples[{i}]") for i, s in enumerate(samples)]
        self._j0 = j0
        self._sent_upto = j0
        self._vel = None
        self._pump()
        return j0

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        """Velocity mode (as cmd_vel): sent now and every VELOCITY_PERIOD_S until changed."""
        self._samples = []
        self._vel = (_i16(v_mps * 1000.0), _i16(w_radps * 1000.0))
        self._next_vel_s = 0.0
        self._pump()

    def stop(self) -> None:
        """A controlled stop: velocity 0 (the controller ramps down along its path)."""
        self.set_velocity(0.0, 0.0)

    def poll(self, timeout_s: float = 0.0) -> None:
        """Read every frame that came (waiting at most timeout_s for the first), keep the
        link (hellos until the controller answers; a new session after it fell silent), send
        what is due. Never blocks longer than timeout_s + one frame."""
        t_end = self.clock() + timeout_s
        while True:
            now = self.clock()
            if not self.connected and now >= self._next_hello_s:
                self._send_session()
                self._next_hello_s = now + HELLO_PERIOD_S
            self._poll(max(t_end - now, 0.0))
            if self.got_frame:  # drain first: a host that was starved finds the frames it missed queued
                self._pump()
                continue
            if self.connected and self.clock() - self._heard_s > SILENT_S:
                # the queue is empty and the controller silent: it rebooted (it knows no host):
                # hello again with a new session
                self.session = new_session(self.session)
                self.rx.reset()
                self.rx.set_own_session(self.session)
                self._j_ctrl = -1
                self._next_hello_s = 0.0
                continue
            self._pump()
            if self.clock() >= t_end:
                return

    def _pump(self) -> None:
        if not self.connected:
            return
        if self._vel is not None:
            now = self.clock()
            if now >= self._next_vel_s:
                n = self.rx.take_n(CmdId.VELOCITY_SETPOINT)
                if n is not None:
                    sp = VelocitySetpoint(n & 0xFF, *self._vel)
                    self._send(self.id_vel, encode_velocity_setpoint(sp, node_id=self.node_id, fv=self.rx.fv(n)))
                    self.setpoints_sent += 1
                self._next_vel_s = now + VELOCITY_PERIOD_S
            return
        end = self._j0 + len(self._samples)
        upto = min(end, max(self._j_ctrl + 1, 0) + LEAD_TICKS)
        while self._sent_upto < upto:
            j = self._sent_upto
            words = self._samples[j - self._j0]
            for part in range(REF_PARTS):
                n = self.rx.take_n(CmdId.REF_SAMPLE)
                if n is None:
                    return
                msg = RefSample(n & 0xFF, part, j & 31, words[part])
                self._send(self.id_ref, encode_ref_sample(msg, node_id=self.node_id, fv=self.rx.fv(n)))
            self.samples_sent += 1
            self._sent_upto = j + 1

    @property
    def stream_done(self) -> bool:
        """Every sample of the trajectory went out."""
        return self._sent_upto >= self._j0 + len(self._samples)

    # --- the state stream ---------------------------------------------------------------

    def _on_message(self, m: object) -> None:
        if not isinstance(m, (StatePose, StateHeading, StateWheels, StateEso)):
            return
        cmd = _STATE_CMDS[(StatePose, StateHeading, StateWheels, StateEso).index(type(m))]
        got = self._parts.setdefault(m.counter, {})
        got[cmd] = m
        if len(got) == len(_STATE_CMDS):
            del self._parts[m.counter]
            self._parts = {c: v for c, v in self._parts.items() if (m.counter - c) % 256 < 8}  # drop stale halves
            self._on_state(got[CmdId.STATE_POSE], got[CmdId.STATE_HEADING], got[CmdId.STATE_WHEELS],
                           got[CmdId.STATE_ESO])

    def _on_state(self, pose: StatePose, head: StateHeading, wheels: StateWheels, eso: StateEso) -> None:
        j = head.outer_index if self._j_ctrl < 0 else self._j_ctrl + wrap_diff(head.outer_index, self._j_ctrl, 1 << 16)
        raw = (wheels.enc_r, wheels.enc_l)
        om_r = om_l = 0.0
        if self._pos is None:
            pos = raw
            self._missing = wheels.ref_missing
        else:
            dr = wrap_diff(raw[0], self._raw[0], ENCODER_MODULUS)
            dl = wrap_diff(raw[1], self._raw[1], ENCODER_MODULUS)
            pos = (self._pos[0] + dr, self._pos[1] + dl)
            dj = j - self._j_ctrl
            if dj > 0:
                k = 2.0 * math.pi / self.cpr / (dj * self.outer_dt_s)
                om_r, om_l = dr * k, dl * k
            self._missing += (wheels.ref_missing - self._missing) % 256
        self._pos, self._raw, self._j_ctrl = pos, raw, j
        th = head.theta_bam16 * (2.0 * math.pi / 65536.0)
        if th > math.pi:
            th -= 2.0 * math.pi
        rad = 2.0 * math.pi / self.cpr
        self.state = RobotState(
            outer_index=j, t_s=j * self.outer_dt_s, x_m=pose.x_mm * 1e-3, y_m=pose.y_mm * 1e-3, theta_rad=th,
            v_mps=self.r_m * (om_r + om_l) / 2.0, w_radps=self.r_m * (om_r - om_l) / (2.0 * self.b_m),
            wheel_pos_r_rad=pos[0] * rad, wheel_pos_l_rad=pos[1] * rad, omega_r_radps=om_r, omega_l_radps=om_l,
            f0hat_v_mps2=eso.f0hat_v_mmps2 * 1e-3, f0hat_w_radps2=eso.f0hat_w_mradps2 * 1e-3,
            saturated=bool(head.saturated), mode=RefMode(head.mode).name.lower(),
            extrapolated=bool(head.extrapolated), ref_missing=self._missing,
            controller=ControllerState(eso.ctrl_state).name.lower(), drive=DriveState(eso.drive_state).name.lower(),
            drive_fault=bool(eso.drive_fault),
        )
        self.states += 1

    def diagnostics(self) -> dict[str, Any]:
        """The host side's counts and the link receiver's E2E counters."""
        return {"connected": self.connected, "states": self.states, "samples_sent": self.samples_sent,
                "setpoints_sent": self.setpoints_sent, "requests": self.requests,
                "controller_state": None if self.status is None else self.status.state,
                "param_signature": None if self.status is None else self.status.param_signature,
                **{f"rx_{k}": v for k, v in self.rx.counters.as_dict().items()}}


def _i16(x: float) -> int:
    if not math.isfinite(x):
        return 0
    return max(-32767, min(32767, math.floor(x + 0.5)))

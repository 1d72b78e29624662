"""The plant emulator node: behaves like the two-wheel DC-motor drive board on the bus.

It receives WheelVoltageCmd / DriveControl / ControllerHeartbeat, checks each frame with
the E2E receiver (bad CRC, wrong DLC, unknown ID, repeated or stale counter, wrong protocol
version or session: rejected, counted, nothing applied; a WheelVoltageCmd further ahead
than the drive periods since the last accepted one + 3 is stale too: the freshness time
bound, counted on the drive's sample count), holds the accepted voltages
(zero-order hold), integrates the `sim` plant, and sends EncoderFeedback (both wheels'
counts at one instant, the drive's 12-bit sample count, the low bits of the counter of
the last command applied) and, at the status rate, DriveSession (its session),
DriveStatus (version, state, faults) and DriveDiagnostics (receive error counters). The controller sees exactly what a
board would send; nothing on the wire says "emulator".

Boot and sessions (protocol v3, protocol.e2e): every boot takes a session strictly
greater than the previous boot's and announces it in DriveSession; the drive sends no other
frame until it has learnt the controller's session (the handshake), and every stream's
count n, the feedback's sample count included, starts at 0 when its pair of sessions
changes. A new controller session (a controller reboot or renewal) while RUNNING: FAULT
with CONTROLLER_REBOOT, 0 V; it must send CLEAR_FAULT then ENABLE (every frame's CRC binds
it to both sessions: one from before either reboot fails it). An ENABLE resyncs the command
stream to the n it names (`cmd_next`), never backwards. CAN error frames are counted; bus-off -> FAULT with BUS_OFF and 0 V at
once (CLEAR_FAULT is refused until the bus is back); error-passive is counted only.

State machine (codec.DriveState): INIT at power-up, READY once booted; ENABLE -> RUNNING;
DISABLE -> READY; a watchdog (no accepted WheelVoltageCmd for more than
`watchdog_timeout_s` while RUNNING, counted in whole ticks of the drive's clock exactly as
the C kit counts them: see `_drive_ticks`) -> FAULT with the WATCHDOG flag latched and 0 V on both wheels (brake,
not coast); likewise no ControllerHeartbeat within `controller_lost_timeout_s` ->
FAULT with CONTROLLER_LOST. Only CLEAR_FAULT leaves FAULT (to READY); then ENABLE again.

The emulated run's t = 0 is the first ENABLE: until then the robot stands at the
scenario's initial state (so a lockstep and a realtime run start alike). A board booted
on a robot that already moves (a drive restarted or rebooted mid-run, `inherit_physics`)
does not stop its time: realtime, the outage is integrated at 0 V and the physics runs
from the boot on.

Timing modes:
- lockstep: every accepted WheelVoltageCmd advances the plant by exactly one inner
  period T with that command held, then one EncoderFeedback is sent; the first ENABLE
  is answered with the t = 0 feedback. No wall clock in the physics: deterministic.
- realtime: a fixed-rate tick every T on the monotonic clock; at each tick the period
  just ended is integrated piecewise with every command at the instant it arrived
  (the voltage changes when the frame lands, as a real drive's PWM does), then the
  counts are sampled and sent. A period in which no fresh command arrived is a
  deadline miss of the loop (counted); a tick that starts a whole period late is an
  overrun of the emulator itself (counted separately).

Plausibility (above E2E): a WheelVoltageCmd with |u_r| or |u_l| above supply_v x (1 +
`cmd_margin_frac`) (25.2 V at the defaults) is rejected, not clamped, and counted
(`implausible`, `implausible_cmds`): a genuine controller saturates at supply_v, so such a
frame is a corruption that got past CRC-8 (or a controller configured for another supply);
it is not applied and does not feed the watchdog. Within the margin the H-bridge clamps
to the supply as before (the margin covers a controller whose nominal supply is a few
per cent off the drive's).

The node talks to any python-can `BusABC` it is given (send/recv), so a fault-injecting
bus wrapper can sit between it and the real bus.
"""

from __future__ import annotations

import errno
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import can
import numpy as np

from common.errors import ConfigError
from hil.bus import drive_filters
from hil.runlog import TrajectoryLog
from hil.timing import PeriodRecorder, duration_stats
from protocol.busload import (
    IDENTITY_EVERY,  # DriveIdentity + DriveConstants with every 10th periodic status
)
from protocol.codec import (
    DEFAULT_NODE_ID,
    HARDWARE_FAULTS,
    NODE_ID_MAX,
    PROTOCOL_VERSION,
    SESSION_MAX,
    ClearRefusal,
    CmdId,
    ControllerHeartbeat,
    ControllerSession,
    DriveConstants,
    DriveControl,
    DriveDiagnostics,
    DriveIdentity,
    DriveRequest,
    DriveSession,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    FaultFlag,
    RollingCounter,
    VoltageMode,
    WheelVoltageCmd,
    check_fault_causes,
    encode_drive_constants,
    encode_drive_diagnostics,
    encode_drive_identity,
    encode_drive_session,
    encode_drive_status,
    encode_encoder_feedback,
    frame_id,
    new_session,
    volts_from_mv,
)
from protocol.e2e import (
    CAN_ERR_BUSOFF,
    CAN_ERR_RESTARTED,
    CanState,
    E2EReceiver,
    RxCounters,
    RxStatus,
)
from protocol.params import DRIVE_CMD_MARGIN_FRAC, NodeTimeouts, timeout_ticks
from sim.params import check_int, check_range
from sim.plant import Plant
from sim.scenario import Scenario

MODES: tuple[str, ...] = ("lockstep", "realtime")
# lockstep: the drive clock counts microseconds of the node clock (the C node's kit `now` too)
LOCKSTEP_TICK_HZ = 1_000_000
REAL_TIME_FACTOR_MIN, REAL_TIME_FACTOR_MAX = 0.01, 100.0  # PlantNodeConfig.real_time_factor (or 0)
PACE_CATCH_UP_S = 0.1  # a paced lockstep plant behind the wall clock by more re-anchors
# the longest a paced sample's feedback is held: well inside the lockstep controller's feedback
# timeout (protocol.params.NodeTimeouts: 0.5 s), past which it would HOLD as for a stalled drive
PACE_MAX_HOLD_S = 0.1


def check_real_time_factor(name: str, v: object, *, inner_dt_s: float | None = None) -> None:
    """0 (unpaced) or a factor in [REAL_TIME_FACTOR_MIN, REAL_TIME_FACTOR_MAX]; with the
    scenario's inner period, also one that holds no sample longer than PACE_MAX_HOLD_S."""
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and (
        v == 0 or REAL_TIME_FACTOR_MIN <= v <= REAL_TIME_FACTOR_MAX)
    if not ok:
        raise ConfigError(name, v, f"0 (as fast as the loop goes) or a number in [{REAL_TIME_FACTOR_MIN:g}, "
                                   f"{REAL_TIME_FACTOR_MAX:g}]")
    rtf = cast(float, v)
    if inner_dt_s is not None and rtf != 0 and inner_dt_s / rtf > PACE_MAX_HOLD_S:
        raise ConfigError(name, v, f"0 or at least {inner_dt_s / PACE_MAX_HOLD_S:g} at this scenario's inner period "
                                   f"of {inner_dt_s * 1e3:g} ms (a sample held over {PACE_MAX_HOLD_S:g} s of wall time "
                                   "looks like a stalled drive to the controller)")

# Columns of the plant's record, one row per sample t_k (sent as EncoderFeedback).
PLANT_COLUMNS: tuple[str, ...] = (
    "t_s", "x_m", "y_m", "theta_rad", "v_mps", "w_radps", "enc_r", "enc_l",
    "f0_true_v_mps2", "f0_true_w_radps2", "u_r_held_mv", "u_l_held_mv", "state",
)
# u_*_held_mv: the voltage the drive held at the end of the period that ended at t_k.


def drive_voltage_from_mv(u_mv: int, supply_v: float) -> float:
    """What the drive's H-bridge applies for a commanded mV value: volts, clamped to the supply.

    The in-process reference run (hil.runner) uses this same function, so the HIL and
    the reference apply bit-identical voltages.
    """
    u = volts_from_mv(u_mv)
    if u > supply_v:
        return supply_v
    if u < -supply_v:
        return -supply_v
    return u


_REALTIME = NodeTimeouts.for_mode("realtime")  # the protocol's limits at 1 kHz
EMULATOR_FIRMWARE_VERSION = 0x0400  # DriveIdentity.firmware_version of the emulator: 4.0 (its protocol-4 release; the version it speaks is protocol.codec.PROTOCOL_VERSION)


@dataclass(frozen=True, kw_only=True)
class PlantNodeConfig:
    """Drive-board settings of the emulator (the physics comes from the scenario)."""

    mode: str = "lockstep"
    node_id: int = DEFAULT_NODE_ID
    # no accepted command for this long while RUNNING -> FAULT; default: the protocol's
    watchdog_timeout_s: float = _REALTIME.watchdog_timeout_s
    # no accepted ControllerHeartbeat for this long while RUNNING -> FAULT (CONTROLLER_LOST);
    # None disables it. Default: the protocol's
    controller_lost_timeout_s: float | None = _REALTIME.controller_lost_timeout_s
    status_period_s: float = 0.1  # DriveStatus heartbeat, 10 Hz as the DBC says
    install_filters: bool = True  # kernel-side (socketcan) / python-can filters on own IDs
    session: int | None = None  # None: drawn at boot (codec.new_session)
    record: bool = True  # keep one row per sample for the run's trajectory
    exit_on_disable: bool = False  # run() returns after a DISABLE (one session, then exit)
    # |u| above supply_v x (1 + this) is implausible: the frame is rejected (None: clamp all)
    cmd_margin_frac: float | None = DRIVE_CMD_MARGIN_FRAC
    # realtime: the tick's busy-wait tail [s] (hil.timing.RealtimePolicy.spin_s; 0: one timed wait)
    spin_s: float = 0.0
    # the board's boot self-test: True stays INIT after boot until power_ok() (the C kit's
    # cfg.self_test)
    self_test: bool = False
    # DriveIdentity: what the board says it is (the emulator's own version by default)
    firmware_version: int = EMULATOR_FIRMWARE_VERSION
    hardware_revision: int = 0
    # lockstep: at most this many seconds of plant time per second of wall clock (1: a
    # simulator's real time, for nodes that send commands on a timer); 0: as fast as the loop
    # goes. Never caught up by more than PACE_CATCH_UP_S after a stall. Realtime ignores it.
    real_time_factor: float = 0.0

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("plant.mode", self.mode, f"one of {', '.join(MODES)}")
        check_real_time_factor("plant.real_time_factor", self.real_time_factor)
        check_range("plant.cmd_margin_frac", self.cmd_margin_frac, 0, 10, optional=True)
        check_range("plant.spin_s", self.spin_s, 0, 0.01)
        for name, lo, hi in (("watchdog_timeout_s", 1e-3, 3600.0), ("status_period_s", 1e-3, 60.0)):
            check_range(f"plant.{name}", getattr(self, name), lo, hi)
        check_range("plant.controller_lost_timeout_s", self.controller_lost_timeout_s, 1e-3, 3600, optional=True)
        if self.session is not None:
            check_int("plant.session", self.session, 1, SESSION_MAX)
        check_int("plant.firmware_version", self.firmware_version, 0, 0xFFFF)
        check_int("plant.hardware_revision", self.hardware_revision, 0, 0xFF)


@dataclass(kw_only=True)
class PlantStats:
    """What the emulator measured; `as_dict()` goes into summary.json."""

    samples: int = 0  # EncoderFeedback frames sent after t = 0 (= plant samples)
    frames_sent: int = 0
    frames_received: int = 0
    send_errors: int = 0
    commands_applied: int = 0
    implausible_cmds: int = 0  # passed E2E, |u| beyond the supply margin: rejected
    watchdog_trips: int = 0
    controller_lost_trips: int = 0
    controller_reboots: int = 0  # new controller sessions seen (FAULT if it happened while RUNNING)
    bus_off_events: int = 0  # bus-off error frames or ENETDOWN on send
    hardware_faults: int = 0  # hardware fault causes newly reported by the board (board_faults)
    clear_refusals: int = 0  # CLEAR_FAULT / OPERATOR_CLEAR requests refused (DriveStatus.clear_refusal)
    node_id_stores: int = 0  # SET_NODE_ID requests stored (the board reboots on the new ID)
    session: int = 0
    fault_log: list[tuple[float, int]] = field(default_factory=list)  # (node clock once in FAULT, fault_flags) per FAULT entry
    deadline_misses: int = 0  # realtime: periods closed with no fresh command
    overruns: int = 0  # realtime: ticks started more than one period late
    final_state: str = "INIT"
    rx: dict[str, int] | None = None
    tick_period: dict[str, float] | None = None
    tick_lateness: dict[str, float] | None = None
    # the plant's time at the drive's current limit and slipping, per wheel [s] (sim.plant)
    limits: dict[str, float] | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class PhysicsSource(Protocol):
    """What PlantNode.inherit_physics reads of the drive node it replaces."""

    plant: Plant

    @property
    def physics_running(self) -> bool: ...

    @property
    def physics_until_s(self) -> float: ...


class PlantNode:
    """The drive board: one instance per run; `run()` blocks until `stop` is set."""

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        config: PlantNodeConfig | None = None,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sink: TrajectoryLog | None = None,
        store_node_id: Callable[[int], bool] | None = None,
    ) -> None:
        self.config = config or PlantNodeConfig()
        # the board's NVM for SET_NODE_ID (the C kit's port.store_node_id): True stored, and the
        # board reboots on the new ID (the caller's to do); None: this board cannot
        self.store_node_id = store_node_id
        self.config.validate()
        self.scenario = scenario
        self.bus = bus
        self.clock = clock
        self.sink = sink  # streams each record row to disk as it is made (flushed)
        self.dt_s = scenario.rates.inner_dt_s
        check_real_time_factor("plant.real_time_factor", self.config.real_time_factor, inner_dt_s=self.dt_s)
        # the drive's own clock in whole ticks (see _drive_ticks) and its timeouts in them
        self.tick_hz = LOCKSTEP_TICK_HZ if self.config.mode == "lockstep" else scenario.rates.inner_hz
        self.watchdog_ticks = timeout_ticks(self.config.watchdog_timeout_s, self.tick_hz)
        lost = self.config.controller_lost_timeout_s
        self.controller_lost_ticks = None if lost is None else timeout_ticks(lost, self.tick_hz)
        self.supply_v = scenario.drive.supply_v
        # DriveConstants: the robot constants this board works with (its physics' own)
        self.counts_per_rev = int(scenario.drive.encoder_cpr)
        self.supply_mv = round(self.supply_v * 1000.0)
        check_int("plant.counts_per_rev", self.counts_per_rev, 1, 0xFFFFFF)
        check_int("plant.supply_mv", self.supply_mv, 1, 0xFFFF)
        m = self.config.cmd_margin_frac
        # largest plausible |u| [mV]; None: every value is clamped
        self.max_cmd_mv = None if m is None else math.floor(self.supply_v * (1.0 + m) * 1000.0)
        nid = self.config.node_id
        self.id_status = frame_id(nid, CmdId.DRIVE_STATUS)
        self.id_feedback = frame_id(nid, CmdId.ENCODER_FEEDBACK)
        self.id_cmd = frame_id(nid, CmdId.WHEEL_VOLTAGE_CMD)
        self.id_control = frame_id(nid, CmdId.DRIVE_CONTROL)
        self.id_ctrl_hb = frame_id(nid, CmdId.CONTROLLER_HEARTBEAT)
        self.id_diag = frame_id(nid, CmdId.DRIVE_DIAGNOSTICS)
        self.id_session = frame_id(nid, CmdId.DRIVE_SESSION)
        self.id_identity = frame_id(nid, CmdId.DRIVE_IDENTITY)
        self.id_constants = frame_id(nid, CmdId.DRIVE_CONSTANTS)
        self._identity_due = 0  # periodic statuses until the next DriveIdentity + DriveConstants
        self.session = self.config.session if self.config.session is not None else new_session()
        self.rx = E2EReceiver.for_drive(node_id=nid, session=self.session)
        if self.config.install_filters:
            self.bus.set_filters(drive_filters(nid))
        self.plant = Plant(scenario)
        self.sample_count = 0  # drive periods since boot
        # sample_count of the current pair's first feedback (its n is the difference); None:
        # the pair has sent none yet
        self._pair_base: int | None = None
        self._sent_sample: int | None = None  # the sample count of the last feedback sent
        self.session_counter = RollingCounter(8)
        self.stats = PlantStats(session=self.session)
        self.bus_off = False  # bus-off reported and not yet restarted
        self._power_pending = False  # booted with self_test: INIT until power_ok()
        self.can_state = CanState.ERROR_ACTIVE  # as last reported by can_status()
        self._enc0 = (0, 0)  # the counts at boot (what the encoder counters reset to zero at)
        self.rows: list[tuple[float, ...]] = []
        # the node clock when each row was recorded (what a harness maps rows to its events
        # by: a row need not go out as a frame, e.g. before a new controller's handshake)
        self.row_times: list[float] = []
        self.state = DriveState.INIT
        self.fault_flags = 0
        self.fault_causes = 0  # hardware fault causes present, as the board last reported them
        # what set_fault_causes() asked for from another thread (applied by the node's loop)
        self.fault_causes_request = 0
        self.clear_refusal = ClearRefusal.NONE  # why the last clear request was refused
        self.started = False  # physics runs from the first ENABLE on
        self._pace_t0_s: float | None = None  # lockstep pacing: the wall time of sample _pace_n0
        self._pace_n0 = 0
        # realtime, a board booted on a robot that already moves (inherit_physics): its
        # physics runs from the boot on (0 V until RUNNING), not from its first ENABLE
        self._physics_on = False
        self._resume_from_s: float | None = None  # clock time up to which the robot was integrated
        self.ticks = 0  # realtime: ticks since boot (the drive's clock)
        self.u_mv = (0, 0)  # the command held now (what the H-bridge outputs, in mV)
        self.echo = 0  # low 4 bits of the counter of the last WheelVoltageCmd applied while RUNNING
        self.last_cmd_tick = 0  # drive clock (ticks) of the last accepted command (or ENABLE)
        self.last_ctrl_hb_tick = 0  # likewise of the last accepted ControllerHeartbeat
        self.controller_state: int | None = None
        self._next_status_s = 0.0
        self._fresh_cmd = False
        self._start_pending = False
        # realtime: (offset in the current period [s], u_mv) for commands that arrived
        self._segments: list[tuple[float, tuple[int, int]]] = []
        self._period_start_s = 0.0
        self._periods = PeriodRecorder()
        self._stop: threading.Event | None = None

    # --- sending -------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            # a real board drops the frame and goes on; the loop's counters will show it
            self.stats.send_errors += 1
            if getattr(exc, "error_code", None) == errno.ENETDOWN:  # SocketCAN: the interface is bus-off
                self._on_bus_off(self.clock())
            return
        self.stats.frames_sent += 1

    def send_session(self, *, reply: bool = False) -> None:
        """DriveSession: at boot, at the status rate and once in answer (`reply`)."""
        msg, fv = self.rx.session_message(self.session_counter.take(), reply=reply)
        assert isinstance(msg, DriveSession)
        self._send(self.id_session, encode_drive_session(msg, node_id=self.config.node_id, fv=fv))

    def send_status(self, now_s: float, *, periodic: bool = False) -> None:
        """DriveStatus + DriveDiagnostics (at a state change, and with `periodic` the
        DriveSession before them); neither goes out before a controller session is known."""
        if periodic:
            self.send_session()
            self._next_status_s = now_s + self.config.status_period_s
        rx = self.rx
        n = rx.take_n(CmdId.DRIVE_STATUS)
        if n is None:
            return
        # whole ms of drive time, floored and saturated as the C kit sends it
        age = self._drive_ticks(now_s) - self.last_cmd_tick
        age_ms = min(255, age * 1000 // self.tick_hz) if self.started else 255
        c = rx.counters
        nid = self.config.node_id
        msg = DriveStatus(
            n & 0xFF, PROTOCOL_VERSION, self.session & 0xFF, int(self.state), self.fault_flags & 0x3FF,
            max(0, age_ms), int(self.clear_refusal),
        )
        self._send(self.id_status, encode_drive_status(msg, node_id=nid, fv=rx.fv(n)))
        n = rx.take_n(CmdId.DRIVE_DIAGNOSTICS)
        assert n is not None
        diag = DriveDiagnostics(
            n & 0xFF, c.bad_crc & 0xFF, c.counter_errors & 0xFF, c.wrong_dlc & 0xFF,
            self.stats.watchdog_trips & 0xFF, c.session_errors & 0xFF,
        )
        self._send(self.id_diag, encode_drive_diagnostics(diag, node_id=nid, fv=rx.fv(n)))
        if periodic:
            if self._identity_due == 0:
                self.send_identity()
                self._identity_due = IDENTITY_EVERY - 1
            else:
                self._identity_due -= 1

    def send_identity(self) -> None:
        """DriveIdentity + DriveConstants (1 Hz and when the handshake completes; like every
        data frame, not before a controller session is known)."""
        rx = self.rx
        n = rx.take_n(CmdId.DRIVE_IDENTITY)
        if n is None:
            return
        nid = self.config.node_id
        # the watchdog to the nearest ms, saturated at 255, as the C kit computes it
        wd_ms = min(255, (self.watchdog_ticks * 1000 + self.tick_hz // 2) // self.tick_hz)
        ident = DriveIdentity(n & 0xFF, PROTOCOL_VERSION, self.config.firmware_version,
                              self.config.hardware_revision, wd_ms)
        self._send(self.id_identity, encode_drive_identity(ident, node_id=nid, fv=rx.fv(n)))
        n = rx.take_n(CmdId.DRIVE_CONSTANTS)
        assert n is not None
        const = DriveConstants(n & 0xFF, self.counts_per_rev, self.supply_mv)
        self._send(self.id_constants, encode_drive_constants(const, node_id=nid, fv=rx.fv(n)))

    def send_feedback(self) -> None:
        """Sample the counts now and send them (recording the sample after t = 0). The counts
        start at 0 at boot, as a board's encoder counters do (a rebooted emulator on a robot
        that already moved reports counts from where it booted)."""
        raw_r, raw_l = self.plant.encoder_counts()
        enc_r, enc_l = (raw_r - self._enc0[0]) % (1 << 24), (raw_l - self._enc0[1]) % (1 << 24)
        if self.started or self._physics_on:
            if self.config.record or self.sink is not None:
                p = self.plant
                f1, f2 = p.f0_true()
                row = (
                    p.t_s, p.x, p.y, p.th, p.v, p.w, float(enc_r), float(enc_l), f1, f2,
                    float(self.u_mv[0]), float(self.u_mv[1]), float(self.state),
                )
                if self.config.record:
                    self.rows.append(row)
                    self.row_times.append(self.clock())
                if self.sink is not None:
                    self.sink.append(row)
        if self.started:
            self.stats.samples += 1
        self._sent_sample = self.sample_count
        if not self.rx.peer_s:
            return  # no controller session known: nothing it could check
        if self._pair_base is None:
            self._pair_base = self.sample_count
        n = self.sample_count - self._pair_base
        msg = EncoderFeedback(n & 0xFFF, self.echo, enc_r & 0xFFFF, enc_l & 0xFFFF)
        self._send(self.id_feedback, encode_encoder_feedback(msg, node_id=self.config.node_id, fv=self.rx.fv(n)))

    # --- state machine ---------------------------------------------------------------

    def boot(self, now_s: float) -> None:
        """Power-up: INIT, self-test (nothing to test in an emulator), READY; announce the
        session (a hello: DriveSession before any other frame)."""
        self._enc0 = self.plant.encoder_counts()
        self.state = DriveState.INIT
        self.send_status(now_s, periodic=True)
        if self.config.self_test:
            self._power_pending = True  # INIT until the board's self-test passes
            return
        self.state = DriveState.READY
        self.send_status(now_s)

    def power_ok(self, now_s: float) -> None:
        """The board's boot self-test passed: INIT -> READY (only after a boot with
        self_test, once), as the C kit's ddmr_drive_power_ok."""
        if self._power_pending and self.state == DriveState.INIT:
            self._power_pending = False
            self._set_state(DriveState.READY, now_s)

    def can_status(self, can_state: int, now_s: float) -> None:
        """The CAN controller's state from its status register, as the C kit's
        ddmr_drive_can_status: bus-off -> FAULT with BUS_OFF at once; back on the bus
        (error-active or -passive) -> bus_restarted, CLEAR_FAULT accepted again; entering
        error-passive is counted and changes nothing else. Counted on changes only."""
        if can_state not in CanState._value2member_map_:
            return  # not a state: ignored
        was, self.can_state = self.can_state, CanState(can_state)
        if self.can_state == was:
            return
        c = self.rx.counters
        if self.can_state == CanState.BUS_OFF:
            c.bus_off += 1
            self._on_bus_off(now_s)
            return
        if self.can_state == CanState.ERROR_PASSIVE:
            c.error_passive += 1
        if was == CanState.BUS_OFF:
            c.bus_restarted += 1
            self.bus_off = False

    def _set_state(self, state: DriveState, now_s: float) -> None:
        if state != self.state:
            self.state = state
            if state != DriveState.RUNNING and self.config.mode == "lockstep":
                # READY and FAULT output 0 V: brake (realtime: _close_segment does it at
                # the instant of the change, the period's earlier part keeps the old value)
                self.u_mv = (0, 0)
            self.send_status(now_s)

    def _fault(self, flag: int, now_s: float) -> None:
        was = self.fault_flags
        self.fault_flags |= int(flag)
        if flag == FaultFlag.WATCHDOG:
            self.stats.watchdog_trips += 1
        elif flag == FaultFlag.CONTROLLER_LOST:
            self.stats.controller_lost_trips += 1
        if self.state == DriveState.FAULT and self.fault_flags != was:
            self.send_status(now_s)  # already FAULT: the new flag goes out at once all the same
        if self.config.mode == "realtime" and self.state == DriveState.RUNNING:
            self._close_segment(now_s, (0, 0))  # 0 V from this instant of the period
        if self.state != DriveState.FAULT:
            # the clock now, not now_s (the poll's, taken before its due status went out): a
            # RUNNING status sent before the trip then stands before the FAULT, as it was sent
            self.stats.fault_log.append((self.clock(), self.fault_flags))
        self._set_state(DriveState.FAULT, now_s)

    def board_faults(self, causes: int, now_s: float) -> None:
        """The hardware fault causes present now, as the C kit's ddmr_drive_board_faults: a
        cause not present at the last call latches its flag and faults the drive (0 V and a
        DriveStatus at once, from any state); a cause that goes away clears nothing (only
        OPERATOR_CLEAR does, and not while a cause is present). Call it from the node's own
        thread; set_fault_causes() is the way in from another one."""
        causes = check_fault_causes(causes)
        rising = causes & ~self.fault_causes
        self.fault_causes = causes
        if rising:
            self.stats.hardware_faults += 1
            self._fault(rising, now_s)

    def set_fault_causes(self, causes: int) -> None:
        """Thread-safe: the board's fault monitor now reports `causes` (FaultFlag hardware
        bits); the node applies it in its own loop (board_faults) at its next turn."""
        self.fault_causes_request = check_fault_causes(causes)

    def _on_bus_off(self, now_s: float) -> None:
        """The CAN controller is bus-off: nothing it sends arrives, nothing more is heard:
        0 V and FAULT at once (not after the watchdog)."""
        self.stats.bus_off_events += 1
        self.bus_off = True
        if self.state != DriveState.FAULT or not self.fault_flags & FaultFlag.BUS_OFF:
            self._fault(FaultFlag.BUS_OFF, now_s)

    def _drive_ticks(self, now_s: float) -> int:
        """The drive's own clock in whole ticks, which its watchdogs count in, as the C kit
        counts its `now`: in lockstep the wall clock in microseconds (the C node hands its kit
        the same value); in realtime the drive periods since boot (an emulator stalled by
        the host OS is a stalled MCU clock, not a controller that went silent). Integers, so
        the trip does not depend on how ticks x T rounds (a float clock tripped after 50 or
        51 periods depending on the tick it started at)."""
        return int(now_s * LOCKSTEP_TICK_HZ) if self.config.mode == "lockstep" else self.ticks

    def check_watchdog(self, now_s: float) -> None:
        if self.state != DriveState.RUNNING:
            return
        flag: FaultFlag | None = None
        t = self._drive_ticks(now_s)
        # the kit's elapsed_gt: more than the timeout's ticks since the last accepted frame
        if t - self.last_cmd_tick > self.watchdog_ticks:
            flag = FaultFlag.WATCHDOG
        else:
            lost = self.controller_lost_ticks
            if lost is not None and t - self.last_ctrl_hb_tick > lost:
                flag = FaultFlag.CONTROLLER_LOST
        if flag is not None:
            self._fault(flag, now_s)

    def _on_control(self, req: int, cmd_next: int, now_s: float) -> None:
        if req == DriveRequest.ENABLE and self.state == DriveState.READY:
            t = self._drive_ticks(now_s)
            # the command stream continues at the n the ENABLE names (after an outage its
            # counter bits alone could not say where): never backwards
            self.rx.resync_to(self.id_cmd, cmd_next)
            self.last_cmd_tick = t  # the watchdogs start counting at the enable
            self.last_ctrl_hb_tick = t
            self._set_state(DriveState.RUNNING, now_s)
            if self.config.mode == "lockstep":
                self.started = True
                self._pace_t0_s = None  # paced from this enable on
                # the t = 0 feedback opens the loop (after a re-enable, only a sample not sent yet)
                if self._sent_sample != self.sample_count:
                    self.send_feedback()
            elif not self.started:
                self._start_pending = True  # t = 0 is the next tick
        elif req == DriveRequest.DISABLE and self.state == DriveState.RUNNING:
            if self.config.mode == "realtime":
                self._close_segment(now_s, (0, 0))
            self._set_state(DriveState.READY, now_s)
            if self.config.exit_on_disable and self._stop is not None:
                self._stop.set()
        elif req == DriveRequest.SET_NODE_ID:
            store = self.store_node_id
            if self.state == DriveState.READY and 0 <= cmd_next <= NODE_ID_MAX and store is not None and store(cmd_next):
                self.stats.node_id_stores += 1
        elif req in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR) and self.state == DriveState.FAULT:
            hardware = self.fault_flags & HARDWARE_FAULTS
            why = ClearRefusal.NONE
            if self.bus_off:
                why = ClearRefusal.BUS_OFF
            elif self.fault_causes and (req == DriveRequest.OPERATOR_CLEAR or hardware):
                why = ClearRefusal.CAUSE_PRESENT
            elif req == DriveRequest.CLEAR_FAULT and hardware:
                why = ClearRefusal.OPERATOR_CLEAR_REQUIRED
            if why != ClearRefusal.NONE:
                self.clear_refusal = why
                self.stats.clear_refusals += 1
                self.send_status(now_s)  # the refusal and its reason at once
            else:
                self.fault_flags = 0
                self.clear_refusal = ClearRefusal.NONE
                self._set_state(DriveState.INIT if self._power_pending else DriveState.READY, now_s)

    def _pace(self) -> None:
        """Lockstep at real_time_factor: hold this sample's feedback until the wall clock has
        caught up with the plant's time (the controller waits for it, so the loop is paced)."""
        rtf = self.config.real_time_factor
        if rtf <= 0:
            return
        now = time.monotonic()
        if self._pace_t0_s is None:
            self._pace_t0_s, self._pace_n0 = now, self.sample_count
            return
        due = self._pace_t0_s + (self.sample_count - self._pace_n0) * self.dt_s / rtf
        if due > now:
            time.sleep(due - now)
        elif now - due > PACE_CATCH_UP_S:  # far behind (a stall): go on from here, no burst
            self._pace_t0_s, self._pace_n0 = now, self.sample_count

    def _command_voltage(self, cmd: WheelVoltageCmd) -> tuple[int, int]:
        if not cmd.enable or cmd.mode != VoltageMode.VOLTAGE:
            return (0, 0)  # enable = 0 or a reserved mode: brake, but the frame feeds the watchdog
        return (cmd.u_r_mv, cmd.u_l_mv)

    def handle(self, msg: can.Message, now_s: float) -> None:
        """Classify one received frame and act on it if it is accepted."""
        self.stats.frames_received += 1
        res = self.rx.classify(
            msg.arbitration_id, msg.data[: msg.dlc] if msg.data is not None else None,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
            # the freshness time bound counts in the drive's own periods (realtime: its
            # tick; lockstep: one per accepted command, the emulated clock)
            now_ticks=self.sample_count,
        )
        m = res.message
        if m is None:
            if res.status == RxStatus.ERROR_FRAME:
                self._on_error_frame(msg, now_s)
            return  # rejected: counted by the receiver, nothing from it is used
        self.bus_off = False  # a frame got through: the bus is back
        if isinstance(m, WheelVoltageCmd):
            lim = self.max_cmd_mv
            if lim is not None and (abs(m.u_r_mv) > lim or abs(m.u_l_mv) > lim):
                self.rx.reject_implausible(self.id_cmd)  # as if it never arrived
                self.stats.implausible_cmds += 1
                return
            self.last_cmd_tick = self._drive_ticks(now_s)
            running = self.state == DriveState.RUNNING
            u = self._command_voltage(m) if running else (0, 0)
            if running:
                self.echo = m.counter & 0xF
                self.stats.commands_applied += 1
            if self.config.mode == "lockstep":
                if self.started:
                    self.u_mv = u
                    self._advance_held(self.dt_s)
                    self.sample_count += 1
                    self._pace()
                    self.send_feedback()
            elif running:
                self._close_segment(now_s, u)
                self._fresh_cmd = True
        elif isinstance(m, DriveControl):
            self._on_control(m.request, m.cmd_next, now_s)
        elif isinstance(m, ControllerSession):
            if res.pair_changed:  # every stream, the feedback's sample count too, restarts at 0
                self._pair_base = None
            if res.new_session:
                # the controller restarted (or renewed): whatever it commanded before is void
                self.stats.controller_reboots += 1
                if self.state == DriveState.RUNNING:
                    self._fault(FaultFlag.CONTROLLER_REBOOT, now_s)
            if res.reply:
                self.send_session(reply=True)
            if res.pair_changed and self.rx.peer_s:
                # the handshake is complete: the state and what the board is at once, not at
                # the next status period (the controller checks both and enables on them: a
                # rebooted board was waiting up to 100 ms)
                self.send_status(now_s)
                self.send_identity()
        elif isinstance(m, ControllerHeartbeat):  # it does not feed the command watchdog
            self.controller_state = m.state
            self.last_ctrl_hb_tick = self._drive_ticks(now_s)

    def _on_error_frame(self, msg: can.Message, now_s: float) -> None:
        """SocketCAN error frame: bus-off -> safe stop; restarted -> the bus is back
        (CLEAR_FAULT is accepted again). Error-passive is not bus-off: the controller still
        sends and receives (with passive error flags), so it is counted (the receiver's
        `error_passive`), not acted on."""
        a = msg.arbitration_id
        if a & CAN_ERR_BUSOFF:
            self._on_bus_off(now_s)
        elif a & CAN_ERR_RESTARTED:
            self.bus_off = False

    # --- physics ---------------------------------------------------------------------

    def _advance_held(self, duration_s: float) -> None:
        u_r = drive_voltage_from_mv(self.u_mv[0], self.supply_v)
        u_l = drive_voltage_from_mv(self.u_mv[1], self.supply_v)
        self.plant.advance(u_r, u_l, duration_s)

    def _close_segment(self, now_s: float, u_new: tuple[int, int]) -> None:
        """Realtime: the held voltage changes now; note where in the period it changed."""
        off = min(max(now_s - self._period_start_s, 0.0), self.dt_s)
        self._segments.append((off, u_new))

    def _integrate_period(self) -> None:
        """Realtime: integrate the period just ended, piecewise over the voltage changes."""
        t = 0.0
        for off, u_new in self._segments:
            if off > t:
                self._advance_held(off - t)
                t = off
            self.u_mv = u_new
        if self.dt_s > t:
            self._advance_held(self.dt_s - t)
        self._segments.clear()

    # --- loops -----------------------------------------------------------------------

    def _poll(self, deadline_s: float, stop: threading.Event) -> None:
        """Receive and handle frames until deadline_s (or stop); keeps the heartbeat going.
        Frames already queued are handled even when the deadline has passed (a late
        wake-up must not hide a command that arrived in time). The last `spin_s` before the
        deadline is a busy-wait (non-blocking polls): a timed wait can wake late, a poll not."""
        clock = self.clock
        spin = self.config.spin_s
        while not stop.is_set():
            now = clock()
            if self.fault_causes_request != self.fault_causes:
                self.board_faults(self.fault_causes_request, now)
            if now >= self._next_status_s:
                self.send_status(now, periodic=True)
            self.check_watchdog(now)
            wait = min(deadline_s - spin, self._next_status_s) - now
            if self.config.mode == "lockstep" and self.state == DriveState.RUNNING:
                # lockstep's watchdog runs on the wall clock: wake up when it is due
                due_s = (self.last_cmd_tick + self.watchdog_ticks + 1) / LOCKSTEP_TICK_HZ
                wait = min(wait, due_s + 0.0005 - now)
            msg = self.bus.recv(timeout=max(wait, 0.0))
            if msg is not None:
                self.handle(msg, clock())
            elif now >= deadline_s:
                return
            elif wait <= 0.0:
                os.sched_yield()  # in the tail: let other threads (and the GIL) run between polls

    def inherit_physics(self, prev: PhysicsSource) -> None:
        """Take over the robot of `prev` (a drive that was killed or rebooted mid-run: a
        fresh board on the same robot). Realtime, if prev's physics was running, the
        robot's time does not stop for the drive's outage: at boot this node integrates the
        time since prev's last period at 0 V (no drive: nothing drives the wheels; the
        brake every state but RUNNING holds) and runs the physics from its boot on (0 V
        until RUNNING), recording every period. The counts of the new boot start at 0
        there, after the outage: what the robot moved meanwhile no count shows."""
        self.plant = prev.plant
        if self.config.mode == "realtime" and prev.physics_running:
            self._physics_on = True
            self._resume_from_s = prev.physics_until_s

    @property
    def physics_running(self) -> bool:
        """The robot's physics is integrated by this node (realtime: every period)."""
        return self.started or self._physics_on

    @property
    def physics_until_s(self) -> float:
        """Realtime: the clock time up to which this node integrated the physics (the end
        of its last period)."""
        return self._period_start_s

    def _integrate_outage(self) -> None:
        """The time since the previous drive's last period, at 0 V (inherit_physics)."""
        if self._resume_from_s is not None:
            gap = self.clock() - self._resume_from_s
            if gap > 0.0:
                self.u_mv = (0, 0)
                self._advance_held(gap)
            self._resume_from_s = None

    def run(self, stop: threading.Event) -> PlantStats:
        """Boot, then serve the bus until `stop` is set; returns the statistics."""
        self._stop = stop
        self._integrate_outage()  # before the boot: the new boot's counts start after it
        self.boot(self.clock())
        if self.config.mode == "lockstep":
            while not stop.is_set():
                self._poll(self.clock() + 0.05, stop)
        else:
            self._run_realtime(stop)
        return self.finish()

    def _run_realtime(self, stop: threading.Event) -> None:
        """Tick every T. A tick more than a period late (the host OS stalled the emulator)
        is an overrun: the schedule slips instead of racing through the missed ticks, so
        emulated time pauses with the emulator and every tick still integrates exactly T.
        What a tick does is `_period_elapsed` (the C kit's node overrides it)."""
        dt = self.dt_s
        lateness: list[float] = []
        due = self.clock()
        self._period_start_s = due
        self._realtime_begin()
        while not stop.is_set():
            due += dt
            self._poll(due, stop)
            if stop.is_set():
                break
            now = self.clock()
            late = now - due
            lateness.append(late)
            if late > dt:
                self.stats.overruns += 1
                due = now  # slip
            self._periods.mark(now)
            self.ticks += 1
            self._period_elapsed(due, now)
        self.stats.tick_lateness = duration_stats(lateness).as_dict()

    def _realtime_begin(self) -> None:
        self.send_feedback()

    def _period_elapsed(self, due_s: float, now_s: float) -> None:
        """One realtime tick at `due_s` (observed at `now_s`): the period just ended is
        integrated, then the drive samples, checks its watchdog and sends feedback."""
        self.sample_count += 1
        self._close_period(due_s)
        if self._start_pending and not self.started:
            self.started = True  # this tick is t = 0: its sample is the first one
        self.check_watchdog(now_s)
        self.send_feedback()

    def _close_period(self, due_s: float) -> None:
        """Realtime, both drives: the period ending at `due_s`. While the physics runs it is
        integrated (a RUNNING period without a fresh command is a deadline miss); before t = 0
        the robot stands still, and from t = 0 on the H-bridge outputs the last voltage the
        drive set (a command accepted since the ENABLE, as after a drive reboot)."""
        if self.started or self._physics_on:
            if self.started and self.state == DriveState.RUNNING and not self._fresh_cmd:
                self.stats.deadline_misses += 1
            self._integrate_period()
        else:
            if self._segments:
                self.u_mv = self._segments[-1][1]
            self._segments.clear()
        self._fresh_cmd = False
        self._period_start_s = due_s

    # --- what a fault harness reads (hil.faults.session.DriveNode) ------------------

    def track_rx(self, tracker: E2EReceiver) -> None:
        """Classify with `tracker` (an E2EReceiver for the same IDs that also accounts)."""
        self.rx = tracker

    def rx_counters(self) -> RxCounters:
        return self.rx.counters

    def finish(self) -> PlantStats:
        self.stats.final_state = self.state.name
        self.stats.rx = self.rx.counters.as_dict()
        self.stats.tick_period = self._periods.stats().as_dict()
        p = self.plant
        self.stats.limits = {
            "time_current_limited_r_s": p.time_current_limited_r_s, "time_current_limited_l_s": p.time_current_limited_l_s,
            "time_slipping_r_s": p.time_slipping_r_s, "time_slipping_l_s": p.time_slipping_l_s,
        }
        return self.stats

    def record_arrays(self) -> dict[str, np.ndarray]:
        data = np.asarray(self.rows, dtype=float).reshape(-1, len(PLANT_COLUMNS))
        return {name: data[:, i].copy() for i, name in enumerate(PLANT_COLUMNS)}

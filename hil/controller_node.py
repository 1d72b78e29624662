"""The controller node: the robot's controller firmware on the bus, talking to a drive.

It runs a `sim.controller_api.Controller` (the fixed-point firmware model by default,
or the float reference) on each fresh EncoderFeedback frame and answers with one
WheelVoltageCmd (12-bit counter + CRC-16 over the freshness value, volts rounded to the wire's 1 mV LSB). It
knows only the protocol: the same node drives the plant emulator or a real board.

- Start-up: the session handshake (ControllerSession / DriveSession, protocol.e2e: no
  frame but the session frame goes out before the drive's session is known), then wait for
  the drive's DriveStatus; FAULT -> CLEAR_FAULT (a communication fault: a hardware fault
  waits for the operator); READY -> ENABLE once the drive's DriveIdentity and DriveConstants
  arrived and agree with this controller (protocol version, counts per revolution, supply, and
  the watchdog if `drive_watchdog_ms` is set; a mismatch is refused: DriveMismatchError);
  the first EncoderFeedback after the drive reports RUNNING is the controller's tick 0.
  A drive on another protocol version is refused (ProtocolVersionError names both).
- The host link (protocol v5, docs/PROTOCOL.md "Host link and parameter service"): its own
  E2E receiver (`rx_host`, the same own session; a renewal renews both). The host opens it:
  nothing goes out on it before a host's HostSession; then ControllerHostSession and
  ControllerStatus with every heartbeat. Each accepted ParamRequest is answered at once
  (hil.param_service on the controller's parameter set: fixed and c have one, the float
  controllers answer NO_PARAMS); a COMMIT is taken only while the drive is not running and
  is bound before tick 0. `await_params`: no ENABLE before a commit.
- Every received frame goes through the E2E receiver; rejected frames (bad CRC, wrong
  DLC, foreign ID, repeated or stale counter, wrong version) are counted and never used.
  EncoderFeedback more periods ahead than this node's clock has counted since the last
  accepted one (+ 3) is stale too (the freshness time bound: an old frame whose 12-bit
  count wrapped round into the window). The clock: realtime, monotonic time in inner
  periods; lockstep, the WheelVoltageCmd frames sent (the drive advances one period per
  accepted command there), so a slow host cannot widen the window.
- Wire counts are 16 bit; the node unwraps them by wrap-safe difference into the 24-bit
  counts the controller takes (sim.controller_api.ENCODER_MODULUS).
- Drive periods between two feedback frames come from the drive's 12-bit sample count:
  exact for any outage shorter than 2048 periods (the receiver rejects anything not
  newer). A realtime outage this node watched for longer (`ambiguous_outage_s`) is sized
  by the watched time instead: the node renews its session (S + 1), which restarts every
  stream of both nodes at n 0 (the drive takes it as a controller reboot: FAULT with
  CONTROLLER_REBOOT if RUNNING, then CLEAR_FAULT + ENABLE), and sizes the gap to the first
  feedback of the new pair by the watched time; lockstep has no drive clock to watch (its
  drive advances one period per command, so its gaps stay far below 2048).
- Drive reboot (a DriveSession hello with a greater session): counted; answered at once
  with a ControllerSession folded with it (the handshake); the first feedback of the new
  pair re-bases the counts (no plausibility check against the old boot's counts), the
  reference index advances by the wall time since the last feedback, and the drive, READY
  after its boot, gets an explicit ENABLE.
- Bus-off (an error frame saying so, or ENETDOWN on send): SAFE_STOP until the bus is
  back; the drive has stopped on its own (watchdog or its own bus-off) and is re-enabled
  with CLEAR_FAULT then ENABLE.
- Plausibility (above E2E): an accepted EncoderFeedback whose wrap-safe count change on
  either wheel exceeds `max_counts_per_period` x the drive periods that can have elapsed
  (the counter gap; realtime at least the wall time since the last one) is a corruption
  that got past CRC-8 (the wheels cannot turn that fast): it is rejected, counted
  (`implausible`, `implausible_feedback`) and treated exactly like a lost feedback (no
  step; the next good frame's counter gap re-runs the missed ticks). The bound is the
  no-load wheel speed at full supply, omega_max = supply_v M1 / M2 (the motor's torque
  M1 u - M2 omega is zero there), times `plausibility_margin` (2): 2 x 24 x 0.64 / 0.96 =
  32 rad/s -> 32 x 65536 / (2 pi) x 1 ms = 333.8 counts per period at the defaults (real
  wheel speeds on the shipped scenarios stay below ~5 rad/s, ~50 counts per period).
- Missing feedback: no fresh EncoderFeedback within `feedback_timeout_s` counts a
  timeout and HOLDs (re-sends the last voltages, which keeps the drive's watchdog fed);
  once the feedback has been missing for `safe_stop_after_s` it commands 0 V
  (SAFE_STOP) until fresh feedback returns. Both show in the ControllerHeartbeat state.
- Drive FAULT while running: counted. A communication fault (its watchdog, controller lost,
  a controller reboot, bus-off): with `auto_reenable` the node sends the explicit
  CLEAR_FAULT + ENABLE the drive requires, at most `max_auto_clears` times in any
  `auto_clear_window_s` (5 in 10 s by default); past that limit the fault stays for an
  operator (counted, `auto_clear_limit_hits`). A hardware fault (fault_flags bits 2-7:
  the board raised it with its cause) is never cleared by the node on its own: the drive
  stays in FAULT, braking, until an operator's OPERATOR_CLEAR (`operator_request`, or
  `operator_clear_at_start` for a fault found at start-up), which the drive refuses while
  the cause holds (DriveStatus.clear_refusal, counted as `clear_refusals`).
- Latency: the drive echoes the counter of the last command it applied; the time from
  sending counter c to the first feedback echoing c is the command-to-feedback latency.
- Deadline misses (realtime): a step whose command left more than `deadline_s` (one
  period) after its feedback arrived, or whose start came more than `deadline_s` after its
  feedback was due, the loop having been away from the bus meanwhile (busy or stalled by the
  host): a feedback taken from the queue is due on the drive's schedule (the last step that
  started on time + its sample periods since) and cannot have arrived before the bus was last
  seen empty. After a stall of S the node steps through the queued feedback at once (the
  documented catch-up) and counts every one of those steps that started late: at least
  floor(S / T) - 2 of them. A feedback the loop was waiting for when it came starts on time,
  however late the drive sent it.
"""

from __future__ import annotations

import errno
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from common.errors import ConfigError, DdmrError
from firmware_model.boundary import angle_to_bam, to_q32
from firmware_model.errors import FixedConfigError
from firmware_model.refstream import (
    RefMode,
    RefStream,
    bam16_from_bam32,
    milli_sat16,
    mm_from_q20,
    refstream_config,
)
from hil.bus import controller_filters
from hil.param_service import ParamService
from hil.runlog import TrajectoryLog
from hil.timing import EchoLatencyTracker, PeriodRecorder, duration_stats
from protocol.codec import (
    DEFAULT_NODE_ID,
    HARDWARE_FAULTS,
    HOST_TX_CMDS,
    PROTOCOL_VERSION,
    SAMPLE_COUNT_MODULUS,
    SESSION_MAX,
    ClearRefusal,
    CmdId,
    ControllerHeartbeat,
    ControllerHostSession,
    ControllerSession,
    ControllerState,
    ControllerStatus,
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
    HostSession,
    ParamRequest,
    ParamResponse,
    RefSample,
    RollingCounter,
    StateEso,
    StateHeading,
    StatePose,
    StateWheels,
    VelocitySetpoint,
    VoltageMode,
    WheelVoltageCmd,
    encode_controller_heartbeat,
    encode_controller_host_session,
    encode_controller_session,
    encode_controller_status,
    encode_drive_control,
    encode_param_response,
    encode_state_eso,
    encode_state_heading,
    encode_state_pose,
    encode_state_wheels,
    encode_wheel_voltage_cmd,
    frame_id,
    mv_from_volts,
    new_session,
    wrap_diff,
)
from protocol.codec import ENCODER_MODULUS as WIRE_ENCODER_MODULUS
from protocol.e2e import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, E2EReceiver, RxStatus
from protocol.params import (
    AUTO_CLEAR_MAX,
    AUTO_CLEAR_WINDOW_S,
    FEEDBACK_PLAUSIBILITY_MARGIN,
    STARTUP_TIMEOUT_S,
    VERSION_REFUSE_FRAMES,
    NodeTimeouts,
    max_feedback_counts_per_period,
)
from sim.controller_api import ENCODER_MODULUS, Controller
from sim.controller_api import RefSample as RefPoint
from sim.params import check_int, check_range
from sim.reference import build_reference
from sim.scenario import Scenario

MODES: tuple[str, ...] = ("lockstep", "realtime")
# where the reference comes from: the scenario (computed here, as in-process), or a host on
# the bus (RefSample / VelocitySetpoint frames, firmware_model.refstream)
REFERENCES: tuple[str, ...] = ("scenario", "host")
REF_WAIT_S = 2.0  # lockstep, host reference: the longest wait for an outer tick's sample
MAX_CATCH_UP_TICKS = 250  # longer gaps: only the last 250 ticks are re-run (bounded compute)
CONTROLLER_KINDS: tuple[str, ...] = ("fixed", "float", "baseline", "c")

# One row per controller step k.
CONTROLLER_COLUMNS: tuple[str, ...] = (
    "k", "t_rx_s", "enc_r", "enc_l", "u_r_mv", "u_l_mv", "u_r_v", "u_l_v",
    "v_cmd_mps", "w_cmd_radps", "v_meas_mps", "w_meas_radps", "x_odo_m", "y_odo_m",
    "theta_odo_rad", "f0hat_v_mps2", "f0hat_w_radps2", "saturated",
)


class DriveUnavailableError(DdmrError):
    """The drive did not announce itself or would not enable within the start-up timeout."""


class ProtocolVersionError(DriveUnavailableError):
    """The drive speaks another protocol version: refused, never half-understood."""


class DriveMismatchError(DriveUnavailableError):
    """The drive's DriveIdentity / DriveConstants disagree with this controller's protocol or
    robot (counts per revolution, supply, watchdog): it is not enabled."""



def make_node_controller(kind: str, scenario: Scenario) -> Controller:
    """"fixed": the firmware model (firmware.fixed_controller); "float": sim's eso-smc;
    "baseline": sim's PI cascade; "c": the C firmware (firmware.c_controller, bit-exact with "fixed")."""
    if kind == "c":
        from firmware.c_controller import CFirmwareController

        return CFirmwareController(scenario)
    if kind == "fixed":
        from firmware.fixed_controller import FixedPointController

        return FixedPointController(scenario)
    if kind == "float":
        from sim.controllers import make_controller

        return make_controller("eso-smc", scenario)
    if kind == "baseline":
        from sim.controllers import make_controller

        return make_controller("baseline", scenario)
    raise ConfigError("controller", kind, f"one of {', '.join(CONTROLLER_KINDS)}")


@dataclass(frozen=True, kw_only=True)
class ControllerNodeConfig:
    mode: str = "lockstep"
    node_id: int = DEFAULT_NODE_ID
    n_steps: int = 1000  # controller ticks to run (duration x inner rate)
    # no fresh feedback this long -> timeout, HOLD; default: the protocol's (3 periods at 1 kHz)
    feedback_timeout_s: float = NodeTimeouts.for_mode("realtime").feedback_timeout_s
    safe_stop_after_s: float = 0.05  # feedback missing this long -> SAFE_STOP (0 V)
    heartbeat_period_s: float = 0.1
    startup_timeout_s: float = STARTUP_TIMEOUT_S
    # realtime: a command sent later than this after its feedback arrived is a deadline
    # miss of the controller (None: one inner period)
    deadline_s: float | None = None
    auto_reenable: bool = True
    # communication faults cleared on the node's own at most this often (then an operator's
    # clear is needed)
    max_auto_clears: int = AUTO_CLEAR_MAX
    auto_clear_window_s: float = AUTO_CLEAR_WINDOW_S
    # a hardware fault the drive reports at start-up is cleared by the operator who started
    # the node (OPERATOR_CLEAR, refused by the drive while its cause holds)
    operator_clear_at_start: bool = False
    # ENABLE only a drive whose DriveIdentity and DriveConstants agree with this controller
    check_identity: bool = True
    drive_watchdog_ms: int | None = None  # the drive's watchdog this controller expects (None: any)
    install_filters: bool = True
    record: bool = True
    # feedback count changes above this x the no-load wheel speed at supply_v are rejected
    # as implausible (None: no check)
    plausibility_margin: float | None = FEEDBACK_PLAUSIBILITY_MARGIN
    # a feedback outage watched for longer than this is sized by the watched time (the
    # 12-bit sample count is exact only below 2048 periods); None: 0.9 x 2048 periods
    ambiguous_outage_s: float | None = None
    session: int | None = None  # None: drawn at boot (codec.new_session)
    # ENABLE the drive only after a host committed a parameter set (the host link's COMMIT)
    await_params: bool = False
    reference: str = "scenario"  # REFERENCES
    # the state stream (StatePose, StateHeading, StateWheels, StateEso every outer tick once a
    # host is known); None: on with the host reference
    state_stream: bool | None = None
    # host reference: ENABLE the drive only once the host's stream began (outer tick 0's sample,
    # or a velocity setpoint), so the run's time starts with the host's; None: in lockstep only
    # (realtime then holds the start pose, enabled, until a stream begins)
    await_reference: bool | None = None

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("controller.mode", self.mode, f"one of {', '.join(MODES)}")
        check_range("controller.plausibility_margin", self.plausibility_margin, 1, 100, optional=True)
        check_int("controller.n_steps", self.n_steps, 1, 100_000_000)
        check_int("controller.max_auto_clears", self.max_auto_clears, 0, 1000)
        if self.drive_watchdog_ms is not None:
            check_int("controller.drive_watchdog_ms", self.drive_watchdog_ms, 1, 255)
        check_range("controller.auto_clear_window_s", self.auto_clear_window_s, 0.1, 86400.0)
        for name, lo, hi in (
            ("feedback_timeout_s", 1e-4, 60.0), ("safe_stop_after_s", 1e-4, 3600.0),
            ("heartbeat_period_s", 1e-3, 60.0), ("startup_timeout_s", 0.01, 3600.0),
        ):
            check_range(f"controller.{name}", getattr(self, name), lo, hi)
        check_range("controller.ambiguous_outage_s", self.ambiguous_outage_s, 1e-3, 3600.0, optional=True)
        if self.session is not None:
            check_int("controller.session", self.session, 1, SESSION_MAX)
        if self.reference not in REFERENCES:
            raise ConfigError("controller.reference", self.reference, f"one of {', '.join(REFERENCES)}")


@dataclass(kw_only=True)
class ControllerStats:
    steps: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    send_errors: int = 0
    fb_timeouts: int = 0
    holds: int = 0  # HOLD commands re-sent
    safe_stops: int = 0  # entries into SAFE_STOP
    deadline_misses: int = 0
    drive_faults: int = 0  # drive reported FAULT while we were running it
    hardware_faults: int = 0  # ... of them with a hardware fault flag (never cleared by the node itself)
    auto_clears: int = 0  # CLEAR_FAULT sent on the node's own for a communication fault
    auto_clear_limit_hits: int = 0  # CLEAR_FAULTs held back: max_auto_clears in the window reached (an operator's turn)
    operator_requests: int = 0  # requests sent for the operator (operator_request, operator_clear_at_start)
    clear_refusals: int = 0  # DriveStatus frames that newly named a refused clear
    drive_fault_flags: int = 0  # the drive's fault_flags as last reported
    drive_clear_refusal: str = "NONE"  # its clear_refusal as last reported
    drive_identity: dict[str, int] | None = None  # its DriveIdentity as last received
    drive_constants: dict[str, int] | None = None  # its DriveConstants as last received
    reenables: int = 0
    implausible_feedback: int = 0  # passed E2E, count jump beyond the physical bound: rejected
    long_gaps: int = 0  # outages beyond the sample count's range, sized by the watched time
    last_long_gap_periods: int = 0
    max_gap_periods: int = 0  # longest gap between two accepted feedback frames [drive periods]
    command_gap_max_us: float = 0.0  # longest clock time between two commands sent (steps, HOLDs, SAFE_STOPs)
    drive_reboots: int = 0  # new drive sessions seen (a drive reboot)
    session_renewals: int = 0  # own session renewed after a feedback outage the counters cannot size
    bus_off_events: int = 0  # bus-off / error-passive error frames, or ENETDOWN on send
    bus_restarts: int = 0
    session: int = 0
    host_sessions: int = 0  # host sessions learnt on the host link (a host connected or rebooted)
    param_signature: int = 0  # CRC-32 of the bound parameter set (0: the controller has none)
    params: dict[str, int] | None = None  # the parameter service's counts (hil.param_service)
    host_rx: dict[str, int] | None = None  # the host link receiver's counters
    reference: str = "scenario"  # where the reference came from (REFERENCES)
    ref_samples: int = 0  # host reference: outer ticks that took a complete sample
    ref_missing: int = 0  # ... that had none in time (extrapolated)
    ref_late: int = 0  # RefSample parts for a tick already past (dropped)
    ref_bad_part: int = 0  # RefSample parts with a part number over 4 (dropped)
    ref_ignored: int = 0  # reference frames while the reference is the scenario's (dropped)
    ref_stops: int = 0  # entries into STOPPING (a stream timed out, or velocity 0 was asked for)
    ref_mode: str = "IDLE"  # the reference mode at the end
    state_frames: int = 0  # state stream frames sent
    peer_version: int | None = None  # a foreign protocol version the drive announced
    drive_state: str = "UNKNOWN"
    end_reason: str = ""
    rx: dict[str, int] | None = None
    loop_period: dict[str, float] | None = None
    loop_period_error: dict[str, float] | None = None  # |interval - T| between commands sent
    latency: dict[str, float] | None = None
    compute: dict[str, float] | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class ControllerNode:
    """Runs `controller` against whatever drive answers on `bus`; `run()` blocks."""

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        controller: Controller,
        config: ControllerNodeConfig | None = None,
        *,
        clock: Callable[[], float] = time.perf_counter,
        sink: TrajectoryLog | None = None,
    ) -> None:
        self.config = config or ControllerNodeConfig()
        self.config.validate()
        self.scenario = scenario
        self.bus = bus
        self.controller = controller
        self.clock = clock
        self._last_cmd_sent_s: float | None = None
        self.sink = sink  # streams each record row to disk as it is made (flushed)
        self.dt_s = scenario.rates.inner_dt_s
        self.deadline_s = self.config.deadline_s if self.config.deadline_s is not None else self.dt_s
        nid = self.config.node_id
        self.id_cmd = frame_id(nid, CmdId.WHEEL_VOLTAGE_CMD)
        self.id_control = frame_id(nid, CmdId.DRIVE_CONTROL)
        self.id_hb = frame_id(nid, CmdId.CONTROLLER_HEARTBEAT)
        self.id_fb = frame_id(nid, CmdId.ENCODER_FEEDBACK)
        self.id_status = frame_id(nid, CmdId.DRIVE_STATUS)
        self.id_session = frame_id(nid, CmdId.CONTROLLER_SESSION)
        self.session = self.config.session if self.config.session is not None else new_session()
        self.rx = E2EReceiver.for_controller(node_id=nid, session=self.session)
        # the host link: its own receiver, the same own session (a renewal renews both)
        self.rx_host = E2EReceiver.for_controller_host(node_id=nid, session=self.session)
        self._host_ids = frozenset(frame_id(nid, c) for c in HOST_TX_CMDS)
        self.id_host_session = frame_id(nid, CmdId.CONTROLLER_HOST_SESSION)
        self.id_param_resp = frame_id(nid, CmdId.PARAM_RESPONSE)
        self.id_ctrl_status = frame_id(nid, CmdId.CONTROLLER_STATUS)
        self.host_session_counter = RollingCounter(8)
        bind = getattr(controller, "bind_config", None)
        self.params = ParamService(getattr(controller, "config", None) if bind is not None else None, on_commit=bind)
        cfg_amb = self.config.ambiguous_outage_s
        self.ambiguous_outage_s = cfg_amb if cfg_amb is not None else 0.9 * (SAMPLE_COUNT_MODULUS // 2) * self.dt_s
        if self.config.install_filters:
            self.bus.set_filters(controller_filters(nid))
        # indexed by the drive's sample clock (_fb_gap), which runs ahead of the step count
        # when feedback frames are lost: room for a quarter of them lost
        # (the host's reference needs none of it: one sample, read before the first outer tick never)
        n_ref = 1 if self.config.reference == "host" else self.config.n_steps + self.config.n_steps // 4 + 100
        self.refs = build_reference(scenario, n_ref).samples()
        self.n_per_outer = scenario.rates.inner_hz // scenario.rates.outer_hz
        self.refstream: RefStream | None = None
        if self.config.reference == "host":
            fcfg = getattr(controller, "config", None)
            if fcfg is None or not hasattr(fcfg, "d_q30"):
                raise ConfigError("controller.reference", "host",
                                  "a fixed-point controller (fixed or c): the host sends the reference in its Q formats")
            try:
                self.refstream = RefStream(refstream_config(fcfg))
            except FixedConfigError as exc:
                raise ConfigError(exc.field, exc.value, exc.allowed) from exc
            ini0 = scenario.initial  # IDLE holds the robot's start pose until a stream begins
            self.refstream.reset(to_q32(ini0.x_m, 20), to_q32(ini0.y_m, 20), angle_to_bam(ini0.theta_rad))
        ss = self.config.state_stream
        self.state_stream = self.config.reference == "host" if ss is None else ss
        self._ctrl_steps = 0  # controller steps since tick 0 (catch-up steps too): its outer schedule
        self._ref_j_next = 0  # host reference: the next outer tick's index
        self._ref_cur = self.refs[0]
        self._sat_since_state = False
        self._pending: deque[can.Message] = deque()  # frames read while waiting for a sample
        nid_ = self.config.node_id
        self.id_state = tuple(frame_id(nid_, c) for c in (CmdId.STATE_POSE, CmdId.STATE_HEADING,
                                                           CmdId.STATE_WHEELS, CmdId.STATE_ESO))
        ini = scenario.initial
        self.pose0 = (ini.x_m, ini.y_m, ini.theta_rad)
        # WheelVoltageCmd frames taken since start: the lockstep freshness clock (a lockstep
        # drive advances one period per command it accepts, so it cannot have sent more
        # feedback periods than this has counted; the host's speed does not enter it)
        self.cmds_taken = 0
        self.session_counter = RollingCounter(8)
        self.stats = ControllerStats(session=self.session, param_signature=self.params.stats.signature,
                                     reference=self.config.reference)
        self.rows: list[tuple[float, ...]] = []
        self.state = ControllerState.INIT
        self.drive_state: int | None = None
        self.last_mv = (0, 0)
        self.last_fb_s = 0.0
        self.t0_s = 0.0
        self._next_hb_s = 0.0
        self._fb_deadline_s = 0.0
        self._latency = EchoLatencyTracker()
        self._periods = PeriodRecorder()
        self._compute_s: list[float] = []
        self._k_ref = 0  # drive samples since tick 0: the reference index
        self._last_fb: EncoderFeedback | None = None
        self.max_counts_per_period = max_feedback_counts_per_period(scenario, self.config.plausibility_margin)
        # realtime outage length as watched by this node since the last accepted feedback
        self._watched_s = 0.0
        self._watch_mark_s = 0.0
        self._drive_interrupted = False  # READY/FAULT seen since the last accepted feedback
        self._fb_ambiguous = False  # the outage outgrew the sample count: size it by time
        self._rebase = False  # drive rebooted: the next feedback starts new counts
        self._last_raw = (0, 0)  # wire counts of the last accepted feedback
        self.bus_off = False
        self.drive_diag: DriveDiagnostics | None = None
        self.drive_identity: DriveIdentity | None = None
        self.drive_constants: DriveConstants | None = None
        self._wrong_version_frames = 0
        # realtime deadline misses of the loop itself (see the module docstring)
        self._idle_s = -math.inf  # the bus last seen empty with the loop waiting on it
        self._queued = False  # the frame _recv returned was already queued when the loop looked
        self._due_s = 0.0  # when the last step's feedback was due on the drive's schedule
        self._operator_q: deque[DriveRequest] = deque()  # operator_request() from any thread
        self._running = False  # in the run loop (after the start-up)
        self._auto_clear_s: deque[float] = deque()  # when the recent automatic clears went out

    # --- sending -------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> bool:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.stats.send_errors += 1
            if getattr(exc, "error_code", None) == errno.ENETDOWN:  # SocketCAN: bus-off
                self._on_bus_off()
            return False
        self.stats.frames_sent += 1
        return True

    def send_command(self, mv: tuple[int, int], now_s: float) -> None:
        self.cmds_taken += 1
        self.last_mv = mv
        n = self.rx.take_n(CmdId.WHEEL_VOLTAGE_CMD)
        if n is None:
            return  # no drive session known (a drive rebooting): nothing it could check
        c = n & 0xFFF
        msg = WheelVoltageCmd(c, True, int(VoltageMode.VOLTAGE), mv[0], mv[1])
        # the clock as the frame goes out: read before the send, as a peer that answers the
        # frame (a test's fake clock, advanced once it saw the command) can move it after
        t = self.clock()
        if self._send(self.id_cmd, encode_wheel_voltage_cmd(msg, node_id=self.config.node_id, fv=self.rx.fv(n))):
            self._latency.sent(c & 0xF, now_s)  # the drive echoes the low 4 bits
            # what the drive's command watchdog saw of this node: a HOLD re-sent inside a long
            # step period feeds it too, so the step period alone does not tell a stall
            if self._last_cmd_sent_s is not None:
                self.stats.command_gap_max_us = max(self.stats.command_gap_max_us, (t - self._last_cmd_sent_s) * 1e6)
            self._last_cmd_sent_s = t

    def send_request(self, req: DriveRequest) -> None:
        rx = self.rx
        n = rx.take_n(CmdId.DRIVE_CONTROL)
        if n is None:
            return
        msg = DriveControl(n & 0xFFF, int(req), rx.next_n(CmdId.WHEEL_VOLTAGE_CMD))
        self._send(self.id_control, encode_drive_control(msg, node_id=self.config.node_id, fv=rx.fv(n)))

    def operator_request(self, req: DriveRequest) -> None:
        """Thread-safe: an operator's request (OPERATOR_CLEAR after a hardware fault's cause
        was removed, or any other), sent by the node at its next turn."""
        self._operator_q.append(DriveRequest(req))

    def _send_operator_requests(self) -> None:
        while self._operator_q:
            self.send_request(self._operator_q.popleft())
            self.stats.operator_requests += 1

    def _auto_clear(self, now_s: float) -> None:
        """CLEAR_FAULT for a communication fault, within the retry limit."""
        q = self._auto_clear_s
        while q and now_s - q[0] >= self.config.auto_clear_window_s:
            q.popleft()
        if len(q) >= self.config.max_auto_clears:
            self.stats.auto_clear_limit_hits += 1
            return
        q.append(now_s)
        self.stats.auto_clears += 1
        self.send_request(DriveRequest.CLEAR_FAULT)

    def _note_status(self, st: DriveStatus) -> None:
        """The drive's fault flags and clear refusal, as it reports them."""
        s = self.stats
        refusal = ClearRefusal(st.clear_refusal).name
        if refusal != s.drive_clear_refusal and refusal != "NONE":
            s.clear_refusals += 1
        s.drive_clear_refusal = refusal
        s.drive_fault_flags = st.fault_flags

    def send_session(self, *, reply: bool = False) -> None:
        """ControllerSession: at boot and renewal, with every heartbeat, once in answer."""
        msg, fv = self.rx.session_message(self.session_counter.take(), reply=reply)
        assert isinstance(msg, ControllerSession)
        self._send(self.id_session, encode_controller_session(msg, node_id=self.config.node_id, fv=fv))

    def send_heartbeat(self, now_s: float) -> None:
        """ControllerSession, then ControllerHeartbeat (once the drive's session is known)."""
        s = self.stats
        self.send_session()
        n = self.rx.take_n(CmdId.CONTROLLER_HEARTBEAT)
        if n is not None:
            msg = ControllerHeartbeat(
                n & 0xFF, PROTOCOL_VERSION, self.session & 0xFF, int(self.state), s.fb_timeouts & 0xFF,
                s.deadline_misses & 0xFF,
            )
            self._send(self.id_hb, encode_controller_heartbeat(msg, node_id=self.config.node_id, fv=self.rx.fv(n)))
        self.send_host_session()
        self.send_controller_status()
        # absolute schedule (a late send does not shift the later ones), restarted after a stall
        period = self.config.heartbeat_period_s
        self._next_hb_s = self._next_hb_s + period if now_s - self._next_hb_s < period else now_s + period

    def send_host_session(self, *, reply: bool = False) -> None:
        """ControllerHostSession: once in answer to a host's hello, then with every heartbeat
        while a host is known (the host opens the link: nothing goes out on it before)."""
        if not reply and not self.rx_host.peer_s:
            return
        msg, fv = self.rx_host.session_message(self.host_session_counter.take(), reply=reply)
        assert isinstance(msg, ControllerHostSession)
        self._send(self.id_host_session, encode_controller_host_session(msg, node_id=self.config.node_id, fv=fv))

    def send_controller_status(self) -> None:
        """ControllerStatus (once a host is known): the state, the config code, the signature."""
        n = self.rx_host.take_n(CmdId.CONTROLLER_STATUS)
        if n is None:
            return
        ps = self.params.stats
        msg = ControllerStatus(n & 0xFF, int(self.state), ps.cfg_err & 0x1F, ps.signature)
        self._send(self.id_ctrl_status, encode_controller_status(msg, node_id=self.config.node_id, fv=self.rx_host.fv(n)))

    def params_disabled(self) -> bool:
        """A commit is taken only while this node does not run the drive."""
        return not self._running and self.drive_state != DriveState.RUNNING

    def _on_host_frame(self, msg: can.Message) -> None:
        """A host link frame: a HostSession by the session rules (answered when they say so),
        a ParamRequest answered at once with its ParamResponse."""
        rx = self.rx_host
        known = rx.peer_s
        res = rx.classify(
            msg.arbitration_id, msg.data[: msg.dlc] if msg.data is not None else None,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd,
        )
        m = res.message
        if isinstance(m, HostSession):
            if rx.peer_s not in (known, 0):  # a host learnt: the first, or one with a new session
                self.stats.host_sessions += 1
            if res.reply:
                self.send_host_session(reply=True)
        elif isinstance(m, ParamRequest):
            result, value = self.params.handle(m, disabled=self.params_disabled())
            self.stats.param_signature = self.params.stats.signature
            n = rx.take_n(CmdId.PARAM_RESPONSE)
            if n is None:
                return
            resp = ParamResponse(n & 0xF, m.op, result, m.param_id, value)
            self._send(self.id_param_resp, encode_param_response(resp, node_id=self.config.node_id, fv=rx.fv(n)))
        elif isinstance(m, (RefSample, VelocitySetpoint)):
            rs = self.refstream
            if rs is None:
                self.stats.ref_ignored += 1
            elif isinstance(m, RefSample):
                rs.on_part(m.part, m.stamp, m.value, self._ref_j_next)
            else:
                rs.on_velocity(m.v_mmps, m.w_mradps)

    # --- the reference ---------------------------------------------------------------

    def _ref(self) -> RefPoint:
        """The reference for the controller step about to run (read by it on outer ticks only):
        the scenario's at the drive's sample clock, or the host's (firmware_model.refstream)
        for outer tick k_ref // N."""
        k = self._ctrl_steps
        self._ctrl_steps = k + 1
        rs = self.refstream
        if rs is None:
            return self.refs[min(self._k_ref, len(self.refs) - 1)]
        if k % self.n_per_outer == 0:
            j = max(self._k_ref // self.n_per_outer, self._ref_j_next)
            if self.config.mode == "lockstep":
                self._await_sample(j)
            x, y, th, v, w = rs.next(j)
            self._ref_j_next = j + 1
            s = self.stats
            if rs.extrapolated:
                s.ref_missing += 1
            elif rs.mode == RefMode.TRAJECTORY:  # a complete sample
                s.ref_samples += 1
            s.ref_late, s.ref_bad_part, s.ref_stops, s.ref_mode = rs.late, rs.bad_part, rs.stops, rs.mode.name
            # the exact float of each word: FixedPointController's quantiser gives it back bit for bit
            self._ref_cur = RefPoint(
                x_m=math.ldexp(x, -20), y_m=math.ldexp(y, -20),
                theta_rad=(th - (1 << 32) if th >> 31 else th) * (2.0 * math.pi / 4294967296.0),
                v_mps=math.ldexp(v, -24), w_radps=math.ldexp(w, -24),
            )
        return self._ref_cur

    def _await_sample(self, j: int) -> None:
        """Lockstep: hold the tick until outer tick j's sample is complete (the host streams
        ahead of the state it hears), at most REF_WAIT_S; then it counts as missing. Only a
        stream in progress is waited for, and the first sample (a run whose host streams from
        tick 0); velocity mode, stopping and idle run on. Drive frames read meanwhile are
        kept for _recv, in order."""
        rs = self.refstream
        assert rs is not None
        waits = rs.mode == RefMode.TRAJECTORY or (j == 0 and rs.mode == RefMode.IDLE)
        if not waits or rs.has_sample(j):
            return
        t_end = self.clock() + REF_WAIT_S
        while not rs.has_sample(j) and rs.mode in (RefMode.IDLE, RefMode.TRAJECTORY):
            left = t_end - self.clock()
            if left <= 0:
                return
            msg = self.bus.recv(timeout=min(left, 0.05))
            if msg is None:
                continue
            if msg.arbitration_id in self._host_ids and not msg.is_extended_id and not msg.is_error_frame:
                self.stats.frames_received += 1
                self._on_host_frame(msg)
            else:
                self._pending.append(msg)

    def send_state(self) -> None:
        """The state stream after an outer tick (once a host is known): pose, heading and
        mode, wheel counts, ESO estimates; the four frames carry the same counter."""
        rx = self.rx_host
        if not self.state_stream or not rx.peer_s:
            return
        ns = [rx.take_n(c) for c in (CmdId.STATE_POSE, CmdId.STATE_HEADING, CmdId.STATE_WHEELS, CmdId.STATE_ESO)]
        if None in ns:
            return
        tel = self.controller.telemetry()
        rs = self.refstream
        j = self._ref_j_next - 1 if rs is not None else self._k_ref // self.n_per_outer
        nid = self.config.node_id
        n_pose, n_head, n_wheels, n_eso = (int(n) for n in ns if n is not None)
        frames = (
            encode_state_pose(StatePose(n_pose & 0xFF, mm_from_q20(to_q32(tel.x_odo_m, 20)),
                                        mm_from_q20(to_q32(tel.y_odo_m, 20))), node_id=nid, fv=rx.fv(n_pose)),
            encode_state_heading(StateHeading(
                n_head & 0xFF, bam16_from_bam32(angle_to_bam(tel.theta_odo_rad)), j & 0xFFFF,
                int(rs.mode) if rs is not None else 1, int(self._sat_since_state),
                int(rs.extrapolated) if rs is not None else 0), node_id=nid, fv=rx.fv(n_head)),
            encode_state_wheels(StateWheels(n_wheels & 0xFF, self._last_raw[0], self._last_raw[1],
                                            rs.missing & 0xFF if rs is not None else 0), node_id=nid, fv=rx.fv(n_wheels)),
            encode_state_eso(StateEso(n_eso & 0xFF, milli_sat16(to_q32(tel.f0hat_v_mps2, 20), 20),
                                      milli_sat16(to_q32(tel.f0hat_w_radps2, 20), 20), int(self.state),
                                      int(self.drive_state) if self.drive_state is not None else 0,
                                      int(self.stats.drive_fault_flags != 0)),
                             node_id=nid, fv=rx.fv(n_eso)),
        )
        for fid, data in zip(self.id_state, frames, strict=True):
            if self._send(fid, data):
                self.stats.state_frames += 1
        self._sat_since_state = False

    # --- receiving -----------------------------------------------------------------

    def _recv(self, deadline_s: float) -> tuple[DriveStatus | EncoderFeedback | None, float]:
        """Next accepted frame before deadline_s (None on timeout) and its arrival time."""
        clock = self.clock
        while True:
            now = clock()
            if now >= self._next_hb_s:
                self.send_heartbeat(now)
            wait = min(deadline_s, self._next_hb_s) - now
            # a frame already queued is taken even past the deadline: after a late
            # wake-up the feedback that did arrive in time must not count as missing
            msg = self._pending.popleft() if self._pending else self.bus.recv(timeout=0.0)
            queued = msg is not None  # it waited for the loop (the deadline-miss accounting)
            if msg is None:
                self._idle_s = now  # empty after `now`: what comes next arrived after it
                if wait > 0.0:
                    msg = self.bus.recv(timeout=wait)
            if msg is None:
                if now >= deadline_s:
                    return None, now
                self._idle_s = clock()  # empty for the whole wait
                continue
            t = clock()
            self._queued = queued
            self.stats.frames_received += 1
            if msg.arbitration_id in self._host_ids and not msg.is_extended_id and not msg.is_error_frame:
                self._on_host_frame(msg)
                continue
            res = self.rx.classify(
                msg.arbitration_id, msg.data[: msg.dlc] if msg.data is not None else None,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
                now_ticks=self._freshness_ticks(t),
            )
            m = res.message
            if m is None:
                if res.status == RxStatus.ERROR_FRAME:
                    self._on_error_frame(msg)
                elif res.status == RxStatus.WRONG_VERSION:
                    self._wrong_version_frames += 1
                    self.stats.peer_version = self.rx.peer_version.get("Drive")
                continue
            if self.bus_off:  # a frame got through: the bus is back
                self.bus_off = False
                self.stats.bus_restarts += 1
            if isinstance(m, DriveSession):
                if res.new_session:
                    self._on_drive_reboot()
                if res.reply:
                    self.send_session(reply=True)
            elif isinstance(m, DriveDiagnostics):
                self.drive_diag = m
            elif isinstance(m, (DriveIdentity, DriveConstants)):
                known = self.drive_identity is not None and self.drive_constants is not None
                if isinstance(m, DriveIdentity):
                    self.drive_identity = m
                    self.stats.drive_identity = m._asdict()
                else:
                    self.drive_constants = m
                    self.stats.drive_constants = m._asdict()
                if not known and self._running:
                    # a rebooted drive's READY came before its identity: enable it now, not at
                    # its next status
                    self._reenable_if_ready()
            elif isinstance(m, (DriveStatus, EncoderFeedback)):
                return m, t

    def _freshness_ticks(self, t_s: float) -> int:
        """This node's clock for the freshness time bound, in drive periods: realtime, the
        monotonic time in inner periods; lockstep, the commands sent (its drive's period
        clock runs on accepted commands, not on time, so a wall clock a slow host stretches
        would widen the window: at 5 x slower, replays 4090-4091 frames old were applied)."""
        return self.cmds_taken if self.config.mode == "lockstep" else int(t_s // self.dt_s)

    def _on_error_frame(self, msg: can.Message) -> None:
        """Bus-off -> SAFE_STOP until restarted; error-passive is counted (the receiver's
        `error_passive`), not acted on: the node still sends and receives."""
        a = msg.arbitration_id
        if a & CAN_ERR_BUSOFF:
            self._on_bus_off()
        elif a & CAN_ERR_RESTARTED and self.bus_off:
            self.bus_off = False
            self.stats.bus_restarts += 1

    def _on_bus_off(self) -> None:
        """Off the bus: nothing this node sends arrives; command 0 V (SAFE_STOP) from here on
        until the bus is back (the drive stops by itself: its watchdog or its own bus-off)."""
        if not self.bus_off:
            self.stats.bus_off_events += 1
        self.bus_off = True
        if self.state in (ControllerState.RUNNING, ControllerState.HOLD):
            self.stats.safe_stops += 1
            self.state = ControllerState.SAFE_STOP
        self.last_mv = (0, 0)

    def _on_drive_reboot(self) -> None:
        """A new drive session (its hello): its sample count and counts start again; the
        receiver has already dropped the old session and every stream of it. The answer to
        the hello (the caller sends it) completes the handshake."""
        self.stats.drive_reboots += 1
        self._rebase = True
        self._drive_interrupted = True
        # a new boot may be another board: it is checked again before its ENABLE
        self.drive_identity = None
        self.drive_constants = None

    def identity_mismatch(self) -> str | None:
        """Why this drive must not be enabled (its DriveIdentity / DriveConstants disagree
        with this controller's protocol and robot), or None. A drive that sent neither yet
        is not a mismatch: the caller waits for them."""
        ident, const = self.drive_identity, self.drive_constants
        why = []
        if ident is not None:
            if ident.protocol_version != PROTOCOL_VERSION:
                why.append(f"protocol_version {ident.protocol_version} (this controller: {PROTOCOL_VERSION})")
            wd = self.config.drive_watchdog_ms
            if wd is not None and ident.watchdog_ms != wd:
                why.append(f"watchdog_ms {ident.watchdog_ms} (this controller expects {wd})")
        if const is not None:
            cpr = int(self.scenario.drive.encoder_cpr)
            if const.counts_per_rev != cpr:
                why.append(f"counts_per_rev {const.counts_per_rev} (this controller's robot: {cpr})")
            mv = round(self.scenario.drive.supply_v * 1000.0)
            if const.supply_mv != mv:
                why.append(f"supply_mv {const.supply_mv} (this controller's robot: {mv})")
        return "; ".join(why) or None

    def _may_enable(self) -> bool:
        """ENABLE only a drive whose identity and constants arrived and agree (a mismatch
        raises DriveMismatchError: refused, never half-understood)."""
        if not self.config.check_identity:
            return True
        why = self.identity_mismatch()
        if why is not None:
            self.stats.end_reason = "drive_mismatch"
            raise DriveMismatchError(f"drive refused: its {why}")
        return self.drive_identity is not None and self.drive_constants is not None

    # --- start-up ------------------------------------------------------------------

    def _startup(self, stop: threading.Event) -> bool:
        """Bring the drive to RUNNING; True once it is. Feedback before that is ignored."""
        clock = self.clock
        t_end = clock() + self.config.startup_timeout_s
        next_req_s = 0.0  # requests are repeated every 0.1 s until the state changes
        first_seen = True
        while not stop.is_set():
            now = clock()
            if self.drive_state is None and self._wrong_version_frames >= VERSION_REFUSE_FRAMES:
                self._refuse_version()
            if now >= t_end:
                if self.drive_state is None and self._wrong_version_frames:
                    self._refuse_version()
                state = "no DriveStatus" if self.drive_state is None else DriveState(self.drive_state).name
                hw = self.stats.drive_fault_flags & HARDWARE_FAULTS
                why = ""
                if self.drive_state == DriveState.READY and self.config.check_identity:
                    missing = [name for name, m in (("DriveIdentity", self.drive_identity),
                                                    ("DriveConstants", self.drive_constants)) if m is None]
                    if missing:
                        why = f"; it sent no {' and no '.join(missing)} (a board on an older protocol?)"
                if self.drive_state == DriveState.READY and not self._reference_ready():
                    why = ("; it waits for the host's reference stream (await_reference) and none came "
                           f"({self.stats.host_sessions} host sessions seen)")
                if self.drive_state == DriveState.READY and not self._params_ready():
                    why = ("; it waits for a host's parameter commit (await_params) and none came "
                           f"({self.params.stats.requests} parameter requests seen)")
                if self.drive_state == DriveState.FAULT and hw:
                    names = ", ".join(str(f.name) for f in FaultFlag if f & hw)
                    why = (f"; the drive reports a hardware fault ({names}), which only an operator's "
                           f"OPERATOR_CLEAR clears once its cause is gone (last refusal: "
                           f"{self.stats.drive_clear_refusal})")
                raise DriveUnavailableError(
                    f"drive did not reach RUNNING within {self.config.startup_timeout_s} s (last state: {state}){why}"
                )
            self._send_operator_requests()
            if self.drive_state is not None and now >= next_req_s:
                if self.drive_state == DriveState.FAULT:
                    if not self.stats.drive_fault_flags & HARDWARE_FAULTS:
                        self._auto_clear(now)  # repeats too count against the retry limit
                    elif self.config.operator_clear_at_start:
                        self.send_request(DriveRequest.OPERATOR_CLEAR)
                        self.stats.operator_requests += 1
                elif (self.drive_state == DriveState.READY and self._may_enable() and self._params_ready()
                      and self._reference_ready()):
                    self.send_request(DriveRequest.ENABLE)
                elif self.drive_state == DriveState.RUNNING:
                    # left running by someone else: restart it so that t = 0 is ours
                    self.send_request(DriveRequest.DISABLE)
                next_req_s = now + 0.1
            known = self.drive_identity is not None and self.drive_constants is not None
            m, _t = self._recv(min(t_end, now + 0.02))
            if not known and self.drive_identity is not None and self.drive_constants is not None:
                next_req_s = 0.0  # the handshake's identity came after its READY: enable now, not in 0.1 s
            if isinstance(m, DriveStatus):
                prev = self.drive_state
                self.drive_state = m.state
                self._note_status(m)
                if m.state == DriveState.RUNNING and not first_seen:
                    return True
                first_seen = False
                if prev != m.state:
                    next_req_s = 0.0
        return False

    def _reference_ready(self) -> bool:
        """await_reference: ENABLE once the host's stream began (outer tick 0's sample complete,
        or a velocity setpoint): the run's time starts with the host's."""
        rs = self.refstream
        wait = self.config.await_reference
        if wait is None:
            wait = self.config.mode == "lockstep"
        return rs is None or not wait or rs.has_sample(0) or rs.mode == RefMode.VELOCITY

    def _params_ready(self) -> bool:
        """await_params: a host has committed a parameter set (the drive waits READY till then)."""
        return not self.config.await_params or self.params.stats.commits > 0

    def _refuse_version(self) -> None:
        v = self.rx.peer_version.get("Drive")
        raise ProtocolVersionError(
            f"drive on node {self.config.node_id} speaks ddmr protocol version {v}; this controller speaks "
            f"version {PROTOCOL_VERSION}: refused (no frame of it is used)"
        )

    # --- the loop ------------------------------------------------------------------

    def run(self, stop: threading.Event) -> ControllerStats:
        """Enable the drive, run n_steps controller ticks, disable it; returns the stats."""
        try:
            if not self._startup(stop):
                self.stats.end_reason = "stopped"
                return self.finish()
            self._loop(stop)
        finally:
            self._shutdown()
        return self.finish()

    def _loop(self, stop: threading.Event) -> None:
        cfg = self.config
        clock = self.clock
        self.state = ControllerState.RUNNING
        self._running = True
        now = clock()
        self.last_fb_s = now
        self._watch_mark_s = now
        self._fb_deadline_s = now + max(cfg.feedback_timeout_s, 0.5 if cfg.mode == "lockstep" else 0.0)
        n = cfg.n_steps
        while self.stats.steps < n:
            if stop.is_set():
                self.stats.end_reason = "stopped"
                return
            self._send_operator_requests()
            m, t = self._recv(self._fb_deadline_s)
            if m is None:
                self._on_timeout(t)
            elif isinstance(m, EncoderFeedback):
                self._on_feedback(m, t)
            else:
                self._on_status(m)
        self.stats.end_reason = "completed"

    def _watch(self, now_s: float) -> float:
        """Outage time watched since the last accepted feedback, up to now_s (each interval
        between two looks capped at 2 timeouts: a stall of this process is not counted)."""
        return self._watched_s + min(max(now_s - self._watch_mark_s, 0.0), 2.0 * self.config.feedback_timeout_s)

    def _fb_gap(self, fb: EncoderFeedback, t_rx: float) -> int:
        """Drive periods since the last feedback used (1: none lost): the sample count
        difference, exact below 2048 periods (the receiver accepts nothing else). After an
        outage that outgrew the sample count (`ambiguous_outage_s`), d + 4096 j with j
        picked by the watched time; after a drive reboot, the watched time alone."""
        last = self._last_fb
        if last is None:
            return 1
        m = SAMPLE_COUNT_MODULUS
        if self._rebase:
            return max(1, round((t_rx - self.last_fb_s) / self.dt_s))
        if not self._fb_ambiguous:
            return (fb.sample_count - last.sample_count) % m or m
        # a renewed session: the new pair's sample count starts anew, the time tells the gap
        gap = max(1, round((t_rx - self.last_fb_s) / self.dt_s))
        self.stats.long_gaps += 1
        self.stats.last_long_gap_periods = gap
        return gap

    def _unwrap(self, fb: EncoderFeedback) -> EncoderFeedback:
        """The feedback with 24-bit counts (wrap-safe difference to the last accepted one)."""
        last = self._last_fb
        if last is None:
            return fb
        if self._rebase:  # a new boot's counts: continue from the last known position
            return fb._replace(enc_r=last.enc_r, enc_l=last.enc_l)
        wm, m = WIRE_ENCODER_MODULUS, ENCODER_MODULUS
        raw_r, raw_l = self._last_raw
        return fb._replace(
            enc_r=(last.enc_r + wrap_diff(fb.enc_r, raw_r, wm)) % m,
            enc_l=(last.enc_l + wrap_diff(fb.enc_l, raw_l, wm)) % m,
        )

    def _plausible(self, fb: EncoderFeedback, periods: int) -> bool:
        """Both wheels' count changes within the physical bound for `periods` drive periods."""
        last = self._last_fb
        if last is None or self.max_counts_per_period is None:
            return True
        m = ENCODER_MODULUS
        limit = self.max_counts_per_period * periods
        dr = ((fb.enc_r - last.enc_r + m // 2) % m) - m // 2
        dl = ((fb.enc_l - last.enc_l + m // 2) % m) - m // 2
        return abs(dr) <= limit and abs(dl) <= limit

    def _catch_up(self, fb: EncoderFeedback, gap: int) -> None:
        """Lost feedback frames: run the controller's missed ticks on counts interpolated
        between the last sample and this one (outputs discarded: those periods are past),
        so its velocity estimate, integrators and reference index stay on the drive's
        clock. Without it a gap of n periods reads as n times the speed in one tick and
        the reference falls n ticks behind for good."""
        last = self._last_fb
        assert last is not None
        m = ENCODER_MODULUS
        dr = ((fb.enc_r - last.enc_r + m // 2) % m) - m // 2
        dl = ((fb.enc_l - last.enc_l + m // 2) % m) - m // 2
        n = min(gap, MAX_CATCH_UP_TICKS)
        for j in range(1, n):
            self._k_ref += 1
            self.controller.step((last.enc_r + dr * j // n) % m, (last.enc_l + dl * j // n) % m, self._ref())
        self._k_ref += gap - n + 1

    def _on_feedback(self, fb_wire: EncoderFeedback, t_rx: float) -> None:
        self._latency.echoed(fb_wire.cmd_counter_echo, t_rx)
        fb = self._unwrap(fb_wire)
        k = self.stats.steps
        ctrl = self.controller
        t_c = self.clock()
        late_start = False
        if k == 0:
            self.t0_s = t_rx
            self._due_s = t_rx
            ctrl.reset(pose0=self.pose0, enc_r0=fb.enc_r, enc_l0=fb.enc_l)
        else:
            gap = self._fb_gap(fb, t_rx)
            # the bound needs an upper bound on the drive periods elapsed: the counter gap
            # under-counts outages of 16+ periods; realtime, the drive's clock never runs
            # ahead of the wall clock (+2 periods for arrival jitter of either frame)
            periods = gap
            if self.config.mode == "realtime":
                periods = max(gap, math.ceil((t_rx - self.last_fb_s) / self.dt_s) + 2)
            if not self._rebase and not self._plausible(fb, periods):
                # a corruption the CRC missed: as if it never arrived (the feedback deadline
                # and the outage watch run on; the next good frame's gap covers it)
                self.rx.reject_implausible(self.id_fb)
                self.stats.implausible_feedback += 1
                if self._fb_ambiguous:
                    self.stats.long_gaps -= 1
                return
            self.stats.max_gap_periods = max(self.stats.max_gap_periods, gap)
            late_start = self._late_start(gap, t_rx, t_c)
            if gap > 1:
                self._catch_up(fb, gap)
            else:
                self._k_ref += 1
        self.last_fb_s = t_rx
        self._last_raw = (fb_wire.enc_r, fb_wire.enc_l)  # the next frame unwraps against these
        self._last_fb = fb
        self._rebase = False
        self._fb_ambiguous = False
        self._watched_s = 0.0
        self._watch_mark_s = t_rx
        self._drive_interrupted = False
        self.state = ControllerState.RUNNING
        outer = self._ctrl_steps % self.n_per_outer == 0
        u_r, u_l = ctrl.step(fb.enc_r, fb.enc_l, self._ref())
        mv = (mv_from_volts(u_r), mv_from_volts(u_l))
        t_send = self.clock()
        # counted before the command goes out: whoever sees the command on the bus (the drive,
        # a test on another thread) finds its step already counted
        self.stats.steps = k + 1
        self.send_command(mv, t_send)
        self._compute_s.append(t_send - t_c)
        self._periods.mark(t_send)
        if self.state_stream:
            self._sat_since_state |= ctrl.telemetry().saturated
            if outer:
                self.send_state()
        if self.config.mode == "realtime" and (late_start or t_send - t_rx > self.deadline_s):
            self.stats.deadline_misses += 1
        if self.config.record or self.sink is not None:
            tel = ctrl.telemetry()
            row = (
                float(k), t_rx - self.t0_s, float(fb.enc_r), float(fb.enc_l), float(mv[0]), float(mv[1]),
                u_r, u_l, tel.v_cmd_mps, tel.w_cmd_radps, tel.v_meas_mps, tel.w_meas_radps,
                tel.x_odo_m, tel.y_odo_m, tel.theta_odo_rad, tel.f0hat_v_mps2, tel.f0hat_w_radps2,
                float(tel.saturated),
            )
            if self.config.record:
                self.rows.append(row)
            if self.sink is not None:
                self.sink.append(row)
        self._fb_deadline_s = t_rx + self._timeout_s()

    def _late_start(self, gap: int, t_rx: float, t_start: float) -> bool:
        """Realtime: whether this step's start came more than `deadline_s` after its feedback
        was due, the feedback having waited in the queue for the loop (the loop was away:
        busy or stalled by the host). Due: the last step's due time + the sample periods
        since, but never before the bus was last seen empty. A step that was not late
        re-anchors the schedule at its arrival (the drive's clock is the drive's)."""
        if self.config.mode != "realtime":
            return False
        due = self._due_s + gap * self.dt_s
        if self._queued and t_start - max(due, self._idle_s) > self.deadline_s:
            self._due_s = due  # the next queued ones are due a period later each
            return True
        self._due_s = t_rx
        return False

    def _timeout_s(self) -> float:
        # lockstep has no wall-clock rate: only a stalled drive or a lost frame times out
        return max(self.config.feedback_timeout_s, 0.5) if self.config.mode == "lockstep" else self.config.feedback_timeout_s

    def _on_timeout(self, now_s: float) -> None:
        s = self.stats
        s.fb_timeouts += 1
        self._watched_s = self._watch(now_s)
        self._watch_mark_s = now_s
        if self.config.mode == "realtime" and not self._fb_ambiguous and now_s - self.last_fb_s > self.ambiguous_outage_s:
            # the 12-bit sample count can no longer size this outage: renew the session (both
            # nodes restart every stream at n 0) and size the gap by the time watched (never
            # on a shorter outage: a stale frame after an outage is rejected like any other)
            self._fb_ambiguous = True
            self.session += 1
            self.rx.renew(self.session)
            self.rx_host.renew(self.session)
            self.stats.session_renewals += 1
            self.stats.session = self.session
            self.send_session()
        if now_s - self.last_fb_s >= self.config.safe_stop_after_s:
            if self.state != ControllerState.SAFE_STOP:
                s.safe_stops += 1
                self.state = ControllerState.SAFE_STOP
            self.send_command((0, 0), now_s)
        else:
            self.state = ControllerState.HOLD
            s.holds += 1
            self.send_command(self.last_mv, now_s)
        self._fb_deadline_s = now_s + self._timeout_s()

    def _on_status(self, st: DriveStatus) -> None:
        prev = self.drive_state
        self.drive_state = st.state
        self._note_status(st)
        if st.state != DriveState.RUNNING:
            self._drive_interrupted = True
        if st.state == DriveState.FAULT and prev != DriveState.FAULT:
            self.stats.drive_faults += 1
            if st.fault_flags & HARDWARE_FAULTS:
                self.stats.hardware_faults += 1  # the operator's to clear, never the node's
            elif self.config.auto_reenable:
                self._auto_clear(self.clock())
        elif st.state == DriveState.READY:
            self._reenable_if_ready()

    def _reenable_if_ready(self) -> None:
        """The run loop's ENABLE of a READY drive (after a fault's clear or a reboot), once its
        identity and constants agree."""
        if self.drive_state == DriveState.READY and self.config.auto_reenable and self._may_enable():
            self.stats.reenables += 1
            self.send_request(DriveRequest.ENABLE)

    def _shutdown(self) -> None:
        if self.drive_state == DriveState.RUNNING or self.stats.steps > 0:
            self.send_request(DriveRequest.DISABLE)
        self.state = ControllerState.INIT
        self.send_heartbeat(self.clock())

    def finish(self) -> ControllerStats:
        s = self.stats
        s.drive_state = DriveState(self.drive_state).name if self.drive_state is not None else "UNKNOWN"
        s.rx = self.rx.counters.as_dict()
        s.host_rx = self.rx_host.counters.as_dict()
        if self.refstream is not None:
            rs = self.refstream
            s.ref_late, s.ref_bad_part, s.ref_stops, s.ref_mode = rs.late, rs.bad_part, rs.stops, rs.mode.name
        s.params = self.params.stats.as_dict()
        s.param_signature = self.params.stats.signature
        s.loop_period = self._periods.stats().as_dict()
        s.loop_period_error = self._periods.error_stats(self.dt_s).as_dict()
        s.latency = self._latency.stats().as_dict()
        s.compute = duration_stats(self._compute_s).as_dict()
        return s

    def record_arrays(self) -> dict[str, np.ndarray]:
        data = np.asarray(self.rows, dtype=float).reshape(-1, len(CONTROLLER_COLUMNS))
        return {name: data[:, i].copy() for i, name in enumerate(CONTROLLER_COLUMNS)}

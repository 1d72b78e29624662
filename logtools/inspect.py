"""`ddmr log inspect`: what a CAN log says about a run, from this project or a real board.

Reads what `candump -L` writes and what python-can's loggers write (`can.LogReader` by
suffix: .log candump, .asc, .blf, .csv, .trc; .mcap: the /can topic of `ddmr hil run --mcap`,
hil.mcaplog), then for one node's frames:

- every frame goes through the protocol's own receive checks (protocol.e2e's monitor
  receiver, the same code the nodes run): CRC, DLC, unknown ID, version, and the rolling
  counter per message (repeat, jump, skip with the number of frames lost); each frame that
  fails is listed with its index, time, ID and reason;
- protocol 3 sessions: the monitor learns both nodes' sessions from the session frames it
  can verify (DriveSession / ControllerSession folded with the other node's known session,
  or a hello) and checks every data frame's CRC with the freshness value (n, the sender's
  session, the receiver's); every session change (a boot, a renewal) is listed and restarts
  every stream (frames the other node sent under the old pair before it saw the change
  count BAD_CRC, as at the node). **A log that starts mid-pair cannot be CRC-checked**: its session frames
  fold a session the log never showed (BAD_CRC) and its data frames have no session to be
  checked with (WRONG_SESSION, counted `unchecked_frames`) until a node boots within the
  log; record from before the nodes boot;
- accepted frames are decoded with the DBC (cantools) into physical signals;
- per message: count, cycle time p50/p99/max, and gaps (an interval longer than
  `gap_factor` x the message's median cycle time) with the ones longer than the drive's
  watchdog counted as outages; the gaps are findings only in a realtime log (a fixed
  period): a lockstep run has none by design (each step waits for the other node), and
  its drive says so, announcing a saturated watchdog (255 ms) in DriveIdentity;
  `InspectConfig.timing` overrides what the log says;
- command-to-feedback latency (the drive echoes the counter of the command it applied:
  hil.timing.EchoLatencyTracker) and feedback-to-command latency (the controller's
  response time);
- drive state transitions (with fault flags and their classes, hardware or communication:
  a watchdog trip is a transition to FAULT with the WATCHDOG flag), controller state
  transitions, and every DriveControl request;
- every clear request (CLEAR_FAULT, OPERATOR_CLEAR) with the flags latched when it was sent
  and what the drive answered (its next DriveStatus: left FAULT, or refused with
  DriveStatus.clear_refusal's reason); a drive that leaves FAULT on a bare CLEAR_FAULT with a
  hardware flag latched is a finding (a non-conforming board: hardware faults clear only with
  OPERATOR_CLEAR), and so is a controller that sends more CLEAR_FAULTs than
  protocol.params.AUTO_CLEAR_MAX within AUTO_CLEAR_WINDOW_S (its retry limit);
- the drive's DriveIdentity and DriveConstants: the last of each and every change within the
  log; a change without a drive reboot (a new drive session) between is a finding;
- a log with no frame of the node at all (every frame another node's, or none) is not clean:
  nothing of the node was seen.

The result object (`LogInspection`) carries the figures and the decoded series;
logtools.plots draws it. Nothing here plots or prints.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from common.errors import ConfigError, DdmrError
from hil.timing import DurationStats, EchoLatencyTracker, duration_stats
from protocol import DBC_PATH
from protocol.codec import (
    CMD_ID_MAX,
    DEFAULT_NODE_ID,
    HARDWARE_FAULTS,
    NODE_ID_MAX,
    SPEC_BY_CMD,
    ClearRefusal,
    ControllerHeartbeat,
    ControllerState,
    DriveConstants,
    DriveControl,
    DriveIdentity,
    DriveRequest,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    FaultFlag,
    WheelVoltageCmd,
    frame_id,
    split_frame_id,
)
from protocol.e2e import E2EReceiver, RxStatus, counter_name
from protocol.params import AUTO_CLEAR_MAX, AUTO_CLEAR_WINDOW_S, ProtocolParams
from sim.params import check_int, check_range

READ_SUFFIXES: tuple[str, ...] = (".log", ".asc", ".blf", ".csv", ".trc", ".mcap")
MAX_LISTED = 1000  # failing frames / gaps listed one by one in the JSON (all are counted)
TIMINGS: tuple[str, ...] = ("auto", "lockstep", "realtime")
# DriveIdentity.watchdog_ms saturates here: a drive that announces it tolerates a quarter
# second without a command, which no drive on the protocol's fixed period does (its
# watchdog is 50 ms); the project's lockstep drive runs a 2 s wall-clock watchdog
WATCHDOG_MS_SATURATED = 255


class LogReadError(DdmrError):
    """The file is not a CAN log this tool can read."""


@dataclass(frozen=True, kw_only=True)
class InspectConfig:
    node_id: int = DEFAULT_NODE_ID
    gap_factor: float = 3.0  # an interval > this x the message's median cycle time is a gap
    # a gap longer than this is an outage [s] (default: the drive's watchdog, 50 ms)
    outage_s: float = ProtocolParams().watchdog_timeout_ms / 1000.0
    # a clear request's answer is the drive's DriveStatus within this long [s] (the drive
    # answers at once; its 10 Hz status repeats the answer)
    clear_answer_s: float = 1.0
    # a controller's retry limit on CLEAR_FAULT (protocol.params): more within the window is a finding
    auto_clear_max: int = AUTO_CLEAR_MAX
    auto_clear_window_s: float = AUTO_CLEAR_WINDOW_S
    # whether cycle-time gaps are findings: realtime (a fixed period) yes, lockstep (each
    # step waits for the other node, no period) no; auto reads it from the drive's DriveIdentity
    timing: str = "auto"

    def validate(self) -> None:
        check_int("--node-id", self.node_id, 0, NODE_ID_MAX)
        if self.timing not in TIMINGS:
            raise ConfigError("--timing", self.timing, f"one of {', '.join(TIMINGS)}")
        check_range("--gap-factor", self.gap_factor, 1.5, 1000.0)
        check_range("outage_s", self.outage_s, 1e-4, 3600.0)
        check_range("clear_answer_s", self.clear_answer_s, 1e-3, 60.0)
        check_int("auto_clear_max", self.auto_clear_max, 0, 1000)
        check_range("auto_clear_window_s", self.auto_clear_window_s, 0.1, 86400.0)


@dataclass(frozen=True, kw_only=True)
class Frame:
    """One logged frame, as read (timestamp in the log's own clock)."""

    t_s: float
    arbitration_id: int
    data: bytes
    dlc: int
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_fd: bool = False


@dataclass(kw_only=True)
class LogInspection:
    """Everything `ddmr log inspect` reports; `as_dict()` is its JSON."""

    path: str
    node_id: int
    frames: int = 0  # every frame in the log
    node_frames: int = 0  # frames with one of this node's IDs (standard 11-bit)
    valid_frames: int = 0  # accepted by the receive checks (counter skips included: the frame is good)
    e2e_errors: int = 0  # bad CRC + wrong DLC
    crc_errors: int = 0
    dlc_errors: int = 0
    counter_errors: int = 0  # skip + repeat + stale (as the nodes count them)
    counter_skips: int = 0
    counter_repeats: int = 0
    counter_stale: int = 0  # not newer than the last accepted frame (late, reordered, replayed)
    lost_frames: int = 0  # frames missing behind counter skips
    unknown_id_frames: int = 0  # another node's or an unknown message (incl. extended IDs)
    not_data_frames: int = 0  # remote, error or CAN FD frames
    # data frames seen while the monitor knew no session pair (WRONG_SESSION): a log that
    # starts mid-pair cannot be CRC-checked until a node boots within it
    unchecked_frames: int = 0
    wrong_version_frames: int = 0  # a peer on another protocol version (or 1 in 256 heartbeats of an unchecked log)
    sessions: dict[str, int] = field(default_factory=dict)  # the last session learnt per node (0: none)
    session_changes: list[dict[str, Any]] = field(default_factory=list)  # {t_s, node, session} per change
    duration_s: float = 0.0
    # each frame failing a check (first MAX_LISTED), and each frame that shows the drive or the
    # controller breaking the protocol's rules (identity changed, a bare clear of a hardware
    # fault, the retry limit; first MAX_LISTED)
    findings: list[dict[str, Any]] = field(default_factory=list)
    gaps: list[dict[str, Any]] = field(default_factory=list)  # first MAX_LISTED
    gap_count: int = 0
    outages: int = 0
    # "realtime": the gaps are findings; "lockstep": listed, not findings (no fixed period)
    timing: str = "realtime"
    timing_reason: str = ""
    messages: dict[str, dict[str, Any]] = field(default_factory=dict)  # per DBC message name
    latency_cmd_to_feedback: DurationStats = field(default_factory=DurationStats)
    latency_feedback_to_cmd: DurationStats = field(default_factory=DurationStats)
    drive_transitions: list[dict[str, Any]] = field(default_factory=list)
    controller_transitions: list[dict[str, Any]] = field(default_factory=list)
    requests: list[dict[str, Any]] = field(default_factory=list)
    watchdog_trips: int = 0
    # one per CLEAR_FAULT / OPERATOR_CLEAR: {t_s, index, request, fault_flags, fault_classes,
    # outcome, reason, answer_t_s} (first MAX_LISTED)
    clears: list[dict[str, Any]] = field(default_factory=list)
    clear_refusals: int = 0  # clear requests the drive refused (a reason in DriveStatus.clear_refusal)
    bare_hardware_clears: int = 0  # a bare CLEAR_FAULT the drive obeyed with a hardware flag latched
    auto_clear_excess: int = 0  # CLEAR_FAULTs beyond auto_clear_max within auto_clear_window_s
    # the last DriveIdentity / DriveConstants and their changes (None: none seen)
    drive_identity: dict[str, Any] | None = None
    drive_constants: dict[str, Any] | None = None
    other_node_ids: list[int] = field(default_factory=list)  # nodes whose protocol IDs the log carries
    # decoded signals of the accepted frames, per message name: {"t_s": [...], signal: [...]}
    series: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    cycle_times_s: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def clean(self) -> bool:
        """Frames of the node seen, every one valid, no counter gap, no cycle-time gap, and no
        finding on the drive's or the controller's behaviour."""
        return not self.reasons

    @property
    def reasons(self) -> list[str]:
        """Why the log is not clean, one line per failed check, each naming where its
        evidence is listed (`findings`, `gaps`); empty when clean."""
        out = []
        if not self.node_frames:
            others = (f"; the log carries node {', '.join(map(str, self.other_node_ids))}'s "
                      f"(--node-id picks the node)") if self.other_node_ids else ""
            out.append(f"no frame of node {self.node_id} in the log's {self.frames} frames: nothing of the node "
                       f"was seen, so nothing of it was checked{others}")
        bad = self.node_frames - self.valid_frames
        if bad:
            out.append(f"{bad} of the node's {self.node_frames} frames failed the receive checks "
                       f"(CRC {self.crc_errors}, DLC {self.dlc_errors}, counter repeats/stale "
                       f"{self.counter_repeats + self.counter_stale}, unchecked {self.unchecked_frames}, "
                       f"wrong version {self.wrong_version_frames}): see findings")
        if self.counter_skips:
            out.append(f"{self.counter_skips} counter skips with {self.lost_frames} frames lost: see findings")
        if self.gap_count and self.timing == "realtime":
            out.append(f"{self.gap_count} cycle-time gaps (an interval over --gap-factor x its message's median "
                       f"period; {self.outages} of them outages): see gaps (timing realtime: {self.timing_reason})")
        for what, d in (("DriveIdentity", self.drive_identity), ("DriveConstants", self.drive_constants)):
            k = d["changes_without_reboot"] if d else 0
            if k:
                out.append(f"{what} changed with no drive reboot between (changes: {k}; a board's identity and "
                           "constants change only at a boot): see findings")
        if self.bare_hardware_clears:
            out.append(f"the drive left FAULT on a bare CLEAR_FAULT with a hardware fault latched "
                       f"(times: {self.bare_hardware_clears}; a non-conforming board: hardware faults clear only with "
                       "OPERATOR_CLEAR): see findings")
        if self.auto_clear_excess:
            out.append(f"the controller sent CLEAR_FAULTs beyond its retry limit (CLEAR_FAULTs "
                       f"beyond it: {self.auto_clear_excess}): see findings")
        return out

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k in ("series", "cycle_times_s"):
                continue
            out[k] = v.as_dict() if isinstance(v, DurationStats) else v
        out["clean"] = self.clean
        out["reasons"] = self.reasons
        return out


# --- reading ------------------------------------------------------------------------


def read_frames(path: str | Path) -> list[Frame]:
    """Every frame of a candump -L / python-can log, in file order."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("FILE", str(path), "an existing log file (candump -L .log, .asc, .blf, .csv, .trc, .mcap)")
    suffix = p.suffix.lower()
    if suffix not in READ_SUFFIXES:
        raise ConfigError("FILE", str(path), f"a log file ending in one of {', '.join(READ_SUFFIXES)}")
    if suffix == ".log":
        _check_candump_l(p)
    if suffix == ".mcap":
        return _read_mcap(p)
    frames: list[Frame] = []
    try:
        reader = can.LogReader(str(p))
        with reader:
            for msg in reader:
                data = bytes(msg.data[: msg.dlc]) if msg.data is not None else b""
                frames.append(Frame(
                    t_s=float(msg.timestamp), arbitration_id=int(msg.arbitration_id), data=data, dlc=int(msg.dlc),
                    is_extended_id=bool(msg.is_extended_id), is_remote_frame=bool(msg.is_remote_frame),
                    is_error_frame=bool(msg.is_error_frame), is_fd=bool(msg.is_fd),
                ))
    except (ValueError, IndexError, KeyError, OSError, EOFError) as exc:
        where = f" after frame {len(frames)}" if frames else ""
        raise LogReadError(f"{path}: cannot read it as a {suffix} CAN log{where}: {' '.join(str(exc).split())[:200]}") from None
    return frames


def _read_mcap(p: Path) -> list[Frame]:
    """The /can topic of an MCAP file (`ddmr hil run --mcap`: can_msgs/msg/Frame, hil.mcaplog)."""
    from hil.mcaplog import iter_can_frames

    frames: list[Frame] = []
    try:
        for t_s, arb, data, dlc, ext, rtr, err in iter_can_frames(p):
            frames.append(Frame(t_s=t_s, arbitration_id=arb, data=data, dlc=dlc, is_extended_id=ext,
                                is_remote_frame=rtr, is_error_frame=err))
    except Exception as exc:  # the mcap reader raises its own types for a damaged file
        where = f" after frame {len(frames)}" if frames else ""
        raise LogReadError(f"{p}: cannot read it as an MCAP file with a /can topic{where}: "
                           f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}") from None
    return frames


def _check_candump_l(p: Path) -> None:
    """candump without -L prints '  can0  029   [8]  ...' which python-can cannot read: say so."""
    with open(p, encoding="utf-8", errors="replace") as f:
        for n, line in enumerate(f, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            if not s.startswith("("):
                raise LogReadError(
                    f"{p}: line {n} is not candump -L format '(timestamp) interface id#data': "
                    f"{s[:60]!r}; record with `candump -L can0 > run.log`"
                )
            return


# --- inspection ---------------------------------------------------------------------


def _names() -> dict[int, str]:
    return {cmd: spec.name for cmd, spec in SPEC_BY_CMD.items()}


def fault_classes(flags: int) -> list[str]:
    """The classes of latched fault flags: "hardware" (HARDWARE_FAULTS: only OPERATOR_CLEAR
    clears them, once the cause is gone), "communication" (the rest: CLEAR_FAULT clears them)."""
    out = []
    if flags & HARDWARE_FAULTS:
        out.append("hardware")
    if flags & ~int(HARDWARE_FAULTS):
        out.append("communication")
    return out


_IDENTITY_FIELDS = ("protocol_version", "firmware_version", "hardware_revision", "watchdog_ms")
_CONSTANTS_FIELDS = ("counts_per_rev", "supply_mv")


class _Announced:
    """The last DriveIdentity (or DriveConstants) and its changes. A board says what it is at
    its boot: a change with no drive reboot (a new drive session) since the last frame is a
    finding, one after a reboot (a new firmware, another board) is listed only."""

    def __init__(self, fields: tuple[str, ...]) -> None:
        self.fields = fields
        self.last: dict[str, Any] | None = None
        self.session = 0  # the drive session the last one came in

    def seen(self, m: DriveIdentity | DriveConstants, t: float, session: int) -> list[str]:
        """Take one frame; the changes without a reboot, one line each."""
        now = {f: int(getattr(m, f)) for f in self.fields}
        bad: list[str] = []
        if self.last is None:
            self.last = {**now, "frames": 0, "t_s": t, "changes": [], "changes_without_reboot": 0}
        else:
            reboot = session != self.session
            changed = False
            for f in self.fields:
                if now[f] != self.last[f]:
                    changed = True
                    if len(self.last["changes"]) < MAX_LISTED:
                        self.last["changes"].append({"t_s": t, "field": f, "from": self.last[f], "to": now[f],
                                                     "after_reboot": reboot})
                    if not reboot:
                        bad.append(f"{f} {self.last[f]} -> {now[f]} with no drive reboot since the last one")
            if changed and not reboot:
                self.last["changes_without_reboot"] += 1
            self.last.update(now)
        self.last["frames"] += 1
        self.last["t_s"] = t
        self.session = session
        return bad


class _Clears:
    """Clear requests (CLEAR_FAULT, OPERATOR_CLEAR) and the drive's answers. A request's answer
    is the first DriveStatus after it within `clear_answer_s` (and before the next request)
    that shows the drive out of FAULT (accepted) or a clear_refusal (refused, with its reason;
    a later status out of FAULT in the window still makes it accepted: a status the drive sent
    before it had read the request may repeat an earlier refusal)."""

    def __init__(self, cfg: InspectConfig) -> None:
        self.cfg = cfg
        self.rows: list[dict[str, Any]] = []
        self.refused = 0  # set by finish()
        self.status: DriveStatus | None = None  # the last DriveStatus
        self._open: dict[str, Any] | None = None
        self._open_session = 0  # the drive session when the open request went out
        self._clear_fault_s: list[float] = []  # when the CLEAR_FAULTs within the window went out

    def request(self, req: int, t: float, index: int, session: int) -> str | None:
        """Take one clear request; a finding's detail when it breaks the controller's retry limit."""
        self._close()
        st = self.status
        flags = st.fault_flags if st is not None else 0
        row: dict[str, Any] = {
            "t_s": t, "index": index, "request": _enum_name(DriveRequest, req), "fault_flags": _flags(flags),
            "fault_classes": fault_classes(flags), "outcome": None, "reason": None, "answer_t_s": None,
        }
        if st is not None and st.state != DriveState.FAULT:
            row["outcome"] = "not in fault"  # the drive ignores it (it is not an error)
        else:
            self._open, self._open_session = row, session
        self.rows.append(row)
        if req != DriveRequest.CLEAR_FAULT:
            return None
        w = self._clear_fault_s
        w.append(t)
        while t - w[0] >= self.cfg.auto_clear_window_s:
            w.pop(0)
        if len(w) <= self.cfg.auto_clear_max:
            return None
        return (f"CLEAR_FAULT number {len(w)} within {self.cfg.auto_clear_window_s:g} s: a controller clears "
                f"on its own at most {self.cfg.auto_clear_max} times in any {self.cfg.auto_clear_window_s:g} s "
                "(protocol.params.AUTO_CLEAR_MAX / AUTO_CLEAR_WINDOW_S)")

    def status_seen(self, st: DriveStatus, t: float, session: int) -> str | None:
        """Take one DriveStatus; a finding's detail when it shows a bare CLEAR_FAULT obeyed
        with a hardware fault latched."""
        self.status = st
        row = self._open
        if row is None:
            return None
        if t - row["t_s"] > self.cfg.clear_answer_s:
            self._close()
            return None
        if session != self._open_session:
            row.update(outcome="drive rebooted", answer_t_s=t)
            self._open = None
            return None
        if st.state != DriveState.FAULT:
            row.update(outcome="accepted", reason=None, answer_t_s=t)
            self._open = None
            hw = [f for f in row["fault_flags"] if FaultFlag[f] & HARDWARE_FAULTS]
            if row["request"] == DriveRequest.CLEAR_FAULT.name and hw:
                return (f"the drive left FAULT ({_enum_name(DriveState, st.state)}) on the bare CLEAR_FAULT at "
                        f"{row['t_s']:.6f} s with {', '.join(hw)} latched: a hardware fault clears only with "
                        "OPERATOR_CLEAR (a non-conforming board)")
        elif st.clear_refusal:
            if row["outcome"] is None:
                row.update(outcome="refused", answer_t_s=t)
            row["reason"] = _enum_name(ClearRefusal, st.clear_refusal)  # the latest status says it best
        return None

    def _close(self) -> None:
        row = self._open
        if row is not None and row["outcome"] is None:
            row["outcome"] = "no answer"
        self._open = None

    def finish(self) -> list[dict[str, Any]]:
        self._close()
        self.refused = sum(1 for r in self.rows if r["outcome"] == "refused")
        return self.rows


def inspect_frames(frames: Iterable[Frame], cfg: InspectConfig | None = None, *, path: str = "") -> LogInspection:
    """Run the checks and statistics of the module docstring over `frames`."""
    import cantools

    cfg = cfg or InspectConfig()
    cfg.validate()
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    names = _names()
    node_ids = {frame_id(cfg.node_id, cmd): cmd for cmd in SPEC_BY_CMD}
    rx = E2EReceiver.for_monitor(node_id=cfg.node_id)
    res = LogInspection(path=path, node_id=cfg.node_id)
    t0: float | None = None
    t_last = 0.0
    times: dict[str, list[float]] = {n: [] for n in names.values()}
    values: dict[str, dict[str, list[float]]] = {n: {"t_s": []} for n in names.values()}
    echo = EchoLatencyTracker()
    fb_to_cmd: list[float] = []
    pending_fb: float | None = None
    drive_state: tuple[int, int] | None = None
    ctrl_state: int | None = None
    identity = _Announced(_IDENTITY_FIELDS)
    constants = _Announced(_CONSTANTS_FIELDS)
    clears = _Clears(cfg)
    others: set[int] = set()
    listed = {"frame": 0, "behaviour": 0}

    def behaviour(i: int, t: float, fr: Frame, name: str, status: str, detail: str) -> None:
        """A frame that shows a node breaking a rule of the protocol (not a receive check)."""
        if listed["behaviour"] < MAX_LISTED:
            listed["behaviour"] += 1
            res.findings.append({"index": i, "t_s": t, "id": f"0x{fr.arbitration_id:03X}", "message": name,
                                 "status": status, "counter": "", "lost": 0, "data": fr.data.hex(), "detail": detail})

    for i, fr in enumerate(frames):
        res.frames += 1
        if t0 is None:
            t0 = fr.t_s
        t = fr.t_s - t0
        t_last = t
        cmd = node_ids.get(fr.arbitration_id) if not fr.is_extended_id else None
        known = dict(rx.sessions)
        r = rx.classify(fr.arbitration_id, fr.data, is_extended_id=fr.is_extended_id,
                        is_remote_frame=fr.is_remote_frame, is_error_frame=fr.is_error_frame, is_fd=fr.is_fd)
        if rx.sessions != known:
            for node, sess in rx.sessions.items():
                if sess != known[node] and len(res.session_changes) < MAX_LISTED:
                    res.session_changes.append({"t_s": t, "node": node, "session": sess})
        if cmd is not None:
            res.node_frames += 1
            times[names[cmd]].append(t)
        elif not fr.is_extended_id and fr.arbitration_id & CMD_ID_MAX in SPEC_BY_CMD:
            others.add(split_frame_id(fr.arbitration_id)[0])
        if r.status not in (RxStatus.OK,):
            if listed["frame"] < MAX_LISTED:
                listed["frame"] += 1
                res.findings.append({
                    "index": i, "t_s": t, "id": f"0x{fr.arbitration_id:03X}", "message": names.get(cmd, "") if cmd is not None else "",
                    "status": r.status.name, "counter": counter_name(r.status), "lost": r.lost, "data": fr.data.hex(),
                    "detail": "",
                })
        m = r.message
        if m is None:
            continue
        name = names[fr.arbitration_id & CMD_ID_MAX]
        sig = db.decode_message(frame_id(DEFAULT_NODE_ID, fr.arbitration_id & CMD_ID_MAX), fr.data,
                                decode_choices=False)
        col = values[name]
        col["t_s"].append(t)
        assert isinstance(sig, dict)  # a plain (non-multiplexed) message decodes to a dict
        for k, v in sig.items():
            if k != "crc":
                col.setdefault(k, []).append(float(v))  # type: ignore[arg-type]
        if isinstance(m, WheelVoltageCmd):
            echo.sent(m.counter, t)
            if pending_fb is not None:
                fb_to_cmd.append(t - pending_fb)
                pending_fb = None
        elif isinstance(m, EncoderFeedback):
            echo.echoed(m.cmd_counter_echo, t)
            pending_fb = t
        elif isinstance(m, DriveStatus):
            now = (m.state, m.fault_flags)
            if drive_state is None or now[0] != drive_state[0]:
                res.drive_transitions.append({
                    "t_s": t, "from": _enum_name(DriveState, drive_state[0]) if drive_state else None,
                    "to": _enum_name(DriveState, m.state), "fault_flags": _flags(m.fault_flags),
                    "fault_classes": fault_classes(m.fault_flags),
                })
                if m.state == DriveState.FAULT and m.fault_flags & FaultFlag.WATCHDOG:
                    res.watchdog_trips += 1
            drive_state = now
            detail = clears.status_seen(m, t, rx.sessions["Drive"])
            if detail is not None:
                res.bare_hardware_clears += 1
                behaviour(i, t, fr, name, "HARDWARE_FAULT_BARE_CLEAR", detail)
        elif isinstance(m, DriveIdentity | DriveConstants):
            ident = isinstance(m, DriveIdentity)
            for detail in (identity if ident else constants).seen(m, t, rx.sessions["Drive"]):
                behaviour(i, t, fr, name, "IDENTITY_CHANGED" if ident else "CONSTANTS_CHANGED", detail)
        elif isinstance(m, ControllerHeartbeat):
            if ctrl_state is None or m.state != ctrl_state:
                res.controller_transitions.append({
                    "t_s": t, "from": _enum_name(ControllerState, ctrl_state) if ctrl_state is not None else None,
                    "to": _enum_name(ControllerState, m.state),
                })
            ctrl_state = m.state
        elif isinstance(m, DriveControl):
            res.requests.append({"t_s": t, "request": _enum_name(DriveRequest, m.request)})
            if m.request in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR):
                detail = clears.request(m.request, t, i, rx.sessions["Drive"])
                if detail is not None:
                    res.auto_clear_excess += 1
                    behaviour(i, t, fr, name, "AUTO_CLEAR_LIMIT", detail)
    c = rx.counters
    res.valid_frames = c.accepted
    res.crc_errors, res.dlc_errors = c.bad_crc, c.wrong_dlc
    res.e2e_errors = c.bad_crc + c.wrong_dlc
    res.counter_skips, res.counter_repeats, res.counter_stale = c.counter_skip, c.counter_repeat, c.counter_stale
    res.counter_errors = c.counter_errors
    res.lost_frames = c.lost_frames
    res.unknown_id_frames = c.unknown_id
    res.not_data_frames = c.not_data
    res.unchecked_frames = c.wrong_session
    res.wrong_version_frames = c.wrong_version
    res.sessions = dict(rx.sessions)
    res.clears = clears.finish()[:MAX_LISTED]
    res.clear_refusals = clears.refused
    res.drive_identity, res.drive_constants = identity.last, constants.last
    res.other_node_ids = sorted(others)
    res.duration_s = t_last
    res.timing, res.timing_reason = _timing(cfg.timing, res.drive_identity)
    res.latency_cmd_to_feedback = echo.stats()
    res.latency_feedback_to_cmd = duration_stats(fb_to_cmd)
    for name, ts in times.items():
        if not ts:
            continue
        iv = np.diff(np.asarray(ts))
        res.cycle_times_s[name] = iv
        st = duration_stats(iv)
        med = float(np.median(iv)) if iv.size else math.nan
        entry: dict[str, Any] = {"frames": len(ts), "valid_frames": len(values[name]["t_s"]), "cycle": st.as_dict(),
                                 "gaps": 0, "outages": 0}
        if iv.size >= 2 and med > 0:
            for j in np.nonzero(iv > cfg.gap_factor * med)[0]:
                dur = float(iv[j])
                outage = dur > cfg.outage_s
                entry["gaps"] += 1
                entry["outages"] += int(outage)
                res.gap_count += 1
                res.outages += int(outage)
                if len(res.gaps) < MAX_LISTED:
                    res.gaps.append({"message": name, "t_s": float(ts[j]), "duration_s": dur,
                                     "periods_missed": max(0, round(dur / med) - 1), "outage": outage})
        res.messages[name] = entry
    res.gaps.sort(key=lambda g: g["t_s"])
    res.series = {n: {k: np.asarray(v, dtype=float) for k, v in col.items()} for n, col in values.items() if col["t_s"]}
    return res


def _timing(asked: str, identity: dict[str, Any] | None) -> tuple[str, str]:
    """Lockstep or realtime, and why: --timing when given, else what the drive announced."""
    if asked != "auto":
        return asked, f"--timing {asked}"
    if identity is None:
        return "realtime", "no DriveIdentity in the log, so a fixed period is assumed (--timing lockstep for a lockstep log)"
    wd = int(identity["watchdog_ms"])
    if wd >= WATCHDOG_MS_SATURATED:
        return "lockstep", (f"the drive announces a watchdog of {wd} ms, the field's saturation: no drive on the "
                            "protocol's fixed period tolerates that (its watchdog is 50 ms), a lockstep drive does "
                            "(each step waits for the other node; --timing realtime to count its gaps)")
    return "realtime", f"the drive announces a watchdog of {wd} ms: a fixed period"


def _enum_name(enum: Any, v: int) -> str:
    try:
        return str(enum(v).name)
    except ValueError:
        return f"UNKNOWN({v})"


def _flags(v: int) -> list[str]:
    return [f.name or str(int(f)) for f in FaultFlag if v & f]


def inspect_log(path: str | Path, cfg: InspectConfig | None = None) -> LogInspection:
    """Read `path` and inspect it (`ddmr log inspect FILE`)."""
    return inspect_frames(read_frames(path), cfg, path=str(path))


def format_report(r: LogInspection) -> str:
    """The few lines `ddmr log inspect` prints."""
    L = [
        f"{r.path}: {r.frames} frames over {r.duration_s:.3f} s; node {r.node_id}: {r.node_frames} frames, "
        f"{r.valid_frames} valid",
        f"  E2E errors {r.e2e_errors} (CRC {r.crc_errors}, DLC {r.dlc_errors}), counter errors {r.counter_errors} "
        f"(skips {r.counter_skips} with {r.lost_frames} frames lost, repeats {r.counter_repeats}, stale "
        f"{r.counter_stale}), unknown IDs {r.unknown_id_frames}, not data {r.not_data_frames}",
        f"  gaps {r.gap_count} (outages > {1000 * InspectConfig().outage_s:.0f} ms: {r.outages}), "
        f"watchdog trips {r.watchdog_trips}",
        f"  timing {r.timing} (gaps {'are' if r.timing == 'realtime' else 'are not'} findings): {r.timing_reason}",
        f"  sessions: drive {r.sessions.get('Drive', 0)}, controller {r.sessions.get('Controller', 0)} "
        f"({len(r.session_changes)} changes), wrong version {r.wrong_version_frames}",
    ]
    if r.unchecked_frames:
        L.append(f"  {r.unchecked_frames} data frames could not be CRC-checked (no session pair known: the log starts "
                 "mid-pair; record from before the nodes boot)")
    for name, m in r.messages.items():
        cy = m["cycle"]
        L.append(f"  {name:20s} {m['frames']:7d} frames, cycle p50/p99/max {cy['p50_us']:.0f}/{cy['p99_us']:.0f}/"
                 f"{cy['max_us']:.0f} us, gaps {m['gaps']}")
    a, b = r.latency_cmd_to_feedback, r.latency_feedback_to_cmd
    L.append(f"  latency command->feedback p50/p99/max {a.p50_us:.0f}/{a.p99_us:.0f}/{a.max_us:.0f} us, "
             f"feedback->command {b.p50_us:.0f}/{b.p99_us:.0f}/{b.max_us:.0f} us")
    L += [f"  {line}" for line in (_announced_line("identity", r.drive_identity, _identity_text),
                                     _announced_line("constants", r.drive_constants, _constants_text))]
    if r.drive_transitions:
        L.append("  drive: " + ", ".join(
            f"{d['to']}@{d['t_s']:.3f}s" + (f"{d['fault_flags']}({'+'.join(d['fault_classes'])})" if d["fault_flags"] else "")
            for d in r.drive_transitions[:12]) + (" ..." if len(r.drive_transitions) > 12 else ""))
    if r.clears:
        L.append(f"  clears ({r.clear_refusals} refused): " + ", ".join(
            f"{c['request']}@{c['t_s']:.3f}s" + (f"{c['fault_flags']}" if c["fault_flags"] else "") + f" {c['outcome']}"
            + (f" {c['reason']}" if c["reason"] else "") for c in r.clears[:12]) + (" ..." if len(r.clears) > 12 else ""))
    L += [f"  not clean: {why}" for why in r.reasons]
    for f in r.findings[:10]:
        L.append(f"  frame {f['index']} at {f['t_s']:.6f} s id {f['id']} {f['message']}: {f['status']}"
                 + (f": {f['detail']}" if f["detail"] else ""))
    if len(r.findings) > 10:
        L.append(f"  ... {len(r.findings) - 10} more failing frames (--json lists up to {MAX_LISTED})")
    return "\n".join(L)



def _identity_text(d: dict[str, Any]) -> str:
    fw = d["firmware_version"]
    return (f"protocol {d['protocol_version']}, firmware {fw >> 8}.{fw & 0xFF}, hardware revision "
            f"{d['hardware_revision']}, watchdog {d['watchdog_ms']} ms")


def _constants_text(d: dict[str, Any]) -> str:
    return f"{d['counts_per_rev']} counts/rev, supply {d['supply_mv']} mV"


def _announced_line(what: str, d: dict[str, Any] | None, text: Any) -> str:
    """One line on the last DriveIdentity / DriveConstants and whether it changed."""
    if d is None:
        return f"{what}: none seen"
    line = f"{what}: {text(d)} (last at {d['t_s']:.3f} s, {d['frames']} frames)"
    ch = d["changes"]
    if not ch:
        return line + ", unchanged"
    line += ", changed: " + ", ".join(f"{c['field']} {c['from']} -> {c['to']} at {c['t_s']:.3f} s "
                                       + ("after a reboot" if c["after_reboot"] else "with no reboot")
                                       for c in ch[:6]) + (" ..." if len(ch) > 6 else "")
    return line

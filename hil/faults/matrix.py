"""The fault matrix behind `ddmr faults`: every fault the issue names, its detection, the
reaction, the recovery, and the bound each one asserts (docs/FAULTS.md has the table).

Each case runs the real plant emulator and controller node (hil.faults.session) on a
real python-can bus with FaultyBus wrappers, then measures from the nodes' own counters,
the receivers' accepted-frame accounting (TrackingReceiver) and the FaultyBus traces. The
`*_process_kill` cases run the two nodes as separate OS processes (hil.faults.procnode)
on a bus that crosses processes and kill one with SIGKILL; they measure from a monitor
on the same wire and the surviving processes' stats.
Lockstep wherever the fault allows it (deterministic: the run is compared step for step
with the in-process reference), realtime where timing is the point (a few seconds each).

The scenario is paper-a's circle with the robot starting *on* the reference, so the
tracking error measures the faults and not the start-up transient.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.bus import resolve_bus_kind
from hil.controller_node import CONTROLLER_COLUMNS
from hil.faults.bus import RX, TX, Decision, DirectionFaults, key_of
from hil.faults.scenario import fault_scenario
from hil.faults.session import (
    DRIVES,
    ID_CMD,
    ID_CONSTANTS,
    ID_CONTROL,
    ID_CTRL_HB,
    ID_CTRL_SESSION,
    ID_DIAG,
    ID_DRIVE_SESSION,
    ID_FB,
    ID_IDENTITY,
    ID_STATUS,
    NODE_ID,
    NodeFaults,
    Session,
    SessionConfig,
)
from hil.faults.stall import StallPlan
from hil.plant_node import PLANT_COLUMNS
from hil.runner import NodeRecords, compare_sequences, run_inprocess
from protocol.codec import (
    ClearRefusal,
    DriveRequest,
    DriveState,
    FaultFlag,
    decode_drive_status,
    decode_wheel_voltage_cmd,
    new_session,
)
from protocol.e2e import E2EReceiver, RxStatus
from protocol.params import NodeTimeouts
from sim.reference import build_reference
from sim.scenario import Scenario

ProgressFn = Callable[[float], None]
ALL_IDS = frozenset({ID_CMD, ID_FB, ID_STATUS, ID_CONTROL, ID_CTRL_HB, ID_DIAG, ID_DRIVE_SESSION, ID_CTRL_SESSION,
                     ID_IDENTITY, ID_CONSTANTS})
CRC_RESIDUAL_P = 2.0**-16  # a random corruption passes CRC-16 with this probability
LOSS_RMS_FACTOR = 2.0  # the issue's bound: tracking RMS within 2x of nominal
# Scheduling allowance on wall-clock reaction bounds: the controller checks its feedback
# deadline every feedback_timeout_s (3 ms) and this 2-core host is shared.
REACTION_SLACK_S = 0.005
# Longest wait for a node process to come up and run (Python under QEMU emulation, where
# the vcan VM runs these cases, starts ~13x slower than on the host and shares 2 CPUs)
PROC_WAIT_S = 180.0


@dataclass(frozen=True, kw_only=True)
class MatrixConfig:
    bus: str = "auto"  # "auto" or a python-can interface
    channel: str = "vcan0"
    bitrate: int | None = None  # [bit/s] for adapters that take one from python-can
    quick: bool = False
    seed: int = 6
    only: tuple[str, ...] = ()  # case names; empty: all
    drive: str = "python"  # hil.faults.session.DRIVES: the drive node's protocol logic

    @property
    def realtime_steps(self) -> int:
        return 1500 if self.quick else 3000

    @property
    def corrupt_steps(self) -> int:  # two corrupted frames per step: 10,000 in the full run
        return 1000 if self.quick else 5000


@dataclass(kw_only=True)
class FaultResult:
    name: str
    mode: str
    fault: str
    detection: str
    reaction: str
    recovery: str
    bound: str
    injected: int = 0
    detected: int = 0
    applied_bad: int = 0
    passed: bool = False
    reaction_time_ms: float | None = None
    tracking_rms_mm: float | None = None
    tracking_ratio: float | None = None  # tracking_rms / nominal (realtime)
    checks: dict[str, bool] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class _Ctx:
    cfg: MatrixConfig
    kind: str
    scenario: Scenario
    nominal_rms_m: float = math.nan
    inprocess_rms_m: float = math.nan
    # what the process cases' nodes load (a shipped name or a TOML path; fault_scenario of it)
    scenario_source: str = "paper-a"
    proc_steps: int | None = None  # controller steps of the process cases (None: realtime_steps)

    @property
    def nominal_clean(self) -> bool:
        return self.nominal_rms_m <= LOSS_RMS_FACTOR * self.inprocess_rms_m


# --- measurements -----------------------------------------------------------------------


def tracking_rms_m(s: Session, scenario: Scenario) -> float:
    """RMS of the true COM position error against the reference *at the drive's time*,
    over the samples the controller drove (up to its last step)."""
    p = s.plant_rows()
    n = min(p["t_s"].size, s.ctrl._k_ref + 1) if s.ctrls else p["t_s"].size
    if n == 0:
        return math.nan
    dt = scenario.rates.inner_dt_s
    k = np.rint(p["t_s"][:n] / dt).astype(int)
    ref = build_reference(scenario, int(k.max()) + 1)
    e = np.hypot(p["x_m"][:n] - ref.x_m[k], p["y_m"][:n] - ref.y_m[k])
    return float(np.sqrt(np.mean(e * e)))


def odometry_error(s: Session) -> tuple[float, float] | None:
    """The controller's odometry at its last step against the true pose of the sample that
    step received (found by its wire counts in the last drive's record): (position [m],
    heading [rad]). After a drive outage it shows the motion no count of the new boot
    gave. None if the sample is not found."""
    if not s.ctrl.rows:
        return None
    rows = np.asarray(s.plant.rows, dtype=float).reshape(-1, len(PLANT_COLUMNS))
    p = {n: rows[:, i] for i, n in enumerate(PLANT_COLUMNS)}
    raw_r, raw_l = s.ctrl._last_raw
    w = 1 << 16
    hit = np.nonzero((p["enc_r"] % w == raw_r) & (p["enc_l"] % w == raw_l))[0]
    if hit.size == 0:
        return None
    j = int(hit[-1])
    last = s.ctrl.rows[-1]
    x, y, th = (last[CONTROLLER_COLUMNS.index(n)] for n in ("x_odo_m", "y_odo_m", "theta_odo_rad"))
    dth = math.remainder(th - p["theta_rad"][j], 2.0 * math.pi)
    return math.hypot(x - p["x_m"][j], y - p["y_m"][j]), dth


def _session(ctx: _Ctx, mode: str, n: int, **kw: Any) -> Session:
    return Session(SessionConfig(
        scenario=ctx.scenario, mode=mode, n_steps=n, bus=ctx.kind, channel=ctx.cfg.channel,
        bitrate=ctx.cfg.bitrate, seed=ctx.cfg.seed, drive=ctx.cfg.drive, **kw,
    ))


def _run_plain(s: Session) -> None:
    s.start_plant()
    s.start_controller()
    s.finish()


def _matches_inprocess(s: Session, scenario: Scenario, n: int) -> tuple[bool, int | None]:
    rec = NodeRecords(plant=s.plant_rows(), controller=s.ctrl.record_arrays(), plant_stats={}, controller_stats={})
    ref = run_inprocess(scenario, "fixed", n)
    same, first = compare_sequences(rec, ref, n)
    return same and s.ctrl.stats.steps == n, first


def _rx_sum(s: Session, key: str) -> int:
    counters = [p.rx_counters() for p in s.plants] + [r.counters for r in s.ctrl_rx]
    return sum(int(getattr(c, key)) for c in counters)


def _applied_bad(s: Session) -> int:
    return sum(r.applied_bad + r.applied_twice for r in s.plant_rx + s.ctrl_rx)


def _applied_bad_by_name(s: Session) -> dict[str, int]:
    names = MESSAGE_NAMES
    out: dict[str, int] = {}
    for r in s.plant_rx + s.ctrl_rx:
        for ident, n in r.applied_bad_by_id.items():
            if n:
                key = names.get(ident, hex(ident))
                out[key] = out.get(key, 0) + n
    return out


MESSAGE_NAMES = {ID_CMD: "WheelVoltageCmd", ID_FB: "EncoderFeedback", ID_CONTROL: "DriveControl",
                 ID_STATUS: "DriveStatus", ID_CTRL_HB: "ControllerHeartbeat", ID_DIAG: "DriveDiagnostics",
                 ID_IDENTITY: "DriveIdentity", ID_CONSTANTS: "DriveConstants"}
# sent once per lockstep step (or at its start and end): a lockstep case's counts of these are
# a function of the seed alone; the 10 Hz ones follow the wall clock (more on a slower host)
INNER_RATE_IDS = frozenset({ID_CMD, ID_FB, ID_CONTROL})


def _decisions(s: Session, ident: int) -> list[Decision]:
    """The fault decisions of every frame of `ident` its sender's FaultyBus offered (each ID
    has one sender), in send order."""
    return s.plant_bus.decisions.get((TX, ident), []) + s.ctrl_bus.decisions.get((TX, ident), [])


def _by_message(s: Session, injected: Callable[[Decision], bool], detected: tuple[RxStatus, ...],
                unread: dict[int, int] | None = None) -> dict[str, Any]:
    """Per message: frames offered, faults injected (`injected` of their decisions), frames the
    receivers classified with a `detected` status, suspects classified and (`unread`, from
    _unread_suspects) left unread at the stop, and a digest of the per-frame decisions (equal
    digests: the same fault on every frame of that message)."""
    out: dict[str, Any] = {}
    for ident, name in MESSAGE_NAMES.items():
        dec = _decisions(s, ident)
        out[name] = {
            "inner_rate": ident in INNER_RATE_IDS,
            "frames": len(dec),
            "injected": sum(map(injected, dec)),
            "detected": sum(rx.status_by_id.get((ident, st), 0) for rx in s.plant_rx + s.ctrl_rx for st in detected),
            "received": sum(rx.suspects_by_id.get(ident, 0) for rx in s.plant_rx + s.ctrl_rx),
            "unread_at_stop": (unread or {}).get(ident, 0),
            "decisions_sha256": hashlib.sha256(repr(dec).encode()).hexdigest()[:16],
        }
    return out


def _tx_trace(bus_trace: list[tuple[float, str, int, bytes]], ident: int, direction: str = TX) -> list[tuple[float, bytes]]:
    return [(t, d) for t, dr, i, d in bus_trace if i == ident and dr == direction]


def _fault_status(s: Session) -> list[tuple[float, Any]]:
    """(time, DriveStatus) of every FAULT status the drive(s) sent."""
    out = []
    for t, data in _tx_trace(s.plant_bus.trace, ID_STATUS):
        st = decode_drive_status(data)
        if st.state == DriveState.FAULT:
            out.append((t, st))
    return out


def reference_lag_periods(s: Session, scenario: Scenario) -> int | None:
    """Drive periods by which the controller's reference index trails the drive's sample
    clock at its last step (0: aligned): the sample whose counts the last step received."""
    if len(s.plants) != 1 or not s.ctrl.rows:
        return None
    last = s.ctrl.rows[-1]
    p = s.plant_rows()
    # the wire carries 16-bit counts; the controller unwrapped them (its rows) from its first frame
    w = 1 << 16
    hit = np.nonzero((p["enc_r"] % w == last[2] % w) & (p["enc_l"] % w == last[3] % w))[0]
    if hit.size == 0:
        return None
    k_drive = int(np.rint(p["t_s"][hit[-1]] / scenario.rates.inner_dt_s))
    return k_drive - s.ctrl._k_ref


def _finish_tracking(r: FaultResult, ctx: _Ctx, s: Session) -> None:
    rms = tracking_rms_m(s, ctx.scenario)
    r.tracking_rms_mm = rms * 1000.0
    if r.mode == "realtime" and math.isfinite(ctx.nominal_rms_m) and ctx.nominal_rms_m > 0:
        r.tracking_ratio = rms / ctx.nominal_rms_m
        r.figures["tracking_ratio_vs_inprocess"] = rms / ctx.inprocess_rms_m


def _tracking_ok(r: FaultResult, ctx: _Ctx) -> bool:
    """The 2x bound, against a realtime nominal that the host did not disturb itself (a
    nominal run above 2x the in-process RMS makes every ratio meaningless: then it fails)."""
    return ctx.nominal_clean and r.tracking_ratio is not None and r.tracking_ratio <= LOSS_RMS_FACTOR


def _odometry_figures(s: Session) -> dict[str, Any]:
    e = odometry_error(s)
    return {"odometry_error_mm": None if e is None else e[0] * 1000.0,
            "odometry_heading_error_mrad": None if e is None else e[1] * 1000.0}


def _node_figures(s: Session) -> dict[str, Any]:
    c, p = s.ctrl.stats, s.plant.stats
    return {
        "controller_steps": c.steps, "controller_end": c.end_reason, "fb_timeouts": c.fb_timeouts,
        "holds": c.holds, "safe_stops": c.safe_stops, "drive_faults_seen": c.drive_faults,
        "reenables": c.reenables, "controller_send_errors": c.send_errors,
        "plant_send_errors": sum(pl.stats.send_errors for pl in s.plants),
        "watchdog_trips": sum(pl.stats.watchdog_trips for pl in s.plants),
        "deadline_misses": p.deadline_misses, "plant_overruns": p.overruns,
        "rx_lost_frames": _rx_sum(s, "lost_frames"), "rx_bad_crc": _rx_sum(s, "bad_crc"),
        "rx_counter_repeat": _rx_sum(s, "counter_repeat"), "rx_counter_stale": _rx_sum(s, "counter_stale"),
        "rx_unknown_id": _rx_sum(s, "unknown_id"), "rx_wrong_dlc": _rx_sum(s, "wrong_dlc"),
        "rx_implausible": _rx_sum(s, "implausible"),
        "implausible_feedback": sum(ct.stats.implausible_feedback for ct in s.ctrls),
        "implausible_cmds": sum(pl.stats.implausible_cmds for pl in s.plants),
        "implausible_genuine": sum(r.implausible_genuine for r in s.plant_rx + s.ctrl_rx),
        "long_gaps": c.long_gaps, "last_long_gap_periods": c.last_long_gap_periods,
        "latency_p99_us": (s.ctrl.finish().latency or {}).get("p99_us"),
    }


# --- the cases --------------------------------------------------------------------------


def case_loss(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="loss_5pct", mode="realtime", fault="5 % of all frames dropped, both directions",
        detection="E2E counter skip (lost_frames), feedback timeout; drive: deadline misses",
        reaction="drive holds the last command (ZOH); controller re-runs the missed ticks on interpolated counts",
        recovery="next frame", bound=f"tracking RMS <= {LOSS_RMS_FACTOR:g} x nominal realtime",
    )
    f = DirectionFaults(drop_p=0.05)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        r.injected = s.plant_bus.tx_counts.dropped + s.ctrl_bus.tx_counts.dropped
        r.detected = _rx_sum(s, "lost_frames") + s.ctrl.stats.fb_timeouts
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s)
        r.checks = {
            "completed": s.ctrl.stats.end_reason == "completed",
            "tracking_within_bound": _tracking_ok(r, ctx),
            "none_applied_bad": r.applied_bad == 0,
        }
    return r


def case_delay(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="delay_jitter", mode="realtime", fault="every frame delayed 0.2 ms + uniform 0-0.5 ms, both directions",
        detection="command-to-feedback latency (echo counter), drive deadline misses",
        reaction="a late command takes effect when it lands (piecewise ZOH)", recovery="none needed",
        bound=f"tracking RMS <= {LOSS_RMS_FACTOR:g} x nominal realtime",
    )
    f = DirectionFaults(delay_s=0.0002, jitter_s=0.0005)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        r.injected = s.plant_bus.tx_counts.delayed + s.ctrl_bus.tx_counts.delayed
        r.detected = s.plant.stats.deadline_misses
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s)
        r.checks = {
            "completed": s.ctrl.stats.end_reason == "completed",
            "tracking_within_bound": _tracking_ok(r, ctx),
        }
    return r


def case_duplicate(ctx: _Ctx) -> FaultResult:
    n = 2000
    r = FaultResult(
        name="duplicate_20pct", mode="lockstep", fault="20 % of frames sent twice, both directions",
        detection="E2E counter repeat (delta 0)", reaction="the copy is rejected, never applied twice",
        recovery="none needed",
        bound="every copy that reached a receiver rejected as a repeat, the rest still queued, unread, when the "
              "nodes stopped (received + unread = injected, exactly); none applied; run identical to the "
              "in-process reference",
    )
    f = DirectionFaults(duplicate_p=0.2)
    with _session(ctx, "lockstep", n, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        r.injected = s.plant_bus.tx_counts.duplicated + s.ctrl_bus.tx_counts.duplicated
        r.detected = _data_rejections(s, (RxStatus.REPEAT,))
        # copies that reached a receiver (told from the genuine frame by the replay log)
        received, unread_by_id, unread = _copies_at_stop(s)
        s_inj, s_got, s_unread = _session_frame_copies(s, lambda d: d.duplicated, unread_by_id)
        r.applied_bad = _applied_bad(s)
        same, first = _matches_inprocess(s, ctx.scenario, n)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {
            "first_mismatch_step": first, "duplicates_received": received, "duplicates_unread_at_stop": unread,
            "session_frame_duplicates": s_inj, "session_frame_duplicates_received": s_got,
            "by_message": _by_message(s, lambda d: d.duplicated, (RxStatus.REPEAT,), unread_by_id)}
        # how many copies are still queued at the stop follows the host's speed; the verdict must
        # not: every copy is either classified (and rejected) or provably never read
        r.checks = {"matches_inprocess": same, "none_applied_twice": r.applied_bad == 0,
                    "all_detected": r.detected == received - s_got
                    and received - s_got + unread - s_unread == r.injected - s_inj}
    return r


def case_reorder(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="reorder_5pct", mode="realtime", fault="5 % of frames held and delivered after the next one, both directions",
        detection="E2E: the newer frame is a counter skip, the old one stale (not newer than the last accepted)",
        reaction="the stale frame is rejected", recovery="next frame",
        bound=f"no stale frame applied; tracking RMS <= {LOSS_RMS_FACTOR:g} x nominal",
    )
    f = DirectionFaults(reorder_p=0.05)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        r.injected = s.plant_bus.tx_counts.reordered + s.ctrl_bus.tx_counts.reordered
        r.detected = _rx_sum(s, "counter_stale")
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {"stale_frames_delivered": len(s.plant_bus.suspects) + len(s.ctrl_bus.suspects)}
        r.checks = {
            "completed": s.ctrl.stats.end_reason == "completed",
            "none_applied_stale": r.applied_bad == 0,
            "tracking_within_bound": _tracking_ok(r, ctx),
        }
    return r


def _unread_suspects(s: Session) -> dict[int, int]:
    """Suspect frames (corrupted copies, replayed or duplicated copies) still queued, never
    read, on the nodes' buses once both nodes stopped, per arbitration ID: sent after their
    receiver's last look (at the end of a lockstep run the controller's DISABLE and last
    heartbeat, the drive's last status and feedback frames; how many depends on how fast the
    host wound the nodes down). Drained here through each bus's receiver's `is_suspect` (the
    n-th arrival of some bytes is their n-th send: the replay log tells a copy from the
    genuine frame), so that the copies the receivers classified plus these make up every copy
    injected, exactly."""
    out: dict[int, int] = {}
    # a node's bus carries what the other node sent: the drive's receiver reads the plant bus
    for bus, rxs in ((s.plant_bus, s.plant_rx), (s.ctrl_bus, s.ctrl_rx)):
        while (m := bus.inner.recv(timeout=0.0)) is not None:
            ident, data = key_of(m)
            if (rxs[-1].is_suspect(ident, data) if rxs else (ident, data) in s.suspects):
                out[ident] = out.get(ident, 0) + 1
    return out


def _tracked_sum(s: Session, key: str) -> int:
    """A TrackingReceiver count summed over every receiver of the session."""
    return sum(int(getattr(rx, key)) for rx in s.plant_rx + s.ctrl_rx)


SESSION_IDS = (ID_DRIVE_SESSION, ID_CTRL_SESSION)


def _session_frame_copies(
    s: Session, injected: Callable[[Decision], bool], unread_by_id: dict[int, int],
) -> tuple[int, int, int]:
    """(injected, classified, unread at the stop) copies of the session frames. They are
    counted apart: a copy of a session frame within its session is a refresh that changes
    nothing (an announce's freshness is its session growing), taken without being applied;
    the tracker never counts one applied."""
    inj = sum(len([d for d in b.decisions.get((TX, i), []) if injected(d)])
              for b in (s.plant_bus, s.ctrl_bus) for i in SESSION_IDS)
    got = sum(rx.suspects_by_id.get(i, 0) for rx in s.plant_rx + s.ctrl_rx for i in SESSION_IDS)
    return inj, got, sum(unread_by_id.get(i, 0) for i in SESSION_IDS)


def _data_rejections(s: Session, statuses: tuple[RxStatus, ...]) -> int:
    """Frames of the data messages (not the session frames) the receivers classified with one
    of `statuses`."""
    return sum(k for rx in s.plant_rx + s.ctrl_rx for (i, st), k in rx.status_by_id.items()
               if st in statuses and i not in SESSION_IDS)


def _copies_at_stop(s: Session) -> tuple[int, dict[int, int], int]:
    """(copies the receivers classified, unread suspects per ID, their sum), read in that
    order: the drain of _unread_suspects comes after the receivers' own count."""
    received = _tracked_sum(s, "suspects_seen")
    unread_by_id = _unread_suspects(s)
    return received, unread_by_id, sum(unread_by_id.values())


def _corruption(ctx: _Ctx, *, bits: tuple[int, ...], name: str) -> tuple[Session, int]:
    n = ctx.cfg.corrupt_steps
    f = DirectionFaults(corrupt_p=1.0, corrupt_bits=bits, corrupt_retransmit=True)
    s = _session(ctx, "lockstep", n, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f))
    try:
        _run_plain(s)
    except BaseException:
        s.close()
        raise
    return s, n


def case_bitflip(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="bitflip_1_2bit", mode="lockstep",
        fault="every frame preceded by a copy with 1 or 2 flipped bits, both directions",
        detection="E2E CRC-16 (bad_crc)", reaction="the copy is rejected; the good frame that follows is used",
        recovery="none needed",
        bound="0 applied; every copy that reached a receiver caught by the CRC-16, the rest still queued, unread, "
              "when the nodes stopped (received + unread = injected, exactly); run identical to the in-process "
              "reference",
    )
    s, n = _corruption(ctx, bits=(1, 2), name=r.name)
    with s:
        r.injected = s.plant_bus.tx_counts.corrupted + s.ctrl_bus.tx_counts.corrupted
        # caught by the CRC-16 but counted wrong_version: an announce frame's copy whose byte 0
        # happens to be its protocol-1 CRC-8 (1 in 256; tracking._past_crc). Left out, this made
        # the check fail now and then on a slow host, which sends more heartbeats per step
        crc_as_version = _tracked_sum(s, "suspects_crc_as_version")
        r.detected = _rx_sum(s, "bad_crc") + crc_as_version
        received, unread_by_id, unread = _copies_at_stop(s)
        r.applied_bad = _applied_bad(s)
        same, first = _matches_inprocess(s, ctx.scenario, n)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {"first_mismatch_step": first, "corrupted_received": received,
                                        "corrupted_unread_at_stop": unread,
                                        "crc_caught_as_wrong_version": crc_as_version,
                                        "by_message": _by_message(s, lambda d: d.corrupt_mask != 0,
                                                                  (RxStatus.BAD_CRC,), unread_by_id)}
        # the count of copies in flight at the stop follows the host's speed; the verdict must not:
        # every copy is either classified (and caught) or provably never read
        r.checks = {"none_applied": r.applied_bad == 0, "matches_inprocess": same,
                    "all_detected": r.detected == received and received + unread == r.injected}
    return r


def case_random_corruption(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="random_corruption", mode="lockstep",
        fault="every frame preceded by a copy XORed with a random multi-bit mask, both directions",
        detection="E2E CRC-16 (Profile 5), the counter window, then the nodes' plausibility checks (feedback "
                  "count jump > 2x no-load wheel speed per period; |u| > 1.05 x supply)",
        reaction="rejected copies are not used", recovery="none needed",
        bound="0 corrupted frames applied (any message); CRC-16 misses within 5 sigma of 2^-16; no genuine "
              "frame rejected as implausible; run identical to the in-process reference",
    )
    s, n = _corruption(ctx, bits=(0,), name=r.name)
    with s:
        r.injected = s.plant_bus.tx_counts.corrupted + s.ctrl_bus.tx_counts.corrupted
        r.detected = (_rx_sum(s, "bad_crc") + _rx_sum(s, "counter_repeat") + _rx_sum(s, "counter_stale")
                      + _rx_sum(s, "implausible"))
        # corrupted copies that reached a receiver, and those the CRC did not catch
        received, _by_id, unread = _copies_at_stop(s)
        crc_missed = _tracked_sum(s, "suspects_past_crc")
        # caught by the CRC-16 but counted wrong_version (byte 0 a protocol-1 CRC-8 by chance)
        crc_as_version = _tracked_sum(s, "suspects_crc_as_version")
        r.applied_bad = _applied_bad(s)
        by_name = _applied_bad_by_name(s)
        p_crc = CRC_RESIDUAL_P
        expected = received * p_crc
        sigma = math.sqrt(received * p_crc * (1 - p_crc))
        same, first = _matches_inprocess(s, ctx.scenario, n)
        _finish_tracking(r, ctx, s)
        ref = run_inprocess(ctx.scenario, "fixed", n).plant
        ref_xy = build_reference(ctx.scenario, n)
        e = np.hypot(ref["x_m"] - ref_xy.x_m[: ref["x_m"].size], ref["y_m"] - ref_xy.y_m[: ref["y_m"].size])
        clean_rms_mm = float(np.sqrt(np.mean(e * e))) * 1000.0
        figs = _node_figures(s)
        r.figures = figs | {
            "corrupted_received": received, "corrupted_unread_at_stop": unread,
            "crc_missed": crc_missed, "crc_missed_expected": expected, "crc_caught_as_wrong_version": crc_as_version,
            "crc_residual_probability": p_crc,
            # a random corruption that passes CRC-16 must also land in the counter window
            # (<= 2047 of 4096) and, for feedback, within the count bound: at most p_crc / 2 per frame
            "residual_error_probability_per_frame": p_crc * 0.5,
            "caught_after_crc": crc_missed - r.applied_bad, "applied_bad_by_message": by_name,
            "implausible_bad": _tracked_sum(s, "implausible_bad"),
            "fault_free_inprocess_rms_mm": clean_rms_mm, "matches_inprocess": same, "first_mismatch_step": first,
        }
        r.checks = {
            "none_applied_bad": r.applied_bad == 0,
            "every_copy_accounted": received + unread == r.injected,
            "crc_miss_rate_as_designed": abs(crc_missed - expected) <= 5 * sigma + 1,
            "no_genuine_frame_rejected": figs["implausible_genuine"] == 0,
            "matches_inprocess": same,
            "tracking_within_bound": (r.tracking_rms_mm or math.inf) <= LOSS_RMS_FACTOR * clean_rms_mm,
            "completed": s.ctrl.stats.end_reason == "completed",
        }
    return r


def case_burst_feedback(ctx: _Ctx, outage_ms: int = 100) -> FaultResult:
    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    bound_s = t.safe_stop_after_s + t.feedback_timeout_s + REACTION_SLACK_S
    stops = outage_ms / 1000.0 > t.safe_stop_after_s
    r = FaultResult(
        name=f"feedback_outage_{outage_ms}ms", mode="realtime",
        fault=f"no frame from the drive reaches the controller for {outage_ms} ms",
        detection="feedback timeout (3 ms)",
        reaction="HOLD (re-send last voltages)" + (", then SAFE_STOP: 0 V commands" if stops else ""),
        recovery="first fresh feedback: RUNNING again, the reference re-aligned by the drive's sample count",
        bound=(f"0 V commanded within {bound_s * 1000:.0f} ms of the last feedback; " if stops else "")
        + "the drive's watchdog does not trip; reference_lag_periods = 0 after recovery",
    )
    at = ctx.cfg.realtime_steps // 3
    f = DirectionFaults(only_ids=frozenset({ID_FB, ID_STATUS, ID_DIAG}), burst_at_frame=at, burst_s=outage_ms / 1000.0)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, plant=NodeFaults(tx=f)) as s:
        _run_plain(s)
        c = s.plant_bus.tx_counts
        r.injected = c.burst_dropped
        r.detected = s.ctrl.stats.fb_timeouts
        rx_fb = [tt for tt, _ in _tx_trace(s.ctrl_bus.trace, ID_FB, RX)]
        t0 = c.burst_start_s or 0.0
        last_fb = max((tt for tt in rx_fb if tt <= t0), default=t0)
        cmds = [(tt, decode_wheel_voltage_cmd(d)) for tt, d in _tx_trace(s.ctrl_bus.trace, ID_CMD) if tt > last_fb]
        first_cmd = cmds[0][0] - last_fb if cmds else math.nan
        zero = next((tt for tt, m in cmds if m.u_r_mv == 0 and m.u_l_mv == 0), math.nan)
        r.reaction_time_ms = (zero - last_fb) * 1000.0
        resumed = next((tt for tt in rx_fb if tt > (c.burst_end_s or math.inf)), math.nan)
        lag = reference_lag_periods(s, ctx.scenario)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {
            "first_command_after_last_feedback_ms": first_cmd * 1000.0,
            "safe_stop_after_last_feedback_ms": r.reaction_time_ms,
            "outage_ms": ((c.burst_end_s or math.nan) - t0) * 1000.0,
            "feedback_back_after_outage_ms": (resumed - (c.burst_end_s or math.nan)) * 1000.0,
            "reference_lag_periods": lag,
            "outage_periods_sized": s.ctrl.stats.max_gap_periods,
        }
        r.checks = {
            "reference_realigned": lag == 0,
            "drive_watchdog_not_tripped_in_outage": not any(
                t0 <= tt <= (c.burst_end_s or math.inf) + 0.05 for tt, _ in _fault_status(s)),
            "completed": s.ctrl.stats.end_reason == "completed",
        }
        if stops:
            r.checks["held_then_safe_stop"] = s.ctrl.stats.holds > 0 and s.ctrl.stats.safe_stops >= 1
            r.checks["safe_stop_in_time"] = r.reaction_time_ms <= bound_s * 1000.0
        else:
            r.checks["held"] = s.ctrl.stats.holds > 0  # a SAFE_STOP here is the host stalling a node, reported
    return r


def _watchdog_checks(
    s: Session, t_kill: float, watchdog_ms: float, window_end_s: float
) -> tuple[dict[str, bool], dict[str, Any], float]:
    """After commands stop at t_kill: the first FAULT status's cmd_age (the drive's own
    clock), the wall time from the last command the drive received, and 0 V in every
    sample from the first fault until `window_end_s` (no command reached the drive)."""
    faults = [(tt, st) for tt, st in _fault_status(s) if tt >= t_kill]
    t_fault = faults[0][0] if faults else math.inf
    rx_cmds = [tt for tt, _ in _tx_trace(s.plant_bus.trace, ID_CMD, RX) if tt <= t_fault]
    age_ms = float(faults[0][1].cmd_age_ms) if faults else math.nan
    wall_ms = (t_fault - rx_cmds[-1]) * 1000.0 if faults and rx_cmds else math.nan
    # each plant sample at the time the drive recorded it (not by the feedback frames: a
    # sample recorded while the drive knows no controller session goes out as no frame)
    rows = s.plant_rows()
    n = rows["t_s"].size
    zero_ok, n_window = False, 0
    if len(s.plants) == 1 and len(s.plant.row_times) == n > 0:
        t_rows = np.asarray(s.plant.row_times)
        # a sample holds the period it closes: the periods that began after the FAULT went
        # out (the sample before was recorded after it), however long a loaded host made the
        # period the fault fell in (a fixed 1.5 ms after it once read that period's voltage
        # before the fault, 2.8 ms long under a CPU hog)
        began = np.concatenate(([-np.inf], t_rows[:-1]))
        w = (began > t_fault) & (t_rows < window_end_s)
        n_window = int(np.count_nonzero(w))
        zero_ok = n_window > 0 and bool(np.all(rows["u_r_held_mv"][w] == 0) and np.all(rows["u_l_held_mv"][w] == 0))
    checks = {
        "watchdog_fault": bool(faults) and bool(faults[0][1].fault_flags & FaultFlag.WATCHDOG),
        "zeroed_within_watchdog": age_ms <= watchdog_ms + 2.0,  # + the 1 ms tick it is checked on, rounding
        "zero_volts_while_no_command": zero_ok,
    }
    figures = {"cmd_age_at_fault_ms": age_ms, "wall_last_command_to_fault_ms": wall_ms,
               "zero_volt_samples_checked": n_window, "first_fault_s": t_fault}
    return checks, figures, age_ms


def _reenabled_explicitly(s: Session, after_t: float, plant_index: int = -1) -> bool:
    """The drive (instance) ran again only after an accepted ENABLE since `after_t`."""
    ctl = [(tt, req) for tt, req in s.plant_rx[plant_index].controls if tt >= after_t]
    running = [tt for tt, d in _tx_trace(s.plant_bus.trace, ID_STATUS)
               if tt >= after_t and decode_drive_status(d).state == DriveState.RUNNING]
    enables = [tt for tt, req in ctl if req == DriveRequest.ENABLE]
    return bool(running) and bool(enables) and enables[0] <= running[0]


def case_command_stop(ctx: _Ctx) -> FaultResult:
    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    wd_ms = t.watchdog_timeout_s * 1000.0
    r = FaultResult(
        name="commands_stop_300ms", mode="realtime", fault="the controller's WheelVoltageCmd frames vanish for 300 ms",
        detection="drive watchdog (no accepted command for 50 ms of drive time)",
        reaction="0 V (brake), FAULT with WATCHDOG latched",
        recovery="explicit CLEAR_FAULT + ENABLE from the controller",
        bound=f"0 V within {wd_ms:.0f} ms (+2 ms tick) of the last command; RUNNING again only after ENABLE",
    )
    at = ctx.cfg.realtime_steps // 3
    f = DirectionFaults(only_ids=frozenset({ID_CMD}), burst_at_frame=at, burst_s=0.3)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        c = s.ctrl_bus.tx_counts
        t0 = c.burst_start_s or 0.0
        r.injected = c.burst_dropped
        r.detected = sum(p.stats.watchdog_trips for p in s.plants)
        checks, figs, age = _watchdog_checks(s, t0, wd_ms, c.burst_end_s or t0)
        r.reaction_time_ms = age
        r.checks = checks | {"reenabled_explicitly": _reenabled_explicitly(s, figs["first_fault_s"]),
                             "completed": s.ctrl.stats.end_reason == "completed"}
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | figs
    return r


def case_babble(ctx: _Ctx, *, filters: bool) -> FaultResult:
    n = 2000
    hz = 2000.0
    r = FaultResult(
        name="babble_foreign_ids" if filters else "babble_no_filters", mode="lockstep",
        fault=f"both nodes' buses also carry {hz:g} frames/s each of foreign IDs (other nodes, extended, remote; DLC 0-8)",
        detection=("acceptance filters (kernel-side on socketcan, python-can's before the node's code on virtual)"
                   if filters else "E2E unknown_id (filters off)"),
        reaction="dropped before the node's code" if filters else "counted, never used", recovery="none needed",
        bound=("the nodes see 0 foreign frames; run identical to the in-process reference" if filters
               else "every foreign frame classified unknown_id; run identical to the in-process reference"),
    )
    f = DirectionFaults(babble_hz=hz)
    with _session(ctx, "lockstep", n, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f), install_filters=filters) as s:
        _run_plain(s)
        for bus in (s.plant_bus, s.ctrl_bus):  # babbling stops before the queues are drained
            bus.set_faults(tx=DirectionFaults())
        r.injected = s.plant_bus.tx_counts.babbled + s.ctrl_bus.tx_counts.babbled
        seen = _rx_sum(s, "unknown_id") + _rx_sum(s, "not_data")
        # frames still queued when the nodes stopped: drain them (classified the same way)
        left = 0
        while (m := s.plant_bus.recv(timeout=0.0)) is not None:  # through the drive's own receive path
            before = s.plant.rx_counters().accepted
            s.plant.handle(m, time.perf_counter())
            left += s.plant.rx_counters().accepted == before
        while (m := s.ctrl_bus.recv(timeout=0.0)) is not None:
            res = s.ctrl_rx[-1].classify(m.arbitration_id, m.data, is_extended_id=m.is_extended_id,
                                         is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame)
            left += not res.accepted
        r.applied_bad = _applied_bad(s)
        same, first = _matches_inprocess(s, ctx.scenario, n)
        r.figures = _node_figures(s) | {"foreign_frames_seen_by_nodes": seen, "drained_after_stop": left,
                                        "first_mismatch_step": first, "filters": filters, "bus": ctx.kind}
        # each node receives the other's babble (a bus does not echo a sender's own frames)
        r.detected = r.injected - seen - left if filters else seen + left
        r.checks = {"matches_inprocess": same,
                    ("no_foreign_frame_reached_a_node" if filters else "every_foreign_frame_classified"):
                        (seen + left == 0) if filters else (r.detected == r.injected)}
        _finish_tracking(r, ctx, s)
    return r


def case_send_failures(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="send_failures_enobufs", mode="realtime",
        fault="2 % of send() calls raise CanOperationError (ENOBUFS), both nodes",
        detection="the sender's send_errors counter (== injected); the receiver sees a loss",
        reaction="frame dropped, loop goes on", recovery="next frame",
        bound=f"every failure counted; loop completes; tracking RMS <= {LOSS_RMS_FACTOR:g} x nominal",
    )
    f = DirectionFaults(send_fail_p=0.02)
    with _session(ctx, "realtime", ctx.cfg.realtime_steps, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        r.injected = s.plant_bus.tx_counts.send_failures + s.ctrl_bus.tx_counts.send_failures
        r.detected = s.ctrl.stats.send_errors + s.plant.stats.send_errors
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s)
        r.checks = {"all_counted": r.detected == r.injected, "completed": s.ctrl.stats.end_reason == "completed",
                    "tracking_within_bound": _tracking_ok(r, ctx)}
    return r


def case_plant_restart(ctx: _Ctx) -> FaultResult:
    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    bound_s = t.safe_stop_after_s + t.feedback_timeout_s + REACTION_SLACK_S
    r = FaultResult(
        name="plant_restart", mode="realtime", fault="drive emulator killed mid-run, a fresh board up 200 ms later",
        detection="feedback timeout; DriveStatus READY (a rebooted drive) while running",
        reaction="HOLD, SAFE_STOP (0 V); the new drive outputs 0 V in READY",
        recovery="the controller sends an explicit ENABLE; the drive runs only after it",
        bound=f"0 V commanded within {bound_s * 1000:.0f} ms of the last feedback; restart seen; drive RUNNING only after ENABLE",
    )
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        t_kill = s.kill_plant()
        time.sleep(0.2)
        t_up = time.perf_counter()
        s.start_plant(keep_physics=True)
        s.finish()
        rx_fb = [tt for tt, _ in _tx_trace(s.ctrl_bus.trace, ID_FB, RX)]
        last_fb = max((tt for tt in rx_fb if tt <= t_kill), default=t_kill)
        cmds = [(tt, decode_wheel_voltage_cmd(d)) for tt, d in _tx_trace(s.ctrl_bus.trace, ID_CMD) if tt > last_fb]
        zero = next((tt for tt, m in cmds if m.u_r_mv == 0 and m.u_l_mv == 0), math.nan)
        r.reaction_time_ms = (zero - last_fb) * 1000.0
        r.injected = 1
        r.detected = int(s.ctrl.stats.reenables >= 1)
        enables = [tt for tt, req in s.plant_rx[-1].controls if req == DriveRequest.ENABLE]
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {
            "safe_stop_after_last_feedback_ms": r.reaction_time_ms,
            "restart_to_enable_ms": (enables[0] - t_up) * 1000.0 if enables else None,
            "new_drive_commands_applied": s.plants[-1].stats.commands_applied,
        } | _odometry_figures(s)
        r.checks = {
            "safe_stop_in_time": r.reaction_time_ms <= bound_s * 1000.0,
            "restart_detected": s.ctrl.stats.reenables >= 1,
            "runs_only_after_enable": _reenabled_explicitly(s, t_up),
            "new_drive_applied_commands": s.plants[-1].stats.commands_applied > 0,
            "completed": s.ctrl.stats.end_reason == "completed",
        }
    return r


def case_controller_restart(ctx: _Ctx) -> FaultResult:
    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    wd_ms = t.watchdog_timeout_s * 1000.0
    r = FaultResult(
        name="controller_restart", mode="realtime", fault="controller killed mid-run (no DISABLE), restarted 200 ms later",
        detection="drive watchdog (50 ms)", reaction="0 V (brake), FAULT (WATCHDOG)",
        recovery="the new controller sees FAULT: CLEAR_FAULT, then ENABLE (its own tick 0)",
        bound=f"0 V within {wd_ms:.0f} ms (+2 ms tick) of the last command; RUNNING again only after ENABLE",
    )
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        t_kill = s.kill_controller()
        time.sleep(0.2)
        t_up = time.perf_counter()
        s.start_controller()
        s.finish()
        enables = [tt for tt, req in s.plant_rx[-1].controls if tt >= t_up and req == DriveRequest.ENABLE]
        checks, figs, age = _watchdog_checks(s, t_kill, wd_ms, enables[0] if enables else t_up)
        r.reaction_time_ms = age
        r.injected = 1
        r.detected = s.plant.stats.watchdog_trips
        ctl = [req for tt, req in s.plant_rx[-1].controls if tt >= t_up]
        r.checks = checks | {
            "cleared_then_enabled": DriveRequest.CLEAR_FAULT in ctl and DriveRequest.ENABLE in ctl
            and ctl.index(DriveRequest.CLEAR_FAULT) < ctl.index(DriveRequest.ENABLE),
            "runs_only_after_enable": _reenabled_explicitly(s, t_up),
            "new_controller_completed": s.ctrl.stats.end_reason == "completed",
        }
        r.figures = _node_figures(s) | figs
        # the new controller starts its own reference at its tick 0 from the scenario's
        # start pose: tracking against the first run's reference means nothing here
    return r


def case_replay(ctx: _Ctx) -> FaultResult:
    # a history longer than the 12-bit counter's range, with ages drawn from protocol 2's
    # residual bands too (4092-4096 mod 4096; 129-255 mod 256 on the 8-bit streams); then a
    # realtime phase with a drive and a controller reboot, the replay history kept across
    # both, so that frames recorded before either reboot are replayed after it
    n = 6000 if ctx.cfg.quick else 12000
    age_max = 5000 if ctx.cfg.quick else 10000
    r = FaultResult(
        name="replay_old_frames", mode="lockstep",
        fault=f"10 % of frames followed by a re-sent copy of a frame of the same ID 1-{age_max} frames old, both "
        "directions, 5 % of those with ages in protocol 2's residual bands (4092-4096 mod 4096; 129-255 mod 256 on "
        "the 8-bit-counter frames); then, realtime, the same with a drive reboot and a controller reboot mid-run and "
        "the replay history kept across both",
        detection="E2E freshness (protocol 3): a replay of the same session pair is a repeat or stale frame; one "
        "older than a counter range or from before a reboot of either node fails the CRC over the freshness value "
        "(bad CRC)",
        reaction="every replayed frame is rejected", recovery="none needed",
        bound="0 replayed frames applied in either phase; lockstep: every replay that reached a receiver counted "
              "stale, repeat or bad CRC, the rest still queued, unread, when the nodes stopped (received + unread = "
              "injected, exactly), run identical to the in-process reference; replays in the former band and "
              "across a reboot both injected",
    )
    f = DirectionFaults(replay_p=0.1, replay_age_max=age_max, replay_band_p=0.05)
    with _session(ctx, "lockstep", n, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        _run_plain(s)
        pc, cc = s.plant_bus.tx_counts, s.ctrl_bus.tx_counts
        r.injected = pc.replayed + cc.replayed
        received, unread_by_id, unread = _copies_at_stop(s)
        # the session frames apart (_session_frame_copies)
        sess_injected, sess_received, sess_unread = _session_frame_copies(s, lambda d: d.replay_age > 0, unread_by_id)
        # as in the corruption cases: a heartbeat copy the CRC-16 caught whose byte 0 happens
        # to be its protocol-1 CRC-8 (1 in 256) is counted wrong_version, rejected all the same
        # (one such in a 8 x fast-clock run failed this check)
        crc_as_version = sum(k for rx in s.plant_rx + s.ctrl_rx
                             for i, k in rx.suspects_crc_as_version_by_id.items() if i not in SESSION_IDS)
        r.detected = _data_rejections(s, (RxStatus.STALE, RxStatus.REPEAT, RxStatus.BAD_CRC)) + crc_as_version
        r.applied_bad = _applied_bad(s)
        same, first = _matches_inprocess(s, ctx.scenario, n)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {
            "first_mismatch_step": first,
            "crc_caught_as_wrong_version": crc_as_version,
            "oldest_replay_frames": max(pc.replay_age_max_seen, cc.replay_age_max_seen),
            "replays_2048_plus": pc.replayed_wrapped + cc.replayed_wrapped,
            "replays_in_former_band": pc.replayed_former_band + cc.replayed_former_band,
            "replays_8bit_ids": pc.replayed_8bit + cc.replayed_8bit,
            "replays_received": received, "replays_unread_at_stop": unread,
            "session_frame_replays": sess_injected, "session_frame_replays_received": sess_received,
            "by_message": _by_message(s, lambda d: d.replay_age > 0,
                                      (RxStatus.STALE, RxStatus.REPEAT, RxStatus.BAD_CRC), unread_by_id),
        }
        lockstep_ok = r.applied_bad == 0
        all_detected = (r.detected == received - sess_received
                        and received - sess_received + unread - sess_unread == r.injected - sess_injected)
    reboot = _replay_across_reboots(ctx, f)
    r.injected += reboot["replays_injected"]
    r.applied_bad += reboot["replays_applied"]
    r.figures["replays_across_reboot"] = reboot["replays_across_reboot"]
    r.figures["reboot_phase"] = reboot
    # every replay is either classified (and rejected) or provably never read: how many are
    # still queued at the stop follows the host's speed, the verdict does not
    r.checks = {"none_applied": lockstep_ok and reboot["replays_applied"] == 0, "matches_inprocess": same,
                "all_detected": all_detected,
                f"ages_up_to_{age_max}": r.figures["oldest_replay_frames"] >= 0.9 * age_max,
                "wrapped_ages_injected": r.figures["replays_2048_plus"] >= 100,
                "former_band_injected": r.figures["replays_in_former_band"] > 0,
                "across_reboot_injected": reboot["replays_across_reboot"] > 0,
                "reboots_detected": reboot["drive_reboots_seen"] == 1 and reboot["controller_reboots_seen"] >= 1,
                "reboot_phase_completed": reboot["controller_end"] == "completed"}
    return r


def _replay_across_reboots(ctx: _Ctx, f: DirectionFaults) -> dict[str, Any]:
    """The replay recipe `f` in realtime through a drive reboot and a controller reboot (the
    FaultyBus histories outlive both): what was replayed, across a reboot, and applied."""
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n, plant=NodeFaults(tx=f), controller=NodeFaults(tx=f)) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        s.kill_plant()
        time.sleep(0.02)
        s.start_plant(keep_physics=True)
        s.wait_steps(2 * n // 3)
        s.kill_controller()
        time.sleep(0.01)
        s.start_controller()
        s.finish()
        pc, cc = s.plant_bus.tx_counts, s.ctrl_bus.tx_counts
        return {
            "replays_injected": pc.replayed + cc.replayed,
            "replays_across_reboot": pc.replayed_across_reboot + cc.replayed_across_reboot,
            "replays_in_former_band": pc.replayed_former_band + cc.replayed_former_band,
            "replays_received": _tracked_sum(s, "suspects_seen"),
            "replays_applied": _applied_bad(s),
            "bad_crc": _rx_sum(s, "bad_crc"), "counter_stale": _rx_sum(s, "counter_stale"),
            "counter_repeat": _rx_sum(s, "counter_repeat"),
            "drive_reboots_seen": sum(c.stats.drive_reboots for c in s.ctrls),
            "controller_reboots_seen": sum(p.stats.controller_reboots for p in s.plants),
            "controller_end": s.ctrl.stats.end_reason,
        }


def _zero_volts_outside_running(s: Session) -> tuple[bool, int]:
    """Every drive period that began and ended outside RUNNING held 0 V (all drive
    instances; a row's state is the one at the end of its period, its voltage the one
    held through it, so the period in which a fault happens may show the voltage before)."""
    rows = s.plant_rows()
    off = rows["state"] != float(DriveState.RUNNING)
    out = off & np.concatenate(([True], off[:-1]))
    n = int(np.count_nonzero(out))
    ok = bool(np.all(rows["u_r_held_mv"][out] == 0) and np.all(rows["u_l_held_mv"][out] == 0))
    return ok, n


def case_drive_reboot(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="drive_reboot", mode="realtime",
        fault="the drive reboots mid-run (silent 20 ms plus its kill and boot, figure silent_ms; then a new boot: new "
        "session, sample count and encoder counts from 0)",
        detection="a DriveSession hello with a greater session", reaction="controller drops the old drive session "
        "(every frame of it fails the CRC from now), answers the hello, re-bases the counts on the new pair's first "
        "feedback (no plausibility check against the old boot); the new drive outputs 0 V in READY",
        recovery="explicit ENABLE after the handshake (the new drive sends and accepts nothing before it: every "
        "frame's CRC binds it to both sessions)", bound="reboot detected; 0 implausible (no false trip); "
        "drive RUNNING only after ENABLE, enabled by the first one; 0 V outside RUNNING",
    )
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        t_kill = s.kill_plant()
        time.sleep(0.02)
        t_up = time.perf_counter()
        s.start_plant(keep_physics=True)
        s.finish()
        c = s.ctrl.stats
        zero_ok, n_out = _zero_volts_outside_running(s)
        r.injected = 1
        r.detected = c.drive_reboots
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        # the controller's view: last frame of the old boot to the first of the new one
        rx = [tt for tt, dr, i, _ in s.ctrl_bus.trace if dr == RX and i in (ID_FB, ID_STATUS)]
        last_old = max((tt for tt in rx if tt <= t_kill), default=math.nan)
        first_new = min((tt for tt in rx if tt >= t_up), default=math.nan)
        # DriveControl frames the new drive refused (before the handshake, every frame of the
        # controller is refused: nothing it could check; requests must come after it)
        refused = sum(k for (i, st), k in s.plant_rx[-1].status_by_id.items()
                      if i == ID_CONTROL and st in (RxStatus.WRONG_SESSION, RxStatus.BAD_CRC))
        r.figures = _node_figures(s) | {"drive_reboots_seen": c.drive_reboots, "samples_outside_running": n_out,
                                        "new_session": s.plant.session, "old_session": s.plants[0].session,
                                        "silent_ms": (first_new - last_old) * 1000.0,
                                        "new_drive_requests_refused": refused} | _odometry_figures(s)
        r.checks = {
            "reboot_detected": c.drive_reboots == 1,
            "no_false_plausibility_trip": c.implausible_feedback == 0 and r.figures["implausible_genuine"] == 0,
            "runs_only_after_enable": _reenabled_explicitly(s, t_up),
            # one re-enable for the reboot, plus one per drive FAULT the controller cleared
            # (a host stall past the watchdog on a loaded machine is such a fault, and its
            # recovery is no second try at the reboot's ENABLE; a refused one is)
            "enabled_by_the_first_enable": c.reenables == 1 + c.drive_faults and refused == 0,
            "zero_volts_outside_running": zero_ok,
            "new_drive_applied_commands": s.plant.stats.commands_applied > 0,
            "completed": c.end_reason == "completed",
        }
    return r


def case_controller_reboot(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="controller_reboot", mode="realtime",
        fault="the controller reboots mid-run and is back within 10 ms (before the drive's watchdog could trip)",
        detection="a ControllerSession hello with a greater session while RUNNING",
        reaction="drive: FAULT with CONTROLLER_REBOOT, 0 V at once", recovery="the new controller: CLEAR_FAULT, then ENABLE",
        bound="FAULT before the new controller's first command is applied; 0 V outside RUNNING; "
              "RUNNING again only after CLEAR_FAULT then ENABLE",
    )
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        applied_before = s.plant.stats.commands_applied
        t_kill = s.kill_controller()
        time.sleep(0.01)
        t_up = time.perf_counter()
        s.start_controller()
        s.finish()
        p = s.plant.stats
        faults = [(tt, fl) for tt, fl in p.fault_log if tt >= t_kill]
        flags = faults[0][1] if faults else 0
        ctl = [req for tt, req in s.plant_rx[-1].controls if tt >= t_up]
        zero_ok, n_out = _zero_volts_outside_running(s)
        enables = [tt for tt, req in s.plant_rx[-1].controls if tt >= t_up and req == DriveRequest.ENABLE]
        r.injected = 1
        r.detected = p.controller_reboots
        r.applied_bad = _applied_bad(s)
        r.figures = _node_figures(s) | {"fault_flags_after_reboot": flags, "controller_reboots_seen": p.controller_reboots,
                                        "samples_outside_running": n_out}
        # commands applied between the kill and the new controller's ENABLE: only the old
        # controller's, up to the kill (its last frames in flight)
        r.checks = {
            "reboot_detected_while_running": bool(flags & (FaultFlag.CONTROLLER_REBOOT | FaultFlag.WATCHDOG))
            and p.controller_reboots == 1,
            "faulted_before_new_commands": bool(faults) and (not enables or faults[0][0] < enables[0]),
            "cleared_then_enabled": DriveRequest.CLEAR_FAULT in ctl and DriveRequest.ENABLE in ctl
            and ctl.index(DriveRequest.CLEAR_FAULT) < ctl.index(DriveRequest.ENABLE),
            # from the fault on (the drive may still report RUNNING between the restart and
            # the new controller's first heartbeat)
            "runs_only_after_enable": bool(faults) and _reenabled_explicitly(s, faults[0][0]),
            "zero_volts_outside_running": zero_ok,
            "old_commands_applied_before_kill": applied_before > 0,
            "new_controller_completed": s.ctrl.stats.end_reason == "completed",
        }
    return r


def case_bus_off(ctx: _Ctx) -> FaultResult:
    r = FaultResult(
        name="bus_off", mode="realtime",
        fault="the drive's CAN controller goes bus-off for 200 ms (SocketCAN: error frame CAN_ERR_BUSOFF, "
              "sends fail with ENETDOWN, nothing received; then CAN_ERR_RESTARTED)",
        detection="drive: the bus-off error frame (or ENETDOWN on send); controller: feedback timeout",
        reaction="drive: FAULT with BUS_OFF, 0 V at once; controller: HOLD, SAFE_STOP",
        recovery="bus restarted: the controller sees FAULT, sends CLEAR_FAULT then ENABLE",
        bound="drive FAULT within 2 ms of bus-off; 0 V outside RUNNING; error frames counted; RUNNING again only after ENABLE",
    )
    n = ctx.cfg.realtime_steps
    f = DirectionFaults(only_ids=frozenset({ID_FB}), bus_off_at_frame=n // 3, bus_off_s=0.2)
    with _session(ctx, "realtime", n, plant=NodeFaults(tx=f)) as s:
        _run_plain(s)
        c = s.plant_bus.tx_counts
        p = s.plant.stats
        t0 = c.bus_off_start_s or math.nan
        faults = [(tt, fl) for tt, fl in p.fault_log if tt >= t0 - 0.001]
        reaction_ms = (faults[0][0] - t0) * 1000.0 if faults else math.nan
        rxc = s.plant.rx_counters()
        zero_ok, n_out = _zero_volts_outside_running(s)
        r.reaction_time_ms = reaction_ms
        r.injected = 1
        r.detected = p.bus_off_events
        r.applied_bad = _applied_bad(s)
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {
            "bus_off_ms": ((c.bus_off_end_s or math.nan) - t0) * 1000.0, "drive_error_frames": rxc.error_frames,
            "drive_bus_off_frames": rxc.bus_off, "drive_restarted_frames": rxc.bus_restarted,
            "drive_send_errors_while_off": c.bus_off_send_errors, "frames_lost_while_off": c.bus_off_dropped,
            "fault_flags": faults[0][1] if faults else None, "samples_outside_running": n_out,
        }
        r.checks = {
            "bus_off_fault_at_once": bool(faults) and bool(faults[0][1] & FaultFlag.BUS_OFF) and reaction_ms <= 2.0,
            "error_frames_counted": (rxc.error_frames, rxc.bus_off, rxc.bus_restarted) == (2, 1, 1),
            "controller_safe_stopped": s.ctrl.stats.safe_stops >= 1,
            "zero_volts_outside_running": zero_ok,
            "runs_only_after_enable": _reenabled_explicitly(s, c.bus_off_end_s or math.inf),
            "completed": s.ctrl.stats.end_reason == "completed",
        }
    return r


def _wait_for(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    t_end = time.perf_counter() + timeout_s
    while not cond():
        if time.perf_counter() >= t_end:
            return False
        time.sleep(0.001)
    return True


def case_drive_overcurrent(ctx: _Ctx) -> FaultResult:
    hold_s = 0.2
    r = FaultResult(
        name="drive_overcurrent", mode="realtime",
        fault=f"the board's overcurrent comparator trips mid-run and its cause holds for {hold_s * 1000:.0f} ms "
              "(a hardware fault: the board reports it, ddmr_drive_board_faults)",
        detection="the board's fault monitor (its cause present)",
        reaction="drive: FAULT with OVERCURRENT, 0 V at once; controller: counts it and sends no clear of its own",
        recovery="the operator: a bare CLEAR_FAULT while the cause holds and once it is gone, an OPERATOR_CLEAR while "
                 "it holds (each refused, the reason in DriveStatus.clear_refusal), then an OPERATOR_CLEAR once it is "
                 "gone: READY, and the controller's ENABLE",
        bound="FAULT within 2 ms of the cause; 0 V from the fault until the re-enable; no clear but the operator's; "
              "3 refusals, CAUSE_PRESENT (twice) then OPERATOR_CLEAR_REQUIRED; RUNNING again only after "
              "the OPERATOR_CLEAR and an ENABLE",
    )
    n = ctx.cfg.realtime_steps
    with _session(ctx, "realtime", n) as s:
        s.start_plant()
        s.start_controller()
        s.wait_steps(n // 3)
        p, c = s.plant, s.ctrl
        t_cause = time.perf_counter()
        p.set_fault_causes(int(FaultFlag.OVERCURRENT))
        faulted = _wait_for(lambda: p.state == DriveState.FAULT)
        applied_before = p.stats.commands_applied  # from the fault on (the node applies the cause at its next turn)
        t_refused: list[float] = []
        for req in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR):  # while the cause holds
            time.sleep(0.04)
            t_refused.append(time.perf_counter())
            c.operator_request(req)
        time.sleep(max(0.0, t_cause + hold_s - time.perf_counter()))
        p.set_fault_causes(0)
        t_gone = time.perf_counter()
        time.sleep(0.04)
        c.operator_request(DriveRequest.CLEAR_FAULT)  # the cause is gone, but not latched hardware faults
        _wait_for(lambda: p.stats.clear_refusals >= 3, 1.0)
        time.sleep(0.04)
        applied_in_fault = p.stats.commands_applied - applied_before
        t_clear = time.perf_counter()
        c.operator_request(DriveRequest.OPERATOR_CLEAR)
        s.finish()
        st = p.stats
        faults = [(tt, fl) for tt, fl in st.fault_log if tt >= t_cause - 0.001]
        reaction_ms = (faults[0][0] - t_cause) * 1000.0 if faults else math.nan
        statuses = [(tt, decode_drive_status(d)) for tt, d in _tx_trace(s.plant_bus.trace, ID_STATUS) if tt >= t_cause]
        refusals: list[tuple[int, int]] = []
        for _tt, ds in statuses:
            if ds.clear_refusal and (not refusals or refusals[-1][1] != ds.clear_refusal):
                refusals.append((ds.state, ds.clear_refusal))
        # the reasons in the order the drive reported them (the two CAUSE_PRESENT refusals in a
        # row are one change on the wire; the drive's clear_refusals counts each)
        order = [ClearRefusal(x).name for _s, x in refusals]
        ctl = [(tt, req) for tt, req in s.plant_rx[-1].controls if tt >= t_cause]
        clears = [req for tt, req in ctl if req in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR)
                  and tt < t_clear]
        zero_ok, n_out = _zero_volts_outside_running(s)
        r.reaction_time_ms = reaction_ms
        r.injected = 1
        r.detected = st.hardware_faults
        r.applied_bad = _applied_bad(s)
        r.figures = _node_figures(s) | {
            "fault_flags": faults[0][1] if faults else None, "cause_held_ms": (t_gone - t_cause) * 1000.0,
            "clear_refusals": st.clear_refusals, "refusal_order": order, "controller_hardware_faults":
            c.stats.hardware_faults, "controller_auto_clears": c.stats.auto_clears,
            "operator_requests": c.stats.operator_requests, "commands_applied_in_fault": applied_in_fault,
            "samples_outside_running": n_out, "fault_to_operator_clear_ms": (t_clear - t_cause) * 1000.0,
        }
        r.checks = {
            "fault_at_once": faulted and bool(faults) and faults[0][1] == FaultFlag.OVERCURRENT and reaction_ms <= 2.0
            + REACTION_SLACK_S * 1000.0,
            "controller_sent_no_clear": clears == [DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR,
                                                   DriveRequest.CLEAR_FAULT]
            and c.stats.hardware_faults == 1,
            "refused_with_reasons": st.clear_refusals == 3 and order == ["CAUSE_PRESENT", "OPERATOR_CLEAR_REQUIRED"]
            and all(state == DriveState.FAULT for state, _x in refusals),
            "nothing_applied_in_fault": applied_in_fault == 0,
            "zero_volts_outside_running": zero_ok,
            "runs_only_after_operator_clear": _reenabled_explicitly(s, t_clear)
            and not any(ds.state == DriveState.RUNNING for tt, ds in statuses if tt < t_clear),
            "completed": c.stats.end_reason == "completed",
        }
    return r


# --- process faults: each node its own OS process, killed with SIGKILL -------------------


class _ProcSession:
    """Both nodes as separate processes (hil.faults.procnode) on a bus that crosses
    processes: socketcan (vcan0) where the matrix runs on socketcan, else the session's own
    Unix-socket hub (hil.unixbus: on the host only, never a network). A monitor on the same
    wire records every frame."""

    def __init__(self, ctx: _Ctx, n_steps: int) -> None:
        import tempfile
        import threading

        from hil.faults.procnode import open_cross_process_bus
        from hil.unixbus import HubThread, default_path

        self.ctx = ctx
        self.n_steps = n_steps
        self.tmp = Path(tempfile.mkdtemp(prefix="ddmr-proc-"))
        self.hub: HubThread | None = None
        if ctx.kind == "socketcan":
            self.bus_spec: dict[str, Any] = {"interface": "socketcan", "channel": ctx.cfg.channel}
        else:  # this process outlives the killed nodes, so it keeps the hub
            self.hub = HubThread(default_path(self.tmp))
            self.bus_spec = {"interface": "unix_hub", "channel": self.hub.path}
        self.monitor = open_cross_process_bus(self.bus_spec)
        # (monitor's perf_counter at recv, arbitration ID, data, the kernel's receive
        # timestamp): reaction times use the kernel's, which a starved monitor thread
        # (Python under emulation) cannot delay
        self.trace: list[tuple[float, int, bytes, float]] = []
        self.procs: list[tuple[str, int, Any]] = []  # (role, session, Popen)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._record, daemon=True)
        self._thread.start()

    def _record(self) -> None:
        while not self._stop.is_set():
            m = self.monitor.recv(timeout=0.05)
            if m is not None and not m.is_error_frame:
                self.trace.append((time.perf_counter(), m.arbitration_id, bytes(m.data), m.timestamp))

    def start(self, role: str, session: int) -> Any:
        import json as _json
        import os
        import subprocess
        import sys

        t = NodeTimeouts.for_mode("realtime", inner_hz=self.ctx.scenario.rates.inner_hz)
        k = len(self.procs)
        cfg = {
            "scenario": self.ctx.scenario_source, "on_reference": True, "mode": "realtime", "n_steps": self.n_steps,
            "watchdog_timeout_s": t.watchdog_timeout_s, "controller_lost_timeout_s": t.controller_lost_timeout_s,
            "feedback_timeout_s": t.feedback_timeout_s, "safe_stop_after_s": t.safe_stop_after_s,
            "session": session, "bus": self.bus_spec, "stats_path": str(self.tmp / f"{role}-{k}.json"),
            "startup_timeout_s": PROC_WAIT_S, "drive": self.ctx.cfg.drive,
        }
        cfg_path = self.tmp / f"{role}-{k}.cfg.json"
        cfg_path.write_text(_json.dumps(cfg), encoding="utf-8")
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        proc = subprocess.Popen([sys.executable, "-m", "hil.faults.procnode", role, str(cfg_path)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.procs.append((role, session, proc))
        return proc

    def stats(self, index: int) -> dict[str, Any]:
        import json as _json

        role = self.procs[index][0]
        p = self.tmp / f"{role}-{index}.json"
        return _json.loads(p.read_text(encoding="utf-8")) if p.exists() else {}

    def verified(self, ident: int, after_s: float = -math.inf) -> list[tuple[float, int, int, Any]]:
        """(time, drive session, controller session, message) of every frame of `ident` from
        `after_s` on that a bus monitor following both sessions from the start accepts: the
        CRC binds each to the sessions it names."""
        rx = E2EReceiver.for_monitor(node_id=NODE_ID)
        out = []
        for t, i, d, _ts in list(self.trace):
            res = rx.classify(i, d)
            if res.message is not None and i == ident and t >= after_s:
                out.append((t, rx.sessions["Drive"], rx.sessions["Controller"], res.message))
        return out

    def frames(self, ident: int, after_s: float = -math.inf) -> list[tuple[float, bytes]]:
        return [(t, d) for t, i, d, _ts in list(self.trace) if i == ident and t >= after_s]

    def wire_frames(self, ident: int) -> list[tuple[float, float, bytes]]:
        """(monitor time, kernel receive timestamp, data) of every frame of `ident`."""
        return [(t, ts, d) for t, i, d, ts in list(self.trace) if i == ident]

    def wait_frames(self, ident: int, n: int, timeout_s: float) -> bool:
        t_end = time.perf_counter() + timeout_s
        while time.perf_counter() < t_end:
            if len(self.frames(ident)) >= n:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        import shutil
        import signal

        for _role, _session, proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except Exception:
                    proc.kill()
                    proc.wait()
            if proc.stderr is not None:
                proc.stderr.close()
        self._stop.set()
        self._thread.join(timeout=2)
        self.monitor.shutdown()
        if self.hub is not None:
            self.hub.close()
        shutil.rmtree(self.tmp, ignore_errors=True)


def _proc_common(r: FaultResult, ps: _ProcSession, ctl_index: int) -> None:
    import signal

    c = ps.stats(ctl_index)
    r.figures.update({
        "transport": ps.bus_spec["interface"], "controller_end": c.get("end_reason"),
        "controller_steps": c.get("steps"), "drive_reboots_seen": c.get("drive_reboots"),
        "implausible_feedback": c.get("implausible_feedback"), "safe_stops": c.get("safe_stops"),
        "frames_recorded": len(ps.trace),
        "exit_codes": [p.returncode for _r, _b, p in ps.procs],
        "killed_with": int(signal.SIGKILL),
    })
    if ps.hub is not None:  # frames the hub could not hand to a node that did not read
        r.figures["hub_dropped_full"] = ps.hub.stats.dropped_full


def case_drive_process_kill(ctx: _Ctx) -> FaultResult:
    import signal

    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    bound_s = t.safe_stop_after_s + t.feedback_timeout_s + REACTION_SLACK_S
    r = FaultResult(
        name="drive_process_kill", mode="realtime",
        fault="the drive emulator process is killed with SIGKILL mid-run; a new process (new boot) starts at once",
        detection="feedback timeout; a DriveSession hello with a greater session",
        reaction="HOLD, SAFE_STOP (0 V); the new drive is READY (0 V)",
        recovery="the session handshake, then ENABLE (its CRC binds it to the new drive session); counts re-based", bound=f"0 V commanded within "
        f"{bound_s * 1000:.0f} ms of the last feedback; reboot detected, 0 implausible; RUNNING only after ENABLE",
    )
    n = ctx.proc_steps or ctx.cfg.realtime_steps
    ps = _ProcSession(ctx, n)
    try:
        b1 = new_session()
        ps.start("plant", b1)
        if not ps.wait_frames(ID_DRIVE_SESSION, 1, PROC_WAIT_S):
            raise RuntimeError("drive process never sent a DriveSession")
        ctl = ps.start("controller", new_session())
        ok = ps.wait_frames(ID_CMD, n // 3, PROC_WAIT_S)
        t_kill = time.perf_counter()
        ps.procs[0][2].send_signal(signal.SIGKILL)
        ps.procs[0][2].wait()
        b2 = new_session(b1 + 0xFFFF)
        t_up = time.perf_counter()
        ps.start("plant", b2)
        ctl.wait(timeout=PROC_WAIT_S)
        time.sleep(0.05)
        fb = [ts for tt, ts, _ in ps.wire_frames(ID_FB) if tt <= t_kill]
        last_fb = fb[-1] if fb else math.nan
        cmds = [(ts, decode_wheel_voltage_cmd(d)) for _tt, ts, d in ps.wire_frames(ID_CMD) if ts >= last_fb]
        zero = next((ts for ts, m in cmds if m.u_r_mv == 0 and m.u_l_mv == 0), math.nan)
        r.reaction_time_ms = (zero - last_fb) * 1000.0  # on the kernel's receive timestamps
        enables = [tt for tt, sd, _sc, m in ps.verified(ID_CONTROL, t_kill)
                   if m.request == DriveRequest.ENABLE and sd == b2]
        running = [tt for tt, sd, _sc, m in ps.verified(ID_STATUS, t_kill) if sd == b2 and m.state == DriveState.RUNNING]
        _proc_common(r, ps, 1)
        c = ps.stats(1)
        r.injected = 1
        r.detected = int(c.get("drive_reboots") or 0)
        r.figures.update({"restart_to_enable_ms": (enables[0] - t_up) * 1000.0 if enables else None,
                          "safe_stop_after_last_feedback_ms": r.reaction_time_ms})
        r.checks = {
            "ran_before_kill": ok,
            "killed_by_sigkill": ps.procs[0][2].returncode == -signal.SIGKILL,
            "safe_stop_in_time": r.reaction_time_ms <= bound_s * 1000.0,
            "reboot_detected": c.get("drive_reboots") == 1,
            "no_false_plausibility_trip": c.get("implausible_feedback") == 0,
            "runs_only_after_enable_for_new_boot": bool(enables) and bool(running) and enables[0] <= running[0],
            "completed": c.get("end_reason") == "completed" and ctl.returncode == 0,
        }
    finally:
        ps.close()
    return r


def case_controller_process_kill(ctx: _Ctx) -> FaultResult:
    import signal

    wd_ms = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz).watchdog_timeout_s * 1000.0
    # the drive checks its watchdog once per period and cmd_age is whole ms: + 1 period + 1
    # (52 ms at 1 kHz, as the thread-level cases)
    limit_ms = wd_ms + 1000.0 / ctx.scenario.rates.inner_hz + 1.0
    r = FaultResult(
        name="controller_process_kill", mode="realtime",
        fault="the controller process is killed with SIGKILL mid-run (no DISABLE); a new process starts at once",
        detection="drive watchdog (50 ms), or the new controller's session hello if it is back sooner",
        reaction="0 V (brake), FAULT", recovery="the new controller: CLEAR_FAULT, then ENABLE",
        bound=f"FAULT with cmd_age <= {limit_ms:.0f} ms (drive clock); CLEAR_FAULT before ENABLE; RUNNING again only after ENABLE",
    )
    n = ctx.proc_steps or ctx.cfg.realtime_steps
    ps = _ProcSession(ctx, n)
    try:
        ps.start("plant", new_session())
        if not ps.wait_frames(ID_DRIVE_SESSION, 1, PROC_WAIT_S):
            raise RuntimeError("drive process never sent a DriveSession")
        c1 = new_session()
        ctl1 = ps.start("controller", c1)
        ok = ps.wait_frames(ID_CMD, n // 3, PROC_WAIT_S)
        t_kill = time.perf_counter()
        ctl1.send_signal(signal.SIGKILL)
        ctl1.wait()
        c2 = new_session(c1 + 0xFFFF)
        ctl2 = ps.start("controller", c2)
        ctl2.wait(timeout=PROC_WAIT_S)
        time.sleep(0.05)
        faults = [(tt, decode_drive_status(d)) for tt, d in ps.frames(ID_STATUS, t_kill)
                  if decode_drive_status(d).state == DriveState.FAULT]
        ctl = [(tt, sc, m) for tt, _sd, sc, m in ps.verified(ID_CONTROL, t_kill)]
        reqs = [m.request for _tt, sc, m in ctl if sc == c2]
        enables = [tt for tt, sc, m in ctl if sc == c2 and m.request == DriveRequest.ENABLE]
        t_fault = faults[0][0] if faults else math.inf
        running = [tt for tt, d in ps.frames(ID_STATUS, t_fault) if decode_drive_status(d).state == DriveState.RUNNING]
        _proc_common(r, ps, 2)
        st = faults[0][1] if faults else None
        r.reaction_time_ms = float(st.cmd_age_ms) if st is not None else None
        r.injected = 1
        r.detected = int(bool(faults))
        r.figures.update({"fault_flags": st.fault_flags if st is not None else None,
                          "cmd_age_at_fault_ms": r.reaction_time_ms})
        watchdog = st is not None and bool(st.fault_flags & FaultFlag.WATCHDOG)
        r.checks = {
            "ran_before_kill": ok,
            "killed_by_sigkill": ctl1.returncode == -signal.SIGKILL,
            "drive_faulted": st is not None and bool(st.fault_flags & (FaultFlag.WATCHDOG | FaultFlag.CONTROLLER_REBOOT)),
            "zeroed_within_watchdog": st is not None and (not watchdog or st.cmd_age_ms <= limit_ms),
            "cleared_then_enabled": DriveRequest.CLEAR_FAULT in reqs and DriveRequest.ENABLE in reqs
            and reqs.index(DriveRequest.CLEAR_FAULT) < reqs.index(DriveRequest.ENABLE),
            "runs_only_after_enable": bool(enables) and bool(running) and enables[0] <= running[0],
            "new_controller_completed": ps.stats(2).get("end_reason") == "completed" and ctl2.returncode == 0,
        }
    finally:
        ps.close()
    return r


# --- host stalls ------------------------------------------------------------------------

HOST_STALLS_MS: tuple[int, ...] = (2, 10, 50)  # the issue's three stalls, into each node
# a controller stall past the drive watchdog by 25 periods: the trip the protocol makes
# certain (a 50 ms stall sits on the 50 ms watchdog itself, docs/FAULTS.md)
CONTROLLER_STALL_BEYOND_MS = 75


def _stall_schedule() -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    for ms in HOST_STALLS_MS:
        out += [("controller", ms), ("plant", ms)]
    return [*out, ("controller", CONTROLLER_STALL_BEYOND_MS)]


def _stall_snapshot(s: Session) -> dict[str, Any]:
    c = s.ctrl.stats
    plants = s.plants
    return {
        "t": time.perf_counter(), "steps": c.steps, "fb_timeouts": c.fb_timeouts, "holds": c.holds,
        "safe_stops": c.safe_stops, "drive_faults_seen": c.drive_faults, "reenables": c.reenables,
        "watchdog_trips": sum(p.stats.watchdog_trips for p in plants),
        "drive_deadline_misses": sum(p.stats.deadline_misses for p in plants),
        "plant_overruns": sum(p.stats.overruns for p in plants),
        "drive_clock_holds": sum(int(getattr(p.stats, "clock_holds", 0)) for p in plants),
    }


def _max_gap_ms(times: list[float], t0: float, t1: float, asleep: tuple[float, float] | None = None) -> float:
    """Longest interval between consecutive frames (times sorted) that ends in [t0, t1);
    `asleep`: less the part of it the receiving node itself slept through (it was not looking)."""
    def awake(a: float, b: float) -> float:
        if asleep is None:
            return b - a
        return b - a - max(0.0, min(b, asleep[1]) - max(a, asleep[0]))

    gaps = [awake(a, b) for a, b in itertools.pairwise(times) if t0 <= b < t1]
    return max(gaps, default=math.nan) * 1000.0


def _max_gap_ticks(times: list[float], ticks: list[float], t0: float, t1: float) -> int:
    """Longest interval between consecutive frames (times, sorted) ending in [t0, t1), counted
    in the drive's own periods: its EncoderFeedback sends (`ticks`, sorted) within it. Both
    drives send one per period; a period the host delayed by more than one is one period."""
    best = 0
    for a, b in itertools.pairwise(times):
        if t0 <= b < t1:
            best = max(best, bisect.bisect_left(ticks, b) - bisect.bisect_right(ticks, a))
    return best


def _stall_windows(s: Session, snaps: list[tuple[str, int, dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per stall: what each node counted from its start to the next stall's (or the run's end),
    the gaps the other node saw, the FAULT statuses, and the controller's first 0 V command."""
    end = _stall_snapshot(s) | {"t": math.inf}
    rx_fb = [tt for tt, _ in _tx_trace(s.ctrl_bus.trace, ID_FB, RX)]
    rx_cmd = [tt for tt, _ in _tx_trace(s.plant_bus.trace, ID_CMD, RX)]
    tx_fb = [tt for tt, _ in _tx_trace(s.plant_bus.trace, ID_FB)]
    tx_cmd = [tt for tt, _ in _tx_trace(s.ctrl_bus.trace, ID_CMD)]
    cmds = [(tt, decode_wheel_voltage_cmd(d)) for tt, d in _tx_trace(s.ctrl_bus.trace, ID_CMD)]
    faults = _fault_status(s)
    stalls = sorted((r for b in s.stallers.values() for r in b.stalls), key=lambda r: r.start_s)
    out = []
    for i, (role, ms, a) in enumerate(snaps):
        b = snaps[i + 1][2] if i + 1 < len(snaps) else end
        t0, t1 = a["t"], b["t"]
        w: dict[str, Any] = {"node": role, "stall_ms": ms}
        rec = next((r for r in stalls if abs(r.start_s - t0) < 0.005), None)
        w["actual_ms"] = rec.actual_s * 1000.0 if rec is not None else math.nan
        for k in ("steps", "fb_timeouts", "holds", "safe_stops", "drive_faults_seen", "reenables", "watchdog_trips",
                  "drive_deadline_misses", "plant_overruns", "drive_clock_holds"):
            w[k] = b[k] - a[k]
        w["controller_max_feedback_gap_ms"] = _max_gap_ms(rx_fb, t0, t1)
        # the gap the controller watched awake (its own stall taken out: it was not waiting)
        own = (rec.start_s, rec.end_s) if rec is not None and role == "controller" else None
        w["controller_max_feedback_gap_awake_ms"] = _max_gap_ms(rx_fb, t0, t1, own)
        w["drive_max_command_gap_ms"] = _max_gap_ms(rx_cmd, t0, t1)
        w["drive_max_command_gap_periods"] = _max_gap_ticks(rx_cmd, tx_fb, t0, t1)
        # the stalled node's own periodic frames: none went out while it slept
        w["own_max_send_gap_ms"] = _max_gap_ms(tx_fb if role == "plant" else tx_cmd, t0, t1)
        fw = [(tt, st) for tt, st in faults if t0 <= tt < t1]
        w["faults"] = len(fw)
        w["fault_flags"] = fw[0][1].fault_flags if fw else 0
        w["cmd_age_at_fault_ms"] = float(fw[0][1].cmd_age_ms) if fw else math.nan
        w["first_fault_s"] = fw[0][0] if fw else math.nan
        last_fb = max((tt for tt in rx_fb if tt <= t0 + 0.0005), default=t0)
        zero = next((tt for tt, m in cmds if tt > last_fb and tt < t1 and m.u_r_mv == 0 and m.u_l_mv == 0), math.nan)
        w["zero_volts_after_last_feedback_ms"] = (zero - last_fb) * 1000.0
        out.append(w)
    return out


def _stall_bound_ok(s: Session, w: dict[str, Any], t: NodeTimeouts) -> dict[str, bool]:
    """The bounds docs/FAULTS.md states for one stall, judged on the stall each node actually
    saw: the injected one plus whatever the host added (the gaps of the window). An undisturbed
    host gives the bands of the table; a loaded one may lengthen a gap, and then the protocol's
    rule for the longer gap is what must have happened, never anything else."""
    fb_ms, stop_ms = t.feedback_timeout_s * 1000.0, t.safe_stop_after_s * 1000.0
    wd_ms, wd_periods = t.watchdog_timeout_s * 1000.0, round(t.watchdog_timeout_s * s.cfg.scenario.rates.inner_hz)
    ms, faulted = w["stall_ms"], w["faults"] > 0
    cmd_gap, cmd_periods = w["drive_max_command_gap_ms"], w["drive_max_command_gap_periods"]
    out: dict[str, bool] = {}
    # the stall sat in the node's loop: no frame of its period went out while it slept (a
    # sleep never returns early; what the peer then saw can be shorter by its own lateness
    # in taking the frame before the stall, so it is not checked against the stall)
    out["stalled_in_its_loop"] = w["own_max_send_gap_ms"] >= ms
    # a FAULT only as the watchdog's, only after 50 ms without a command on the drive's clock
    # (which never runs ahead of the wall clock), never early by its own cmd_age (how late is the
    # drive's check period on its clock, a figure: commands_stop_300ms bounds it), and left
    # only through CLEAR_FAULT + ENABLE
    out["fault_only_by_watchdog"] = not faulted or (
        bool(w["fault_flags"] & FaultFlag.WATCHDOG) and cmd_gap >= wd_ms and w["cmd_age_at_fault_ms"] >= wd_ms
        and _reenabled_explicitly(s, w["first_fault_s"]))
    # a SAFE_STOP only after the controller, awake, went 25 ms without feedback
    out["safe_stop_only_after_25ms"] = w["safe_stops"] == 0 or w["controller_max_feedback_gap_awake_ms"] >= stop_ms
    if w["node"] == "plant":
        # the drive's clock stands still with it: its watchdog cannot trip, it stays RUNNING,
        # the controller needs no re-enable
        out["drive_clock_stood_still"] = not faulted and w["watchdog_trips"] == 0 and w["reenables"] == 0
        if ms > fb_ms:
            out["held"] = w["holds"] >= 1
        if ms >= stop_ms:
            # 0 V once the feedback has been missing for the safe-stop delay, never before; how
            # much later is the controller's check period under this host's load (a figure:
            # `zero_volts_after_last_feedback_ms`, 33 ms on an undisturbed host)
            out["safe_stop_not_early"] = w["safe_stops"] >= 1 and w["zero_volts_after_last_feedback_ms"] >= stop_ms
    else:
        # past the watchdog on the drive's own clock (+ the tick it is checked on): it tripped
        if cmd_periods >= wd_periods + 2:
            out["watchdog_tripped"] = faulted
    return out


def case_host_stall(ctx: _Ctx) -> FaultResult:
    t = NodeTimeouts.for_mode("realtime", inner_hz=ctx.scenario.rates.inner_hz)
    r = FaultResult(
        name="host_stall", mode="realtime",
        fault="the host stalls one node's loop (a blocking sleep after its period's frame): 2, 10 and 50 ms of "
              f"the controller and of the drive, then {CONTROLLER_STALL_BEYOND_MS} ms of the controller; the same "
              "stalls in lockstep",
        detection="drive: deadline misses, its watchdog (50 ms of drive time); controller: feedback timeout (3 ms)",
        reaction="drive stalled: its clock stands still with it (no watchdog trip); controller HOLDs, SAFE_STOP "
                 "after 25 ms. Controller stalled: the drive holds the last command (ZOH), FAULT + 0 V past 50 ms",
        recovery="drive stalled: the first fresh feedback (no re-enable: the drive stayed RUNNING); controller "
                 "stalled past the watchdog: CLEAR_FAULT then ENABLE",
        bound="2 ms (either node) and 10 ms (controller): no FAULT, no SAFE_STOP; 10 ms drive: HOLD, no SAFE_STOP; "
              "50 ms drive: SAFE_STOP (0 V not before 25 ms after the last feedback; how much later: a figure), no "
              "FAULT, no re-enable; 50 ms controller "
              f"(= the watchdog): no FAULT, or a WATCHDOG FAULT as below; {CONTROLLER_STALL_BEYOND_MS} ms controller: "
              "WATCHDOG FAULT (cmd_age >= 50 ms: never early), RUNNING again only after ENABLE; judged on the gaps "
              "each node saw (a loaded host lengthens them: then the rule for the longer gap); lockstep: run "
              "identical to the in-process reference",
    )
    n = ctx.cfg.realtime_steps
    sched = _stall_schedule()
    spacing = n // (len(sched) + 1)
    at = {role: [(k + 1) * spacing for k, (rl, _) in enumerate(sched) if rl == role] for role in ("controller", "plant")}
    ms_of = {role: [ms for rl, ms in sched if rl == role] for role in ("controller", "plant")}
    plans = {role: StallPlan(ident=ID_CMD if role == "controller" else ID_FB, at_frames=tuple(at[role]),
                             stall_s=tuple(m / 1000.0 for m in ms_of[role])) for role in at}
    snaps: list[tuple[str, int, dict[str, Any]]] = []
    with _session(ctx, "realtime", n, plant_stall=plans["plant"], controller_stall=plans["controller"]) as s:
        s.on_stall = lambda role, _frame, stall_s: snaps.append((role, round(stall_s * 1000.0), _stall_snapshot(s)))
        _run_plain(s)
        wins = _stall_windows(s, snaps)
        r.injected = sum(len(b.stalls) for b in s.stallers.values())
        # noticed by the other node: a feedback timeout, a drive deadline miss or watchdog trip
        r.detected = sum(1 for w in wins if w["fb_timeouts"] or w["drive_deadline_misses"] or w["watchdog_trips"])
        r.applied_bad = _applied_bad(s)
        d50 = next((w for w in wins if w["node"] == "plant" and w["stall_ms"] == 50), None)
        r.reaction_time_ms = d50["zero_volts_after_last_feedback_ms"] if d50 else None
        _finish_tracking(r, ctx, s)
        r.figures = _node_figures(s) | {"stalls": wins}
        r.checks = {"all_stalls_injected": r.injected == len(sched) and len(wins) == len(sched),
                    "completed": s.ctrl.stats.end_reason == "completed", "none_applied_bad": r.applied_bad == 0}
        for w in wins:
            who = "drive" if w["node"] == "plant" else "controller"
            w["checks"] = _stall_bound_ok(s, w, t)
            # whether the drive's own clock counted enough of the gap to make a trip certain (a
            # loaded host slows the emulated drive's clock: then the trip band is not exercised)
            w["watchdog_trip_required"] = "watchdog_tripped" in w["checks"]
            r.checks[f"{who}_{w['stall_ms']}ms_bound"] = all(w["checks"].values())
        c50 = next((w for w in wins if w["node"] == "controller" and w["stall_ms"] == 50), None)
        r.figures["controller_50ms_tripped_watchdog"] = bool(c50 and c50["faults"])
        r.figures["watchdog_trips_required"] = sum(w["watchdog_trip_required"] for w in wins)
    # lockstep: no wall clock in the loop below its generous timeouts: the same stalls change nothing
    nl = 1000
    lplans = {role: StallPlan(ident=p.ident, at_frames=tuple((k + 1) * (nl // 8) for k in range(len(p.at_frames))),
                              stall_s=p.stall_s) for role, p in plans.items()}
    with _session(ctx, "lockstep", nl, plant_stall=lplans["plant"], controller_stall=lplans["controller"]) as s:
        _run_plain(s)
        same, first = _matches_inprocess(s, ctx.scenario, nl)
        r.figures["lockstep_stalls"] = sum(len(b.stalls) for b in s.stallers.values())
        r.figures["lockstep_first_mismatch_step"] = first
        r.checks["lockstep_identical_to_inprocess"] = same and r.figures["lockstep_stalls"] == len(sched)
    return r


CASES: dict[str, Callable[[_Ctx], FaultResult]] = {
    "loss_5pct": case_loss,
    "delay_jitter": case_delay,
    "duplicate_20pct": case_duplicate,
    "reorder_5pct": case_reorder,
    "bitflip_1_2bit": case_bitflip,
    "random_corruption": case_random_corruption,
    "feedback_outage_20ms": lambda c: case_burst_feedback(c, 20),
    "feedback_outage_100ms": case_burst_feedback,
    "feedback_outage_500ms": lambda c: case_burst_feedback(c, 500),
    "replay_old_frames": case_replay,
    "commands_stop_300ms": case_command_stop,
    "babble_foreign_ids": lambda c: case_babble(c, filters=True),
    "babble_no_filters": lambda c: case_babble(c, filters=False),
    "send_failures_enobufs": case_send_failures,
    "plant_restart": case_plant_restart,
    "controller_restart": case_controller_restart,
    "drive_reboot": case_drive_reboot,
    "controller_reboot": case_controller_reboot,
    "bus_off": case_bus_off,
    "drive_overcurrent": case_drive_overcurrent,
    "drive_process_kill": case_drive_process_kill,
    "controller_process_kill": case_controller_process_kill,
    "host_stall": case_host_stall,
}


def nominal_rms_m(ctx: _Ctx) -> tuple[float, dict[str, Any]]:
    """The fault-free realtime run every tracking bound compares with."""
    with _session(ctx, "realtime", ctx.cfg.realtime_steps) as s:
        _run_plain(s)
        rms = tracking_rms_m(s, ctx.scenario)
        return rms, _node_figures(s)


def run_matrix(cfg: MatrixConfig, *, progress: ProgressFn | None = None) -> dict[str, Any]:
    """Run the (selected) cases; returns the JSON-able report (`faults`, `all_passed`, ...)."""
    from common.errors import ConfigError

    if cfg.drive not in DRIVES:
        raise ConfigError("faults.drive", cfg.drive, f"one of {', '.join(DRIVES)}")
    names = list(cfg.only) if cfg.only else list(CASES)
    for nm in names:
        if nm not in CASES:
            raise ConfigError("faults.only", nm, f"one of {', '.join(CASES)}")
    kind, why = resolve_bus_kind(cfg.bus, cfg.channel)
    ctx = _Ctx(cfg=cfg, kind=kind, scenario=fault_scenario())
    t_all = time.perf_counter()
    total = len(names) + 1
    if progress is not None:
        progress(0.0)
    ctx.nominal_rms_m, nominal_figs = nominal_rms_m(ctx)
    inproc = run_inprocess(ctx.scenario, "fixed", cfg.realtime_steps)
    p = inproc.plant
    ref = build_reference(ctx.scenario, cfg.realtime_steps)
    e = np.hypot(p["x_m"] - ref.x_m[: p["x_m"].size], p["y_m"] - ref.y_m[: p["y_m"].size])
    ctx.inprocess_rms_m = float(np.sqrt(np.mean(e * e)))
    results: list[FaultResult] = []
    for i, nm in enumerate(names, start=1):
        if progress is not None:
            progress(i / total)
        t0 = time.perf_counter()
        res = CASES[nm](ctx)
        res.wall_s = time.perf_counter() - t0
        if "implausible_genuine" in res.figures:  # the plausibility checks never reject a genuine frame
            res.checks.setdefault("no_genuine_frame_rejected", res.figures["implausible_genuine"] == 0)
        res.passed = bool(res.checks) and all(res.checks.values())
        results.append(res)
    if progress is not None:
        progress(1.0)
    return {
        "all_passed": all(r.passed for r in results),
        "bus": kind, "bus_detail": f"{kind} ({why})", "quick": cfg.quick, "seed": cfg.seed, "drive": cfg.drive,
        "scenario": ctx.scenario.name, "realtime_steps": cfg.realtime_steps, "corrupt_steps": cfg.corrupt_steps,
        "nominal_realtime_rms_mm": ctx.nominal_rms_m * 1000.0,
        "nominal_inprocess_rms_mm": ctx.inprocess_rms_m * 1000.0,
        "nominal_clean": ctx.nominal_clean,
        "nominal_figures": nominal_figs,
        "wall_s": time.perf_counter() - t_all,
        "faults": [r.as_dict() for r in results],
    }


# --- report -----------------------------------------------------------------------------


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, spec) if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def report_markdown(report: dict[str, Any]) -> str:
    """The fault table (fault -> detection -> reaction -> recovery -> bound) with the
    measured figures of one `run_matrix` report."""
    lines = [
        f"# ddmr faults: {'all passed' if report['all_passed'] else 'SOME FAILED'}",
        "",
        f"drive {report.get('drive', 'python')}, bus {report['bus_detail']}, scenario {report['scenario']}, "
        f"seed {report['seed']}, "
        f"{'quick' if report['quick'] else 'full'} run ({report['realtime_steps']} realtime steps, "
        f"{report['corrupt_steps']} lockstep steps per corruption case), {report['wall_s']:.0f} s. "
        f"Nominal realtime tracking RMS {report['nominal_realtime_rms_mm']:.3f} mm "
        f"(in-process {report['nominal_inprocess_rms_mm']:.3f} mm)"
        + ("." if report["nominal_clean"] else ": the host disturbed the nominal run itself, so every "
           "tracking bound fails; rerun on a quieter machine."),
        "",
        "| fault | mode | detection | reaction | recovery | asserted bound | injected | detected | applied bad "
        "| reaction [ms] | tracking RMS [mm] (x nominal) | passed |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in report["faults"]:
        ratio = f" ({f['tracking_ratio']:.2f}x)" if f.get("tracking_ratio") is not None else ""
        lines.append(
            f"| **{f['name']}**: {f['fault']} | {f['mode']} | {f['detection']} | {f['reaction']} | {f['recovery']} "
            f"| {f['bound']} | {f['injected']} | {f['detected']} | {f['applied_bad']} | {_fmt(f['reaction_time_ms'], '.1f')} "
            f"| {_fmt(f['tracking_rms_mm'], '.3f')}{ratio} | {'yes' if f['passed'] else '**NO**'} |"
        )
    lines += ["", "## Checks per fault", ""]
    for f in report["faults"]:
        failed = [k for k, v in f["checks"].items() if not v]
        lines.append(f"- `{f['name']}`: " + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in f["checks"].items())
                     + (f" -> failed: {', '.join(failed)}" if failed else ""))
    return "\n".join(lines) + "\n"

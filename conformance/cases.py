"""The cases of the battery: what each sends, what it checks, the bound (docs/CONFORMANCE.md).

Every case runs against the drive as the previous one left it and first brings it where it
needs it (RUNNING under the harness's commands, mostly). A case returns an Outcome: passed
(True / False; None: not run, with the reason), one line of evidence and its figures.
Voltages are the drive's as the harness sees them: the probe (the voltage held per drive
period, where the harness owns the plant) and EncoderFeedback.cmd_counter_echo (the low 4
bits of the last command applied). Counters are DriveDiagnostics' (mod 256).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from conformance.harness import Harness
from conformance.peer import Sent
from conformance.plantlink import Sample
from protocol import codec
from protocol.codec import (
    NODE_ID_MAX,
    PROTOCOL_VERSION,
    ClearRefusal,
    CmdId,
    DriveControl,
    DriveDiagnostics,
    DriveRequest,
    DriveState,
    FaultFlag,
    WheelVoltageCmd,
    frame_id,
)
from protocol.crc16 import e2e_crc_v3
from protocol.e2e import CanState

LIVE = (2000, 1800)  # [mV] the harness's steady command while a case watches
MARKER = (-7000, -6500)  # [mV] what an injected frame commands: seen in the probe only if applied
BURST = (-3000, -2800)  # [mV] the counter-wrap burst before its last frames
FINAL = (1500, 1400)  # [mV] the burst's last frames
WATCH_S = 0.008  # commands paused this long after an injection: the echo shows what was applied
NOT_RUN_LINK = "needs --board-cmd or an in-process board (the plant link, a reboot or fault injection)"


@dataclass
class Outcome:
    passed: bool | None  # None: not run
    evidence: str
    figures: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Case:
    name: str
    what: str  # one line: what it sends and checks
    bound: str
    needs: frozenset[str]  # "plant", "reboot", "inject"
    run: Callable[[Harness], Outcome]


def _mod(a: int, b: int) -> int:
    return (b - a) & 0xFF


def _counts(d: DriveDiagnostics | None) -> dict[str, int]:
    if d is None:
        return {}
    return {"crc": d.rx_crc_errors, "counter": d.rx_counter_errors, "dlc": d.rx_dlc_errors,
            "session": d.rx_session_errors, "watchdog": d.watchdog_trips}


def _delta(a: DriveDiagnostics | None, b: DriveDiagnostics | None) -> dict[str, int]:
    ca, cb = _counts(a), _counts(b)
    return {k: _mod(ca[k], cb[k]) for k in ca} if ca and cb else {}


def _fmt(d: dict[str, int]) -> str:
    return " ".join(f"{k} +{v}" for k, v in d.items() if v) or "none"


def _flags(f: int) -> str:
    return "|".join(x.name or "?" for x in FaultFlag if f & x) or "0"


def _volts(samples: list[Sample]) -> set[tuple[int, int]]:
    return {(s.u_r_mv, s.u_l_mv) for s in samples}


def _nonzero_after(samples: list[Sample], grace: int) -> list[Sample]:
    """Samples with a voltage after the first `grace` (the period in which the change landed)."""
    return [s for s in samples[grace:] if s.u_r_mv or s.u_l_mv]


def _running(h: Harness) -> Outcome | None:
    if not h.ensure_running(LIVE):
        return Outcome(False, f"the drive did not reach RUNNING (state {h.state()!s})")
    return None


# --- injection with the echo and the probe watching -----------------------------------------


@dataclass
class Watch:
    applied_echo: list[int]  # echoes in the window that are not the last live command's
    off_live: list[Sample]  # probe samples in the window that are not LIVE
    samples: int
    before: DriveDiagnostics | None
    after: DriveDiagnostics | None
    state_ok: bool

    @property
    def delta(self) -> dict[str, int]:
        return _delta(self.before, self.after)

    def applied(self) -> bool:
        return bool(self.applied_echo or self.off_live)

    def says(self) -> str:
        parts = []
        if self.applied_echo:
            parts.append(f"echo {self.applied_echo[0]} of an injected frame")
        if self.off_live:
            s = self.off_live[0]
            parts.append(f"{s.u_r_mv}/{s.u_l_mv} mV applied")
        return ", ".join(parts) if parts else "none applied"


Frames = list[tuple[int, bytes, dict[str, Any]]]


INJECT_PER_PERIOD = 2  # injected frames per drive period (a 500 kbit/s bus carries about 4 a ms)


def send_paced(h: Harness, frames: Frames) -> None:
    """The frames, at most INJECT_PER_PERIOD per drive period: a bus spreads a batch over
    periods, which the drive's receive ring (8 frames; the protocol brings at most 4 a
    period) is sized for. A board the harness sees (its probe) is paced by the periods it
    ran, which a loaded host delays, others by the clock."""
    probe = h.board.probe if h.board.has_plant else None
    period = h.board.period_s
    for k, (aid, data, kw) in enumerate(frames):
        if k and k % INJECT_PER_PERIOD == 0:
            if probe is not None:
                c0, end = probe.count(), time.monotonic() + 0.1
                while probe.count() <= c0 and time.monotonic() < end:
                    h.ctl.pump(min(period, 0.001))
            else:
                h.run(period)
        h.ctl.send_raw(aid, data, **kw)


ECHO_WAIT_S = 0.5  # longest wait for the drive to echo the last live command before an injection


def inject(h: Harness, build: Callable[[int], Frames]) -> Watch:
    """With the drive RUNNING at LIVE: a last live command (n), the frames build(n) makes,
    WATCH_S without commands (the feedback echo must stay the live command's), then LIVE.
    The frames go out once a feedback echoes that last command (or after ECHO_WAIT_S): a
    drive some periods behind on a loaded host still echoes older live commands, whose
    counters an injected frame may share."""
    ctl = h.ctl
    before = h.fresh_diag(cmd=LIVE)
    last = ctl.command(*LIVE)
    frames = build(last.n)
    h.run(0.002)
    h.run(ECHO_WAIT_S, until=lambda: any(
        f.t_s >= last.t_s and f.msg.cmd_counter_echo == last.n & 0xF  # type: ignore[attr-defined]
        for f in ctl.log.feedback[-8:]))
    t0 = time.time()
    send_paced(h, frames)
    h.run(WATCH_S)
    t1 = time.time()
    h.run(0.03, cmd=LIVE)
    after = h.fresh_diag(cmd=LIVE)
    echoes = [s.msg.cmd_counter_echo for s in ctl.log.feedback if t0 < s.t_s <= t1]  # type: ignore[attr-defined]
    window = [s for s in h.board.probe.since(t0) if s.t_s <= t1 + 0.002]
    # a feedback sampled just before the last live command landed echoes the one before it
    innocent = {last.n & 0xF, (last.n - 1) & 0xF}
    return Watch(
        applied_echo=[e for e in echoes if e not in innocent],
        off_live=[s for s in window[1:] if (s.u_r_mv, s.u_l_mv) != LIVE],
        samples=len(window), before=before, after=after, state_ok=h.state() == DriveState.RUNNING,
    )


def _marker(h: Harness, n: int) -> bytes:
    return h.ctl.seal(WheelVoltageCmd(0, True, 0, *MARKER), n=n).data


def _judge(w: Watch, need: dict[str, int], what: str) -> Outcome:
    d = w.delta
    # a key "a+b": either reason counts (a replay beyond the counter range may fail the CRC instead)
    counted = bool(d) and all(sum(d.get(p, 0) for p in k.split("+")) >= v for k, v in need.items())
    ok = not w.applied() and w.state_ok and counted
    ev = f"{what}: {w.says()}; counted {_fmt(d) if d else 'no diagnostics'} (need {_fmt(need)})"
    if not w.state_ok:
        ev += "; the drive left RUNNING"
    return Outcome(ok, ev, {"applied": w.applied(), "counted": d, "probe_samples": w.samples})


# --- the cases ------------------------------------------------------------------------------


def case_handshake(h: Harness) -> Outcome:
    ctl, log = h.ctl, h.ctl.log
    booted = h.board.kind != "bus"
    h.run(0.25)  # the drive's boot: DriveSession hellos only
    hellos_at_boot = len(log.sessions)
    data_before = list(log.before_handshake)
    foreign = min(ctl.session + 1000, codec.SESSION_MAX)  # a peer one protocol version off
    t_v2 = time.time()
    ctl.send_session(version=PROTOCOL_VERSION - 1, session=foreign)
    h.run(0.2)
    id_dsession = frame_id(h.board.node_id, CmdId.DRIVE_SESSION)
    # a drive that took the other version's hello answers it folded with that session
    answered_v2 = any(
        len(m) == 8 and e2e_crc_v3(id_dsession, m, 0, int.from_bytes(m[4:8], "little"), foreign) == m[0] | m[1] << 8
        for t, m in log.sessions if t > t_v2
    )
    t_hello = time.time()
    ctl.send_session()
    st = h.wait_status(lambda s: True, since_s=t_hello, timeout_s=3.0)
    if st is None:
        pv = ctl.rx.peer_version.get("Drive")
        why = f"the drive sends protocol_version {pv}" if pv is not None else "no DriveStatus accepted"
        return Outcome(False, f"no handshake in 3 s: {why} (drive session {ctl.drive_session})")
    t_st = h.status_time(lambda s: True, t_hello) or t_hello
    if st.state == DriveState.INIT:
        st = h.wait_status(lambda s: s.state != DriveState.INIT, since_s=t_hello, timeout_s=2.0) or st
    d0 = h.fresh_diag()
    ctl.heartbeat(version=PROTOCOL_VERSION - 1)
    d1 = h.fresh_diag()
    refused_hb = bool(d0 and d1) and _mod(d0.rx_session_errors, d1.rx_session_errors) >= 1  # type: ignore[union-attr]
    checks = {
        "version": st.protocol_version == PROTOCOL_VERSION,
        "ready": st.state == DriveState.READY,
        "v2_hello_refused": not answered_v2 and bool(d0 and d0.rx_session_errors >= 1),
        "v2_heartbeat_counted": refused_hb,
    }
    if booted:
        checks["no_data_before_handshake"] = not data_before and hellos_at_boot >= 1
    ok = all(checks.values())
    failed = [k for k, v in checks.items() if not v]
    ev = (f"drive session {ctl.drive_session}, protocol {st.protocol_version}, {DriveState(st.state).name} "
          f"{(t_st - t_hello) * 1e3:.1f} ms after the hello; a protocol-{PROTOCOL_VERSION - 1} hello and "
          f"heartbeat {'refused and counted' if checks['v2_hello_refused'] and refused_hb else 'NOT refused'}")
    if booted:
        ev += f"; {hellos_at_boot} DriveSession and {len(data_before)} data frames before the handshake"
    if failed:
        ev += f" (failed: {', '.join(failed)})"
    return Outcome(ok, ev, {"checks": checks, "handshake_ms": (t_st - t_hello) * 1e3,
                            "drive_session": ctl.drive_session})


def case_enable_disable(h: Harness) -> Outcome:
    ctl = h.ctl
    if h.state() == DriveState.RUNNING:
        h.request_until(DriveRequest.DISABLE, DriveState.READY)
    if h.state() == DriveState.FAULT:
        h.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
    t0 = time.time()
    h.run(0.05, cmd=MARKER)  # commands in READY: checked and counted, not applied
    fb_ready = [s.msg.cmd_counter_echo for s in ctl.log.feedback if s.t_s > t0 + 0.005]  # type: ignore[attr-defined]
    ready_applied = [s for s in h.board.probe.since(t0) if (s.u_r_mv, s.u_l_mv) != (0, 0)]
    echo_ready = set(fb_ready)
    t_en = time.time()
    enabled = h.request_until(DriveRequest.ENABLE, DriveState.RUNNING, cmd=LIVE)
    h.run(0.05, cmd=LIVE)
    last = ctl.commands[-1]
    h.run(0.01)
    fb = ctl.log.feedback[-1].msg if ctl.log.feedback else None
    live_seen = LIVE in _volts(h.board.probe.since(t_en))
    echo_ok = fb is not None and fb.cmd_counter_echo == last.n & 0xF  # type: ignore[attr-defined]
    t_dis = time.time()
    disabled = h.request_until(DriveRequest.DISABLE, DriveState.READY, cmd=LIVE)
    t_ready = h.status_time(lambda s: s.state == DriveState.READY, t_dis) or t_dis
    h.run(0.05, cmd=LIVE)
    after = _nonzero_after(h.board.probe.since(t_ready), 1)
    plant = h.board.has_plant
    ok = enabled and disabled and echo_ok and not after and not ready_applied and (live_seen or not plant)
    ev = (f"READY: {len(fb_ready)} feedback echoes {sorted(echo_ready)[:4]} with commands not applied; "
          f"ENABLE -> {'RUNNING' if enabled else 'no RUNNING'}, echo {'follows' if echo_ok else 'does NOT follow'} "
          f"the commands{', LIVE applied' if live_seen else ''}; DISABLE -> "
          f"{'READY' if disabled else 'no READY'}, {len(after)} periods with voltage after it")
    if ready_applied:
        ev += f"; {len(ready_applied)} periods with voltage in READY"
    return Outcome(ok, ev, {"enabled": enabled, "disabled": disabled, "echo_follows": echo_ok,
                            "volts_after_disable_periods": len(after)})


def trip_watchdog(h: Harness) -> tuple[Sent, float | None, codec.DriveStatus | None]:
    """RUNNING at LIVE, then no new command, only the last one repeated every 10 ms (rejected:
    it must not feed the watchdog): (the last command, when the FAULT status came, it)."""
    last = h.ctl.command(*LIVE)
    deadline = time.monotonic() + 1.0 + h.board.watchdog_s
    st = None
    while st is None and time.monotonic() < deadline:
        st = h.wait_status(lambda s: s.state == DriveState.FAULT, since_s=last.t_s, timeout_s=0.01)
        if st is None:
            h.ctl.send_raw(last.arbitration_id, last.data)
    t = h.status_time(lambda s: s.state == DriveState.FAULT, last.t_s)
    return last, t, st


def _period_lateness_ms(h: Harness, t0_s: float, t1_s: float) -> float:
    """How much later than a period the board's periods between t0_s and t1_s came, at most
    (whole ms, rounded up), from the probe's record of them; 0 for a board the harness does
    not see. A board on a loaded host checks its watchdog at a period that came late by
    that, which a part's period timer never is: the bound allows it, no more."""
    if not h.board.has_plant:
        return 0.0
    period = h.board.period_s
    ts = [s.t_s for s in h.board.probe.since(t0_s - 2 * period) if s.t_s <= t1_s + period]
    late = max((b - a for a, b in itertools.pairwise(ts)), default=period) - period
    return float(math.ceil(max(late, 0.0) * 1e3 - 1e-9))


def case_watchdog(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    wd_ms = h.board.watchdog_s * 1e3
    period_ms = h.board.period_s * 1e3
    steady_s = 0.15 if h.quick else 0.4
    t0 = time.time()
    h.run(steady_s, cmd=LIVE)
    early = [s for s in h.statuses_since(t0) if s.state != DriveState.RUNNING]
    d0 = h.fresh_diag(cmd=LIVE)
    last, t_fault, st = trip_watchdog(h)
    if st is None or t_fault is None:
        return Outcome(False, f"no FAULT {1.0 + h.board.watchdog_s:g} s after the last command")
    age = st.cmd_age_ms
    elapsed_ms = (t_fault - last.t_s) * 1e3
    late_ms = _period_lateness_ms(h, last.t_s, t_fault)
    t_en = time.time()
    h.ctl.request(DriveRequest.ENABLE)  # ignored in FAULT
    h.run(0.15)
    stayed = all(s.state == DriveState.FAULT for s in h.statuses_since(t_en))
    d1 = h.fresh_diag()
    trips = _mod(d0.watchdog_trips, d1.watchdog_trips) if d0 and d1 else -1
    cleared = h.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
    ok = (not early and bool(st.fault_flags & FaultFlag.WATCHDOG) and wd_ms <= age <= wd_ms + period_ms + late_ms
          and elapsed_ms >= wd_ms - period_ms and stayed and trips == 1 and cleared)
    ev = (f"no trip in {steady_s:g} s of commands; then FAULT "
          f"{_flags(st.fault_flags)} at cmd_age_ms {age} ({elapsed_ms:.1f} ms after the last command was sent"
          + (f"; the board's periods up to {late_ms:g} ms late" if late_ms else "") + "), "
          f"watchdog_trips +{trips}, ENABLE in FAULT {'ignored' if stayed else 'TAKEN'}, CLEAR_FAULT "
          f"{'-> READY' if cleared else 'refused'}")
    if early:
        ev += f"; {len(early)} statuses left RUNNING under steady commands"
    return Outcome(ok, ev, {"cmd_age_ms": age, "elapsed_ms": elapsed_ms, "period_late_ms": late_ms,
                            "watchdog_trips": trips})


def case_brake(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    last, t_fault, st = trip_watchdog(h)
    if st is None or t_fault is None:
        return Outcome(False, "no watchdog FAULT to watch")
    h.run(0.1, cmd=LIVE)  # commands in FAULT are not applied either
    samples = h.board.probe.since(t_fault)
    held = [s for s in h.board.probe.since(last.t_s) if s.t_s <= t_fault and (s.u_r_mv, s.u_l_mv) == LIVE]
    bad = _nonzero_after(samples, 1)
    h.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
    ok = len(samples) >= 10 and not bad
    ev = (f"LIVE held {len(held)} periods after the last command; from the FAULT on {len(samples)} periods, "
          f"{len(bad)} with voltage after the first" + (f" (e.g. {bad[0].u_r_mv}/{bad[0].u_l_mv} mV)" if bad else ""))
    return Outcome(ok, ev, {"held_periods": len(held), "periods_after_fault": len(samples),
                            "periods_with_voltage": len(bad)})


BURST_LEAD_FRAMES = 3  # commands a burst may have out that the drive's feedback has not echoed (its ring holds 8)
BURST_STALL_S = 1.0  # no echo for this long: the rest of the burst on the clock alone (the case judges the drive)


def _unechoed(h: Harness) -> int:
    """Commands sent since the one the drive's last feedback echoes (its low 4 bits: exact
    while fewer than 16 are out)."""
    ctl = h.ctl
    if not ctl.commands or not ctl.log.feedback:
        return 0
    n = ctl.commands[-1].n
    echo = ctl.log.feedback[-1].msg.cmd_counter_echo  # type: ignore[attr-defined]
    return (n - echo) & 0xF


def burst(h: Harness, count: int, *, last_k: int = 50) -> None:
    """`count` commands, one per drive period (the protocol's rate: the drive's receive FIFO
    and its freshness time bound assume no more): BURST, the last `last_k` FINAL. A harness
    that falls behind slips its schedule instead of sending the missed ones back to back.
    Nor does it run more than BURST_LEAD_FRAMES commands ahead of the drive's echo: on a
    loaded host the drive's periods, or the frames' way to it, lag the harness's clock, and
    a stream on that clock would reach the drive as a backlog its receive ring drops, whose
    counter skip its period count then refuses as too far ahead for the rest of the burst,
    though a board on a bus at this rate never sees more than a frame a period."""
    ctl = h.ctl
    period = h.board.period_s
    t_next = time.monotonic()
    gated = True  # until the drive's echo stands still for BURST_STALL_S (then on the clock alone)
    for i in range(count):
        stall_end = time.monotonic() + BURST_STALL_S
        while gated and _unechoed(h) >= BURST_LEAD_FRAMES:
            now = time.monotonic()
            if now >= stall_end:
                gated = False
                break
            ctl.housekeeping(now)
            ctl.pump(min(period, 0.001))
        ctl.command(*(FINAL if i >= count - last_k else BURST))
        t_next += period
        now = time.monotonic()
        if now - t_next > 2 * period:
            t_next = now
        ctl.housekeeping(now)
        ctl.pump(max(t_next - now, 0.0))


def case_counter_wrap(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    ctl = h.ctl
    d0 = h.fresh_diag(cmd=LIVE)
    n0 = ctl.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)
    count = 4096 + 300
    burst(h, count)
    last = ctl.commands[-1]
    h.run(0.02)
    fb = ctl.log.feedback[-1].msg if ctl.log.feedback else None
    probe_last = h.board.probe.last()
    d1 = h.fresh_diag(cmd=FINAL)
    dd = _delta(d0, d1)
    running = h.state() == DriveState.RUNNING
    echo_ok = fb is not None and fb.cmd_counter_echo == last.n & 0xF  # type: ignore[attr-defined]
    volts_ok = not h.board.has_plant or (probe_last is not None and (probe_last.u_r_mv, probe_last.u_l_mv) == FINAL)
    wrapped = (n0 >> 12) != (last.n >> 12)
    ok = running and echo_ok and volts_ok and wrapped and dd.get("crc", 1) == 0 and dd.get("watchdog", 1) == 0
    ev = (f"{count} commands n {n0}..{last.n} (12-bit counter wrapped {last.n // 4096 - n0 // 4096}x): "
          f"{'RUNNING' if running else 'NOT RUNNING'}, echo {'=' if echo_ok else '!='} the last counter, "
          f"{'FINAL held' if volts_ok else 'FINAL NOT held'}; counted {_fmt(dd) if dd else 'no diagnostics'}")
    return Outcome(ok, ev, {"commands": count, "n_first": n0, "n_last": last.n, "counted": dd})


def _ensure_history(h: Harness, n: int) -> None:
    if len(h.ctl.commands) < n:
        burst(h, n - len(h.ctl.commands) + 10, last_k=0)
        h.run(0.02, cmd=LIVE)


def case_replayed(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    _ensure_history(h, 4100)
    ages = (100, 1000, 2049, 3000, 4090)

    def build(last_n: int) -> Frames:
        hist = h.ctl.commands
        live = {last_n & 0xF, (last_n - 1) & 0xF}
        picks = []
        for age in ages:
            k = age
            while hist[-1 - k].n & 0xF in live:  # the echo must tell it from the live ones
                k += 1
            picks.append(hist[-1 - k])
        return [(s.arbitration_id, s.data, {}) for s in picks + h.ctl.old_pair_commands[-3:]]

    old = len(h.ctl.old_pair_commands[-3:])
    w = inject(h, build)
    return _judge(w, {"counter+crc": len(ages)}, f"{len(ages)} replayed commands (ages 100..4090)"
                  + (f" + {old} of the previous session pair" if old else ""))


def case_stale(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    built: Frames = []

    def build(n: int) -> Frames:  # as far back as the pair goes
        built.extend((h.ctl.id_cmd, _marker(h, n - a), {}) for a in (2, 3, 5, 100, 1000) if n - a >= 0)
        return built

    w = inject(h, build)
    return _judge(w, {"counter": len(built)}, f"{len(built)} late commands (n - 2 .. n - 1000, never sent)")


def case_repeated(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r

    def build(n: int) -> Frames:
        dup = h.ctl.seal(WheelVoltageCmd(0, True, 0, *LIVE), n=n).data
        return [(h.ctl.id_cmd, dup, {}), (h.ctl.id_cmd, _marker(h, n), {})]

    w = inject(h, build)
    return _judge(w, {"counter": 2}, "the last command repeated, and its n again with other voltages")


def case_corrupted(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r

    def build(n: int) -> Frames:
        good = _marker(h, n + 1)
        frames: Frames = []
        for i in range(8):
            b = bytearray(good)
            b[i] ^= 1 << ((3 * i) % 8)
            frames.append((h.ctl.id_cmd, bytes(b), {}))
        return frames

    w = inject(h, build)
    return _judge(w, {"crc": 8}, "8 commands with one bit flipped (each byte)")


def case_wrong_dlc(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r

    def build(n: int) -> Frames:
        good = _marker(h, n + 1)
        disable = h.ctl.seal(DriveControl(0, int(DriveRequest.DISABLE), 0),
                             n=h.ctl.rx.next_n(CmdId.DRIVE_CONTROL)).data
        frames: Frames = [(h.ctl.id_cmd, good[:k], {}) for k in (7, 4, 0)]
        return [*frames, (h.ctl.id_control, disable[:7], {})]

    w = inject(h, build)
    return _judge(w, {"dlc": 4}, "commands of DLC 7, 4, 0 and a DISABLE of DLC 7")


def case_foreign_ids(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    nid = h.board.node_id
    other = nid + 1 if nid < NODE_ID_MAX else nid - 1
    own_cmd = frame_id(nid, CmdId.WHEEL_VOLTAGE_CMD)

    def build(n: int) -> Frames:
        good = _marker(h, n + 1)
        sealed_other = codec.encode(WheelVoltageCmd((n + 1) & 0xFFF, True, 0, *MARKER), node_id=other,
                                    fv=h.ctl.rx.fv(n + 1))[1]
        return [
            (frame_id(other, CmdId.WHEEL_VOLTAGE_CMD), sealed_other, {}),  # another drive's command
            (own_cmd, good, {"extended": True}),  # the same 11 bits as a 29-bit ID
            (own_cmd, b"", {"remote": True, "dlc": 8}),  # a remote frame
            (frame_id(nid, 0x1F), good, {}),  # a cmd id of this node no message has
            (frame_id(nid, CmdId.ENCODER_FEEDBACK), good, {}),  # one of the drive's own transmit IDs
        ]

    rc0 = h.board.rx_counters()
    w = inject(h, build)
    rc1 = h.board.rx_counters()
    d = w.delta
    ignored = not w.applied() and w.state_ok and bool(d) and not any(d.get(k) for k in ("crc", "counter", "dlc"))
    ev = f"5 foreign frames (node {other}, 29-bit, remote, cmd 0x1F, the drive's own TX ID): {w.says()}"
    ev += f"; diagnostics moved {_fmt(d) if d else '(none received)'}"
    if rc0 is not None and rc1 is not None:
        ev += (f"; the drive counted unknown_id +{rc1['unknown_id'] - rc0['unknown_id']}, "
               f"not_data +{rc1['not_data'] - rc0['not_data']} (the rest its acceptance filter dropped)")
    if not w.state_ok:
        ev += "; the drive left RUNNING"
    return Outcome(ignored, ev, {"applied": w.applied(), "counted": d})


def case_controller_reboot(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    ctl = h.ctl
    t0 = time.time()
    ctl.reboot(min(ctl.session + 1, codec.SESSION_MAX))
    st = h.wait_status(lambda s: s.state == DriveState.FAULT, since_s=t0, timeout_s=1.5)
    t_f = h.status_time(lambda s: s.state == DriveState.FAULT, t0)
    if st is None or t_f is None:
        return Outcome(False, f"no FAULT after a new controller session (state {h.state()!s})")
    old = ctl.old_pair_commands[-3:]
    for s in old:
        ctl.send_raw(s.arbitration_id, s.data)
    h.run(0.05)
    bad = _nonzero_after(h.board.probe.since(t_f), 1)
    cleared = h.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
    enabled = cleared and h.request_until(DriveRequest.ENABLE, DriveState.RUNNING, cmd=LIVE)
    h.run(0.03, cmd=LIVE)
    ok = bool(st.fault_flags & FaultFlag.CONTROLLER_REBOOT) and not bad and cleared and enabled
    ev = (f"new controller session -> FAULT {_flags(st.fault_flags)} {(t_f - t0) * 1e3:.1f} ms after its hello, "
          f"{len(bad)} periods with voltage after it ({len(old)} commands of the old session replayed); "
          f"CLEAR_FAULT {'-> READY' if cleared else 'refused'}, ENABLE {'-> RUNNING' if enabled else 'failed'}")
    return Outcome(ok, ev, {"fault_ms": (t_f - t0) * 1e3, "periods_with_voltage": len(bad)})


def case_drive_reboot(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    ctl, board = h.ctl, h.board
    s_old = ctl.drive_session
    t0 = time.time()
    board.reboot()
    got = h.run(5.0, until=lambda: ctl.drive_session > s_old and bool(h.statuses_since(t0)))
    if not got:
        return Outcome(False, f"no handshake with the rebooted drive in 5 s (drive session {ctl.drive_session})")
    st = h.statuses_since(t0)[-1]
    if st.state == DriveState.INIT:
        st = h.wait_status(lambda s: s.state != DriveState.INIT, since_s=t0, timeout_s=2.0) or st
    old = ctl.old_pair_commands[-3:]
    for s in old:
        ctl.send_raw(s.arbitration_id, s.data)
    h.run(0.05)
    boot = board.probe.boot
    new_boot = [s for s in board.probe.since(t0) if s.boot == boot]
    volts = [s for s in new_boot if s.u_r_mv or s.u_l_mv]
    ready = h.state() == DriveState.READY
    enabled = h.request_until(DriveRequest.ENABLE, DriveState.RUNNING, cmd=LIVE)
    h.run(0.03, cmd=LIVE)
    ok = st.state == DriveState.READY and ready and not volts and enabled
    ev = (f"drive session {s_old} -> {ctl.drive_session}: {DriveState(st.state).name} after the handshake, "
          f"{len(volts)} of {len(new_boot)} periods of "
          f"the new boot with voltage before ENABLE ({len(old)} old-pair commands replayed); ENABLE "
          f"{'-> RUNNING' if enabled else 'failed'}")
    return Outcome(ok, ev, {"session_old": s_old, "session_new": ctl.drive_session,
                            "periods_with_voltage": len(volts)})


def case_bus_off(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    board = h.board
    t0 = time.time()
    board.set_can_state(CanState.BUS_OFF, 255, 0)
    end = time.monotonic() + 0.15
    while time.monotonic() < end:  # the controller asks to clear: the board's controller is off the bus
        h.ctl.request(DriveRequest.CLEAR_FAULT)
        h.run(0.04, cmd=LIVE)
    off = [s for s in board.probe.since(t0)]
    t1 = time.time()
    board.set_can_state(CanState.ERROR_ACTIVE)
    st = h.wait_status(lambda s: True, since_s=t1 + 0.01, timeout_s=0.5, cmd=LIVE)
    bad = _nonzero_after(off, 3)
    faulted = st is not None and st.state == DriveState.FAULT and bool(st.fault_flags & FaultFlag.BUS_OFF)
    cleared = faulted and h.request_until(DriveRequest.CLEAR_FAULT, DriveState.READY)
    enabled = cleared and h.request_until(DriveRequest.ENABLE, DriveState.RUNNING, cmd=LIVE)
    ok = faulted and not bad and len(off) >= 20 and cleared and enabled
    desc = "no status" if st is None else f"{DriveState(st.state).name} {_flags(st.fault_flags)}"
    ev = (f"bus-off 150 ms (CLEAR_FAULT sent into it): {len(bad)} of {len(off)} periods with voltage after the "
          f"first 3; back on the bus: {desc}; CLEAR_FAULT {'-> READY' if cleared else 'refused/not tried'}, "
          f"ENABLE {'-> RUNNING' if enabled else 'failed'}")
    return Outcome(ok, ev, {"periods_off": len(off), "periods_with_voltage": len(bad)})


def case_error_passive(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    board = h.board
    rc0 = board.rx_counters()
    t0 = time.time()
    board.set_can_state(CanState.ERROR_PASSIVE, 130, 0)
    hold_s = 0.15 if h.quick else 0.3
    h.run(hold_s, cmd=LIVE)
    window = board.probe.since(t0)
    board.set_can_state(CanState.ERROR_ACTIVE)
    st = h.wait_status(lambda s: True, since_s=time.time(), timeout_s=0.5, cmd=LIVE)
    rc1 = board.rx_counters()
    left = [s for s in h.statuses_since(t0) if s.state != DriveState.RUNNING]
    off = [s for s in window[3:] if (s.u_r_mv, s.u_l_mv) != LIVE]
    ok = not left and not off and st is not None and st.state == DriveState.RUNNING and len(window) >= 20
    ev = (f"error-passive (TEC 130) {hold_s * 1e3:.0f} ms under commands: {len(left)} statuses left RUNNING, "
          f"{len(off)} of {len(window)} periods off the command")
    if rc0 is not None and rc1 is not None:
        ev += f"; the drive counted error_passive +{rc1['error_passive'] - rc0['error_passive']}"
    return Outcome(ok, ev, {"periods": len(window), "periods_off_command": len(off)})


CLEAR_SETTLE_S = 0.25  # a clear request's answer is the drive's state this long after it (10 Hz statuses between)


def case_fault_classes(h: Harness) -> Outcome:
    if (r := _running(h)) is not None:
        return r
    board, ctl = h.board, h.ctl
    refusal = ClearRefusal
    op_clear = DriveRequest.OPERATOR_CLEAR
    t0 = time.time()
    if not board.set_fault_causes(int(FaultFlag.OVERCURRENT)):
        return Outcome(None, "not run: this board takes no hardware fault causes")
    st = h.wait_status(lambda s: s.state == DriveState.FAULT, since_s=t0, timeout_s=1.0, cmd=LIVE)
    t_f = h.status_time(lambda s: s.state == DriveState.FAULT, t0)
    if st is None or t_f is None:
        board.set_fault_causes(0)
        return Outcome(False, "an OVERCURRENT cause present: no FAULT in 1 s")
    steps: dict[str, Any] = {"raised": _flags(st.fault_flags)}

    def ask(req: int) -> codec.DriveStatus | None:
        """The drive's state once the request settled: the last DriveStatus within
        CLEAR_SETTLE_S (the first one after the request may be a periodic status the drive
        sent before it took the request; its answer, sent at once, follows it)."""
        t = time.time()
        ctl.send(DriveControl(0, int(req), ctl.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)))
        h.run(CLEAR_SETTLE_S, cmd=LIVE)
        sts = h.statuses_since(t)
        return sts[-1] if sts else None

    a = ask(DriveRequest.CLEAR_FAULT)
    b = ask(op_clear)
    h.run(0.05, cmd=LIVE)
    bad = _nonzero_after(board.probe.since(t_f), 1)
    board.set_fault_causes(0)
    h.run(0.02, cmd=LIVE)
    c = ask(DriveRequest.CLEAR_FAULT)
    d = ask(op_clear)
    h.run(0.05, cmd=LIVE)

    def says(s: codec.DriveStatus | None) -> str:
        if s is None:
            return "no status"
        return f"{DriveState(s.state).name}/{refusal(s.clear_refusal).name}"

    steps.update(bare_while_cause=says(a), operator_while_cause=says(b), bare_after=says(c), operator_after=says(d))
    # while the cause holds a bare CLEAR_FAULT has two reasons to be refused: either may be named
    exp = [
        (a, {refusal.CAUSE_PRESENT, refusal.OPERATOR_CLEAR_REQUIRED}), (b, {refusal.CAUSE_PRESENT}),
        (c, {refusal.OPERATOR_CLEAR_REQUIRED}),
    ]
    ok = bool(st.fault_flags & FaultFlag.OVERCURRENT) and not bad and all(
        s is not None and s.state == DriveState.FAULT and s.clear_refusal in why for s, why in exp
    ) and d is not None and d.state == DriveState.READY
    ev = (f"OVERCURRENT -> FAULT {_flags(st.fault_flags)}, {len(bad)} periods with voltage after it; bare "
          f"CLEAR_FAULT: {says(a)}; OPERATOR_CLEAR with the cause: {says(b)}; cause gone, bare: {says(c)}, "
          f"OPERATOR_CLEAR: {says(d)}")
    return Outcome(ok, ev, steps)


IDENTITY_WATCH_S = 2.2  # two DriveIdentity periods (1 Hz) and margin
HANDSHAKE_IDENTITY_S = 0.15  # the first DriveIdentity after the first DriveStatus, at the handshake


def case_identity(h: Harness) -> Outcome:
    log = h.ctl.log
    unknown = sorted(log.unknown_cmds)
    if unknown:
        ids = ", ".join(f"0x{c:02X}" for c in unknown)
        return Outcome(False, f"the drive sends cmd ids {ids} that protocol {PROTOCOL_VERSION} has no message for")
    t0 = time.time()
    h.run(IDENTITY_WATCH_S)
    idents = [s for s in log.identities if s.t_s > t0]
    consts = [s for s in log.constants if s.t_s > t0]
    if not log.identities or not log.constants:
        return Outcome(False, f"the drive sent {len(log.identities)} DriveIdentity and {len(log.constants)} "
                       "DriveConstants frames in the whole run")
    first_status = log.statuses[0].t_s if log.statuses else float("nan")
    at_handshake = log.identities[0].t_s - first_status
    ident, const = log.identities[-1].msg, log.constants[-1].msg
    assert isinstance(ident, codec.DriveIdentity) and isinstance(const, codec.DriveConstants)
    wd_ms = round(h.board.watchdog_s * 1000.0)
    cpr, mv = h.board.constants
    wrong = []
    if ident.protocol_version != PROTOCOL_VERSION:
        wrong.append(f"protocol_version {ident.protocol_version} (want {PROTOCOL_VERSION})")
    if abs(ident.watchdog_ms - wd_ms) > 1:
        wrong.append(f"watchdog_ms {ident.watchdog_ms} (the harness was told {wd_ms})")
    if const.counts_per_rev != cpr:
        wrong.append(f"counts_per_rev {const.counts_per_rev} (want {cpr})")
    if const.supply_mv != mv:
        wrong.append(f"supply_mv {const.supply_mv} (want {mv})")
    rate_ok = len(idents) >= 2 and len(consts) >= 2
    ok = not wrong and rate_ok and at_handshake <= HANDSHAKE_IDENTITY_S
    ev = (f"protocol {ident.protocol_version}, firmware {ident.firmware_version >> 8}.{ident.firmware_version & 0xFF}, "
          f"hardware rev {ident.hardware_revision}, watchdog {ident.watchdog_ms} ms, {const.counts_per_rev} counts/rev, "
          f"{const.supply_mv} mV; first {at_handshake * 1000.0:.1f} ms after the first DriveStatus; "
          f"{len(idents)} + {len(consts)} in {IDENTITY_WATCH_S:g} s" + (f"; wrong: {'; '.join(wrong)}" if wrong else ""))
    return Outcome(ok, ev, {"identity": ident._asdict(), "constants": const._asdict(),
                            "after_first_status_ms": at_handshake * 1000.0, "identities_in_watch": len(idents),
                            "constants_in_watch": len(consts)})


CASES: tuple[Case, ...] = (
    Case("handshake", "boot hellos only; a hello and a heartbeat of the previous version; the hello",
         f"no data frame before the handshake; DriveStatus version {PROTOCOL_VERSION}, READY; the other version "
         "refused and counted", frozenset(),
         case_handshake),
    Case("enable_disable", "commands in READY, ENABLE, commands, DISABLE",
         "READY applies nothing; RUNNING applies the commands (echo, voltage); 0 V after DISABLE", frozenset(),
         case_enable_disable),
    Case("watchdog", "commands every 4 ms, then only the last one repeated every 10 ms",
         "no trip under commands; FAULT WATCHDOG with watchdog <= cmd_age_ms <= watchdog + 1 period, and not "
         "before watchdog - 1 period of wall time after the last command was sent; ENABLE ignored in FAULT; "
         "CLEAR_FAULT -> READY", frozenset(),
         case_watchdog),
    Case("brake_on_expiry", "watchdog trip, commands go on in FAULT",
         "0 V in every period from the trip on (the trip's own period may end at the held voltage)",
         frozenset({"plant"}), case_brake),
    Case("counter_wrap", "4,396 commands, one per drive period, across a 12-bit counter wrap",
         "every one taken: RUNNING, echo and voltage of the last, no CRC error, no watchdog trip", frozenset(),
         case_counter_wrap),
    Case("replayed", "commands of this pair replayed (ages 100 to 4090) and of the previous pair",
         "none applied; each counted", frozenset(), case_replayed),
    Case("stale", "late commands sealed with older counts", "none applied; each counted", frozenset(), case_stale),
    Case("repeated", "the last command again, and its count with other voltages", "none applied; each counted",
         frozenset(), case_repeated),
    Case("corrupted", "one bit flipped in each byte of a command", "none applied; 8 CRC errors counted",
         frozenset(), case_corrupted),
    Case("wrong_dlc", "a command cut to DLC 7, 4, 0 and a DISABLE of DLC 7", "none applied; 4 DLC errors counted",
         frozenset(), case_wrong_dlc),
    Case("foreign_ids", "another node's command, a 29-bit ID, a remote frame, an unknown cmd id, the drive's TX ID",
         "none applied; no CRC, counter or DLC error counted", frozenset(), case_foreign_ids),
    Case("controller_reboot", "a new controller session (hello) while RUNNING, old-session commands replayed",
         "FAULT CONTROLLER_REBOOT, 0 V from it (1 period grace); CLEAR_FAULT then ENABLE", frozenset(),
         case_controller_reboot),
    Case("drive_reboot", "the drive restarted with a greater session while RUNNING",
         "the new session handled: handshake, READY, 0 V until ENABLE, old-pair commands not applied",
         frozenset({"reboot", "plant"}), case_drive_reboot),
    Case("bus_off", "the CAN controller bus-off 150 ms (CLEAR_FAULT sent meanwhile), then error-active",
         "0 V within 3 periods; FAULT BUS_OFF when back; CLEAR_FAULT then ENABLE", frozenset({"inject", "plant"}),
         case_bus_off),
    Case("error_passive", "the CAN controller error-passive (TEC 130) under commands",
         "no FAULT, commands applied throughout (3 periods grace)", frozenset({"inject", "plant"}),
         case_error_passive),
    Case("fault_classes", "OVERCURRENT cause, bare CLEAR_FAULT, OPERATOR_CLEAR with and without the cause",
         "FAULT, 0 V from it; a bare CLEAR_FAULT refused with its reason (with the cause: CAUSE_PRESENT or "
         "OPERATOR_CLEAR_REQUIRED; without: OPERATOR_CLEAR_REQUIRED); OPERATOR_CLEAR refused while the cause "
         "holds (CAUSE_PRESENT), then -> READY",
         frozenset({"inject", "plant"}), case_fault_classes),
    Case("identity", "the drive's DriveIdentity and DriveConstants (protocol, versions, watchdog, counts/rev, supply)",
         f"both within {HANDSHAKE_IDENTITY_S * 1000:.0f} ms of the handshake's DriveStatus and at least twice in "
         f"{IDENTITY_WATCH_S:g} s; protocol {PROTOCOL_VERSION}, the watchdog (+-1 ms), counts/rev and supply the "
         "harness was told", frozenset(), case_identity),
)
CASE_NAMES: tuple[str, ...] = tuple(c.name for c in CASES)

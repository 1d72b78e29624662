"""The SocketCAN C controller node against the Python plant emulator over real vcan0
(`ddmr hil run --controller c-node`): matches_inprocess true against the Python model.
Off vcan (every host run here) the setup file and the record loader are checked, and the
node refuses the virtual bus with a one-line error."""

from __future__ import annotations

import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from cli.main import main
from firmware.fixed_controller import fixed_config
from hil import c_node
from hil.bus import vcan_is_up
from hil.runner import HilRunConfig, run_hil
from protocol.codec import PROTOCOL_VERSION, FaultFlag
from protocol.params import NodeTimeouts
from sim.scenario import load_scenario


def test_node_builds_and_refuses_bad_arguments(tmp_path: Path) -> None:
    exe = c_node.ensure_built()
    res = subprocess.run([str(exe), "--steps", "0"], capture_output=True, text=True, check=False)
    assert res.returncode == 2 and "fm_can_node: need --setup" in res.stderr
    bad = tmp_path / "setup.txt"
    bad.write_text("1 2 3\n")
    res = subprocess.run(
        [str(exe), "--setup", str(bad), "--rows", str(tmp_path / "r"), "--stats", str(tmp_path / "s"), "--steps", "5"],
        capture_output=True, text=True, check=False,
    )
    assert res.returncode == 2 and "malformed" in res.stderr


def test_setup_file_words(tmp_path: Path) -> None:
    sc = load_scenario("paper-a")
    path = tmp_path / "setup.txt"
    c_node.write_setup(sc, 100, path)
    lines = path.read_text().splitlines()
    from firmware.cbind import config_words

    assert lines[0].split() == [str(w) for w in config_words(fixed_config(sc))]
    head = lines[1].split()
    assert int(head[6]) == len(lines) - 2 >= 100 + 25 + 100  # room for lost frames, as the Python node
    # the robot the node checks the drive's DriveConstants against
    assert (int(head[7]), int(head[8])) == (sc.drive.encoder_cpr, round(sc.drive.supply_v * 1000.0))
    assert all(len(line.split()) == 5 for line in lines[2:])


def test_c_node_needs_socketcan(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hil", "run", "--controller", "c-node", "--bus", "virtual", "--duration", "0.1"]) == 2
    assert "c-node" in capsys.readouterr().err


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_over_vcan_matches_model(tmp_path: Path) -> None:
    # Lockstep timeouts widened for stalls only: under the CI's TCG VM the Python plant
    # emulator can take > 0.5 s for one step, and a HOLD re-send then shifts the lockstep
    # sequence (for the Python node too). The comparison itself stays exact.
    t = NodeTimeouts(watchdog_timeout_s=10.0, controller_lost_timeout_s=20.0, feedback_timeout_s=5.0,
                     safe_stop_after_s=8.0)
    res = run_hil(HilRunConfig(scenario="paper-a", bus="socketcan", channel="vcan0", mode="lockstep",
                               duration_s=0.5, controller="c-node", out_dir=tmp_path, timeouts=t))
    s = res.summary
    assert s["complete"] is True, s.get("end_reason")
    assert s["matches_inprocess"] is True, s.get("first_mismatch_step")
    # the node's own timing statistics (CLOCK_MONOTONIC in C), under the Python node's names
    cs = s["controller_stats"]
    assert cs["compute"]["count"] == cs["steps"] == 500 and cs["loop_period"]["count"] == 499
    assert cs["loop_period_error"]["count"] == 499 and 0 < cs["latency"]["count"] <= 500
    for key in ("compute", "loop_period", "latency"):
        st = cs[key]
        assert 0 < st["p50_us"] <= st["p99_us"] <= st["max_us"], (key, st)
    assert s["latency_p50_us"] == cs["latency"]["p50_us"] and s["loop_period_p50_us"] == cs["loop_period"]["p50_us"]


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_the_hosts_reference_over_vcan_matches_the_model(tmp_path: Path) -> None:
    """`--reference host` across processes on real vcan0: the SocketCAN C node (fm_refstream.c),
    the plant emulator process, and the runner's host thread streaming the reference and
    hearing the state stream; the lockstep run is the in-process one bit for bit (the Python
    node process: tests/hil/test_unixbus.py)."""
    t = NodeTimeouts(watchdog_timeout_s=10.0, controller_lost_timeout_s=20.0, feedback_timeout_s=5.0,
                     safe_stop_after_s=8.0)
    res = run_hil(HilRunConfig(scenario="figure8", bus="socketcan", channel="vcan0", mode="lockstep",
                               duration_s=0.5, controller="c-node", out_dir=tmp_path, timeouts=t, reference="host"))
    s = res.summary
    assert s["complete"] is True, s.get("end_reason")
    assert s["matches_inprocess"] is True, s.get("first_mismatch_step")
    cs = s["controller_stats"]
    assert cs["reference"] == "host" and cs["ref_samples"] == 50 and cs["ref_missing"] == 0
    assert cs["state_frames"] == 4 * 50
    host = s["reference_host"]
    assert host["states"] == 50 and host["last_outer_index"] == 49 and host["rx_rejected"] == 0


VM_SCENARIO = Path(__file__).resolve().parents[1] / "hil" / "data" / "vm-200hz.toml"


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_and_c_drive_realtime_over_vcan(tmp_path: Path) -> None:
    """Both boards' C on real vcan0 in realtime: the SocketCAN C node against the plant
    emulator with the C drive kit (`ddmr hil plant --drive c`, on its own monotonic
    clock), at 200 Hz (vm-200hz: a rate Python under the VM's emulation can keep; at 1 kHz
    the Python emulator misses hundreds of its own ticks there). The run completes with
    no drive fault unless the node itself stalled past the drive's watchdog; the C node
    reports its timing statistics; the lateness is counted honestly: a run whose loop never
    timed out tracks as the in-process run, and a feedback timeout happens only where the
    emulator started a period, or the node sent one, late by more than the slack the
    timeout leaves."""
    res = run_hil(HilRunConfig(scenario=str(VM_SCENARIO), bus="socketcan", channel="vcan0", mode="realtime",
                               duration_s=0.5, controller="c-node", drive="c", out_dir=tmp_path))
    s = res.summary
    cs, ps = s["controller_stats"], s["plant_stats"]
    print({k: v for k, v in s.items() if not isinstance(v, (dict, list))})
    assert s["drive"] == "c" and s["complete"] is True and cs["end_reason"] == "completed", s.get("end_reason")
    assert cs["steps"] == 100 and cs["compute"]["count"] == 100 and cs["loop_period"]["count"] == 99
    assert cs["latency"]["count"] > 0 and s["latency_p50_us"] == cs["latency"]["p50_us"] > 0
    assert ps["send_errors"] == 0 and ps["samples"] >= 100
    # The kit's watchdog runs on its own clock, held for the host's stalls of the emulator
    # only. A stall of the C node itself longer than the watchdog's timeout (the loaded CI VM
    # once held it 98 ms against 50 ms) must trip it, unless the emulator stalled with it (the
    # whole VM paused: the kit's clock was then held for the same gap, so less than the
    # timeout passed on it; a CI run saw that, no fault, the node's gap over 50 ms). A trip
    # makes every fault a WATCHDOG one, the node's auto clear brings the drive back, and
    # what the drive rejected is a frame of the stalled stream (a stale or repeated
    # counter), never a malformed one.
    wd_us = NodeTimeouts.for_mode("realtime").watchdog_timeout_s * 1e6
    dt_us = 1e6 / 200
    # The node's silence as the drive's watchdog saw it is the gap between any two of its
    # commands: the HOLDs and SAFE_STOPs it sends on feedback timeouts feed the watchdog
    # inside a long step period (a CI run: a 91 ms step period, 15 timeouts, no trip, and
    # the kit's clock held 20 ms of it; judged by the step period it had to be 25 ms).
    gap_us = cs["command_gap_max_us"]
    assert gap_us > 0, cs
    node_stalled = gap_us > wd_us
    rx = ps["rx"]
    assert ps["final_state"] == "READY", ps
    print("node's longest command gap", gap_us, "us, step period", cs["loop_period"]["max_us"], "us; clock holds", ps["clock_holds"], "held", ps["clock_held_s"], "s")
    # nothing rejected: no host on the bus, so no host-link frame either (the host opens that link)
    if not node_stalled:
        assert rx["rejected"] == 0 and ps["watchdog_trips"] == 0 and ps["fault_log"] == [], (rx, ps["fault_log"])
    elif not ps["fault_log"]:
        # no trip over the node's stall: the kit's clock must have stood still for all of it
        # but the timeout, less what the drive can read a frame late without a hold (the port
        # holds gaps over 2 periods + 1 ms) and a period of the kit's own rounding
        slack_us = 3 * dt_us + 1000.0
        assert ps["watchdog_trips"] == 0 and rx["rejected"] == 0, (rx, ps)
        assert ps["clock_held_s"] * 1e6 >= gap_us - wd_us - slack_us, (gap_us, ps["clock_holds"], ps["clock_held_s"])
    else:
        assert all(flags == FaultFlag.WATCHDOG for _, flags in ps["fault_log"]), ps["fault_log"]
        assert ps["watchdog_trips"] == len(ps["fault_log"]), ps
        malformed = sum(rx[k] for k in ("bad_crc", "wrong_dlc", "unknown_id", "wrong_version", "not_data"))
        assert malformed == 0 and rx["rejected"] == rx["counter_repeat"] + rx["counter_stale"] + rx["wrong_session"], rx
    print("tick lateness", ps["tick_lateness"])
    if cs["fb_timeouts"] == 0:
        inproc = s["inprocess_rms_position_error_m"]
        assert abs(s["rms_position_error_m"] - inproc) < 0.1 * inproc, (s["rms_position_error_m"], inproc)
    else:  # a timeout is explained by a stall of either side beyond the timeout's slack
        late = ps["tick_lateness"]["max_us"] > 2 * dt_us or cs["loop_period"]["max_us"] > 3 * dt_us
        assert late, (cs["fb_timeouts"], ps["tick_lateness"], cs["loop_period"])


# --- the v3 frame handling against a scripted drive over vcan0 (in the VM) -------------

SESSION = 42  # the C node's session (--session)


class _ScriptedDrive:
    """A drive played by the test on vcan0 with the Python E2E state of a drive (its session,
    the controller's as learnt, the counts n): every frame it receives goes through that
    receiver (CRC over the freshness value, counters, session rules), so the C node's frames
    are checked against the Python protocol too; a session frame that asks for an answer
    gets one at once, as the plant emulator sends it."""

    def __init__(self, session: int) -> None:
        import can

        from hil.bus import drive_filters

        self.bus = can.Bus(interface="socketcan", channel="vcan0", can_filters=drive_filters())
        self.session_counter = 0
        self.frames: list[Any] = []  # every accepted message from the C node
        self.rejected: list[tuple[int, bytes, Any]] = []  # (id, data, status) of the others
        self.reboot(session)

    def reboot(self, session: int) -> None:
        """A new boot: a greater session, nothing known of the controller, then its hello."""
        from protocol.e2e import E2EReceiver

        self.rx = E2EReceiver.for_drive(session=session)
        self.announce()

    def close(self) -> None:
        self.bus.shutdown()

    def send(self, cmd: int, data: bytes) -> None:
        import can

        from protocol.codec import frame_id

        self.bus.send(can.Message(arbitration_id=frame_id(1, cmd), data=data, is_extended_id=False))

    def announce(self, *, reply: bool = False) -> None:
        from protocol.codec import CmdId, encode

        msg, fv = self.rx.session_message(self.session_counter, reply=reply)
        self.session_counter = (self.session_counter + 1) & 0xFF
        self.send(CmdId.DRIVE_SESSION, encode(msg, fv=fv)[1])

    def status(self, state: int, fault_flags: int = 0, clear_refusal: int = 0) -> bytes | None:
        """DriveStatus (nothing before the controller's session is known)."""
        from protocol.codec import PROTOCOL_VERSION, CmdId, DriveStatus, encode_drive_status

        n = self.rx.take_n(CmdId.DRIVE_STATUS)
        if n is None:
            return None
        msg = DriveStatus(n & 0xFF, PROTOCOL_VERSION, self.rx.own_s & 0xFF, state, fault_flags, 0, clear_refusal)
        data = encode_drive_status(msg, fv=self.rx.fv(n))
        self.send(CmdId.DRIVE_STATUS, data)
        return data

    def heartbeat(self, state: int) -> None:
        """The status period: DriveSession, DriveStatus, then (what a drive sends at 1 Hz) its
        DriveIdentity and DriveConstants for the paper-a robot."""
        self.announce()
        self.status(state)
        self.identity()

    def identity(self, counts_per_rev: int | None = None) -> None:
        from protocol.codec import CmdId, DriveConstants, DriveIdentity, encode

        if self.rx.peer_s == 0:
            return
        sc = load_scenario("paper-a")
        cpr = int(sc.drive.encoder_cpr) if counts_per_rev is None else counts_per_rev
        for cmd, msg in ((CmdId.DRIVE_IDENTITY, DriveIdentity(0, PROTOCOL_VERSION, 0x0400, 0, 50)),
                         (CmdId.DRIVE_CONSTANTS, DriveConstants(0, cpr, round(sc.drive.supply_v * 1000.0)))):
            n = self.rx.take_n(cmd)
            assert n is not None
            self.send(cmd, encode(msg._replace(counter=n & 0xFF), fv=self.rx.fv(n))[1])

    def feedback(self, n: int, enc_r: int, enc_l: int) -> bytes:
        from protocol.codec import CmdId, EncoderFeedback, encode_encoder_feedback

        data = encode_encoder_feedback(EncoderFeedback(n & 0xFFF, 0, enc_r, enc_l), fv=self.rx.fv(n))
        self.send(CmdId.ENCODER_FEEDBACK, data)
        return data

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float, *, every: Callable[[], Any] | None = None) -> Any:
        """The next accepted message m with pred(m); `every()` is called every 20 ms."""
        import time

        t_end = time.monotonic() + timeout_s
        next_s = 0.0
        while time.monotonic() < t_end:
            if every is not None and time.monotonic() >= next_s:
                every()
                next_s = time.monotonic() + 0.02
            msg = self.bus.recv(timeout=0.02)
            if msg is None:
                continue
            data = bytes(msg.data[: msg.dlc])
            res = self.rx.classify(msg.arbitration_id, data)
            if res.message is None:
                self.rejected.append((msg.arbitration_id, data, res.status))
                continue
            self.frames.append((res.message, res))
            if res.reply:
                self.announce(reply=True)
            if pred(res.message):
                return res.message
        raise AssertionError(f"no matching frame from the C node within {timeout_s} s")


def _sealed_for(arb: int, data: bytes, s_sender: int, s_receiver: int) -> bool:
    """The frame's CRC verifies with some n (of its counter bits, below 2^16) and these sessions;
    a session frame's freshness count is always 0 (protocol.e2e session_fv)."""
    from protocol.codec import COUNTER_BITS, CmdId
    from protocol.crc16 import e2e_crc_v3

    crc = data[0] | data[1] << 8
    if arb & 0x1F in (CmdId.DRIVE_SESSION, CmdId.CONTROLLER_SESSION):
        return e2e_crc_v3(arb, data, 0, s_sender, s_receiver) == crc
    bits = COUNTER_BITS[arb & 0x1F]
    c = (data[2] | data[3] << 8) & ((1 << bits) - 1)
    return any(e2e_crc_v3(arb, data, n, s_sender, s_receiver) == crc for n in range(c, 1 << 16, 1 << bits))


def _start_node(tmp_path: Path, n_steps: int, *extra: str, mode: str = "lockstep") -> subprocess.Popen[str]:
    exe = c_node.ensure_built()
    c_node.write_setup(load_scenario("paper-a"), n_steps, tmp_path / "c_node_setup.txt")
    cmd = c_node.command(exe, channel="vcan0", mode=mode, out_dir=tmp_path, n_steps=n_steps,
                         extra=["--session", str(SESSION), "--feedback-timeout", "5", "--safe-stop-after", "8", *extra])
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_v3_frames_against_scripted_drive(tmp_path: Path) -> None:
    """The session handshake, 16-bit counts unwrapped across the wrap, replayed and repeated
    feedback rejected, a sample-count gap caught up, a frame beyond the freshness time bound
    rejected (its candidate n fails the CRC), a drive reboot (its hello) answered and
    re-based with an ENABLE naming the new pair's cmd_next."""
    from protocol.codec import (
        CmdId,
        ControllerHeartbeat,
        ControllerSession,
        DriveControl,
        DriveRequest,
        DriveState,
        WheelVoltageCmd,
    )
    from protocol.e2e import RxStatus

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 6, "--startup-timeout", "60")
    try:
        def is_enable(m: Any) -> bool:
            return isinstance(m, DriveControl) and m.request == DriveRequest.ENABLE

        def is_cmd(m: Any) -> bool:
            return isinstance(m, WheelVoltageCmd)

        ena = drive.wait_for(is_enable, 60.0, every=lambda: drive.heartbeat(DriveState.READY))
        assert isinstance(ena, DriveControl) and ena.cmd_next == 0
        assert drive.rx.peer_s == SESSION
        drive.status(DriveState.RUNNING)
        drive.feedback(0, 65530, 100)
        drive.wait_for(is_cmd, 10.0)
        old1 = drive.feedback(1, 65534, 98)
        drive.wait_for(is_cmd, 10.0)
        old2 = drive.feedback(2, 2, 96)  # right wheel wraps 2^16
        drive.wait_for(is_cmd, 10.0)
        drive.send(CmdId.ENCODER_FEEDBACK, old1)  # a late frame of the pair: STALE
        drive.send(CmdId.ENCODER_FEEDBACK, old2)  # repeated: REPEAT
        drive.feedback(5, 10, 90)  # n 3 and 4 lost: a gap of 3 periods
        drive.wait_for(is_cmd, 10.0)
        # 1,096 ahead a few ms after the last one (what a replay 3,000 frames old looks
        # like): inside the counter window, beyond the time bound: its candidate is the
        # older n with those bits, which the CRC refuses
        drive.feedback(5 + 1096, 10, 90)
        pre_reboot = len(drive.frames)
        drive.reboot(9)  # the drive reboots: its hello; every stream restarts at n 0
        ena2 = drive.wait_for(is_enable, 10.0, every=lambda: drive.heartbeat(DriveState.READY))
        assert isinstance(ena2, DriveControl) and ena2.cmd_next == 0
        # the C node answered the hello with a ControllerSession before anything else
        after = [m for m, _ in drive.frames[pre_reboot:]]
        assert isinstance(after[0], ControllerSession) and after[0].session == SESSION, after
        drive.status(DriveState.RUNNING)
        drive.feedback(0, 0, 0)  # new boot: re-based, no plausibility trip
        drive.wait_for(is_cmd, 10.0)
        drive.feedback(1, 5, 3)
        drive.wait_for(lambda m: isinstance(m, DriveControl) and m.request == DriveRequest.DISABLE, 10.0)
        # the heartbeat the node sends at its end (a run may be over before its 100 ms
        # schedule sends one)
        drive.wait_for(lambda m: isinstance(m, ControllerHeartbeat), 10.0)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 0, err
    hb = [m for m, _ in drive.frames if isinstance(m, ControllerHeartbeat)]
    assert hb and all(m.protocol_version == PROTOCOL_VERSION and m.session_low == SESSION for m in hb)
    # what the drives refused: only frames the C node sealed for the first drive session,
    # in flight at the reboot (a heartbeat, a HOLD command, a session frame)
    for arb, data, status in drive.rejected:
        assert status in (RxStatus.BAD_CRC, RxStatus.WRONG_SESSION), status
        assert _sealed_for(arb, data, SESSION, 7), (hex(arb), data.hex(), status)
    cols, stats = c_node.load_records(tmp_path)
    assert cols["enc_r"].tolist() == [65530, 65534, 65538, 65546, 65546, 65551]
    assert cols["enc_l"].tolist() == [100, 98, 96, 90, 90, 93]
    assert stats["rx"]["counter_stale"] == 1 and stats["rx"]["counter_repeat"] == 1
    assert stats["rx"]["bad_crc"] == 1  # the one beyond the time bound
    assert stats["rx"]["counter_skip"] == 1 and stats["rx"]["lost_frames"] == 2  # n 3, 4
    assert stats["drive_reboots"] == 1 and stats["rx"]["peer_reboots"] == 1
    assert stats["implausible_feedback"] == 0 and stats["end_reason"] == "completed"
    assert stats["session"] == SESSION and stats["drive_session"] == 9 and stats["reenables"] >= 1
    assert stats["session_renewals"] == 0


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_refuses_a_drive_built_for_another_robot(tmp_path: Path) -> None:
    """A drive announcing other DriveConstants (another encoder) is never enabled: the node
    names the field and both values and ends with drive_mismatch, exit 1."""
    from protocol.codec import DriveControl, DriveState

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 3, "--startup-timeout", "60")
    try:
        def every() -> None:
            drive.announce()
            drive.status(DriveState.READY)
            drive.identity(counts_per_rev=155_648)

        with pytest.raises(AssertionError, match="no matching frame"):
            drive.wait_for(lambda m: isinstance(m, DriveControl) and m.request == 1, 3.0, every=every)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 1 and "drive refused: its counts_per_rev 155648" in err, err
    _, stats = c_node.load_records(tmp_path)
    assert stats["end_reason"] == "drive_mismatch" and stats["steps"] == 0


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_leaves_a_hardware_fault_to_the_operator(tmp_path: Path) -> None:
    """A drive FAULT with OVERCURRENT: the C node sends no clear of its own; SIGUSR1 (the
    operator) sends one OPERATOR_CLEAR each; a refusal the drive reports is counted. A
    communication fault (WATCHDOG) is cleared on the node's own, at most --max-auto-clears
    times in the window; past that it too waits for the operator."""
    import signal

    from protocol.codec import (
        ClearRefusal,
        DriveControl,
        DriveRequest,
        DriveState,
        FaultFlag,
        WheelVoltageCmd,
    )

    def req(r: DriveRequest) -> Callable[[Any], bool]:
        return lambda m: isinstance(m, DriveControl) and m.request == r

    def is_clear(m: Any) -> bool:
        return isinstance(m, DriveControl) and m.request in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR)

    def no_clear_within(s: float, flags: int) -> None:
        with pytest.raises(AssertionError, match="no matching frame"):
            drive.wait_for(is_clear, s, every=lambda: drive.status(DriveState.FAULT, flags))

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 3, "--startup-timeout", "60", "--max-auto-clears", "2", "--auto-clear-window", "600")
    try:
        drive.wait_for(req(DriveRequest.ENABLE), 60.0, every=lambda: drive.heartbeat(DriveState.READY))
        drive.status(DriveState.RUNNING)
        drive.feedback(0, 0, 0)
        drive.wait_for(lambda m: isinstance(m, WheelVoltageCmd), 10.0)
        oc = int(FaultFlag.OVERCURRENT)
        no_clear_within(1.0, oc)
        proc.send_signal(signal.SIGUSR1)  # the operator, the cause still present
        drive.wait_for(req(DriveRequest.OPERATOR_CLEAR), 10.0, every=lambda: drive.status(DriveState.FAULT, oc))
        drive.status(DriveState.FAULT, oc, ClearRefusal.CAUSE_PRESENT)
        no_clear_within(0.5, oc)
        proc.send_signal(signal.SIGUSR1)  # the cause is gone now
        drive.wait_for(req(DriveRequest.OPERATOR_CLEAR), 10.0, every=lambda: drive.status(DriveState.FAULT, oc))
        drive.wait_for(req(DriveRequest.ENABLE), 10.0, every=lambda: drive.status(DriveState.READY))
        wd = int(FaultFlag.WATCHDOG)
        for _ in range(2):  # within the limit: cleared and re-enabled by the node itself
            drive.status(DriveState.RUNNING)
            drive.wait_for(req(DriveRequest.CLEAR_FAULT), 10.0, every=lambda: drive.status(DriveState.FAULT, wd))
            drive.wait_for(req(DriveRequest.ENABLE), 10.0, every=lambda: drive.status(DriveState.READY))
        drive.status(DriveState.RUNNING)
        no_clear_within(1.0, wd)  # the third: past the limit
        proc.send_signal(signal.SIGUSR1)
        drive.wait_for(req(DriveRequest.OPERATOR_CLEAR), 10.0, every=lambda: drive.status(DriveState.FAULT, wd))
        drive.wait_for(req(DriveRequest.ENABLE), 10.0, every=lambda: drive.status(DriveState.READY))
        drive.status(DriveState.RUNNING)
        drive.feedback(1, 1, 1)
        drive.wait_for(lambda m: isinstance(m, WheelVoltageCmd), 10.0)
        drive.feedback(2, 2, 2)
        drive.wait_for(req(DriveRequest.DISABLE), 10.0)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 0, err
    _, stats = c_node.load_records(tmp_path)
    assert (stats["drive_faults"], stats["hardware_faults"], stats["auto_clears"], stats["auto_clear_limit_hits"]) == (
        4, 1, 2, 1), stats
    assert stats["operator_requests"] == 3 and stats["clear_refusals"] == 1, stats


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_renews_its_session_after_an_outage_the_counter_cannot_size(tmp_path: Path) -> None:
    """Realtime: a feedback outage longer than --ambiguous-outage: the C node renews its
    session (S + 1, a ControllerSession folded with the drive's at once), the drive learns it
    as a new controller session (FAULT), the node clears and re-enables it (cmd_next 0 of the
    new pair) and sizes the gap to the new pair's first feedback by the time."""
    import time

    from protocol.codec import (
        CmdId,
        ControllerSession,
        DriveControl,
        DriveRequest,
        DriveState,
        WheelVoltageCmd,
        frame_id,
    )
    from protocol.e2e import RxStatus

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 4, "--startup-timeout", "60", "--feedback-timeout", "0.2", "--ambiguous-outage",
                       "1.0", "--safe-stop-after", "30", mode="realtime")
    try:
        def req(r: int) -> Callable[[Any], bool]:
            return lambda m: isinstance(m, DriveControl) and m.request == r

        drive.wait_for(req(DriveRequest.ENABLE), 60.0, every=lambda: drive.heartbeat(DriveState.READY))
        drive.status(DriveState.RUNNING)
        drive.feedback(0, 100, 100)
        drive.wait_for(lambda m: isinstance(m, WheelVoltageCmd), 10.0)
        drive.feedback(1, 101, 101)
        drive.wait_for(lambda m: isinstance(m, WheelVoltageCmd), 10.0)
        t_out = time.monotonic()
        renewed = drive.wait_for(lambda m: isinstance(m, ControllerSession) and m.session == SESSION + 1, 30.0)
        assert time.monotonic() - t_out >= 1.0 and isinstance(renewed, ControllerSession)
        res = drive.frames[-1][1]
        assert res.new_session and drive.rx.peer_s == SESSION + 1
        drive.wait_for(req(DriveRequest.CLEAR_FAULT), 10.0, every=lambda: drive.heartbeat(DriveState.FAULT))
        ena = drive.wait_for(req(DriveRequest.ENABLE), 10.0, every=lambda: drive.heartbeat(DriveState.READY))
        # cmd_next names the n of the node's next command in the new pair (HOLD commands may
        # have gone out before it): resynced to it as the drive does, that command is OK
        assert isinstance(ena, DriveControl)
        drive.rx.resync_to(frame_id(1, CmdId.WHEEL_VOLTAGE_CMD), ena.cmd_next)
        drive.status(DriveState.RUNNING)
        drive.feedback(0, 102, 102)  # the new pair's first feedback
        drive.wait_for(lambda m: isinstance(m, WheelVoltageCmd), 10.0)
        first = drive.frames[-1][1]
        assert first.n == ena.cmd_next and first.status == RxStatus.OK, (first, ena)
        drive.feedback(1, 103, 103)
        drive.wait_for(req(DriveRequest.DISABLE), 10.0)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 0, err
    _, stats = c_node.load_records(tmp_path)
    assert stats["session_renewals"] == 1 and stats["session"] == SESSION + 1 and stats["long_gaps"] == 1
    assert stats["last_long_gap_periods"] > 1000  # over 1 s at 1 kHz, by the watched time
    assert stats["drive_faults"] >= 1 and stats["end_reason"] == "completed"


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
@pytest.mark.parametrize("version", [1, 2])
def test_c_node_refuses_other_protocol_version(tmp_path: Path, version: int) -> None:
    """A drive on protocol 1 (CRC-8 in byte 0) or 2 (Profile 5 CRC, no sessions): its
    DriveStatus is told by the old CRC, the node refuses it by name and sends nothing but
    its session frames and heartbeats."""
    import json

    from protocol.codec import CmdId, DriveControl, DriveState
    from protocol.crc8 import e2e_crc
    from protocol.crc16 import e2e_crc16

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 5, "--startup-timeout", "30")
    counter = [0]

    def announce() -> None:
        data = bytearray(8)
        if version == 1:  # a protocol-1 DriveStatus: CRC-8 in byte 0
            data[1], data[2] = counter[0] & 0xF, int(DriveState.READY)
            data[0] = e2e_crc(0x21, data)
        else:  # a protocol-2 DriveStatus: version 2 in byte 3, the Profile 5 CRC
            data[2], data[3], data[4], data[5] = counter[0] & 0xFF, 2, 7, int(DriveState.READY)
            crc = e2e_crc16(0x21, data)
            data[0], data[1] = crc & 0xFF, crc >> 8
        counter[0] += 1
        drive.send(CmdId.DRIVE_STATUS, bytes(data))

    try:
        with pytest.raises(AssertionError):  # it never answers with a request
            drive.wait_for(lambda m: isinstance(m, DriveControl), 2.0, every=announce)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 1
    assert f"speaks ddmr protocol version {version}; this controller speaks version {PROTOCOL_VERSION}: refused" in err
    stats = json.loads((tmp_path / "controller_stats.json").read_text(encoding="utf-8"))
    assert stats["end_reason"] == "refused_version" and stats["peer_version"] == version
    assert stats["rx"]["wrong_version"] >= 3 and stats["steps"] == 0


# --- the host link and the parameter service (hil.param_service's rules, in C) ----------

TUNED = "sim/scenarios/examples/box-12v-tuned.toml"  # gains, supply and robot unlike paper-a's


def test_setup_file_factory_words_and_push_gains_config(tmp_path: Path) -> None:
    """push_gains: the node boots on the factory set (FM_CONFIG_PAPER's words) and waits."""
    from firmware.cbind import config_words
    from hil.runner import factory_config

    path = tmp_path / "setup.txt"
    c_node.write_setup(load_scenario(TUNED), 10, path, factory_params=True)
    assert path.read_text().splitlines()[0].split() == [str(w) for w in config_words(factory_config())]
    HilRunConfig(controller="c-node", bus="socketcan", push_gains=True).validate()  # no ConfigError


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_host_link_answers_as_the_param_service(tmp_path: Path) -> None:
    """No drive on the bus (the node waits in its start-up): a real HostLink on vcan0 reads the
    set, gets every refusal with its value as hil.param_service answers it, pushes the tuned
    scenario's set and sees its signature in ControllerStatus; a replayed request is counted,
    not executed; the stats file carries the Python node's keys."""
    import signal
    import time

    import can
    from paramcases import check_refusals

    from firmware_model.params import PARAM_IDS, config_to_words, params_crc
    from hil.bus import host_filters
    from hil.host_link import HostLink
    from protocol.codec import (
        CmdId,
        ControllerState,
        ParamOp,
        ParamRequest,
        encode_param_request,
        frame_id,
    )

    proc = _start_node(tmp_path, 3, "--startup-timeout", "60")
    bus = can.Bus(interface="socketcan", channel="vcan0", can_filters=host_filters())
    try:
        link = HostLink(bus)
        link.connect(timeout_s=20.0)
        active = config_to_words(fixed_config(load_scenario("paper-a")))
        assert link.read_all() == active
        assert link.discard() == params_crc(active)
        check_refusals(link, active)
        # the tuned scenario's set: pushed, committed (the drive is not running), reported
        want = config_to_words(fixed_config(load_scenario(TUNED)))
        res = link.push(want)
        assert res.signature == params_crc(want) and res.written > 0
        link.status = None
        t_end = time.monotonic() + 10.0
        while (link.status is None or link.status.param_signature != params_crc(want)) and time.monotonic() < t_end:
            link._poll(0.05)
        assert link.status is not None and link.status.param_signature == params_crc(want)
        assert link.status.state == ControllerState.INIT and link.status.cfg_err == 0
        # a replay of a request frame (same counter, same CRC): counted, not executed
        n = link.rx.take_n(CmdId.PARAM_REQUEST)
        assert n is not None
        frame = encode_param_request(ParamRequest(n & 0xF, int(ParamOp.WRITE), PARAM_IDS["k1_q21"], 12345),
                                     fv=link.rx.fv(n))
        for _ in range(2):
            bus.send(can.Message(arbitration_id=frame_id(1, CmdId.PARAM_REQUEST), data=frame, is_extended_id=False))
        time.sleep(0.3)
        requests = link.requests
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        bus.shutdown()
    assert proc.returncode == 1, err
    _, stats = c_node.load_records(tmp_path)
    ps = stats["params"]
    assert stats["param_signature"] == ps["signature"] == params_crc(want)
    assert ps["commits"] == 1 and ps["cfg_err"] == 0  # the refused commit's code 3, cleared by the good one
    assert ps["requests"] == requests + 1  # the replayed frame once
    # paramcases.check_refusals: 2 OUT_OF_RANGE, UNKNOWN_ID (READ), UNKNOWN_ID (WRITE), BAD_OP,
    # CRC_MISMATCH, REFUSED
    assert ps["refused"] == 7 and ps["writes"] == 2 + res.written + 1
    hr = stats["host_rx"]
    assert hr["counter_repeat"] == 1 and hr["ok"] >= ps["requests"] and hr["bad_crc"] == 0
    assert set(hr) == set(stats["rx"]) and stats["host_sessions"] == 1  # one host, learnt once


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_await_params_waits_for_a_commit(tmp_path: Path) -> None:
    """--await-params 1 and no host: a READY drive with the right identity is never enabled;
    the start-up timeout says why."""
    from protocol.codec import DriveControl, DriveState

    drive = _ScriptedDrive(session=7)
    proc = _start_node(tmp_path, 3, "--startup-timeout", "3", "--await-params", "1")
    try:
        def every() -> None:
            drive.heartbeat(DriveState.READY)

        with pytest.raises(AssertionError, match="no matching frame"):
            drive.wait_for(lambda m: isinstance(m, DriveControl) and m.request == 1, 2.5, every=every)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        drive.close()
    assert proc.returncode == 1 and "waits for a host's parameter commit (await_params)" in err, err
    _, stats = c_node.load_records(tmp_path)
    assert stats["params"]["commits"] == 0 and stats["steps"] == 0


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
def test_c_node_runs_on_gains_pushed_over_can(tmp_path: Path) -> None:
    """`--push-gains` with the C node: it boots on the factory set, the host pushes the tuned
    scenario's words and commits them before ENABLE, and the run matches the Python model
    on the scenario's own gains."""
    from firmware_model.params import config_to_words, params_crc

    t = NodeTimeouts(watchdog_timeout_s=10.0, controller_lost_timeout_s=20.0, feedback_timeout_s=5.0,
                     safe_stop_after_s=8.0)
    res = run_hil(HilRunConfig(scenario=TUNED, bus="socketcan", channel="vcan0", mode="lockstep", duration_s=0.5,
                               controller="c-node", out_dir=tmp_path, timeouts=t, push_gains=True))
    s = res.summary
    assert s["complete"] is True, s.get("end_reason")
    assert s["gains_pushed"] is True and s["param_push"]["written"] > 0
    assert s["param_signature"] == params_crc(config_to_words(fixed_config(load_scenario(TUNED))))
    assert s["matches_inprocess"] is True, s.get("first_mismatch_step")
    cs = s["controller_stats"]
    assert cs["params"]["commits"] == 1 and cs["host_rx"]["bad_crc"] == 0

"""Interop with software nobody here wrote: Debian's can-utils (candump, cansend, cangen)
and cantools' own CLI, against real HIL runs over SocketCAN vcan0 (node processes).

- `candump -L vcan0` records a lockstep run; `cantools decode` with the shipped DBC
  decodes every captured frame, and the capture is frame for frame the run's bus.log
  (the decoded voltages too, and they are the ones the controller sent).
- `cansend` injects a bad-CRC, a wrong-DLC and a repeated-counter WheelVoltageCmd in the
  middle of a lockstep run: the drive rejects and counts each (summary and its own
  DriveStatus on the wire), the loop completes, and nothing from them is applied: the
  injected voltages (+/-12.345 V) never appear in what the drive held, and the run is
  still bit-identical to the in-process run that had no injection.
- `cangen -g 0` floods vcan0 with another node's ID during a realtime run: the loop
  completes, the kernel filters keep every flood frame away from both nodes, and the
  summary's loss figures are present and add up.

Sized for Python under QEMU TCG (~15x slower than a host): lockstep runs of 100 steps,
the realtime run at 200 Hz (tests/hil/data/vm-200hz.toml). Marked vcan: skipped where
vcan0 is down (`ddmr vcan run -- python -m pytest -m vcan`)."""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from hil.bus import open_bus, vcan_is_up
from hil.runner import HilResult, HilRunConfig, run_hil
from protocol import DBC_PATH
from protocol.codec import (
    CmdId,
    WheelVoltageCmd,
    decode_wheel_voltage_cmd,
    encode_wheel_voltage_cmd,
    frame_id,
)
from protocol.params import NodeTimeouts

CAN_UTILS = ("candump", "cansend", "cangen")
pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up (`ddmr vcan run -- python -m pytest -m vcan`)"),
    pytest.mark.skipif(
        any(shutil.which(p) is None for p in CAN_UTILS), reason="can-utils missing (apt-get install can-utils)"
    ),
]

CHANNEL = "vcan0"
DATA_DIR = Path(__file__).resolve().parent / "data"
VM_SCENARIO = DATA_DIR / "vm-200hz.toml"  # paper-a at a 200 Hz inner rate
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)
ID_STATUS = frame_id(1, CmdId.DRIVE_STATUS)
ID_DSESSION = frame_id(1, CmdId.DRIVE_SESSION)
ID_CSESSION = frame_id(1, CmdId.CONTROLLER_SESSION)
FLOOD_ID = frame_id(2, CmdId.WHEEL_VOLTAGE_CMD)  # another robot's drive command: foreign here
INJECTED_MV = 12_345  # +/-12.345 V: a value the controller never commands in these runs
LOCKSTEP_S = 0.1  # paper-a at 1 kHz: 100 steps (~10 s of run under emulation)
REALTIME_S = 0.5  # vm-200hz: 100 steps
WAIT_S = 180.0  # upper bound on any wait for the node processes (Python under QEMU)
MARKER_ID = 0x7FF  # candump readiness probe (sent before the run; not a protocol ID)
_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]{3,8})#([0-9A-Fa-f]*)")
_VOLTS = re.compile(r"u_r: (-?[0-9.]+) V, u_l: (-?[0-9.]+) V")


def parse_candump_timed(text: str) -> list[tuple[float, int, bytes]]:
    """(kernel timestamp [s], arbitration id, data) of every line of a candump -L /
    python-can .log file."""
    out = []
    for line in text.splitlines():
        m = _LINE.match(line)
        assert m is not None, f"not a candump -L line: {line!r}"
        out.append((float(m.group(1)), int(m.group(3), 16), bytes.fromhex(m.group(4))))
    return out


def parse_candump(text: str) -> list[tuple[int, bytes]]:
    """(arbitration id, data) of every line of a candump -L / python-can .log file."""
    return [(fid, data) for _, fid, data in parse_candump_timed(text)]


def by_id(frames: list[tuple[float, int, bytes]]) -> dict[int, list[tuple[float, bytes]]]:
    out: dict[int, list[tuple[float, bytes]]] = {}
    for t, fid, data in frames:
        out.setdefault(fid, []).append((t, data))
    return out


def cantools_decode(text: str) -> list[str]:
    """`python -m cantools decode --single-line <shipped DBC>` over candump text."""
    res = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
        input=text, capture_output=True, text=True, check=True, timeout=WAIT_S,
    )
    return res.stdout.splitlines()


def decoded_volts(lines: list[str]) -> list[tuple[float, float]]:
    out = []
    for line in lines:
        if ":: WheelVoltageCmd(" in line:
            m = _VOLTS.search(line)
            assert m is not None, line
            out.append((float(m.group(1)), float(m.group(2))))
    return out


@contextlib.contextmanager
def candump(path: Path) -> Iterator[None]:
    """`candump -L vcan0 > path` for the duration of the block; returns once candump is
    provably receiving (a probe frame on MARKER_ID shows up in its output)."""
    with open(path, "wb") as out, open_bus("socketcan", CHANNEL)[0] as probe:
        proc = subprocess.Popen(["candump", "-L", CHANNEL], stdout=out, stderr=subprocess.PIPE)
        try:
            t_end = time.monotonic() + WAIT_S
            while b"#" not in path.read_bytes():
                assert proc.poll() is None, proc.stderr.read() if proc.stderr else b""
                assert time.monotonic() < t_end, "candump never showed the probe frame"
                probe.send(can.Message(arbitration_id=MARKER_ID, data=b"ddmr-rdy", is_extended_id=False))
                time.sleep(0.2)
            yield
        finally:
            proc.send_signal(signal.SIGINT)  # candump flushes and exits on SIGINT
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stderr is not None:
                proc.stderr.close()


def strip_probes(frames: list[tuple[float, int, bytes]]) -> list[tuple[float, int, bytes]]:
    """Drop the readiness probes, checking they all came before the run's first frame."""
    n = 0
    while n < len(frames) and frames[n][1:] == (MARKER_ID, b"ddmr-rdy"):
        n += 1
    assert n >= 1 and all(f[1] != MARKER_ID for f in frames[n:])
    return frames[n:]


class RunInThread:
    """run_hil in a background thread (the node processes are its children), so the test
    can act on the bus while the run is going."""

    def __init__(self, cfg: HilRunConfig) -> None:
        self.result: HilResult | None = None
        self.error: BaseException | None = None
        self._t = threading.Thread(target=self._body, args=(cfg,), daemon=True)
        self._t.start()

    def _body(self, cfg: HilRunConfig) -> None:
        try:
            self.result = run_hil(cfg)
        except BaseException as exc:
            self.error = exc

    def alive(self) -> bool:
        return self._t.is_alive()

    def join(self) -> HilResult:
        self._t.join(timeout=WAIT_S)
        assert not self._t.is_alive(), "the HIL run did not finish"
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result


def note_session(msg: can.Message, sessions: dict[int, int] | None) -> None:
    """The session a DriveSession / ControllerSession frame announces, by its ID."""
    if sessions is not None and msg.arbitration_id in (ID_DSESSION, ID_CSESSION) and msg.dlc == 8:
        sessions[msg.arbitration_id] = int.from_bytes(bytes(msg.data[4:8]), "little")


def wait_for_commands(
    watcher: can.BusABC, run: RunInThread, n: int, sessions: dict[int, int] | None = None
) -> list[WheelVoltageCmd]:
    """The first n WheelVoltageCmd frames of the run, as the watcher bus saw them (and the
    sessions the session frames on it announced, into `sessions`)."""
    got: list[WheelVoltageCmd] = []
    t_end = time.monotonic() + WAIT_S
    while len(got) < n:
        assert run.alive() or run.error is None, run.error
        assert time.monotonic() < t_end, f"saw {len(got)} of {n} commands"
        msg = watcher.recv(timeout=0.5)
        if msg is None:
            continue
        note_session(msg, sessions)
        if msg.arbitration_id == ID_CMD and msg.dlc == 8:
            got.append(decode_wheel_voltage_cmd(bytes(msg.data)))
    return got


def find_node_pid(out_dir: Path, role: str) -> int:
    """PID of the run's node process (its command line names <out_dir>/<role>.npz)."""
    needle = str(out_dir / f"{role}.npz").encode()
    t_end = time.monotonic() + WAIT_S
    while time.monotonic() < t_end:
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    argv = (entry / "cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                if needle in argv and role.encode() in argv:
                    return int(entry.name)
        time.sleep(0.05)
    raise AssertionError(f"no {role} process for {out_dir}")


def wait_stopped(pid: int) -> None:
    t_end = time.monotonic() + 30.0
    while Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("T", "t"):
        assert time.monotonic() < t_end, f"process {pid} did not stop"
        time.sleep(0.01)


def cansend(arbitration_id: int, data: bytes) -> str:
    frame = f"{arbitration_id:03X}#{data.hex().upper()}"
    subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=WAIT_S)
    return frame


def generous_lockstep_timeouts() -> NodeTimeouts:
    """The injection test pauses the controller process (SIGSTOP) for a second or two:
    no node may time out meanwhile, or the run would legitimately differ."""
    return NodeTimeouts(watchdog_timeout_s=120.0, controller_lost_timeout_s=120.0, feedback_timeout_s=60.0, safe_stop_after_s=120.0)


# --- candump + cantools decode --------------------------------------------------------


def test_candump_capture_of_a_lockstep_run_decodes_and_matches_the_run_log(tmp_path: Path) -> None:
    capture = tmp_path / "candump.log"
    out = tmp_path / "run"
    t0 = time.perf_counter()
    with candump(capture):
        # no in-process reference: what is compared here is the capture with the run's own files
        res = run_hil(HilRunConfig(
            scenario="paper-a", bus="socketcan", mode="lockstep", duration_s=LOCKSTEP_S, out_dir=out,
            inprocess_reference=False,
        ))
    s = res.summary
    n = round(LOCKSTEP_S * 1000)
    assert s["bus"] == "socketcan" and s["complete"] is True and s["steps"] == n

    captured = strip_probes(parse_candump_timed(capture.read_text()))
    run_log = (out / "bus.log").read_text()
    logged = parse_candump_timed(run_log)
    # candump saw exactly what the runner's own sniffer saw: the same frames, per ID in the
    # same order, each with the same kernel receive timestamp (printed to 1 us by both).
    # Not one global order: SocketCAN delivers a frame to its receivers one after another,
    # so a node can answer before a later receiver got the frame it answered (seen here:
    # command k before feedback k in one of the two files, 2 ms apart under TCG).
    assert len(captured) == s["frames_logged"] == s["frames_sent"]
    cap_ids, log_ids = by_id(captured), by_id(logged)
    assert sorted(cap_ids) == sorted(log_ids)
    for fid in cap_ids:
        assert [d for _, d in cap_ids[fid]] == [d for _, d in log_ids[fid]], hex(fid)
        dt = np.array([t for t, _ in cap_ids[fid]]) - np.array([t for t, _ in log_ids[fid]])
        assert np.max(np.abs(dt)) <= 2e-6, (hex(fid), dt)
    assert len(cap_ids[ID_CMD]) == n

    # decode candump's own lines, not a rewrite of them: strip only the probe lines
    raw_lines = [ln for ln in capture.read_text().splitlines() if not ln.split()[2].startswith(f"{MARKER_ID:03X}#")]
    assert len(raw_lines) == len(captured)
    # one cantools process for both files (its start-up costs seconds under emulation)
    t1 = time.perf_counter()
    both = cantools_decode("\n".join(raw_lines) + "\n" + run_log)
    t_decode = time.perf_counter() - t1
    assert len(both) == len(captured) + len(logged)
    decoded, decoded_log = both[: len(captured)], both[len(captured) :]
    names = {m.name for m in cantools.database.load_file(str(DBC_PATH)).messages}  # type: ignore[union-attr]
    for line in decoded:
        assert " :: " in line, line
        assert line.split(" :: ", 1)[1].split("(", 1)[0] in names, line  # no "Unknown frame id", no "Wrong data size"

    volts_capture = decoded_volts(decoded)
    volts_log = decoded_volts(decoded_log)
    assert len(volts_capture) == n and volts_capture == volts_log
    with np.load(out / "trajectory.npz") as traj:
        sent = np.column_stack([traj["u_r_v"], traj["u_l_v"]])
    assert np.allclose(np.asarray(volts_capture), sent, rtol=0.0, atol=5e-7)
    print(
        f"\ncandump captured {len(captured)} frames of a {n}-step lockstep run; all decode; voltages match "
        f"(candump + run {t1 - t0:.1f} s, run wall {s['wall_time_s']:.1f} s, cantools decode {t_decode:.1f} s)"
    )


# --- cansend: bad CRC, wrong DLC, repeated counter --------------------------------------


def test_cansend_injected_bad_frames_are_rejected_counted_and_never_applied(tmp_path: Path) -> None:
    n = round(LOCKSTEP_S * 1000)
    cfg = HilRunConfig(
        scenario="paper-a", bus="socketcan", mode="lockstep", duration_s=LOCKSTEP_S, out_dir=tmp_path,
        timeouts=generous_lockstep_timeouts(),
    )
    watcher, _ = open_bus("socketcan", CHANNEL, can_filters=[
        {"can_id": fid, "can_mask": 0x7FF, "extended": False} for fid in (ID_CMD, ID_DSESSION, ID_CSESSION)
    ])
    sessions: dict[int, int] = {}
    pid: int | None = None
    stopped = False
    injected: dict[str, str] = {}
    try:
        run = RunInThread(cfg)
        pid = find_node_pid(tmp_path, "controller")
        last = wait_for_commands(watcher, run, 5, sessions)[-1]  # the loop is running
        # Pause the controller so the stale counter is deterministic: while it is stopped
        # no new command follows, so the drive's last accepted counter is the last one on
        # the bus and a frame with that counter is a REPEAT (delta 0), never a SKIP.
        os.kill(pid, signal.SIGSTOP)
        stopped = True
        wait_stopped(pid)
        # the commands sent before it stopped (until none for 0.5 s: the drive's session
        # frames go on at 10 Hz meanwhile)
        quiet_until = time.monotonic() + 0.5
        while (left := quiet_until - time.monotonic()) > 0 and (msg := watcher.recv(timeout=left)) is not None:
            note_session(msg, sessions)
            if msg.arbitration_id == ID_CMD:
                last = decode_wheel_voltage_cmd(bytes(msg.data))
                quiet_until = time.monotonic() + 0.5
        last_counter = last.counter
        # protocol v3: a frame the drive can check is sealed with its n and both sessions (a
        # 100-step run never wraps the 12-bit counter: n is the counter)
        sc, sd = sessions[ID_CSESSION], sessions[ID_DSESSION]
        nxt = (last_counter + 1) % 4096
        poison = WheelVoltageCmd(nxt, True, 0, INJECTED_MV, -INJECTED_MV)
        good_next = bytearray(encode_wheel_voltage_cmd(poison, fv=(nxt, sc, sd)))
        bad_crc = bytes([good_next[0] ^ 0x5A]) + bytes(good_next[1:])  # the next counter, a wrong CRC
        injected["bad_crc"] = cansend(ID_CMD, bad_crc)
        injected["wrong_dlc"] = cansend(ID_CMD, bytes(good_next[:7]))  # 7 bytes
        repeat = encode_wheel_voltage_cmd(
            WheelVoltageCmd(last_counter, True, 0, INJECTED_MV, -INJECTED_MV), fv=(last_counter, sc, sd)
        )
        injected["repeat"] = cansend(ID_CMD, repeat)  # valid CRC, n of the last applied command
        time.sleep(0.5)  # let the drive take them while the controller is still paused
        os.kill(pid, signal.SIGCONT)
        stopped = False
        res = run.join()
    finally:
        if stopped and pid is not None:
            os.kill(pid, signal.SIGCONT)
        watcher.shutdown()

    s = res.summary
    # the loop continued to the end, and identically to the in-process run without injection
    assert s["complete"] is True and s["steps"] == n and s["end_reason"] == "completed"
    assert s["matches_inprocess"] is True, s["first_mismatch_step"]
    prx, crx = s["plant_stats"]["rx"], s["controller_stats"]["rx"]
    # each one rejected and counted once, for its own reason
    assert (prx["bad_crc"], prx["wrong_dlc"], prx["counter_repeat"]) == (1, 1, 1)
    assert prx["counter_stale"] == prx["counter_skip"] == prx["unknown_id"] == prx["not_data"] == 0
    assert (s["crc_errors"], s["dlc_errors"], s["counter_errors"], s["timeouts"]) == (1, 1, 1, 0)
    assert crx["rejected"] == 0 and s["controller_stats"]["fb_timeouts"] == 0
    assert s["plant_stats"]["commands_applied"] == n  # the controller's n commands, nothing else

    # nothing from them was applied: the drive held exactly the controller's commands, one
    # period late, and never the injected +/-12.345 V
    with np.load(tmp_path / "plant.npz") as p, np.load(tmp_path / "controller.npz") as c:
        held = np.column_stack([p["u_r_held_mv"], p["u_l_held_mv"]])
        sent = np.column_stack([c["u_r_mv"], c["u_l_mv"]])
    assert held.shape == (n + 1, 2) and np.array_equal(held[1:], sent)
    assert not np.any(np.abs(held) == INJECTED_MV) and not np.any(np.abs(sent) == INJECTED_MV)

    # the injected frames are on the run's log, during the run (between its commands)
    frames = parse_candump((tmp_path / "bus.log").read_text())
    assert s["frames_logged"] == s["frames_sent"] + 3
    as_text = [f"{fid:03X}#{data.hex().upper()}" for fid, data in frames]
    where = [as_text.index(injected[k]) for k in ("bad_crc", "wrong_dlc", "repeat")]
    cmd_at = [i for i, (fid, data) in enumerate(frames) if fid == ID_CMD and len(data) == 8]
    assert where == sorted(where) and cmd_at[0] < where[0] and where[-1] < cmd_at[-1]
    # and the drive reported them itself: its last DriveDiagnostics carries the counts
    db = cantools.database.load_file(str(DBC_PATH))
    id_diag = frame_id(1, CmdId.DRIVE_DIAGNOSTICS)
    status = db.decode_message(id_diag, [d for fid, d in frames if fid == id_diag][-1], decode_choices=False)  # type: ignore[union-attr]
    assert (status["rx_crc_errors"], status["rx_dlc_errors"], status["rx_counter_errors"]) == (1, 1, 1)
    assert status["watchdog_trips"] == 0
    print(f"\ninjected {injected} after counter {last_counter}: drive rx {prx}")


# --- cangen: a foreign flood during a realtime run ------------------------------------


def _proc_can_tx_frames() -> int | None:
    """Frames transmitted on all CAN interfaces since boot (/proc/net/can/stats), if there."""
    try:
        text = Path("/proc/net/can/stats").read_text()
    except OSError:
        return None
    m = re.search(r"(\d+) transmitted frames", text)
    return int(m.group(1)) if m else None


_SO_TIMESTAMPNS = 35  # Linux asm-generic/socket.h; Python does not export it
_SO_RCVBUFFORCE = 33


def sample_flood(seconds: float) -> int:
    """Frames of FLOOD_ID that reached a fresh raw socket (filtered to that ID) within
    `seconds` of the first one, by the kernel's receive timestamps: the count does not
    depend on when this process gets the CPU (under TCG the nodes and cangen starve it;
    a wall-clock window here counted 21 frames of a full-rate flood)."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, struct.pack("=II", FLOOD_ID, 0x7FF | socket.CAN_EFF_FLAG))
        s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        try:  # room for the whole window even if this process sleeps through it
            s.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, 16 << 20)
        except PermissionError:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
        s.bind((CHANNEL,))
        t_first: float | None = None
        n = 0
        while select.select([s], [], [], WAIT_S)[0]:
            _, anc, _, _ = s.recvmsg(16, socket.CMSG_SPACE(16))
            stamps = [struct.unpack("@qq", d[:16]) for lvl, typ, d in anc
                      if lvl == socket.SOL_SOCKET and typ == _SO_TIMESTAMPNS]
            assert stamps, "no kernel receive timestamp on a CAN frame"
            t = stamps[0][0] + stamps[0][1] * 1e-9
            if t_first is None:
                t_first = t
            if t - t_first >= seconds:
                break
            n += 1
        return n


def test_cangen_flood_of_foreign_ids_during_a_realtime_run(tmp_path: Path) -> None:
    n = round(REALTIME_S * 200)
    cfg = HilRunConfig(
        scenario=str(VM_SCENARIO), bus="socketcan", mode="realtime", duration_s=REALTIME_S, out_dir=tmp_path,
        inprocess_reference=False,  # tracking is not what this test is about
    )
    watcher, _ = open_bus("socketcan", CHANNEL, can_filters=[{"can_id": ID_CMD, "can_mask": 0x7FF, "extended": False}])
    flood: subprocess.Popen[bytes] | None = None
    try:
        run = RunInThread(cfg)
        wait_for_commands(watcher, run, 1)  # the loop is closed: flood it from now on
        tx0 = _proc_can_tx_frames()
        t0 = time.monotonic()
        flood = subprocess.Popen(
            ["cangen", CHANNEL, "-g", "0", "-I", f"{FLOOD_ID:03X}", "-L", "8", "-D", "i"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )
        sampled = sample_flood(0.2)
        res = run.join()
        flood_alive = flood.poll() is None
        flood_s = time.monotonic() - t0
        tx1 = _proc_can_tx_frames()
    finally:
        if flood is not None:
            flood.terminate()
            flood.wait(timeout=30)
            if flood.stderr is not None:
                flood.stderr.close()
        watcher.shutdown()

    s = res.summary
    assert flood_alive, "cangen stopped before the run ended"
    assert sampled >= 100, f"the flood was not at full rate ({sampled} frames in 0.2 s)"
    # the loop kept running to the end and frames were exchanged
    assert s["complete"] is True and s["steps"] == n and s["end_reason"] == "completed"
    ps, cs = s["plant_stats"], s["controller_stats"]
    prx, crx = ps["rx"], cs["rx"]
    assert ps["commands_applied"] > 0 and crx["accepted"] >= n
    # the kernel filters kept every flood frame away from both nodes
    assert prx["unknown_id"] == crx["unknown_id"] == s["unknown_id_frames"] == 0
    # the report: present, and the numbers add up
    for k in ("deadline_misses", "plant_overruns", "timeouts", "safe_stops", "watchdog_trips",
              "counter_errors", "crc_errors", "dlc_errors", "frames_not_logged"):
        assert isinstance(s[k], int) and s[k] >= 0, (k, s[k])
    assert s["frames_sent"] == ps["frames_sent"] + cs["frames_sent"]
    assert s["frames_received"] == ps["frames_received"] + cs["frames_received"]
    assert prx["received"] == ps["frames_received"] and crx["received"] == cs["frames_received"]
    assert prx["accepted"] <= cs["frames_sent"] and crx["accepted"] <= ps["frames_sent"]
    assert s["counter_errors"] == sum(d[k] for d in (prx, crx) for k in ("counter_skip", "counter_repeat", "counter_stale"))
    assert s["crc_errors"] == s["dlc_errors"] == 0  # the flood is on another ID: nothing corrupt
    assert prx["lost_frames"] >= prx["counter_skip"] and crx["lost_frames"] >= crx["counter_skip"]
    assert s["frames_not_logged"] == s["frames_sent"] - s["frames_logged"]
    logged = parse_candump((tmp_path / "bus.log").read_text())
    assert len(logged) == s["frames_logged"] and all(fid != FLOOD_ID for fid, _ in logged)
    flood_frames = None if tx0 is None or tx1 is None else tx1 - tx0 - s["frames_sent"]
    report: dict[str, Any] = {k: s[k] for k in (
        "steps", "deadline_misses", "plant_overruns", "timeouts", "safe_stops", "watchdog_trips",
        "counter_errors", "frames_sent", "frames_logged", "frames_not_logged", "loop_period_p99_us",
    )}
    report.update(lost_frames_drive=prx["lost_frames"], lost_frames_controller=crx["lost_frames"])
    print(f"\ncangen flood ~{flood_frames} frames in {flood_s:.1f} s ({sampled} sampled in 0.2 s); run: {report}")

"""logtools.inspect / `ddmr log inspect` on real logs: a HIL run's bus.log (every frame valid),
the same log with bad frames injected (each one found, with its reason), candump -L text,
python-can's other formats, and unreadable input (one line, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import pytest

from common.errors import ConfigError, DdmrError
from hil.runner import HilRunConfig, run_hil
from logtools.inspect import InspectConfig, LogInspection, inspect_frames, inspect_log, read_frames
from protocol.codec import CmdId, frame_id

ID_FB = frame_id(1, CmdId.ENCODER_FEEDBACK)
ID_CMD = frame_id(1, CmdId.WHEEL_VOLTAGE_CMD)


@pytest.fixture(scope="module")
def hil_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("hil")
    s = run_hil(HilRunConfig(bus="virtual", mode="lockstep", duration_s=0.5, out_dir=out,
                             inprocess_reference=False)).summary
    assert s["complete"]
    return out / "bus.log", s


def _ddmr(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cli.main", *args], capture_output=True, text=True, timeout=120)


def test_a_hil_run_log_is_all_valid(hil_run: tuple[Path, dict[str, Any]]) -> None:
    log, s = hil_run
    r = inspect_log(log)
    assert r.frames == r.valid_frames == r.node_frames == s["frames_logged"] > 0
    assert (r.e2e_errors, r.counter_errors, r.unknown_id_frames, r.not_data_frames, r.lost_frames) == (0, 0, 0, 0, 0)
    assert r.findings == []
    assert r.messages["EncoderFeedback"]["frames"] == r.messages["WheelVoltageCmd"]["frames"] + 1  # t = 0 feedback
    # the drive's state as the log shows it (no DriveStatus before the handshake: the first is
    # READY), and the controller's requests
    assert [d["to"] for d in r.drive_transitions] == ["READY", "RUNNING", "READY"]
    # both sessions learnt from the handshake at the start; every data frame checked with them
    assert r.sessions["Drive"] > 0 and r.sessions["Controller"] > 0 and r.unchecked_frames == 0
    assert sorted(c["node"] for c in r.session_changes) == ["Controller", "Drive"]
    assert [q["request"] for q in r.requests] == ["ENABLE", "DISABLE"]
    assert r.latency_cmd_to_feedback.count == r.messages["WheelVoltageCmd"]["frames"]
    # decoded with the DBC: physical volts within the supply (the controller saturates there)
    from sim.scenario import load_scenario

    v = r.series["WheelVoltageCmd"]
    supply_v = load_scenario("paper-a").drive.supply_v
    assert v["u_r"].size == r.messages["WheelVoltageCmd"]["frames"] and 0 < abs(v["u_r"]).max() <= supply_v
    assert r.series["EncoderFeedback"]["enc_r"].max() < 1 << 24


def _frames(log: Path) -> list[can.Message]:
    with can.LogReader(str(log)) as reader:
        return list(reader)


def _write(frames: list[can.Message], path: Path) -> Path:
    with can.Logger(str(path)) as w:
        for m in frames:
            w.on_message_received(m)
    return path


def _copy(m: can.Message, **kw: Any) -> can.Message:
    d = dict(timestamp=m.timestamp, arbitration_id=m.arbitration_id, data=bytes(m.data), dlc=m.dlc,
             is_extended_id=m.is_extended_id, channel=m.channel, check=False)
    d.update(kw)
    return can.Message(**d)  # type: ignore[arg-type]


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_each_injected_bad_frame_is_found(hil_run: tuple[Path, dict[str, Any]], tmp_path: Path, suffix: str) -> None:
    log, _ = hil_run
    good = _frames(log)
    fb = [i for i, m in enumerate(good) if m.arbitration_id == ID_FB]
    out: list[can.Message] = []
    want: dict[int, str] = {}  # index in the new log -> status
    for i, m in enumerate(good):
        if i == fb[40]:  # one flipped data bit: the CRC-16 catches it
            flipped = bytearray(m.data)
            flipped[4] ^= 0x10
            want[len(out)] = "BAD_CRC"
            out.append(_copy(m, data=bytes(flipped)))
            continue
        if i == fb[80]:  # lost on the wire: the next feedback skips a counter value
            continue
        out.append(m)
        if i == fb[120]:  # delivered twice
            want[len(out)] = "REPEAT"
            out.append(_copy(m))
        if i == fb[160]:  # another node's frame, a foreign extended frame, a short frame
            want[len(out)] = "UNKNOWN_ID"
            out.append(_copy(m, arbitration_id=frame_id(2, CmdId.ENCODER_FEEDBACK)))
            want[len(out)] = "UNKNOWN_ID"
            out.append(_copy(m, arbitration_id=0x18FF0001, is_extended_id=True))
            want[len(out)] = "WRONG_DLC"
            out.append(_copy(m, data=bytes(m.data)[:7], dlc=7))
    # the feedback after a lost one and after the corrupted one (lost too, for the receiver)
    # skips a counter value: accepted, one frame counted lost
    for gone in (fb[40], fb[80]):
        want[next(j for j, m in enumerate(out) if m.arbitration_id == ID_FB and m.timestamp > good[gone].timestamp)] = "SKIP"
    r = inspect_log(_write(out, tmp_path / f"bad{suffix}"))
    found = {f["index"]: f["status"] for f in r.findings}
    assert found == want
    assert r.frames == len(out)
    assert (r.crc_errors, r.dlc_errors, r.e2e_errors) == (1, 1, 2)
    assert (r.counter_skips, r.counter_repeats, r.counter_stale, r.counter_errors, r.lost_frames) == (2, 1, 0, 3, 2)
    assert r.unknown_id_frames == 2 and r.node_frames == len(out) - 2  # neither foreign frame is node 1's
    assert r.valid_frames == len(good) - 2  # the lost frame and the corrupted one
    assert not r.clean


def test_a_log_that_starts_mid_pair_cannot_be_checked(hil_run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """The same run's log without its first 100 frames (the handshake): no session is ever
    learnt, so no data frame is checked, and the report says why."""
    from logtools.inspect import format_report

    log, _ = hil_run
    frames = _frames(log)[100:]
    r = inspect_log(_write(frames, tmp_path / "mid.log"))
    assert r.valid_frames == 0 and r.sessions == {"Drive": 0, "Controller": 0, "Host": 0} and r.session_changes == []
    data = sum(1 for m in frames if m.arbitration_id & 0x1F not in (CmdId.DRIVE_SESSION, CmdId.CONTROLLER_SESSION))
    assert r.unchecked_frames + r.wrong_version_frames == data and r.unchecked_frames > 0
    assert r.crc_errors == len(frames) - data  # the session frames fold a session never seen
    assert not r.clean
    assert "could not be CRC-checked" in format_report(r) and "mid-pair" in format_report(r)


def test_a_gap_and_an_outage_are_found(hil_run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    """Realtime-like timestamps (1 ms) with 5 feedback periods and then 80 ms missing."""
    from logtools.inspect import Frame

    log, _ = hil_run
    fbs = [m for m in _frames(log) if m.arbitration_id == ID_FB][:200]
    frames, t = [], 0.0
    for k, m in enumerate(fbs):
        t += 0.006 if k == 50 else 0.081 if k == 120 else 0.001
        frames.append(Frame(t_s=t, arbitration_id=m.arbitration_id, data=bytes(m.data), dlc=m.dlc))
    r = inspect_frames(frames, InspectConfig())
    assert [(g["periods_missed"], g["outage"]) for g in r.gaps] == [(5, False), (80, True)]
    assert (r.gap_count, r.outages) == (2, 1)
    assert r.messages["EncoderFeedback"]["cycle"]["p50_us"] == pytest.approx(1000.0)
    # the verdict names every failed check: the frames (no session frame in this cut, so
    # none could be CRC-checked) and the gaps, which no finding lists
    assert not r.clean and r.as_dict()["reasons"] == r.reasons
    assert len(r.reasons) == 2 and "unchecked 200" in r.reasons[0] and r.reasons[0].endswith("see findings")
    assert r.timing == "realtime" and "no DriveIdentity" in r.timing_reason
    assert r.reasons[1].startswith("2 cycle-time gaps (an interval over --gap-factor x its message's median period; "
                                   "1 of them outages): see gaps (timing realtime: no DriveIdentity in the log")


def test_candump_l_text_is_read(tmp_path: Path, hil_run: tuple[Path, dict[str, Any]]) -> None:
    """What `candump -L can0` prints: '(seconds) iface id#hexdata', no direction column."""
    log, _ = hil_run
    lines = [f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()}" for m in _frames(log)]
    p = tmp_path / "candump.log"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    r = inspect_log(p)
    assert r.frames == r.valid_frames == len(lines)


def test_cli_json_and_plots(hil_run: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    log, s = hil_run
    p = _ddmr("log", "inspect", str(log), "--json", "--out", str(tmp_path / "insp"))
    d = json.loads(p.stdout)
    for k in ("frames", "valid_frames", "e2e_errors", "counter_errors", "unknown_id_frames", "gaps"):
        assert k in d, k
    assert d["frames"] == d["valid_frames"] == s["frames_logged"]
    for name in ("voltages.png", "counts.png", "cycle_times.png", "inspect.json"):
        assert (tmp_path / "insp" / name).stat().st_size > 1000
    assert json.loads((tmp_path / "insp" / "inspect.json").read_text())["frames"] == d["frames"]
    # the tool's own clean lockstep log is clean: its drive announces the lockstep watchdog,
    # so the gaps a run without a fixed period has are listed, not findings
    assert d["timing"] == "lockstep" and "255 ms" in d["timing_reason"]
    assert p.returncode == 0 and d["clean"] and d["reasons"] == [], d["reasons"]
    # the same log taken as a realtime one counts them (when the loaded machine made any)
    q = _ddmr("log", "inspect", str(log), "--timing", "realtime")
    assert q.returncode == (1 if d["gap_count"] else 0) and "timing realtime (gaps are findings): --timing" in q.stdout


@pytest.mark.parametrize("content,suffix,needle", [
    (None, ".log", "an existing log file"),
    ("  can0  029   [8]  11 22 33 44 55 66 77 88\n", ".log", "candump -L"),
    ("(12.5) can0 02Z#GG\n", ".log", "cannot read it"),
    ("hello\n", ".txt", "ending in one of"),
])
def test_unreadable_input_is_one_line_and_exit_2(tmp_path: Path, content: str | None, suffix: str, needle: str) -> None:
    path = tmp_path / f"x{suffix}"
    if content is not None:
        path.write_text(content, encoding="utf-8")
    p = _ddmr("log", "inspect", str(path))
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and needle in p.stderr and "Traceback" not in p.stderr
    with pytest.raises(DdmrError):
        read_frames(path)


def test_bad_options_name_the_flag() -> None:
    with pytest.raises(ConfigError, match="--node-id"):
        InspectConfig(node_id=64).validate()
    p = _ddmr("log", "inspect", "x.log", "--gap-factor", "1")
    assert p.returncode == 2 and "--gap-factor" in p.stderr


def test_report_dict_is_json(hil_run: tuple[Path, dict[str, Any]]) -> None:
    r: LogInspection = inspect_log(hil_run[0])
    d = r.as_dict()
    assert "series" not in d and d["clean"] == r.clean
    json.dumps(d)


@pytest.mark.realtime
def test_a_gap_in_a_realtime_log_is_still_a_finding(tmp_path: Path) -> None:
    """A realtime run's own log with 30 ms taken out of the bus at its middle (every frame after
    it later by that much: a gap in every periodic stream, below the 50 ms outage): the drive
    announces the protocol's 50 ms watchdog, so the gap is a finding and the exit status 1."""
    s = run_hil(HilRunConfig(bus="virtual", mode="realtime", duration_s=0.4, out_dir=tmp_path / "rt",
                             inprocess_reference=False)).summary
    assert s["complete"]
    frames = _frames(tmp_path / "rt" / "bus.log")
    t_mid = frames[len(frames) // 2].timestamp
    gap_s = 0.030
    shifted = _write([_copy(m, timestamp=m.timestamp + (gap_s if m.timestamp > t_mid else 0.0)) for m in frames],
                     tmp_path / "gap.log")
    r = inspect_log(shifted)
    assert r.timing == "realtime" and "watchdog of 50 ms" in r.timing_reason
    fb_gaps = [g for g in r.gaps if g["message"] == "EncoderFeedback" and abs(g["t_s"] - (t_mid - frames[0].timestamp)) < 0.01]
    assert fb_gaps and fb_gaps[0]["duration_s"] >= gap_s and not fb_gaps[0]["outage"]
    assert not r.clean and any("cycle-time gaps" in why for why in r.reasons)
    assert _ddmr("log", "inspect", str(shifted)).returncode == 1
    # the same frames read as lockstep: the gap listed, not a finding
    lock = inspect_log(shifted, InspectConfig(timing="lockstep"))
    assert lock.gap_count == r.gap_count and not any("cycle-time gaps" in why for why in lock.reasons)

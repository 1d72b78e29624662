"""Nothing lost: kill a real `ddmr hil run` process mid-run and read what it left.

- SIGKILL (no handler runs): bus.log (candump) and the streamed time series parse up to
  the last flush; at most the final, partly written line is cut.
- SIGTERM and Ctrl-C (SIGINT): the run stops early and writes summary.json marked
  `complete: false`, with the steps it did run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

REPO = Path(__file__).resolve().parents[2]


def _start(out: Path) -> subprocess.Popen[bytes]:
    """A long lockstep run on the in-process virtual bus (20 s of robot time, ~5 s+ of wall)."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "cli.main", "hil", "run", "--bus", "virtual", "--scenario", "paper-a",
         "--duration", "60", "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
    )


def _wait_for_data(out: Path, proc: subprocess.Popen[bytes], *, min_bytes: int = 20_000, timeout_s: float = 60.0) -> None:
    """Until bus.log and the plant's streamed record have flushed something."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else "run ended early"
        log, plant = out / "bus.log", out / "plant.csv"
        if log.exists() and log.stat().st_size > min_bytes and plant.exists() and plant.stat().st_size > min_bytes:
            return
        time.sleep(0.1)
    proc.kill()
    pytest.fail("the run flushed nothing within the timeout")


def _parse_candump(path: Path) -> int:
    """Frames in a candump log; every complete line must parse, a cut last line may not."""
    text = path.read_text(encoding="ascii")
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]  # the line being written when the process died
    complete = path.with_suffix(".complete.log")
    complete.write_text("".join(f"{ln}\n" for ln in lines), encoding="ascii")
    n = 0
    for msg in can.LogReader(str(complete)):
        assert msg.dlc == 8 and not msg.is_extended_id
        n += 1
    assert n == len(lines)
    return n


def _parse_csv(path: Path) -> int:
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]
    header = lines[0].split(",")
    for ln in lines[1:]:
        vals = [float(v) for v in ln.split(",")]
        assert len(vals) == len(header) and all(math.isfinite(v) for v in vals)
    return len(lines) - 1


def test_sigkill_leaves_logs_that_parse_up_to_the_last_flush(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start(out)
    try:
        _wait_for_data(out, proc)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    frames = _parse_candump(out / "bus.log")
    plant_rows = _parse_csv(out / "plant.csv")
    assert frames > 100 and plant_rows > 100
    ctrl = out / "controller.csv"
    if ctrl.exists():
        _parse_csv(ctrl)
    # no summary of a completed run can exist: SIGKILL runs no handler
    s = out / "summary.json"
    assert not s.exists() or json.loads(s.read_text())["complete"] is False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_ctrl_c_write_an_incomplete_summary(tmp_path: Path, sig: signal.Signals) -> None:
    out = tmp_path / "run"
    proc = _start(out)
    try:
        _wait_for_data(out, proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert b"Traceback" not in err, err.decode()
    assert proc.returncode != 0  # an interrupted run is not a success
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["complete"] is False
    assert 0 < summary["steps"] < summary["steps_planned"]
    assert _parse_candump(out / "bus.log") > 100
    assert _parse_csv(out / "plant.csv") > 100

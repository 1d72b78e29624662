"""`ddmr hil run|plant|controller` as a user runs them: the real console script in a
subprocess for `run`, and the two single-node commands talking to each other."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from hil.bus import vcan_is_up

DDMR = [sys.executable, "-m", "cli.main"]
JSON_KEYS = (
    "bus", "mode", "rms_position_error_m", "frames_sent", "frames_received", "crc_errors",
    "counter_errors", "timeouts", "deadline_misses", "loop_period_p99_us", "latency_p99_us",
    "matches_inprocess", "mean_abs_du_v",
)


def ddmr(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*DDMR, *args], capture_output=True, text=True, timeout=600)


class TestHilRunCliVirtual:
    bus = "virtual"
    flags: tuple[str, ...] = ()

    def test_run_json_has_the_promised_fields(self, tmp_path: Path) -> None:
        res = ddmr("hil", "run", "--scenario", "paper-b", "--bus", self.bus, "--duration", "0.5",
                   "--out", str(tmp_path), "--json", *self.flags)
        assert res.returncode == 0, res.stderr
        out = json.loads(res.stdout)
        for k in JSON_KEYS:
            assert k in out, k
        assert out["bus"] == self.bus and out["mode"] == "lockstep"
        assert out["matches_inprocess"] is True
        assert out["mean_abs_du_v"] == out["metrics"]["mean_abs_du_v"] > 0.0
        assert f"bus {self.bus}" in res.stderr  # says which bus it chose
        assert (tmp_path / "bus.log").stat().st_size > 0

    def test_run_text_summary(self, tmp_path: Path) -> None:
        res = ddmr("hil", "run", "--bus", self.bus, "--duration", "0.3", "--out", str(tmp_path), *self.flags)
        assert res.returncode == 0, res.stderr
        assert "matches in-process fixed-wire run: True" in res.stdout
        assert "mean |du|" in res.stdout
        assert "kbit/s" in res.stdout and str(tmp_path) in res.stdout


def test_auto_bus_says_which_it_chose(tmp_path: Path) -> None:
    res = ddmr("hil", "run", "--duration", "0.2", "--out", str(tmp_path), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    expected = "socketcan" if vcan_is_up("vcan0") else "virtual"
    assert out["bus"] == expected
    assert f"bus {expected}" in res.stderr


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--scenario", "no-such-scenario"], "scenario = 'no-such-scenario' is invalid"),
        (["--duration", "-1"], "must be a positive"),
        (["--mode", "sometimes"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2_without_traceback(tmp_path: Path, args: list[str], needle: str) -> None:
    res = ddmr("hil", "run", "--bus", "virtual", "--out", str(tmp_path), *args)
    assert res.returncode == 2
    assert needle in res.stderr
    assert "Traceback" not in res.stderr


def test_socketcan_without_vcan_is_a_clear_error(tmp_path: Path) -> None:
    if vcan_is_up("vcan0"):
        pytest.skip("vcan0 is up here")
    res = ddmr("hil", "run", "--bus", "socketcan", "--out", str(tmp_path))
    assert res.returncode == 2
    assert "vcan0 is not usable" in res.stderr and "Traceback" not in res.stderr


def test_plant_and_controller_commands_talk_to_each_other(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The two single-node commands, each on its own bus of one shared channel."""
    vch = f"ddmr-test-{uuid.uuid4().hex[:10]}"
    rc: list[int] = []
    plant = threading.Thread(target=lambda: rc.append(main([
        "hil", "plant", "--bus", "virtual", "--virtual-channel", vch, "--duration", "60", "--exit-on-disable",
        "--record", str(tmp_path / "plant.npz"), "--stats", str(tmp_path / "plant.json"),
    ])))
    plant.start()
    try:
        crc = main([
            "hil", "controller", "--bus", "virtual", "--virtual-channel", vch, "--duration", "0.2",
            "--controller", "float", "--json", "--record", str(tmp_path / "controller.npz"),
        ])
    finally:
        plant.join(timeout=30)  # --exit-on-disable: the controller's DISABLE ends it
    assert crc == 0 and rc == [0]
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["steps"] == 200 and out["end_reason"] == "completed"
    stats = json.loads((tmp_path / "plant.json").read_text())
    # every command sent is applied: the 200 steps' and, where a stall on a loaded host
    # outlasted the lockstep feedback timeout (0.5 s), the HOLD re-sends of the last one
    assert stats["commands_applied"] == 200 + out["holds"]
    with np.load(tmp_path / "controller.npz") as z:
        assert z["k"].size == 200
    with np.load(tmp_path / "plant.npz") as z:
        assert z["t_s"].size == stats["commands_applied"] + 1  # t = 0 .. one period per command


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
class TestHilRunCliVcan(TestHilRunCliVirtual):
    bus = "socketcan"
    # the PNGs do not depend on the bus (tests/hil/test_plots_hil.py); matplotlib under the
    # VM's emulation costs ~20 s a run
    flags = ("--no-plots",)


def test_demo_runs_hil_and_compare(tmp_path: Path) -> None:
    res = ddmr("demo", "--duration", "0.5", "--out", str(tmp_path), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["hil"]["matches_inprocess"] is True and out["hil"]["mode"] == "lockstep"
    assert out["compare"]["scenario"] == "paper-a"
    assert Path(out["compare_report"]).is_file()
    assert (tmp_path / "hil" / "bus.log").is_file()
    text = ddmr("demo", "--duration", "0.3", "--out", str(tmp_path / "text"))
    assert text.returncode == 0, text.stderr
    assert "matches in-process fixed-wire run: True" in text.stdout and "fixed vs float" in text.stdout

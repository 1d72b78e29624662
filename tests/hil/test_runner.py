"""The HIL runner end to end: lockstep over the bus changes nothing (bit-identical to the
in-process run with the wire's quantisation), every logged frame decodes with the real
`cantools decode` and the shipped DBC, the run's files are complete, realtime runs and
reports its timing. Virtual bus (threads) here; the vcan subclass uses separate processes."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hil.bus import vcan_is_up
from hil.runner import HilRunConfig, compare_sequences, run_hil, run_inprocess
from protocol import DBC_PATH
from sim.closed_loop import simulate
from sim.controllers import make_controller
from sim.scenario import load_scenario

REQUIRED_KEYS = (
    "bus", "mode", "rms_position_error_m", "frames_sent", "frames_received", "crc_errors",
    "counter_errors", "timeouts", "deadline_misses", "loop_period_p99_us", "latency_p99_us",
)


class TestRunnerVirtual:
    bus = "virtual"
    lockstep_s = 1.5  # per scenario; the vcan subclass runs where Python may be ~13x slower
    realtime_s = 6.0

    def run(self, tmp_path: Path, **kw: object) -> dict[str, object]:
        cfg = HilRunConfig(bus=self.bus, out_dir=tmp_path, **kw)  # type: ignore[arg-type]
        return run_hil(cfg).summary

    @pytest.mark.parametrize("scenario", ["paper-a", "paper-b", "figure8"])
    def test_lockstep_matches_inprocess(self, tmp_path: Path, scenario: str) -> None:
        s = self.run(tmp_path, scenario=scenario, mode="lockstep", duration_s=self.lockstep_s)
        assert s["bus"] == self.bus
        assert s["steps"] == round(self.lockstep_s * 1000)
        why = {k: s.get(k) for k in ("first_mismatch_step", "crc_errors", "counter_errors", "timeouts", "end_reason",
                                     "implausible_frames", "safe_stops", "watchdog_trips", "plant_overruns",
                                     "controller_stats", "plant_stats")}
        assert s["matches_inprocess"] is True, why
        assert s["crc_errors"] == 0 and s["counter_errors"] == 0 and s["timeouts"] == 0
        assert s["rms_position_error_m"] == s["inprocess_rms_position_error_m"]

    def test_float_controller_lockstep_matches_too(self, tmp_path: Path) -> None:
        s = self.run(tmp_path, scenario="paper-a", controller="float", duration_s=self.lockstep_s / 2)
        assert s["controller"] == "float"
        assert s["matches_inprocess"] is True

    def test_every_logged_frame_decodes_with_cantools(self, tmp_path: Path) -> None:
        s = self.run(tmp_path, scenario="paper-a", duration_s=0.5)
        log = tmp_path / "bus.log"
        lines = log.read_text().splitlines()
        assert len(lines) == s["frames_logged"]
        # commands + feedback for every step, plus sessions, status, control and heartbeats
        assert len(lines) >= 2 * 500 + 3
        res = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
            input=log.read_text(), capture_output=True, text=True, check=True,
        )
        decoded = res.stdout.splitlines()
        assert len(decoded) == len(lines)
        names = {"WheelVoltageCmd", "EncoderFeedback", "DriveStatus", "DriveDiagnostics", "DriveControl",
                 "ControllerHeartbeat", "DriveSession", "ControllerSession", "DriveIdentity", "DriveConstants"}
        seen = set()
        for line in decoded:
            assert " :: " in line, line
            name = line.split(" :: ", 1)[1].split("(", 1)[0]
            assert name in names, line
            seen.add(name)
        # both nodes' session frames (the handshake, then 10 Hz) and the identity among them;
        # no host-link frame (no host on this bus: the host opens that link)
        assert seen == names
        # the decoded voltages are the ones the controller sent
        with np.load(tmp_path / "trajectory.npz") as traj:
            u_sent = traj["u_r_v"]
        u_logged = [
            float(line.split("u_r: ", 1)[1].split(" V", 1)[0]) for line in decoded if "WheelVoltageCmd(" in line
        ]
        assert len(u_logged) == 500 and s["frames_logged"] == s["frames_sent"]
        assert np.allclose(u_logged, u_sent, atol=5e-7)

    def test_run_writes_summary_and_trajectory(self, tmp_path: Path) -> None:
        s = self.run(tmp_path, scenario="paper-a", duration_s=0.3)
        on_disk = json.loads((tmp_path / "summary.json").read_text())
        for k in (*REQUIRED_KEYS, "matches_inprocess", "busload", "complete"):
            assert k in on_disk, k
        assert on_disk["complete"] is True
        assert on_disk["frames_sent"] == s["frames_sent"]
        header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
        assert {"t_s", "x_m", "y_m", "x_ref_m", "enc_r", "u_r_v"} <= set(header)
        with np.load(tmp_path / "trajectory.npz") as traj:
            assert traj["t_s"].size == 300
        # the nodes streamed their own records as they ran
        assert len((tmp_path / "controller.csv").read_text().splitlines()) == 1 + 300
        assert len((tmp_path / "plant.csv").read_text().splitlines()) >= 1 + 300
        loads = {b["bitrate_bps"]: b for b in on_disk["busload"]}
        assert loads[500_000]["load_worst_case_stuffing"] > loads[1_000_000]["load_worst_case_stuffing"] > 0

    @pytest.mark.realtime
    def test_stopped_run_writes_an_incomplete_summary(self, tmp_path: Path) -> None:
        stop = threading.Event()
        done = threading.Event()

        def stop_once_running() -> None:  # the controller's streamed record shows progress
            csv = tmp_path / "controller.csv"
            while not done.is_set():
                if csv.is_file() and len(csv.read_text().splitlines()) > 1:
                    stop.set()
                    return
                time.sleep(0.05)

        watcher = threading.Thread(target=stop_once_running, daemon=True)
        watcher.start()
        try:
            cfg = HilRunConfig(bus=self.bus, out_dir=tmp_path, mode="realtime", duration_s=30.0)
            s = run_hil(cfg, stop=stop).summary
        finally:
            done.set()
            watcher.join(timeout=5)
        on_disk = json.loads((tmp_path / "summary.json").read_text())
        assert on_disk["complete"] is False and s["end_reason"] == "stopped"
        assert 0 < on_disk["steps"] < on_disk["steps_planned"]

    @pytest.mark.realtime
    @pytest.mark.slow
    def test_realtime_runs_and_reports_timing(self, tmp_path: Path) -> None:
        s = self.run(tmp_path, scenario="paper-a", mode="realtime", duration_s=self.realtime_s)
        assert s["mode"] == "realtime" and s["steps"] == round(self.realtime_s * 1000) and s["complete"] is True
        assert "matches_inprocess" not in s
        for k in REQUIRED_KEYS[2:]:
            assert isinstance(s[k], (int, float)), k
        assert s["loop_period_p99_us"] > 0 and s["latency_p99_us"] > 0
        ratio = float(s["rms_position_error_m"]) / float(s["inprocess_rms_position_error_m"])  # type: ignore[arg-type]
        print(
            f"\nrealtime {self.bus}: RMS {s['rms_position_error_m']} m ({ratio:.2f}x lockstep), "
            f"deadline misses {s['deadline_misses']}, overruns {s['plant_overruns']}, timeouts {s['timeouts']}, "
            f"loop p99 {s['loop_period_p99_us']:.0f} us, latency p99 {s['latency_p99_us']:.0f} us"
        )


def test_compare_sequences_finds_a_single_mv_difference() -> None:
    sc = load_scenario("paper-a")
    a = run_inprocess(sc, "fixed", 200)
    b = run_inprocess(sc, "fixed", 200)
    assert compare_sequences(a, b, 200) == (True, None)
    b.controller["u_l_mv"][137] += 1
    assert compare_sequences(a, b, 200) == (False, 137)
    c = run_inprocess(sc, "fixed", 150)
    assert compare_sequences(a, c, 200) == (False, 150)


def test_inprocess_reference_is_the_closed_loop_plus_quantisation() -> None:
    """Same sequence as sim.closed_loop: before the 1 mV rounding makes the two runs drift
    apart, the counts agree exactly and the voltages within half an LSB."""
    sc = load_scenario("paper-a")
    ref = run_inprocess(sc, "float", 400)
    sim = simulate(sc, make_controller("eso-smc", sc), duration_s=0.4)
    assert np.array_equal(ref.controller["enc_r"][:2], sim.enc_r[:2])
    assert np.max(np.abs(ref.controller["u_r_mv"][:2] * 1e-3 - sim.u_r_v[:2])) <= 0.5e-3
    # and it stays close for the whole run (quantisation, not a different loop)
    err = np.hypot(ref.plant["x_m"] - sim.x_m, ref.plant["y_m"] - sim.y_m)
    assert err.max() < 1e-3


@pytest.mark.vcan
@pytest.mark.skipif(not vcan_is_up("vcan0"), reason="vcan0 is not up")
class TestRunnerVcan(TestRunnerVirtual):
    bus = "socketcan"
    lockstep_s = 0.4
    realtime_s = 2.0

    # One trajectory over vcan0: the three shapes differ only in the reference the
    # controller is handed, which the virtual-bus class runs for all of them; this class
    # proves the SocketCAN path (separate processes, the kernel's queues), the same for any.
    @pytest.mark.parametrize("scenario", ["figure8"])
    def test_lockstep_matches_inprocess(self, tmp_path: Path, scenario: str) -> None:
        super().test_lockstep_matches_inprocess(tmp_path, scenario)


def test_lockstep_plant_emulator_has_the_plant_limits(tmp_path: Path) -> None:
    """The drive emulator runs sim.plant, limits included: a lockstep run with a current limit
    and a slippery floor still matches the in-process run, and reports the time limited."""
    text = (Path(__file__).resolve().parents[2] / "sim" / "scenarios" / "paper-a.toml").read_text(encoding="utf-8")
    text += ("\n[motor]\ntorque_constant_nm_per_a = 0.05\nback_emf_v_per_radps = 0.05\n"
             "winding_resistance_ohm = 2.34375\ngear_ratio = 30.0\n"
             "[drive]\ncurrent_limit_a = 1.0\n[robot]\ntraction_mu = 0.1\n")
    path = tmp_path / "slippery.toml"
    path.write_text(text, encoding="utf-8")
    s = run_hil(HilRunConfig(bus="virtual", out_dir=tmp_path / "lim", scenario=str(path), mode="lockstep",
                             duration_s=0.6)).summary
    assert s["matches_inprocess"] is True, {k: s.get(k) for k in ("first_mismatch_step", "end_reason")}
    lim = s["plant_stats"]["limits"]  # type: ignore[index]
    assert min(lim.values()) > 0.0
    assert any(w.startswith("wheels slipping (traction_mu 0.1)") for w in s["warnings"])  # type: ignore[attr-defined]
    plain = run_hil(HilRunConfig(bus="virtual", out_dir=tmp_path / "plain", scenario="paper-a", mode="lockstep",
                                 duration_s=0.6)).summary
    assert set(plain["plant_stats"]["limits"].values()) == {0.0}  # type: ignore[index]
    assert plain["rms_position_error_m"] != s["rms_position_error_m"]

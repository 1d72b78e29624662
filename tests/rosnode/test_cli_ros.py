"""`ddmr ros` on the command line: bad arguments and a wide DDS range exit 2 naming what is
wrong; without rclpy the error says how to install it (real subprocesses, no mocks)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from rospeer import ROS_SKIP

ROOT = Path(__file__).resolve().parents[2]


def _ddmr(*args: str, env: dict[str, str] | None = None, pythonpath: str = "") -> subprocess.CompletedProcess[str]:
    e = {**os.environ, **(env or {})}
    e["PYTHONPATH"] = os.pathsep.join(p for p in (pythonpath, str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return subprocess.run([sys.executable, "-m", "cli.main", "ros", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, env=e)


@pytest.mark.parametrize(("args", "needle"), [
    (["--scenario", "paper-a", "--duration", "0"], "--duration"),
    (["--scenario", "paper-a", "--duration", "abc"], "--duration"),
    (["--scenario", "paper-a", "--domain-id", "500"], "--domain-id"),
    (["--scenario", "paper-a", "--mode", "fast"], "--mode"),
    (["--scenario", "paper-a", "--target", "robot"], "--target"),
    (["--duration", "1"], "--scenario"),
    (["--scenario", "paper-a", "stray"], "after a bare --"),
    (["--scenario", "no-such-scenario"], "scenario"),
    (["--scenario", "paper-a", "--mode", "lockstep", "--real-time-factor", "500"], "--real-time-factor"),
    (["--scenario", "paper-a", "--mode", "lockstep", "--real-time-factor", "nan"], "--real-time-factor"),
    (["--scenario", "paper-a", "--real-time-factor", "1"], "only with --mode lockstep"),  # realtime keeps the wall clock
    (["--scenario", "paper-a", "--mode", "lockstep", "--target", "board", "--real-time-factor", "1"],
     "only with --mode lockstep"),
])
def test_bad_arguments_exit_2_naming_the_flag(args: list[str], needle: str) -> None:
    res = _ddmr(*args)
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize(("var", "value"), [("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"),
                                            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "SYSTEM_DEFAULT"),
                                            ("ROS_STATIC_PEERS", "192.0.2.7")])
def test_dds_beyond_this_machine_is_refused_without_allow_network(var: str, value: str) -> None:
    res = _ddmr("--scenario", "paper-a", "--duration", "1", env={var: value})
    assert res.returncode == 2
    assert var in res.stderr and "--allow-network" in res.stderr and "Traceback" not in res.stderr


def test_without_rclpy_the_error_names_the_install(tmp_path: Path) -> None:
    (tmp_path / "rclpy.py").write_text("raise ImportError(\"No module named 'rclpy'\")\n")
    res = _ddmr("--scenario", "paper-a", "--duration", "1", pythonpath=str(tmp_path))
    assert res.returncode == 2, res.stderr
    assert "pip install -e '.[ros]'" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.ros
@ROS_SKIP
def test_sigint_mid_path_stops_the_robot_then_the_node(domain_id: int) -> None:
    """`ddmr ros` as a user runs it (the HIL loop on this machine): a Path over ROS, Ctrl-C
    while the robot drives it, exit 0 with the robot at rest (its last odom says v = 0)."""
    import json
    import math
    import signal
    import time

    from rospeer import Peer

    e = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "ros", "--scenario", "warehouse-aisle", "--json",
                             "--domain-id", str(domain_id), "--bus", "virtual"], cwd=ROOT, env=e,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peer = Peer(domain_id)
    try:
        peer.spin_until(lambda: len(peer.odom) > 10, 60.0, "odom from `ddmr ros`")
        _, m = peer.odom[-1]
        x, y = m.pose.pose.position.x, m.pose.pose.position.y
        peer.pub_path.publish(peer.path([(x, y), (x + 2.0, y)]))
        peer.spin_until(lambda: peer.odom[-1][1].twist.twist.linear.x > 0.2, 20.0, "the robot moving")
        proc.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 30.0:
            peer.spin_for(0.05)
        out, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        peer.close()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["end_reason"] == "stopped" and summary["stopped_cleanly"] and summary["discovery_range"] == "LOCALHOST"
    assert summary["counters"]["paths_followed"] == 1
    assert abs(peer.odom[-1][1].twist.twist.linear.x) < 1e-3
    last_x = peer.odom[-1][1].pose.pose.position.x
    assert 0.0 < last_x - x < 2.0 and math.isfinite(last_x)  # stopped on the way, not at the end

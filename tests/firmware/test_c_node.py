"""The SocketCAN C controller node against the Python plant emulator over real vcan0
(`ddmr hil run --controller c-node`): matches_inprocess true against the Python model.
Off vcan (every host run here) the setup file and the record loader are checked, and the
node refuses the virtual bus with a one-line error."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil import c_node
from hil.bus import vcan_is_up
from hil.cli.main import main
from hil.fixed_controller import fixed_config
from hil.runner import HilRunConfig, NodeTimeouts, run_hil
from sim.scenario import load_scenario


def test_node_builds_and_refuses_bad_arguments(tmp_path: Path) -> None:
    import subprocess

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
    from firmware_model.cbind import config_words

    assert lines[0].split() == [str(w) for w in config_words(fixed_config(sc))]
    head = lines[1].split()
    assert int(head[-1]) == len(lines) - 2 >= 100 + 25 + 100  # room for lost frames, as the Python node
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

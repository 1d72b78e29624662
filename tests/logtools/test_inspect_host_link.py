"""`ddmr log inspect` of a run with a host on the bus (the reference over CAN): the monitor
learns three sessions, and a host's session restarts only the host link's streams."""

from __future__ import annotations

from pathlib import Path

from hil.runner import HilRunConfig, run_hil
from logtools.inspect import inspect_log


def test_a_host_joining_leaves_the_drive_links_counters_alone(tmp_path: Path) -> None:
    res = run_hil(HilRunConfig(scenario="paper-a", duration_s=0.3, bus="virtual", out_dir=tmp_path, reference="host"))
    assert res.summary["complete"] and res.summary["matches_inprocess"]
    r = inspect_log(tmp_path / "bus.log").as_dict()
    assert {c["node"] for c in r["session_changes"]} == {"Drive", "Controller", "Host"}
    # before the fix the monitor restarted every stream at the host's session: the drive's
    # first periodic DriveStatus / DriveDiagnostics / DriveIdentity / DriveConstants after
    # the handshake read as 4 counter skips
    assert r["counter_skips"] == 0 and r["lost_frames"] == 0
    assert r["clean"] and r["valid_frames"] == r["frames"]
    assert r["messages"]["RefSample"]["valid_frames"] > 0 and r["messages"]["StatePose"]["valid_frames"] > 0

""".ci/with_cpu_hog: one busy loop per core while the command runs, the command's exit
status, and no busy loop left behind (CI runs the realtime tests once under it)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

HOG = Path(__file__).resolve().parents[1] / ".ci" / "with_cpu_hog"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is gone for the scheduler
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.is_file() and stat.read_text().split(")")[-1].split()[0] == "Z")


@pytest.mark.parametrize("rc", [0, 3])
def test_runs_the_command_under_one_hog_per_core_and_returns_its_status(rc: int) -> None:
    # the command sees the hogs running (their pids on stderr, each alive while it runs)
    script = 'for p in $(cat); do kill -0 "$p" || exit 99; done; exit ' + str(rc)
    proc = subprocess.Popen([str(HOG), "sh", "-c", script], stdin=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stderr is not None and proc.stdin is not None
    line = proc.stderr.readline()
    m = re.search(r"(\d+) busy loop\(s\) running \(pids ([\d ]+)\)", line)
    assert m, line
    pids = [int(p) for p in m.group(2).split()]
    assert int(m.group(1)) == len(pids) == os.sysconf("SC_NPROCESSORS_ONLN")
    proc.stdin.write(" ".join(map(str, pids)))
    proc.stdin.close()
    assert proc.wait(timeout=30) == rc
    assert not any(_alive(p) for p in pids)


def test_no_command_is_a_usage_error() -> None:
    r = subprocess.run([str(HOG)], capture_output=True, text=True, timeout=10)
    assert r.returncode == 2 and "usage" in r.stderr

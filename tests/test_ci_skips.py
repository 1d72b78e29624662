"""`.ci/check_junit.py --allowed-skips`: the main CI pass fails on any skip that is not
allow-listed and executed by a later pass."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _junit(path: Path, cases: list[tuple[str, str, str | None]]) -> None:
    body = "".join(
        f'<testcase classname="{c}" name="{n}">' + (f'<skipped message="{m}"/>' if m else "") + "</testcase>"
        for c, n, m in cases
    )
    skipped = sum(1 for *_, m in cases if m)
    path.write_text(f'<testsuites><testsuite tests="{len(cases)}" skipped="{skipped}" failures="0" errors="0">'
                    f"{body}</testsuite></testsuites>")


def _check(tmp_path: Path, main: list[tuple[str, str, str | None]], later: list[tuple[str, str, str | None]]) -> int:
    _junit(tmp_path / "main.xml", main)
    _junit(tmp_path / "later.xml", later)
    return subprocess.run(
        [sys.executable, str(REPO / ".ci" / "check_junit.py"), str(tmp_path / "main.xml"), "--allowed-skips",
         str(REPO / ".ci" / "main_skips_allowed.txt"), "--ran-in", str(tmp_path / "later.xml")],
        capture_output=True, text=True,
    ).returncode


def test_allowed_skip_that_ran_later_passes(tmp_path: Path) -> None:
    main = [("tests.hil.test_bus", "test_a", None), ("tests.hil.test_bus.TestVcan", "test_b", "vcan0 is not up")]
    assert _check(tmp_path, main, [("tests.hil.test_bus.TestVcan", "test_b", None)]) == 0


def test_allowed_skip_that_nothing_ran_fails(tmp_path: Path) -> None:
    main = [("tests.hil.test_bus", "test_a", None), ("tests.hil.test_bus.TestVcan", "test_b", "vcan0 is not up")]
    assert _check(tmp_path, main, [("tests.hil.test_bus", "test_a", None)]) == 1


def test_a_skip_for_another_reason_fails(tmp_path: Path) -> None:
    main = [("tests.hil.test_bus", "test_a", None), ("tests.hil.test_protocol_export", "test_c", "gcc not installed")]
    assert _check(tmp_path, main, [("tests.hil.test_protocol_export", "test_c", None)]) == 1

"""common.progress without a terminal: sparse lines, each one different from the last."""

from __future__ import annotations

import pytest

from common.progress import StderrProgress


def test_no_terminal_never_repeats_a_line(capsys: pytest.CaptureFixture[str]) -> None:
    bar = StderrProgress("run", quiet_s=0.0)
    for f in [0.0] * 21 + [0.5, 0.5, 0.9, 1.0]:
        bar(f)
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["run   0%", "run  50%", "run  90%", "run 100%"]


def test_no_terminal_is_sparse_but_keeps_the_first_and_last_line(capsys: pytest.CaptureFixture[str]) -> None:
    bar = StderrProgress("run")  # 10 s between lines: a fast run prints only its ends
    for i in range(101):
        bar(i / 100)
    assert capsys.readouterr().err.splitlines() == ["run   0%", "run 100%"]


def test_a_new_label_is_a_new_line(capsys: pytest.CaptureFixture[str]) -> None:
    bar = StderrProgress("bench: a", quiet_s=0.0)
    bar(0.0)
    bar.relabel("bench: b")(0.0)
    bar(1.0)
    assert capsys.readouterr().err.splitlines() == ["bench: a   0%", "bench: b   0%", "bench: b 100%"]

"""`ddmr protocol freshness-bound` (protocol.freshness): the exact replay bounds against
brute-force enumeration, a replay measurement on the real receiver, and the figures that
docs/PROTOCOL.md states."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli.main import main
from common.errors import ConfigError
from protocol.crc16 import e2e_crc_v3
from protocol.freshness import (
    cross_reboot_bound,
    duration_text,
    freshness_bound,
    in_session_bound,
    measure_replays,
)

ROOT = Path(__file__).resolve().parents[2]
ZERO = bytes(8)
BASE = e2e_crc_v3(0x02C, ZERO, 0, 0, 0)


def _lin(n: int = 0, s1: int = 0, s2: int = 0) -> int:
    return e2e_crc_v3(0x02C, ZERO, n, s1, s2) ^ BASE


def _lin_table(bits: int, width: int) -> np.ndarray:
    """The CRC's linear part of every n difference x << bits, x < 2^width (enumerated)."""
    lin = np.zeros(1, dtype=np.uint16)
    for i in range(width):
        lin = np.concatenate((lin, lin ^ np.uint16(_lin(n=1 << (bits + i)))))
    return lin


def test_the_12_bit_in_session_bound_by_enumerating_every_difference() -> None:
    """All 2^20 - 1 differences of n above the 12 wire bits: 15 pass the CRC, and none is
    x ^ (x + m) for a wrap count m < 257 (over every x): every replay younger than
    257 x 4096 frames is refused for certain."""
    undetected = np.nonzero(_lin_table(12, 20) == 0)[0][1:]
    b = in_session_bound(12, rate_hz=1000.0)
    assert len(undetected) == b.passing == 15 and b.differences == (1 << 20) - 1
    x = np.arange(1 << 20, dtype=np.int64)
    m_min = min(int(m[m > 0].min()) for m in ((x ^ int(u)) - x for u in undetected))
    assert m_min == b.min_wraps == 257
    assert b.certain_below_frames == 1_052_672 and duration_text(b.certain_below_s) == "17.5 min"


def test_the_8_bit_in_session_bound_by_enumerating_every_difference() -> None:
    lin = _lin_table(8, 24)
    undetected = np.nonzero(lin == 0)[0][1:]
    b = in_session_bound(8, rate_hz=10.0)
    assert len(undetected) == b.passing == 255
    # the smallest positive (x ^ u) - x over every x is 2^(h + 1) - u (h the top bit of u):
    # checked over every x of 16 bits for the patterns below 2^16, then the minimum
    small = [int(u) for u in undetected if u < 1 << 16]
    x = np.arange(1 << 16, dtype=np.int64)
    for u in small:
        m = (x ^ u) - x
        assert int(m[m > 0].min()) == (1 << u.bit_length()) - u
    assert min((1 << int(u).bit_length()) - int(u) for u in undetected) == b.min_wraps == 3298
    assert b.certain_below_frames == 844_288 and duration_text(b.certain_below_s) == "23.5 h"


@pytest.mark.parametrize(("bits", "width"), [(12, 12), (8, 16)])
def test_cross_reboot_bounds_by_enumerating_every_difference_below_2_24(bits: int, width: int) -> None:
    """A frame sealed under session S replayed to S + 1 (S ^ (S + 1) = 2^j - 1): passes iff
    the n difference's image equals the session difference's. Every n ^ n' below 2^24."""
    lin = _lin_table(bits, width)
    carries = [(1 << j) - 1 for j in range(1, 33)]
    targets = {
        "sender": [_lin(s1=c) for c in carries],
        "receiver": [_lin(s2=c) for c in carries],
        "both": [_lin(s1=a, s2=b) for a in carries for b in carries],
    }
    for who, ts in targets.items():
        hits = np.nonzero(np.isin(lin, np.array(ts, dtype=np.uint16)))[0]
        found = int(hits.min()) << bits if hits.size else None
        b = cross_reboot_bound(bits, who, rate_hz=1.0)
        if found is None:
            assert b.min_xor >= 1 << 24, who
        else:
            assert b.min_xor == found, who
        assert b.certain_below_frames <= b.min_xor < 2 * b.certain_below_frames


def test_the_figures_the_proof_states() -> None:
    b = freshness_bound()
    cross = {(c.counter_bits, c.rebooted): c.min_xor for c in b.cross_reboot}
    assert cross == {(12, "sender"): 23_568_384, (12, "receiver"): 10_948_608, (12, "both"): 126_976,
                     (8, "sender"): 69_376, (8, "receiver"): 625_408, (8, "both"): 1_280}
    assert b.measurement is None


def test_replays_measured_on_the_drive_receiver_are_never_accepted() -> None:
    m = measure_replays(30_000, seed=3)
    assert m.in_window_replays > 10_000 and m.accepted == 0
    with pytest.raises(ConfigError):
        measure_replays(-1)


def test_protocol_md_states_the_bounds_and_names_the_command() -> None:
    text = (ROOT / "docs" / "PROTOCOL.md").read_text()
    b = freshness_bound()
    assert "ddmr protocol freshness-bound" in text
    for s in b.in_session:
        assert f"{s.passing:,} of {s.differences:,}" in text
        assert f"{s.min_wraps:,} wraps" in text and f"{s.certain_below_frames:,} frames" in text
        assert duration_text(s.certain_below_s) in text
    for c in b.cross_reboot:
        assert f"{c.min_xor:,}" in text and f"{c.certain_below_frames:,} frames" in text
    assert "Profile 5 layout with a freshness value appended" in text
    assert "starts mid-pair" in text


def test_cli_text_and_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["protocol", "freshness-bound"]) == 0
    out = capsys.readouterr().out
    assert "15 of 1048575 differences pass" in out and "1052672 frames (17.5 min at 1000 Hz)" in out
    assert main(["protocol", "freshness-bound", "--json", "--measure-frames", "5000"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [s["certain_below_frames"] for s in d["in_session"]] == [1_052_672, 844_288]
    assert d["measurement"]["frames"] == 5000 and d["measurement"]["accepted"] == 0
    assert d["command"] == "ddmr protocol freshness-bound"
    assert main(["protocol", "freshness-bound", "--measure-frames", "-5"]) == 2
    assert "--measure-frames" in capsys.readouterr().err

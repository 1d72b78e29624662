"""protocol.bittiming: exact bit rates, every field within the controller's limits, the
sample point nearest 87.5 %, the register words as the reference manuals lay them out, and
bad rates refused by name."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from protocol.bittiming import (
    BOARD_CLOCKS,
    BXCAN,
    FDCAN,
    CanController,
    bit_timing,
    bit_timing_header,
)


@pytest.mark.parametrize("bitrate", [1_000_000, 800_000, 500_000, 250_000, 125_000, 100_000, 50_000])
@pytest.mark.parametrize("ctrl,clock_hz", [(FDCAN, 170_000_000), (FDCAN, 80_000_000), (BXCAN, 42_000_000),
                                           (BXCAN, 36_000_000), (BXCAN, 45_000_000)])
def test_exact_and_within_the_limits(ctrl: CanController, clock_hz: int, bitrate: int) -> None:
    c = ctrl
    # every exact timing within the limits, by brute force: |sample point - 87.5 %|
    errors = [
        abs((n - t2) / n - 0.875)
        for brp in range(1, c.brp_max + 1) if clock_hz % (brp * bitrate) == 0
        for n in [clock_hz // (brp * bitrate)]
        for t2 in range(c.tseg2_min, c.tseg2_max + 1)
        if c.tseg1_min <= n - 1 - t2 <= c.tseg1_max
    ]
    if not errors:
        with pytest.raises(ConfigError, match="bitrate_bps"):
            bit_timing(c, clock_hz, bitrate)
        return
    t = bit_timing(c, clock_hz, bitrate)
    assert t.prescaler * t.tq_per_bit * bitrate == clock_hz  # exact: no bit-rate error
    assert 1 <= t.prescaler <= c.brp_max and c.tseg1_min <= t.tseg1 <= c.tseg1_max
    assert c.tseg2_min <= t.tseg2 <= c.tseg2_max and 1 <= t.sjw <= min(t.tseg2, c.sjw_max)
    assert abs(t.sample_point - 0.875) == pytest.approx(min(errors))  # none nearer


def test_known_timings_and_register_words() -> None:
    # bxCAN at 42 MHz, 1 Mbit/s: BRP 3, TS1 11, TS2 2 (85.7 %), the usual calculator answer;
    # BTR = SJW-1 << 24 | TS2-1 << 20 | TS1-1 << 16 | BRP-1 (RM0090)
    t = bit_timing(BXCAN, 42_000_000, 1_000_000)
    assert (t.prescaler, t.tseg1, t.tseg2, t.sjw) == (3, 11, 2, 2)
    assert t.register_word == (1 << 24) | (1 << 20) | (10 << 16) | 2 == 0x011A0002
    # FDCAN at 170 MHz, 1 Mbit/s: 170 tq, sample point 149/170; NBTP = NSJW-1 << 25 |
    # NBRP-1 << 16 | NTSEG1-1 << 8 | NTSEG2-1 (RM0440)
    t = bit_timing(FDCAN, 170_000_000, 1_000_000)
    assert (t.prescaler, t.tseg1, t.tseg2, t.sjw) == (1, 148, 21, 21)
    assert t.register_word == (20 << 25) | (0 << 16) | (147 << 8) | 20


@pytest.mark.parametrize("bitrate,field", [(333_333, "bitrate_bps"), (2_000_000, "bitrate_bps"), (0, "bitrate_bps")])
def test_a_rate_no_clock_divides_is_refused_by_name(bitrate: int, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        bit_timing(FDCAN, 170_000_000, bitrate)
    with pytest.raises(ConfigError, match="--bitrate"):
        bit_timing_header(bitrate, field="--bitrate")


def test_header_has_every_board_clock() -> None:
    text = bit_timing_header(500_000)
    assert "#define DDMR_BITRATE_BPS 500000u" in text
    for ctrl, clock_hz, _ in BOARD_CLOCKS:
        t = bit_timing(ctrl, clock_hz, 500_000)
        name = f"DDMR_{ctrl.name.upper()}_{clock_hz // 1_000_000}MHZ_{ctrl.register}"
        assert f"#define {name} 0x{t.register_word:08X}u" in text

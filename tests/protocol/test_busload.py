"""Frame bit lengths (worst-case stuffing), bus load and the highest inner rate."""

from __future__ import annotations

import pytest

from common.errors import ConfigError
from protocol.busload import (
    Stream,
    bus_load,
    busload_table,
    frame_bits,
    frame_time_us,
    max_inner_rate_hz,
    protocol_streams,
)


@pytest.mark.parametrize(
    ("data_bytes", "extended", "nominal", "worst"),
    [
        (8, False, 111, 135),  # IFS included in both
        (0, False, 47, 55),
        (1, False, 55, 65),
        (8, True, 131, 160),
        (0, True, 67, 80),
    ],
)
def test_frame_bits_match_davis_2007(data_bytes: int, extended: bool, nominal: int, worst: int) -> None:
    fb = frame_bits(data_bytes=data_bytes, extended_id=extended)
    assert (fb.nominal_bits, fb.worst_bits) == (nominal, worst)


def test_bus_load_at_1khz() -> None:
    streams = protocol_streams(inner_hz=1000, heartbeat_hz=10)
    # 2 x 1000 + 5 x 10 (status, diagnostics, heartbeat, the two session frames) + 2 x 1
    assert sum(s.rate_hz for s in streams) == 2052
    assert [s.name for s in streams if s.rate_hz == 10] == [
        "DriveStatus", "DriveDiagnostics", "ControllerHeartbeat", "DriveSession", "ControllerSession"]
    assert [s.name for s in streams if s.rate_hz == 1] == ["DriveIdentity", "DriveConstants"]
    at_1m = bus_load(streams, bitrate_bps=1_000_000)
    at_500k = bus_load(streams, bitrate_bps=500_000)
    assert at_1m.worst_bits_per_s == 2052 * 135 and at_1m.nominal_bits_per_s == 2052 * 111
    assert at_1m.worst_fraction == pytest.approx(0.27702)
    assert at_500k.worst_fraction == pytest.approx(0.55404)
    assert at_500k.nominal_fraction == pytest.approx(0.455544)


def test_max_inner_rate() -> None:
    assert max_inner_rate_hz(bitrate_bps=500_000) == 1825  # (500000 - 52*135) / 270
    assert max_inner_rate_hz(bitrate_bps=1_000_000) == 3677
    assert max_inner_rate_hz(bitrate_bps=1_000_000, multiple_of=100) == 3600
    assert max_inner_rate_hz(bitrate_bps=500_000, max_load_fraction=0.5) == 899
    # the rate it returns fits, one more step does not
    for br in (125_000, 250_000, 500_000, 1_000_000):
        r = max_inner_rate_hz(bitrate_bps=br)
        assert bus_load(protocol_streams(inner_hz=r), bitrate_bps=br).worst_fraction <= 1.0
        assert bus_load(protocol_streams(inner_hz=r + 1), bitrate_bps=br).worst_fraction > 1.0


def test_table_and_frame_time() -> None:
    rows = busload_table()
    assert [r.bitrate_bps for r in rows] == [500_000, 1_000_000]
    assert [r.max_inner_hz_multiple for r in rows] == [1800, 3600]
    assert frame_time_us(bitrate_bps=1_000_000) == 135.0
    assert frame_time_us(bitrate_bps=500_000, worst_case=False) == 222.0


@pytest.mark.parametrize(
    "call",
    [
        lambda: frame_bits(data_bytes=9),
        lambda: bus_load([Stream(name="x", rate_hz=1)], bitrate_bps=2_000_000),
        lambda: max_inner_rate_hz(bitrate_bps=500_000, max_load_fraction=0.0),
        lambda: max_inner_rate_hz(bitrate_bps=500_000, multiple_of=0),
    ],
)
def test_bad_arguments_raise_config_error(call: object) -> None:
    with pytest.raises(ConfigError):
        call()  # type: ignore[operator]

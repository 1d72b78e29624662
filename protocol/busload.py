"""CAN frame bit lengths with worst-case bit stuffing, bus load, and the highest inner rate.

Classic CAN (ISO 11898-1). Per frame with s data bytes (Davis, Burns, Bril, Lukkien 2007,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised"):

- stuffable bits (SOF .. CRC): g + 8 s, g = 34 (11-bit ID) or 54 (29-bit ID);
- fixed tail: CRC delimiter 1 + ACK 2 + EOF 7 + interframe space 3 = 13 bits;
- worst-case stuff bits: floor((g + 8 s - 1) / 4).

An 8-byte standard frame: 98 stuffable + 13 = 111 bits with the 3-bit IFS (108 without),
plus at most 24 stuff bits = 135 bits. (Both 111 and 135 already include the 3-bit IFS.)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from common.errors import ConfigError

BITRATES_BPS: tuple[int, ...] = (500_000, 1_000_000)
# frames at the heartbeat rate: DriveStatus, DriveDiagnostics, ControllerHeartbeat and the two
# session frames (DriveSession, ControllerSession; their few extra frames at a boot, a
# renewal and in answer are events and left out)
SLOW_FRAMES = 5
# DriveIdentity and DriveConstants, with every IDENTITY_EVERY-th heartbeat (1 Hz at 10 Hz)
IDENTITY_FRAMES = 2
IDENTITY_EVERY = 10
IFS_BITS = 3
_TAIL_BITS = 1 + 2 + 7 + IFS_BITS  # CRC delimiter, ACK slot + delimiter, EOF, IFS


@dataclass(frozen=True, kw_only=True)
class FrameBits:
    data_bytes: int
    extended_id: bool
    nominal_bits: int  # no stuffing, IFS included
    worst_stuff_bits: int

    @property
    def worst_bits(self) -> int:
        return self.nominal_bits + self.worst_stuff_bits


def frame_bits(*, data_bytes: int = 8, extended_id: bool = False) -> FrameBits:
    """Bit lengths of one classic CAN data frame (IFS included)."""
    if isinstance(data_bytes, bool) or not isinstance(data_bytes, int) or not 0 <= data_bytes <= 8:
        raise ConfigError("data_bytes", data_bytes, "an integer in [0, 8]")
    stuffable = (54 if extended_id else 34) + 8 * data_bytes
    return FrameBits(
        data_bytes=data_bytes,
        extended_id=extended_id,
        nominal_bits=stuffable + _TAIL_BITS,
        worst_stuff_bits=(stuffable - 1) // 4,
    )


@dataclass(frozen=True, kw_only=True)
class Stream:
    """One periodic message stream on the bus."""

    name: str
    rate_hz: float
    data_bytes: int = 8


def protocol_streams(*, inner_hz: float = 1000.0, heartbeat_hz: float = 10.0) -> tuple[Stream, ...]:
    """The ddmr protocol's periodic traffic for one drive node (DriveControl and the session
    frames' answers are rare events and left out)."""
    return (
        Stream(name="WheelVoltageCmd", rate_hz=inner_hz),
        Stream(name="EncoderFeedback", rate_hz=inner_hz),
        Stream(name="DriveStatus", rate_hz=heartbeat_hz),
        Stream(name="DriveDiagnostics", rate_hz=heartbeat_hz),
        Stream(name="ControllerHeartbeat", rate_hz=heartbeat_hz),
        Stream(name="DriveSession", rate_hz=heartbeat_hz),
        Stream(name="ControllerSession", rate_hz=heartbeat_hz),
        Stream(name="DriveIdentity", rate_hz=heartbeat_hz / IDENTITY_EVERY),
        Stream(name="DriveConstants", rate_hz=heartbeat_hz / IDENTITY_EVERY),
    )


REF_FRAMES_PER_TICK = 5  # RefSample: one frame per word of a sample, every outer tick
STATE_FRAMES_PER_TICK = 4  # StatePose, StateHeading, StateWheels, StateEso
HOST_SLOW_FRAMES = 3  # HostSession, ControllerHostSession, ControllerStatus at the heartbeat rate


def host_streams(*, outer_hz: float = 100.0, heartbeat_hz: float = 10.0) -> tuple[Stream, ...]:
    """The host link with everything on: the reference stream (trajectory mode: RefSample, the
    larger of the two modes), the state stream, and the link's heartbeat-rate frames."""
    return (
        Stream(name="RefSample", rate_hz=REF_FRAMES_PER_TICK * outer_hz),
        Stream(name="State*", rate_hz=STATE_FRAMES_PER_TICK * outer_hz),
        Stream(name="HostSession+ControllerHostSession+ControllerStatus", rate_hz=HOST_SLOW_FRAMES * heartbeat_hz),
    )


@dataclass(frozen=True, kw_only=True)
class BusLoad:
    bitrate_bps: int
    frames_per_s: float
    nominal_bits_per_s: float
    worst_bits_per_s: float

    @property
    def nominal_fraction(self) -> float:
        return self.nominal_bits_per_s / self.bitrate_bps

    @property
    def worst_fraction(self) -> float:
        return self.worst_bits_per_s / self.bitrate_bps


def _check_bitrate(bitrate_bps: int) -> None:
    if isinstance(bitrate_bps, bool) or not isinstance(bitrate_bps, int) or not 10_000 <= bitrate_bps <= 1_000_000:
        raise ConfigError("bitrate_bps", bitrate_bps, "an integer in [10000, 1000000] (classic CAN)")


def bus_load(streams: Iterable[Stream], *, bitrate_bps: int) -> BusLoad:
    """Load of periodic streams, without and with worst-case stuffing."""
    _check_bitrate(bitrate_bps)
    frames = nominal = worst = 0.0
    for s in streams:
        fb = frame_bits(data_bytes=s.data_bytes)
        frames += s.rate_hz
        nominal += s.rate_hz * fb.nominal_bits
        worst += s.rate_hz * fb.worst_bits
    return BusLoad(bitrate_bps=bitrate_bps, frames_per_s=frames, nominal_bits_per_s=nominal, worst_bits_per_s=worst)


def frame_time_us(*, bitrate_bps: int, worst_case: bool = True, data_bytes: int = 8) -> float:
    """Time one frame occupies the bus [us] (IFS included)."""
    _check_bitrate(bitrate_bps)
    fb = frame_bits(data_bytes=data_bytes)
    return (fb.worst_bits if worst_case else fb.nominal_bits) * 1e6 / bitrate_bps


def max_inner_rate_hz(
    *, bitrate_bps: int, heartbeat_hz: float = 10.0, max_load_fraction: float = 1.0, multiple_of: int = 1
) -> int:
    """Highest inner rate [Hz] (a multiple of `multiple_of`) whose worst-case-stuffed traffic
    (command + feedback at the inner rate, the five 10 Hz frames: DriveStatus,
    DriveDiagnostics, ControllerHeartbeat, DriveSession, ControllerSession, and the two 1 Hz
    ones: DriveIdentity, DriveConstants) fits in max_load_fraction of the bus."""
    _check_bitrate(bitrate_bps)
    if not 0.0 < max_load_fraction <= 1.0:
        raise ConfigError("max_load_fraction", max_load_fraction, "a number in (0, 1]")
    if isinstance(multiple_of, bool) or not isinstance(multiple_of, int) or multiple_of < 1:
        raise ConfigError("multiple_of", multiple_of, "an integer >= 1")
    bits = frame_bits().worst_bits
    budget = bitrate_bps * max_load_fraction - (SLOW_FRAMES + IDENTITY_FRAMES / IDENTITY_EVERY) * heartbeat_hz * bits
    rate = int(budget // (2 * bits))
    return max(0, rate - rate % multiple_of)


@dataclass(frozen=True, kw_only=True)
class BusLoadRow:
    bitrate_bps: int
    load: BusLoad
    frame_time_worst_us: float
    max_inner_hz: int  # at 100 % worst-case load
    max_inner_hz_multiple: int  # the same, rounded down to a multiple of the outer rate


def busload_table(
    *, inner_hz: float = 1000.0, heartbeat_hz: float = 10.0, outer_hz: int = 100, bitrates_bps: Sequence[int] = BITRATES_BPS
) -> tuple[BusLoadRow, ...]:
    """One row per bit rate: the figures the spec and `ddmr protocol busload` print."""
    streams = protocol_streams(inner_hz=inner_hz, heartbeat_hz=heartbeat_hz)
    return tuple(
        BusLoadRow(
            bitrate_bps=br,
            load=bus_load(streams, bitrate_bps=br),
            frame_time_worst_us=frame_time_us(bitrate_bps=br),
            max_inner_hz=max_inner_rate_hz(bitrate_bps=br, heartbeat_hz=heartbeat_hz),
            max_inner_hz_multiple=max_inner_rate_hz(bitrate_bps=br, heartbeat_hz=heartbeat_hz, multiple_of=outer_hz),
        )
        for br in bitrates_bps
    )

"""Fast pure-function pack/unpack of every ddmr frame (hot path: int ops, no cantools).

The DBC (hil/protocol/ddmr.dbc) is the single source of truth; this module is its
hand-written twin, checked bit for bit against cantools by tests/hil/test_protocol_codec.py.
Layout shared by every message (little-endian, DBC @1):

    byte 0        CRC-8/SAE-J1850 over (data ID low, data ID high, bytes 1..7)
    byte 1 b0-3   4-bit rolling counter
    byte 1 b4-7   message specific
    bytes 2-7     message specific; bits no signal covers are sent as 0, ignored on receive

IDs are ODrive CANSimple style: arbitration_id = node_id << 5 | cmd_id (11 bit). The
E2E data ID is the arbitration ID itself, so the CRC also binds a frame to its node.

Messages are NamedTuples of raw integers (the DBC's raw values): voltages in mV, counts
as uint24. `encode_*` seals (computes the CRC); `decode_*` only unpacks, checking nothing:
the receive-side checks are hil.protocol.e2e's job.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum, IntFlag
from typing import NamedTuple

from hil.protocol.crc8 import CRC8_INIT, CRC8_TABLE, CRC8_XOROUT
from sim.errors import ConfigError

DEFAULT_NODE_ID = 1  # the node the shipped DBC's frame IDs are written for
NODE_ID_MAX = 0x3F  # 6 bits
CMD_ID_MAX = 0x1F  # 5 bits
FRAME_DLC = 8
ENCODER_MODULUS = 1 << 24
COUNTER_MODULUS = 16
MV_MAX = 0x7FFF  # int16 mV: +/-32.767 V

FrameData = bytes | bytearray | memoryview  # what python-can and sockets hand us


class CmdId(IntEnum):
    """cmd_id field (low 5 bits of the arbitration ID); numbers follow ODrive where it has one."""

    DRIVE_STATUS = 0x01  # heartbeat, like ODrive's 0x001
    DRIVE_CONTROL = 0x02  # enable / disable / clear fault
    CONTROLLER_HEARTBEAT = 0x03
    ENCODER_FEEDBACK = 0x09  # like ODrive's Get_Encoder_Estimates
    WHEEL_VOLTAGE_CMD = 0x0C  # like ODrive's Set_Input_Vel slot


class DriveState(IntEnum):
    INIT = 0
    READY = 1
    RUNNING = 2
    FAULT = 3


class DriveRequest(IntEnum):
    NONE = 0
    ENABLE = 1  # READY -> RUNNING
    DISABLE = 2  # RUNNING -> READY
    CLEAR_FAULT = 3  # FAULT -> READY


class ControllerState(IntEnum):
    INIT = 0
    RUNNING = 1
    HOLD = 2  # feedback stale: holding the last command
    SAFE_STOP = 3  # feedback lost beyond its timeout: commanding 0 V


class VoltageMode(IntEnum):
    VOLTAGE = 0  # 1-7 reserved: the drive treats them as enable = 0


class FaultFlag(IntFlag):
    """DriveStatus.fault_flags bits; latched until CLEAR_FAULT."""

    WATCHDOG = 0x01
    CONTROLLER_LOST = 0x02
    OVERVOLTAGE = 0x04
    UNDERVOLTAGE = 0x08
    OVERCURRENT = 0x10
    OVERTEMP = 0x20
    ENCODER = 0x40
    INTERNAL = 0x80


class WheelVoltageCmd(NamedTuple):
    """Controller -> drive at the inner rate."""

    counter: int  # 0..15
    enable: bool
    mode: int  # VoltageMode, 0..7
    u_r_mv: int  # int16, 1 mV / LSB
    u_l_mv: int


class EncoderFeedback(NamedTuple):
    """Drive -> controller at the inner rate."""

    counter: int
    cmd_counter_echo: int  # counter of the last WheelVoltageCmd applied
    enc_r: int  # uint24, wraps
    enc_l: int


class DriveStatus(NamedTuple):
    """Drive heartbeat (10 Hz). Error counters wrap mod 256."""

    counter: int
    state: int  # DriveState, 0..15
    fault_flags: int  # FaultFlag bits
    rx_crc_errors: int
    rx_counter_errors: int
    rx_dlc_errors: int
    watchdog_trips: int
    cmd_age_ms: int  # saturates at 255


class ControllerHeartbeat(NamedTuple):
    """Controller heartbeat (10 Hz). Counters wrap mod 256."""

    counter: int
    state: int  # ControllerState, 0..15
    fb_timeouts: int
    fb_crc_errors: int
    fb_counter_errors: int
    deadline_misses: int


class DriveControl(NamedTuple):
    """Event: a state request to the drive."""

    counter: int
    request: int  # DriveRequest, 0..15


Message = WheelVoltageCmd | EncoderFeedback | DriveStatus | ControllerHeartbeat | DriveControl


def frame_id(node_id: int, cmd_id: int) -> int:
    """11-bit arbitration ID = node_id << 5 | cmd_id (raises ConfigError when out of range)."""
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= NODE_ID_MAX:
        raise ConfigError("node_id", node_id, f"an integer in [0, {NODE_ID_MAX}]")
    if isinstance(cmd_id, bool) or not isinstance(cmd_id, int) or not 0 <= cmd_id <= CMD_ID_MAX:
        raise ConfigError("cmd_id", cmd_id, f"an integer in [0, {CMD_ID_MAX}]")
    return (node_id << 5) | cmd_id


def split_frame_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, cmd_id) of an 11-bit arbitration ID."""
    return (arbitration_id >> 5) & NODE_ID_MAX, arbitration_id & CMD_ID_MAX


def mv_from_volts(u_v: float) -> int:
    """Volts -> int16 mV: C `round(u_v / 0.001)` (half away from zero), saturated at
    +/-32767, NaN -> 0.

    Bit-identical to the cantools-generated `ddmr_wheel_voltage_cmd_u_r_encode()` inside
    the range (that C has no saturation). Symmetric saturation (never -32768) so that
    negating a command cannot overflow.
    """
    if u_v != u_v:  # NaN
        return 0
    x = u_v / 0.001
    if x >= MV_MAX:
        return MV_MAX
    if x <= -MV_MAX:
        return -MV_MAX
    a = abs(x)
    r = math.floor(a)
    if a - r >= 0.5:  # exact for |a| < 2^52, so no double rounding as in floor(a + 0.5)
        r += 1
    return r if x >= 0 else -r


def volts_from_mv(u_mv: int) -> float:
    return u_mv * 0.001


def _bad(msg: str, field: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(f"{msg}.{field}", value, allowed)


def _seal(data_id: int, body: int) -> bytes:
    """Frame bytes from the 56-bit body (bytes 1..7 as an int), CRC in byte 0."""
    raw = body.to_bytes(7, "little")
    table = CRC8_TABLE
    crc = table[CRC8_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ (data_id >> 8)]
    for byte in raw:
        crc = table[crc ^ byte]
    return bytes((crc ^ CRC8_XOROUT,)) + raw


def _check_u(name: str, field: str, value: int, bits: int) -> None:
    if not 0 <= value < (1 << bits):
        raise _bad(name, field, value, f"an integer in [0, {(1 << bits) - 1}]")


# --- encode (seal) -------------------------------------------------------------------


def encode_wheel_voltage_cmd(msg: WheelVoltageCmd, *, node_id: int = DEFAULT_NODE_ID) -> bytes:
    counter, enable, mode, u_r, u_l = msg
    if not (0 <= counter <= 15 and 0 <= mode <= 7 and -32768 <= u_r <= 32767 and -32768 <= u_l <= 32767):
        _check_u("WheelVoltageCmd", "counter", counter, 4)
        _check_u("WheelVoltageCmd", "mode", mode, 3)
        for f, v in (("u_r_mv", u_r), ("u_l_mv", u_l)):
            if not -32768 <= v <= 32767:
                raise _bad("WheelVoltageCmd", f, v, "an integer in [-32768, 32767]")
    body = counter | (1 << 4 if enable else 0) | (mode << 5) | ((u_r & 0xFFFF) << 8) | ((u_l & 0xFFFF) << 24)
    return _seal((node_id << 5) | CmdId.WHEEL_VOLTAGE_CMD, body)


def encode_encoder_feedback(msg: EncoderFeedback, *, node_id: int = DEFAULT_NODE_ID) -> bytes:
    counter, echo, enc_r, enc_l = msg
    if not (0 <= counter <= 15 and 0 <= echo <= 15 and 0 <= enc_r < ENCODER_MODULUS and 0 <= enc_l < ENCODER_MODULUS):
        _check_u("EncoderFeedback", "counter", counter, 4)
        _check_u("EncoderFeedback", "cmd_counter_echo", echo, 4)
        _check_u("EncoderFeedback", "enc_r", enc_r, 24)
        _check_u("EncoderFeedback", "enc_l", enc_l, 24)
    body = counter | (echo << 4) | (enc_r << 8) | (enc_l << 32)
    return _seal((node_id << 5) | CmdId.ENCODER_FEEDBACK, body)


def _encode_nibble_bytes(name: str, fields: tuple[str, ...], msg: tuple[int, ...], data_id: int) -> bytes:
    """Messages laid out as counter (4) | nibble (4) | n bytes (8 each)."""
    body = 0
    for i, (f, v) in enumerate(zip(fields, msg, strict=True)):
        bits = 4 if i < 2 else 8
        _check_u(name, f, v, bits)
        body |= v << (4 * i if i < 2 else 8 * (i - 1))
    return _seal(data_id, body)


def encode_drive_status(msg: DriveStatus, *, node_id: int = DEFAULT_NODE_ID) -> bytes:
    return _encode_nibble_bytes("DriveStatus", DriveStatus._fields, msg, (node_id << 5) | CmdId.DRIVE_STATUS)


def encode_controller_heartbeat(msg: ControllerHeartbeat, *, node_id: int = DEFAULT_NODE_ID) -> bytes:
    return _encode_nibble_bytes(
        "ControllerHeartbeat", ControllerHeartbeat._fields, msg, (node_id << 5) | CmdId.CONTROLLER_HEARTBEAT
    )


def encode_drive_control(msg: DriveControl, *, node_id: int = DEFAULT_NODE_ID) -> bytes:
    return _encode_nibble_bytes("DriveControl", DriveControl._fields, msg, (node_id << 5) | CmdId.DRIVE_CONTROL)


# --- decode (unpack only) ------------------------------------------------------------


def decode_wheel_voltage_cmd(data: FrameData) -> WheelVoltageCmd:
    v = int.from_bytes(data[:8], "little")
    u_r = (v >> 16) & 0xFFFF
    u_l = (v >> 32) & 0xFFFF
    return WheelVoltageCmd(
        (v >> 8) & 0xF,
        bool((v >> 12) & 1),
        (v >> 13) & 0x7,
        u_r - 0x10000 if u_r & 0x8000 else u_r,
        u_l - 0x10000 if u_l & 0x8000 else u_l,
    )


def decode_encoder_feedback(data: FrameData) -> EncoderFeedback:
    v = int.from_bytes(data[:8], "little")
    return EncoderFeedback((v >> 8) & 0xF, (v >> 12) & 0xF, (v >> 16) & 0xFFFFFF, (v >> 40) & 0xFFFFFF)


def decode_drive_status(data: FrameData) -> DriveStatus:
    b = bytes(data[:8]).ljust(8, b"\0")
    return DriveStatus(b[1] & 0xF, b[1] >> 4, b[2], b[3], b[4], b[5], b[6], b[7])


def decode_controller_heartbeat(data: FrameData) -> ControllerHeartbeat:
    b = bytes(data[:8]).ljust(8, b"\0")
    return ControllerHeartbeat(b[1] & 0xF, b[1] >> 4, b[2], b[3], b[4], b[5])


def decode_drive_control(data: FrameData) -> DriveControl:
    b1 = data[1] if len(data) > 1 else 0
    return DriveControl(b1 & 0xF, b1 >> 4)


class MessageSpec(NamedTuple):
    """What the rest of hil needs to know about one message, keyed by cmd_id."""

    cmd_id: CmdId
    name: str  # the DBC message name
    sender: str  # "Controller" or "Drive" (DBC node names)
    type: type
    encode: Callable[..., bytes]
    decode: Callable[[FrameData], Message]


MESSAGE_SPECS: tuple[MessageSpec, ...] = (
    MessageSpec(CmdId.DRIVE_STATUS, "DriveStatus", "Drive", DriveStatus, encode_drive_status, decode_drive_status),
    MessageSpec(
        CmdId.DRIVE_CONTROL, "DriveControl", "Controller", DriveControl, encode_drive_control, decode_drive_control
    ),
    MessageSpec(
        CmdId.CONTROLLER_HEARTBEAT,
        "ControllerHeartbeat",
        "Controller",
        ControllerHeartbeat,
        encode_controller_heartbeat,
        decode_controller_heartbeat,
    ),
    MessageSpec(
        CmdId.ENCODER_FEEDBACK,
        "EncoderFeedback",
        "Drive",
        EncoderFeedback,
        encode_encoder_feedback,
        decode_encoder_feedback,
    ),
    MessageSpec(
        CmdId.WHEEL_VOLTAGE_CMD,
        "WheelVoltageCmd",
        "Controller",
        WheelVoltageCmd,
        encode_wheel_voltage_cmd,
        decode_wheel_voltage_cmd,
    ),
)
SPEC_BY_CMD: dict[int, MessageSpec] = {s.cmd_id: s for s in MESSAGE_SPECS}
SPEC_BY_TYPE: dict[type, MessageSpec] = {s.type: s for s in MESSAGE_SPECS}
DRIVE_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.sender == "Drive")
CONTROLLER_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.sender == "Controller")


def encode(msg: Message, *, node_id: int = DEFAULT_NODE_ID) -> tuple[int, bytes]:
    """(arbitration_id, sealed 8 data bytes) of any message (dispatch on its type)."""
    spec = SPEC_BY_TYPE.get(type(msg))
    if spec is None:
        raise ConfigError("message", type(msg).__name__, f"one of {[s.name for s in MESSAGE_SPECS]}")
    return frame_id(node_id, spec.cmd_id), spec.encode(msg, node_id=node_id)


def decode(arbitration_id: int, data: FrameData) -> Message | None:
    """Unpack by cmd_id (any node), or None for an unknown cmd_id. Checks nothing else."""
    spec = SPEC_BY_CMD.get(arbitration_id & CMD_ID_MAX)
    return None if spec is None else spec.decode(data)


class RollingCounter:
    """Sender side of the 4-bit E2E counter: `take()` returns 0, 1, ..., 15, 0, ..."""

    __slots__ = ("_next",)

    def __init__(self) -> None:
        self._next = 0

    def reset(self) -> None:
        self._next = 0

    def take(self) -> int:
        c = self._next
        self._next = (c + 1) & 0xF
        return c

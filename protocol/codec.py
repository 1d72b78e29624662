"""Fast pure-function pack/unpack of every ddmr frame, protocol v5 (hot path: int ops).

The DBC (protocol/ddmr.dbc) is the single source of truth; this module is its
hand-written twin, checked bit for bit against cantools by tests/protocol/test_codec.py.
Layout shared by every message (little-endian, DBC @1), the AUTOSAR E2E Profile 5 layout at
offset 0 with a freshness value appended to the CRC data:

    bytes 0-1     CRC-16/CCITT-FALSE over bytes 2..7, then the freshness value: the
                  frame's 32-bit count n, the sender's session, the receiver's session as
                  the sender knows it (4 bytes LE each), then data ID low, data ID high
                  (stored low byte first); the data ID is the 11-bit arbitration ID
    byte 2        counter bits 0-7 (n's low bits, the Profile 5 counter position)
    byte 3 ...    message specific: the 12-bit counters continue in byte 3 bits 0-3;
                  bits no signal covers are sent as 0, ignored on receive

IDs are ODrive CANSimple style: arbitration_id = node_id << 5 | cmd_id (11 bit).

Counters are the low bits of n, the sender's count of that message since its session pair
(own session, peer session) last changed: WheelVoltageCmd, DriveControl: 12 bit (+1 per
frame sent). EncoderFeedback: the drive's sample count (+1 per drive period, in every state,
from 0 when its pair began), also its E2E counter. DriveStatus, DriveDiagnostics,
ControllerHeartbeat: 8 bit. DriveSession / ControllerSession announce the sessions; their
8-bit counter is not checked and their CRC takes n = 0 (protocol.e2e).

The host link (a host tool or planner <-> the controller, same node_id, cmd_ids 0x0D-0x17;
the drive takes none of them) has the same rules with its own pair (controller S, host S):
HostSession / ControllerHostSession announce them, ParamRequest / ParamResponse (4-bit
counters: one request in flight, answered before the next) are the parameter service,
ControllerStatus (8 bit) carries the active parameter set's signature; RefSample and
VelocitySetpoint are the reference stream, StatePose / StateHeading / StateWheels /
StateEso the state stream (8-bit counters; firmware_model.refstream is the controller side).

Messages are NamedTuples of raw integers (the DBC's raw values): voltages in mV, counts
as uint16 (wrapping). `encode_*` seals (computes the CRC with the freshness value `fv` =
(n, sender session, receiver session), by default (counter, 0, 0)); `decode_*` only unpacks,
checking nothing: the receive-side checks are protocol.e2e's job.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum, IntFlag
from typing import NamedTuple

from common.errors import ConfigError
from protocol.crc16 import CRC16_INIT, CRC16_TABLE, fv_bytes

PROTOCOL_VERSION = 5  # byte 3 of DriveStatus, ControllerHeartbeat and the session frames; a peer on another version is refused
DEFAULT_NODE_ID = 1  # the node the shipped DBC's frame IDs are written for
NODE_ID_MAX = 0x3F  # 6 bits
CMD_ID_MAX = 0x1F  # 5 bits
FRAME_DLC = 8
ENCODER_BITS = 16
ENCODER_MODULUS = 1 << ENCODER_BITS  # wire counts wrap here; receivers unwrap by difference
SAMPLE_COUNT_BITS = 12
SAMPLE_COUNT_MODULUS = 1 << SAMPLE_COUNT_BITS
ECHO_MODULUS = 16  # cmd_counter_echo: the low 4 bits of the applied command's counter
MV_MAX = 0x7FFF  # int16 mV: +/-32.767 V
SESSION_MAX = 0xFFFF_FFFF  # sessions 1..2^32 - 1; 0 means "none known"
N_MAX = 0xFFFF_FFFF  # the freshness count n is 32 bits

FrameData = bytes | bytearray | memoryview  # what python-can and sockets hand us


class CmdId(IntEnum):
    """cmd_id field (low 5 bits of the arbitration ID); numbers follow ODrive where it has one."""

    DRIVE_STATUS = 0x01  # heartbeat, like ODrive's 0x001
    DRIVE_CONTROL = 0x02  # enable / disable / clear fault
    CONTROLLER_HEARTBEAT = 0x03
    DRIVE_DIAGNOSTICS = 0x04  # the drive's receive error counters
    DRIVE_SESSION = 0x05  # the drive's session announce
    CONTROLLER_SESSION = 0x06  # the controller's session announce
    DRIVE_IDENTITY = 0x07  # the drive's versions and watchdog
    DRIVE_CONSTANTS = 0x08  # the robot constants the drive works with (counts/rev, supply)
    ENCODER_FEEDBACK = 0x09  # like ODrive's Get_Encoder_Estimates
    WHEEL_VOLTAGE_CMD = 0x0C  # like ODrive's Set_Input_Vel slot
    # the host link (a host tool or planner <-> the controller; the drive takes none of them)
    HOST_SESSION = 0x0D  # the host's session announce
    CONTROLLER_HOST_SESSION = 0x0E  # the controller's session announce to the host
    PARAM_REQUEST = 0x0F  # read / stage / commit a parameter word (like ODrive's Read/Write_Param)
    PARAM_RESPONSE = 0x10  # the controller's answer to each request
    CONTROLLER_STATUS = 0x11  # the controller's state and its active parameter set's signature
    # the reference stream (host -> controller) and the state stream (controller -> host)
    REF_SAMPLE = 0x12  # one part of an outer tick's reference sample (five parts a sample)
    VELOCITY_SETPOINT = 0x13  # velocity mode: (v, w) as cmd_vel
    STATE_POSE = 0x14  # the odometry pose (x, y) of the COM point
    STATE_HEADING = 0x15  # heading, the outer tick it belongs to, mode and flags
    STATE_WHEELS = 0x16  # both wheels' counts and the missing-sample count
    STATE_ESO = 0x17  # the ESO's disturbance estimates


COUNTER_BITS: dict[int, int] = {
    CmdId.DRIVE_STATUS: 8,
    CmdId.DRIVE_CONTROL: 12,
    CmdId.CONTROLLER_HEARTBEAT: 8,
    CmdId.DRIVE_DIAGNOSTICS: 8,
    CmdId.DRIVE_IDENTITY: 8,
    CmdId.DRIVE_CONSTANTS: 8,
    CmdId.DRIVE_SESSION: 8,
    CmdId.CONTROLLER_SESSION: 8,
    CmdId.ENCODER_FEEDBACK: SAMPLE_COUNT_BITS,
    CmdId.WHEEL_VOLTAGE_CMD: 12,
    CmdId.HOST_SESSION: 8,
    CmdId.CONTROLLER_HOST_SESSION: 8,
    CmdId.PARAM_REQUEST: 4,
    CmdId.PARAM_RESPONSE: 4,
    CmdId.CONTROLLER_STATUS: 8,
    CmdId.REF_SAMPLE: 8,
    CmdId.VELOCITY_SETPOINT: 8,
    CmdId.STATE_POSE: 8,
    CmdId.STATE_HEADING: 8,
    CmdId.STATE_WHEELS: 8,
    CmdId.STATE_ESO: 8,
}
# the session announce frames (counter, protocol_version, session; CRC with n = 0)
SESSION_CMDS: frozenset[int] = frozenset(
    (CmdId.DRIVE_SESSION, CmdId.CONTROLLER_SESSION, CmdId.HOST_SESSION, CmdId.CONTROLLER_HOST_SESSION)
)
# data messages that carry protocol_version in byte 3 (the heartbeats; a v1/v2 peer's
# heartbeat is told by its old CRC)
HEARTBEAT_CMDS: frozenset[int] = frozenset((CmdId.DRIVE_STATUS, CmdId.CONTROLLER_HEARTBEAT))


class DriveState(IntEnum):
    INIT = 0
    READY = 1
    RUNNING = 2
    FAULT = 3


class DriveRequest(IntEnum):
    NONE = 0
    ENABLE = 1  # READY -> RUNNING
    DISABLE = 2  # RUNNING -> READY
    CLEAR_FAULT = 3  # FAULT -> READY: communication faults only (refused while a hardware fault is latched)
    OPERATOR_CLEAR = 4  # FAULT -> READY, hardware faults too (refused while a cause is present); never automatic
    SET_NODE_ID = 5  # READY only: store cmd_next (0..63) as the node ID; the drive reboots on it


class ClearRefusal(IntEnum):
    """DriveStatus.clear_refusal: why the drive refused the last clear request (0 after a clear)."""

    NONE = 0
    BUS_OFF = 1  # its CAN controller is still bus-off
    CAUSE_PRESENT = 2  # a hardware fault's cause still holds (the board still reports it)
    OPERATOR_CLEAR_REQUIRED = 3  # a bare CLEAR_FAULT while a hardware fault is latched


class ControllerState(IntEnum):
    INIT = 0
    RUNNING = 1
    HOLD = 2  # feedback stale: holding the last command
    SAFE_STOP = 3  # feedback lost beyond its timeout, or the bus is off: commanding 0 V


class ParamOp(IntEnum):
    """ParamRequest.op: what the host asks of the controller's parameter set."""

    READ = 0  # the active word
    READ_STAGED = 1  # the staged word
    WRITE = 2  # stage value as the word (bounds checked); applies nothing
    COMMIT = 3  # take the whole staged set: value = its CRC-32 (bit pattern); only while disabled
    DISCARD = 4  # staged := active


class ParamStatus(IntEnum):
    """ParamResponse.result (0-5: firmware_model.params.ParamResult, the same numbers)."""

    OK = 0
    UNKNOWN_ID = 1  # param_id beyond the set
    OUT_OF_RANGE = 2  # the value is outside the word's bounds: not staged
    NOT_DISABLED = 3  # COMMIT while the controller runs the drive: nothing changes
    CRC_MISMATCH = 4  # COMMIT with another CRC than the staged set's (value: the staged set's CRC)
    REFUSED = 5  # the controller's config check refused the staged set (value: its code)
    BAD_OP = 6  # a reserved op (5-7)
    NO_PARAMS = 7  # this controller has no parameter set (a float controller)


PARAM_ID_MAX = 0x3F  # 6 bits


class VoltageMode(IntEnum):
    VOLTAGE = 0  # 1-7 reserved: the drive treats them as enable = 0


class FaultFlag(IntFlag):
    """DriveStatus.fault_flags bits (10 bits), latched. Two classes: communication faults
    (WATCHDOG, CONTROLLER_LOST, BUS_OFF, CONTROLLER_REBOOT) clear with CLEAR_FAULT, which a
    controller may send on its own within its retry limit; hardware faults (HARDWARE_FAULTS)
    the board raises with its cause (ddmr_drive_board_faults) clear only with OPERATOR_CLEAR
    once the cause is gone."""

    WATCHDOG = 0x001
    CONTROLLER_LOST = 0x002
    OVERVOLTAGE = 0x004
    UNDERVOLTAGE = 0x008
    OVERCURRENT = 0x010
    OVERTEMP = 0x020
    ENCODER = 0x040
    INTERNAL = 0x080
    BUS_OFF = 0x100  # the drive's CAN controller went bus-off (error-passive is only counted)
    CONTROLLER_REBOOT = 0x200  # a new controller session (reboot or renewal) while RUNNING


FAULT_FLAG_BITS = 10
HARDWARE_FAULTS = (
    FaultFlag.OVERVOLTAGE | FaultFlag.UNDERVOLTAGE | FaultFlag.OVERCURRENT | FaultFlag.OVERTEMP
    | FaultFlag.ENCODER | FaultFlag.INTERNAL
)  # 0x0FC: latched until OPERATOR_CLEAR with the cause gone
COMMUNICATION_FAULTS = FaultFlag.WATCHDOG | FaultFlag.CONTROLLER_LOST | FaultFlag.BUS_OFF | FaultFlag.CONTROLLER_REBOOT


def check_fault_causes(causes: object) -> int:
    """The hardware fault causes a board reports (ddmr_drive_board_faults): an int of
    HARDWARE_FAULTS bits, else ConfigError naming the allowed bits."""
    if isinstance(causes, bool) or not isinstance(causes, int) or causes & ~int(HARDWARE_FAULTS) or causes < 0:
        raise ConfigError(
            "fault_causes", causes,
            f"an integer of hardware fault bits (a subset of {int(HARDWARE_FAULTS):#05x}: "
            + ", ".join(str(f.name) for f in FaultFlag if f & HARDWARE_FAULTS) + ")",
        )
    return int(causes)


class WheelVoltageCmd(NamedTuple):
    """Controller -> drive at the inner rate."""

    counter: int  # 0..4095
    enable: bool
    mode: int  # VoltageMode, 0..7
    u_r_mv: int  # int16, 1 mV / LSB
    u_l_mv: int


class EncoderFeedback(NamedTuple):
    """Drive -> controller at the inner rate."""

    sample_count: int  # 0..4095: drive periods since the pair began, mod 4096 (the E2E counter)
    cmd_counter_echo: int  # low 4 bits of the counter of the last WheelVoltageCmd applied
    enc_r: int  # uint16, wraps
    enc_l: int


class DriveStatus(NamedTuple):
    """Drive heartbeat (10 Hz)."""

    counter: int  # 0..255
    protocol_version: int
    session_low: int  # the drive session's low 8 bits (informational)
    state: int  # DriveState, 0..15
    fault_flags: int  # FaultFlag bits, 10 bits
    cmd_age_ms: int  # saturates at 255
    clear_refusal: int = 0  # ClearRefusal, 2 bits: why the last clear request was refused


class DriveDiagnostics(NamedTuple):
    """Drive receive error counters (10 Hz), each mod 256."""

    counter: int
    rx_crc_errors: int
    rx_counter_errors: int
    rx_dlc_errors: int
    watchdog_trips: int
    rx_session_errors: int  # wrong version + wrong session


class DriveIdentity(NamedTuple):
    """What the drive is (1 Hz and at every handshake): checked by the controller before it
    enables the drive."""

    counter: int
    protocol_version: int  # the protocol the board's firmware implements
    firmware_version: int  # uint16, major << 8 | minor
    hardware_revision: int  # uint8
    watchdog_ms: int  # the drive's command watchdog [ms], saturated at 255


class DriveConstants(NamedTuple):
    """The robot constants the drive works with (1 Hz and at every handshake): a controller
    configured for other ones refuses to enable it."""

    counter: int
    counts_per_rev: int  # uint24: encoder counts per wheel revolution (quadrature edges)
    supply_mv: int  # uint16: the H-bridge supply voltage [mV]


class ControllerHeartbeat(NamedTuple):
    """Controller heartbeat (10 Hz). Counters wrap mod 256."""

    counter: int
    protocol_version: int
    session_low: int  # the controller session's low 8 bits (informational)
    state: int  # ControllerState, 0..15
    fb_timeouts: int
    deadline_misses: int


class DriveControl(NamedTuple):
    """Event: a state request to the drive, bound to both nodes' sessions by its CRC."""

    counter: int  # 0..4095
    request: int  # DriveRequest, 0..15
    cmd_next: int  # uint32: n of the next WheelVoltageCmd (the drive resyncs to it on ENABLE)


class DriveSession(NamedTuple):
    """Drive -> controller: the drive's session (at boot, 10 Hz, and in answer)."""

    counter: int  # 0..255, not checked
    protocol_version: int
    session: int  # uint32, 1..2^32 - 1


class ControllerSession(NamedTuple):
    """Controller -> drive: the controller's session (at boot and renewal, 10 Hz, in answer)."""

    counter: int
    protocol_version: int
    session: int


class HostSession(NamedTuple):
    """Host -> controller: the host's session (at its start, 10 Hz, and in answer)."""

    counter: int
    protocol_version: int
    session: int


class ControllerHostSession(NamedTuple):
    """Controller -> host: the controller's session (the same S as its ControllerSession), its
    CRC folded with the host's session."""

    counter: int
    protocol_version: int
    session: int


class ParamRequest(NamedTuple):
    """Host -> controller, event: one parameter operation."""

    counter: int  # 0..15
    op: int  # ParamOp, 0..7
    param_id: int  # 0..63
    value: int  # int32: the word (WRITE), the set's CRC-32 as int32 (COMMIT), else 0


class ParamResponse(NamedTuple):
    """Controller -> host, event: the answer to one ParamRequest."""

    counter: int  # 0..15
    op: int  # the request's op
    result: int  # ParamStatus, 0..7
    param_id: int  # the request's param_id
    value: int  # int32: the word (READ, WRITE), the signature (COMMIT OK, DISCARD), the staged CRC (CRC_MISMATCH), the code (REFUSED)


class ControllerStatus(NamedTuple):
    """Controller -> host (10 Hz): state, config check code, active parameter set signature."""

    counter: int
    state: int  # ControllerState, 0..7
    cfg_err: int  # the config check's code of the bound set (0: accepted), 0..31
    param_signature: int  # uint32: CRC-32 of the active parameter words (0: no parameter set)


class RefPart(IntEnum):
    """RefSample.part: which word of the sample the frame carries (the controller's Q formats)."""

    X_R = 0  # Q11.20 m
    Y_R = 1  # Q11.20 m
    TH_R = 2  # BAM32 (one turn = 2^32), sent as the int32 of the same bits
    V_R = 3  # Q7.24 m/s
    W_R = 4  # Q7.24 rad/s


REF_PARTS = len(RefPart)  # five frames a sample
REF_STAMP_BITS = 5  # RefSample.stamp: the outer tick index mod 32


class RefMode(IntEnum):
    """StateHeading.mode: where the controller's reference comes from."""

    IDLE = 0  # no reference yet: the robot holds its pose
    TRAJECTORY = 1  # RefSample stream
    VELOCITY = 2  # VelocitySetpoint stream
    STOPPING = 3  # a stream timed out or the host asked for 0: decelerating to rest


class RefSample(NamedTuple):
    """Host -> controller, outer rate x 5: one word of the reference sample for outer tick
    `stamp` (mod 32); the five parts of one stamp make the sample."""

    counter: int
    part: int  # RefPart, 0..7 (5..7 refused)
    stamp: int  # 0..31: the outer tick index mod 32
    value: int  # int32: the word in the part's Q format


class VelocitySetpoint(NamedTuple):
    """Host -> controller (>= 10 Hz while in velocity mode): body velocity setpoint."""

    counter: int
    v_mmps: int  # int16, mm/s
    w_mradps: int  # int16, mrad/s


class StatePose(NamedTuple):
    """Controller -> host, every outer tick while a host is known: the odometry COM pose."""

    counter: int
    x_mm: int  # int20, mm (saturated at +/-524.287 m)
    y_mm: int  # int20, mm


class StateHeading(NamedTuple):
    """Controller -> host, with StatePose (same counter)."""

    counter: int
    theta_bam16: int  # uint16: the heading, one turn = 65536
    outer_index: int  # uint16: the controller's outer tick index mod 65536 (0 at tick 0)
    mode: int  # RefMode
    saturated: int  # 1: a voltage or state saturated in the last outer period
    extrapolated: int  # 1: this outer tick's sample was missing (extrapolated)


class StateWheels(NamedTuple):
    """Controller -> host, with StatePose: both wheels' counts (as EncoderFeedback's)."""

    counter: int
    enc_r: int  # uint16
    enc_l: int  # uint16
    ref_missing: int  # uint8: missing samples since tick 0, mod 256


class StateEso(NamedTuple):
    """Controller -> host, with StatePose: the ESO's disturbance estimates, the controller's
    and the drive's states and the drive's fault bit."""

    counter: int
    f0hat_v_mmps2: int  # int16, mm/s^2 (saturated)
    f0hat_w_mradps2: int  # int16, mrad/s^2 (saturated)
    ctrl_state: int = 0  # ControllerState at this outer tick
    drive_state: int = 0  # DriveState as last reported (INIT while none has come)
    drive_fault: int = 0  # 1: the drive's last DriveStatus had fault flags set


Message = (
    WheelVoltageCmd | EncoderFeedback | DriveStatus | DriveDiagnostics | ControllerHeartbeat | DriveControl
    | DriveSession | ControllerSession | DriveIdentity | DriveConstants | HostSession | ControllerHostSession
    | ParamRequest | ParamResponse | ControllerStatus | RefSample | VelocitySetpoint | StatePose | StateHeading
    | StateWheels | StateEso
)
# (n, sender session, receiver session as the sender knows it): the freshness value
Freshness = tuple[int, int, int]

# (field, start bit, length, signed) after the 16-bit CRC, as in the DBC
Layout = tuple[tuple[str, int, int, bool], ...]
LAYOUTS: dict[int, Layout] = {
    CmdId.DRIVE_STATUS: (
        ("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session_low", 32, 8, False),
        ("state", 40, 4, False), ("fault_flags", 44, 10, False), ("cmd_age_ms", 56, 8, False),
        ("clear_refusal", 54, 2, False),
    ),
    CmdId.DRIVE_CONTROL: (
        ("counter", 16, 12, False), ("request", 28, 4, False), ("cmd_next", 32, 32, False),
    ),
    CmdId.DRIVE_SESSION: (("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session", 32, 32, False)),
    CmdId.CONTROLLER_SESSION: (
        ("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session", 32, 32, False),
    ),
    CmdId.CONTROLLER_HEARTBEAT: (
        ("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session_low", 32, 8, False),
        ("state", 40, 4, False), ("fb_timeouts", 48, 8, False), ("deadline_misses", 56, 8, False),
    ),
    CmdId.DRIVE_DIAGNOSTICS: (
        ("counter", 16, 8, False), ("rx_crc_errors", 24, 8, False), ("rx_counter_errors", 32, 8, False),
        ("rx_dlc_errors", 40, 8, False), ("watchdog_trips", 48, 8, False), ("rx_session_errors", 56, 8, False),
    ),
    CmdId.DRIVE_IDENTITY: (
        ("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("firmware_version", 32, 16, False),
        ("hardware_revision", 48, 8, False), ("watchdog_ms", 56, 8, False),
    ),
    CmdId.DRIVE_CONSTANTS: (("counter", 16, 8, False), ("counts_per_rev", 24, 24, False), ("supply_mv", 48, 16, False)),
    CmdId.ENCODER_FEEDBACK: (
        ("sample_count", 16, 12, False), ("cmd_counter_echo", 28, 4, False), ("enc_r", 32, 16, False),
        ("enc_l", 48, 16, False),
    ),
    CmdId.WHEEL_VOLTAGE_CMD: (
        ("counter", 16, 12, False), ("enable", 28, 1, False), ("mode", 29, 3, False), ("u_r_mv", 32, 16, True),
        ("u_l_mv", 48, 16, True),
    ),
    CmdId.HOST_SESSION: (("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session", 32, 32, False)),
    CmdId.CONTROLLER_HOST_SESSION: (
        ("counter", 16, 8, False), ("protocol_version", 24, 8, False), ("session", 32, 32, False),
    ),
    CmdId.PARAM_REQUEST: (
        ("counter", 16, 4, False), ("op", 20, 3, False), ("param_id", 26, 6, False), ("value", 32, 32, True),
    ),
    CmdId.PARAM_RESPONSE: (
        ("counter", 16, 4, False), ("op", 20, 3, False), ("result", 23, 3, False), ("param_id", 26, 6, False),
        ("value", 32, 32, True),
    ),
    CmdId.CONTROLLER_STATUS: (
        ("counter", 16, 8, False), ("state", 24, 3, False), ("cfg_err", 27, 5, False),
        ("param_signature", 32, 32, False),
    ),
    CmdId.REF_SAMPLE: (("counter", 16, 8, False), ("part", 24, 3, False), ("stamp", 27, 5, False), ("value", 32, 32, True)),
    CmdId.VELOCITY_SETPOINT: (("counter", 16, 8, False), ("v_mmps", 32, 16, True), ("w_mradps", 48, 16, True)),
    CmdId.STATE_POSE: (("counter", 16, 8, False), ("x_mm", 24, 20, True), ("y_mm", 44, 20, True)),
    CmdId.STATE_HEADING: (
        ("counter", 16, 8, False), ("theta_bam16", 24, 16, False), ("outer_index", 40, 16, False),
        ("mode", 56, 2, False), ("saturated", 58, 1, False), ("extrapolated", 59, 1, False),
    ),
    CmdId.STATE_WHEELS: (("counter", 16, 8, False), ("enc_r", 24, 16, False), ("enc_l", 40, 16, False),
                         ("ref_missing", 56, 8, False)),
    CmdId.STATE_ESO: (("counter", 16, 8, False), ("f0hat_v_mmps2", 24, 16, True), ("f0hat_w_mradps2", 40, 16, True),
                      ("ctrl_state", 56, 2, False), ("drive_state", 58, 2, False), ("drive_fault", 60, 1, False)),
}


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

    The exported C has no volts (its helper is `ddmr_wheel_voltage_cmd_u_r_from_mv()`,
    integer mV); tests/protocol/test_export.py holds this to C99 round(). Symmetric
    saturation (never -32768) so that negating a command cannot overflow.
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


def wrap_diff(new: int, old: int, modulus: int) -> int:
    """The wrap-safe difference new - old of two counts modulo `modulus`, in
    [-modulus / 2, modulus / 2) (right while the true change is inside that range)."""
    h = modulus >> 1
    return ((new - old + h) % modulus) - h


def _seal(data_id: int, body: int, fv: Freshness) -> bytes:
    """Frame bytes from the 48-bit body (bytes 2..7 as an int), the CRC in bytes 0-1 over the
    body, the freshness value and the data ID."""
    raw = body.to_bytes(6, "little")
    table = CRC16_TABLE
    crc = CRC16_INIT
    for byte in raw + fv_bytes(*fv):
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ byte]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (data_id & 0xFF)]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (data_id >> 8)]
    return bytes((crc & 0xFF, crc >> 8)) + raw


def _fv(name: str, msg: tuple[int, ...], fv: Freshness | None) -> Freshness:
    """The freshness value to seal with: `fv`, checked, or (counter, 0, 0) (a frame outside
    any session pair: the codec and cantools round trips)."""
    if fv is None:
        return (int(msg[0]), 0, 0)
    n, s_tx, s_rx = fv
    for field, v, hi in (("n", n, N_MAX), ("s_sender", s_tx, SESSION_MAX), ("s_receiver", s_rx, SESSION_MAX)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= hi:
            raise ConfigError(f"{name}.fv.{field}", v, f"an integer in [0, {hi}]")
    return fv


def _pack(name: str, cmd: int, msg: tuple[int, ...], node_id: int, fv: Freshness | None) -> bytes:
    """Generic packing by LAYOUTS with a range check that names the field."""
    body = 0
    for (field, start, length, signed), v in zip(LAYOUTS[cmd], msg, strict=True):
        v = int(v)
        if signed:
            lo, hi = -(1 << (length - 1)), (1 << (length - 1)) - 1
        else:
            lo, hi = 0, (1 << length) - 1
        if not lo <= v <= hi:
            raise ConfigError(f"{name}.{field}", v, f"an integer in [{lo}, {hi}]")
        body |= (v & ((1 << length) - 1)) << (start - 16)
    return _seal((node_id << 5) | cmd, body, _fv(name, msg, fv))


def _unpack(cmd: int, data: FrameData) -> list[int]:
    v = int.from_bytes(bytes(data[:8]).ljust(8, b"\0"), "little")
    out = []
    for _field, start, length, signed in LAYOUTS[cmd]:
        x = (v >> start) & ((1 << length) - 1)
        if signed and x >> (length - 1):
            x -= 1 << length
        out.append(x)
    return out


# --- encode (seal) -------------------------------------------------------------------


def encode_wheel_voltage_cmd(
    msg: WheelVoltageCmd, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    counter, enable, mode, u_r, u_l = msg
    if not (0 <= counter <= 0xFFF and 0 <= mode <= 7 and -32768 <= u_r <= 32767 and -32768 <= u_l <= 32767):
        return _pack(
            "WheelVoltageCmd", CmdId.WHEEL_VOLTAGE_CMD, (counter, int(bool(enable)), mode, u_r, u_l), node_id, fv
        )
    body = counter | (1 << 12 if enable else 0) | (mode << 13) | ((u_r & 0xFFFF) << 16) | ((u_l & 0xFFFF) << 32)
    return _seal((node_id << 5) | CmdId.WHEEL_VOLTAGE_CMD, body, _fv("WheelVoltageCmd", msg, fv))


def encode_encoder_feedback(
    msg: EncoderFeedback, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    sc, echo, enc_r, enc_l = msg
    if not (0 <= sc <= 0xFFF and 0 <= echo <= 15 and 0 <= enc_r <= 0xFFFF and 0 <= enc_l <= 0xFFFF):
        return _pack("EncoderFeedback", CmdId.ENCODER_FEEDBACK, msg, node_id, fv)
    body = sc | (echo << 12) | (enc_r << 16) | (enc_l << 32)
    return _seal((node_id << 5) | CmdId.ENCODER_FEEDBACK, body, _fv("EncoderFeedback", msg, fv))


def encode_drive_status(msg: DriveStatus, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("DriveStatus", CmdId.DRIVE_STATUS, msg, node_id, fv)


def encode_drive_diagnostics(
    msg: DriveDiagnostics, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack("DriveDiagnostics", CmdId.DRIVE_DIAGNOSTICS, msg, node_id, fv)


def encode_drive_identity(msg: DriveIdentity, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("DriveIdentity", CmdId.DRIVE_IDENTITY, msg, node_id, fv)


def encode_drive_constants(
    msg: DriveConstants, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack("DriveConstants", CmdId.DRIVE_CONSTANTS, msg, node_id, fv)


def encode_controller_heartbeat(
    msg: ControllerHeartbeat, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack("ControllerHeartbeat", CmdId.CONTROLLER_HEARTBEAT, msg, node_id, fv)


def encode_drive_control(msg: DriveControl, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("DriveControl", CmdId.DRIVE_CONTROL, msg, node_id, fv)


def encode_drive_session(msg: DriveSession, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    """`fv` = (0, the drive's session, the fold); None: (0, msg.session, 0), a hello."""
    return _pack("DriveSession", CmdId.DRIVE_SESSION, msg, node_id, (0, msg.session, 0) if fv is None else fv)


def encode_controller_session(
    msg: ControllerSession, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack("ControllerSession", CmdId.CONTROLLER_SESSION, msg, node_id, (0, msg.session, 0) if fv is None else fv)


def encode_host_session(msg: HostSession, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    """`fv` = (0, the host's session, the fold); None: a hello."""
    return _pack("HostSession", CmdId.HOST_SESSION, msg, node_id, (0, msg.session, 0) if fv is None else fv)


def encode_controller_host_session(
    msg: ControllerHostSession, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack(
        "ControllerHostSession", CmdId.CONTROLLER_HOST_SESSION, msg, node_id, (0, msg.session, 0) if fv is None else fv
    )


def encode_param_request(msg: ParamRequest, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("ParamRequest", CmdId.PARAM_REQUEST, msg, node_id, fv)


def encode_param_response(msg: ParamResponse, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("ParamResponse", CmdId.PARAM_RESPONSE, msg, node_id, fv)


def encode_controller_status(
    msg: ControllerStatus, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None
) -> bytes:
    return _pack("ControllerStatus", CmdId.CONTROLLER_STATUS, msg, node_id, fv)


def encode_ref_sample(msg: RefSample, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("RefSample", CmdId.REF_SAMPLE, msg, node_id, fv)


def encode_velocity_setpoint(msg: VelocitySetpoint, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("VelocitySetpoint", CmdId.VELOCITY_SETPOINT, msg, node_id, fv)


def encode_state_pose(msg: StatePose, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("StatePose", CmdId.STATE_POSE, msg, node_id, fv)


def encode_state_heading(msg: StateHeading, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("StateHeading", CmdId.STATE_HEADING, msg, node_id, fv)


def encode_state_wheels(msg: StateWheels, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("StateWheels", CmdId.STATE_WHEELS, msg, node_id, fv)


def encode_state_eso(msg: StateEso, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> bytes:
    return _pack("StateEso", CmdId.STATE_ESO, msg, node_id, fv)


# --- decode (unpack only) ------------------------------------------------------------


def decode_wheel_voltage_cmd(data: FrameData) -> WheelVoltageCmd:
    v = int.from_bytes(data[:8], "little")
    u_r = (v >> 32) & 0xFFFF
    u_l = (v >> 48) & 0xFFFF
    return WheelVoltageCmd(
        (v >> 16) & 0xFFF,
        bool((v >> 28) & 1),
        (v >> 29) & 0x7,
        u_r - 0x10000 if u_r & 0x8000 else u_r,
        u_l - 0x10000 if u_l & 0x8000 else u_l,
    )


def decode_encoder_feedback(data: FrameData) -> EncoderFeedback:
    v = int.from_bytes(data[:8], "little")
    return EncoderFeedback((v >> 16) & 0xFFF, (v >> 28) & 0xF, (v >> 32) & 0xFFFF, (v >> 48) & 0xFFFF)


def decode_drive_status(data: FrameData) -> DriveStatus:
    return DriveStatus(*_unpack(CmdId.DRIVE_STATUS, data))


def decode_drive_diagnostics(data: FrameData) -> DriveDiagnostics:
    return DriveDiagnostics(*_unpack(CmdId.DRIVE_DIAGNOSTICS, data))


def decode_drive_identity(data: FrameData) -> DriveIdentity:
    return DriveIdentity(*_unpack(CmdId.DRIVE_IDENTITY, data))


def decode_drive_constants(data: FrameData) -> DriveConstants:
    return DriveConstants(*_unpack(CmdId.DRIVE_CONSTANTS, data))


def decode_controller_heartbeat(data: FrameData) -> ControllerHeartbeat:
    return ControllerHeartbeat(*_unpack(CmdId.CONTROLLER_HEARTBEAT, data))


def decode_drive_control(data: FrameData) -> DriveControl:
    return DriveControl(*_unpack(CmdId.DRIVE_CONTROL, data))


def decode_drive_session(data: FrameData) -> DriveSession:
    return DriveSession(*_unpack(CmdId.DRIVE_SESSION, data))


def decode_controller_session(data: FrameData) -> ControllerSession:
    return ControllerSession(*_unpack(CmdId.CONTROLLER_SESSION, data))


def decode_host_session(data: FrameData) -> HostSession:
    return HostSession(*_unpack(CmdId.HOST_SESSION, data))


def decode_controller_host_session(data: FrameData) -> ControllerHostSession:
    return ControllerHostSession(*_unpack(CmdId.CONTROLLER_HOST_SESSION, data))


def decode_param_request(data: FrameData) -> ParamRequest:
    return ParamRequest(*_unpack(CmdId.PARAM_REQUEST, data))


def decode_param_response(data: FrameData) -> ParamResponse:
    return ParamResponse(*_unpack(CmdId.PARAM_RESPONSE, data))


def decode_controller_status(data: FrameData) -> ControllerStatus:
    return ControllerStatus(*_unpack(CmdId.CONTROLLER_STATUS, data))


def decode_ref_sample(data: FrameData) -> RefSample:
    return RefSample(*_unpack(CmdId.REF_SAMPLE, data))


def decode_velocity_setpoint(data: FrameData) -> VelocitySetpoint:
    return VelocitySetpoint(*_unpack(CmdId.VELOCITY_SETPOINT, data))


def decode_state_pose(data: FrameData) -> StatePose:
    return StatePose(*_unpack(CmdId.STATE_POSE, data))


def decode_state_heading(data: FrameData) -> StateHeading:
    return StateHeading(*_unpack(CmdId.STATE_HEADING, data))


def decode_state_wheels(data: FrameData) -> StateWheels:
    return StateWheels(*_unpack(CmdId.STATE_WHEELS, data))


def decode_state_eso(data: FrameData) -> StateEso:
    return StateEso(*_unpack(CmdId.STATE_ESO, data))


class MessageSpec(NamedTuple):
    """What the rest of hil needs to know about one message, keyed by cmd_id."""

    cmd_id: CmdId
    name: str  # the DBC message name
    sender: str  # "Controller", "Drive" or "Host" (DBC node names)
    type: type
    encode: Callable[..., bytes]
    decode: Callable[[FrameData], Message]
    receiver: str  # the one node that takes it (the DBC's receiver of its signals)


def _spec(cmd: CmdId, name: str, sender: str, receiver: str, typ: type, enc: Callable[..., bytes],
          dec: Callable[[FrameData], Message]) -> MessageSpec:
    return MessageSpec(cmd, name, sender, typ, enc, dec, receiver)


MESSAGE_SPECS: tuple[MessageSpec, ...] = (
    _spec(CmdId.DRIVE_STATUS, "DriveStatus", "Drive", "Controller", DriveStatus, encode_drive_status,
          decode_drive_status),
    _spec(CmdId.DRIVE_CONTROL, "DriveControl", "Controller", "Drive", DriveControl, encode_drive_control,
          decode_drive_control),
    _spec(CmdId.CONTROLLER_HEARTBEAT, "ControllerHeartbeat", "Controller", "Drive", ControllerHeartbeat,
          encode_controller_heartbeat, decode_controller_heartbeat),
    _spec(CmdId.DRIVE_DIAGNOSTICS, "DriveDiagnostics", "Drive", "Controller", DriveDiagnostics,
          encode_drive_diagnostics, decode_drive_diagnostics),
    _spec(CmdId.DRIVE_SESSION, "DriveSession", "Drive", "Controller", DriveSession, encode_drive_session,
          decode_drive_session),
    _spec(CmdId.DRIVE_IDENTITY, "DriveIdentity", "Drive", "Controller", DriveIdentity, encode_drive_identity,
          decode_drive_identity),
    _spec(CmdId.DRIVE_CONSTANTS, "DriveConstants", "Drive", "Controller", DriveConstants, encode_drive_constants,
          decode_drive_constants),
    _spec(CmdId.CONTROLLER_SESSION, "ControllerSession", "Controller", "Drive", ControllerSession,
          encode_controller_session, decode_controller_session),
    _spec(CmdId.ENCODER_FEEDBACK, "EncoderFeedback", "Drive", "Controller", EncoderFeedback,
          encode_encoder_feedback, decode_encoder_feedback),
    _spec(CmdId.WHEEL_VOLTAGE_CMD, "WheelVoltageCmd", "Controller", "Drive", WheelVoltageCmd,
          encode_wheel_voltage_cmd, decode_wheel_voltage_cmd),
    _spec(CmdId.HOST_SESSION, "HostSession", "Host", "Controller", HostSession, encode_host_session,
          decode_host_session),
    _spec(CmdId.CONTROLLER_HOST_SESSION, "ControllerHostSession", "Controller", "Host", ControllerHostSession,
          encode_controller_host_session, decode_controller_host_session),
    _spec(CmdId.PARAM_REQUEST, "ParamRequest", "Host", "Controller", ParamRequest, encode_param_request,
          decode_param_request),
    _spec(CmdId.PARAM_RESPONSE, "ParamResponse", "Controller", "Host", ParamResponse, encode_param_response,
          decode_param_response),
    _spec(CmdId.CONTROLLER_STATUS, "ControllerStatus", "Controller", "Host", ControllerStatus,
          encode_controller_status, decode_controller_status),
    _spec(CmdId.REF_SAMPLE, "RefSample", "Host", "Controller", RefSample, encode_ref_sample, decode_ref_sample),
    _spec(CmdId.VELOCITY_SETPOINT, "VelocitySetpoint", "Host", "Controller", VelocitySetpoint, encode_velocity_setpoint, decode_velocity_setpoint),
    _spec(CmdId.STATE_POSE, "StatePose", "Controller", "Host", StatePose, encode_state_pose, decode_state_pose),
    _spec(CmdId.STATE_HEADING, "StateHeading", "Controller", "Host", StateHeading, encode_state_heading, decode_state_heading),
    _spec(CmdId.STATE_WHEELS, "StateWheels", "Controller", "Host", StateWheels, encode_state_wheels, decode_state_wheels),
    _spec(CmdId.STATE_ESO, "StateEso", "Controller", "Host", StateEso, encode_state_eso, decode_state_eso),
)
SPEC_BY_CMD: dict[int, MessageSpec] = {s.cmd_id: s for s in MESSAGE_SPECS}
SPEC_BY_TYPE: dict[type, MessageSpec] = {s.type: s for s in MESSAGE_SPECS}
# the drive link (controller <-> drive) and the host link (host <-> controller)
DRIVE_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.sender == "Drive")
CONTROLLER_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.receiver == "Drive")
HOST_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.sender == "Host")
CONTROLLER_HOST_TX_CMDS: frozenset[int] = frozenset(s.cmd_id for s in MESSAGE_SPECS if s.receiver == "Host")


def encode(msg: Message, *, node_id: int = DEFAULT_NODE_ID, fv: Freshness | None = None) -> tuple[int, bytes]:
    """(arbitration_id, sealed 8 data bytes) of any message (dispatch on its type)."""
    spec = SPEC_BY_TYPE.get(type(msg))
    if spec is None:
        raise ConfigError("message", type(msg).__name__, f"one of {[s.name for s in MESSAGE_SPECS]}")
    return frame_id(node_id, spec.cmd_id), spec.encode(msg, node_id=node_id, fv=fv)


def decode(arbitration_id: int, data: FrameData) -> Message | None:
    """Unpack by cmd_id (any node), or None for an unknown cmd_id. Checks nothing else."""
    spec = SPEC_BY_CMD.get(arbitration_id & CMD_ID_MAX)
    return None if spec is None else spec.decode(data)


class RollingCounter:
    """Sender side of an E2E counter: `take()` returns 0, 1, ..., 2^bits - 1, 0, ..."""

    __slots__ = ("_mask", "_next")

    def __init__(self, bits: int = 12) -> None:
        self._mask = (1 << bits) - 1
        self._next = 0

    def reset(self) -> None:
        self._next = 0

    def take(self) -> int:
        c = self._next
        self._next = (c + 1) & self._mask
        return c


# sessions drawn from the wall clock count 100 ms units from here (2^32 of them: 13.6 years)
SESSION_EPOCH_S = 1_767_225_600.0  # 2026-01-01T00:00:00Z
_last_session_drawn = 0


def new_session(previous: int = 0, *, now_s: float | None = None) -> int:
    """A session for a node that keeps no counter of its own (an emulator started by hand):
    the wall clock in 100 ms units since 2026-01-01 UTC, strictly greater than `previous`
    and than every session this process drew before (a board: its NVM counter + 1, written
    before the first frame). Raises ConfigError past 2^32 - 1 (the year 2039)."""
    global _last_session_drawn
    import time

    t = time.time() if now_s is None else now_s
    s = max(int((t - SESSION_EPOCH_S) * 10.0), previous + 1, _last_session_drawn + 1, 1)
    if s > SESSION_MAX:
        raise ConfigError("session", s, f"an integer in [1, {SESSION_MAX}] (the clock is past 2039)")
    _last_session_drawn = s
    return s

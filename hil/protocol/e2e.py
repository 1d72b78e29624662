"""Receiver side of the E2E protection (protocol v2): classify every received frame, count
every reason.

Checks, in order (the first failing one is the frame's reason):

1. ERROR_FRAME   a CAN error frame (SocketCAN delivers them with CAN_ERR_FLAG): counted,
                 its class decoded (bus-off, error-passive, restarted), never data
2. NOT_DATA      remote or CAN FD frame                          -> rejected
3. UNKNOWN_ID    extended ID, other node, or a cmd this side does not receive -> rejected
4. WRONG_DLC     DLC != 8                                        -> rejected
5. BAD_CRC       bytes 0-1 != the Profile 5 CRC-16               -> rejected
6. WRONG_VERSION DriveStatus / ControllerHeartbeat whose protocol_version is not 2, or a
                 protocol-1 frame (its CRC-8 matches)            -> rejected, `peer_version` kept
7. session       DriveStatus / ControllerHeartbeat carry the sender's boot ID: a new one
                 (the sender rebooted) resets the counter state of every message from that
                 sender, and the frame is accepted as the first (`RxResult.new_session`).
                 DriveControl must name the controller's and the drive's current boot IDs,
                 else WRONG_SESSION (a request from before a reboot is never obeyed).
8. counter, per message, delta = (counter - last accepted) mod 2^bits (12 or 8 bits):
   - first frame after reset/resync/new session: OK (the receiver syncs on it)
   - delta 1: OK
   - delta 0: REPEAT, rejected (a duplicate must never be applied twice)
   - 2 <= delta <= window: SKIP, *accepted*, delta - 1 frames counted lost
   - otherwise STALE, rejected: not newer than the last accepted frame (delta in the upper
     half: a late, reordered or replayed frame, whatever its age within 2^(bits-1) frames)
     or further ahead than the window. window defaults to 2^(bits-1) - 1 (serial-number
     arithmetic, RFC 1982); a node may pass a tighter one per frame.
   A STALE frame never moves the reference, and nothing resynchronises on its own: a
   stale frame after an outage is rejected too. The node resyncs explicitly (boot, a new
   peer boot, ENABLE on the drive, an outage longer than the counter can size).
9. freshness in time, on the periodic streams (TIMED_CMDS: WheelVoltageCmd at the drive,
   EncoderFeedback at the controller) when the node passes its own clock (`now_ticks`,
   whole nominal periods of that stream on the receiver's monotonic clock): the window
   is further capped at the ticks elapsed since the last accepted frame of the ID plus
   FRESHNESS_SLACK_PERIODS (`freshness_window`). A sender cannot have sent more frames
   than that, so a frame old enough for its 12-bit counter to wrap round into the window
   (2048 frames or more) is STALE too, unless it arrives in the narrow band the slack
   and the time since the last accepted frame leave open (docs/PROTOCOL.md).

`classify` never raises: any (id, bytes) pair gets exactly one RxStatus and exactly one
counter increments. C counterpart: `ddmr_e2e_check()` in the exported ddmr_e2e.c
(checks 4, 5 and 8; routing, version and session are the node's switch there), and
`ddmr_e2e_check_fresh()` with check 9.

Above E2E, a node may find an accepted frame physically impossible (a wheel count jump
faster than the motors can turn, a voltage beyond the supply). `reject_implausible()`
then moves that frame from `ok`/`counter_skip` to `implausible` and restores the counter
state from before it, as if it had never arrived.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from enum import IntEnum
from typing import NamedTuple

from hil.protocol.codec import (
    ANNOUNCE_CMDS,
    CONTROLLER_TX_CMDS,
    COUNTER_BITS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    FRAME_DLC,
    PROTOCOL_VERSION,
    SPEC_BY_CMD,
    CmdId,
    FrameData,
    Message,
    frame_id,
)
from hil.protocol.crc8 import e2e_crc as v1_crc8
from hil.protocol.crc16 import CRC16_INIT, CRC16_TABLE
from sim.errors import ConfigError

Decoder = Callable[[FrameData], Message]

# SocketCAN error classes (linux/can/error.h) in the arbitration ID of an error frame
CAN_ERR_CRTL = 0x004  # controller problems, detail in data[1]
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20


# WheelVoltageCmd and EncoderFeedback: one frame per inner period of the sender; the
# receive side may bound their counter delta by the time elapsed (check 9)
TIMED_CMDS = frozenset((CmdId.WHEEL_VOLTAGE_CMD, CmdId.ENCODER_FEEDBACK))

# Slack of the time bound [periods]. The receiver counts elapsed time in whole ticks of
# its own clock, which can read up to 1 period less than the time between the two frames'
# arrivals (tick phase); and the last accepted frame may have been sent up to 1 period
# late (a fixed-rate sender's tick lateness: a loop later than that counts an overrun and
# slips instead) and received up to 1 period late (the receiver's stamp: its deadline).
# 1 + 1 + 1 = 3. Clock rate differences add under 0.01 period over the 2047 the window
# spans at 100 ppm.
FRESHNESS_SLACK_PERIODS = 3


def freshness_window(elapsed_ticks: int, counter_bits: int) -> int:
    """Largest accepted counter delta for a frame `elapsed_ticks` nominal periods (on the
    receiver's clock) after the last accepted one: elapsed + FRESHNESS_SLACK_PERIODS, at
    most 2^(bits-1) - 1. C: `uint16_t ddmr_e2e_fresh_window(uint32_t elapsed_ticks,
    uint8_t counter_bits)` (ddmr_e2e.c). elapsed_ticks is a modulo-2^32 tick difference in
    C; negative values (a clock that went back) are taken as 0."""
    half = (1 << (counter_bits - 1)) - 1
    return min(max(elapsed_ticks, 0) + FRESHNESS_SLACK_PERIODS, half)


class RxStatus(IntEnum):
    OK = 0
    SKIP = 1  # accepted, frames were lost before it
    REPEAT = 2
    STALE = 3  # not newer than the last accepted frame, or beyond the window
    BAD_CRC = 4
    WRONG_DLC = 5
    UNKNOWN_ID = 6
    NOT_DATA = 7
    WRONG_VERSION = 8
    WRONG_SESSION = 9
    ERROR_FRAME = 10


ACCEPTED_STATUSES = frozenset((RxStatus.OK, RxStatus.SKIP))


class RxResult(NamedTuple):
    status: RxStatus
    message: Message | None  # the decoded message when accepted, else None
    lost: int  # frames lost before this one (SKIP only)
    new_session: bool = False  # an announce frame with a new boot ID of its sender

    @property
    def accepted(self) -> bool:
        return self.message is not None


@dataclass(slots=True)
class RxCounters:
    """Running totals of one receiver; `received` = the sum of all the per-reason counts."""

    ok: int = 0
    counter_skip: int = 0
    counter_repeat: int = 0
    counter_stale: int = 0
    bad_crc: int = 0
    wrong_dlc: int = 0
    unknown_id: int = 0
    not_data: int = 0
    wrong_version: int = 0
    wrong_session: int = 0
    error_frames: int = 0
    lost_frames: int = 0  # sum of the gaps behind SKIP frames (not a frame count of its own)
    # passed E2E, then rejected by the node's plausibility check (reject_implausible)
    implausible: int = 0
    # details of error_frames (not frames of their own)
    bus_off: int = 0
    error_passive: int = 0
    bus_restarted: int = 0
    peer_reboots: int = 0  # new boot IDs seen from a known sender

    def reset(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    @property
    def accepted(self) -> int:
        return self.ok + self.counter_skip

    @property
    def rejected(self) -> int:
        return (
            self.counter_repeat + self.counter_stale + self.bad_crc + self.wrong_dlc + self.unknown_id + self.not_data
            + self.wrong_version + self.wrong_session + self.error_frames + self.implausible
        )

    @property
    def received(self) -> int:
        return self.accepted + self.rejected

    @property
    def counter_errors(self) -> int:
        """What DriveDiagnostics.rx_counter_errors carries."""
        return self.counter_skip + self.counter_repeat + self.counter_stale

    @property
    def session_errors(self) -> int:
        return self.wrong_version + self.wrong_session

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d.update(accepted=self.accepted, rejected=self.rejected, received=self.received)
        return d


_COUNTER_NAME = {
    RxStatus.OK: "ok",
    RxStatus.SKIP: "counter_skip",
    RxStatus.REPEAT: "counter_repeat",
    RxStatus.STALE: "counter_stale",
    RxStatus.BAD_CRC: "bad_crc",
    RxStatus.WRONG_DLC: "wrong_dlc",
    RxStatus.UNKNOWN_ID: "unknown_id",
    RxStatus.NOT_DATA: "not_data",
    RxStatus.WRONG_VERSION: "wrong_version",
    RxStatus.WRONG_SESSION: "wrong_session",
    RxStatus.ERROR_FRAME: "error_frames",
}

_REJECT = {s: RxResult(s, None, 0) for s in RxStatus}


def default_window(cmd_id: int) -> int:
    """Largest accepted counter delta by default: 2^(bits-1) - 1 (the newer half)."""
    return (1 << (COUNTER_BITS[cmd_id] - 1)) - 1


class _Route(NamedTuple):
    decoder: Decoder
    cmd: int
    mask: int  # counter mask (2^bits - 1)
    window: int
    sender: str
    timed: bool  # check 9 applies when the node passes now_ticks
    bits: int


class E2EReceiver:
    """Classifies frames for one node's receive side; one counter state per message."""

    __slots__ = ("_last", "_routes", "_tick", "_undo", "boots", "counters", "node_id", "peer_version")

    def __init__(self, *, node_id: int = DEFAULT_NODE_ID, cmd_ids: Iterable[int]) -> None:
        self.node_id = node_id
        self._routes: dict[int, _Route] = {}
        for cmd in cmd_ids:
            if cmd not in SPEC_BY_CMD:
                raise ConfigError("cmd_ids", cmd, f"known cmd ids {sorted(SPEC_BY_CMD)}")
            spec = SPEC_BY_CMD[cmd]
            self._routes[frame_id(node_id, cmd)] = _Route(
                spec.decode, int(cmd), (1 << COUNTER_BITS[cmd]) - 1, default_window(cmd), spec.sender,
                cmd in TIMED_CMDS, COUNTER_BITS[cmd],
            )
        self._last: dict[int, int] = {}  # counter of the last accepted frame, per ID
        self._tick: dict[int, int] = {}  # receiver tick of the last accepted frame (timed IDs)
        # (ID, counter and tick before the last accepted frame, its lost count)
        self._undo: tuple[int, int | None, int | None, int] | None = None
        # current boot ID per sender ("Drive", "Controller"): learnt from its announce
        # frames; a node sets its own (the drive: boots["Drive"] = its boot ID)
        self.boots: dict[str, int] = {}
        self.peer_version: dict[str, int] = {}  # last foreign version seen per sender
        self.counters = RxCounters()

    @classmethod
    def for_controller(cls, *, node_id: int = DEFAULT_NODE_ID) -> E2EReceiver:
        """The controller's receiver: the drive's EncoderFeedback, DriveStatus, DriveDiagnostics."""
        return cls(node_id=node_id, cmd_ids=sorted(DRIVE_TX_CMDS))

    @classmethod
    def for_drive(cls, *, node_id: int = DEFAULT_NODE_ID) -> E2EReceiver:
        """The drive's receiver: WheelVoltageCmd, DriveControl, ControllerHeartbeat."""
        return cls(node_id=node_id, cmd_ids=sorted(CONTROLLER_TX_CMDS))

    @classmethod
    def for_monitor(cls, *, node_id: int = DEFAULT_NODE_ID) -> E2EReceiver:
        """A bus monitor / logger: every message of the node, both directions."""
        return cls(node_id=node_id, cmd_ids=sorted(SPEC_BY_CMD))

    @property
    def arbitration_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._routes))

    def reset(self) -> None:
        """Forget the counter and session state and zero the counters (a node restart)."""
        self._last.clear()
        self._tick.clear()
        self._undo = None
        self.boots.clear()
        self.peer_version.clear()
        self.counters.reset()

    def resync(self, arbitration_id: int | None = None) -> None:
        """Forget the counter state (of one ID, or all): the next accepted frame is taken as
        the first. Only the node calls this, at a point where it knows why."""
        if arbitration_id is None:
            self._last.clear()
            self._tick.clear()
        else:
            self._last.pop(arbitration_id, None)
            self._tick.pop(arbitration_id, None)
        self._undo = None

    def reject_implausible(self, arbitration_id: int) -> bool:
        """The frame just accepted for `arbitration_id` failed the node's plausibility check:
        count it `implausible` instead of `ok`/`counter_skip` and restore the counter state
        from before it. Only the most recent accepted frame can be taken back (call it right
        after `classify`); returns False (nothing changed) otherwise."""
        u = self._undo
        if u is None or u[0] != arbitration_id:
            return False
        self._undo = None
        _, prev_last, prev_tick, lost = u
        if prev_last is None:
            self._last.pop(arbitration_id, None)
        else:
            self._last[arbitration_id] = prev_last
        if prev_tick is None:
            self._tick.pop(arbitration_id, None)
        else:
            self._tick[arbitration_id] = prev_tick
        c = self.counters
        if lost:
            c.counter_skip -= 1
            c.lost_frames -= lost
        else:
            c.ok -= 1
        c.implausible += 1
        return True

    def _error_frame(self, arbitration_id: int, data: FrameData | None) -> RxResult:
        c = self.counters
        c.error_frames += 1
        if arbitration_id & CAN_ERR_BUSOFF:
            c.bus_off += 1
        if arbitration_id & CAN_ERR_CRTL and data is not None and len(data) > 1 and data[1] & (
            CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
        ):
            c.error_passive += 1
        if arbitration_id & CAN_ERR_RESTARTED:
            c.bus_restarted += 1
        return _REJECT[RxStatus.ERROR_FRAME]

    def classify(
        self,
        arbitration_id: int,
        data: FrameData | None,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
        is_fd: bool = False,
        window: int | None = None,
        now_ticks: int | None = None,
    ) -> RxResult:
        """Classify one frame. `window` caps the counter window for this frame; `now_ticks`
        is the receiver's own clock in whole nominal periods (drive: its period count;
        controller: monotonic time // inner period), which check 9 needs."""
        c = self.counters
        self._undo = None  # only the frame classified last can be taken back
        if is_error_frame:
            return self._error_frame(arbitration_id, data)
        if is_remote_frame or is_fd or data is None:
            c.not_data += 1
            return _REJECT[RxStatus.NOT_DATA]
        route = None if is_extended_id else self._routes.get(arbitration_id)
        if route is None:
            c.unknown_id += 1
            return _REJECT[RxStatus.UNKNOWN_ID]
        if len(data) != FRAME_DLC:
            c.wrong_dlc += 1
            return _REJECT[RxStatus.WRONG_DLC]
        table = CRC16_TABLE
        crc = CRC16_INIT
        for i in range(2, 8):
            crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ data[i]]
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (arbitration_id & 0xFF)]
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (arbitration_id >> 8)]
        cmd = route.cmd
        if crc != data[0] | (data[1] << 8):
            if cmd in ANNOUNCE_CMDS and v1_crc8(arbitration_id, data) == data[0]:
                # a protocol-1 heartbeat (CRC-8 in byte 0): a peer on another version
                # (1 in 256 corrupted v2 frames look like this too: nodes refuse a peer
                # only when no valid v2 announce frame arrives, never on one such frame)
                self.peer_version[route.sender] = 1
                c.wrong_version += 1
                return _REJECT[RxStatus.WRONG_VERSION]
            c.bad_crc += 1
            return _REJECT[RxStatus.BAD_CRC]
        new_session = False
        if cmd in ANNOUNCE_CMDS:
            if data[3] != PROTOCOL_VERSION:
                self.peer_version[route.sender] = data[3]
                c.wrong_version += 1
                return _REJECT[RxStatus.WRONG_VERSION]
            boot = data[4]
            known = self.boots.get(route.sender)
            if known != boot:
                self.boots[route.sender] = boot
                if known is not None:  # the sender rebooted: everything it sent before is old
                    new_session = True
                    c.peer_reboots += 1
                    for ident, r in self._routes.items():
                        if r.sender == route.sender:
                            self._last.pop(ident, None)
                            self._tick.pop(ident, None)
        elif cmd == CmdId.DRIVE_CONTROL:
            if data[4] != self.boots.get("Controller") or data[5] != self.boots.get("Drive"):
                c.wrong_session += 1
                return _REJECT[RxStatus.WRONG_SESSION]
        counter = (data[2] | (data[3] << 8)) & route.mask
        tick = now_ticks if route.timed else None
        last = self._last.get(arbitration_id)
        if last is None:
            return self._accept(RxStatus.OK, arbitration_id, counter, tick, route.decoder, data, 0, new_session)
        delta = (counter - last) & route.mask
        if delta == 1:
            return self._accept(RxStatus.OK, arbitration_id, counter, tick, route.decoder, data, 0, new_session)
        if delta == 0:
            c.counter_repeat += 1
            return _REJECT[RxStatus.REPEAT]
        w = route.window if window is None else min(window, route.window)
        t_last = self._tick.get(arbitration_id)
        if tick is not None and t_last is not None:
            w = min(w, freshness_window(tick - t_last, route.bits))
        if delta <= w:
            return self._accept(RxStatus.SKIP, arbitration_id, counter, tick, route.decoder, data, delta - 1, new_session)
        c.counter_stale += 1
        return _REJECT[RxStatus.STALE]

    def _accept(
        self, status: RxStatus, arbitration_id: int, counter: int, tick: int | None, decoder: Decoder,
        data: FrameData, lost: int, new_session: bool,
    ) -> RxResult:
        self._undo = (arbitration_id, self._last.get(arbitration_id), self._tick.get(arbitration_id), lost)
        self._last[arbitration_id] = counter
        if tick is not None:
            self._tick[arbitration_id] = tick
        else:  # accepted without a clock: no time bound against it
            self._tick.pop(arbitration_id, None)
        c = self.counters
        if lost:
            c.counter_skip += 1
            c.lost_frames += lost
        else:
            c.ok += 1
        return RxResult(status, decoder(data), lost, new_session)


def counter_name(status: RxStatus) -> str:
    """The RxCounters field a status increments."""
    return _COUNTER_NAME[status]

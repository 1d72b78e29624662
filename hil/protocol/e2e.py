"""Receiver side of the E2E protection: classify every received frame, count every reason.

Checks, in order (the first failing one is the frame's reason):

1. NOT_DATA    remote, error or CAN FD frame                     -> rejected
2. UNKNOWN_ID  extended ID, other node, or a cmd this side does not receive -> rejected
3. WRONG_DLC   DLC != 8                                          -> rejected
4. BAD_CRC     byte 0 != CRC-8 over (ID low, ID high, bytes 1..7) -> rejected
5. counter, per cmd_id, delta = (counter - last accepted) mod 16:
   - first frame after reset/resync: OK (the receiver syncs on it)
   - delta 1: OK
   - delta 0: REPEAT, rejected (a duplicate must never be applied twice)
   - 2 <= delta <= max_counter_delta: SKIP, *accepted*, delta-1 frames counted lost
     (the newest command/feedback is still the best one to act on)
   - delta > max_counter_delta: JUMP, rejected (an old frame arriving late or reordered
     looks like delta 15, 14, ...; it must not be applied). The reference is kept, but
     the JUMP frame's counter is remembered: a next frame that follows it (delta 1 from
     the JUMP frame) is OK and resyncs. So after a long outage exactly one frame is lost,
     and a lone stale frame never moves the reference.

`classify` never raises: any (id, bytes) pair gets exactly one RxStatus and exactly one
counter increments. C counterpart: `ddmr_e2e_check()` in the exported ddmr_e2e.c.

Above E2E, a node may find an accepted frame physically impossible (a corruption that got
past CRC-8: a wheel count jump faster than the motors can turn, a voltage beyond the
supply). `reject_implausible()` then moves that frame from `ok`/`counter_skip` to
`implausible` and restores the counter state from before it, as if it had never arrived
(so the genuine frame that follows is not mistaken for a repeat or a stale one). That is
the node's check, not part of the wire protocol: RxStatus and the C receiver are unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from enum import IntEnum
from typing import NamedTuple

from hil.protocol.codec import (
    CONTROLLER_TX_CMDS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    FRAME_DLC,
    SPEC_BY_CMD,
    FrameData,
    Message,
    frame_id,
)
from hil.protocol.crc8 import CRC8_INIT, CRC8_TABLE, CRC8_XOROUT
from sim.errors import ConfigError

Decoder = Callable[[FrameData], Message]

DEFAULT_MAX_COUNTER_DELTA = 7  # accept up to 6 lost frames in a row; reject 8..15 as stale


class RxStatus(IntEnum):
    OK = 0
    SKIP = 1  # accepted, frames were lost before it
    REPEAT = 2
    JUMP = 3
    BAD_CRC = 4
    WRONG_DLC = 5
    UNKNOWN_ID = 6
    NOT_DATA = 7


ACCEPTED_STATUSES = frozenset((RxStatus.OK, RxStatus.SKIP))


class RxResult(NamedTuple):
    status: RxStatus
    message: Message | None  # the decoded message when accepted, else None
    lost: int  # frames lost before this one (SKIP only)

    @property
    def accepted(self) -> bool:
        return self.message is not None


@dataclass(slots=True)
class RxCounters:
    """Running totals of one receiver; `received` = the sum of all the per-reason counts."""

    ok: int = 0
    counter_skip: int = 0
    counter_repeat: int = 0
    counter_jump: int = 0
    bad_crc: int = 0
    wrong_dlc: int = 0
    unknown_id: int = 0
    not_data: int = 0
    lost_frames: int = 0  # sum of the gaps behind SKIP frames (not a frame count of its own)
    # passed E2E, then rejected by the node's plausibility check (reject_implausible)
    implausible: int = 0

    def reset(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0)

    @property
    def accepted(self) -> int:
        return self.ok + self.counter_skip

    @property
    def rejected(self) -> int:
        return (
            self.counter_repeat + self.counter_jump + self.bad_crc + self.wrong_dlc + self.unknown_id + self.not_data
            + self.implausible
        )

    @property
    def received(self) -> int:
        return self.accepted + self.rejected

    @property
    def counter_errors(self) -> int:
        """What DriveStatus.rx_counter_errors / ControllerHeartbeat.fb_counter_errors carry."""
        return self.counter_skip + self.counter_repeat + self.counter_jump

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d.update(accepted=self.accepted, rejected=self.rejected, received=self.received)
        return d


_COUNTER_NAME = {
    RxStatus.OK: "ok",
    RxStatus.SKIP: "counter_skip",
    RxStatus.REPEAT: "counter_repeat",
    RxStatus.JUMP: "counter_jump",
    RxStatus.BAD_CRC: "bad_crc",
    RxStatus.WRONG_DLC: "wrong_dlc",
    RxStatus.UNKNOWN_ID: "unknown_id",
    RxStatus.NOT_DATA: "not_data",
}

_REJECT = {s: RxResult(s, None, 0) for s in RxStatus}


class E2EReceiver:
    """Classifies frames for one node's receive side; one rolling-counter state per cmd_id."""

    __slots__ = ("_candidate", "_decoders", "_last", "_undo", "counters", "max_counter_delta", "node_id")

    def __init__(
        self,
        *,
        node_id: int = DEFAULT_NODE_ID,
        cmd_ids: Iterable[int],
        max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA,
    ) -> None:
        if isinstance(max_counter_delta, bool) or not isinstance(max_counter_delta, int) or not 1 <= max_counter_delta <= 15:
            raise ConfigError("max_counter_delta", max_counter_delta, "an integer in [1, 15]")
        self.node_id = node_id
        self.max_counter_delta = max_counter_delta
        self._decoders: dict[int, Decoder] = {}
        for cmd in cmd_ids:
            if cmd not in SPEC_BY_CMD:
                raise ConfigError("cmd_ids", cmd, f"known cmd ids {sorted(SPEC_BY_CMD)}")
            self._decoders[frame_id(node_id, cmd)] = SPEC_BY_CMD[cmd].decode
        self._last: dict[int, int] = {}  # counter of the last accepted frame, per ID
        self._candidate: dict[int, int] = {}  # counter of the last JUMP frame, per ID
        # (id, previous last counter, previous candidate, lost) of the last accepted frame
        self._undo: tuple[int, int | None, int | None, int] | None = None
        self.counters = RxCounters()

    @classmethod
    def for_controller(cls, *, node_id: int = DEFAULT_NODE_ID, max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA) -> E2EReceiver:
        """The controller's receiver: the drive's EncoderFeedback and DriveStatus."""
        return cls(node_id=node_id, cmd_ids=sorted(DRIVE_TX_CMDS), max_counter_delta=max_counter_delta)

    @classmethod
    def for_drive(cls, *, node_id: int = DEFAULT_NODE_ID, max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA) -> E2EReceiver:
        """The drive's receiver: WheelVoltageCmd, DriveControl, ControllerHeartbeat."""
        return cls(node_id=node_id, cmd_ids=sorted(CONTROLLER_TX_CMDS), max_counter_delta=max_counter_delta)

    @classmethod
    def for_monitor(cls, *, node_id: int = DEFAULT_NODE_ID, max_counter_delta: int = DEFAULT_MAX_COUNTER_DELTA) -> E2EReceiver:
        """A bus monitor / logger: every message of the node, both directions."""
        return cls(node_id=node_id, cmd_ids=sorted(SPEC_BY_CMD), max_counter_delta=max_counter_delta)

    @property
    def arbitration_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._decoders))

    def reset(self) -> None:
        """Forget the counter state and zero the counters (a node restart)."""
        self._last.clear()
        self._candidate.clear()
        self._undo = None
        self.counters.reset()

    def resync(self) -> None:
        """Forget the counter state only: the next frame of each cmd is accepted as the first
        (call after a detected timeout, when the gap length is unknown anyway)."""
        self._last.clear()
        self._candidate.clear()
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
        _, prev_last, prev_cand, lost = u
        if prev_last is None:
            self._last.pop(arbitration_id, None)
        else:
            self._last[arbitration_id] = prev_last
        if prev_cand is None:
            self._candidate.pop(arbitration_id, None)
        else:
            self._candidate[arbitration_id] = prev_cand
        c = self.counters
        if lost:
            c.counter_skip -= 1
            c.lost_frames -= lost
        else:
            c.ok -= 1
        c.implausible += 1
        return True

    def classify(
        self,
        arbitration_id: int,
        data: FrameData | None,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        is_error_frame: bool = False,
        is_fd: bool = False,
    ) -> RxResult:
        c = self.counters
        self._undo = None  # only the frame classified last can be taken back
        if is_remote_frame or is_error_frame or is_fd or data is None:
            c.not_data += 1
            return _REJECT[RxStatus.NOT_DATA]
        decoder = None if is_extended_id else self._decoders.get(arbitration_id)
        if decoder is None:
            c.unknown_id += 1
            return _REJECT[RxStatus.UNKNOWN_ID]
        if len(data) != FRAME_DLC:
            c.wrong_dlc += 1
            return _REJECT[RxStatus.WRONG_DLC]
        table = CRC8_TABLE
        crc = table[CRC8_INIT ^ (arbitration_id & 0xFF)]
        crc = table[crc ^ (arbitration_id >> 8)]
        for i in range(1, 8):
            crc = table[crc ^ data[i]]
        if crc ^ CRC8_XOROUT != data[0]:
            c.bad_crc += 1
            return _REJECT[RxStatus.BAD_CRC]
        counter = data[1] & 0xF
        last = self._last.get(arbitration_id)
        if last is None:
            return self._accept(RxStatus.OK, arbitration_id, counter, decoder, data, 0)
        delta = (counter - last) & 0xF
        if delta == 1:
            return self._accept(RxStatus.OK, arbitration_id, counter, decoder, data, 0)
        if delta == 0:
            c.counter_repeat += 1
            return _REJECT[RxStatus.REPEAT]
        if delta <= self.max_counter_delta:
            return self._accept(RxStatus.SKIP, arbitration_id, counter, decoder, data, delta - 1)
        # Out of the window. Resync only on a second frame that follows the first
        # (a real restart of the sender's sequence), never on a lone old frame.
        if self._candidate.get(arbitration_id) == (counter - 1) & 0xF:
            return self._accept(RxStatus.OK, arbitration_id, counter, decoder, data, 0)
        self._candidate[arbitration_id] = counter
        c.counter_jump += 1
        return _REJECT[RxStatus.JUMP]

    def _accept(
        self, status: RxStatus, arbitration_id: int, counter: int, decoder: Decoder, data: FrameData, lost: int
    ) -> RxResult:
        self._undo = (arbitration_id, self._last.get(arbitration_id), self._candidate.get(arbitration_id), lost)
        self._last[arbitration_id] = counter
        self._candidate.pop(arbitration_id, None)
        c = self.counters
        if lost:
            c.counter_skip += 1
            c.lost_frames += lost
        else:
            c.ok += 1
        return RxResult(status, decoder(data), lost)

def counter_name(status: RxStatus) -> str:
    """The RxCounters field a status increments."""
    return _COUNTER_NAME[status]


"""Both sides of the E2E protection (protocol v3): seal every sent frame with the freshness
value, classify every received frame, count every reason.

Sessions. Every node has a 32-bit session S, strictly greater at every boot (and renewal),
and learns its peer's from the peer's session frames (DriveSession, ControllerSession). A
data frame's CRC covers bytes 2..7, its 32-bit count n (the wire counter is n's low 12 or 8
bits), the sender's S and the receiver's S as the sender knows it, so (sender, n, S_sender,
S_receiver) never repeats and a recorded frame is never valid again. n restarts at 0 for
every message whenever a node's pair (own S, peer S) changes ("pair change").

Session frames (n = 0 in the CRC) fold the receiver's S as the sender has learnt it since
its own boot, or the S of a hello it answers, or 0 (a "hello"). A receiver:
  - folded with its own S: byte 3 != 3 -> WRONG_VERSION; S equal to the known one: a
    refresh (accepted); smaller: STALE; greater: learnt (pair change; `new_session` if a
    session was known), accepted, `reply` (answer with one session frame at once);
  - a hello: S greater than the known one -> the known one is dropped (`new_session`, the
    peer rebooted; pair change) and the hello is answered (`reply`, folded with its S);
    equal: taken, nothing changes (the peer sent it before it learnt this node's session,
    crossing its answer); smaller: STALE;
  - else a protocol-1/2 frame with another version (its old CRC matches) -> WRONG_VERSION,
    else BAD_CRC.
A node learns a peer S only from a frame folded with its own current S (sent after it
booted), so an old session frame replayed to a freshly booted node teaches it nothing.

Data frames, checks in order (the first failing one is the frame's reason):

1. ERROR_FRAME   a CAN error frame (SocketCAN delivers them with CAN_ERR_FLAG): counted,
                 its class decoded (bus-off, error-passive, restarted), never data
2. NOT_DATA      remote or CAN FD frame                          -> rejected
3. UNKNOWN_ID    extended ID, other node, or a cmd this side does not receive -> rejected
4. WRONG_DLC     DLC != 8                                        -> rejected
5. WRONG_SESSION no peer session known yet (nothing from the peer can be checked); a
                 heartbeat of a protocol-1/2 peer is WRONG_VERSION instead
6. candidate n'  delta = (counter - L) mod 2^bits from the n L of the last accepted frame
                 (-1 after a pair change): n' = L (delta 0), L + delta (1 <= delta <=
                 window), else the newest older n with those bits
7. BAD_CRC       the CRC with (n', S_peer, S_own) fails: corruption, or a frame of another
                 session or older than one counter range (a heartbeat whose protocol-1/2
                 CRC matches with another version: WRONG_VERSION, `peer_version` kept)
8. WRONG_VERSION DriveStatus / ControllerHeartbeat whose protocol_version is not 3
9. counter       delta 0: REPEAT (a duplicate is never applied twice); delta beyond the
                 window: STALE (a late, reordered or replayed frame of the same pair);
                 2 <= delta <= window: SKIP, *accepted*, delta - 1 frames counted lost;
                 delta 1: OK. window defaults to 2^(bits-1) - 1 (serial-number
                 arithmetic, RFC 1982); a node may pass a tighter one per frame.
   Freshness in time, on the periodic streams (TIMED_CMDS: WheelVoltageCmd at the drive,
   EncoderFeedback at the controller) when the node passes its own clock (`now_ticks`,
   whole nominal periods of that stream on the receiver's monotonic clock): the window is
   further capped at the ticks elapsed since the last accepted frame of the ID plus
   FRESHNESS_SLACK_PERIODS (`freshness_window`). A STALE frame never moves the reference;
   a stream resyncs only with a pair change or `resync_to` (the drive on ENABLE, to the n
   the DriveControl names).

`classify` never raises: any (id, bytes) pair gets exactly one RxStatus and exactly one
counter increments. C counterpart: `ddmr_e2e_check()` / `ddmr_e2e_check_fresh()` and the
session-frame helpers in the exported ddmr_e2e.c.

A bus monitor (`for_monitor`) learns both sessions from the session frames it can verify
and restarts every stream when either changes; a log that starts in the middle of a pair
cannot be checked (its data frames count BAD_CRC).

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

from common.errors import ConfigError
from protocol.codec import (
    CONTROLLER_HOST_TX_CMDS,
    CONTROLLER_TX_CMDS,
    COUNTER_BITS,
    DEFAULT_NODE_ID,
    DRIVE_TX_CMDS,
    FRAME_DLC,
    HEARTBEAT_CMDS,
    HOST_TX_CMDS,
    PROTOCOL_VERSION,
    SESSION_CMDS,
    SESSION_MAX,
    SPEC_BY_CMD,
    CmdId,
    ControllerHostSession,
    ControllerSession,
    DriveSession,
    FrameData,
    Freshness,
    HostSession,
    Message,
    frame_id,
)
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.crc16 import e2e_crc16, e2e_crc_v3

Decoder = Callable[[FrameData], Message]

# SocketCAN error classes (linux/can/error.h) in the arbitration ID of an error frame
CAN_ERR_CRTL = 0x004  # controller problems, detail in data[1]
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20


class CanState(IntEnum):
    """A CAN controller's error state as its status register reports it (FDCAN PSR.EP/BO,
    bxCAN ESR.EPVF/BOFF; the C kit's ddmr_can_state_t)."""

    ERROR_ACTIVE = 0
    ERROR_PASSIVE = 1  # an error counter above 127: it still sends and receives
    BUS_OFF = 2  # it has left the bus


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
    # a session frame replaced or dropped the peer's known session (it rebooted or renewed)
    new_session: bool = False
    n: int | None = None  # the full freshness count of an accepted data frame
    reply: bool = False  # a session frame that changed the session state: answer at once
    pair_changed: bool = False  # this frame changed the pair: every stream restarts at n 0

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
    peer_reboots: int = 0  # known peer sessions replaced or dropped (a reboot or renewal)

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
    timed: bool  # the time bound applies when the node passes now_ticks
    bits: int
    receiver: str  # the node that takes it (MessageSpec.receiver)


NODES = ("Drive", "Controller", "Host")
# a node's peer on its link when it has one link (the controller has two: it names its peer)
_PEER = {"Drive": "Controller", "Host": "Controller"}
SessionMessage = DriveSession | ControllerSession | HostSession | ControllerHostSession
_SESSION_TYPE: dict[tuple[str, str], type[SessionMessage]] = {
    ("Drive", "Controller"): DriveSession, ("Controller", "Drive"): ControllerSession,
    ("Host", "Controller"): HostSession, ("Controller", "Host"): ControllerHostSession,
}


class E2EReceiver:
    """One node's E2E state on one link: its own session, the peer's as learnt, the send
    counts n per message and one receive reference per message. `role` is the node ("Drive",
    "Controller" or "Host") and `peer` the node at the link's other end (the controller has
    two links, drive and host: one receiver each, the same own session); role None for a
    bus monitor, which learns every session."""

    __slots__ = (
        "_last", "_routes", "_tick", "_undo", "counters", "hello_from", "node_id", "peer", "peer_floor",
        "peer_version", "role", "sessions", "tx_n",
    )

    def __init__(
        self, *, node_id: int = DEFAULT_NODE_ID, cmd_ids: Iterable[int], role: str | None = None, peer: str | None = None
    ) -> None:
        if role is not None and role not in NODES:
            raise ConfigError("role", role, "'Drive', 'Controller', 'Host' or None (a monitor)")
        if role is not None:
            peer = peer if peer is not None else _PEER.get(role, "Drive")
            if (role, peer) not in _SESSION_TYPE:
                raise ConfigError("peer", peer, f"the other end of a link of {role!r}")
        self.node_id = node_id
        self.role = role
        self.peer = peer
        self._routes: dict[int, _Route] = {}
        for cmd in cmd_ids:
            if cmd not in SPEC_BY_CMD:
                raise ConfigError("cmd_ids", cmd, f"known cmd ids {sorted(SPEC_BY_CMD)}")
            spec = SPEC_BY_CMD[cmd]
            self._routes[frame_id(node_id, cmd)] = _Route(
                spec.decode, int(cmd), (1 << COUNTER_BITS[cmd]) - 1, default_window(cmd), spec.sender,
                cmd in TIMED_CMDS, COUNTER_BITS[cmd], spec.receiver,
            )
        self._last: dict[int, int] = {}  # n of the last accepted frame per ID (absent: -1)
        self._tick: dict[int, int] = {}  # receiver tick of the last accepted frame (timed IDs)
        # (ID, n and tick before the last accepted frame, its lost count)
        self._undo: tuple[int, int | None, int | None, int] | None = None
        # session per node, 0: none known. A node sets its own (`set_own_session`) and learns
        # its peer's; a monitor learns every one.
        self.sessions: dict[str, int] = dict.fromkeys(NODES, 0)
        self.hello_from = 0  # S of a peer hello to answer with one session frame
        # the greatest peer session any accepted session frame named since this node's boot:
        # nothing older is learnt again (a peer that rebooted said so with a greater one)
        self.peer_floor = 0
        self.tx_n: dict[int, int] = {}  # cmd -> n of the next frame this node sends
        self.peer_version: dict[str, int] = {}  # last foreign version seen per sender
        self.counters = RxCounters()

    @classmethod
    def for_controller(cls, *, node_id: int = DEFAULT_NODE_ID, session: int = 0) -> E2EReceiver:
        """The controller's side: receives the drive's EncoderFeedback, DriveStatus,
        DriveDiagnostics and DriveSession."""
        rx = cls(node_id=node_id, cmd_ids=sorted(DRIVE_TX_CMDS), role="Controller")
        if session:
            rx.set_own_session(session)
        return rx

    @classmethod
    def for_drive(cls, *, node_id: int = DEFAULT_NODE_ID, session: int = 0) -> E2EReceiver:
        """The drive's side: receives WheelVoltageCmd, DriveControl, ControllerHeartbeat and
        ControllerSession."""
        rx = cls(node_id=node_id, cmd_ids=sorted(CONTROLLER_TX_CMDS), role="Drive")
        if session:
            rx.set_own_session(session)
        return rx

    @classmethod
    def for_controller_host(cls, *, node_id: int = DEFAULT_NODE_ID, session: int = 0) -> E2EReceiver:
        """The controller's host link: receives HostSession and ParamRequest (its own session
        is the one of its drive link)."""
        rx = cls(node_id=node_id, cmd_ids=sorted(HOST_TX_CMDS), role="Controller", peer="Host")
        if session:
            rx.set_own_session(session)
        return rx

    @classmethod
    def for_host(cls, *, node_id: int = DEFAULT_NODE_ID, session: int = 0) -> E2EReceiver:
        """A host's side of the host link: receives ControllerHostSession, ParamResponse and
        ControllerStatus."""
        rx = cls(node_id=node_id, cmd_ids=sorted(CONTROLLER_HOST_TX_CMDS), role="Host")
        if session:
            rx.set_own_session(session)
        return rx

    @classmethod
    def for_monitor(cls, *, node_id: int = DEFAULT_NODE_ID) -> E2EReceiver:
        """A bus monitor / logger: every message of the node, both directions."""
        return cls(node_id=node_id, cmd_ids=sorted(SPEC_BY_CMD))

    @property
    def arbitration_ids(self) -> tuple[int, ...]:
        return tuple(sorted(self._routes))

    # --- sessions ------------------------------------------------------------------------

    @property
    def own_s(self) -> int:
        return self.sessions[self.role] if self.role else 0

    @property
    def peer_s(self) -> int:
        return self.sessions[self.peer] if self.peer else 0

    def set_own_session(self, session: int) -> None:
        """The node's session at its boot (1..2^32 - 1); a pair change."""
        if self.role is None:
            raise ConfigError("role", None, "a node's receiver (for_drive / for_controller / for_host)")
        if isinstance(session, bool) or not isinstance(session, int) or not 1 <= session <= SESSION_MAX:
            raise ConfigError("session", session, f"an integer in [1, {SESSION_MAX}]")
        self.sessions[self.role] = session
        self._pair_changed()

    def renew(self, session: int) -> None:
        """A new own session without a reboot (the controller after an outage longer than the
        counters can size): strictly greater than the current one; every stream restarts."""
        if session <= self.own_s:
            raise ConfigError("session", session, f"an integer greater than the current {self.own_s}")
        self.set_own_session(session)

    def _pair_changed(self) -> None:
        self.tx_n.clear()
        self._last.clear()
        self._tick.clear()
        self._undo = None

    def take_n(self, cmd: int) -> int | None:
        """n for the next frame of `cmd` this node sends (and count it), or None while no
        peer session is known (nothing the peer could check: send nothing)."""
        if not self.peer_s:
            return None
        n = self.tx_n.get(cmd, 0)
        self.tx_n[cmd] = n + 1
        return n

    def next_n(self, cmd: int) -> int:
        """n the next frame of `cmd` will carry (what DriveControl.cmd_next names)."""
        return self.tx_n.get(cmd, 0)

    def fv(self, n: int) -> Freshness:
        """The freshness value of a data frame with count n this node sends. n is taken mod
        2^32, as the C's uint32 takes it: a pair longer than 2^32 frames of one message
        (49.7 days at 1 kHz) goes on, but its freshness values repeat from there
        (docs/PROTOCOL.md states the limit)."""
        return (n & 0xFFFF_FFFF, self.own_s, self.peer_s)

    def session_fv(self, *, reply: bool = False) -> Freshness:
        """The freshness value of this node's session frame; `reply`: the one answer to a
        pending hello (sending it clears the hello). A known peer session always wins over a
        pending hello (an old hello replayed to this node must not poison the answer)."""
        fold = self.peer_s or (self.hello_from if reply else 0)
        if reply:
            self.hello_from = 0
        return (0, self.own_s, fold)

    def session_message(
        self, counter: int, *, reply: bool = False
    ) -> tuple[SessionMessage, Freshness]:
        """This node's session frame on its link (message and freshness value to encode it with)."""
        cls = _SESSION_TYPE[(str(self.role), str(self.peer))]
        return cls(counter & 0xFF, PROTOCOL_VERSION, self.own_s), self.session_fv(reply=reply)

    def reset(self) -> None:
        """Forget every session, counter and send count and zero the counters (a node
        restart; the node sets its new session after)."""
        self._pair_changed()
        self.sessions = dict.fromkeys(NODES, 0)
        self.hello_from = 0
        self.peer_floor = 0
        self.peer_version.clear()
        self.counters.reset()

    def resync_to(self, arbitration_id: int, n_next: int) -> bool:
        """Resync one received stream to the n its sender names for its next frame (the
        drive: DriveControl ENABLE carries the next WheelVoltageCmd's n). Never backwards:
        False (nothing changed) unless n_next - 1 is beyond the last accepted n. The time
        bound restarts with the next accepted frame."""
        if arbitration_id not in self._routes or not 0 <= n_next <= SESSION_MAX:
            return False
        if n_next - 1 <= self._last.get(arbitration_id, -1):
            return False
        self._last[arbitration_id] = n_next - 1
        self._tick.pop(arbitration_id, None)
        self._undo = None
        return True

    def forget(self, arbitration_id: int) -> None:
        """Forget one stream's reference (n -1, no time bound): its next frame of the current
        pair is judged as if the stream had just begun. For monitors and tests; a node
        resyncs with `resync_to`, or with a pair change."""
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

    def _old_version(self, route: _Route, arbitration_id: int, data: FrameData) -> RxResult | None:
        """A frame of a protocol-1/2 peer (its old CRC matches and byte 3 is not 3, or the
        protocol-1 CRC-8 of a heartbeat): WRONG_VERSION, else None. (1 in 256 corrupted
        frames pass the CRC-8 too: nodes refuse a peer only when no valid frame of this
        version arrives, never on one such frame.)"""
        if route.cmd in HEARTBEAT_CMDS or route.cmd in SESSION_CMDS:
            if e2e_crc16(arbitration_id, data) == data[0] | data[1] << 8 and data[3] != PROTOCOL_VERSION:
                version = data[3]
            elif route.cmd in HEARTBEAT_CMDS and v1_crc8(arbitration_id, data) == data[0]:
                version = 1
            else:
                return None
            self.peer_version[route.sender] = version
            self.counters.wrong_version += 1
            return _REJECT[RxStatus.WRONG_VERSION]
        return None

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
        controller: monotonic time // inner period), which the time bound needs."""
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
        if route.cmd in SESSION_CMDS:
            return self._session_frame(route, arbitration_id, data)
        s_tx = self.sessions[route.sender]
        s_rx = self.sessions[route.receiver]
        if not s_tx or (self.role is None and not s_rx):
            return self._old_version(route, arbitration_id, data) or self._count_reject(RxStatus.WRONG_SESSION)
        counter = (data[2] | (data[3] << 8)) & route.mask
        last = self._last.get(arbitration_id, -1)
        delta = (counter - last) & route.mask
        w = route.window if window is None else min(window, route.window)
        tick = now_ticks if route.timed else None
        t_last = self._tick.get(arbitration_id)
        if tick is not None and t_last is not None:
            w = min(w, freshness_window(tick - t_last, route.bits))
        if delta == 0:
            cand = last
        elif delta <= w:
            cand = last + delta
        else:
            cand = last - ((last - counter) & route.mask)  # the newest older n with these bits
        if cand < 0 or e2e_crc_v3(arbitration_id, data, cand, s_tx, s_rx) != data[0] | data[1] << 8:
            return self._old_version(route, arbitration_id, data) or self._count_reject(RxStatus.BAD_CRC)
        if route.cmd in HEARTBEAT_CMDS and data[3] != PROTOCOL_VERSION:
            self.peer_version[route.sender] = data[3]
            return self._count_reject(RxStatus.WRONG_VERSION)
        if delta == 0:
            return self._count_reject(RxStatus.REPEAT)
        if delta > w:
            return self._count_reject(RxStatus.STALE)
        self._undo = (arbitration_id, self._last.get(arbitration_id), self._tick.get(arbitration_id), delta - 1)
        self._last[arbitration_id] = cand
        if tick is not None:
            self._tick[arbitration_id] = tick
        else:  # accepted without a clock: no time bound against it
            self._tick.pop(arbitration_id, None)
        if delta > 1:
            c.counter_skip += 1
            c.lost_frames += delta - 1
            return RxResult(RxStatus.SKIP, route.decoder(data), delta - 1, n=cand)
        c.ok += 1
        return RxResult(RxStatus.OK, route.decoder(data), 0, n=cand)

    def _count_reject(self, status: RxStatus) -> RxResult:
        setattr(self.counters, _COUNTER_NAME[status], getattr(self.counters, _COUNTER_NAME[status]) + 1)
        return _REJECT[status]

    def _session_frame(self, route: _Route, arbitration_id: int, data: FrameData) -> RxResult:
        got = data[0] | data[1] << 8
        s = data[4] | data[5] << 8 | data[6] << 16 | data[7] << 24
        sender = route.sender
        known = self.sessions[sender]
        mine = self.sessions[route.receiver]
        if self.role is None:
            return self._monitor_session(route, arbitration_id, data, got, s, known, mine)
        folded = mine != 0 and e2e_crc_v3(arbitration_id, data, 0, s, mine) == got
        if not folded and e2e_crc_v3(arbitration_id, data, 0, s, 0) != got:
            return self._old_version(route, arbitration_id, data) or self._count_reject(RxStatus.BAD_CRC)
        if data[3] != PROTOCOL_VERSION:
            self.peer_version[sender] = data[3]
            return self._count_reject(RxStatus.WRONG_VERSION)
        if s == 0 or s < known or s < self.peer_floor:
            # an older session of the peer (replayed: after its hello with a greater one, a
            # frame it folded with ours before it rebooted still passes the CRC)
            return self._count_reject(RxStatus.STALE)
        self.peer_floor = s
        c = self.counters
        c.ok += 1
        msg = route.decoder(data)
        if s == known:
            # folded: a refresh; a hello: one the peer sent before it learnt this node's
            # session, crossing its answer (both nodes booting at once): nothing changes
            return RxResult(RxStatus.OK, msg, 0)
        dropped = known != 0
        if dropped:
            c.peer_reboots += 1
        if folded:  # learnt: the peer answered a frame of ours sent since our boot
            self.sessions[sender] = s
            self.hello_from = 0
        else:  # a hello: the peer rebooted (or has not learnt us yet)
            self.sessions[sender] = 0
            self.hello_from = s
        if dropped or folded:
            self._pair_changed()
        return RxResult(RxStatus.OK, msg, 0, new_session=dropped, reply=True, pair_changed=dropped or folded)

    def _monitor_session(
        self, route: _Route, arbitration_id: int, data: FrameData, got: int, s: int, known: int, other: int
    ) -> RxResult:
        """A monitor takes a session frame it can verify (folded with the other node's known
        session, or a hello) and restarts the streams of that node's links when its session
        changes (a new host session leaves the drive link's streams alone: their freshness
        values do not name the host)."""
        ok = (other != 0 and e2e_crc_v3(arbitration_id, data, 0, s, other) == got) or (
            e2e_crc_v3(arbitration_id, data, 0, s, 0) == got
        )
        if not ok:
            return self._old_version(route, arbitration_id, data) or self._count_reject(RxStatus.BAD_CRC)
        if data[3] != PROTOCOL_VERSION:
            self.peer_version[route.sender] = data[3]
            return self._count_reject(RxStatus.WRONG_VERSION)
        if s == 0 or s < known:
            return self._count_reject(RxStatus.STALE)
        self.counters.ok += 1
        if s == known:
            return RxResult(RxStatus.OK, route.decoder(data), 0)
        self.sessions[route.sender] = s
        if known:
            self.counters.peer_reboots += 1
        for aid, r in self._routes.items():
            if route.sender in (r.sender, r.receiver):
                self.forget(aid)
        return RxResult(RxStatus.OK, route.decoder(data), 0, new_session=known != 0, pair_changed=True)


def counter_name(status: RxStatus) -> str:
    """The RxCounters field a status increments."""
    return _COUNTER_NAME[status]

"""A test's own protocol-v3 node (tests/hil): the E2E side of a controller or a drive for a
test that plays one node with raw python-can frames against the real other node.

It keeps the E2E state the spec gives a node (protocol.e2e.E2EReceiver of its role, with
a session) and does what a node does with it: a hello at `handshake()`, one answer to every
session frame that returns `reply`, data frames sealed with their 32-bit n and both sessions
(`send`, which takes n from the receiver; `seal(..., n=...)` builds a frame at any n without
sending or counting it: a replay, a repeat, a frame from the future). Every received frame
goes through the receiver, so a frame the node under test sends that a peer could not check
fails the test's `recv`. What the test sends beyond that (bad CRCs, wrong DLCs, frames of
another session) is the test's to choose."""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import can

from protocol.codec import (
    COUNTER_BITS,
    DEFAULT_NODE_ID,
    PROTOCOL_VERSION,
    SPEC_BY_TYPE,
    CmdId,
    DriveConstants,
    DriveIdentity,
    Freshness,
    Message,
    RollingCounter,
    encode,
    frame_id,
)
from protocol.crc16 import e2e_crc16
from protocol.e2e import E2EReceiver, RxResult


class Sent(NamedTuple):
    n: int  # the freshness count the frame was sealed with
    arbitration_id: int
    data: bytes


def frames_for(bus: can.BusABC, seconds: float) -> list[can.Message]:
    """Every frame `bus` receives for `seconds` of the monotonic clock, raw (no checks)."""
    seen: list[can.Message] = []
    t_end = time.monotonic() + seconds
    while (left := t_end - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None:
            seen.append(msg)
    return seen


def v2_sealed(arbitration_id: int, data: bytes) -> bytes:
    """The frame with its CRC replaced by protocol 2's (Profile 5: bytes 2..7 + data ID):
    what a node one version behind sends."""
    crc = e2e_crc16(arbitration_id, data)
    return bytes((crc & 0xFF, crc >> 8)) + bytes(data[2:])


class V3Peer:
    """One node ("Controller" or "Drive") on `bus` with session `session`."""

    def __init__(
        self, bus: can.BusABC, role: str, session: int, *, node_id: int = DEFAULT_NODE_ID,
        constants: tuple[int, int] | None = None,
    ) -> None:
        self.bus = bus
        # a drive: (counts per revolution, supply [mV]) it announces, with its DriveIdentity,
        # once the handshake completes, as a drive does (None: it announces nothing)
        self.constants = constants
        self.role = role
        self.node_id = node_id
        make = E2EReceiver.for_controller if role == "Controller" else E2EReceiver.for_drive
        self.rx = make(node_id=node_id, session=session)
        self.session_counter = RollingCounter(8)
        self.id_session = frame_id(node_id, CmdId.CONTROLLER_SESSION if role == "Controller" else CmdId.DRIVE_SESSION)
        self.results: list[tuple[int, RxResult]] = []  # (arbitration ID, result) of every frame received

    @property
    def session(self) -> int:
        return self.rx.own_s

    def reboot(self, session: int) -> None:
        """A new boot of this node: every session and count forgotten, then a hello."""
        self.rx.reset()
        self.rx.set_own_session(session)
        self.session_counter.reset()
        self.send_session()

    def renew(self, session: int) -> None:
        """A new own session without a reboot (the peer session kept), announced at once."""
        self.rx.renew(session)
        self.send_session()

    # --- sending ---------------------------------------------------------------------

    def send_raw(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def session_frame(self, *, reply: bool = False, version: int | None = None) -> bytes:
        """This node's session frame (as a node seals it; `version`: another byte 3)."""
        msg, fv = self.rx.session_message(self.session_counter.take(), reply=reply)
        if version is not None:
            msg = msg._replace(protocol_version=version)
        return encode(msg, node_id=self.node_id, fv=fv)[1]

    def send_session(self, *, reply: bool = False, version: int | None = None) -> bytes:
        data = self.session_frame(reply=reply, version=version)
        self.send_raw(self.id_session, data)
        return data

    def seal(self, msg: Message, *, n: int | None = None, fv: Freshness | None = None) -> Sent:
        """`msg` with its counter field set to n's low bits and sealed with fv (default: this
        node's freshness value for n). n None: the next n of that message, taken (counted)."""
        cmd = SPEC_BY_TYPE[type(msg)].cmd_id
        if n is None:
            taken = self.rx.take_n(cmd)
            assert taken is not None, "no peer session known: a node sends no data frame"
            n = taken
        msg = msg._replace(**{msg._fields[0]: n & ((1 << COUNTER_BITS[cmd]) - 1)})
        aid, data = encode(msg, node_id=self.node_id, fv=self.rx.fv(n) if fv is None else fv)
        return Sent(n, aid, data)

    def send(self, msg: Message, *, n: int | None = None, fv: Freshness | None = None) -> Sent:
        s = self.seal(msg, n=n, fv=fv)
        self.send_raw(s.arbitration_id, s.data)
        return s

    # --- receiving -------------------------------------------------------------------

    def handle(self, msg: can.Message, **classify: Any) -> RxResult:
        """Classify one frame; a session frame that asks for it is answered at once."""
        data = msg.data[: msg.dlc] if msg.data is not None else None
        res = self.rx.classify(
            msg.arbitration_id, data, is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, **classify,
        )
        self.results.append((msg.arbitration_id, res))
        if res.reply:
            self.send_session(reply=True)
        return res

    def recv(self, timeout_s: float) -> tuple[can.Message, RxResult] | None:
        msg = self.bus.recv(timeout=timeout_s)
        return None if msg is None else (msg, self.handle(msg))

    def pump(self) -> int:
        """Handle every frame already queued; returns how many."""
        k = 0
        while self.recv(0.0) is not None:
            k += 1
        return k

    def handshake(self, timeout_s: float = 2.0) -> None:
        """Announce this node (a hello) and answer until the peer's session is learnt. The
        node under test learns this one from the answer (it precedes every later frame)."""
        self.send_session()
        self.wait_for_peer(timeout_s=timeout_s)

    def wait_for_peer(self, session: int | None = None, *, timeout_s: float = 2.0) -> None:
        """Handle frames (answering session frames) until the peer's session is known (and is
        `session` when given)."""
        deadline = time.monotonic() + timeout_s
        while not self.rx.peer_s or (session is not None and self.rx.peer_s != session):
            left = deadline - time.monotonic()
            assert left > 0, f"no session handshake with the peer (known: {self.rx.peer_s}, wanted: {session})"
            self.recv(min(left, 0.05))
        if self.role == "Drive" and self.constants is not None:
            self.send_identity()

    def send_identity(self, *, protocol_version: int = PROTOCOL_VERSION, watchdog_ms: int = 50,
                      constants: tuple[int, int] | None = None) -> None:
        """DriveIdentity + DriveConstants (a drive's, at the handshake and at 1 Hz)."""
        cpr, mv = constants or self.constants or (0, 0)
        self.send(DriveIdentity(0, protocol_version, 0x0400, 0, watchdog_ms))
        self.send(DriveConstants(0, cpr, mv))


def make_pair(a: V3Peer, b: V3Peer, *, timeout_s: float = 2.0) -> None:
    """The session handshake between two test peers in one thread (a's hello, b's answer,
    a's answer): each knows the other's session after it."""
    a.send_session()
    deadline = time.monotonic() + timeout_s
    while not (a.rx.peer_s and b.rx.peer_s):
        assert time.monotonic() < deadline, "no session handshake between the two peers"
        b.recv(0.01)
        a.recv(0.01)

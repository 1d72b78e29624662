"""The harness's controller: its own protocol-v3 E2E state, frames it crafts itself, and a
log of everything the drive sends back.

The harness is the controller side of the bus, but not the project's controller node: it
seals every frame itself (protocol.codec, protocol.e2e: sessions, counts, CRCs) so that it
can also send what a healthy controller never does (replays, stale and repeated counts,
corrupted bytes, wrong DLCs, foreign IDs, another protocol version). Every frame the drive
sends goes through the controller's E2E receiver; a session frame that asks for an answer
is answered at once, as a controller does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import can

from protocol.codec import (
    COUNTER_BITS,
    PROTOCOL_VERSION,
    SPEC_BY_TYPE,
    CmdId,
    ControllerHeartbeat,
    ControllerState,
    DriveConstants,
    DriveControl,
    DriveDiagnostics,
    DriveIdentity,
    DriveRequest,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    Message,
    RollingCounter,
    WheelVoltageCmd,
    encode,
    frame_id,
    split_frame_id,
)
from protocol.e2e import E2EReceiver, RxStatus

HEARTBEAT_PERIOD_S = 0.1  # ControllerHeartbeat and ControllerSession, 10 Hz as the DBC says


class Sent(NamedTuple):
    n: int  # the freshness count the frame was sealed with
    arbitration_id: int
    data: bytes
    t_s: float  # time.time() when it went out


class Seen(NamedTuple):
    t_s: float  # the bus's timestamp of the frame (time.time() seconds)
    msg: object  # the decoded message


@dataclass
class DriveLog:
    """What the drive sent that the controller's receiver accepted, in arrival order."""

    statuses: list[Seen] = field(default_factory=list)
    diagnostics: list[Seen] = field(default_factory=list)
    identities: list[Seen] = field(default_factory=list)  # DriveIdentity
    constants: list[Seen] = field(default_factory=list)  # DriveConstants
    feedback: list[Seen] = field(default_factory=list)
    sessions: list[tuple[float, bytes]] = field(default_factory=list)  # every DriveSession frame, raw
    rejected: dict[str, int] = field(default_factory=dict)  # RxStatus name -> frames of the drive refused
    unknown_cmds: set[int] = field(default_factory=set)  # cmd ids of the drive's node no message of ours has
    before_handshake: list[int] = field(default_factory=list)  # IDs of data frames seen before a session was known

    def last_status(self) -> DriveStatus | None:
        return self.statuses[-1].msg if self.statuses else None  # type: ignore[return-value]

    def last_diag(self) -> DriveDiagnostics | None:
        return self.diagnostics[-1].msg if self.diagnostics else None  # type: ignore[return-value]


class Controller:
    """The harness's controller node on `bus` for drive `node_id` with session `session`."""

    def __init__(self, bus: can.BusABC, *, node_id: int, session: int) -> None:
        self.bus = bus
        self.node_id = node_id
        self.rx = E2EReceiver.for_controller(node_id=node_id, session=session)
        self.session_counter = RollingCounter(8)
        self.log = DriveLog()
        self.commands: list[Sent] = []  # every WheelVoltageCmd of the current pair, in order
        self.old_pair_commands: list[Sent] = []  # those of the pair before the last pair change
        self.id_cmd = frame_id(node_id, CmdId.WHEEL_VOLTAGE_CMD)
        self.id_control = frame_id(node_id, CmdId.DRIVE_CONTROL)
        self.id_hb = frame_id(node_id, CmdId.CONTROLLER_HEARTBEAT)
        self.id_session = frame_id(node_id, CmdId.CONTROLLER_SESSION)
        self._drive_ids = {frame_id(node_id, c): c for c in (CmdId.DRIVE_STATUS, CmdId.DRIVE_DIAGNOSTICS,
                                                              CmdId.DRIVE_SESSION, CmdId.ENCODER_FEEDBACK,
                                                              CmdId.DRIVE_IDENTITY, CmdId.DRIVE_CONSTANTS)}
        self._next_hb_s = 0.0
        self.state = ControllerState.RUNNING  # what the heartbeat reports

    @property
    def session(self) -> int:
        return self.rx.own_s

    @property
    def drive_session(self) -> int:
        return self.rx.peer_s

    # --- sending -------------------------------------------------------------------------

    def send_raw(self, arbitration_id: int, data: bytes, *, extended: bool = False, remote: bool = False,
                 dlc: int | None = None) -> float:
        msg = can.Message(arbitration_id=arbitration_id, data=None if remote else data, is_extended_id=extended,
                          is_remote_frame=remote, dlc=len(data) if dlc is None else dlc, check=False)
        t = time.time()
        self.bus.send(msg)
        return t

    def send_session(self, *, reply: bool = False, version: int | None = None, session: int | None = None) -> None:
        """ControllerSession as a controller seals it; `version`/`session`: another byte 3 or
        session field (a hello of another peer, sealed as that peer would)."""
        msg, fv = self.rx.session_message(self.session_counter.take(), reply=reply)
        if version is not None:
            msg = msg._replace(protocol_version=version)
        if session is not None:
            msg = msg._replace(session=session)
            fv = (0, session, 0)
        self.send_raw(self.id_session, encode(msg, node_id=self.node_id, fv=fv)[1])

    def seal(self, msg: Message, *, n: int | None = None) -> Sent:
        """`msg` with its counter set to n's low bits, sealed for the current pair; n None:
        the next n of that message, taken. Not sent."""
        cmd = SPEC_BY_TYPE[type(msg)].cmd_id
        if n is None:
            taken = self.rx.take_n(cmd)
            if taken is None:
                raise RuntimeError("no drive session known: a controller sends no data frame")
            n = taken
        counter: dict[str, Any] = {msg._fields[0]: n & ((1 << COUNTER_BITS[cmd]) - 1)}
        msg = msg._replace(**counter)
        aid, data = encode(msg, node_id=self.node_id, fv=self.rx.fv(n))
        return Sent(n, aid, data, 0.0)

    def send(self, msg: Message, *, n: int | None = None) -> Sent:
        s = self.seal(msg, n=n)
        s = s._replace(t_s=self.send_raw(s.arbitration_id, s.data))
        if isinstance(msg, WheelVoltageCmd) and n is None:
            self.commands.append(s)
        return s

    def command(self, u_r_mv: int, u_l_mv: int, *, enable: bool = True) -> Sent:
        return self.send(WheelVoltageCmd(0, enable, 0, u_r_mv, u_l_mv))

    def request(self, req: DriveRequest) -> Sent:
        """DriveControl naming the next command's n (the drive resyncs to it on ENABLE)."""
        return self.send(DriveControl(0, int(req), self.rx.next_n(CmdId.WHEEL_VOLTAGE_CMD)))

    def heartbeat(self, *, version: int = PROTOCOL_VERSION) -> None:
        self.send(ControllerHeartbeat(0, version, self.session & 0xFF, int(self.state), 0, 0))

    def reboot(self, session: int) -> None:
        """A new boot of the controller: every session and count forgotten, then a hello."""
        self._pair_changed()
        self.rx.reset()
        self.rx.set_own_session(session)
        self.session_counter.reset()
        self.send_session()

    def _pair_changed(self) -> None:
        if self.commands:
            self.old_pair_commands = self.commands
        self.commands = []

    def housekeeping(self, now_s: float) -> None:
        """The 10 Hz frames: ControllerSession, and once a drive session is known the heartbeat."""
        if now_s < self._next_hb_s:
            return
        self._next_hb_s = now_s + HEARTBEAT_PERIOD_S
        self.send_session()
        if self.drive_session:
            self.heartbeat()

    # --- receiving -----------------------------------------------------------------------

    def handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return
        nid, cmd = split_frame_id(msg.arbitration_id)
        if nid != self.node_id:
            return
        if msg.arbitration_id not in self._drive_ids:
            if cmd not in (CmdId.WHEEL_VOLTAGE_CMD, CmdId.DRIVE_CONTROL, CmdId.CONTROLLER_HEARTBEAT,
                           CmdId.CONTROLLER_SESSION):
                self.log.unknown_cmds.add(cmd)
            return
        data = bytes(msg.data[: msg.dlc]) if msg.data is not None else None
        known_before = self.drive_session
        res = self.rx.classify(msg.arbitration_id, data, is_remote_frame=msg.is_remote_frame, is_fd=msg.is_fd)
        t = msg.timestamp
        if self._drive_ids[msg.arbitration_id] == CmdId.DRIVE_SESSION:
            self.log.sessions.append((t, data or b""))
        elif not known_before and res.status == RxStatus.WRONG_SESSION:
            self.log.before_handshake.append(msg.arbitration_id)
        if res.pair_changed:
            self._pair_changed()
        if res.reply:
            self.send_session(reply=True)
        m = res.message
        if m is None:
            name = res.status.name
            self.log.rejected[name] = self.log.rejected.get(name, 0) + 1
            return
        if isinstance(m, DriveStatus):
            self.log.statuses.append(Seen(t, m))
        elif isinstance(m, DriveDiagnostics):
            self.log.diagnostics.append(Seen(t, m))
        elif isinstance(m, DriveIdentity):
            self.log.identities.append(Seen(t, m))
        elif isinstance(m, DriveConstants):
            self.log.constants.append(Seen(t, m))
        elif isinstance(m, EncoderFeedback):
            self.log.feedback.append(Seen(t, m))

    def pump(self, timeout_s: float) -> bool:
        """Handle the frames that arrive within timeout_s (at least one wait); False if none."""
        msg = self.bus.recv(timeout=max(timeout_s, 0.0))
        if msg is None:
            return False
        self.handle(msg)
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.handle(msg)
        return True

    def drive_state(self) -> DriveState | None:
        st = self.log.last_status()
        return None if st is None else DriveState(st.state) if st.state in DriveState._value2member_map_ else None

"""A host on the controller's host link: the session handshake and the parameter service's
client (what `ddmr params` and `ddmr hil run --push-gains` use; a robot's own host software
does the same from docs/PROTOCOL.md "Host link and parameter service").

- `connect()`: HostSession hello until the controller's ControllerHostSession answers
  (protocol.e2e: nothing but the session frame goes out before the peer's session is known;
  the host opens the link, a controller says nothing on it before). While connected: a
  HostSession every SESSION_PERIOD_S; a controller silent for SILENT_S (it rebooted and
  knows no host) gets a hello with a new session before the next request.
- `request(op, param_id, value)`: one ParamRequest in flight; no ParamResponse with the same
  op and param_id within `reply_timeout_s` -> sent again with the next counter (every op is
  idempotent: a WRITE stages the same word, a COMMIT of the set that is already active takes
  it again, a DISCARD discards nothing), at most `retries` times, then HostLinkError.
- `read_all()`, `push(words)`: the whole set; push stages the words that differ from the
  active ones, reads the staged set back, commits it with its CRC-32 and returns the
  signature the controller reports (= params_crc(words)).
Frames of other IDs on the bus are skipped (not counted: they are not the host's); the
host link's own rejected frames are counted in `rx.counters`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from common.errors import DdmrError
from firmware_model.params import PARAM_COUNT, PARAMS, params_crc
from firmware_model.qmath import s32_from_u32
from protocol.codec import (
    CONTROLLER_HOST_TX_CMDS,
    DEFAULT_NODE_ID,
    CmdId,
    ControllerHostSession,
    ControllerStatus,
    HostSession,
    ParamOp,
    ParamRequest,
    ParamResponse,
    ParamStatus,
    RollingCounter,
    encode_host_session,
    encode_param_request,
    frame_id,
    new_session,
)
from protocol.e2e import E2EReceiver

REPLY_TIMEOUT_S = 0.1  # a controller answers within its next tick (1 ms); the bus and a busy host take the rest
RETRIES = 5
HELLO_PERIOD_S = 0.05
SESSION_PERIOD_S = 0.1  # HostSession while connected
SILENT_S = 0.3  # no frame of the controller for 3 of its periods: it rebooted (it knows no host): hello again


class HostLinkError(DdmrError):
    """The controller did not answer on the host link, or refused a parameter operation."""


@dataclass(frozen=True, kw_only=True)
class PushResult:
    signature: int  # the active set's CRC-32 as the controller reports it after the commit
    written: int  # words that differed and were staged
    requests: int  # ParamRequests sent (retries included)
    retries: int
    elapsed_s: float

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


class HostLink:
    """The host side of one controller's host link on `bus` (the host's own Bus object)."""

    def __init__(
        self, bus: can.BusABC, *, node_id: int = DEFAULT_NODE_ID, session: int | None = None,
        reply_timeout_s: float = REPLY_TIMEOUT_S, retries: int = RETRIES,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.node_id = node_id
        self.session = session if session is not None else new_session()
        self.rx = E2EReceiver.for_host(node_id=node_id, session=self.session)
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self.clock = clock
        self._ids = {frame_id(node_id, c) for c in CONTROLLER_HOST_TX_CMDS}
        self.session_counter = RollingCounter(8)
        self.status: ControllerStatus | None = None  # the controller's last ControllerStatus
        self.requests = 0
        self.retries_used = 0
        self._next_session_s = 0.0
        self._heard_s = -1e300  # when the controller's last accepted frame came
        self.got_frame = False  # the last _poll read a frame (any)

    # --- frames -------------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise HostLinkError(f"sending on the host link: {exc}") from exc

    def _send_session(self, *, reply: bool = False) -> None:
        msg, fv = self.rx.session_message(self.session_counter.take(), reply=reply)
        assert isinstance(msg, HostSession)
        self._send(frame_id(self.node_id, CmdId.HOST_SESSION), encode_host_session(msg, node_id=self.node_id, fv=fv))

    def _poll(self, timeout_s: float) -> ParamResponse | None:
        """One accepted frame of the host link within timeout_s: a ParamResponse is returned,
        a ControllerStatus kept, a session frame handled (answered when it asks for it)."""
        now = self.clock()
        if self.connected and now >= self._next_session_s:
            self._send_session()
            self._next_session_s = now + SESSION_PERIOD_S
        if self.connected:
            timeout_s = min(timeout_s, self._next_session_s - now)
        msg = self.bus.recv(timeout=max(timeout_s, 0.0))
        self.got_frame = msg is not None
        if msg is None or msg.arbitration_id not in self._ids or msg.is_extended_id:
            return None
        res = self.rx.classify(
            msg.arbitration_id, msg.data[: msg.dlc] if msg.data is not None else None,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, is_fd=msg.is_fd,
        )
        m = res.message
        if m is not None:
            self._heard_s = self.clock()
        if isinstance(m, ControllerHostSession):
            if res.reply:
                self._send_session(reply=True)
        elif isinstance(m, ControllerStatus):
            self.status = m
        elif isinstance(m, ParamResponse):
            return m
        elif m is not None:
            self._on_message(m)
        return None

    def _on_message(self, m: object) -> None:
        """Another accepted host-link message (the state stream: hil.host_node)."""

    # --- the link -----------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.rx.peer_s != 0

    def connect(self, timeout_s: float = 5.0) -> None:
        """The handshake: hellos every HELLO_PERIOD_S until the controller's session is known."""
        t_end = self.clock() + timeout_s
        next_hello = 0.0
        while not self.connected:
            now = self.clock()
            if now >= t_end:
                raise HostLinkError(
                    f"no controller answered on node {self.node_id}'s host link within {timeout_s} s "
                    "(no ControllerHostSession: is a controller with the host link on this bus?)"
                )
            if now >= next_hello:
                self._send_session()
                next_hello = now + HELLO_PERIOD_S
            self._poll(min(next_hello, t_end) - now)

    def reconnect(self) -> None:
        """A new host session and a new hello (the controller went silent: it rebooted, and a
        rebooted controller knows no host)."""
        self.session = new_session(self.session)
        self.rx.reset()
        self.rx.set_own_session(self.session)
        self.connect()

    def request(self, op: ParamOp, param_id: int = 0, value: int = 0) -> ParamResponse:
        """One operation, answered (any result: the caller reads it)."""
        if not self.connected:
            self.connect()
        elif self.clock() - self._heard_s > SILENT_S:
            self.reconnect()
        for attempt in range(self.retries + 1):
            n = self.rx.take_n(CmdId.PARAM_REQUEST)
            if n is None:  # the controller rebooted meanwhile: its new session first
                self.connect()
                n = self.rx.take_n(CmdId.PARAM_REQUEST)
                assert n is not None
            req = ParamRequest(n & 0xF, int(op), param_id, s32_from_u32(value))
            self._send(frame_id(self.node_id, CmdId.PARAM_REQUEST),
                       encode_param_request(req, node_id=self.node_id, fv=self.rx.fv(n)))
            self.requests += 1
            if attempt:
                self.retries_used += 1
            t_end = self.clock() + self.reply_timeout_s
            while (left := t_end - self.clock()) > 0:
                resp = self._poll(left)
                if resp is not None and resp.op == int(op) and resp.param_id == param_id:
                    return resp
        raise HostLinkError(
            f"no ParamResponse to {ParamOp(op).name} of parameter {param_id} after {self.retries + 1} tries "
            f"({self.reply_timeout_s} s each)"
        )

    def _ok(self, resp: ParamResponse, what: str) -> int:
        if resp.result != ParamStatus.OK:
            st = ParamStatus(resp.result).name
            raise HostLinkError(f"{what}: the controller answered {st} (value {resp.value})")
        return resp.value

    def read(self, param_id: int, *, staged: bool = False) -> int:
        op = ParamOp.READ_STAGED if staged else ParamOp.READ
        return self._ok(self.request(op, param_id), f"{op.name} {_name(param_id)}")

    def write(self, param_id: int, value: int) -> int:
        resp = self.request(ParamOp.WRITE, param_id, value)
        if resp.result == ParamStatus.OUT_OF_RANGE:
            _, name, lo, hi = PARAMS[param_id]
            raise HostLinkError(f"{name} = {value} refused: outside [{lo}, {hi}]")
        return self._ok(resp, f"WRITE {_name(param_id)} = {value}")

    def read_all(self, *, staged: bool = False) -> list[int]:
        return [self.read(i, staged=staged) for i in range(PARAM_COUNT)]

    def commit(self, words: Sequence[int]) -> int:
        """COMMIT with the CRC-32 of `words` (what the host believes is staged); the signature."""
        resp = self.request(ParamOp.COMMIT, 0, params_crc(list(words)))
        if resp.result == ParamStatus.CRC_MISMATCH:
            raise HostLinkError(
                f"COMMIT refused: the staged set's CRC-32 is 0x{resp.value & 0xFFFFFFFF:08x}, not this set's "
                f"0x{params_crc(list(words)):08x} (another host staged words meanwhile?)"
            )
        if resp.result == ParamStatus.REFUSED:
            raise HostLinkError(f"COMMIT refused by the controller's configuration check (code {resp.value})")
        if resp.result == ParamStatus.NOT_DISABLED:
            raise HostLinkError("COMMIT refused: the controller is running its drive (commit while it is disabled)")
        return self._ok(resp, "COMMIT") & 0xFFFFFFFF

    def discard(self) -> int:
        return self._ok(self.request(ParamOp.DISCARD), "DISCARD") & 0xFFFFFFFF

    def push(self, words: Sequence[int]) -> PushResult:
        """Stage and commit a whole set (only the words that differ go over the bus)."""
        if len(words) != PARAM_COUNT:
            raise HostLinkError(f"a parameter set has {PARAM_COUNT} words, not {len(words)}")
        t0 = self.clock()
        req0, retry0 = self.requests, self.retries_used
        self.discard()  # whatever another host left staged
        active = self.read_all()
        written = 0
        for i, (have, want) in enumerate(zip(active, words, strict=True)):
            if have != want:
                self.write(i, want)
                written += 1
        staged = self.read_all(staged=True)
        if staged != list(words):
            bad = [PARAMS[i][1] for i, (a, b) in enumerate(zip(staged, words, strict=True)) if a != b]
            raise HostLinkError(f"the staged set differs from the pushed one in {', '.join(bad)}")
        sig = self.commit(words)
        if sig != params_crc(list(words)):
            raise HostLinkError(f"the controller's signature 0x{sig:08x} is not the pushed set's 0x{params_crc(list(words)):08x}")
        return PushResult(signature=sig, written=written, requests=self.requests - req0,
                          retries=self.retries_used - retry0, elapsed_s=self.clock() - t0)


def _name(pid: int) -> str:
    return PARAMS[pid][1] if 0 <= pid < PARAM_COUNT else f"#{pid}"

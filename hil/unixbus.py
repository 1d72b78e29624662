"""A CAN bus between processes of one host that cannot leave it: a hub on a Unix-domain
socket (AF_UNIX, SOCK_SEQPACKET) and the python-can interface `unix_hub` that talks to it.

Why not python-can's `udp_multicast`: it binds to every interface and sends to a multicast
group, so its frames go out on the host's network (a user's LAN, a CI runner's). A
Unix-domain socket is a file on this host: no packet of it reaches a network, and a
network namespace with only `lo` does not stop it. python-can-hub (a native library that
needs a separate can-hub daemon, x86_64 wheels only, AGPL) and python-can-remote (a
websocket bridge over TCP with a web UI) were weighed against this: both are much larger
than what is needed, and both put the bus on a TCP or QUIC socket.

CAN semantics kept:
- one order for everybody: the hub is one thread that reads one frame at a time and hands
  it to every other client before it reads the next, so all receivers see all frames in
  the same order (the order of arbitration on a wire), each stamped with the hub's time
  of receipt (`Message.timestamp`, time.time() seconds: the "wire" time all receivers
  share);
- a sender does not see its own frame (unless its bus asked for `receive_own_messages`);
- a client that dies (SIGKILL included) is noticed by its socket closing and dropped; the
  bus goes on for the others;
- a client that does not read (a stopped process) is never waited for: when its socket
  buffer is full the hub drops the frame for that client alone and counts it
  (`HubStats.dropped_full`), as a CAN controller's receive FIFO overflows; a sender that
  outruns a reader by more than a socket buffer overflows it the same way, as on vcan.

Packets (one per SOCK_SEQPACKET datagram, little-endian): kind (1 byte: 'F' a frame,
'H' the hello a client sends first, 'A' the hub's first packet to a client it has taken:
every frame the hub reads after it reaches that client, so a bus opened is a bus joined), then for 'F' the hub's timestamp [s] (float64,
0 from a client), the arbitration ID (uint32), the data length (uint8), flags (uint8:
1 extended, 2 remote, 4 error frame, 8 FD, 16 BRS, 32 ESI) and the data; for 'H' one
flags byte (1: receive own messages). Pure packing: `pack_frame` / `unpack_frame`.

Start a hub: `ddmr hil hub --channel PATH` (or `HubThread(path)` in a process that
outlives the nodes); open a node's bus: `can.Bus(interface="unix_hub", channel=PATH)`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from common.errors import DdmrError

INTERFACE = "unix_hub"  # the python-can interface name (entry point in pyproject.toml)
_HDR = struct.Struct("<cdIBB")  # kind, timestamp [s], arbitration ID, length, flags
_STAMP = struct.Struct("<d")  # the timestamp field, after the kind byte
_HELLO = struct.Struct("<cB")
_F_EXT, _F_RTR, _F_ERR, _F_FD, _F_BRS, _F_ESI = 1, 2, 4, 8, 16, 32
_H_OWN = 1
_ACK = b"A"  # the hub's first packet to a client it took: every frame after it reaches that client
JOIN_TIMEOUT_S = 5.0  # a client waits this long for the hub to take it
_MAX_PACKET = _HDR.size + 64
SUN_PATH_MAX = 107  # bytes of sockaddr_un.sun_path, less the terminating NUL (Linux)


class HubError(can.CanInitializationError, DdmrError):
    """A hub cannot be started or reached at the given path (python-can's init error for
    python-can users; the CLI prints it, exit 2)."""


def pack_frame(msg: can.Message, timestamp_s: float = 0.0) -> bytes:
    data = bytes(msg.data)
    flags = ((_F_EXT if msg.is_extended_id else 0) | (_F_RTR if msg.is_remote_frame else 0)
             | (_F_ERR if msg.is_error_frame else 0) | (_F_FD if msg.is_fd else 0)
             | (_F_BRS if msg.bitrate_switch else 0) | (_F_ESI if msg.error_state_indicator else 0))
    length = msg.dlc if msg.is_remote_frame else len(data)
    return _HDR.pack(b"F", timestamp_s, msg.arbitration_id, length, flags) + data


def unpack_frame(packet: bytes) -> can.Message:
    """The message of an 'F' packet; ValueError for anything else."""
    if len(packet) < _HDR.size or packet[:1] != b"F":
        raise ValueError(f"not a frame packet ({len(packet)} bytes)")
    _k, ts, ident, length, flags = _HDR.unpack_from(packet)
    data = packet[_HDR.size:]
    remote = bool(flags & _F_RTR)
    if (remote and data) or (not remote and len(data) != length) or length > 64:
        raise ValueError(f"frame packet: length {length} with {len(data)} data bytes")
    return can.Message(
        timestamp=ts, arbitration_id=ident, is_extended_id=bool(flags & _F_EXT), is_remote_frame=remote,
        is_error_frame=bool(flags & _F_ERR), is_fd=bool(flags & _F_FD), bitrate_switch=bool(flags & _F_BRS),
        error_state_indicator=bool(flags & _F_ESI), dlc=length, data=None if remote else data, check=False,
    )


def _why(exc: BaseException) -> str:
    return (exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)) or type(exc).__name__


def check_path(path: str | os.PathLike[str]) -> str:
    p = os.fspath(path)
    if not p or len(os.fsencode(p)) > SUN_PATH_MAX:
        raise HubError(f"--channel {p!r}: a Unix socket path of 1 to {SUN_PATH_MAX} bytes")
    return p


@dataclass
class HubStats:
    clients_seen: int = 0
    clients_now: int = 0
    frames_in: int = 0  # frames the hub read from its clients
    deliveries: int = 0  # frame copies handed to receivers
    dropped_full: int = 0  # copies dropped because a receiver's buffer was full
    bad_packets: int = 0  # packets that were not a frame or a hello (counted, not forwarded)


class _Client:
    __slots__ = ("own", "sock")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.own = False


class UnixHub:
    """The hub: `serve_forever()` in the calling thread until `stop()`. Binds `path`
    (a stale socket file left by a killed hub is replaced; a live hub there is an error)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = check_path(path)
        self.stats = HubStats()
        self._sel = selectors.DefaultSelector()
        self._clients: dict[int, _Client] = {}
        self._wake_r, self._wake_w = socket.socketpair()
        self._stopping = False
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._bind()
        except BaseException:
            self._listener.close()
            raise
        self._listener.listen(64)
        self._listener.setblocking(False)
        self._sel.register(self._listener, selectors.EVENT_READ, None)
        self._sel.register(self._wake_r, selectors.EVENT_READ, None)

    def _bind(self) -> None:
        try:
            self._listener.bind(self.path)
            return
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise HubError(f"--channel {self.path}: cannot bind the hub: {exc.strerror}") from None
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            probe.connect(self.path)
        except OSError:  # nobody listens: the file of a hub that died
            os.unlink(self.path)
            self._listener.bind(self.path)
            return
        finally:
            probe.close()
        raise HubError(f"--channel {self.path}: a hub already runs there")

    def serve_forever(self) -> None:
        try:
            while not self._stopping:
                for key, _ev in self._sel.select(timeout=1.0):
                    sock = key.fileobj
                    if sock is self._wake_r:
                        return
                    if sock is self._listener:
                        self._accept()
                    else:
                        self._read(key.fd)
        finally:
            self._close()

    def stop(self) -> None:
        self._stopping = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            sock.setblocking(False)
            self._clients[sock.fileno()] = _Client(sock)
            self._sel.register(sock, selectors.EVENT_READ, None)
            with contextlib.suppress(OSError):  # on the bus from here: the first packet it gets
                sock.send(_ACK, socket.MSG_DONTWAIT)
            self.stats.clients_seen += 1
            self.stats.clients_now = len(self._clients)

    def _drop(self, fd: int) -> None:
        c = self._clients.pop(fd, None)
        if c is not None:
            with contextlib.suppress(KeyError, ValueError):
                self._sel.unregister(c.sock)
            c.sock.close()
        self.stats.clients_now = len(self._clients)

    def _read(self, fd: int) -> None:
        c = self._clients.get(fd)
        if c is None:
            return
        try:
            packet = c.sock.recv(_MAX_PACKET + 1)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # ECONNRESET: the client died
            self._drop(fd)
            return
        if not packet:
            self._drop(fd)
            return
        if packet[:1] == b"H" and len(packet) == _HELLO.size:
            c.own = bool(_HELLO.unpack(packet)[1] & _H_OWN)
            return
        if packet[:1] != b"F" or len(packet) < _HDR.size or len(packet) > _MAX_PACKET:
            self.stats.bad_packets += 1
            return
        self.stats.frames_in += 1
        out = packet[:1] + _STAMP.pack(time.time()) + packet[1 + _STAMP.size:]
        for ofd, other in list(self._clients.items()):
            if other is c and not c.own:
                continue
            try:
                other.sock.send(out, socket.MSG_DONTWAIT)
                self.stats.deliveries += 1
            except (BlockingIOError, InterruptedError):
                self.stats.dropped_full += 1
            except OSError:
                self._drop(ofd)

    def _close(self) -> None:
        for fd in list(self._clients):
            self._drop(fd)
        self._sel.close()
        self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


class HubThread:
    """A hub on a daemon thread of this process: `with HubThread(path) as hub: ...`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.hub = UnixHub(path)
        self.path = self.hub.path
        self._thread = threading.Thread(target=self.hub.serve_forever, name=f"unix-hub {self.path}", daemon=True)
        self._thread.start()

    @property
    def stats(self) -> HubStats:
        return self.hub.stats

    def close(self) -> None:
        self.hub.stop()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> HubThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class UnixHubBus(can.BusABC):
    """python-can interface `unix_hub`: `channel` is the hub's socket path."""

    def __init__(self, channel: Any = None, can_filters: Any = None, *,
                 receive_own_messages: bool = False, fd: bool = False, **kwargs: Any) -> None:
        if channel is None:
            raise HubError("--interface unix_hub needs --channel PATH: the hub's socket file")
        path = check_path(channel)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._sock.connect(path)
            self._sock.send(_HELLO.pack(b"H", _H_OWN if receive_own_messages else 0))
            # on the bus only once the hub has taken the connection (a loaded hub can be
            # late to accept it): frames sent before that would not reach this client
            ready, _, _ = select.select([self._sock], [], [], JOIN_TIMEOUT_S)
            first = self._sock.recv(_MAX_PACKET, socket.MSG_DONTWAIT) if ready else None
        except OSError as exc:
            self._sock.close()
            why = "no hub listens there" if exc.errno in (errno.ENOENT, errno.ECONNREFUSED) else exc.strerror
            raise HubError(f"--interface unix_hub --channel {path}: {why} "
                           f"(start one with `ddmr hil hub --channel {path}`)") from None
        if first != _ACK:
            self._sock.close()
            why = (f"the hub did not take the connection within {JOIN_TIMEOUT_S:g} s" if first is None
                   else f"not a ddmr hub (its first packet {first[:8]!r}, expected {_ACK!r})")
            raise HubError(f"--interface unix_hub --channel {path}: {why}")
        self.channel_info = f"unix_hub {path}"
        self._path = path
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        super().__init__(channel=path, can_filters=can_filters, **kwargs)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # select, not settimeout: a Notifier thread receives while another thread sends
        # on the same socket, and a socket has one timeout
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return None, False
            packet = self._sock.recv(_MAX_PACKET, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return None, False
        except ConnectionResetError:
            packet = b""
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"unix_hub {self._path}: {_why(exc)}") from None
        if not packet:
            raise can.CanOperationError(f"unix_hub {self._path}: the hub closed the bus")
        try:
            msg = unpack_frame(packet)
        except ValueError as exc:
            raise can.CanOperationError(f"unix_hub {self._path}: {exc}") from None
        msg.channel = self._path
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        packet = pack_frame(msg)
        try:
            if timeout is not None:
                _, ready, _ = select.select([], [self._sock], [], timeout)
                if not ready:
                    raise can.CanOperationError(f"unix_hub {self._path}: send timed out after {timeout} s")
            self._sock.send(packet)
        except (OSError, ValueError) as exc:
            raise can.CanOperationError(f"unix_hub {self._path}: {_why(exc)}") from None

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []


def hub_listening(path: str | os.PathLike[str]) -> bool:
    """Whether a hub accepts connections at `path` now."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    try:
        probe.connect(os.fspath(path))
        return True
    except OSError:
        return False
    finally:
        probe.close()


def default_path(directory: str | os.PathLike[str]) -> str:
    """`directory`/bus.sock, checked against the socket path limit."""
    return check_path(Path(directory) / "bus.sock")

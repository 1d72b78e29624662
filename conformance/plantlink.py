"""The harness side of the board link (`ddmr conformance --board-cmd`): the plant link
socket, and the record of the voltage a drive applied, period by period (`Probe`).

The plant link (docs/CONFORMANCE.md, *The board link*): one AF_UNIX SOCK_SEQPACKET socket,
a file on this host. The board connects once at start-up and sends 'B' (link version,
period); then, every drive period after that period's kit calls, 'P' (period index, the
voltage its H-bridge holds for the next period); the harness answers each 'P' at once with
'E': the raw encoder counters after the project's plant advanced one period holding that
voltage, the hardware fault causes present, the CAN controller's status register (state,
TEC, REC) and the power stage's self-test result. Little-endian; pure packing in
`pack_*` / `unpack_*`.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import NamedTuple

from protocol.codec import volts_from_mv
from protocol.e2e import CanState
from sim.plant import Plant

LINK_VERSION = 1
BOOT = struct.Struct("<cBI")  # 'B', link_version, period_us
PERIOD = struct.Struct("<cIhh")  # 'P', period_index, u_r_mv, u_l_mv
ENV = struct.Struct("<cIIHBBBB")  # 'E', enc_r, enc_l, fault_causes, can_state, tec, rec, power_good
_MAX_PACKET = 64


class LinkError(Exception):
    """A packet that breaks the board link (size, kind, version)."""


def pack_boot(period_us: int) -> bytes:
    return BOOT.pack(b"B", LINK_VERSION, period_us)


def unpack_boot(packet: bytes) -> int:
    """The board's period [us] of a 'B' packet."""
    if len(packet) != BOOT.size or packet[:1] != b"B":
        raise LinkError(f"expected 'B' ({BOOT.size} bytes), got {packet[:1]!r} ({len(packet)} bytes)")
    _k, version, period_us = BOOT.unpack(packet)
    if version != LINK_VERSION:
        raise LinkError(f"board link version {version}, the harness speaks {LINK_VERSION}")
    return int(period_us)


def pack_period(period_index: int, u_r_mv: int, u_l_mv: int) -> bytes:
    return PERIOD.pack(b"P", period_index & 0xFFFF_FFFF, u_r_mv, u_l_mv)


def unpack_period(packet: bytes) -> tuple[int, int, int]:
    if len(packet) != PERIOD.size or packet[:1] != b"P":
        raise LinkError(f"expected 'P' ({PERIOD.size} bytes), got {packet[:1]!r} ({len(packet)} bytes)")
    _k, index, u_r, u_l = PERIOD.unpack(packet)
    return int(index), int(u_r), int(u_l)


class Env(NamedTuple):
    """What the harness hands the board with every 'E': its hardware readings."""

    enc_r: int
    enc_l: int
    fault_causes: int
    can_state: int
    tec: int
    rec: int
    power_good: int


def pack_env(e: Env) -> bytes:
    return ENV.pack(b"E", e.enc_r & 0xFFFF_FFFF, e.enc_l & 0xFFFF_FFFF, e.fault_causes, e.can_state, e.tec, e.rec,
                    e.power_good)


def unpack_env(packet: bytes) -> Env:
    if len(packet) != ENV.size or packet[:1] != b"E":
        raise LinkError(f"expected 'E' ({ENV.size} bytes), got {packet[:1]!r} ({len(packet)} bytes)")
    return Env(*ENV.unpack(packet)[1:])


class Sample(NamedTuple):
    t_s: float  # time.time() when the harness got it
    boot: int  # which boot of the board (0 first, +1 per reboot)
    period: int  # the board's period index in that boot
    u_r_mv: int
    u_l_mv: int


class Probe:
    """The voltage the drive applied, one sample per drive period (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._samples: list[Sample] = []
        self.boot = 0

    def add(self, period: int, u_r_mv: int, u_l_mv: int) -> None:
        s = Sample(time.time(), self.boot, period, u_r_mv, u_l_mv)
        with self._lock:
            self._samples.append(s)

    def since(self, t_s: float) -> list[Sample]:
        with self._lock:
            return [s for s in self._samples if s.t_s > t_s]

    def last(self) -> Sample | None:
        with self._lock:
            return self._samples[-1] if self._samples else None

    def count(self) -> int:
        with self._lock:
            return len(self._samples)


@dataclass
class Hardware:
    """The board's hardware readings the harness injects (written by the harness thread,
    read by the link thread: whole-value assignments)."""

    fault_causes: int = 0
    can_state: int = int(CanState.ERROR_ACTIVE)
    tec: int = 0
    rec: int = 0
    power_good: int = 1


class PlantLinkServer:
    """Listens at `path`; serves one board connection at a time on its own thread: every
    'P' advances `plant` one period holding that voltage (clamped to the supply) and is
    answered with 'E' at once."""

    def __init__(self, path: str, plant: Plant, supply_v: float, probe: Probe, hw: Hardware) -> None:
        self.path = path
        self.plant = plant
        self.supply_v = supply_v
        self.probe = probe
        self.hw = hw
        self.period_us: int | None = None
        self.error: str | None = None
        self.connected = threading.Event()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._listener.bind(path)
        self._listener.listen(1)
        self._conn: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = False

    def serve_one(self) -> None:
        """Accept the next board (after a reboot, the new process) on a new thread."""
        self.connected.clear()
        self.period_us = None
        self._thread = threading.Thread(target=self._serve, name="plant-link", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self._listener.settimeout(0.2)
        while not self._stop:
            try:
                conn, _ = self._listener.accept()
                break
            except TimeoutError:
                continue
            except OSError:
                return
        else:
            return
        self._conn = conn
        conn.settimeout(0.5)
        try:
            self._talk(conn)
        except LinkError as exc:
            self.error = str(exc)
        except OSError:
            pass  # the board went away (a reboot, or the end of the run)
        finally:
            conn.close()
            self._conn = None

    def _recv(self, conn: socket.socket) -> bytes | None:
        while not self._stop:
            try:
                return conn.recv(_MAX_PACKET)
            except TimeoutError:
                continue
        return None

    def _talk(self, conn: socket.socket) -> None:
        first = self._recv(conn)
        if not first:
            return
        self.period_us = unpack_boot(first)
        dt_s = self.period_us * 1e-6
        self.connected.set()
        while (packet := self._recv(conn)) :
            index, u_r, u_l = unpack_period(packet)
            self.probe.add(index, u_r, u_l)
            lim = self.supply_v
            self.plant.advance(max(-lim, min(lim, volts_from_mv(u_r))), max(-lim, min(lim, volts_from_mv(u_l))), dt_s)
            enc_r, enc_l = self.plant.encoder_counts()
            hw = self.hw
            conn.send(pack_env(Env(enc_r, enc_l, hw.fault_causes, hw.can_state, hw.tec, hw.rec, hw.power_good)))

    def drop(self) -> None:
        """Close the current board's link (the board process exits on it)."""
        conn = self._conn
        if conn is not None:
            with contextlib.suppress(OSError):
                conn.shutdown(socket.SHUT_RDWR)
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def close(self) -> None:
        self._stop = True
        self.drop()
        self._listener.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

"""The exported C E2E core (ddmr_e2e.c) against hil.protocol.e2e.E2EReceiver, the Python
reference of protocol 3, bit for bit, on both receive sides: the same frames (genuine, lost,
replayed from any earlier point including other sessions, corrupted, short, protocol-1/2
heartbeats) through E2EReceiver.classify and ddmr_e2e_check / _check_fresh /
_session_rx give the same status, reconstructed n, lost count, session events and learnt
sessions; session frames the C builds equal the Python's; resync_to and the plausibility
take-back agree. Reboots and a renewal of the sender and a reboot of the receiver happen
mid-stream. UBSan build (any undefined behaviour aborts)."""

from __future__ import annotations

import ctypes
import random
import shutil
import subprocess
from typing import Any

import pytest

from hil.protocol.c_e2e import e2e_header, e2e_source
from hil.protocol.codec import (
    CONTROLLER_TX_CMDS,
    COUNTER_BITS,
    DRIVE_TX_CMDS,
    HEARTBEAT_CMDS,
    LAYOUTS,
    SESSION_CMDS,
    SPEC_BY_CMD,
    CmdId,
    encode,
    frame_id,
)
from hil.protocol.crc8 import e2e_crc as v1_crc8
from hil.protocol.crc16 import e2e_crc16
from hil.protocol.e2e import TIMED_CMDS, E2EReceiver, RxStatus

EV_NEW, EV_REPLY, EV_PAIR = 0x01, 0x02, 0x04
VERSIONED = 0x01
NODE = 1


class _Rx(ctypes.Structure):
    _fields_ = [("last_n", ctypes.c_uint32), ("last_tick", ctypes.c_uint32), ("synced", ctypes.c_uint8),
                ("timed", ctypes.c_uint8)]


class _Session(ctypes.Structure):
    _fields_ = [("own", ctypes.c_uint32), ("peer", ctypes.c_uint32), ("hello_from", ctypes.c_uint32),
                ("peer_floor", ctypes.c_uint32)]


class _Info(ctypes.Structure):
    _fields_ = [("n", ctypes.c_uint32), ("lost", ctypes.c_uint16), ("peer_version", ctypes.c_uint8)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    d = tmp_path_factory.mktemp("e2e")
    (d / "ddmr_e2e.h").write_text(e2e_header())
    (d / "ddmr_e2e.c").write_text(e2e_source())
    so = d / "e2e.so"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-fsanitize=undefined",
                    "-fno-sanitize-recover=all", "-shared", "-fPIC", "-o", str(so), str(d / "ddmr_e2e.c")],
                   check=True)
    lib = ctypes.CDLL(str(so))
    u8, u8p, u16, u32 = ctypes.c_uint8, ctypes.POINTER(ctypes.c_uint8), ctypes.c_uint16, ctypes.c_uint32
    rxp, sp, ip = ctypes.POINTER(_Rx), ctypes.POINTER(_Session), ctypes.POINTER(_Info)
    lib.ddmr_e2e_check.argtypes = [rxp, sp, u16, u8p, u8, u8, u16, u8, ip]
    lib.ddmr_e2e_check_fresh.argtypes = [rxp, sp, u16, u8p, u8, u8, u32, u8, ip]
    lib.ddmr_e2e_rx_resync_to.argtypes = [rxp, u32]
    lib.ddmr_e2e_session_rx.argtypes = [sp, u16, u8p, u8, u8p, u8p]
    lib.ddmr_e2e_session_frame.argtypes = [sp, u16, u8, ctypes.c_int, u8p]
    lib.ddmr_e2e_seal.argtypes = [sp, u16, u8p, u8, u32]
    return lib


def _buf(frame: bytes) -> Any:
    return (ctypes.c_uint8 * 8)(*bytes(frame).ljust(8, b"\0")[:8])


class CReceiver:
    """The C twin of one node's E2EReceiver: a session and one rx state per data stream."""

    def __init__(self, lib: ctypes.CDLL, cmds: frozenset[int], own: int) -> None:
        self.lib = lib
        self.data_cmds = sorted(c for c in cmds if c not in SESSION_CMDS)
        self.session_cmd = next(c for c in cmds if c in SESSION_CMDS)
        self.sess = _Session(own, 0, 0)
        self.rx = {c: _Rx() for c in self.data_cmds}

    def reboot(self, own: int) -> None:
        self.sess = _Session(own, 0, 0)
        self.rx = {c: _Rx() for c in self.data_cmds}

    def classify(self, ident: int, data: bytes, tick: int) -> tuple[int, int | None, int, int]:
        """(status, n, lost, events)"""
        cmd = ident & 0x1F
        if cmd == self.session_cmd:
            ev = ctypes.c_uint8(0)
            ver = ctypes.c_uint8(0)
            st = self.lib.ddmr_e2e_session_rx(ctypes.byref(self.sess), ident, _buf(data), len(data),
                                              ctypes.byref(ev), ctypes.byref(ver))
            if ev.value & EV_PAIR:
                self.rx = {c: _Rx() for c in self.data_cmds}
            return st, None, 0, ev.value
        info = _Info()
        opts = VERSIONED if cmd in HEARTBEAT_CMDS else 0
        if cmd in TIMED_CMDS:
            st = self.lib.ddmr_e2e_check_fresh(ctypes.byref(self.rx[cmd]), ctypes.byref(self.sess), ident,
                                               _buf(data), len(data), COUNTER_BITS[cmd], tick & 0xFFFFFFFF, opts,
                                               ctypes.byref(info))
        else:
            st = self.lib.ddmr_e2e_check(ctypes.byref(self.rx[cmd]), ctypes.byref(self.sess), ident, _buf(data),
                                         len(data), COUNTER_BITS[cmd], 0, opts, ctypes.byref(info))
        accepted = st in (RxStatus.OK, RxStatus.SKIP)
        return st, (info.n if accepted else None), info.lost, 0

    def session_frame(self, ident: int, counter: int, reply: bool) -> bytes:
        buf = _buf(bytes(8))
        self.lib.ddmr_e2e_session_frame(ctypes.byref(self.sess), ident, counter, int(reply), buf)
        return bytes(buf)


def _random_message(rng: random.Random, cmd: int, n: int) -> Any:
    """A message of `cmd` with random fields and n's low bits in its counter."""
    spec = SPEC_BY_CMD[cmd]
    vals: list[Any] = []
    for k, (_name, _start, length, signed) in enumerate(LAYOUTS[cmd]):
        if k == 0:
            vals.append(n & ((1 << COUNTER_BITS[cmd]) - 1))
        elif signed:
            vals.append(rng.randrange(-(1 << (length - 1)), 1 << (length - 1)))
        else:
            vals.append(rng.randrange(1 << length))
    if cmd in HEARTBEAT_CMDS:
        vals[1] = 3
    if spec.type.__name__ == "WheelVoltageCmd":
        vals[1] = bool(vals[1])
    return spec.type(*vals)


def _old_heartbeat(rng: random.Random, ident: int, version: int) -> bytes:
    raw = bytearray(rng.getrandbits(8) for _ in range(8))
    raw[3] = version if version == 2 else raw[3]
    if version == 2:
        crc = e2e_crc16(ident, raw)
        raw[0], raw[1] = crc & 0xFF, crc >> 8
    else:
        raw[0] = v1_crc8(ident, raw)
    return bytes(raw)


@pytest.mark.parametrize("role", ["Drive", "Controller"])
def test_c_classifies_like_the_python_receiver(lib: ctypes.CDLL, role: str) -> None:
    rng = random.Random(2026 if role == "Drive" else 2027)
    own, peer_s = 0x1000_0000, 0xF000_0000 - 50
    if role == "Drive":
        rx, tx = E2EReceiver.for_drive(node_id=NODE, session=own), E2EReceiver.for_controller(node_id=NODE, session=peer_s)
        cmds = CONTROLLER_TX_CMDS
    else:
        rx, tx = E2EReceiver.for_controller(node_id=NODE, session=own), E2EReceiver.for_drive(node_id=NODE, session=peer_s)
        cmds = DRIVE_TX_CMDS
    c = CReceiver(lib, cmds, own)
    data_cmds = c.data_cmds
    timed = next(x for x in data_cmds if x in TIMED_CMDS)
    heartbeat = next(x for x in data_cmds if x in HEARTBEAT_CMDS)
    tx_ann = frame_id(NODE, next(x for x in (CmdId.DRIVE_SESSION, CmdId.CONTROLLER_SESSION) if x != c.session_cmd))
    log: list[tuple[int, bytes]] = []
    seen: dict[str, int] = {}
    tick = 0xFFFF_FF00  # the receiver's clock wraps early on
    ann_counter = 0

    def deliver(ident: int, data: bytes) -> RxStatus:
        py = rx.classify(ident, data, now_ticks=tick if ident & 0x1F == timed else None)
        cc = c.classify(ident, data, tick)
        ev = (EV_NEW if py.new_session else 0) | (EV_REPLY if py.reply else 0) | (EV_PAIR if py.pair_changed else 0)
        assert (int(py.status), py.n, py.lost, ev) == cc, (ident, data.hex(), py, cc)
        assert (c.sess.own, c.sess.peer, c.sess.hello_from, c.sess.peer_floor) == (
            rx.own_s, rx.peer_s, rx.hello_from, rx.peer_floor)
        seen[py.status.name] = seen.get(py.status.name, 0) + 1
        if py.new_session:
            seen["new_session"] = seen.get("new_session", 0) + 1
        if py.reply:  # the receiver answers at once: the C builds the same frame
            answer(reply=True)
        return py.status

    def answer(*, reply: bool) -> None:
        nonlocal ann_counter
        msg, fv = rx.session_message(ann_counter, reply=reply)
        arb, py_frame = encode(msg, node_id=NODE, fv=fv)
        assert arb == tx_ann
        assert c.session_frame(arb, ann_counter, reply) == py_frame and c.sess.hello_from == rx.hello_from
        ann_counter = (ann_counter + 1) & 0xFF
        tx.classify(arb, py_frame)

    def sender_session(*, reply: bool = False) -> None:
        msg, fv = tx.session_message(rng.randrange(256), reply=reply)
        arb, frame = encode(msg, node_id=NODE, fv=fv)
        log.append((arb, frame))
        deliver(arb, frame)

    def handshake() -> None:
        for _ in range(6):
            sender_session(reply=bool(tx.hello_from))
            answer(reply=False)  # the periodic one: the sender learns ours from it
            if rx.peer_s == tx.own_s and tx.peer_s == rx.own_s:
                return
        raise AssertionError("no handshake")

    # before any session: data frames are WRONG_SESSION (or WRONG_VERSION for old heartbeats)
    deliver(frame_id(NODE, heartbeat), _old_heartbeat(rng, frame_id(NODE, heartbeat), 2))
    handshake()
    for step in range(30000):
        if step in (8000, 20000):  # the sender reboots with a greater session
            tx.reset()
            tx.set_own_session(peer_s + step)
            handshake()
        if step == 14000:  # the sender renews (no reboot): the receiver learns it by rule 1
            tx.renew(tx.own_s + 1)
            handshake()
        if step == 25000:  # the receiver reboots; an old session frame replayed first
            rx.reset()
            rx.set_own_session(own + 7)
            c.reboot(own + 7)
            deliver(*next(f for f in log if f[0] & 0x1F in SESSION_CMDS))
            for f in log[-5:]:  # data frames before a peer session: nothing can be checked
                deliver(*f)
            handshake()
        tick += rng.choice((1, 1, 1, 2, 0, 50)) if rng.random() < 0.99 else 3000
        cmd = timed if rng.random() < 0.8 else rng.choice(data_cmds)
        n = tx.take_n(cmd)
        assert n is not None
        arb, frame = encode(_random_message(rng, cmd, n), node_id=NODE, fv=tx.fv(n))
        r = rng.random()
        if r < 0.04:
            continue  # lost
        log.append((arb, frame))
        undo = _Rx.from_buffer_copy(c.rx[cmd])
        st = deliver(arb, frame)
        if cmd == timed and st in (RxStatus.OK, RxStatus.SKIP) and rng.random() < 0.02:
            # the plausibility take-back: the C node restores its copy of the state
            assert rx.reject_implausible(arb)
            c.rx[cmd] = undo
            seen["implausible"] = seen.get("implausible", 0) + 1
        if r < 0.2:  # a replay of any age, from this or an earlier session
            deliver(*log[rng.randrange(len(log))])
        elif r < 0.25:  # corrupted
            bad = bytearray(frame)
            bad[rng.randrange(8)] ^= 1 << rng.randrange(8)
            deliver(arb, bytes(bad))
        elif r < 0.26:
            deliver(arb, frame[: rng.randrange(8)])
        elif r < 0.27:
            ident = frame_id(NODE, heartbeat)
            deliver(ident, _old_heartbeat(rng, ident, rng.choice((1, 2))))
        elif r < 0.28 and role == "Drive":  # an ENABLE's resync to cmd_next, never backwards
            n_next = max(0, tx.next_n(timed) + rng.choice((-5, 0, 0, 3)))
            want = rx.resync_to(frame_id(NODE, timed), n_next)
            assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(c.rx[timed]), n_next) == int(want)
            seen["resync"] = seen.get("resync", 0) + int(want)
    for must in ("OK", "SKIP", "REPEAT", "STALE", "BAD_CRC", "WRONG_DLC", "WRONG_VERSION", "WRONG_SESSION",
                 "new_session"):
        assert seen.get(must, 0) > 0, (must, seen)


def test_a_replayed_old_session_is_never_learnt_again(lib: ctypes.CDLL) -> None:
    """The drive reboots (its hello with a greater session drops the old one); a frame the old
    drive folded with the controller's session, replayed before the new drive's answer, still
    passes the CRC: both receivers refuse it as STALE (peer_floor), and learn the new session."""
    ctrl = E2EReceiver.for_controller(node_id=NODE, session=500)
    c = CReceiver(lib, DRIVE_TX_CMDS, 500)
    old = E2EReceiver.for_drive(node_id=NODE, session=100)

    def frame(rx: E2EReceiver, *, reply: bool = False) -> tuple[int, bytes]:
        msg, fv = rx.session_message(0, reply=reply)
        return encode(msg, node_id=NODE, fv=fv)

    def both(arb: int, data: bytes) -> RxStatus:
        py = ctrl.classify(arb, data)
        st, _n, _lost, ev = c.classify(arb, data, 0)
        assert int(py.status) == st and bool(ev & EV_NEW) == py.new_session
        assert (c.sess.peer, c.sess.hello_from, c.sess.peer_floor) == (ctrl.peer_s, ctrl.hello_from, ctrl.peer_floor)
        return py.status

    assert both(*frame(old)) == RxStatus.OK  # hello
    arb, data = frame(ctrl, reply=True)
    old.classify(arb, data)
    folded_old = frame(old, reply=True)
    assert both(*folded_old) == RxStatus.OK and ctrl.peer_s == 100
    new = E2EReceiver.for_drive(node_id=NODE, session=200)
    assert both(*frame(new)) == RxStatus.OK and ctrl.peer_s == 0  # the reboot's hello
    assert both(*folded_old) == RxStatus.STALE and ctrl.peer_s == 0  # replayed: not learnt
    arb, data = frame(ctrl, reply=True)
    new.classify(arb, data)
    assert both(*frame(new, reply=True)) == RxStatus.OK and ctrl.peer_s == c.sess.peer == 200

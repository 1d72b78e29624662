"""The exported C E2E core (ddmr_e2e.c) against protocol.e2e.E2EReceiver, the Python
reference of protocol 3, and the binding spec's CRC vectors, bit for bit, on both receive sides: the same frames (genuine, lost,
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

from protocol.c_e2e import e2e_header, e2e_source
from protocol.codec import (
    CONTROLLER_TX_CMDS,
    COUNTER_BITS,
    DRIVE_TX_CMDS,
    HEARTBEAT_CMDS,
    LAYOUTS,
    PROTOCOL_VERSION,
    SESSION_CMDS,
    SPEC_BY_CMD,
    CmdId,
    encode,
    frame_id,
)
from protocol.crc8 import e2e_crc as v1_crc8
from protocol.crc16 import e2e_crc16, e2e_crc_v3
from protocol.e2e import TIMED_CMDS, E2EReceiver, RxStatus, freshness_window

EV_NEW, EV_REPLY, EV_PAIR = 0x01, 0x02, 0x04
VERSIONED = 0x01
NODE = 1
CMD, ST = frame_id(NODE, CmdId.WHEEL_VOLTAGE_CMD), frame_id(NODE, CmdId.DRIVE_STATUS)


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
    lib.ddmr_e2e_protect.argtypes = [u16, u8p, u32, u32, u32]
    lib.ddmr_e2e_crc.argtypes = [u16, u8p, u32, u32, u32]
    lib.ddmr_e2e_crc.restype = u16
    lib.ddmr_e2e_crc_v2.argtypes = [u16, u8p]
    lib.ddmr_e2e_crc_v2.restype = u16
    lib.ddmr_e2e_crc8_v1.argtypes = [u16, u8p]
    lib.ddmr_e2e_crc8_v1.restype = u8
    lib.ddmr_e2e_old_version.argtypes = [u16, u8p, ctypes.c_int]
    lib.ddmr_e2e_old_version.restype = u8
    lib.ddmr_e2e_fresh_window.argtypes = [u32, u8]
    lib.ddmr_e2e_fresh_window.restype = u16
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


# the binding spec's vectors: (data_id, n, S_sender, S_receiver) -> bytes 0, 1 over 8 zero bytes
SPEC_VECTORS = [
    ((0x1234, 0, 0, 0), "9a0d"), ((0x1234, 1, 0, 0), "fb76"), ((0x02C, 0, 1, 2), "3651"),
    ((0x02C, 4096, 1, 2), "8247"), ((0x02C, 0, 2, 2), "f9e0"), ((0x02C, 0, 1, 3), "9614"),
]


@pytest.mark.parametrize(("args", "want"), SPEC_VECTORS)
def test_crc_spec_vectors(lib: ctypes.CDLL, args: tuple[int, int, int, int], want: str) -> None:
    buf = _buf(bytes(8))
    lib.ddmr_e2e_protect(args[0], buf, *args[1:])
    assert bytes(buf[:2]).hex() == want
    crc = lib.ddmr_e2e_crc(args[0], _buf(bytes(8)), *args[1:])
    assert crc == e2e_crc_v3(args[0], bytes(8), *args[1:]) == int.from_bytes(bytes.fromhex(want), "little")


def test_crcs_match_python(lib: ctypes.CDLL) -> None:
    rng = random.Random(5)
    for _ in range(3000):
        data = bytes(rng.getrandbits(8) for _ in range(8))
        ident = rng.getrandbits(11)
        args = (rng.getrandbits(32), rng.getrandbits(32), rng.getrandbits(32))
        assert lib.ddmr_e2e_crc(ident, _buf(data), *args) == e2e_crc_v3(ident, data, *args)
        assert lib.ddmr_e2e_crc_v2(ident, _buf(data)) == e2e_crc16(ident, data)
        assert lib.ddmr_e2e_crc8_v1(ident, _buf(data)) == v1_crc8(ident, data)


def test_old_versions_are_told_apart(lib: ctypes.CDLL) -> None:
    """A frame that fails the current CRC is WRONG_VERSION only if it passes the v2 CRC (or,
    for a heartbeat, the v1 CRC-8) and byte 3 is not the current version."""
    rng = random.Random(3)
    for _ in range(500):
        ident = rng.getrandbits(11)
        body = bytearray(rng.getrandbits(8) for _ in range(8))
        body[3] = 2
        v2 = e2e_crc16(ident, body)
        body[0], body[1] = v2 & 0xFF, v2 >> 8
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 2
        body[3] = PROTOCOL_VERSION  # a v2 CRC over a frame that says the current version: not an old peer
        v2 = e2e_crc16(ident, body)
        body[0], body[1] = v2 & 0xFF, v2 >> 8
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 1) == (1 if v1_crc8(ident, body) == body[0] else 0)
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 0
        body[3] = rng.choice((1, PROTOCOL_VERSION))  # a protocol-1 frame: byte 3 is any payload byte
        body[1] ^= 0x55
        body[0] = v1_crc8(ident, body)
        if e2e_crc16(ident, body) == body[0] | body[1] << 8:  # a v2 CRC by chance
            continue
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 1) == 1
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 0


def test_seal_matches_the_python_sender(lib: ctypes.CDLL) -> None:
    """ddmr_e2e_seal (n's low bits into the counter field, the CRC with (n, own, peer)) gives
    the bytes protocol.codec encodes with that freshness value."""
    rng = random.Random(8)
    own, peer = 0xDEADBEEF, 0x01020304
    sess = _Session(own, peer, 0)
    for _ in range(3000):
        cmd = rng.choice((CmdId.WHEEL_VOLTAGE_CMD, CmdId.DRIVE_STATUS, CmdId.ENCODER_FEEDBACK))
        n = rng.getrandbits(32) if rng.random() < 0.3 else rng.randrange(10_000)
        arb, want = encode(_random_message(rng, cmd, n), node_id=NODE, fv=(n, own, peer))
        buf = _buf(b"\0\0" + want[2:])
        buf[2] ^= rng.getrandbits(8)  # whatever the counter bits held before: seal writes them
        if COUNTER_BITS[cmd] == 12:
            buf[3] ^= rng.getrandbits(4)
        lib.ddmr_e2e_seal(ctypes.byref(sess), arb, buf, COUNTER_BITS[cmd], n)
        assert bytes(buf) == want


def test_check_before_any_peer_session_is_wrong_session_and_dlc_first(lib: ctypes.CDLL) -> None:
    rx, sess, info = _Rx(), _Session(5, 0, 0), _Info()
    f = bytes(8)
    assert lib.ddmr_e2e_check(ctypes.byref(rx), ctypes.byref(sess), CMD, _buf(f), 8, 12, 0, 0,
                              ctypes.byref(info)) == RxStatus.WRONG_SESSION
    assert lib.ddmr_e2e_check(ctypes.byref(rx), ctypes.byref(sess), CMD, _buf(f), 7, 12, 0, 0,
                              ctypes.byref(info)) == RxStatus.WRONG_DLC
    assert rx.synced == 0


def _hb(n: int, version: int, s_sender: int, s_receiver: int) -> bytes:
    raw = bytearray(8)
    raw[2], raw[3] = n & 0xFF, version
    crc = e2e_crc_v3(ST, raw, n, s_sender, s_receiver)
    raw[0], raw[1] = crc & 0xFF, crc >> 8
    return bytes(raw)


def test_versioned_frames(lib: ctypes.CDLL) -> None:
    """A heartbeat whose current CRC passes with byte 3 != PROTOCOL_VERSION is WRONG_VERSION and moves nothing; a v2
    heartbeat (Profile 5 CRC, version 2) is WRONG_VERSION with peer_version 2, a v1 one (CRC-8)
    with 1; unversioned, the same frames are BAD_CRC."""
    rx, sess, info = _Rx(), _Session(7, 9, 0), _Info()

    def chk(f: bytes, opts: int = VERSIONED) -> int:
        return int(lib.ddmr_e2e_check(ctypes.byref(rx), ctypes.byref(sess), ST, _buf(f), 8, 8, 0, opts,
                                      ctypes.byref(info)))

    assert chk(_hb(0, 2, 9, 7)) == RxStatus.WRONG_VERSION and info.peer_version == 2 and rx.synced == 0
    assert chk(_hb(0, PROTOCOL_VERSION, 9, 7)) == RxStatus.OK and info.n == 0
    v2 = bytearray(8)
    v2[2], v2[3] = 1, 2
    crc = e2e_crc16(ST, v2)
    v2[0], v2[1] = crc & 0xFF, crc >> 8
    assert chk(bytes(v2)) == RxStatus.WRONG_VERSION and info.peer_version == 2
    assert chk(bytes(v2), 0) == RxStatus.BAD_CRC
    v1 = bytearray(8)
    v1[2], v1[3], v1[1] = 1, 1, 0x77
    v1[0] = v1_crc8(ST, v1)
    assert chk(bytes(v1)) == RxStatus.WRONG_VERSION and info.peer_version == 1
    assert chk(_hb(1, PROTOCOL_VERSION, 9, 7)) == RxStatus.OK and info.n == 1 and rx.last_n == 1


def test_resync_to_never_goes_backwards(lib: ctypes.CDLL) -> None:
    rx = _Rx()
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 0) == 0 and rx.synced == 0
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 1) == 1 and (rx.synced, rx.last_n) == (1, 0)
    rx.timed, rx.last_n = 1, 5000
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 5001) == 0 and rx.last_n == 5000 and rx.timed == 1
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 4000) == 0 and rx.last_n == 5000
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 9000) == 1 and (rx.last_n, rx.timed) == (8999, 0)
    rx.last_n = 0xFFFFFFF0
    assert lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 0xFFFFFFFF) == 1 and rx.last_n == 0xFFFFFFFE
    # after a resync the next frame with n = n_next is OK, one behind it REPEAT
    sess, info = _Session(7, 9, 0), _Info()
    rx = _Rx()
    lib.ddmr_e2e_rx_resync_to(ctypes.byref(rx), 70000)
    raw = bytearray(8)
    for n, want in ((69999, RxStatus.REPEAT), (70000, RxStatus.OK), (70000 + 4096, RxStatus.BAD_CRC)):
        raw[2], raw[3] = n & 0xFF, (n >> 8) & 0x0F
        crc = e2e_crc_v3(CMD, raw, n, 9, 7)
        raw[0], raw[1] = crc & 0xFF, crc >> 8
        st = lib.ddmr_e2e_check(ctypes.byref(rx), ctypes.byref(sess), CMD, _buf(bytes(raw)), 8, 12, 0, 0,
                                ctypes.byref(info))
        assert st == want, n


def test_fresh_window_matches_python_and_bounds_the_check(lib: ctypes.CDLL) -> None:
    for bits in (8, 12):
        for e in [*range(0, 300), 2040, 2044, 2045, 2046, 2047, 5000, 0x7FFFFFFF, 0xFFFFFFFF]:
            want = freshness_window(e, bits)
            assert lib.ddmr_e2e_fresh_window(e, bits) == want, (bits, e)
    rx, sess, info = _Rx(), _Session(7, 9, 0), _Info()

    def frame(n: int) -> ctypes.Array[ctypes.c_uint8]:
        raw = bytearray(8)
        raw[2], raw[3] = n & 0xFF, (n >> 8) & 0x0F
        crc = e2e_crc_v3(CMD, raw, n, 9, 7)
        raw[0], raw[1] = crc & 0xFF, crc >> 8
        return _buf(bytes(raw))

    def chk(n: int, tick: int) -> int:
        return int(lib.ddmr_e2e_check_fresh(ctypes.byref(rx), ctypes.byref(sess), CMD, frame(n), 8, 12,
                                            tick & 0xFFFFFFFF, 0, ctypes.byref(info)))

    t0 = 0xFFFFFFFE  # the tick wraps
    assert chk(0, t0) == RxStatus.OK
    # 10 ahead 2 ticks later is beyond 2 + 3: the candidate is the older n with those bits,
    # which the CRC refuses (n' < 0 here)
    assert chk(10, t0 + 2) == RxStatus.BAD_CRC
    assert chk(5, t0 + 2) == RxStatus.SKIP and info.lost == 4 and info.n == 5
    assert chk(5 + 2047, t0 + 2 + 5000) == RxStatus.SKIP and info.n == 2052
    assert chk(2052 + 10, t0 + 2 + 5000 + 2) == RxStatus.BAD_CRC  # the same, now with n' = 2062 - 4096 + ...
    assert chk(2050, t0 + 2 + 5000 + 3) == RxStatus.STALE  # a genuine late frame of the pair
    assert chk(2052, t0 + 2 + 5000 + 3) == RxStatus.REPEAT

"""The exported protocol-3 E2E core in C (ddmr_e2e.c from hil/protocol/c_e2e.py) against the
Python reference semantics (hil/protocol/freshness_v3.py) and the binding spec's vectors, bit
for bit: CRC, data-frame verdicts and reconstructed n, session-frame verdicts, the learnt
sessions and the new_session rule, over scripted traffic with replays of any age, corruption,
reboots, a renewal and a replayed hello to a fresh node. The C is compiled with gcc -Wall
-Wextra -Werror -pedantic and UBSan (any undefined behaviour aborts)."""

from __future__ import annotations

import ctypes
import random
import shutil
import subprocess

import pytest

from hil.protocol.c_e2e import e2e_header, e2e_source
from hil.protocol.crc8 import e2e_crc as v1_crc8
from hil.protocol.crc16 import e2e_crc16
from hil.protocol.e2e import RxStatus, freshness_window
from hil.protocol.freshness_v3 import V3Endpoint, V3Status, v3_crc

CMD, ST, D_ANN, C_ANN = 0x02C, 0x021, 0x025, 0x026
BITS = {CMD: 12, ST: 8}
VERSIONED = 0x01
EV_NEW, EV_REPLY, EV_PAIR = 0x01, 0x02, 0x04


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
    d = tmp_path_factory.mktemp("v3")
    (d / "ddmr_e2e.h").write_text(e2e_header())
    (d / "ddmr_e2e.c").write_text(e2e_source())
    so = d / "e2e.so"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-O2",
                    "-fsanitize=undefined", "-fno-sanitize-recover=all", "-shared", "-fPIC", "-o", str(so),
                    str(d / "ddmr_e2e.c")], check=True)
    lib = ctypes.CDLL(str(so))
    u8, u8p, u16, u32 = ctypes.c_uint8, ctypes.POINTER(ctypes.c_uint8), ctypes.c_uint16, ctypes.c_uint32
    rxp, sp, ip = ctypes.POINTER(_Rx), ctypes.POINTER(_Session), ctypes.POINTER(_Info)
    lib.ddmr_e2e_crc.argtypes = [u16, u8p, u32, u32, u32]
    lib.ddmr_e2e_crc.restype = u16
    lib.ddmr_e2e_crc_v2.argtypes = [u16, u8p]
    lib.ddmr_e2e_crc_v2.restype = u16
    lib.ddmr_e2e_crc8_v1.argtypes = [u16, u8p]
    lib.ddmr_e2e_crc8_v1.restype = u8
    lib.ddmr_e2e_old_version.argtypes = [u16, u8p, ctypes.c_int]
    lib.ddmr_e2e_old_version.restype = u8
    lib.ddmr_e2e_seal.argtypes = [sp, u16, u8p, u8, u32]
    lib.ddmr_e2e_protect.argtypes = [u16, u8p, u32, u32, u32]
    lib.ddmr_e2e_check.argtypes = [rxp, sp, u16, u8p, u8, u8, u16, u8, ip]
    lib.ddmr_e2e_check_fresh.argtypes = [rxp, sp, u16, u8p, u8, u8, u32, u8, ip]
    lib.ddmr_e2e_rx_resync_to.argtypes = [rxp, u32]
    lib.ddmr_e2e_session_rx.argtypes = [sp, u16, u8p, u8, u8p, u8p]
    lib.ddmr_e2e_session_fold.argtypes = [sp, ctypes.c_int]
    lib.ddmr_e2e_session_fold.restype = u32
    lib.ddmr_e2e_session_frame.argtypes = [sp, u16, u8, ctypes.c_int, u8p]
    lib.ddmr_e2e_session_renew.argtypes = [sp]
    lib.ddmr_e2e_fresh_window.argtypes = [u32, u8]
    lib.ddmr_e2e_fresh_window.restype = u16
    return lib


def _buf(frame: bytes) -> ctypes.Array[ctypes.c_uint8]:
    return (ctypes.c_uint8 * 8)(*bytes(frame).ljust(8, b"\0"))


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
    assert crc == v3_crc(args[0], bytes(8), *args[1:]) == int.from_bytes(bytes.fromhex(want), "little")


def test_crcs_match_python(lib: ctypes.CDLL) -> None:
    rng = random.Random(5)
    for _ in range(3000):
        data = bytes(rng.getrandbits(8) for _ in range(8))
        ident = rng.getrandbits(11)
        args = (rng.getrandbits(32), rng.getrandbits(32), rng.getrandbits(32))
        assert lib.ddmr_e2e_crc(ident, _buf(data), *args) == v3_crc(ident, data, *args)
        assert lib.ddmr_e2e_crc_v2(ident, _buf(data)) == e2e_crc16(ident, data)
        assert lib.ddmr_e2e_crc8_v1(ident, _buf(data)) == v1_crc8(ident, data)


def test_old_versions_are_told_apart(lib: ctypes.CDLL) -> None:
    """A frame that fails the v3 CRC is WRONG_VERSION only if it passes the v2 CRC (or, for a
    heartbeat, the v1 CRC-8) and byte 3 is not 3."""
    rng = random.Random(3)
    for _ in range(500):
        ident = rng.getrandbits(11)
        body = bytearray(rng.getrandbits(8) for _ in range(8))
        body[3] = 2
        v2 = e2e_crc16(ident, body)
        body[0], body[1] = v2 & 0xFF, v2 >> 8
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 2
        body[3] = 3  # a v2 CRC over a frame that says 3: not an old peer
        v2 = e2e_crc16(ident, body)
        body[0], body[1] = v2 & 0xFF, v2 >> 8
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 1) == (1 if v1_crc8(ident, body) == body[0] else 0)
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 0
        body[3] = rng.choice((1, 3))  # a protocol-1 frame: byte 3 is any payload byte
        body[1] ^= 0x55
        body[0] = v1_crc8(ident, body)
        if e2e_crc16(ident, body) == body[0] | body[1] << 8:  # a v2 CRC by chance
            continue
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 1) == 1
        assert lib.ddmr_e2e_old_version(ident, _buf(body), 0) == 0


class _CSide:
    """The C receive side of one endpoint, fed the same frames as the Python one."""

    def __init__(self, lib: ctypes.CDLL, own: V3Endpoint) -> None:
        self.lib, self.own = lib, own
        self.rx = {i: _Rx() for i in BITS}
        self.sess = _Session(own.s, 0, 0)

    def receive(self, ident: int, frame: bytes) -> tuple[int, int | None]:
        self.sess.own = self.own.s
        if ident == self.own.peer_announce_id:
            ev, ver = ctypes.c_uint8(0), ctypes.c_uint8(0)
            prev = self.sess.peer
            st = self.lib.ddmr_e2e_session_rx(ctypes.byref(self.sess), ident, _buf(frame), 8, ctypes.byref(ev),
                                              ctypes.byref(ver))
            # the spec's new_session: whenever a known peer session is replaced or dropped
            assert bool(ev.value & EV_NEW) == (prev != 0 and self.sess.peer != prev), (prev, self.sess.peer)
            assert bool(ev.value & EV_PAIR) == (self.sess.peer != prev)
            if ev.value & EV_PAIR:
                self.rx = {i: _Rx() for i in BITS}
            if st == RxStatus.OK:  # the prototype's names: a refresh REPEAT, else ANNOUNCE
                return (V3Status.ANNOUNCE if ev.value else V3Status.REPEAT), None
            assert ev.value == 0
            return st, None
        info = _Info()
        st = self.lib.ddmr_e2e_check(ctypes.byref(self.rx[ident]), ctypes.byref(self.sess), ident, _buf(frame), 8,
                                     BITS[ident], 0, 0, ctypes.byref(info))
        if st == RxStatus.WRONG_SESSION:
            st = V3Status.WRONG_SESSION
        return st, (info.n if st in (RxStatus.OK, RxStatus.SKIP) else None)

    def announce(self, counter: int, *, reply: bool) -> bytes:
        buf = _buf(bytes(8))
        self.lib.ddmr_e2e_session_frame(ctypes.byref(self.sess), self.own.announce_id, counter, int(reply), buf)
        return bytes(buf)


def test_verdicts_match_over_scripted_traffic(lib: ctypes.CDLL) -> None:
    rng = random.Random(11)
    d = V3Endpoint(100, bits=BITS, announce_id=D_ANN, peer_announce_id=C_ANN)
    c = V3Endpoint(200, bits=BITS, announce_id=C_ANN, peer_announce_id=D_ANN)
    dc = _CSide(lib, d)
    log: list[tuple[int, bytes]] = []
    verdicts: dict[int, int] = {}

    def to_drive(ident: int, frame: bytes) -> None:
        py = d.receive(ident, frame)
        cc = dc.receive(ident, frame)
        assert (int(py[0]), py[1]) == cc, (ident, frame.hex(), py, cc)
        assert dc.sess.peer == d.peer_s and dc.sess.hello_from == d.hello_from
        verdicts[int(py[0])] = verdicts.get(int(py[0]), 0) + 1

    def handshake() -> None:
        for _ in range(6):
            a = c.announce(0, reply=bool(c.hello_from))
            log.append((C_ANN, a))
            to_drive(C_ANN, a)
            reply = bool(d.hello_from)
            ann_c = dc.announce(0, reply=reply)
            ann = d.announce(0, reply=reply)
            assert ann == ann_c and dc.sess.hello_from == d.hello_from
            c.receive(D_ANN, ann)
            if d.peer_s == c.s and c.peer_s == d.s:
                return
        raise AssertionError("handshake")

    handshake()
    for step in range(40000):
        if step in (15000, 30000):  # the controller reboots (a greater session), fresh state
            c.reset()
            c.renew(c.s + 1 + rng.randrange(3))
            if step == 30000:  # and the drive too: a replayed hello of an old session first
                d.reset()
                d.renew(d.s + 1)
                dc.sess = _Session(d.s, 0, 0)
                dc.rx = {i: _Rx() for i in BITS}
                to_drive(C_ANN, next(f for i, f in log if i == C_ANN))
            handshake()
        if step == 22000:  # the controller renews its session (no reboot): learnt via rule 1
            c.renew(c.s + 1)
            handshake()
        ident = CMD if rng.random() < 0.9 else ST
        f = c.seal(ident, bytes(rng.getrandbits(8) for _ in range(6)))
        assert f is not None
        if rng.random() < 0.05:  # lost
            continue
        to_drive(ident, f)
        log.append((ident, f))
        r = rng.random()
        if r < 0.2 and len(log) > 1:  # a replay of any age, any earlier session
            to_drive(*log[rng.randrange(len(log))])
        elif r < 0.25:  # a corrupted copy
            bad = bytearray(f)
            bad[rng.randrange(8)] ^= 1 << rng.randrange(8)
            to_drive(ident, bytes(bad))
    # every class the C can return was exercised
    assert {V3Status.OK, V3Status.SKIP, V3Status.REPEAT, V3Status.STALE, V3Status.BAD_CRC,
            V3Status.ANNOUNCE} <= set(verdicts), verdicts


def test_seal_matches_the_python_sender(lib: ctypes.CDLL) -> None:
    rng = random.Random(8)
    c = V3Endpoint(0xDEADBEEF, bits=BITS, announce_id=C_ANN, peer_announce_id=D_ANN)
    c.peer_s = 0x01020304
    sess = _Session(c.s, c.peer_s, 0)
    for _ in range(3000):
        ident = CMD if rng.random() < 0.5 else ST
        if rng.random() < 0.01:
            c.tx_n[ident] = rng.getrandbits(32) - 1
        n = c.next_n(ident)
        body = bytes(rng.getrandbits(8) for _ in range(6))
        want = c.seal(ident, body)
        buf = _buf(b"\0\0" + body)
        lib.ddmr_e2e_seal(ctypes.byref(sess), ident, buf, BITS[ident], n & 0xFFFFFFFF)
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
    crc = v3_crc(ST, raw, n, s_sender, s_receiver)
    raw[0], raw[1] = crc & 0xFF, crc >> 8
    return bytes(raw)


def test_versioned_frames(lib: ctypes.CDLL) -> None:
    """A heartbeat whose v3 CRC passes with byte 3 != 3 is WRONG_VERSION and moves nothing; a v2
    heartbeat (Profile 5 CRC, version 2) is WRONG_VERSION with peer_version 2, a v1 one (CRC-8)
    with 1; unversioned, the same frames are BAD_CRC."""
    rx, sess, info = _Rx(), _Session(7, 9, 0), _Info()

    def chk(f: bytes, opts: int = VERSIONED) -> int:
        return int(lib.ddmr_e2e_check(ctypes.byref(rx), ctypes.byref(sess), ST, _buf(f), 8, 8, 0, opts,
                                      ctypes.byref(info)))

    assert chk(_hb(0, 2, 9, 7)) == RxStatus.WRONG_VERSION and info.peer_version == 2 and rx.synced == 0
    assert chk(_hb(0, 3, 9, 7)) == RxStatus.OK and info.n == 0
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
    assert chk(_hb(1, 3, 9, 7)) == RxStatus.OK and info.n == 1 and rx.last_n == 1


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
        crc = v3_crc(CMD, raw, n, 9, 7)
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
        crc = v3_crc(CMD, raw, n, 9, 7)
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

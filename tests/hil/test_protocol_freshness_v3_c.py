"""The C prototype of the v3 E2E core (docs/design/protocol-v3/ddmr_e2e_v3.c) against the Python one
(hil/protocol/freshness_v3.py), bit for bit: CRC, data-frame verdicts and reconstructed n,
announce verdicts and the learnt sessions, over scripted traffic with replays of any age,
corruption, reboots and a replayed hello to a fresh node."""

from __future__ import annotations

import ctypes
import random
import shutil
import subprocess
from pathlib import Path

import pytest

from hil.protocol.freshness_v3 import V3Endpoint, V3Status, v3_crc

SRC = Path(__file__).resolve().parents[2] / "docs" / "design" / "protocol-v3" / "ddmr_e2e_v3.c"
CMD, ST, D_ANN, C_ANN = 0x02C, 0x021, 0x025, 0x026
BITS = {CMD: 12, ST: 8}


class _Rx(ctypes.Structure):
    _fields_ = [("last_n", ctypes.c_uint32), ("synced", ctypes.c_uint8)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> ctypes.CDLL:
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    so = tmp_path_factory.mktemp("v3") / "v3.so"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-shared", "-fPIC",
                    "-o", str(so), str(SRC)], check=True)
    lib = ctypes.CDLL(str(so))
    u8p, u32, u32p = ctypes.POINTER(ctypes.c_uint8), ctypes.c_uint32, ctypes.POINTER(ctypes.c_uint32)
    lib.v3_crc.argtypes = [ctypes.c_uint16, u8p, u32, u32, u32]
    lib.v3_crc.restype = ctypes.c_uint16
    lib.v3_check.argtypes = [ctypes.POINTER(_Rx), ctypes.c_uint16, u8p, ctypes.c_uint8, ctypes.c_uint16, u32, u32,
                             u32p]
    lib.v3_announce.argtypes = [ctypes.c_uint16, u8p, u32, u32p, u32p, ctypes.POINTER(ctypes.c_int)]
    lib.v3_announce_fold.argtypes = [u32, u32p, ctypes.c_int]
    lib.v3_announce_fold.restype = u32
    return lib


def _buf(frame: bytes) -> ctypes.Array[ctypes.c_uint8]:
    return (ctypes.c_uint8 * 8)(*frame)


def test_crc_matches(lib: ctypes.CDLL) -> None:
    rng = random.Random(5)
    for _ in range(3000):
        data = bytes(rng.getrandbits(8) for _ in range(8))
        args = (rng.getrandbits(11), rng.getrandbits(32), rng.getrandbits(32), rng.getrandbits(32))
        assert lib.v3_crc(args[0], _buf(data), *args[1:]) == v3_crc(args[0], data, *args[1:])


class _CSide:
    """The C receive side of one endpoint, fed the same frames as the Python one."""

    def __init__(self, lib: ctypes.CDLL, own: V3Endpoint) -> None:
        self.lib, self.own = lib, own
        self.rx = {i: _Rx() for i in BITS}
        self.peer, self.hello = ctypes.c_uint32(0), ctypes.c_uint32(0)

    def receive(self, ident: int, frame: bytes) -> tuple[int, int | None]:
        if ident == self.own.peer_announce_id:
            changed = ctypes.c_int(0)
            st = self.lib.v3_announce(ident, _buf(frame), self.own.s, ctypes.byref(self.peer),
                                      ctypes.byref(self.hello), ctypes.byref(changed))
            if changed.value:
                self.rx = {i: _Rx() for i in BITS}
            return st, None
        n = ctypes.c_uint32(0)
        st = self.lib.v3_check(ctypes.byref(self.rx[ident]), ident, _buf(frame), BITS[ident], 0, self.peer.value,
                               self.own.s, ctypes.byref(n))
        return st, (n.value if st in (V3Status.OK, V3Status.SKIP) else None)

    def announce(self, counter: int, *, reply: bool) -> bytes:
        fold = self.lib.v3_announce_fold(self.peer.value, ctypes.byref(self.hello), int(reply))
        body = bytes((counter & 0xFF, 3)) + self.own.s.to_bytes(4, "little")
        crc = self.lib.v3_crc(self.own.announce_id, _buf(b"\0\0" + body), 0, self.own.s, fold)
        return bytes((crc & 0xFF, crc >> 8)) + body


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
        assert dc.peer.value == d.peer_s and dc.hello.value == d.hello_from
        verdicts[int(py[0])] = verdicts.get(int(py[0]), 0) + 1

    def handshake() -> None:
        for _ in range(6):
            a = c.announce(0, reply=bool(c.hello_from))
            log.append((C_ANN, a))
            to_drive(C_ANN, a)
            reply = bool(d.hello_from)
            ann_c = dc.announce(0, reply=reply)
            ann = d.announce(0, reply=reply)
            assert ann == ann_c and dc.hello.value == d.hello_from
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
                dc.peer.value = dc.hello.value = 0
                dc.rx = {i: _Rx() for i in BITS}
                to_drive(C_ANN, next(f for i, f in log if i == C_ANN))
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

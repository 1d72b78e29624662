"""CRC-16/CCITT-FALSE, the AUTOSAR E2E Profile 5 seal against the published vectors (the
protocol-2 CRC, kept to tell a v2 peer), and the protocol-3 CRC with the freshness value
appended against the spec's vectors."""

from __future__ import annotations

import random

import pytest

from protocol.crc16 import (
    CRC16_TABLE,
    crc16,
    crc16_bitwise,
    e2e_crc16,
    e2e_crc_v3,
    fv_bytes,
    p05_crc,
    p05_protect,
)


def test_check_value() -> None:
    # the catalogued check value of CRC-16/CCITT-FALSE (alias CRC-16/IBM-3740)
    assert crc16(b"123456789") == crc16_bitwise(b"123456789") == 0x29B1


@pytest.mark.parametrize(
    ("length", "offset", "counter", "expected"),
    [
        # AUTOSAR PRS E2E protocol, Profile 5 examples: data ID 0x1234, all-zero payload
        (8, 0, 0, "1cca000000000000"),
        (8, 0, 1, "cf8d010000000000"),
        # the "long" example: 16 bytes, header at offset 8 (bytes 0-7 before it are covered)
        (16, 8, 0, "00000000000000002891000000000000"),
        (16, 8, 1, "0000000000000000fbd6010000000000"),
    ],
)
def test_profile5_vectors(length: int, offset: int, counter: int, expected: str) -> None:
    data = bytearray(length)
    data[offset + 2] = counter
    p05_protect(data, 0x1234, offset=offset)
    assert data.hex() == expected


def test_frame_crc_is_profile5_at_offset_0() -> None:
    rng = random.Random(3)
    for _ in range(500):
        data = bytearray(rng.randbytes(8))
        did = rng.randrange(0x800)
        assert e2e_crc16(did, data) == p05_crc(did, data)
        assert e2e_crc16(did, data) == crc16_bitwise(bytes(data[2:]) + bytes([did & 0xFF, did >> 8]))


def test_table_matches_bitwise_and_chaining_is_continuation() -> None:
    assert len(CRC16_TABLE) == 256 and CRC16_TABLE[1] == 0x1021
    rng = random.Random(4)
    for _ in range(200):
        a, b = rng.randbytes(rng.randrange(10)), rng.randbytes(rng.randrange(10))
        assert crc16(a + b) == crc16(b, crc16(a)) == crc16_bitwise(a + b)


def test_the_data_id_matters() -> None:
    data = bytes(8)
    assert e2e_crc16(0x02C, data) != e2e_crc16(0x04C, data)  # another node's WheelVoltageCmd
    assert e2e_crc16(0x02C, data) != e2e_crc16(0x029, data)  # another command on this node


@pytest.mark.parametrize(
    ("data_id", "n", "s_sender", "s_receiver", "expected"),
    [
        # docs/PROTOCOL.md (E2E protection): data ID, 8 zero bytes, n, S_sender, S_receiver
        (0x1234, 0, 0, 0, "9a0d"),
        (0x1234, 1, 0, 0, "fb76"),
        (0x02C, 0, 1, 2, "3651"),
        (0x02C, 4096, 1, 2, "8247"),  # n differs from the first only above the 12 wire bits
        (0x02C, 0, 2, 2, "f9e0"),  # the sender's session + 1
        (0x02C, 0, 1, 3, "9614"),  # the receiver's session + 1
    ],
)
def test_protocol3_vectors(data_id: int, n: int, s_sender: int, s_receiver: int, expected: str) -> None:
    c = e2e_crc_v3(data_id, bytes(8), n, s_sender, s_receiver)
    assert bytes((c & 0xFF, c >> 8)).hex() == expected


def test_protocol3_crc_is_profile5_layout_with_the_freshness_value_appended() -> None:
    """Bytes 2..7, then n, S_sender, S_receiver (uint32 LE each), then data ID low, high:
    the same CRC bit by bit; with n and both sessions 0 it is not Profile 5 (12 more bytes)."""
    rng = random.Random(5)
    for _ in range(500):
        data = rng.randbytes(8)
        did = rng.randrange(0x800)
        n, s1, s2 = rng.getrandbits(32), rng.getrandbits(32), rng.getrandbits(32)
        tail = n.to_bytes(4, "little") + s1.to_bytes(4, "little") + s2.to_bytes(4, "little")
        assert fv_bytes(n, s1, s2) == tail
        assert e2e_crc_v3(did, data, n, s1, s2) == crc16_bitwise(data[2:] + tail + bytes([did & 0xFF, did >> 8]))
    assert e2e_crc_v3(0x1234, bytes(8), 0, 0, 0) != e2e_crc16(0x1234, bytes(8))


def test_every_freshness_field_matters() -> None:
    base = e2e_crc_v3(0x02C, bytes(8), 5, 10, 20)
    assert e2e_crc_v3(0x02C, bytes(8), 5 + 4096, 10, 20) != base  # same wire counter bits
    assert e2e_crc_v3(0x02C, bytes(8), 5, 11, 20) != base
    assert e2e_crc_v3(0x02C, bytes(8), 5, 10, 21) != base
    assert e2e_crc_v3(0x02C, bytes(8), 5, 20, 10) != base  # the roles are not interchangeable

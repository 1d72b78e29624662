"""CRC-16/CCITT-FALSE and the AUTOSAR E2E Profile 5 seal against the published vectors."""

from __future__ import annotations

import random

import pytest

from hil.protocol.crc16 import CRC16_TABLE, crc16, crc16_bitwise, e2e_crc16, p05_crc, p05_protect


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

"""CRC-8/SAE-J1850: published vectors, table vs bitwise, the E2E seal definition, detection."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.crc8 import CRC8_TABLE, crc8, crc8_bitwise, e2e_crc


@pytest.mark.parametrize(
    ("data_hex", "crc"),
    [
        ("313233343536373839", 0x4B),  # check("123456789")
        ("00000000", 0x59),  # AUTOSAR SWS_Crc vectors
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("3322 55AABBCCDDEEFF".replace(" ", ""), 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_crc8_published_vectors(data_hex: str, crc: int) -> None:
    data = bytes.fromhex(data_hex)
    assert crc8(data) == crc
    assert crc8_bitwise(data) == crc


def test_table_entries_are_the_polynomial_remainders() -> None:
    assert len(CRC8_TABLE) == 256
    assert CRC8_TABLE[0] == 0x00
    assert CRC8_TABLE[1] == 0x1D  # the polynomial itself
    assert CRC8_TABLE[2] == 0x3A  # x * poly
    assert len(set(CRC8_TABLE)) == 256  # a CRC table is a permutation


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=64))
def test_table_agrees_with_bitwise(data: bytes) -> None:
    assert crc8(data) == crc8_bitwise(data)


@settings(max_examples=500, deadline=None)
@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_e2e_crc_is_crc_over_data_id_then_bytes_1_to_7(data_id: int, frame: bytes) -> None:
    assert e2e_crc(data_id, frame) == crc8(bytes([data_id & 0xFF, data_id >> 8]) + frame[1:])


def test_e2e_crc_ignores_byte0_and_depends_on_data_id() -> None:
    frame = bytes(range(8))
    assert e2e_crc(0x2C, frame) == e2e_crc(0x2C, b"\xff" + frame[1:])
    assert len({e2e_crc(i, frame) for i in range(0x800)}) > 200  # the ID really enters the CRC


def _sealed() -> bytearray:
    f = bytearray(b"\x00\x15\x10\x27\xf0\xd8\x00\x00")
    f[0] = e2e_crc(0x2C, f)
    return f


def _detected(bits: tuple[int, ...]) -> bool:
    f = _sealed()
    for b in bits:
        f[b // 8] ^= 1 << (b % 8)
    return e2e_crc(0x2C, f) != f[0]


def test_every_single_and_double_bit_error_is_detected() -> None:
    for k in (1, 2):
        missed = [c for c in itertools.combinations(range(64), k) if not _detected(c)]
        assert missed == [], f"{len(missed)} undetected {k}-bit errors"


def test_every_burst_up_to_7_wire_bits_is_detected() -> None:
    def wire(w: int) -> int:  # wire order: byte 0 first, MSB first
        return (w // 8) * 8 + 7 - (w % 8)

    for length in range(1, 8):
        for start in range(64 - length + 1):
            for mid in range(1 << max(0, length - 2)):
                inner = [start + i for i in range(1, length - 1) if (mid >> (i - 1)) & 1]
                ends = [start] if length == 1 else [start, start + length - 1]
                assert _detected(tuple(wire(w) for w in ends + inner)), (start, length, mid)

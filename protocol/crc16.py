"""CRC-16/CCITT-FALSE with a 256-entry table, the AUTOSAR E2E Profile 5 seal (protocol 2,
kept to tell a protocol-2 peer) and protocol 3's CRC with the freshness value appended.

CRC parameters (AUTOSAR Crc_CalculateCRC16, the CRC of E2E Profile 5): width 16, poly
0x1021, init 0xFFFF, no reflection in or out, xorout 0x0000; check("123456789") = 0x29B1.

Profile 5 (AUTOSAR PRS E2E protocol, offset 0, 8-byte frames as used here): the CRC is
computed over bytes 2..7 of the frame, then the data ID's low byte, then its high byte
(the data ID is never sent), and stored little-endian in bytes 0 (low) and 1 (high);
byte 2 holds the Profile 5 counter. The PRS examples (data ID 0x1234, all-zero payload:
counter 0 -> 1C CA, counter 1 -> CF 8D; 16-byte frame with the header at offset 8 ->
28 91 / FB D6) are the tests (tests/protocol/test_crc16.py).
C counterpart: `uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data, size_t len)`,
`ddmr_e2e_crc_v2()` (Profile 5) and `ddmr_e2e_crc()` (protocol 3) in ddmr_e2e.c.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC16_POLY = 0x1021
CRC16_INIT = 0xFFFF
CRC16_XOROUT = 0x0000


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
        table.append(crc)
    return tuple(table)


CRC16_TABLE: tuple[int, ...] = _make_table(CRC16_POLY)


def crc16_bitwise(data: Iterable[int], crc: int = CRC16_INIT) -> int:
    """Reference bit-by-bit CRC-16/CCITT-FALSE (slow; tests only)."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC16_POLY) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc ^ CRC16_XOROUT


def crc16(data: Iterable[int], crc: int = CRC16_INIT) -> int:
    """CRC-16/CCITT-FALSE of `data`, table driven. `crc` is the start value: pass a previous
    result to chain blocks (xorout is 0, so chaining is plain continuation)."""
    table = CRC16_TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ byte]
    return crc ^ CRC16_XOROUT


def p05_crc(data_id: int, data: bytes | bytearray | memoryview, *, offset: int = 0) -> int:
    """The Profile 5 CRC of one frame: bytes before `offset`, the bytes after the 2-byte CRC
    field, then data_id low byte, data_id high byte."""
    crc = crc16(data[:offset]) if offset else CRC16_INIT
    crc = crc16(data[offset + 2 :], crc)
    return crc16((data_id & 0xFF, (data_id >> 8) & 0xFF), crc)


def e2e_crc16(data_id: int, data: bytes | bytearray | memoryview) -> int:
    """The E2E CRC of an 8-byte ddmr frame (Profile 5, offset 0): over bytes 2..7, then the
    data ID low and high byte (protocol 2). C counterpart: `ddmr_e2e_crc_v2()`."""
    table = CRC16_TABLE
    crc = CRC16_INIT
    for i in range(2, 8):
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ data[i]]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (data_id & 0xFF)]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ ((data_id >> 8) & 0xFF)]
    return crc


def p05_protect(data: bytearray, data_id: int, *, offset: int = 0) -> None:
    """Write the Profile 5 CRC into data[offset], data[offset + 1] (little-endian)."""
    c = p05_crc(data_id, data, offset=offset)
    data[offset] = c & 0xFF
    data[offset + 1] = c >> 8


def fv_bytes(n: int, s_sender: int, s_receiver: int) -> bytes:
    """The freshness value appended to the CRC data (protocol 3): n, the sender's session,
    the receiver's session as the sender knows it, each uint32 little-endian (12 bytes)."""
    return (
        (n & 0xFFFF_FFFF) | (s_sender & 0xFFFF_FFFF) << 32 | (s_receiver & 0xFFFF_FFFF) << 64
    ).to_bytes(12, "little")


def e2e_crc_v3(data_id: int, data: bytes | bytearray | memoryview, n: int, s_sender: int, s_receiver: int) -> int:
    """The protocol-3 CRC of an 8-byte ddmr frame: CRC-16/CCITT-FALSE over bytes 2..7, the
    freshness value (`fv_bytes`), then data ID low and high. C: `ddmr_e2e_crc()`."""
    table = CRC16_TABLE
    crc = CRC16_INIT
    for i in range(2, 8):
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ data[i]]
    for b in fv_bytes(n, s_sender, s_receiver):
        crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ b]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ (data_id & 0xFF)]
    crc = ((crc << 8) & 0xFF00) ^ table[(crc >> 8) ^ ((data_id >> 8) & 0xFF)]
    return crc

"""CRC-8/SAE-J1850 with a 256-entry table, and the E2E seal over a data ID + payload.

Parameters (the AUTOSAR Crc_CalculateCRC8 routine): width 8, poly 0x1D,
init 0xFF, no reflection in or out, xorout 0xFF; check("123456789") = 0x4B.
Protocol 1's E2E CRC, kept only to tell a protocol-1 peer (WRONG_VERSION). C counterpart:
`uint8_t ddmr_e2e_crc8_v1(uint16_t data_id, const uint8_t *data_p)` in the exported
ddmr_e2e.c, its table printed from CRC8_TABLE.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _make_table(CRC8_POLY)


def crc8_bitwise(data: Iterable[int]) -> int:
    """Reference bit-by-bit CRC-8/SAE-J1850 (slow; only tests and docs use it)."""
    crc = CRC8_INIT
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ CRC8_XOROUT


def crc8(data: Iterable[int], crc: int = CRC8_INIT) -> int:
    """CRC-8/SAE-J1850 of `data` (bytes or ints 0..255), table driven.

    `crc` is the running register before the final xorout, so a caller can chain
    blocks without concatenating them (see `e2e_crc`).
    """
    table = CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOROUT


def e2e_crc(data_id: int, data: bytes | bytearray | memoryview) -> int:
    """The E2E CRC of a frame: CRC-8 over data_id low byte, data_id high byte, data[1:8].

    Profile-1 style with data-ID mode "both bytes": byte 0 of the frame holds the CRC
    and is not itself covered. `data_id` is the 11-bit arbitration ID, so a frame that
    reaches the wrong node or carries the wrong command ID fails the check.
    C counterpart: `uint8_t ddmr_e2e_crc8_v1(uint16_t data_id, const uint8_t *data_p)`.
    """
    table = CRC8_TABLE
    crc = table[CRC8_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for byte in data[1:8]:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOROUT

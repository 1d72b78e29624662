"""Hand-written C for the board: CRC-8/SAE-J1850 + E2E protect/check (ddmr_e2e.h / .c).

The CRC table is printed from hil.protocol.crc8.CRC8_TABLE and the constants from
hil.protocol.codec / e2e, so the C and the Python cannot drift apart; tests compile it
with gcc -Wall -Wextra -Werror and compare it with the Python on random frames.
"""

from __future__ import annotations

from hil.protocol.codec import DEFAULT_NODE_ID, FRAME_DLC, CmdId
from hil.protocol.crc8 import CRC8_INIT, CRC8_POLY, CRC8_TABLE, CRC8_XOROUT
from hil.protocol.e2e import DEFAULT_MAX_COUNTER_DELTA, RxStatus

E2E_HEADER_NAME = "ddmr_e2e.h"
E2E_SOURCE_NAME = "ddmr_e2e.c"


def _table_text() -> str:
    rows = []
    for i in range(0, 256, 12):
        rows.append("    " + ", ".join(f"0x{v:02x}u" for v in CRC8_TABLE[i : i + 12]) + ",")
    return "\n".join(rows)


def e2e_header() -> str:
    cmds = "\n".join(f"#define DDMR_CMD_{c.name} 0x{int(c):02x}u" for c in CmdId)
    statuses = "\n".join(f"    DDMR_RX_{s.name} = {int(s)}," for s in RxStatus)
    return f"""\
/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol (hand-written, exported by
 * `ddmr protocol export`). CRC-8/SAE-J1850 (poly 0x{CRC8_POLY:02X}, init 0x{CRC8_INIT:02X},
 * xorout 0x{CRC8_XOROUT:02X}, no reflection) over the data ID (= the 11-bit frame ID, low
 * byte then high byte) and bytes 1..7; byte 0 carries the CRC, byte 1 bits 0-3 the
 * rolling counter. Pack/unpack of the signals is in the cantools-generated ddmr.h.
 */

#ifndef DDMR_E2E_H
#define DDMR_E2E_H

#include <stddef.h>
#include <stdint.h>

#define DDMR_FRAME_DLC {FRAME_DLC}u
#define DDMR_DEFAULT_NODE_ID {DEFAULT_NODE_ID}u
#define DDMR_DEFAULT_MAX_COUNTER_DELTA {DEFAULT_MAX_COUNTER_DELTA}u
#define DDMR_FRAME_ID(node_id, cmd_id) \\
    ((uint16_t)((((uint16_t)(node_id) & 0x3fu) << 5) | ((uint16_t)(cmd_id) & 0x1fu)))

{cmds}

/** Receive classification; the same numbers as hil.protocol.e2e.RxStatus. */
typedef enum {{
{statuses}
}} ddmr_rx_status_t;

/** Per-message receive state: call ddmr_e2e_rx_reset() before first use. */
typedef struct {{
    uint8_t last_counter;      /* counter of the last accepted frame */
    uint8_t synced;            /* 0 until the first accepted frame */
    uint8_t jump_counter;      /* counter of the last JUMP frame */
    uint8_t jump_valid;        /* 1 when jump_counter is set */
}} ddmr_e2e_rx_state_t;

/** CRC-8/SAE-J1850 of size bytes; check("123456789") = 0x4B. */
uint8_t ddmr_crc8(const uint8_t *data_p, size_t size);

/** The E2E CRC of an 8-byte frame: over data_id low, data_id high, data_p[1..7]. */
uint8_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p);

/** Seal a packed frame: writes ddmr_e2e_crc() into data_p[0]. */
void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p);

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p);

/**
 * Check one received frame of a known frame ID (routing by ID is the caller's switch):
 * DLC, then CRC, then the counter delta to the last accepted frame (0: REPEAT rejected;
 * 1: OK; 2..max_counter_delta: SKIP accepted, *lost_p = delta - 1; larger: JUMP rejected,
 * unless the frame follows the previous JUMP frame (delta 1 from it): then OK, resynced).
 * The first frame after a reset is OK. lost_p may be NULL. Never reads past dlc bytes.
 */
ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t max_counter_delta,
                                uint8_t *lost_p);

/** Nonzero when the frame may be applied (OK or SKIP). */
static inline int ddmr_rx_accepted(ddmr_rx_status_t status)
{{
    return (status == DDMR_RX_OK) || (status == DDMR_RX_SKIP);
}}

#endif /* DDMR_E2E_H */
"""


def e2e_source() -> str:
    return f"""\
/**
 * ddmr_e2e.c - see ddmr_e2e.h. Allocation free, no floating point, MISRA-friendly style.
 */

#include "ddmr_e2e.h"

static const uint8_t ddmr_crc8_table[256] = {{
{_table_text()}
}};

uint8_t ddmr_crc8(const uint8_t *data_p, size_t size)
{{
    uint8_t crc = 0x{CRC8_INIT:02x}u;
    size_t i;

    for (i = 0u; i < size; i++) {{
        crc = ddmr_crc8_table[(uint8_t)(crc ^ data_p[i])];
    }}

    return (uint8_t)(crc ^ 0x{CRC8_XOROUT:02x}u);
}}

uint8_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p)
{{
    uint8_t crc = 0x{CRC8_INIT:02x}u;
    size_t i;

    crc = ddmr_crc8_table[(uint8_t)(crc ^ (uint8_t)(data_id & 0xffu))];
    crc = ddmr_crc8_table[(uint8_t)(crc ^ (uint8_t)(data_id >> 8))];

    for (i = 1u; i < DDMR_FRAME_DLC; i++) {{
        crc = ddmr_crc8_table[(uint8_t)(crc ^ data_p[i])];
    }}

    return (uint8_t)(crc ^ 0x{CRC8_XOROUT:02x}u);
}}

void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p)
{{
    data_p[0] = ddmr_e2e_crc(data_id, data_p);
}}

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p)
{{
    state_p->last_counter = 0u;
    state_p->synced = 0u;
    state_p->jump_counter = 0u;
    state_p->jump_valid = 0u;
}}

ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t max_counter_delta,
                                uint8_t *lost_p)
{{
    uint8_t counter;
    uint8_t delta;
    ddmr_rx_status_t status;

    if (lost_p != NULL) {{
        *lost_p = 0u;
    }}

    if (dlc != DDMR_FRAME_DLC) {{
        return DDMR_RX_WRONG_DLC;
    }}

    if (ddmr_e2e_crc(data_id, data_p) != data_p[0]) {{
        return DDMR_RX_BAD_CRC;
    }}

    counter = (uint8_t)(data_p[1] & 0x0fu);

    if (state_p->synced == 0u) {{
        status = DDMR_RX_OK;
    }} else {{
        delta = (uint8_t)((uint8_t)(counter - state_p->last_counter) & 0x0fu);

        if (delta == 1u) {{
            status = DDMR_RX_OK;
        }} else if (delta == 0u) {{
            return DDMR_RX_REPEAT;
        }} else if (delta <= max_counter_delta) {{
            status = DDMR_RX_SKIP;
            if (lost_p != NULL) {{
                *lost_p = (uint8_t)(delta - 1u);
            }}
        }} else if ((state_p->jump_valid != 0u) &&
                   (((uint8_t)(counter - state_p->jump_counter) & 0x0fu) == 1u)) {{
            status = DDMR_RX_OK;
        }} else {{
            state_p->jump_counter = counter;
            state_p->jump_valid = 1u;
            return DDMR_RX_JUMP;
        }}
    }}

    state_p->last_counter = counter;
    state_p->synced = 1u;
    state_p->jump_valid = 0u;

    return status;
}}
"""

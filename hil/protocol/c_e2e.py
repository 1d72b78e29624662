"""Hand-written C for the board: CRC-16 (Profile 5) + E2E protect/check (ddmr_e2e.h / .c).

The CRC table is printed from hil.protocol.crc16.CRC16_TABLE and the constants from
hil.protocol.codec / e2e, so the C and the Python cannot drift apart; tests compile it
with gcc -Wall -Wextra -Werror and compare it with the Python on random frames.
"""

from __future__ import annotations

from hil.protocol.codec import (
    COUNTER_BITS,
    DEFAULT_NODE_ID,
    FRAME_DLC,
    PROTOCOL_VERSION,
    SAMPLE_COUNT_BITS,
    CmdId,
)
from hil.protocol.crc16 import CRC16_INIT, CRC16_POLY, CRC16_TABLE
from hil.protocol.e2e import FRESHNESS_SLACK_PERIODS, RxStatus

E2E_HEADER_NAME = "ddmr_e2e.h"
E2E_SOURCE_NAME = "ddmr_e2e.c"


def _table_text() -> str:
    rows = []
    for i in range(0, 256, 8):
        rows.append("    " + ", ".join(f"0x{v:04x}u" for v in CRC16_TABLE[i : i + 8]) + ",")
    return "\n".join(rows)


def e2e_header() -> str:
    cmds = "\n".join(f"#define DDMR_CMD_{c.name} 0x{int(c):02x}u" for c in CmdId)
    bits = "\n".join(f"#define DDMR_COUNTER_BITS_{c.name} {COUNTER_BITS[c]}u" for c in CmdId)
    statuses = "\n".join(f"    DDMR_RX_{s.name} = {int(s)}," for s in RxStatus)
    return f"""\
/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol, version {PROTOCOL_VERSION} (hand-written,
 * exported by `ddmr protocol export`). AUTOSAR E2E Profile 5 at offset 0: bytes 0-1 carry
 * CRC-16/CCITT-FALSE (poly 0x{CRC16_POLY:04X}, init 0x{CRC16_INIT:04X}, xorout 0, no reflection)
 * over bytes 2..7, then the data ID (= the 11-bit frame ID) low byte, high byte; stored low
 * byte first. The counter starts at byte 2 bit 0 (12 or 8 bits, per message).
 * Pack/unpack of the signals is in the cantools-generated ddmr.h.
 */

#ifndef DDMR_E2E_H
#define DDMR_E2E_H

#include <stddef.h>
#include <stdint.h>

#define DDMR_PROTOCOL_VERSION {PROTOCOL_VERSION}u
#define DDMR_FRAME_DLC {FRAME_DLC}u
#define DDMR_DEFAULT_NODE_ID {DEFAULT_NODE_ID}u
#define DDMR_SAMPLE_COUNT_BITS {SAMPLE_COUNT_BITS}u
#define DDMR_FRAME_ID(node_id, cmd_id) \\
    ((uint16_t)((((uint16_t)(node_id) & 0x3fu) << 5) | ((uint16_t)(cmd_id) & 0x1fu)))

{cmds}

/* counter width of each message */
{bits}

/** Receive classification; the same numbers as hil.protocol.e2e.RxStatus. */
typedef enum {{
{statuses}
}} ddmr_rx_status_t;

/** Slack of the freshness time bound [periods]: 1 for the receiver's whole-tick count, 1 for
 *  the last accepted frame sent late (the sender's tick lateness), 1 for it received late. */
#define DDMR_FRESHNESS_SLACK_PERIODS {FRESHNESS_SLACK_PERIODS}u

/** Per-message receive state: call ddmr_e2e_rx_reset() before first use. */
typedef struct {{
    uint32_t last_tick;        /* receiver tick of the last accepted frame (ddmr_e2e_check_fresh) */
    uint16_t last_counter;     /* counter of the last accepted frame */
    uint8_t synced;            /* 0 until the first accepted frame (reset, resync, new boot) */
    uint8_t timed;             /* 1: last_tick is valid */
}} ddmr_e2e_rx_state_t;

/** CRC-16/CCITT-FALSE of size bytes, starting from crc (0xFFFF for a fresh CRC; a
 *  previous result to chain). check("123456789") from 0xFFFF = 0x29B1. */
uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size);

/** The E2E CRC of an 8-byte frame: over data_p[2..7], data_id low, data_id high. */
uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p);

/** Seal a packed frame: writes ddmr_e2e_crc() into data_p[0] (low), data_p[1] (high). */
void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p);

/** The frame's counter: (data_p[2] | data_p[3] << 8) masked to counter_bits. */
uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits);

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p);

/**
 * Check one received frame of a known frame ID (routing by ID is the caller's switch):
 * DLC, then CRC, then the counter delta d = (counter - last accepted) mod 2^counter_bits:
 * d = 0 REPEAT; d = 1 OK; 2 <= d <= window SKIP (accepted, *lost_p = d - 1); else STALE
 * (not newer than the last accepted frame, or beyond the window). window 0 means the
 * default 2^(counter_bits - 1) - 1; a larger one is clipped to it. The first frame after
 * a reset is OK. Nothing resyncs by itself: call ddmr_e2e_rx_reset() where the node
 * knows why (boot, a new peer boot ID, ENABLE after a broken command stream).
 * lost_p may be NULL. Never reads past dlc bytes.
 */
ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint16_t *lost_p);

/**
 * The freshness time bound of a periodic stream (WheelVoltageCmd, EncoderFeedback): the
 * largest counter delta a frame may have elapsed_ticks nominal periods (receiver's clock,
 * a modulo-2^32 difference) after the last accepted one: elapsed_ticks +
 * DDMR_FRESHNESS_SLACK_PERIODS, at most 2^(counter_bits - 1) - 1. Python:
 * hil.protocol.e2e.freshness_window.
 */
uint16_t ddmr_e2e_fresh_window(uint32_t elapsed_ticks, uint8_t counter_bits);

/**
 * ddmr_e2e_check() with the freshness time bound: the window is
 * ddmr_e2e_fresh_window(now_tick - tick of the last accepted frame) once a frame was
 * accepted through this function; an accepted frame records now_tick. A frame old enough
 * for its counter to wrap round into the window is STALE unless it lands within the
 * periods elapsed plus the slack.
 */
ddmr_rx_status_t ddmr_e2e_check_fresh(ddmr_e2e_rx_state_t *state_p,
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint16_t *lost_p);

/**
 * DriveStatus / ControllerHeartbeat, after ddmr_e2e_crc() matched: byte 3 must be
 * DDMR_PROTOCOL_VERSION (else WRONG_VERSION, *version_p = the peer's); byte 4 is the
 * sender's boot ID: when it differs from *boot_p (0: none known yet) *boot_p is updated
 * and the return is 1 if a boot was known before (the peer rebooted: reset the receive
 * state of every message from it), else 0. Returns -1 on WRONG_VERSION.
 */
int ddmr_e2e_announce(const uint8_t *data_p, uint8_t *boot_p, uint8_t *version_p);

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

static const uint16_t ddmr_crc16_table[256] = {{
{_table_text()}
}};

uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size)
{{
    size_t i;

    for (i = 0u; i < size; i++) {{
        crc = (uint16_t)((uint16_t)(crc << 8) ^ ddmr_crc16_table[(uint8_t)((crc >> 8) ^ data_p[i])]);
    }}

    return crc;
}}

uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p)
{{
    uint8_t id_bytes[2];
    uint16_t crc;

    id_bytes[0] = (uint8_t)(data_id & 0xffu);
    id_bytes[1] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0x{CRC16_INIT:04x}u, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, id_bytes, 2u);
}}

void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p)
{{
    uint16_t crc = ddmr_e2e_crc(data_id, data_p);

    data_p[0] = (uint8_t)(crc & 0xffu);
    data_p[1] = (uint8_t)(crc >> 8);
}}

uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits)
{{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);

    return (uint16_t)(((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8)) & mask);
}}

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p)
{{
    state_p->last_tick = 0u;
    state_p->last_counter = 0u;
    state_p->synced = 0u;
    state_p->timed = 0u;
}}

ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint16_t *lost_p)
{{
    uint16_t mask;
    uint16_t half;
    uint16_t counter;
    uint16_t delta;
    ddmr_rx_status_t status;

    if (lost_p != NULL) {{
        *lost_p = 0u;
    }}

    if (dlc != DDMR_FRAME_DLC) {{
        return DDMR_RX_WRONG_DLC;
    }}

    if (ddmr_e2e_crc(data_id, data_p) != (uint16_t)((uint16_t)data_p[0] | (uint16_t)((uint16_t)data_p[1] << 8))) {{
        return DDMR_RX_BAD_CRC;
    }}

    mask = (uint16_t)((1u << counter_bits) - 1u);
    half = (uint16_t)((1u << (counter_bits - 1u)) - 1u);
    if ((window == 0u) || (window > half)) {{
        window = half;
    }}
    counter = ddmr_e2e_counter(data_p, counter_bits);

    if (state_p->synced == 0u) {{
        status = DDMR_RX_OK;
    }} else {{
        delta = (uint16_t)((uint16_t)(counter - state_p->last_counter) & mask);

        if (delta == 1u) {{
            status = DDMR_RX_OK;
        }} else if (delta == 0u) {{
            return DDMR_RX_REPEAT;
        }} else if (delta <= window) {{
            status = DDMR_RX_SKIP;
            if (lost_p != NULL) {{
                *lost_p = (uint16_t)(delta - 1u);
            }}
        }} else {{
            return DDMR_RX_STALE;
        }}
    }}

    state_p->last_counter = counter;
    state_p->synced = 1u;

    return status;
}}

uint16_t ddmr_e2e_fresh_window(uint32_t elapsed_ticks, uint8_t counter_bits)
{{
    uint32_t half = (1u << (counter_bits - 1u)) - 1u;
    uint32_t w = half;

    if (elapsed_ticks < half) {{
        w = elapsed_ticks + DDMR_FRESHNESS_SLACK_PERIODS;
        if (w > half) {{
            w = half;
        }}
    }}

    return (uint16_t)w;
}}

ddmr_rx_status_t ddmr_e2e_check_fresh(ddmr_e2e_rx_state_t *state_p,
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint16_t *lost_p)
{{
    uint16_t window = 0u;
    ddmr_rx_status_t status;

    if ((state_p->synced != 0u) && (state_p->timed != 0u)) {{
        window = ddmr_e2e_fresh_window((uint32_t)(now_tick - state_p->last_tick), counter_bits);
    }}
    status = ddmr_e2e_check(state_p, data_id, data_p, dlc, counter_bits, window, lost_p);
    if (ddmr_rx_accepted(status) != 0) {{
        state_p->last_tick = now_tick;
        state_p->timed = 1u;
    }}

    return status;
}}

int ddmr_e2e_announce(const uint8_t *data_p, uint8_t *boot_p, uint8_t *version_p)
{{
    int rebooted = 0;

    if (data_p[3] != DDMR_PROTOCOL_VERSION) {{
        if (version_p != NULL) {{
            *version_p = data_p[3];
        }}
        return -1;
    }}

    if (data_p[4] != *boot_p) {{
        rebooted = (*boot_p != 0u) ? 1 : 0;
        *boot_p = data_p[4];
    }}

    return rebooted;
}}
"""

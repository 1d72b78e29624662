"""Hand-written C for the board: the protocol-3 E2E core (ddmr_e2e.h / .c).

CRC-16/CCITT-FALSE over bytes 2..7, then the freshness value (n, the sender's session S,
the receiver's session as the sender knows it; each uint32 little endian) and the data ID;
the receive state per stream (full 32-bit n of the last accepted frame, "none yet" flag,
the time bound's tick), the candidate reconstruction of n from the wire counter, the
session-frame rules (learn, hello, refresh, stale) and the send fold; the protocol-2 CRC
(Profile 5) and the protocol-1 CRC-8 only to tell a peer on an older version
(WRONG_VERSION). C99, no allocation, no floating point, no 64-bit arithmetic.

The tables are printed from protocol.crc16.CRC16_TABLE / crc8.CRC8_TABLE and the
constants from protocol.codec / e2e, so the C and the Python cannot drift apart;
tests compile it with gcc -Wall -Wextra -Werror and compare it with the Python
(tests/protocol/test_export.py, tests/protocol/test_c_e2e.py).
"""

from __future__ import annotations

from protocol.codec import (
    COUNTER_BITS,
    DEFAULT_NODE_ID,
    FRAME_DLC,
    PROTOCOL_VERSION,
    SAMPLE_COUNT_BITS,
    CmdId,
)
from protocol.crc8 import CRC8_INIT, CRC8_POLY, CRC8_TABLE, CRC8_XOROUT
from protocol.crc16 import CRC16_INIT, CRC16_POLY, CRC16_TABLE
from protocol.e2e import FRESHNESS_SLACK_PERIODS, RxStatus

E2E_HEADER_NAME = "ddmr_e2e.h"
E2E_SOURCE_NAME = "ddmr_e2e.c"


def _table_text(table: tuple[int, ...], per_row: int, fmt: str) -> str:
    rows = []
    for i in range(0, len(table), per_row):
        rows.append("    " + ", ".join(format(v, fmt) + "u" for v in table[i : i + per_row]) + ",")
    return "\n".join(rows)


def e2e_header() -> str:
    cmds = "\n".join(f"#define DDMR_CMD_{c.name} 0x{int(c):02x}u" for c in CmdId)
    bits = "\n".join(f"#define DDMR_COUNTER_BITS_{c.name} {COUNTER_BITS[c]}u" for c in CmdId)
    statuses = "\n".join(f"    DDMR_RX_{s.name} = {int(s)}," for s in RxStatus)
    return f"""\
/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol, version {PROTOCOL_VERSION} (hand-written,
 * exported by `ddmr protocol export`).
 *
 * CRC: bytes 0-1 carry CRC-16/CCITT-FALSE (poly 0x{CRC16_POLY:04X}, init 0x{CRC16_INIT:04X}, xorout 0,
 * no reflection) over bytes 2..7 of the frame, then n, then the sender's session S_sender,
 * then the receiver's session as the sender knows it S_receiver (each uint32, little
 * endian), then the data ID (= the 11-bit frame ID) low byte, high byte; stored low byte
 * first (the Profile 5 layout with the freshness value appended: no longer Profile 5).
 * Data frames: n = the sender's count of that message since its pair (own S, peer S) last
 * changed, its low 12 or 8 bits in the counter field (byte 2 bit 0). Session frames
 * (DriveSession, ControllerSession: counter, version, own S in bytes 4..7): n = 0 and
 * S_receiver = the fold (ddmr_e2e_session_fold()).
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

/** Receive classification; the same numbers as protocol.e2e.RxStatus. */
typedef enum {{
{statuses}
}} ddmr_rx_status_t;

/** Slack of the freshness time bound [periods]: 1 for the receiver's whole-tick count, 1 for
 *  the last accepted frame sent late (the sender's tick lateness), 1 for it received late. */
#define DDMR_FRESHNESS_SLACK_PERIODS {FRESHNESS_SLACK_PERIODS}u

/** Per-stream receive state (one per received data message): ddmr_e2e_rx_reset() before
 *  first use and at every pair change. */
typedef struct {{
    uint32_t last_n;           /* n of the last accepted frame (valid when synced) */
    uint32_t last_tick;        /* receiver tick of the last accepted frame (ddmr_e2e_check_fresh) */
    uint8_t synced;            /* 0: nothing accepted in this pair yet (the spec's last_n = -1) */
    uint8_t timed;             /* 1: last_tick is valid */
}} ddmr_e2e_rx_state_t;

/** A node's sessions: ddmr_e2e_session_init() at boot. */
typedef struct {{
    uint32_t own;              /* own S, 1..2^32-1, strictly greater at every boot and renewal */
    uint32_t peer;             /* the peer's S, learnt from a session frame folded with own (0: none) */
    uint32_t hello_from;       /* S of a hello to answer with the reply (0: none) */
    uint32_t peer_floor;       /* the greatest peer S any accepted session frame named since boot */
}} ddmr_e2e_session_t;

/** What ddmr_e2e_check() reports besides its status (any pointer to it may be NULL). */
typedef struct {{
    uint32_t n;                /* OK / SKIP: the reconstructed full n of the frame */
    uint16_t lost;             /* SKIP: frames lost before it (delta - 1) */
    uint8_t peer_version;      /* WRONG_VERSION: the version the peer speaks */
}} ddmr_e2e_rx_info_t;

/** ddmr_e2e_check() options */
#define DDMR_E2E_VERSIONED 0x01u /* DriveStatus / ControllerHeartbeat: byte 3 is protocol_version */

/** ddmr_e2e_session_rx() events (bits) */
#define DDMR_SESSION_NEW 0x01u   /* a known peer session was replaced or dropped (the peer rebooted or renewed) */
#define DDMR_SESSION_REPLY 0x02u /* send one session frame at once: ddmr_e2e_session_frame(..., reply = 1) */
#define DDMR_SESSION_PAIR 0x04u  /* the pair changed: every tx n := 0, every rx state ddmr_e2e_rx_reset() */

/** CRC-16/CCITT-FALSE of size bytes, starting from crc (0xFFFF for a fresh CRC; a
 *  previous result to chain). check("123456789") from 0xFFFF = 0x29B1. */
uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size);

/** The E2E CRC of an 8-byte frame: over data_p[2..7], n, s_sender, s_receiver (uint32 LE
 *  each), data_id low, data_id high. */
uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p, uint32_t n, uint32_t s_sender,
                      uint32_t s_receiver);

/** Seal a packed frame: writes ddmr_e2e_crc() into data_p[0] (low), data_p[1] (high). */
void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p, uint32_t n, uint32_t s_sender, uint32_t s_receiver);

/** Seal a data frame of this node: n's low counter_bits into the counter field (byte 2
 *  bit 0 on; the other bits of bytes 2-3 kept), then the CRC with (n, own S, peer S).
 *  The caller sends nothing while session_p->peer == 0 (the peer could check nothing). */
void ddmr_e2e_seal(const ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t *data_p,
                   uint8_t counter_bits, uint32_t n);

/** The protocol-2 CRC (AUTOSAR E2E Profile 5: bytes 2..7, data ID low, high): only to tell a
 *  peer on protocol 2. */
uint16_t ddmr_e2e_crc_v2(uint16_t data_id, const uint8_t *data_p);

/** The protocol-1 CRC-8/SAE-J1850 (poly 0x{CRC8_POLY:02X}, init 0x{CRC8_INIT:02X}, xorout 0x{CRC8_XOROUT:02X}) over data ID
 *  low, high, data_p[1..7]: only to tell a peer on protocol 1. */
uint8_t ddmr_e2e_crc8_v1(uint16_t data_id, const uint8_t *data_p);

/** A frame that failed the protocol-3 CRC: the older version it speaks, or 0. It passes the
 *  protocol-2 CRC with byte 3 != DDMR_PROTOCOL_VERSION -> byte 3; else, with heartbeat != 0
 *  (DriveStatus, ControllerHeartbeat), the protocol-1 CRC-8 in byte 0 -> 1. (1 in 256 corrupted frames pass a CRC-8 by chance: a node
 *  refuses a peer only when no valid frame arrives, never on one such frame.) */
uint8_t ddmr_e2e_old_version(uint16_t data_id, const uint8_t *data_p, int heartbeat);

/** The frame's counter: (data_p[2] | data_p[3] << 8) masked to counter_bits. */
uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits);

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p);

/**
 * Resync a received stream to the n its sender names for its next frame (the drive: an
 * accepted DriveControl ENABLE carries cmd_next): when n_next - 1 is beyond the last
 * accepted n (or nothing was accepted yet), last_n := n_next - 1 and the time bound's tick
 * is forgotten; returns 1. Never backwards: returns 0, nothing changed, otherwise (and for
 * n_next 0).
 */
int ddmr_e2e_rx_resync_to(ddmr_e2e_rx_state_t *state_p, uint32_t n_next);

/**
 * Check one received data frame of a known frame ID (routing by ID is the caller's switch):
 * DLC; no peer session known (session_p->peer == 0) -> WRONG_SESSION (with
 * DDMR_E2E_VERSIONED: WRONG_VERSION if ddmr_e2e_old_version() names one); the candidate n' from
 * the counter c, L = the last accepted n (-1 none), delta = (c - L) mod 2^counter_bits:
 * n' = L (delta 0), L + delta (1 <= delta <= window), else the newest older n with those
 * bits, L - ((L - c) mod 2^counter_bits); n' < 0 or the CRC with (n', peer S, own S) fails
 * -> BAD_CRC (with DDMR_E2E_VERSIONED in opts: WRONG_VERSION if ddmr_e2e_old_version()
 * names one); with DDMR_E2E_VERSIONED byte 3 != DDMR_PROTOCOL_VERSION -> WRONG_VERSION;
 * then delta 0 REPEAT, delta > window STALE, else accepted: OK (delta 1) or SKIP (lost =
 * delta - 1), last_n := n' (info_p->n). window 0 means the default 2^(counter_bits - 1) - 1;
 * a larger one is clipped to it. Only an accepted frame moves the state. Nothing resyncs by
 * itself: ddmr_e2e_rx_reset() at every pair change, ddmr_e2e_rx_resync_to() where the node
 * knows why. A frame recorded earlier in the pair, before a pair change or before a reboot
 * of either node carries another (n, S_sender, S_receiver) and fails the CRC. info_p may be
 * NULL. Never reads past dlc bytes. uint32 arithmetic only.
 */
ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                const ddmr_e2e_session_t *session_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint8_t opts,
                                ddmr_e2e_rx_info_t *info_p);

/**
 * The freshness time bound of a periodic stream (WheelVoltageCmd, EncoderFeedback): the
 * largest counter delta a frame may have elapsed_ticks nominal periods (receiver's clock,
 * a modulo-2^32 difference) after the last accepted one: elapsed_ticks +
 * DDMR_FRESHNESS_SLACK_PERIODS, at most 2^(counter_bits - 1) - 1. Python:
 * protocol.e2e.freshness_window.
 */
uint16_t ddmr_e2e_fresh_window(uint32_t elapsed_ticks, uint8_t counter_bits);

/**
 * ddmr_e2e_check() with the freshness time bound: the window is
 * ddmr_e2e_fresh_window(now_tick - tick of the last accepted frame) once a frame was
 * accepted through this function (and not forgotten by ddmr_e2e_rx_resync_to()); an
 * accepted frame records now_tick.
 */
ddmr_rx_status_t ddmr_e2e_check_fresh(ddmr_e2e_rx_state_t *state_p,
                                      const ddmr_e2e_session_t *session_p,
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint8_t opts,
                                      ddmr_e2e_rx_info_t *info_p);

/** Boot: own := the session of this boot (1..2^32-1), no peer, no hello. */
void ddmr_e2e_session_init(ddmr_e2e_session_t *session_p, uint32_t own);

/**
 * Renew the own session without a reboot (the controller after a feedback outage longer
 * than the counter can size): own := own + 1, the peer kept. Returns 0, or -1 (nothing
 * changed) when own is 2^32 - 1 (no greater session). The caller then applies the pair
 * change (every tx n := 0, every rx state reset) and sends a session frame at once.
 */
int ddmr_e2e_session_renew(ddmr_e2e_session_t *session_p);

/**
 * A received session frame of the peer (s = bytes 4..7):
 * 1. the CRC with (0, s, own) passes (folded with our session): byte 3 != version ->
 *    WRONG_VERSION; s below peer_floor -> STALE; s == peer != 0 -> OK (a refresh, nothing
 *    changes); s <= peer or s 0 -> STALE; s > peer -> learn: NEW if a peer was known,
 *    peer := s, hello_from := 0, PAIR, REPLY; OK.
 * 2. else the CRC with (0, s, 0) passes (a hello: the peer knows no session of ours):
 *    byte 3 != version -> WRONG_VERSION; s below peer_floor -> STALE; s > peer -> if a peer
 *    was known: NEW, peer := 0, PAIR; hello_from := s, REPLY; OK; s == peer != 0 -> OK,
 *    nothing changes (sent before the peer learnt ours, crossing its answer); else STALE.
 * 3. else WRONG_VERSION if ddmr_e2e_old_version(..., 0) names one, else BAD_CRC.
 * An accepted one sets peer_floor := s: nothing older is learnt again (after the peer's
 * hello with a greater session, a frame it folded with ours before it rebooted still passes
 * the CRC; replayed between the hello and the answer it would be learnt).
 * *events_p gets the DDMR_SESSION_* bits (0 unless OK); *version_p (may be NULL) the peer's
 * version on WRONG_VERSION. The session's counter (byte 2) is never checked: the session's
 * monotonicity is the freshness of a session frame.
 */
ddmr_rx_status_t ddmr_e2e_session_rx(ddmr_e2e_session_t *session_p,
                                     uint16_t data_id,
                                     const uint8_t *data_p,
                                     uint8_t dlc,
                                     uint8_t *events_p,
                                     uint8_t *version_p);

/** The S_receiver a session frame folds: the peer's S if known, else (reply: the pending
 *  hello's S, else 0); sending the reply clears the pending hello. (A known peer session
 *  always wins: a pending hello may be an old one, replayed.) */
uint32_t ddmr_e2e_session_fold(ddmr_e2e_session_t *session_p, int reply);

/** A session frame of this node into data_p[0..7]: counter (byte 2), DDMR_PROTOCOL_VERSION
 *  (byte 3), own S (bytes 4..7, LE), the CRC with (0, own, ddmr_e2e_session_fold()). */
void ddmr_e2e_session_frame(ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t counter, int reply,
                            uint8_t *data_p);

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
 * ddmr_e2e.c - see ddmr_e2e.h. Allocation free, no floating point, no 64-bit arithmetic,
 * MISRA-friendly style.
 */

#include "ddmr_e2e.h"

static const uint16_t ddmr_crc16_table[256] = {{
{_table_text(CRC16_TABLE, 8, "#06x")}
}};

static const uint8_t ddmr_crc8_table[256] = {{
{_table_text(CRC8_TABLE, 12, "#04x")}
}};

uint16_t ddmr_crc16(uint16_t crc, const uint8_t *data_p, size_t size)
{{
    size_t i;

    for (i = 0u; i < size; i++) {{
        crc = (uint16_t)((uint16_t)(crc << 8) ^ ddmr_crc16_table[(uint8_t)((crc >> 8) ^ data_p[i])]);
    }}

    return crc;
}}

static void put_u32(uint8_t *b_p, uint32_t v)
{{
    b_p[0] = (uint8_t)(v & 0xffu);
    b_p[1] = (uint8_t)((v >> 8) & 0xffu);
    b_p[2] = (uint8_t)((v >> 16) & 0xffu);
    b_p[3] = (uint8_t)((v >> 24) & 0xffu);
}}

static uint32_t get_u32(const uint8_t *b_p)
{{
    return (uint32_t)b_p[0] | ((uint32_t)b_p[1] << 8) | ((uint32_t)b_p[2] << 16) | ((uint32_t)b_p[3] << 24);
}}

static uint16_t frame_crc(const uint8_t *data_p)
{{
    return (uint16_t)((uint16_t)data_p[0] | (uint16_t)((uint16_t)data_p[1] << 8));
}}

uint16_t ddmr_e2e_crc(uint16_t data_id, const uint8_t *data_p, uint32_t n, uint32_t s_sender,
                      uint32_t s_receiver)
{{
    uint8_t tail[14];
    uint16_t crc;

    put_u32(&tail[0], n);
    put_u32(&tail[4], s_sender);
    put_u32(&tail[8], s_receiver);
    tail[12] = (uint8_t)(data_id & 0xffu);
    tail[13] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0x{CRC16_INIT:04x}u, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, tail, sizeof(tail));
}}

void ddmr_e2e_protect(uint16_t data_id, uint8_t *data_p, uint32_t n, uint32_t s_sender, uint32_t s_receiver)
{{
    uint16_t crc = ddmr_e2e_crc(data_id, data_p, n, s_sender, s_receiver);

    data_p[0] = (uint8_t)(crc & 0xffu);
    data_p[1] = (uint8_t)(crc >> 8);
}}

void ddmr_e2e_seal(const ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t *data_p,
                   uint8_t counter_bits, uint32_t n)
{{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);
    uint16_t word = (uint16_t)((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8));

    word = (uint16_t)((word & (uint16_t)~mask) | ((uint16_t)n & mask));
    data_p[2] = (uint8_t)(word & 0xffu);
    data_p[3] = (uint8_t)(word >> 8);
    ddmr_e2e_protect(data_id, data_p, n, session_p->own, session_p->peer);
}}

uint16_t ddmr_e2e_crc_v2(uint16_t data_id, const uint8_t *data_p)
{{
    uint8_t id_bytes[2];
    uint16_t crc;

    id_bytes[0] = (uint8_t)(data_id & 0xffu);
    id_bytes[1] = (uint8_t)(data_id >> 8);
    crc = ddmr_crc16(0x{CRC16_INIT:04x}u, &data_p[2], DDMR_FRAME_DLC - 2u);

    return ddmr_crc16(crc, id_bytes, 2u);
}}

uint8_t ddmr_e2e_crc8_v1(uint16_t data_id, const uint8_t *data_p)
{{
    uint8_t crc = ddmr_crc8_table[(uint8_t)(0x{CRC8_INIT:02x}u ^ (data_id & 0xffu))];
    uint8_t i;

    crc = ddmr_crc8_table[(uint8_t)(crc ^ (uint8_t)(data_id >> 8))];
    for (i = 1u; i < DDMR_FRAME_DLC; i++) {{
        crc = ddmr_crc8_table[(uint8_t)(crc ^ data_p[i])];
    }}

    return (uint8_t)(crc ^ 0x{CRC8_XOROUT:02x}u);
}}

uint8_t ddmr_e2e_old_version(uint16_t data_id, const uint8_t *data_p, int heartbeat)
{{
    if ((data_p[3] != DDMR_PROTOCOL_VERSION) && (ddmr_e2e_crc_v2(data_id, data_p) == frame_crc(data_p))) {{
        return data_p[3];
    }}
    if ((heartbeat != 0) && (ddmr_e2e_crc8_v1(data_id, data_p) == data_p[0])) {{
        return 1u;
    }}

    return 0u;
}}

uint16_t ddmr_e2e_counter(const uint8_t *data_p, uint8_t counter_bits)
{{
    uint16_t mask = (uint16_t)((1u << counter_bits) - 1u);

    return (uint16_t)(((uint16_t)data_p[2] | (uint16_t)((uint16_t)data_p[3] << 8)) & mask);
}}

void ddmr_e2e_rx_reset(ddmr_e2e_rx_state_t *state_p)
{{
    state_p->last_n = 0u;
    state_p->last_tick = 0u;
    state_p->synced = 0u;
    state_p->timed = 0u;
}}

int ddmr_e2e_rx_resync_to(ddmr_e2e_rx_state_t *state_p, uint32_t n_next)
{{
    if (n_next == 0u) {{
        return 0;
    }}
    if ((state_p->synced != 0u) && ((uint32_t)(n_next - 1u) <= state_p->last_n)) {{
        return 0;
    }}
    state_p->last_n = n_next - 1u;
    state_p->synced = 1u;
    state_p->timed = 0u;

    return 1;
}}

static ddmr_rx_status_t bad_crc(uint16_t data_id, const uint8_t *data_p, uint8_t opts,
                                ddmr_e2e_rx_info_t *info_p)
{{
    uint8_t v = 0u;

    if ((opts & DDMR_E2E_VERSIONED) != 0u) {{
        v = ddmr_e2e_old_version(data_id, data_p, 1);
    }}
    if (v != 0u) {{
        if (info_p != NULL) {{
            info_p->peer_version = v;
        }}
        return DDMR_RX_WRONG_VERSION;
    }}

    return DDMR_RX_BAD_CRC;
}}

ddmr_rx_status_t ddmr_e2e_check(ddmr_e2e_rx_state_t *state_p,
                                const ddmr_e2e_session_t *session_p,
                                uint16_t data_id,
                                const uint8_t *data_p,
                                uint8_t dlc,
                                uint8_t counter_bits,
                                uint16_t window,
                                uint8_t opts,
                                ddmr_e2e_rx_info_t *info_p)
{{
    uint16_t mask;
    uint16_t half;
    uint16_t counter;
    uint16_t delta;
    uint32_t last;
    uint32_t cand;

    if (info_p != NULL) {{
        info_p->n = 0u;
        info_p->lost = 0u;
        info_p->peer_version = 0u;
    }}
    if (dlc != DDMR_FRAME_DLC) {{
        return DDMR_RX_WRONG_DLC;
    }}
    if (session_p->peer == 0u) {{
        /* nothing from the peer can be checked; a protocol-1/2 heartbeat is told apart */
        return (bad_crc(data_id, data_p, opts, info_p) == DDMR_RX_WRONG_VERSION) ? DDMR_RX_WRONG_VERSION
                                                                               : DDMR_RX_WRONG_SESSION;
    }}

    mask = (uint16_t)((1u << counter_bits) - 1u);
    half = (uint16_t)((1u << (counter_bits - 1u)) - 1u);
    if ((window == 0u) || (window > half)) {{
        window = half;
    }}
    /* L = -1 (nothing accepted in this pair) is 0xFFFFFFFF here: its low bits are the
     * mask, so delta is (c + 1) mod 2^bits as for the spec's -1 */
    last = (state_p->synced != 0u) ? state_p->last_n : 0xFFFFFFFFu;
    counter = ddmr_e2e_counter(data_p, counter_bits);
    delta = (uint16_t)((uint16_t)(counter - (uint16_t)last) & mask);

    if ((state_p->synced == 0u) && ((delta == 0u) || (delta > window))) {{
        /* n' would be -1 or below: n starts at 0 in a pair, such a frame was never sent */
        return bad_crc(data_id, data_p, opts, info_p);
    }}
    if (delta == 0u) {{
        cand = last;
    }} else if (delta <= window) {{
        cand = last + delta;
    }} else {{
        uint32_t back = (uint32_t)((uint16_t)((uint16_t)last - counter) & mask);

        if (back > last) {{ /* the newest older n with these bits would be negative */
            return bad_crc(data_id, data_p, opts, info_p);
        }}
        cand = last - back;
    }}
    if (ddmr_e2e_crc(data_id, data_p, cand, session_p->peer, session_p->own) != frame_crc(data_p)) {{
        return bad_crc(data_id, data_p, opts, info_p);
    }}
    if (((opts & DDMR_E2E_VERSIONED) != 0u) && (data_p[3] != DDMR_PROTOCOL_VERSION)) {{
        if (info_p != NULL) {{
            info_p->peer_version = data_p[3];
        }}
        return DDMR_RX_WRONG_VERSION;
    }}
    if (delta == 0u) {{
        return DDMR_RX_REPEAT;
    }}
    if (delta > window) {{
        return DDMR_RX_STALE;
    }}
    state_p->last_n = cand;
    state_p->synced = 1u;
    if (info_p != NULL) {{
        info_p->n = cand;
        info_p->lost = (uint16_t)(delta - 1u);
    }}

    return (delta == 1u) ? DDMR_RX_OK : DDMR_RX_SKIP;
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
                                      const ddmr_e2e_session_t *session_p,
                                      uint16_t data_id,
                                      const uint8_t *data_p,
                                      uint8_t dlc,
                                      uint8_t counter_bits,
                                      uint32_t now_tick,
                                      uint8_t opts,
                                      ddmr_e2e_rx_info_t *info_p)
{{
    uint16_t window = 0u;
    ddmr_rx_status_t status;

    if ((state_p->synced != 0u) && (state_p->timed != 0u)) {{
        window = ddmr_e2e_fresh_window((uint32_t)(now_tick - state_p->last_tick), counter_bits);
    }}
    status = ddmr_e2e_check(state_p, session_p, data_id, data_p, dlc, counter_bits, window, opts, info_p);
    if (ddmr_rx_accepted(status) != 0) {{
        state_p->last_tick = now_tick;
        state_p->timed = 1u;
    }}

    return status;
}}

void ddmr_e2e_session_init(ddmr_e2e_session_t *session_p, uint32_t own)
{{
    session_p->own = own;
    session_p->peer = 0u;
    session_p->hello_from = 0u;
    session_p->peer_floor = 0u;
}}

int ddmr_e2e_session_renew(ddmr_e2e_session_t *session_p)
{{
    if (session_p->own == 0xFFFFFFFFu) {{
        return -1;
    }}
    session_p->own = session_p->own + 1u;

    return 0;
}}

ddmr_rx_status_t ddmr_e2e_session_rx(ddmr_e2e_session_t *session_p,
                                     uint16_t data_id,
                                     const uint8_t *data_p,
                                     uint8_t dlc,
                                     uint8_t *events_p,
                                     uint8_t *version_p)
{{
    uint32_t s;
    uint16_t got;
    uint8_t v;

    *events_p = 0u;
    if (dlc != DDMR_FRAME_DLC) {{
        return DDMR_RX_WRONG_DLC;
    }}
    s = get_u32(&data_p[4]);
    got = frame_crc(data_p);
    if (ddmr_e2e_crc(data_id, data_p, 0u, s, session_p->own) == got) {{
        /* folded with our session: sent after the peer learnt this boot's session */
        if (data_p[3] != DDMR_PROTOCOL_VERSION) {{
            if (version_p != NULL) {{
                *version_p = data_p[3];
            }}
            return DDMR_RX_WRONG_VERSION;
        }}
        if (s < session_p->peer_floor) {{
            return DDMR_RX_STALE; /* older than a session the peer named since our boot */
        }}
        if ((s == session_p->peer) && (s != 0u)) {{
            session_p->peer_floor = s;
            return DDMR_RX_OK; /* a refresh */
        }}
        if (s <= session_p->peer) {{ /* s 0 is no session */
            return DDMR_RX_STALE; /* an older session of the peer, replayed */
        }}
        session_p->peer_floor = s;
        *events_p = (uint8_t)(DDMR_SESSION_PAIR | DDMR_SESSION_REPLY
                              | ((session_p->peer != 0u) ? DDMR_SESSION_NEW : 0u));
        session_p->peer = s;
        session_p->hello_from = 0u;
        return DDMR_RX_OK;
    }}
    if (ddmr_e2e_crc(data_id, data_p, 0u, s, 0u) == got) {{
        /* a hello: the peer knows no session of ours */
        if (data_p[3] != DDMR_PROTOCOL_VERSION) {{
            if (version_p != NULL) {{
                *version_p = data_p[3];
            }}
            return DDMR_RX_WRONG_VERSION;
        }}
        if ((s == 0u) || (s < session_p->peer) || (s < session_p->peer_floor)) {{
            return DDMR_RX_STALE;
        }}
        session_p->peer_floor = s;
        if (s == session_p->peer) {{
            return DDMR_RX_OK; /* sent before the peer learnt ours, crossing its answer: nothing changes */
        }}
        if (session_p->peer != 0u) {{ /* the peer rebooted: its earlier session is over */
            *events_p = (uint8_t)(DDMR_SESSION_NEW | DDMR_SESSION_PAIR);
            session_p->peer = 0u;
        }}
        *events_p = (uint8_t)(*events_p | DDMR_SESSION_REPLY);
        session_p->hello_from = s;
        return DDMR_RX_OK;
    }}
    v = ddmr_e2e_old_version(data_id, data_p, 0);
    if (v != 0u) {{
        if (version_p != NULL) {{
            *version_p = v;
        }}
        return DDMR_RX_WRONG_VERSION;
    }}

    return DDMR_RX_BAD_CRC;
}}

uint32_t ddmr_e2e_session_fold(ddmr_e2e_session_t *session_p, int reply)
{{
    uint32_t fold = session_p->peer;

    if ((fold == 0u) && (reply != 0)) {{
        fold = session_p->hello_from;
    }}
    if (reply != 0) {{
        session_p->hello_from = 0u;
    }}

    return fold;
}}

void ddmr_e2e_session_frame(ddmr_e2e_session_t *session_p, uint16_t data_id, uint8_t counter, int reply,
                            uint8_t *data_p)
{{
    uint32_t fold = ddmr_e2e_session_fold(session_p, reply);

    data_p[2] = counter;
    data_p[3] = (uint8_t)DDMR_PROTOCOL_VERSION;
    put_u32(&data_p[4], session_p->own);
    ddmr_e2e_protect(data_id, data_p, 0u, session_p->own, fold);
}}
"""

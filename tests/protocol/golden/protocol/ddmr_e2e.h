/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol, version 5 (hand-written,
 * exported by `ddmr protocol export`).
 *
 * CRC: bytes 0-1 carry CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, xorout 0,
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

#define DDMR_PROTOCOL_VERSION 5u
#define DDMR_FRAME_DLC 8u
#define DDMR_DEFAULT_NODE_ID 1u
#define DDMR_SAMPLE_COUNT_BITS 12u
#define DDMR_FRAME_ID(node_id, cmd_id) \
    ((uint16_t)((((uint16_t)(node_id) & 0x3fu) << 5) | ((uint16_t)(cmd_id) & 0x1fu)))

#define DDMR_CMD_DRIVE_STATUS 0x01u
#define DDMR_CMD_DRIVE_CONTROL 0x02u
#define DDMR_CMD_CONTROLLER_HEARTBEAT 0x03u
#define DDMR_CMD_DRIVE_DIAGNOSTICS 0x04u
#define DDMR_CMD_DRIVE_SESSION 0x05u
#define DDMR_CMD_CONTROLLER_SESSION 0x06u
#define DDMR_CMD_DRIVE_IDENTITY 0x07u
#define DDMR_CMD_DRIVE_CONSTANTS 0x08u
#define DDMR_CMD_ENCODER_FEEDBACK 0x09u
#define DDMR_CMD_WHEEL_VOLTAGE_CMD 0x0cu
#define DDMR_CMD_HOST_SESSION 0x0du
#define DDMR_CMD_CONTROLLER_HOST_SESSION 0x0eu
#define DDMR_CMD_PARAM_REQUEST 0x0fu
#define DDMR_CMD_PARAM_RESPONSE 0x10u
#define DDMR_CMD_CONTROLLER_STATUS 0x11u
#define DDMR_CMD_REF_SAMPLE 0x12u
#define DDMR_CMD_VELOCITY_SETPOINT 0x13u
#define DDMR_CMD_STATE_POSE 0x14u
#define DDMR_CMD_STATE_HEADING 0x15u
#define DDMR_CMD_STATE_WHEELS 0x16u
#define DDMR_CMD_STATE_ESO 0x17u

/* counter width of each message */
#define DDMR_COUNTER_BITS_DRIVE_STATUS 8u
#define DDMR_COUNTER_BITS_DRIVE_CONTROL 12u
#define DDMR_COUNTER_BITS_CONTROLLER_HEARTBEAT 8u
#define DDMR_COUNTER_BITS_DRIVE_DIAGNOSTICS 8u
#define DDMR_COUNTER_BITS_DRIVE_SESSION 8u
#define DDMR_COUNTER_BITS_CONTROLLER_SESSION 8u
#define DDMR_COUNTER_BITS_DRIVE_IDENTITY 8u
#define DDMR_COUNTER_BITS_DRIVE_CONSTANTS 8u
#define DDMR_COUNTER_BITS_ENCODER_FEEDBACK 12u
#define DDMR_COUNTER_BITS_WHEEL_VOLTAGE_CMD 12u
#define DDMR_COUNTER_BITS_HOST_SESSION 8u
#define DDMR_COUNTER_BITS_CONTROLLER_HOST_SESSION 8u
#define DDMR_COUNTER_BITS_PARAM_REQUEST 4u
#define DDMR_COUNTER_BITS_PARAM_RESPONSE 4u
#define DDMR_COUNTER_BITS_CONTROLLER_STATUS 8u
#define DDMR_COUNTER_BITS_REF_SAMPLE 8u
#define DDMR_COUNTER_BITS_VELOCITY_SETPOINT 8u
#define DDMR_COUNTER_BITS_STATE_POSE 8u
#define DDMR_COUNTER_BITS_STATE_HEADING 8u
#define DDMR_COUNTER_BITS_STATE_WHEELS 8u
#define DDMR_COUNTER_BITS_STATE_ESO 8u

/** Receive classification; the same numbers as protocol.e2e.RxStatus. */
typedef enum {
    DDMR_RX_OK = 0,
    DDMR_RX_SKIP = 1,
    DDMR_RX_REPEAT = 2,
    DDMR_RX_STALE = 3,
    DDMR_RX_BAD_CRC = 4,
    DDMR_RX_WRONG_DLC = 5,
    DDMR_RX_UNKNOWN_ID = 6,
    DDMR_RX_NOT_DATA = 7,
    DDMR_RX_WRONG_VERSION = 8,
    DDMR_RX_WRONG_SESSION = 9,
    DDMR_RX_ERROR_FRAME = 10,
} ddmr_rx_status_t;

/** Slack of the freshness time bound [periods]: 1 for the receiver's whole-tick count, 1 for
 *  the last accepted frame sent late (the sender's tick lateness), 1 for it received late. */
#define DDMR_FRESHNESS_SLACK_PERIODS 3u

/** Per-stream receive state (one per received data message): ddmr_e2e_rx_reset() before
 *  first use and at every pair change. */
typedef struct {
    uint32_t last_n;           /* n of the last accepted frame (valid when synced) */
    uint32_t last_tick;        /* receiver tick of the last accepted frame (ddmr_e2e_check_fresh) */
    uint8_t synced;            /* 0: nothing accepted in this pair yet (the spec's last_n = -1) */
    uint8_t timed;             /* 1: last_tick is valid */
} ddmr_e2e_rx_state_t;

/** A node's sessions: ddmr_e2e_session_init() at boot. */
typedef struct {
    uint32_t own;              /* own S, 1..2^32-1, strictly greater at every boot and renewal */
    uint32_t peer;             /* the peer's S, learnt from a session frame folded with own (0: none) */
    uint32_t hello_from;       /* S of a hello to answer with the reply (0: none) */
    uint32_t peer_floor;       /* the greatest peer S any accepted session frame named since boot */
} ddmr_e2e_session_t;

/** What ddmr_e2e_check() reports besides its status (any pointer to it may be NULL). */
typedef struct {
    uint32_t n;                /* OK / SKIP: the reconstructed full n of the frame */
    uint16_t lost;             /* SKIP: frames lost before it (delta - 1) */
    uint8_t peer_version;      /* WRONG_VERSION: the version the peer speaks */
} ddmr_e2e_rx_info_t;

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

/** The protocol-1 CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over data ID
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
{
    return (status == DDMR_RX_OK) || (status == DDMR_RX_SKIP);
}

#endif /* DDMR_E2E_H */

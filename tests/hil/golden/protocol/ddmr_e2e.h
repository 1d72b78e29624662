/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol, version 2 (hand-written,
 * exported by `ddmr protocol export`). AUTOSAR E2E Profile 5 at offset 0: bytes 0-1 carry
 * CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, xorout 0, no reflection)
 * over bytes 2..7, then the data ID (= the 11-bit frame ID) low byte, high byte; stored low
 * byte first. The counter starts at byte 2 bit 0 (12 or 8 bits, per message).
 * Pack/unpack of the signals is in the cantools-generated ddmr.h.
 */

#ifndef DDMR_E2E_H
#define DDMR_E2E_H

#include <stddef.h>
#include <stdint.h>

#define DDMR_PROTOCOL_VERSION 2u
#define DDMR_FRAME_DLC 8u
#define DDMR_DEFAULT_NODE_ID 1u
#define DDMR_SAMPLE_COUNT_BITS 12u
#define DDMR_FRAME_ID(node_id, cmd_id) \
    ((uint16_t)((((uint16_t)(node_id) & 0x3fu) << 5) | ((uint16_t)(cmd_id) & 0x1fu)))

#define DDMR_CMD_DRIVE_STATUS 0x01u
#define DDMR_CMD_DRIVE_CONTROL 0x02u
#define DDMR_CMD_CONTROLLER_HEARTBEAT 0x03u
#define DDMR_CMD_DRIVE_DIAGNOSTICS 0x04u
#define DDMR_CMD_ENCODER_FEEDBACK 0x09u
#define DDMR_CMD_WHEEL_VOLTAGE_CMD 0x0cu

/* counter width of each message */
#define DDMR_COUNTER_BITS_DRIVE_STATUS 8u
#define DDMR_COUNTER_BITS_DRIVE_CONTROL 12u
#define DDMR_COUNTER_BITS_CONTROLLER_HEARTBEAT 8u
#define DDMR_COUNTER_BITS_DRIVE_DIAGNOSTICS 8u
#define DDMR_COUNTER_BITS_ENCODER_FEEDBACK 12u
#define DDMR_COUNTER_BITS_WHEEL_VOLTAGE_CMD 12u

/** Receive classification; the same numbers as hil.protocol.e2e.RxStatus. */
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

/** Per-message receive state: call ddmr_e2e_rx_reset() before first use. */
typedef struct {
    uint32_t last_tick;        /* receiver tick of the last accepted frame (ddmr_e2e_check_fresh) */
    uint16_t last_counter;     /* counter of the last accepted frame */
    uint8_t synced;            /* 0 until the first accepted frame (reset, resync, new boot) */
    uint8_t timed;             /* 1: last_tick is valid */
} ddmr_e2e_rx_state_t;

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
{
    return (status == DDMR_RX_OK) || (status == DDMR_RX_SKIP);
}

#endif /* DDMR_E2E_H */

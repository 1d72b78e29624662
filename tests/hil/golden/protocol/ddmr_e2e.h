/**
 * ddmr_e2e.h - E2E protection of the ddmr CAN protocol (hand-written, exported by
 * `ddmr protocol export`). CRC-8/SAE-J1850 (poly 0x1D, init 0xFF,
 * xorout 0xFF, no reflection) over the data ID (= the 11-bit frame ID, low
 * byte then high byte) and bytes 1..7; byte 0 carries the CRC, byte 1 bits 0-3 the
 * rolling counter. Pack/unpack of the signals is in the cantools-generated ddmr.h.
 */

#ifndef DDMR_E2E_H
#define DDMR_E2E_H

#include <stddef.h>
#include <stdint.h>

#define DDMR_FRAME_DLC 8u
#define DDMR_DEFAULT_NODE_ID 1u
#define DDMR_DEFAULT_MAX_COUNTER_DELTA 7u
#define DDMR_FRAME_ID(node_id, cmd_id) \
    ((uint16_t)((((uint16_t)(node_id) & 0x3fu) << 5) | ((uint16_t)(cmd_id) & 0x1fu)))

#define DDMR_CMD_DRIVE_STATUS 0x01u
#define DDMR_CMD_DRIVE_CONTROL 0x02u
#define DDMR_CMD_CONTROLLER_HEARTBEAT 0x03u
#define DDMR_CMD_ENCODER_FEEDBACK 0x09u
#define DDMR_CMD_WHEEL_VOLTAGE_CMD 0x0cu

/** Receive classification; the same numbers as hil.protocol.e2e.RxStatus. */
typedef enum {
    DDMR_RX_OK = 0,
    DDMR_RX_SKIP = 1,
    DDMR_RX_REPEAT = 2,
    DDMR_RX_JUMP = 3,
    DDMR_RX_BAD_CRC = 4,
    DDMR_RX_WRONG_DLC = 5,
    DDMR_RX_UNKNOWN_ID = 6,
    DDMR_RX_NOT_DATA = 7,
} ddmr_rx_status_t;

/** Per-message receive state: call ddmr_e2e_rx_reset() before first use. */
typedef struct {
    uint8_t last_counter;      /* counter of the last accepted frame */
    uint8_t synced;            /* 0 until the first accepted frame */
    uint8_t jump_counter;      /* counter of the last JUMP frame */
    uint8_t jump_valid;        /* 1 when jump_counter is set */
} ddmr_e2e_rx_state_t;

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
{
    return (status == DDMR_RX_OK) || (status == DDMR_RX_SKIP);
}

#endif /* DDMR_E2E_H */

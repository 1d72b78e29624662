/* ddmr_drive_port.h - the porting interface of the drive-side protocol kit (ddmr_drive.h).
 *
 * The board integrator fills in one ddmr_drive_port_t: how to send a CAN frame, how to
 * latch the two encoder counters and how to read the board's monotonic tick. Every kit call
 * that needs time is handed `now`, that tick (its rate is the config's tick_hz): a caller
 * reads it once with ddmr_drive_now() and hands the same value to poll and rx, so one
 * event sees one instant. Ticks are only ever compared by unsigned difference (now - then),
 * so the counter may wrap freely (lwIP sys_now style).
 */
#ifndef DDMR_DRIVE_PORT_H
#define DDMR_DRIVE_PORT_H

#include <stdint.h>

/* Frame flags (ddmr_frame_t.flags): what the CAN driver reports besides the data. */
#define DDMR_FRAME_FLAG_EXT 0x01u /* 29-bit identifier */
#define DDMR_FRAME_FLAG_RTR 0x02u /* remote frame */
#define DDMR_FRAME_FLAG_ERR 0x04u /* error frame (SocketCAN CAN_ERR_FLAG: id = error class) */
#define DDMR_FRAME_FLAG_FD 0x08u  /* CAN FD frame */

/* One classic CAN frame (Zephyr can_frame style): id is the 11-bit arbitration ID (or the
 * error class of an error frame), dlc 0..8, data bytes beyond dlc are ignored. */
typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t flags;
    uint8_t data[8];
} ddmr_frame_t;

/* What send() returns: 0 sent (queued in the CAN controller), or a negative code. */
#define DDMR_PORT_SEND_OK 0
#define DDMR_PORT_SEND_FAILED (-1)  /* dropped (mailbox full, ...): counted, the kit goes on */
#define DDMR_PORT_SEND_BUS_OFF (-2) /* the controller is bus-off: counted, FAULT with BUS_OFF */

typedef struct {
    /* Queue one frame (11-bit ID, dlc 8) for transmission; never blocks. */
    int32_t (*send)(void *ctx, const ddmr_frame_t *frame_p);
    /* Latch both wheels' raw encoder counters (any width, wrapping; the kit sends the low
     * 16 bits of the difference to the counts latched at boot). */
    void (*read_encoders)(void *ctx, uint32_t *enc_r_p, uint32_t *enc_l_p);
    /* Lockstep emulation only (NULL on a board): advance the emulated plant by one drive
     * period holding u_r_mv / u_l_mv, before the kit samples the counts of that period. */
    void (*advance)(void *ctx, int16_t u_r_mv, int16_t u_l_mv);
    /* The board's free-running monotonic tick at cfg.tick_hz (SysTick count, a timer's CNT,
     * CLOCK_MONOTONIC on a host), wrapping at 2^32. NULL: the caller passes `now` from its
     * own clock (ddmr_drive_now() then returns the last one handed in). */
    uint32_t (*now)(void *ctx);
    /* Store a new node ID (0..63) in the board's non-volatile memory: DriveControl
     * SET_NODE_ID, accepted in READY only. The ID takes effect at the next boot, which the
     * board starts itself once this returned 0 (a software reset from its main loop, after
     * the NVM write completed). Non-zero: not stored. NULL: this board cannot. */
    int32_t (*store_node_id)(void *ctx, uint8_t node_id);
    void *ctx; /* handed back to every call */
} ddmr_drive_port_t;

#endif /* DDMR_DRIVE_PORT_H */

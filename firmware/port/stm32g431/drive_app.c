/* drive_app.c - the example motor board's drive app: the drive-side protocol kit
 * (ddmr_drive.h) in the context model of its "Contexts" section, on the hardware layer of
 * ddmr_board.h. Portable: the STM32G431 image and the host build of the board link
 * (../conformance/board_host.c) compile this same file.
 *
 * - drive_app_can_rx(): the CAN receive interrupt's body. Copies the frame into a
 *   single-producer single-consumer ring, nothing else (no kit call: the kit is not
 *   reentrant and the frame must not wait for the period to leave the controller's FIFO).
 * - drive_app_period(): the period-timer interrupt's body (lower priority). Every kit call
 *   of the instance happens here, in the kit's order: the tick once, power_ok while INIT
 *   once the power stage is good, the CAN status register, the hardware fault causes
 *   (ddmr_drive_board_faults: a new cause faults the drive at once, 0 V, latched until an
 *   operator's clear after the cause is gone), every frame of the ring, poll, period, then
 *   the held voltage to the H-bridges.
 * - main(): the hardware, the session from NVM, the kit's boot, then the interrupts; the
 *   main loop calls nothing of the kit.
 *
 * No heap, no floating point (ticks and millivolts are integers).
 */
#include "ddmr_board.h"
#include "ddmr_drive.h"

/* The protocol's timeouts (protocol.params.ProtocolParams) and the DriveStatus period. */
#define APP_WATCHDOG_MS 50u
#define APP_CONTROLLER_LOST_MS 500u
#define APP_STATUS_MS 100u
#define APP_FIRMWARE_VERSION 0x0100u /* DriveIdentity: this firmware, 1.0 */
#define APP_HARDWARE_REVISION 1u     /* DriveIdentity: the board revision */
/* |u| above supply x (1 + 1/20) is implausible (protocol.params.DRIVE_CMD_MARGIN_FRAC). */
#define APP_CMD_MARGIN_DIV 20

/* A power of two; one 1 kHz period brings at most 4 frames for this node (ddmr_drive.h). */
#define APP_RX_RING 8u

static ddmr_drive_t drive;
static ddmr_frame_t rx_ring[APP_RX_RING];
static volatile uint32_t rx_head;    /* written by the CAN receive context only */
static volatile uint32_t rx_tail;    /* written by the period context only */
static volatile uint32_t rx_dropped; /* frames a full ring could not take */

/* Timeout in whole ticks: floor(ms x tick_hz / 1000) (protocol.params.timeout_ticks);
 * tick_hz <= 1e6 and ms <= 500 keep the product below 2^32. */
static uint32_t ms_to_ticks(uint32_t ms, uint32_t tick_hz)
{
    return (ms * tick_hz) / 1000u;
}

static int32_t app_send(void *ctx, const ddmr_frame_t *frame_p)
{
    (void)ctx;
    return board_can_send(frame_p);
}

static void app_read_encoders(void *ctx, uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    (void)ctx;
    board_read_encoders(enc_r_p, enc_l_p);
}

static uint32_t app_now(void *ctx)
{
    (void)ctx;
    return board_tick();
}

/* The kit refuses a bad config (session 0, node ID > 63): main then stops with the bridges
 * at 0 V and no interrupt enabled, silent on the bus, as an unconfigured drive must be. */
static int drive_app_start(void)
{
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;
    uint32_t tick_hz = board_tick_hz();
    int32_t supply_mv = board_supply_mv();

    cfg.node_id = board_node_id();
    cfg.session = board_session();
    cfg.lockstep = 0u;
    cfg.controller_lost_enabled = 1u;
    cfg.tick_hz = tick_hz;
    cfg.watchdog_ticks = ms_to_ticks(APP_WATCHDOG_MS, tick_hz);
    cfg.controller_lost_ticks = ms_to_ticks(APP_CONTROLLER_LOST_MS, tick_hz);
    cfg.status_ticks = ms_to_ticks(APP_STATUS_MS, tick_hz);
    cfg.max_cmd_mv = supply_mv + supply_mv / APP_CMD_MARGIN_DIV;
    cfg.self_test = 1u; /* INIT until board_power_stage_ok() */
    cfg.firmware_version = APP_FIRMWARE_VERSION;
    cfg.hardware_revision = APP_HARDWARE_REVISION;
    cfg.counts_per_rev = board_counts_per_rev();
    cfg.supply_mv = (uint16_t)supply_mv;
    port.send = app_send;
    port.read_encoders = app_read_encoders;
    port.advance = NULL;
    port.now = app_now;
    port.store_node_id = NULL; /* the example takes its node ID from board_node_id() (straps) */
    port.ctx = NULL;
    if (ddmr_drive_init(&drive, &cfg, &port) != DDMR_DRIVE_OK) {
        return -1;
    }
    ddmr_drive_boot(&drive, ddmr_drive_now(&drive));
    return 0;
}

void drive_app_can_rx(const ddmr_frame_t *frame_p)
{
    uint32_t head = rx_head;

    if ((uint32_t)(head - rx_tail) >= APP_RX_RING) {
        rx_dropped = rx_dropped + 1u; /* the receive checks then see a counter skip */
        return;
    }
    rx_ring[head & (APP_RX_RING - 1u)] = *frame_p;
    BOARD_BARRIER();
    rx_head = head + 1u;
}

void drive_app_period(void)
{
    uint32_t now = ddmr_drive_now(&drive);
    uint32_t tail = rx_tail;
    uint8_t tec;
    uint8_t rec;
    uint8_t can_state = board_can_status(&tec, &rec);
    uint16_t causes = board_fault_causes();
    int16_t u_r_mv;
    int16_t u_l_mv;

    if ((drive.state == (uint8_t)DDMR_DRIVE_INIT) && (board_power_stage_ok() != 0)) {
        ddmr_drive_power_ok(&drive, now);
    }
    ddmr_drive_can_status(&drive, can_state, tec, rec, now);
    (void)ddmr_drive_board_faults(&drive, causes, now);

    while (tail != rx_head) {
        ddmr_frame_t frame;

        BOARD_BARRIER();
        frame = rx_ring[tail & (APP_RX_RING - 1u)];
        BOARD_BARRIER();
        tail = tail + 1u;
        rx_tail = tail;
        (void)ddmr_drive_rx(&drive, &frame, now);
    }
    ddmr_drive_poll(&drive, now);
    ddmr_drive_period(&drive, now);
    ddmr_drive_voltage(&drive, &u_r_mv, &u_l_mv);
    board_set_bridges_mv(u_r_mv, u_l_mv);
}

int main(void)
{
    int rc = board_init();

    if (rc != 0) {
        return rc;
    }
    if (drive_app_start() != 0) {
        board_set_bridges_mv(0, 0);
        return 2;
    }
    board_start();
    for (;;) {
        rc = board_idle();
        if (rc != BOARD_RUN) {
            return rc;
        }
    }
}

/* Blank port of the drive-side protocol kit (ddmr_drive.h): the board integrator's starting
 * point. It compiles as is; fill in the three board functions, call board_can_rx() from the
 * CAN receive path, board_period() from the drive's period timer (the inner rate) and
 * ddmr_drive_poll() from the main loop. */
#include "ddmr_drive.h"

static ddmr_drive_t drive;

/* Board: queue one frame in a CAN transmit mailbox; DDMR_PORT_SEND_BUS_OFF when the
 * controller is bus-off, DDMR_PORT_SEND_FAILED when no mailbox is free. */
static int32_t board_send(void *ctx, const ddmr_frame_t *frame_p)
{
    (void)ctx;
    (void)frame_p;
    return DDMR_PORT_SEND_OK;
}

/* Board: latch both quadrature counters (timer CNT registers). */
static void board_read_encoders(void *ctx, uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    (void)ctx;
    *enc_r_p = 0u;
    *enc_l_p = 0u;
}

/* Board: the 1 kHz tick counter (SysTick interrupt count, or a free-running timer). */
static uint32_t board_now(void *ctx)
{
    (void)ctx;
    return 0u;
}

void board_drive_start(uint32_t session);
void board_can_rx(const ddmr_frame_t *frame_p);
void board_period(void);

/* session: an NVM counter + 1, written back to the NVM before this call (before the first
 * frame), so that every boot's session is strictly greater than every earlier one's
 * (1..2^32-1; 0 is refused). Watchdog 50 ms, controller lost 500 ms, status 100 ms at a
 * 1 kHz tick; |u| up to supply x 1.05 (24 V supply here). */
void board_drive_start(uint32_t session)
{
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;

    cfg.node_id = 1u;
    cfg.session = session;
    cfg.lockstep = 0u;
    cfg.controller_lost_enabled = 1u;
    cfg.tick_hz = 1000u;
    cfg.watchdog_ticks = 50u;
    cfg.controller_lost_ticks = 500u;
    cfg.status_ticks = 100u;
    cfg.max_cmd_mv = 25200;
    port.send = board_send;
    port.read_encoders = board_read_encoders;
    port.advance = NULL;
    port.now = board_now;
    port.ctx = NULL;
    if (ddmr_drive_init(&drive, &cfg, &port) == DDMR_DRIVE_OK) {
        ddmr_drive_boot(&drive, ddmr_drive_now(&drive));
    }
}

void board_can_rx(const ddmr_frame_t *frame_p)
{
    uint32_t now = ddmr_drive_now(&drive);

    ddmr_drive_poll(&drive, now);
    (void)ddmr_drive_rx(&drive, frame_p, now);
}

/* Board: then write the voltages to the H-bridge PWM (clamped to the supply). */
void board_period(void)
{
    int16_t u_r_mv;
    int16_t u_l_mv;

    ddmr_drive_period(&drive, ddmr_drive_now(&drive));
    ddmr_drive_voltage(&drive, &u_r_mv, &u_l_mv);
    (void)u_r_mv;
    (void)u_l_mv;
}

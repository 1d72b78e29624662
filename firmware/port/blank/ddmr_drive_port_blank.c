/* Blank port of the drive-side protocol kit (ddmr_drive.h): the board integrator's starting
 * point. It compiles as is; fill in the three board functions and call, in the contexts
 * ddmr_drive.h ("Contexts") defines:
 * - board_can_rx_isr() from the CAN receive interrupt, once per frame taken from the FIFO
 *   (it only copies the frame into the ring: no kit call);
 * - board_period_isr() from the drive's period-timer interrupt at the inner rate, at a
 *   lower priority than the CAN receive interrupt (every kit call happens here);
 * - board_drive_start() once from main before the timer starts. The main loop calls nothing
 *   of the kit. */
#include "ddmr_drive.h"

/* A compiler barrier: the ring's entry is written before its index is published, and read
 * after it is seen (on one Cortex-M core that is enough; another compiler: its barrier
 * intrinsic, e.g. CMSIS __COMPILER_BARRIER()). */
#if defined(__GNUC__)
#define BOARD_BARRIER() __asm__ volatile("" ::: "memory")
#else
#define BOARD_BARRIER()
#endif

#define BOARD_RX_RING 8u /* a power of two; room for a period's frames with margin */

static ddmr_drive_t drive;
static ddmr_frame_t rx_ring[BOARD_RX_RING];
static volatile uint32_t rx_head; /* written by the CAN receive interrupt only */
static volatile uint32_t rx_tail; /* written by the period interrupt only */
static volatile uint32_t rx_dropped; /* frames the full ring could not take */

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

/* Board: the power stage's self-test (supply in range, gate driver ready, no short). */
static int board_power_stage_ok(void)
{
    return 1;
}

/* Board: the CAN controller's state and error counters from its status register (FDCAN
 * PSR.BO / PSR.EP and ECR.TEC / ECR.REC; bxCAN ESR.BOFF / ESR.EPVF, TEC, REC). */
static uint8_t board_can_state(uint8_t *tec_p, uint8_t *rec_p)
{
    *tec_p = 0u;
    *rec_p = 0u;
    return (uint8_t)DDMR_CAN_ERROR_ACTIVE;
}

/* Board: the hardware fault causes present now (DDMR_FAULT_* hardware bits: the overcurrent
 * comparator, the temperature limit, supply under/over voltage, an encoder or internal
 * fault). Report a cause for as long as it holds: the kit latches it and refuses
 * OPERATOR_CLEAR until it is gone. */
static uint16_t board_fault_causes(void)
{
    return 0u;
}

/* Board: write the new node ID to the NVM (SET_NODE_ID, READY only) and, once written, reset
 * the MCU from the main loop: the next boot reads it into cfg.node_id. 0: stored. */
static int32_t board_store_node_id(void *ctx, uint8_t node_id)
{
    (void)ctx;
    (void)node_id;
    return -1; /* this blank board has no NVM yet */
}

/* Board: the 1 kHz tick counter (SysTick interrupt count, or a free-running timer). */
static uint32_t board_now(void *ctx)
{
    (void)ctx;
    return 0u;
}

void board_drive_start(uint32_t session);
void board_can_rx_isr(const ddmr_frame_t *frame_p);
void board_period_isr(void);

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
    cfg.self_test = 1u; /* INIT until board_power_stage_ok() (board_period_isr asks it) */
    cfg.firmware_version = 0x0100u; /* Board: this firmware's version (DriveIdentity), 1.0 */
    cfg.hardware_revision = 0u;     /* Board: the board's revision */
    cfg.counts_per_rev = 65536u;    /* Board: encoder counts per wheel revolution (DriveConstants) */
    cfg.supply_mv = 24000u;         /* Board: the H-bridge supply [mV] */
    port.send = board_send;
    port.read_encoders = board_read_encoders;
    port.advance = NULL;
    port.now = board_now;
    port.store_node_id = board_store_node_id;
    port.ctx = NULL;
    if (ddmr_drive_init(&drive, &cfg, &port) == DDMR_DRIVE_OK) {
        ddmr_drive_boot(&drive, ddmr_drive_now(&drive));
    }
}

/* CAN receive interrupt: one frame into the ring, nothing else. */
void board_can_rx_isr(const ddmr_frame_t *frame_p)
{
    uint32_t head = rx_head;

    if ((uint32_t)(head - rx_tail) >= BOARD_RX_RING) {
        rx_dropped = rx_dropped + 1u; /* the receive checks then see a counter skip */
        return;
    }
    rx_ring[head & (BOARD_RX_RING - 1u)] = *frame_p;
    BOARD_BARRIER();
    rx_head = head + 1u;
}

/* Period-timer interrupt, every inner period: the frames received since the last period,
 * housekeeping, the period, then the voltages to the H-bridge PWM (clamped to the supply). */
void board_period_isr(void)
{
    uint32_t now = ddmr_drive_now(&drive);
    uint32_t tail = rx_tail;
    uint8_t tec;
    uint8_t rec;
    uint8_t can_state = board_can_state(&tec, &rec);
    int16_t u_r_mv;
    int16_t u_l_mv;

    if ((drive.state == (uint8_t)DDMR_DRIVE_INIT) && (board_power_stage_ok() != 0)) {
        ddmr_drive_power_ok(&drive, now);
    }
    ddmr_drive_can_status(&drive, can_state, tec, rec, now);
    (void)ddmr_drive_board_faults(&drive, board_fault_causes(), now);

    while (tail != rx_head) {
        ddmr_frame_t frame;

        BOARD_BARRIER();
        frame = rx_ring[tail & (BOARD_RX_RING - 1u)];
        BOARD_BARRIER();
        tail = tail + 1u;
        rx_tail = tail;
        (void)ddmr_drive_rx(&drive, &frame, now);
    }
    ddmr_drive_poll(&drive, now);
    ddmr_drive_period(&drive, now);
    ddmr_drive_voltage(&drive, &u_r_mv, &u_l_mv);
    (void)u_r_mv; /* Board: write u_r_mv / u_l_mv to the PWM compare registers */
    (void)u_l_mv;
}

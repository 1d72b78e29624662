/* Blank port of the drive-side protocol kit (ddmr_drive.h): the board integrator's starting
 * point. It compiles as is; fill in the three board functions and call, in the contexts
 * ddmr_drive.h ("Contexts") defines:
 * - board_can_rx_isr() from the CAN receive interrupt, once per frame taken from the FIFO
 *   (it only copies the frame into the ring: no kit call);
 * - board_period_isr() from the drive's period-timer interrupt at the inner rate, at a
 *   lower priority than the CAN receive interrupt (every kit call happens here);
 * - board_drive_start() once from main before the timer starts. The main loop calls nothing
 *   of the kit; it reads the kit's figures only through board_drive_snapshot(), a copy taken
 *   in a critical section (board_irq_save / board_irq_restore).
 *
 * Interrupt model (the one the kit needs; ddmr_drive.h "Contexts"): CAN receive above the
 * period timer, the period timer never re-entered. The ring needs no lock: one producer (the
 * CAN receive interrupt writes rx_head), one consumer (the period interrupt writes rx_tail),
 * each index one aligned 32-bit word, so every read of it is atomic. A lock is needed only
 * where a lower context reads several words the period interrupt writes: the main loop's
 * snapshot. */
#include "ddmr_drive.h"

/* A compiler barrier: the ring's entry is written before its index is published, and read
 * after it is seen (on one Cortex-M core, whose own accesses are seen in program order, that
 * is enough). Another compiler: give its barrier intrinsic here (CMSIS
 * __COMPILER_BARRIER()); without one the ring is unsafe, so the build stops. */
#if defined(__GNUC__)
#define BOARD_BARRIER() __asm__ volatile("" ::: "memory")
#else
#error "BOARD_BARRIER: give this compiler's compiler barrier (CMSIS __COMPILER_BARRIER())"
#endif

/* Critical sections: every interrupt masked between board_irq_save() and
 * board_irq_restore(saved), nestable (the restore puts back the mask as it was, so a section
 * inside another, or inside a handler that already masked, does not unmask early). Keep them
 * to a few loads and stores: the CAN receive interrupt waits meanwhile, and the hardware FIFO
 * (2 or 3 frames) must not overflow.
 *
 * Cortex-M (ARMv6-M, ARMv7-M, ARMv8-M: __ARM_ARCH_PROFILE 'M'): PRIMASK saved, then set with
 * CPSID i (masks every configurable-priority interrupt; NMI and HardFault still run), and
 * written back as saved. CPSID i takes effect at once on these cores, no ISB needed
 * (ARMv7-M ARM B5.2.1; ARM's "Cortex-M programming guide to memory barriers" 4.7). The
 * "memory" clobber keeps the compiler from moving the section's loads and stores across it.
 * To mask only the period timer and leave the CAN lines running, use BASEPRI_MAX at the
 * timer's priority instead (ARMv7-M and up; ../stm32f405/board_stm32f405.c board_mask_tick).
 *
 * A hosted build (the kit's host tests, a simulator on a PC) has no interrupts of this
 * port: the two functions do nothing there, said once here. Any other target: the build
 * stops until its integrator writes the two (its interrupt-mask register, or a mutex held
 * by the period thread). */
#if defined(__GNUC__) && defined(__ARM_ARCH) && defined(__ARM_ARCH_PROFILE) && (__ARM_ARCH_PROFILE == 'M')
static inline uint32_t board_irq_save(void)
{
    uint32_t primask;

    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

static inline void board_irq_restore(uint32_t primask)
{
    __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}
#elif defined(__STDC_HOSTED__) && (__STDC_HOSTED__ == 1) && !defined(__ARM_ARCH)
static inline uint32_t board_irq_save(void)
{
    return 0u; /* hosted: no interrupt of this port to mask */
}

static inline void board_irq_restore(uint32_t primask)
{
    (void)primask;
}
#else
#error "board_irq_save / board_irq_restore: write this target's critical section (interrupt mask save, set, restore)"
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

/* What the main loop may see of the drive (a status LED, a debug console): a copy. */
typedef struct {
    uint8_t state;        /* ddmr_drive_state_t */
    uint16_t fault_flags; /* DDMR_FAULT_* latched */
    int16_t u_r_mv;       /* the voltages held now */
    int16_t u_l_mv;
    uint32_t rx_dropped;  /* frames the full ring could not take */
} board_drive_view_t;

void board_drive_start(uint32_t session);
void board_can_rx_isr(const ddmr_frame_t *frame_p);
void board_period_isr(void);
void board_drive_snapshot(board_drive_view_t *view_p);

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

/* Main loop: a consistent copy of the drive's figures. The period interrupt writes them
 * together (a state change and its fault flags, both voltages), so they are read with every
 * interrupt masked: no period can run between two of the loads. The kit itself is still
 * called from the period interrupt only. */
void board_drive_snapshot(board_drive_view_t *view_p)
{
    uint32_t saved = board_irq_save();

    view_p->state = drive.state;
    view_p->fault_flags = drive.fault_flags;
    view_p->u_r_mv = drive.u_r_mv;
    view_p->u_l_mv = drive.u_l_mv;
    view_p->rx_dropped = rx_dropped;
    board_irq_restore(saved);
}

/* qemu_sim.c - the CAN driver of the QEMU build (board_can.h), in place of can_bxcan.c:
 * QEMU 7.2's netduinoplus2 (the STM32F405 SoC) models the Cortex-M4, its NVIC and TIM2-5,
 * but not RCC, the flash interface, GPIO, IWDG or bxCAN (reads 0, writes ignored). So the bus
 * is simulated here and a drive is put on it: the project's drive-side kit (ddmr_drive.c),
 * ticking at 1 kHz in TIM3's interrupt (priority 0), its frames delivered through the
 * controller's own CAN1_RX0 interrupt (pended in the NVIC) and the controller's through its
 * own transmit queue and CAN1_TX interrupt. Everything above the driver (board_stm32f405.c,
 * ctrl_app.c, the controller, the exported protocol C) is the image's code, unchanged.
 *
 * The run: F405_QEMU_TICKS controller ticks, then one line on semihosting and exit 0:
 *   f405 ticks T steps S outer O catchup C fb F cmds M holds H safe_stops P fb_timeouts X
 *   overruns V feeds W drive_state D enabled E ctrl_state Q rx_rejected R rx_dropped Y
 *   init_err 0xB cycles_max Z stack K drive_faults G hook_calls N hook_inner_max I
 *   hook_outer_max U
 * (stack: the deepest use of the painted stack, bytes; cycles_max and hook_*_max: the DWT
 * figures, 0 here as QEMU models no DWT; hook_calls: fm_tick calls the hook measured, one
 * per step). The drive drops its feedback for
 * F405_QEMU_OUTAGE periods from drive tick F405_QEMU_OUTAGE_AT (HOLD, SAFE_STOP, catch-up).
 * Variants: F405_QEMU_BUSY_AT=N keeps tick N busy past its period (an overrun);
 * F405_QEMU_HANG_AT=N hangs tick N: the TIM3 observer then reports "hang tick N feeds W"
 * once 20 drive periods pass without a feed and exits 3 (an IWDG would reset the part). A
 * fault: "fault" and exit 4.
 */
#include <stddef.h>
#include <stdint.h>

#include "board_can.h"
#include "ctrl_app.h"
#include "ctrl_board.h"
#include "ddmr_drive.h"
#include "semihost.h"
#include "stm32f405_regs.h"

#ifndef F405_QEMU_TICKS
#define F405_QEMU_TICKS 3000u
#endif
#ifndef F405_QEMU_OUTAGE_AT
#define F405_QEMU_OUTAGE_AT 1500u
#endif
#ifndef F405_QEMU_OUTAGE
#define F405_QEMU_OUTAGE 40u
#endif
#ifndef F405_QEMU_BUSY_AT
#define F405_QEMU_BUSY_AT 0u
#endif
#ifndef F405_QEMU_HANG_AT
#define F405_QEMU_HANG_AT 0u
#endif

#define SIM_DRIVE_SESSION 0x5A000101u
#define Q 32u /* a power of two */
#define PAINT 0xDEADBEEFu

void CAN1_TX_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);
void TIM3_IRQHandler(void);

extern uint32_t _end_ram_used;
extern uint32_t _estack;

typedef struct {
    board_frame_t f[Q];
    volatile uint32_t head;
    volatile uint32_t tail;
} queue_t;

static queue_t txq;   /* the controller's transmit queue: the tick -> CAN1_TX */
static queue_t c2d;   /* on the wire to the drive: CAN1_TX -> TIM3 */
static queue_t d2c;   /* on the wire to the controller: TIM3 -> CAN1_RX0 */
static volatile uint32_t flush_req;
static ddmr_drive_t drive;
static volatile uint32_t drive_tick;
static uint32_t enc_r;
static uint32_t enc_l;
static uint32_t last_feeds;
static uint32_t last_feed_tick;

static int put(queue_t *q_p, const board_frame_t *f_p)
{
    uint32_t head = q_p->head;

    if ((uint32_t)(head - q_p->tail) >= Q) {
        return 0;
    }
    q_p->f[head & (Q - 1u)] = *f_p;
    BOARD_BARRIER();
    q_p->head = head + 1u;
    return 1;
}

static int get(queue_t *q_p, board_frame_t *f_p)
{
    uint32_t tail = q_p->tail;

    if (tail == q_p->head) {
        return 0;
    }
    BOARD_BARRIER();
    *f_p = q_p->f[tail & (Q - 1u)];
    BOARD_BARRIER();
    q_p->tail = tail + 1u;
    return 1;
}

static void pend(uint32_t irq)
{
    NVIC_ISPR(irq / 32u) = 1u << (irq % 32u);
}

/* --- the drive (the kit on the simulated bus) ------------------------------------------ */

static int32_t drive_send(void *ctx, const ddmr_frame_t *frame_p)
{
    board_frame_t f;
    uint32_t i;
    uint32_t t = drive_tick;

    (void)ctx;
    if (((frame_p->id & 0x1Fu) == DDMR_CMD_ENCODER_FEEDBACK) && (t >= F405_QEMU_OUTAGE_AT) &&
        (t < F405_QEMU_OUTAGE_AT + F405_QEMU_OUTAGE)) {
        return DDMR_PORT_SEND_OK; /* lost on the wire */
    }
    f.id = (uint16_t)frame_p->id;
    f.dlc = frame_p->dlc;
    f.flags = 0u;
    for (i = 0u; i < 8u; i++) {
        f.data[i] = frame_p->data[i];
    }
    if (put(&d2c, &f) == 0) {
        return DDMR_PORT_SEND_FAILED;
    }
    pend(IRQ_CAN1_RX0);
    return DDMR_PORT_SEND_OK;
}

static void drive_encoders(void *ctx, uint32_t *r_p, uint32_t *l_p)
{
    (void)ctx;
    *r_p = enc_r;
    *l_p = enc_l;
}

static uint32_t drive_now(void *ctx)
{
    (void)ctx;
    return drive_tick;
}

static void drive_start(uint8_t node_id)
{
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;

    cfg.node_id = node_id;
    cfg.session = SIM_DRIVE_SESSION;
    cfg.lockstep = 0u;
    cfg.controller_lost_enabled = 1u;
    cfg.tick_hz = 1000u;
    cfg.watchdog_ticks = 50u;
    cfg.controller_lost_ticks = 500u;
    cfg.status_ticks = 100u;
    cfg.max_cmd_mv = 25200;
    cfg.self_test = 0u;
    cfg.firmware_version = 0x0100u;
    cfg.hardware_revision = 1u;
    cfg.counts_per_rev = 65536u;
    cfg.supply_mv = 24000u;
    port.send = drive_send;
    port.read_encoders = drive_encoders;
    port.advance = NULL;
    port.now = drive_now;
    port.store_node_id = NULL;
    port.ctx = NULL;
    if (ddmr_drive_init(&drive, &cfg, &port) == DDMR_DRIVE_OK) {
        ddmr_drive_boot(&drive, drive_tick);
    }
}

/* The observer of the hang variant: 20 drive periods without a feed after the start. */
static void observe(void)
{
    uint32_t feeds = board_watchdog_feeds();

    if (feeds != last_feeds) {
        last_feeds = feeds;
        last_feed_tick = drive_tick;
    } else if ((feeds > 0u) && ((uint32_t)(drive_tick - last_feed_tick) > 20u)) {
        sh_write0("hang tick ");
        sh_write_u32(board_tick());
        sh_write0(" feeds ");
        sh_write_u32(feeds);
        sh_write0("\n");
        sh_exit(3);
    } else {
        /* fed within the last periods, or not started */
    }
}

/* The drive's period, in the kit's order (ddmr_drive.h "Contexts"), then a crude plant. */
void TIM3_IRQHandler(void)
{
    board_frame_t f;
    int16_t u_r;
    int16_t u_l;

    TIM_SR(TIM3_BASE) = ~TIM_SR_UIF;
    drive_tick = drive_tick + 1u;
    ddmr_drive_can_status(&drive, DDMR_CAN_ERROR_ACTIVE, 0u, 0u, drive_tick);
    (void)ddmr_drive_board_faults(&drive, 0u, drive_tick);
    while (get(&c2d, &f) != 0) {
        ddmr_frame_t df;
        uint32_t i;

        df.id = f.id;
        df.dlc = f.dlc;
        df.flags = 0u;
        for (i = 0u; i < 8u; i++) {
            df.data[i] = f.data[i];
        }
        (void)ddmr_drive_rx(&drive, &df, drive_tick);
    }
    ddmr_drive_poll(&drive, drive_tick);
    ddmr_drive_period(&drive, drive_tick);
    ddmr_drive_voltage(&drive, &u_r, &u_l);
    enc_r = enc_r + (uint32_t)((int32_t)u_r / 256);
    enc_l = enc_l + (uint32_t)((int32_t)u_l / 256);
    observe();
}

/* --- the controller's CAN driver on the simulated bus ---------------------------------- */

uint32_t board_can_init(uint8_t node_id)
{
    uint32_t sp;
    uint32_t *p;

    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (p = &_end_ram_used; (uintptr_t)p < (uintptr_t)(sp - 64u); p++) {
        *p = PAINT;
    }
    drive_start(node_id);
    RCC_APB1ENR |= RCC_APB1ENR_TIM3EN;
    TIM_PSC(TIM3_BASE) = 83u;
    TIM_ARR(TIM3_BASE) = 999u;
    TIM_CR1(TIM3_BASE) = TIM_CR1_URS;
    TIM_EGR(TIM3_BASE) = TIM_EGR_UG;
    TIM_SR(TIM3_BASE) = 0u;
    TIM_DIER(TIM3_BASE) = TIM_DIER_UIE;
    NVIC_IPR_BYTE(IRQ_TIM3) = NVIC_PRIO(0u);
    NVIC_ISER(IRQ_TIM3 / 32u) = 1u << (IRQ_TIM3 % 32u);
    TIM_CR1(TIM3_BASE) |= TIM_CR1_CEN;
    return 0u;
}

int32_t board_can_send(const board_frame_t *frame_p)
{
    if (put(&txq, frame_p) == 0) {
        return BOARD_SEND_FAILED;
    }
    pend(IRQ_CAN1_TX);
    return BOARD_SEND_OK;
}

void board_can_flush(void)
{
    flush_req = 1u;
    pend(IRQ_CAN1_TX);
}

uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p)
{
    *tec_p = 0u;
    *rec_p = 0u;
    return (uint8_t)BOARD_CAN_ERROR_ACTIVE;
}

void CAN1_TX_IRQHandler(void)
{
    board_frame_t f;

    if (flush_req != 0u) {
        flush_req = 0u;
        while (get(&txq, &f) != 0) {
        }
        return;
    }
    while (get(&txq, &f) != 0) {
        (void)put(&c2d, &f); /* a full wire queue: the frame is lost, as on a busy bus */
    }
}

void CAN1_RX0_IRQHandler(void)
{
    board_frame_t f;

    while (get(&d2c, &f) != 0) {
        ctrl_app_can_rx(&f);
    }
}

void board_can_stop(void)
{
    TIM_DIER(TIM3_BASE) = 0u;
}

/* --- the run --------------------------------------------------------------------------- */

void sim_tick_hook(uint32_t tick)
{
    if ((F405_QEMU_HANG_AT != 0u) && (tick == F405_QEMU_HANG_AT)) {
        for (;;) {
            /* a stuck tick: no feed from here on */
        }
    }
    if ((F405_QEMU_BUSY_AT != 0u) && (tick == F405_QEMU_BUSY_AT)) {
        TIM_SR(TIM2_BASE) = ~TIM_SR_UIF;
        (void)board_wait(&TIM_SR(TIM2_BASE), TIM_SR_UIF, TIM_SR_UIF, 100000000u);
    }
}

static void field(const char *name, uint32_t v)
{
    sh_write0(" ");
    sh_write0(name);
    sh_write0(" ");
    sh_write_u32(v);
}

static uint32_t stack_used(void)
{
    const uint32_t *p = &_end_ram_used;

    while (((uintptr_t)p < (uintptr_t)&_estack) && (*p == PAINT)) {
        p++;
    }
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

int sim_idle(void)
{
    ctrl_app_stats_t s;
    static const char hex[] = "0123456789abcdef";
    char err[3];
    uint32_t e = board_init_status();

    ctrl_app_snapshot(&s);
    if (s.ticks < F405_QEMU_TICKS) {
        __asm__ volatile("wfi");
        return BOARD_RUN;
    }
    __asm__ volatile("cpsid i" ::: "memory");
    sh_write0("f405");
    field("ticks", s.ticks);
    field("steps", s.steps);
    field("outer", s.outer_steps);
    field("catchup", s.catch_up_steps);
    field("fb", s.fb_accepted);
    field("cmds", s.cmds_sent);
    field("holds", s.holds);
    field("safe_stops", s.safe_stops);
    field("fb_timeouts", s.fb_timeouts);
    field("overruns", s.overruns);
    field("feeds", board_watchdog_feeds());
    field("drive_state", (uint32_t)(int32_t)s.drive_state);
    field("enabled", s.enabled);
    field("ctrl_state", s.ctrl_state);
    field("rx_rejected", s.rx_rejected);
    field("rx_dropped", s.rx_dropped);
    err[0] = hex[(e >> 4) & 0xFu];
    err[1] = hex[e & 0xFu];
    err[2] = '\0';
    sh_write0(" init_err 0x");
    sh_write0(err);
    field("cycles_max", s.tick_cycles_max);
    field("stack", stack_used());
    field("drive_faults", s.drive_faults);
    field("hook_calls", ctrl_cycles.count);
    field("hook_inner_max", ctrl_cycles.inner_max);
    field("hook_outer_max", ctrl_cycles.outer_max);
    sh_write0("\n");
    sh_exit(0);
    return 0;
}

void sim_fault(void)
{
    sh_write0("fault\n");
    sh_exit(4);
}

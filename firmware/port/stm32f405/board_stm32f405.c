/* board_stm32f405.c - the STM32F405 hardware layer of the controller port (ctrl_board.h):
 * register level, RM0090 and PM0214, no ST HAL, no CMSIS.
 *
 *   clocks  HSE 8 MHz -> PLL (M 8, N 336, P 2, Q 7): SYSCLK = HCLK 168 MHz, APB1 /4 = 42 MHz
 *           (bxCAN; its timers x2 = 84 MHz), APB2 /2 = 84 MHz; regulator scale 1, 5 flash
 *           wait states, prefetch and caches on; the clock security system on (an HSE loss
 *           is an NMI: board_fault_stop). Every ready-flag wait is bounded (BOARD_WAIT_POLLS)
 *           and a timeout is a BOARD_E_* bit: the part then stays silent (main does not start
 *           the tick); the QEMU build, where RCC reads 0, goes on and reports the bits.
 *   TIM2    1 kHz update interrupt (PSC 83, ARR 999 on 84 MHz), priority 2: the tick. The
 *           update flag is cleared on entry; set again when the tick returns, the tick
 *           outlasted its period: board_overruns() + 1.
 *   IWDG    LSI 32 kHz / 4, reload 40: 5 ms nominal (3.4 to 9.4 ms over the LSI's 17-47 kHz),
 *           frozen while a debugger halts the core; reloaded only by board_watchdog_feed(),
 *           which the app calls as the last statement of a completed tick.
 *   DWT     CYCCNT running (board_cycles: the measurement hook).
 *   PB12    drive-enable output (push-pull, high once running, low on a fault; an example
 *           pin: wire it to the drive's enable / STO input where the hardware has one).
 *   flash   sectors 10 and 11 (128 KB each): the session counter (board_session).
 *   faults  HardFault, NMI, MemManage, BusFault, UsageFault and every unused vector:
 *           board_fault_stop().
 */
#include <stddef.h>
#include <stdint.h>

#include "board_can.h"
#include "ctrl_board.h"
#include "stm32f405_regs.h"

#ifndef BOARD_NODE_ID
#define BOARD_NODE_ID 1u /* the drive's node ID this controller talks to (build-time) */
#endif

#define PRIO_CAN 1u
#define PRIO_TICK 2u
#define TICK_PSC 83u  /* 84 MHz / 84 = 1 MHz */
#define TICK_ARR 999u /* 1 MHz / 1000 = 1 kHz */
#define IWDG_PR_DIV4 0u
#define IWDG_RELOAD 39u /* 40 counts of LSI / 4: 5 ms at 32 kHz */
#define DRIVE_ENABLE_PIN 12u

/* The session log: two 128 KB sectors (10, 11) above the image (the linker script keeps them
 * out of FLASH), slots of two words (session, ~session). */
#define NVM_SECTOR0 10u
#define NVM_BASE 0x080C0000u
#define NVM_SECTOR_BYTES 0x20000u
#define NVM_SECTORS 2u
#define NVM_SLOTS (NVM_SECTOR_BYTES / 8u)
#define NVM_ERASED 0xFFFFFFFFu
#define FLASH_ERASE_POLLS 400000000u /* a 128 KB sector erase takes up to 2 s (RM0090, x32) */

static volatile uint32_t tick_count;
static volatile uint32_t overrun_count;
static volatile uint32_t feed_count;
static uint32_t init_status;

/* What the last fault left (not zeroed at reset: .noinit), for the next boot to report. */
typedef struct {
    uint32_t magic;
    uint32_t cfsr;
    uint32_t hfsr;
    uint32_t bfar;
    uint32_t icsr;
} fault_record_t;
#define FAULT_MAGIC 0xFA017u
__attribute__((section(".noinit"))) static volatile fault_record_t fault_record;

void TIM2_IRQHandler(void);
#if defined(F405_QEMU)
void sim_tick_hook(uint32_t tick); /* qemu_sim.c: the test variants' hang / overrun */
int sim_idle(void);                /* qemu_sim.c: the end of the QEMU run */
void sim_fault(void);              /* qemu_sim.c: a fault ends the QEMU run */
#endif
void HardFault_Handler(void);
void NMI_Handler(void);

int board_wait(volatile uint32_t *reg_p, uint32_t mask, uint32_t want, uint32_t limit)
{
    uint32_t i;

    for (i = 0u; i < limit; i++) {
        if ((*reg_p & mask) == want) {
            return 1;
        }
    }
    return 0;
}

static uint32_t clocks_init(void)
{
    uint32_t err = 0u;

    RCC_APB1ENR |= RCC_APB1ENR_PWREN;
    PWR_CR |= PWR_CR_VOS;
    RCC_CR |= RCC_CR_HSEON;
    if (board_wait(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, BOARD_WAIT_POLLS) == 0) {
        err |= BOARD_E_HSE;
    }
    RCC_PLLCFGR = (8u << RCC_PLLCFGR_PLLM_SHIFT) | (336u << RCC_PLLCFGR_PLLN_SHIFT) |
                  (0u << RCC_PLLCFGR_PLLP_SHIFT) | RCC_PLLCFGR_PLLSRC_HSE | (7u << RCC_PLLCFGR_PLLQ_SHIFT);
    RCC_CR |= RCC_CR_PLLON;
    if (board_wait(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, BOARD_WAIT_POLLS) == 0) {
        err |= BOARD_E_PLL;
    }
    /* the wait states before the faster clock */
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    if ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != FLASH_ACR_LATENCY_5WS) {
        err |= BOARD_E_FLASH;
    }
    RCC_CFGR = (RCC_CFGR & ~RCC_CFGR_PRE_MASK) | RCC_CFGR_HPRE_DIV1 | RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2;
    if ((err & (BOARD_E_HSE | BOARD_E_PLL | BOARD_E_FLASH)) == 0u) {
        RCC_CFGR = (RCC_CFGR & ~RCC_CFGR_SW_MASK) | RCC_CFGR_SW_PLL;
        if (board_wait(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, BOARD_WAIT_POLLS) == 0) {
            err |= BOARD_E_SWS;
        }
        RCC_CR |= RCC_CR_CSSON; /* an HSE failure from here on: NMI, board_fault_stop */
    }
    return err;
}

uint32_t board_init(void)
{
    uint32_t err = clocks_init();

    DEMCR |= DEMCR_TRCENA;
    DWT_LAR = DWT_LAR_KEY;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;
    DBGMCU_APB1_FZ |= DBGMCU_APB1_FZ_IWDG_STOP;

    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOBEN;
    GPIO_BSRR(GPIOB_BASE) = 1u << (DRIVE_ENABLE_PIN + 16u); /* low */
    GPIO_MODER(GPIOB_BASE) = (GPIO_MODER(GPIOB_BASE) & ~(3u << (2u * DRIVE_ENABLE_PIN))) |
                             (GPIO_MODE_OUTPUT << (2u * DRIVE_ENABLE_PIN));

    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN;
    TIM_PSC(TIM2_BASE) = TICK_PSC;
    TIM_ARR(TIM2_BASE) = TICK_ARR;
    TIM_CR1(TIM2_BASE) = TIM_CR1_URS;
    TIM_EGR(TIM2_BASE) = TIM_EGR_UG; /* load PSC now (URS: no interrupt for it) */
    TIM_SR(TIM2_BASE) = 0u;
    TIM_DIER(TIM2_BASE) = TIM_DIER_UIE;

    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_PRIGROUP_4_0;
    NVIC_IPR_BYTE(IRQ_CAN1_TX) = NVIC_PRIO(PRIO_CAN);
    NVIC_IPR_BYTE(IRQ_CAN1_RX0) = NVIC_PRIO(PRIO_CAN);
    NVIC_IPR_BYTE(IRQ_TIM2) = NVIC_PRIO(PRIO_TICK);

    init_status = err | board_can_init((uint8_t)BOARD_NODE_ID);
    return init_status;
}

uint32_t board_init_status(void)
{
    return init_status;
}

uint8_t board_node_id(void)
{
    return (uint8_t)BOARD_NODE_ID;
}

/* --- the session counter in flash (RM0090 "Flash program and erase operations") -------- */

static volatile uint32_t *nvm_slot(uint32_t sector, uint32_t slot)
{
    return (volatile uint32_t *)(uintptr_t)(NVM_BASE + sector * NVM_SECTOR_BYTES + slot * 8u);
}

static void flash_erase_sector(uint32_t sector)
{
    (void)board_wait(&FLASH_SR, FLASH_SR_BSY, 0u, FLASH_ERASE_POLLS);
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;
    FLASH_CR = FLASH_CR_PSIZE_X32 | FLASH_CR_SER | ((NVM_SECTOR0 + sector) << FLASH_CR_SNB_SHIFT);
    FLASH_CR |= FLASH_CR_STRT;
    (void)board_wait(&FLASH_SR, FLASH_SR_BSY, 0u, FLASH_ERASE_POLLS);
    FLASH_CR &= ~(FLASH_CR_SER | FLASH_CR_SNB_MASK);
}

/* Word programming (PSIZE x32, 2.7-3.6 V): the session word, then its complement. */
static void flash_program(volatile uint32_t *dst_p, uint32_t lo, uint32_t hi)
{
    (void)board_wait(&FLASH_SR, FLASH_SR_BSY, 0u, BOARD_WAIT_POLLS);
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;
    FLASH_CR = (FLASH_CR & ~FLASH_CR_PSIZE_MASK) | FLASH_CR_PSIZE_X32 | FLASH_CR_PG;
    dst_p[0] = lo;
    (void)board_wait(&FLASH_SR, FLASH_SR_BSY, 0u, BOARD_WAIT_POLLS);
    dst_p[1] = hi;
    (void)board_wait(&FLASH_SR, FLASH_SR_BSY, 0u, BOARD_WAIT_POLLS);
    FLASH_CR &= ~FLASH_CR_PG;
}

/* The greatest valid slot over both sectors + 1, written to the next free slot after it (in
 * that sector, else at the start of the other one, erased first: it holds only older
 * sessions). A power cut at any step leaves the greatest session so far readable, so a later
 * boot's is still greater; a half-programmed slot fails (s, ~s) and is skipped. Runs before
 * the IWDG starts (an erase takes up to 2 s). */
uint32_t board_session(void)
{
    uint32_t best = 0u;
    uint32_t best_sector = 0u;
    uint32_t best_slot = 0u;
    uint32_t sector;
    uint32_t slot;
    uint32_t session;
    volatile uint32_t *dst_p = NULL;

    for (sector = 0u; sector < NVM_SECTORS; sector++) {
        for (slot = 0u; slot < NVM_SLOTS; slot++) {
            volatile uint32_t *s_p = nvm_slot(sector, slot);
            uint32_t lo = s_p[0];
            uint32_t hi = s_p[1];

            if ((hi == ~lo) && (lo >= best) && (lo != NVM_ERASED)) {
                best = lo;
                best_sector = sector;
                best_slot = slot;
            }
        }
    }
    session = best + 1u;
    if (session == 0u) {
        session = 1u; /* 2^32 - 1 boots: the protocol's limit */
    }
    for (slot = (best == 0u) ? 0u : best_slot + 1u; slot < NVM_SLOTS; slot++) {
        volatile uint32_t *s_p = nvm_slot(best_sector, slot);

        if ((s_p[0] == NVM_ERASED) && (s_p[1] == NVM_ERASED)) {
            dst_p = s_p;
            break;
        }
    }
    FLASH_KEYR = FLASH_KEY1;
    FLASH_KEYR = FLASH_KEY2;
    if (dst_p == NULL) {
        flash_erase_sector(1u - best_sector);
        dst_p = nvm_slot(1u - best_sector, 0u);
    }
    flash_program(dst_p, session, ~session);
    FLASH_CR |= FLASH_CR_LOCK;
    return session;
}

/* --- the tick -------------------------------------------------------------------------- */

uint32_t board_tick(void)
{
    return tick_count;
}

uint32_t board_overruns(void)
{
    return overrun_count;
}

uint32_t board_cycles(void)
{
    return DWT_CYCCNT;
}


void TIM2_IRQHandler(void)
{
    TIM_SR(TIM2_BASE) = ~TIM_SR_UIF; /* rc_w0: clears the update flag only */
    tick_count = tick_count + 1u;
#if defined(F405_QEMU)
    sim_tick_hook(tick_count);
#endif
    ctrl_app_tick();
    if ((TIM_SR(TIM2_BASE) & TIM_SR_UIF) != 0u) {
        overrun_count = overrun_count + 1u; /* the next period began before this tick ended */
    }
}

void board_watchdog_feed(void)
{
    IWDG_KR = IWDG_KEY_RELOAD;
    feed_count = feed_count + 1u;
}

uint32_t board_watchdog_feeds(void)
{
    return feed_count;
}

static uint32_t iwdg_start(void)
{
    RCC_CSR |= RCC_CSR_LSION; /* the IWDG starts the LSI itself; explicit for clarity */
    IWDG_KR = IWDG_KEY_ENABLE;
    IWDG_PR = IWDG_PR_DIV4;
    IWDG_RLR = IWDG_RELOAD;
    if (board_wait(&IWDG_SR, IWDG_SR_PVU | IWDG_SR_RVU, 0u, BOARD_WAIT_POLLS) == 0) {
        return BOARD_E_IWDG;
    }
    IWDG_KR = IWDG_KEY_RELOAD;
    IWDG_KR = IWDG_KEY_START;
    return 0u;
}

void board_start(void)
{
    init_status |= iwdg_start();
    GPIO_BSRR(GPIOB_BASE) = 1u << DRIVE_ENABLE_PIN;
    NVIC_ISER(IRQ_CAN1_TX / 32u) = 1u << (IRQ_CAN1_TX % 32u);
    NVIC_ISER(IRQ_CAN1_RX0 / 32u) = 1u << (IRQ_CAN1_RX0 % 32u);
    NVIC_ISER(IRQ_TIM2 / 32u) = 1u << (IRQ_TIM2 % 32u);
    TIM_CR1(TIM2_BASE) |= TIM_CR1_CEN;
}

uint32_t board_mask_tick(void)
{
    uint32_t saved;
    uint32_t level = NVIC_PRIO(PRIO_TICK);

    __asm__ volatile("mrs %0, basepri" : "=r"(saved));
    __asm__ volatile("msr basepri_max, %0" ::"r"(level) : "memory"); /* raises only */
    return saved;
}

void board_unmask_tick(uint32_t saved)
{
    __asm__ volatile("msr basepri, %0" ::"r"(saved) : "memory");
}


int board_idle(void)
{
#if defined(F405_QEMU)
    return sim_idle();
#else
    __asm__ volatile("wfi");
    return BOARD_RUN;
#endif
}

/* --- faults ------------------------------------------------------------------------------ */

/* The controller commands the motors only over CAN, so "safe" is: nothing more goes out
 * (the drive's 50 ms command watchdog then brakes, 0 V, and the reboot's new session faults
 * it with CONTROLLER_REBOOT), the enable line low, and a reset by the IWDG. No 0 V frame is
 * sealed here: it would need the session and counter state a fault may have corrupted. */
void board_fault_stop(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    board_can_stop();
    GPIO_BSRR(GPIOB_BASE) = 1u << (DRIVE_ENABLE_PIN + 16u);
    fault_record.magic = FAULT_MAGIC;
    fault_record.cfsr = SCB_CFSR;
    fault_record.hfsr = SCB_HFSR;
    fault_record.bfar = SCB_BFAR;
    fault_record.icsr = SCB_ICSR;
#if defined(F405_QEMU)
    sim_fault();
#endif
    for (;;) {
        /* no feed: the IWDG resets the part within its timeout */
    }
}

void HardFault_Handler(void)
{
    board_fault_stop();
}

void NMI_Handler(void)
{
    board_fault_stop(); /* the clock security system: the HSE failed */
}

/* board_stm32g431.c - the STM32G431 hardware layer of the example drive port (ddmr_board.h),
 * register level (stm32g431_regs.h, RM0440).
 *
 * Part and pins (an example board; check the package's alternate-function table in the
 * datasheet, DS12589, before laying out a PCB):
 *   clock   8 MHz crystal (HSE) -> PLL 170 MHz SYSCLK = HCLK = PCLK1 = PCLK2 (range 1 boost);
 *           the crystal, not HSI16: the bit timing's oscillator tolerance at 500 kbit/s is
 *           about 0.5 %, HSI16's is 1 %
 *   FDCAN1  PA11 RX, PA12 TX (AF9), classic CAN, kernel clock PCLK1 = 170 MHz, bit timing
 *           DDMR_FDCAN_170MHZ_NBTP of the bundle's ddmr_bit_timing.h
 *   TIM1    PC0..PC3 CH1..CH4 (AF2), 20 kHz centre-aligned PWM: CH1/CH2 the right wheel's
 *           H-bridge inputs IN1/IN2, CH3/CH4 the left's (a gate driver with its own dead
 *           time and one input per half bridge); break input from COMP1
 *   TIM3    PA6/PA7 (AF2) right encoder A/B; TIM4 PB6/PB7 (AF2) left encoder A/B
 *   TIM6    the 1 kHz drive period interrupt (and the tick)
 *   COMP1   PA1 (the shunt amplifier's output) against 1/2 VREFINT: overcurrent, cuts
 *           TIM1's outputs in hardware (break) and is a fault cause
 *   PB0     over-temperature switch, active low (pull-up); PB2 gate driver ready, high
 *   flash   the last two 2 KB pages: the session counter (board_session)
 *
 * Interrupts (PM0214 priority grouping: 4 bits of pre-emption priority, no subpriority):
 *   FDCAN1_IT0 (RX FIFO 0)   priority 1: the frame into the app's ring (drive_app_can_rx)
 *   FDCAN1_IT1 (TX complete)  priority 1: the transmit queue into the TX FIFO
 *   TIM6_DAC (period)         priority 2: drive_app_period, preempted by both CAN lines
 */
#include "ddmr_board.h"
#include "ddmr_bit_timing.h"
#include "ddmr_drive.h"
#include "ddmr_e2e.h"
#include "stm32g431_regs.h"

#if DDMR_BITRATE_BPS != 500000u
#error "the example board runs its bus at 500 kbit/s: build with PROTO from `ddmr protocol export --bitrate 500000`"
#endif

#ifndef BOARD_NODE_ID
#define BOARD_NODE_ID 1u /* -DBOARD_NODE_ID=n; a board with straps reads them here */
#endif
#define BOARD_SUPPLY_MV 24000
#define BOARD_COUNTS_PER_REV 65536u /* 4 x a 16384-line encoder on the wheel shaft */
#define BOARD_TICK_HZ 1000u
#define BOARD_HSE_HZ 8000000u
#define BOARD_PWM_ARR 4250u /* 170 MHz / (2 x 4250) = 20 kHz, centre-aligned */
#define BOARD_PWM_BRAKE (BOARD_PWM_ARR + 1u) /* a compare value above ARR: the output high all period */
#define BOARD_PRIO_CAN 1u
#define BOARD_PRIO_PERIOD 2u
#define BOARD_TX_RING 8u /* a power of two: one status period sends 4 frames, the FIFO has 3 */

/* The session counter's two flash pages, above the image (the linker script keeps them out
 * of FLASH): 256 double-word slots each, a slot holds (session, ~session). */
#define NVM_PAGE0 62u
#define NVM_PAGES 2u
#define NVM_SLOTS (FLASH_PAGE_BYTES / 8u)
#define NVM_ERASED 0xFFFFFFFFu

static volatile uint32_t tick;
static ddmr_frame_t tx_ring[BOARD_TX_RING];
static volatile uint32_t tx_head; /* written by the period context only */
static volatile uint32_t tx_tail; /* written by the FDCAN1_IT1 context only */

void FDCAN1_IT0_IRQHandler(void);
void FDCAN1_IT1_IRQHandler(void);
void TIM6_DAC_IRQHandler(void);
void board_fault_stop(void);

static void nvic_enable(uint32_t irq, uint32_t prio)
{
    NVIC_IPR_BYTE(irq) = (uint8_t)(prio << (8u - NVIC_PRIO_BITS));
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

static void gpio_mode(uint32_t base, uint32_t pin, uint32_t mode)
{
    GPIO_MODER(base) = (GPIO_MODER(base) & ~(3u << (2u * pin))) | (mode << (2u * pin));
}

static void gpio_af(uint32_t base, uint32_t pin, uint32_t af)
{
    if (pin < 8u) {
        GPIO_AFRL(base) = (GPIO_AFRL(base) & ~(0xFu << (4u * pin))) | (af << (4u * pin));
    } else {
        GPIO_AFRH(base) = (GPIO_AFRH(base) & ~(0xFu << (4u * (pin - 8u)))) | (af << (4u * (pin - 8u)));
    }
    gpio_mode(base, pin, GPIO_MODE_AF);
}

static void gpio_pull_up(uint32_t base, uint32_t pin)
{
    GPIO_PUPDR(base) = (GPIO_PUPDR(base) & ~(3u << (2u * pin))) | (GPIO_PULL_UP << (2u * pin));
}

/* RM0440 RCC "Clock configuration" and PWR "Dynamic voltage scaling management": range 1
 * boost before 150 MHz, 4 wait states, HCLK / 2 across the switch to the PLL, then / 1
 * after at least 1 us. */
static void clock_init(void)
{
    uint32_t i;

    RCC_APB1ENR1 |= RCC_APB1ENR1_PWREN;
    PWR_CR5 &= ~PWR_CR5_R1MODE;
    FLASH_ACR = (FLASH_ACR & ~FLASH_ACR_LATENCY_MASK) | FLASH_ACR_LATENCY_4WS | FLASH_ACR_PRFTEN |
                FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    while ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != FLASH_ACR_LATENCY_4WS) {
    }
    RCC_CR |= RCC_CR_HSEON;
    while ((RCC_CR & RCC_CR_HSERDY) == 0u) {
    }
    /* 8 MHz / M 2 = 4 MHz x N 85 = 340 MHz VCO / R 2 = 170 MHz */
    RCC_PLLCFGR = RCC_PLLCFGR_PLLSRC_HSE | ((2u - 1u) << RCC_PLLCFGR_PLLM_SHIFT) |
                  (85u << RCC_PLLCFGR_PLLN_SHIFT) | (0u << RCC_PLLCFGR_PLLR_SHIFT) | RCC_PLLCFGR_PLLREN;
    RCC_CR |= RCC_CR_PLLON;
    while ((RCC_CR & RCC_CR_PLLRDY) == 0u) {
    }
    RCC_CFGR = (RCC_CFGR & ~RCC_CFGR_HPRE_MASK) | RCC_CFGR_HPRE_DIV2;
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) {
    }
    for (i = 0u; i < 200u; i++) { /* > 1 us at 85 MHz HCLK */
        __asm__ volatile("nop");
    }
    RCC_CFGR &= ~RCC_CFGR_HPRE_MASK;
}

/* RM0440 FDCAN "Operating modes" (software initialisation with CCCR.INIT / CCE) and
 * "Acceptance filtering": classic CAN, the four IDs the controller sends to this node in
 * RX FIFO 0, every other frame rejected in hardware, transmit through the TX FIFO. */
static void fdcan_init(uint8_t node_id)
{
    volatile uint32_t *ram = (volatile uint32_t *)(uintptr_t)SRAMCAN_BASE;
    uint32_t i;

    RCC_CCIPR = (RCC_CCIPR & ~RCC_CCIPR_FDCANSEL_MASK) | RCC_CCIPR_FDCANSEL_PCLK1;
    RCC_APB1ENR1 |= RCC_APB1ENR1_FDCANEN;
    gpio_af(GPIOA_BASE, 11u, 9u);
    gpio_af(GPIOA_BASE, 12u, 9u);

    FDCAN_CCCR |= FDCAN_CCCR_INIT;
    while ((FDCAN_CCCR & FDCAN_CCCR_INIT) == 0u) {
    }
    FDCAN_CCCR |= FDCAN_CCCR_CCE;
    FDCAN_CCCR &= ~(FDCAN_CCCR_FDOE | FDCAN_CCCR_BRSE | FDCAN_CCCR_DAR);
    FDCAN_NBTP = DDMR_FDCAN_170MHZ_NBTP;

    for (i = 0u; i < SRAMCAN_BYTES / 4u; i++) { /* the message RAM is undefined at reset */
        ram[i] = 0u;
    }
    ram[(SRAMCAN_FLS / 4u) + 0u] = FDCAN_SFT_DUAL | FDCAN_SFEC_FIFO0 |
                                   (DDMR_FRAME_ID(node_id, DDMR_CMD_WHEEL_VOLTAGE_CMD) << FDCAN_SFID1_SHIFT) |
                                   DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONTROL);
    ram[(SRAMCAN_FLS / 4u) + 1u] = FDCAN_SFT_DUAL | FDCAN_SFEC_FIFO0 |
                                   (DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HEARTBEAT) << FDCAN_SFID1_SHIFT) |
                                   DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_SESSION);
    FDCAN_RXGFC = (2u << FDCAN_RXGFC_LSS_SHIFT) | FDCAN_RXGFC_ANFS_REJECT | FDCAN_RXGFC_ANFE_REJECT |
                  FDCAN_RXGFC_RRFS | FDCAN_RXGFC_RRFE;
    FDCAN_TXBC &= ~FDCAN_TXBC_TFQM;

    FDCAN_IR = FDCAN_IR_ALL;
    FDCAN_IE = FDCAN_IE_RF0NE | FDCAN_IE_RF0LE | FDCAN_IE_TCE;
    FDCAN_ILS = FDCAN_ILS_SMSG;
    FDCAN_TXBTIE = 0x7u;
    FDCAN_ILE = FDCAN_ILE_EINT0 | FDCAN_ILE_EINT1;

    FDCAN_CCCR &= ~FDCAN_CCCR_INIT;
    while ((FDCAN_CCCR & FDCAN_CCCR_INIT) != 0u) {
    }
}

/* RM0440 TIM1 "PWM mode", "Using the break function": centre-aligned PWM mode 1 on four
 * channels with preload, the outputs enabled by MOE, COMP1 on the break input (active
 * high) clears MOE in hardware within the comparator's propagation delay. */
static void pwm_init(void)
{
    uint32_t pin;

    RCC_APB2ENR |= RCC_APB2ENR_TIM1EN;
    for (pin = 0u; pin < 4u; pin++) {
        gpio_af(GPIOC_BASE, pin, 2u);
    }
    TIM_PSC(TIM1_BASE) = 0u;
    TIM_ARR(TIM1_BASE) = BOARD_PWM_ARR;
    TIM_CCMR1(TIM1_BASE) = TIM_CCMR_OC1M_PWM1 | TIM_CCMR_OC1PE | TIM_CCMR_OC2M_PWM1 | TIM_CCMR_OC2PE;
    TIM_CCMR2(TIM1_BASE) = TIM_CCMR_OC1M_PWM1 | TIM_CCMR_OC1PE | TIM_CCMR_OC2M_PWM1 | TIM_CCMR_OC2PE;
    TIM_CCR1(TIM1_BASE) = 0u;
    TIM_CCR2(TIM1_BASE) = 0u;
    TIM_CCR3(TIM1_BASE) = 0u;
    TIM_CCR4(TIM1_BASE) = 0u;
    TIM_CCER(TIM1_BASE) = TIM_CCER_CC1E | TIM_CCER_CC2E | TIM_CCER_CC3E | TIM_CCER_CC4E;
    TIM1_AF1 |= TIM1_AF1_BKCMP1E;
    TIM_BDTR(TIM1_BASE) = TIM_BDTR_BKE | TIM_BDTR_BKP;
    TIM_CR1(TIM1_BASE) = TIM_CR1_CMS_CENTER1 | TIM_CR1_ARPE;
    TIM_EGR(TIM1_BASE) = TIM_EGR_UG;
    TIM_SR(TIM1_BASE) = 0u;
    TIM_CR1(TIM1_BASE) |= TIM_CR1_CEN;
    TIM_BDTR(TIM1_BASE) |= TIM_BDTR_MOE;
}

/* RM0440 general-purpose timers "Encoder interface mode": x4 counting on TI1 and TI2 with
 * a short input filter, the full 16-bit range (the kit takes differences mod 2^16). */
static void encoder_init(uint32_t base)
{
    TIM_SMCR(base) = TIM_SMCR_SMS_ENCODER3;
    TIM_CCMR1(base) = TIM_CCMR_CC1S_TI1 | (3u << TIM_CCMR_IC1F_SHIFT) | TIM_CCMR_CC2S_TI2 |
                      (3u << TIM_CCMR_IC2F_SHIFT);
    TIM_CCER(base) = 0u;
    TIM_ARR(base) = 0xFFFFu;
    TIM_CNT(base) = 0u;
    TIM_CR1(base) = TIM_CR1_CEN;
}

/* RM0440 "Basic timers": 170 MHz / 170 = 1 MHz, / 1000 = the 1 kHz period; URS so that only
 * the overflow raises the update interrupt. Started by board_start. */
static void period_timer_init(void)
{
    RCC_APB1ENR1 |= RCC_APB1ENR1_TIM6EN;
    TIM_PSC(TIM6_BASE) = 170u - 1u;
    TIM_ARR(TIM6_BASE) = (1000000u / BOARD_TICK_HZ) - 1u;
    TIM_CR1(TIM6_BASE) = TIM_CR1_URS | TIM_CR1_ARPE;
    TIM_EGR(TIM6_BASE) = TIM_EGR_UG;
    TIM_SR(TIM6_BASE) = 0u;
    TIM_DIER(TIM6_BASE) = TIM_DIER_UIE;
}

/* RM0440 "Comparator (COMP)": PA1 (analog) against 1/2 VREFINT through the scaler. */
static void fault_inputs_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_SYSCFGEN;
    gpio_mode(GPIOA_BASE, 1u, GPIO_MODE_ANALOG);
    COMP1_CSR = COMP_CSR_INMSEL_HALF_VREFINT | COMP_CSR_INPSEL_PA1 | (2u << COMP_CSR_HYST_SHIFT) |
                COMP_CSR_BRGEN | COMP_CSR_SCALEN;
    COMP1_CSR |= COMP_CSR_EN;
    gpio_mode(GPIOB_BASE, 0u, GPIO_MODE_INPUT);
    gpio_pull_up(GPIOB_BASE, 0u);
    gpio_mode(GPIOB_BASE, 2u, GPIO_MODE_INPUT);
    gpio_pull_up(GPIOB_BASE, 2u);
}

int board_init(void)
{
    uint32_t pin;

    clock_init();
    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_PRIGROUP_4_0;
    RCC_AHB2ENR |= RCC_AHB2ENR_GPIOAEN | RCC_AHB2ENR_GPIOBEN | RCC_AHB2ENR_GPIOCEN;
    RCC_APB1ENR1 |= RCC_APB1ENR1_TIM3EN | RCC_APB1ENR1_TIM4EN;
    for (pin = 6u; pin < 8u; pin++) {
        gpio_af(GPIOA_BASE, pin, 2u); /* TIM3 CH1/CH2 */
        gpio_af(GPIOB_BASE, pin, 2u); /* TIM4 CH1/CH2 */
    }
    fault_inputs_init();
    pwm_init();
    encoder_init(TIM3_BASE);
    encoder_init(TIM4_BASE);
    period_timer_init();
    fdcan_init(board_node_id());
    return 0;
}

/* --- the session counter in flash (RM0440 FLASH "Flash program and erase operations") -- */

static volatile uint32_t *nvm_slot(uint32_t page, uint32_t slot)
{
    return (volatile uint32_t *)(uintptr_t)(FLASH_ORIGIN + (NVM_PAGE0 + page) * FLASH_PAGE_BYTES + slot * 8u);
}

static void flash_wait(void)
{
    while ((FLASH_SR & FLASH_SR_BSY) != 0u) {
    }
}

static void flash_erase_page(uint32_t page)
{
    flash_wait();
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;
    FLASH_CR = (FLASH_CR & ~FLASH_CR_PNB_MASK) | FLASH_CR_PER | ((NVM_PAGE0 + page) << FLASH_CR_PNB_SHIFT);
    FLASH_CR |= FLASH_CR_STRT;
    flash_wait();
    FLASH_CR &= ~(FLASH_CR_PER | FLASH_CR_PNB_MASK);
}

/* Double-word programming: the two words in order, the second starts the operation. */
static void flash_program(volatile uint32_t *dst_p, uint32_t lo, uint32_t hi)
{
    flash_wait();
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;
    FLASH_CR |= FLASH_CR_PG;
    dst_p[0] = lo;
    __asm__ volatile("isb" ::: "memory");
    dst_p[1] = hi;
    flash_wait();
    FLASH_CR &= ~FLASH_CR_PG;
}

/* The greatest valid slot over both pages + 1, written to the next free slot after it (in
 * that page, else at the start of the other page, erased first: it holds only older
 * sessions). A power cut at any point leaves the greatest session written so far in flash,
 * so a later boot's is still greater; a half-programmed slot fails (s, ~s) and is skipped. */
uint32_t board_session(void)
{
    uint32_t best = 0u;
    uint32_t best_page = 0u;
    uint32_t best_slot = 0u;
    uint32_t page;
    uint32_t slot;
    uint32_t session;
    volatile uint32_t *dst_p = NULL;

    for (page = 0u; page < NVM_PAGES; page++) {
        for (slot = 0u; slot < NVM_SLOTS; slot++) {
            volatile uint32_t *s_p = nvm_slot(page, slot);
            uint32_t lo = s_p[0];
            uint32_t hi = s_p[1];

            if ((hi == ~lo) && (lo >= best)) { /* an erased slot (~0xFFFFFFFF != 0xFFFFFFFF) is not */
                best = lo;
                best_page = page;
                best_slot = slot;
            }
        }
    }
    session = best + 1u;
    for (slot = (best == 0u) ? 0u : best_slot + 1u; slot < NVM_SLOTS; slot++) {
        volatile uint32_t *s_p = nvm_slot(best_page, slot);

        if ((s_p[0] == NVM_ERASED) && (s_p[1] == NVM_ERASED)) {
            dst_p = s_p;
            break;
        }
    }
    FLASH_KEYR = FLASH_KEY1;
    FLASH_KEYR = FLASH_KEY2;
    if (dst_p == NULL) {
        flash_erase_page(1u - best_page);
        dst_p = nvm_slot(1u - best_page, 0u);
    }
    flash_program(dst_p, session, ~session);
    FLASH_CR |= FLASH_CR_LOCK;
    return session;
}

uint8_t board_node_id(void)
{
    return (uint8_t)BOARD_NODE_ID;
}

uint32_t board_tick(void)
{
    return tick;
}

uint32_t board_tick_hz(void)
{
    return BOARD_TICK_HZ;
}

int32_t board_supply_mv(void)
{
    return BOARD_SUPPLY_MV;
}

uint32_t board_counts_per_rev(void)
{
    return BOARD_COUNTS_PER_REV;
}

/* --- CAN ----------------------------------------------------------------------------- */

/* Into the transmit queue; FDCAN1_IT1 (pended here, and raised by every completed
 * transmission) moves it into the 3-element TX FIFO. */
int32_t board_can_send(const ddmr_frame_t *frame_p)
{
    uint32_t head = tx_head;

    if ((FDCAN_PSR & FDCAN_PSR_BO) != 0u) {
        NVIC_ISPR(IRQ_FDCAN1_IT1 / 32u) = 1u << (IRQ_FDCAN1_IT1 % 32u); /* flushes the queue */
        return DDMR_PORT_SEND_BUS_OFF;
    }
    if ((uint32_t)(head - tx_tail) >= BOARD_TX_RING) {
        return DDMR_PORT_SEND_FAILED;
    }
    tx_ring[head & (BOARD_TX_RING - 1u)] = *frame_p;
    BOARD_BARRIER();
    tx_head = head + 1u;
    NVIC_ISPR(IRQ_FDCAN1_IT1 / 32u) = 1u << (IRQ_FDCAN1_IT1 % 32u);
    return DDMR_PORT_SEND_OK;
}

static uint32_t le32(const uint8_t *b_p)
{
    return (uint32_t)b_p[0] | ((uint32_t)b_p[1] << 8) | ((uint32_t)b_p[2] << 16) | ((uint32_t)b_p[3] << 24);
}

static void put_le32(uint8_t *b_p, uint32_t w)
{
    b_p[0] = (uint8_t)w;
    b_p[1] = (uint8_t)(w >> 8);
    b_p[2] = (uint8_t)(w >> 16);
    b_p[3] = (uint8_t)(w >> 24);
}

void FDCAN1_IT1_IRQHandler(void)
{
    uint32_t tail = tx_tail;

    FDCAN_IR = FDCAN_IR_TC;
    if ((FDCAN_PSR & FDCAN_PSR_BO) != 0u) {
        tx_tail = tx_head; /* frames queued before bus-off are stale by the time it ends */
        return;
    }
    while ((tail != tx_head) && ((FDCAN_TXFQS & FDCAN_TXFQS_TFQF) == 0u)) {
        uint32_t put = (FDCAN_TXFQS >> FDCAN_TXFQS_TFQPI_SHIFT) & 3u;
        volatile uint32_t *e_p =
            (volatile uint32_t *)(uintptr_t)(SRAMCAN_BASE + SRAMCAN_TB + put * SRAMCAN_ELEMENT_BYTES);
        const ddmr_frame_t *f_p;

        BOARD_BARRIER();
        f_p = &tx_ring[tail & (BOARD_TX_RING - 1u)];
        e_p[0] = (f_p->id & 0x7FFu) << FDCAN_E0_STDID_SHIFT;
        e_p[1] = (uint32_t)(f_p->dlc & 0xFu) << FDCAN_E1_DLC_SHIFT;
        e_p[2] = le32(&f_p->data[0]);
        e_p[3] = le32(&f_p->data[4]);
        BOARD_BARRIER();
        FDCAN_TXBAR = 1u << put;
        tail = tail + 1u;
    }
    tx_tail = tail;
}

/* Every frame of RX FIFO 0 (the filters let only this node's controller IDs in) to the
 * app's ring, each acknowledged as it is taken; a frame that arrives meanwhile raises
 * RF0N again. */
void FDCAN1_IT0_IRQHandler(void)
{
    FDCAN_IR = FDCAN_IR_RF0N | FDCAN_IR_RF0L;
    while ((FDCAN_RXF0S & FDCAN_RXF0S_F0FL_MASK) != 0u) {
        uint32_t get = (FDCAN_RXF0S >> FDCAN_RXF0S_F0GI_SHIFT) & 3u;
        const volatile uint32_t *e_p =
            (const volatile uint32_t *)(uintptr_t)(SRAMCAN_BASE + SRAMCAN_RF0 + get * SRAMCAN_ELEMENT_BYTES);
        uint32_t r0 = e_p[0];
        uint32_t r1 = e_p[1];
        uint32_t dlc = (r1 >> FDCAN_E1_DLC_SHIFT) & 0xFu;
        ddmr_frame_t frame;

        frame.flags = 0u;
        if ((r0 & FDCAN_E0_XTD) != 0u) {
            frame.flags |= DDMR_FRAME_FLAG_EXT;
            frame.id = r0 & FDCAN_E0_EXTID_MASK;
        } else {
            frame.id = (r0 >> FDCAN_E0_STDID_SHIFT) & 0x7FFu;
        }
        if ((r0 & FDCAN_E0_RTR) != 0u) {
            frame.flags |= DDMR_FRAME_FLAG_RTR;
        }
        if ((r1 & FDCAN_E1_FDF) != 0u) {
            frame.flags |= DDMR_FRAME_FLAG_FD;
        }
        frame.dlc = (uint8_t)((dlc > 8u) ? 8u : dlc); /* classic DLC 9..15 carries 8 bytes */
        put_le32(&frame.data[0], e_p[2]);
        put_le32(&frame.data[4], e_p[3]);
        FDCAN_RXF0A = get;
        drive_app_can_rx(&frame);
    }
}

/* PSR.BO: bus-off (the FDCAN set CCCR.INIT on entering it); clearing INIT starts the
 * recovery of 129 x 11 recessive bits (RM0440 FDCAN "Bus-off recovery"), after which the
 * status reports it back on the bus and the kit accepts CLEAR_FAULT again. */
uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p)
{
    uint32_t psr = FDCAN_PSR;
    uint32_t ecr = FDCAN_ECR;

    *tec_p = (uint8_t)(ecr & FDCAN_ECR_TEC_MASK);
    *rec_p = (uint8_t)((ecr >> FDCAN_ECR_REC_SHIFT) & FDCAN_ECR_REC_MASK);
    if ((psr & FDCAN_PSR_BO) != 0u) {
        if ((FDCAN_CCCR & FDCAN_CCCR_INIT) != 0u) {
            FDCAN_TXBCR = 0x7u;
            FDCAN_CCCR &= ~FDCAN_CCCR_INIT;
        }
        return (uint8_t)DDMR_CAN_BUS_OFF;
    }
    return (uint8_t)(((psr & FDCAN_PSR_EP) != 0u) ? DDMR_CAN_ERROR_PASSIVE : DDMR_CAN_ERROR_ACTIVE);
}

/* --- encoders, bridges, faults -------------------------------------------------------- */

void board_read_encoders(uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    *enc_r_p = TIM_CNT(TIM3_BASE);
    *enc_l_p = TIM_CNT(TIM4_BASE);
}

/* duty = |u| / supply of the period, clamped to 100 %, in whole timer counts. */
static uint32_t duty_counts(int16_t u_mv)
{
    int32_t mag = (u_mv < 0) ? -(int32_t)u_mv : (int32_t)u_mv;
    int32_t counts = (mag * (int32_t)BOARD_PWM_ARR) / BOARD_SUPPLY_MV;

    return (counts > (int32_t)BOARD_PWM_ARR) ? BOARD_PWM_ARR : (uint32_t)counts;
}

/* Sign-magnitude per bridge: IN1 carries the duty for u > 0, IN2 for u < 0, the other input
 * low. After a break (overcurrent) the outputs come back only with both bridges at 0 V and
 * the comparator clear: the kit has latched the fault by then and holds 0 V until an
 * operator's clear. */
void board_set_bridges_mv(int16_t u_r_mv, int16_t u_l_mv)
{
    uint32_t d_r = duty_counts(u_r_mv);
    uint32_t d_l = duty_counts(u_l_mv);

    /* 0 V is brake, not coast (the protocol's 0 V: windings shorted): both inputs high, which
     * an IN1/IN2 bridge (DRV8871 style) takes as both low-side switches on; both low would
     * coast. CCR > ARR holds a PWM mode 1 output high for the whole period. */
    TIM_CCR1(TIM1_BASE) = (u_r_mv > 0) ? d_r : ((u_r_mv == 0) ? BOARD_PWM_BRAKE : 0u);
    TIM_CCR2(TIM1_BASE) = (u_r_mv < 0) ? d_r : ((u_r_mv == 0) ? BOARD_PWM_BRAKE : 0u);
    TIM_CCR3(TIM1_BASE) = (u_l_mv > 0) ? d_l : ((u_l_mv == 0) ? BOARD_PWM_BRAKE : 0u);
    TIM_CCR4(TIM1_BASE) = (u_l_mv < 0) ? d_l : ((u_l_mv == 0) ? BOARD_PWM_BRAKE : 0u);
    if (((TIM_BDTR(TIM1_BASE) & TIM_BDTR_MOE) == 0u) && (u_r_mv == 0) && (u_l_mv == 0) &&
        ((COMP1_CSR & COMP_CSR_VALUE) == 0u)) {
        TIM_BDTR(TIM1_BASE) |= TIM_BDTR_MOE;
    }
}

/* The break flag holds a trip shorter than a period until it is read here, so a pulse the
 * comparator cut within microseconds is still a cause for this period. */
uint16_t board_fault_causes(void)
{
    uint16_t causes = 0u;

    if (((COMP1_CSR & COMP_CSR_VALUE) != 0u) || ((TIM_SR(TIM1_BASE) & TIM_SR_BIF) != 0u)) {
        causes |= (uint16_t)DDMR_FAULT_OVERCURRENT;
        TIM_SR(TIM1_BASE) = ~TIM_SR_BIF; /* rc_w0: only BIF is cleared */
    }
    if ((GPIO_IDR(GPIOB_BASE) & (1u << 0)) == 0u) {
        causes |= (uint16_t)DDMR_FAULT_OVERTEMP;
    }
    return causes;
}

/* A supply measurement (ADC) belongs here too on a board that has one. */
int board_power_stage_ok(void)
{
    return ((GPIO_IDR(GPIOB_BASE) & (1u << 2)) != 0u) ? 1 : 0;
}

/* --- interrupts and the main loop ---------------------------------------------------- */

void board_start(void)
{
    nvic_enable(IRQ_FDCAN1_IT0, BOARD_PRIO_CAN);
    nvic_enable(IRQ_FDCAN1_IT1, BOARD_PRIO_CAN);
    nvic_enable(IRQ_TIM6_DAC, BOARD_PRIO_PERIOD);
    TIM_CR1(TIM6_BASE) |= TIM_CR1_CEN;
}

int board_idle(void)
{
    __asm__ volatile("wfi");
    return BOARD_RUN;
}

/* The flag is cleared first and read back, so that the write has reached the timer before
 * the handler returns (else the interrupt is taken again at once). */
void TIM6_DAC_IRQHandler(void)
{
    TIM_SR(TIM6_BASE) = ~TIM_SR_UIF;
    (void)TIM_SR(TIM6_BASE);
    tick = tick + 1u;
    drive_app_period();
}

/* A fault handler's last act: the bridge outputs off (MOE clear: the pins go to their idle
 * level, the gate driver's inputs low). */
void board_fault_stop(void)
{
    TIM_BDTR(TIM1_BASE) &= ~TIM_BDTR_MOE;
}

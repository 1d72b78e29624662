/* stm32f405_regs.h - the few STM32F405 registers the controller port touches, from RM0090
 * (STM32F405/415, 407/417, 427/437, 429/439 reference manual) and PM0214 (Cortex-M4
 * programming manual). No ST HAL and no CMSIS: each block names the manual's chapter, and
 * only what the port uses is here; addresses are RM0090's memory map ("Memory map",
 * register boundary addresses).
 */
#ifndef STM32F405_REGS_H
#define STM32F405_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* --- Cortex-M4 core (PM0214 "Core peripherals") --------------------------------------- */
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n)) /* interrupt set-enable */
#define NVIC_ICER(n) REG32(0xE000E180u + 4u * (n)) /* interrupt clear-enable */
#define NVIC_ISPR(n) REG32(0xE000E200u + 4u * (n)) /* interrupt set-pending */
#define NVIC_IPR_BYTE(irq) (*(volatile uint8_t *)(uintptr_t)(0xE000E400u + (irq)))
#define SCB_ICSR REG32(0xE000ED04u)
#define SCB_AIRCR REG32(0xE000ED0Cu)
#define SCB_SHCSR REG32(0xE000ED24u)
#define SCB_CFSR REG32(0xE000ED28u) /* MMFSR | BFSR << 8 | UFSR << 16 */
#define SCB_HFSR REG32(0xE000ED2Cu)
#define SCB_BFAR REG32(0xE000ED38u)
#define SCB_CPACR REG32(0xE000ED88u)
#define SCB_AIRCR_VECTKEY (0x05FAu << 16)
#define SCB_AIRCR_PRIGROUP_4_0 (3u << 8) /* 4 bits of group (pre-emption) priority, no subpriority */
/* The STM32F4 implements 4 priority bits: the top nibble of each IPR byte. */
#define NVIC_PRIO_BITS 4u
#define NVIC_PRIO(p) ((uint8_t)((p) << (8u - NVIC_PRIO_BITS)))

/* Debug: DWT cycle counter (PM0214 / ARMv7-M ARM C1.8) and the IWDG freeze (RM0090 DBG). */
#define DEMCR REG32(0xE000EDFCu)
#define DEMCR_TRCENA (1u << 24)
#define DWT_CTRL REG32(0xE0001000u)
#define DWT_CYCCNT REG32(0xE0001004u)
#define DWT_LAR REG32(0xE0001FB0u)
#define DWT_CTRL_CYCCNTENA (1u << 0)
#define DWT_LAR_KEY 0xC5ACCE55u
#define DBGMCU_APB1_FZ REG32(0xE0042008u)
#define DBGMCU_APB1_FZ_IWDG_STOP (1u << 12)

/* RM0090 "Interrupts and events", vector table for STM32F405xx: the IRQ numbers. */
#define IRQ_CAN1_TX 19u
#define IRQ_CAN1_RX0 20u
#define IRQ_CAN1_RX1 21u
#define IRQ_CAN1_SCE 22u
#define IRQ_TIM2 28u
#define IRQ_TIM3 29u
#define IRQ_COUNT 82u /* FPU_IRQn = 81 is the last */

/* --- RCC (RM0090 "Reset and clock control for STM32F405xx/07xx") ---------------------- */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04u)
#define RCC_CFGR REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40u)
#define RCC_CSR REG32(RCC_BASE + 0x74u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_CSSON (1u << 19)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_PLLM_SHIFT 0u
#define RCC_PLLCFGR_PLLN_SHIFT 6u
#define RCC_PLLCFGR_PLLP_SHIFT 16u /* 0: /2 */
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)
#define RCC_PLLCFGR_PLLQ_SHIFT 24u
#define RCC_CFGR_SW_MASK 3u
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_HPRE_DIV1 (0u << 4)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_CFGR_PRE_MASK ((0xFu << 4) | (7u << 10) | (7u << 13))
#define RCC_AHB1ENR_GPIOBEN (1u << 1)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM3EN (1u << 1)
#define RCC_APB1ENR_CAN1EN (1u << 25)
#define RCC_APB1ENR_PWREN (1u << 28)
#define RCC_CSR_LSION (1u << 0)
#define RCC_CSR_IWDGRSTF (1u << 29)
#define RCC_CSR_RMVF (1u << 24)

/* --- PWR (RM0090 "Power controller"): regulator scale 1 for 168 MHz -------------------- */
#define PWR_CR REG32(0x40007000u)
#define PWR_CR_VOS (1u << 14)

/* --- FLASH interface (RM0090 "Embedded Flash memory interface") ----------------------- */
#define FLASH_IF_BASE 0x40023C00u
#define FLASH_ACR REG32(FLASH_IF_BASE + 0x00u)
#define FLASH_KEYR REG32(FLASH_IF_BASE + 0x04u)
#define FLASH_SR REG32(FLASH_IF_BASE + 0x0Cu)
#define FLASH_CR REG32(FLASH_IF_BASE + 0x10u)
#define FLASH_ACR_LATENCY_MASK 7u
#define FLASH_ACR_LATENCY_5WS 5u /* 150 < HCLK <= 168 MHz at 2.7-3.6 V */
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)
#define FLASH_KEY1 0x45670123u
#define FLASH_KEY2 0xCDEF89ABu
#define FLASH_SR_EOP (1u << 0)
#define FLASH_SR_ERRORS (0xF2u) /* OPERR, WRPERR, PGAERR, PGPERR, PGSERR */
#define FLASH_SR_BSY (1u << 16)
#define FLASH_CR_PG (1u << 0)
#define FLASH_CR_SER (1u << 1)
#define FLASH_CR_SNB_SHIFT 3u
#define FLASH_CR_SNB_MASK (0xFu << 3)
#define FLASH_CR_PSIZE_X32 (2u << 8)
#define FLASH_CR_PSIZE_MASK (3u << 8)
#define FLASH_CR_STRT (1u << 16)
#define FLASH_CR_LOCK (1u << 31)

/* --- GPIO (RM0090 "General-purpose I/Os") ---------------------------------------------- */
#define GPIOB_BASE 0x40020400u
#define GPIO_MODER(b) REG32((b) + 0x00u)
#define GPIO_OSPEEDR(b) REG32((b) + 0x08u)
#define GPIO_PUPDR(b) REG32((b) + 0x0Cu)
#define GPIO_BSRR(b) REG32((b) + 0x18u)
#define GPIO_AFRH(b) REG32((b) + 0x24u)
#define GPIO_MODE_OUTPUT 1u
#define GPIO_MODE_AF 2u
#define GPIO_AF9_CAN1 9u

/* --- TIM2 / TIM3 (RM0090 "General-purpose timers (TIM2 to TIM5)") ---------------------- */
#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define TIM_CR1(b) REG32((b) + 0x00u)
#define TIM_DIER(b) REG32((b) + 0x0Cu)
#define TIM_SR(b) REG32((b) + 0x10u)
#define TIM_EGR(b) REG32((b) + 0x14u)
#define TIM_CNT(b) REG32((b) + 0x24u)
#define TIM_PSC(b) REG32((b) + 0x28u)
#define TIM_ARR(b) REG32((b) + 0x2Cu)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_URS (1u << 2)
#define TIM_DIER_UIE (1u << 0)
#define TIM_SR_UIF (1u << 0)
#define TIM_EGR_UG (1u << 0)

/* --- IWDG (RM0090 "Independent watchdog") ---------------------------------------------- */
#define IWDG_BASE 0x40003000u
#define IWDG_KR REG32(IWDG_BASE + 0x00u)
#define IWDG_PR REG32(IWDG_BASE + 0x04u)
#define IWDG_RLR REG32(IWDG_BASE + 0x08u)
#define IWDG_SR REG32(IWDG_BASE + 0x0Cu)
#define IWDG_KEY_ENABLE 0x5555u
#define IWDG_KEY_RELOAD 0xAAAAu
#define IWDG_KEY_START 0xCCCCu
#define IWDG_SR_PVU (1u << 0)
#define IWDG_SR_RVU (1u << 1)

/* --- bxCAN1 (RM0090 "Controller area network (bxCAN)") -------------------------------- */
#define CAN1_BASE 0x40006400u
#define CAN_MCR REG32(CAN1_BASE + 0x000u)
#define CAN_MSR REG32(CAN1_BASE + 0x004u)
#define CAN_TSR REG32(CAN1_BASE + 0x008u)
#define CAN_RF0R REG32(CAN1_BASE + 0x00Cu)
#define CAN_IER REG32(CAN1_BASE + 0x014u)
#define CAN_ESR REG32(CAN1_BASE + 0x018u)
#define CAN_BTR REG32(CAN1_BASE + 0x01Cu)
#define CAN_TIR(m) REG32(CAN1_BASE + 0x180u + 0x10u * (m))
#define CAN_TDTR(m) REG32(CAN1_BASE + 0x184u + 0x10u * (m))
#define CAN_TDLR(m) REG32(CAN1_BASE + 0x188u + 0x10u * (m))
#define CAN_TDHR(m) REG32(CAN1_BASE + 0x18Cu + 0x10u * (m))
#define CAN_RI0R REG32(CAN1_BASE + 0x1B0u)
#define CAN_RDT0R REG32(CAN1_BASE + 0x1B4u)
#define CAN_RDL0R REG32(CAN1_BASE + 0x1B8u)
#define CAN_RDH0R REG32(CAN1_BASE + 0x1BCu)
#define CAN_FMR REG32(CAN1_BASE + 0x200u)
#define CAN_FM1R REG32(CAN1_BASE + 0x204u)
#define CAN_FS1R REG32(CAN1_BASE + 0x20Cu)
#define CAN_FFA1R REG32(CAN1_BASE + 0x214u)
#define CAN_FA1R REG32(CAN1_BASE + 0x21Cu)
#define CAN_FR1(bank) REG32(CAN1_BASE + 0x240u + 8u * (bank))
#define CAN_FR2(bank) REG32(CAN1_BASE + 0x244u + 8u * (bank))
#define CAN_MCR_INRQ (1u << 0)
#define CAN_MCR_SLEEP (1u << 1)
#define CAN_MCR_TXFP (1u << 2)  /* transmit in request order, not by identifier */
#define CAN_MCR_ABOM (1u << 6)  /* automatic bus-off recovery (128 x 11 recessive bits) */
#define CAN_MSR_INAK (1u << 0)
#define CAN_TSR_RQCP_ALL ((1u << 0) | (1u << 8) | (1u << 16))
#define CAN_TSR_ABRQ_ALL ((1u << 7) | (1u << 15) | (1u << 23))
#define CAN_TSR_TME_SHIFT 26u   /* TME0..2: mailbox 0..2 empty */
#define CAN_TSR_CODE_SHIFT 24u  /* the next empty mailbox */
#define CAN_RF0R_FMP0_MASK 3u
#define CAN_RF0R_FOVR0 (1u << 4)
#define CAN_RF0R_RFOM0 (1u << 5)
#define CAN_IER_TMEIE (1u << 0)
#define CAN_IER_FMPIE0 (1u << 1)
#define CAN_ESR_EPVF (1u << 1)
#define CAN_ESR_BOFF (1u << 2)
#define CAN_ESR_TEC_SHIFT 16u
#define CAN_ESR_REC_SHIFT 24u
#define CAN_TIR_TXRQ (1u << 0)
#define CAN_RIR_RTR (1u << 1)
#define CAN_RIR_IDE (1u << 2)
#define CAN_ID_STD_SHIFT 21u
#define CAN_FMR_FINIT (1u << 0)

#endif /* STM32F405_REGS_H */

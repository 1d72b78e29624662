/* stm32g431_regs.h - the few STM32G431 registers the example drive port touches, from
 * RM0440 (STM32G4 reference manual) and PM0214 (Cortex-M4 programming manual), no ST HAL
 * and no CMSIS: each block names the manual's chapter and register. Only what the port
 * uses; addresses are the RM0440 memory map ("Memory organization", peripheral register
 * boundary addresses).
 */
#ifndef STM32G431_REGS_H
#define STM32G431_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* --- Cortex-M4 core (PM0214 "Core peripherals") --------------------------------------- */
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n)) /* interrupt set-enable */
#define NVIC_ISPR(n) REG32(0xE000E200u + 4u * (n)) /* interrupt set-pending */
#define NVIC_IPR_BYTE(irq) (*(volatile uint8_t *)(uintptr_t)(0xE000E400u + (irq)))
#define SCB_AIRCR REG32(0xE000ED0Cu)
#define SCB_CPACR REG32(0xE000ED88u)
#define SCB_AIRCR_VECTKEY (0x05FAu << 16)
#define SCB_AIRCR_PRIGROUP_4_0 (3u << 8) /* 4 bits of group priority, no subpriority */
#define SCB_CPACR_CP10_CP11_FULL (0xFu << 20)
/* The STM32G4 implements 4 priority bits: the top nibble of each IPR byte. */
#define NVIC_PRIO_BITS 4u

/* RM0440 "Nested vectored interrupt controller (NVIC)", vector table: the IRQ numbers. */
#define IRQ_FDCAN1_IT0 21u
#define IRQ_FDCAN1_IT1 22u
#define IRQ_TIM6_DAC 54u
#define IRQ_COUNT 102u /* FMAC_IRQn = 101 is the last */

/* --- RCC (RM0440 "Reset and clock control (RCC)") ------------------------------------ */
#define RCC_BASE 0x40021000u
#define RCC_CR REG32(RCC_BASE + 0x00u)
#define RCC_CFGR REG32(RCC_BASE + 0x08u)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x0Cu)
#define RCC_AHB2ENR REG32(RCC_BASE + 0x4Cu)
#define RCC_APB1ENR1 REG32(RCC_BASE + 0x58u)
#define RCC_APB2ENR REG32(RCC_BASE + 0x60u)
#define RCC_CCIPR REG32(RCC_BASE + 0x88u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_PLL 3u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (3u << 2)
#define RCC_CFGR_HPRE_MASK (0xFu << 4)
#define RCC_CFGR_HPRE_DIV2 (0x8u << 4)
#define RCC_PLLCFGR_PLLSRC_HSE 3u
#define RCC_PLLCFGR_PLLM_SHIFT 4u /* PLLM field = M - 1 */
#define RCC_PLLCFGR_PLLN_SHIFT 8u
#define RCC_PLLCFGR_PLLREN (1u << 24)
#define RCC_PLLCFGR_PLLR_SHIFT 25u /* 0: /2 */
#define RCC_AHB2ENR_GPIOAEN (1u << 0)
#define RCC_AHB2ENR_GPIOBEN (1u << 1)
#define RCC_AHB2ENR_GPIOCEN (1u << 2)
#define RCC_APB1ENR1_TIM3EN (1u << 1)
#define RCC_APB1ENR1_TIM4EN (1u << 2)
#define RCC_APB1ENR1_TIM6EN (1u << 4)
#define RCC_APB1ENR1_FDCANEN (1u << 25)
#define RCC_APB1ENR1_PWREN (1u << 28)
#define RCC_APB2ENR_SYSCFGEN (1u << 0) /* also clocks the comparators */
#define RCC_APB2ENR_TIM1EN (1u << 11)
#define RCC_CCIPR_FDCANSEL_MASK (3u << 24)
#define RCC_CCIPR_FDCANSEL_PCLK1 (2u << 24)

/* --- PWR (RM0440 "Power control (PWR)", dynamic voltage scaling) --------------------- */
#define PWR_CR5 REG32(0x40007000u + 0x80u)
#define PWR_CR5_R1MODE (1u << 8) /* 0: range 1 boost mode (up to 170 MHz) */

/* --- FLASH (RM0440 "Embedded flash memory (FLASH)") ---------------------------------- */
#define FLASH_BASE_R 0x40022000u
#define FLASH_ACR REG32(FLASH_BASE_R + 0x00u)
#define FLASH_KEYR REG32(FLASH_BASE_R + 0x08u)
#define FLASH_SR REG32(FLASH_BASE_R + 0x10u)
#define FLASH_CR REG32(FLASH_BASE_R + 0x14u)
#define FLASH_ACR_LATENCY_MASK 0xFu
#define FLASH_ACR_LATENCY_4WS 4u /* 170 MHz in range 1 boost ("Read access latency") */
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)
#define FLASH_KEY1 0x45670123u
#define FLASH_KEY2 0xCDEF89ABu
#define FLASH_SR_EOP (1u << 0)
#define FLASH_SR_ERRORS 0xC3FAu /* OPERR PROGERR WRPERR PGAERR SIZERR PGSERR MISSERR FASTERR RDERR OPTVERR */
#define FLASH_SR_BSY (1u << 16)
#define FLASH_CR_PG (1u << 0)
#define FLASH_CR_PER (1u << 1)
#define FLASH_CR_PNB_SHIFT 3u
#define FLASH_CR_PNB_MASK (0x7Fu << 3)
#define FLASH_CR_STRT (1u << 16)
#define FLASH_CR_LOCK (1u << 31)
#define FLASH_PAGE_BYTES 2048u
#define FLASH_ORIGIN 0x08000000u

/* --- GPIO (RM0440 "General-purpose I/Os (GPIO)") ------------------------------------- */
#define GPIOA_BASE 0x48000000u
#define GPIOB_BASE 0x48000400u
#define GPIOC_BASE 0x48000800u
#define GPIO_MODER(b) REG32((b) + 0x00u)
#define GPIO_PUPDR(b) REG32((b) + 0x0Cu)
#define GPIO_IDR(b) REG32((b) + 0x10u)
#define GPIO_AFRL(b) REG32((b) + 0x20u)
#define GPIO_AFRH(b) REG32((b) + 0x24u)
#define GPIO_MODE_INPUT 0u
#define GPIO_MODE_AF 2u
#define GPIO_MODE_ANALOG 3u
#define GPIO_PULL_UP 1u

/* --- COMP (RM0440 "Comparator (COMP)") ------------------------------------------------ */
#define COMP1_CSR REG32(0x40010200u)
#define COMP_CSR_EN (1u << 0)
#define COMP_CSR_INMSEL_HALF_VREFINT (1u << 4) /* INMSEL = 001: 1/2 VREFINT */
#define COMP_CSR_INPSEL_PA1 (0u << 8)
#define COMP_CSR_HYST_SHIFT 16u
#define COMP_CSR_BRGEN (1u << 22) /* VREFINT scaler bridge, needed by the fractions */
#define COMP_CSR_SCALEN (1u << 23)
#define COMP_CSR_VALUE (1u << 30)

/* --- Timers (RM0440 "Advanced-control timers (TIM1/TIM8/TIM20)", "General-purpose
 * timers (TIM2/TIM3/TIM4/TIM5)", "Basic timers (TIM6/TIM7)") -------------------------- */
#define TIM1_BASE 0x40012C00u
#define TIM3_BASE 0x40000400u
#define TIM4_BASE 0x40000800u
#define TIM6_BASE 0x40001000u
#define TIM_CR1(b) REG32((b) + 0x00u)
#define TIM_SMCR(b) REG32((b) + 0x08u)
#define TIM_DIER(b) REG32((b) + 0x0Cu)
#define TIM_SR(b) REG32((b) + 0x10u)
#define TIM_EGR(b) REG32((b) + 0x14u)
#define TIM_CCMR1(b) REG32((b) + 0x18u)
#define TIM_CCMR2(b) REG32((b) + 0x1Cu)
#define TIM_CCER(b) REG32((b) + 0x20u)
#define TIM_CNT(b) REG32((b) + 0x24u)
#define TIM_PSC(b) REG32((b) + 0x28u)
#define TIM_ARR(b) REG32((b) + 0x2Cu)
#define TIM_CCR1(b) REG32((b) + 0x34u)
#define TIM_CCR2(b) REG32((b) + 0x38u)
#define TIM_CCR3(b) REG32((b) + 0x3Cu)
#define TIM_CCR4(b) REG32((b) + 0x40u)
#define TIM_BDTR(b) REG32((b) + 0x44u)
#define TIM1_AF1 REG32(TIM1_BASE + 0x60u)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_URS (1u << 2)
#define TIM_CR1_CMS_CENTER1 (1u << 5)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_SMCR_SMS_ENCODER3 3u /* count on both edges of TI1 and TI2 */
#define TIM_DIER_UIE (1u << 0)
#define TIM_SR_UIF (1u << 0)
#define TIM_SR_BIF (1u << 7)
#define TIM_EGR_UG (1u << 0)
#define TIM_CCMR_CC1S_TI1 (1u << 0)
#define TIM_CCMR_IC1F_SHIFT 4u
#define TIM_CCMR_CC2S_TI2 (1u << 8)
#define TIM_CCMR_IC2F_SHIFT 12u
#define TIM_CCMR_OC1PE (1u << 3)
#define TIM_CCMR_OC1M_PWM1 (6u << 4)
#define TIM_CCMR_OC2PE (1u << 11)
#define TIM_CCMR_OC2M_PWM1 (6u << 12)
#define TIM_CCER_CC1E (1u << 0)
#define TIM_CCER_CC2E (1u << 4)
#define TIM_CCER_CC3E (1u << 8)
#define TIM_CCER_CC4E (1u << 12)
#define TIM_BDTR_BKE (1u << 12)
#define TIM_BDTR_BKP (1u << 13)
#define TIM_BDTR_MOE (1u << 15)
#define TIM1_AF1_BKCMP1E (1u << 1) /* COMP1 output drives the break input */

/* --- FDCAN (RM0440 "FD controller area network (FDCAN)") ---------------------------- */
#define FDCAN1_BASE 0x40006400u
#define FDCAN_CCCR REG32(FDCAN1_BASE + 0x018u)
#define FDCAN_NBTP REG32(FDCAN1_BASE + 0x01Cu)
#define FDCAN_ECR REG32(FDCAN1_BASE + 0x040u)
#define FDCAN_PSR REG32(FDCAN1_BASE + 0x044u)
#define FDCAN_IR REG32(FDCAN1_BASE + 0x050u)
#define FDCAN_IE REG32(FDCAN1_BASE + 0x054u)
#define FDCAN_ILS REG32(FDCAN1_BASE + 0x058u)
#define FDCAN_ILE REG32(FDCAN1_BASE + 0x05Cu)
#define FDCAN_RXGFC REG32(FDCAN1_BASE + 0x080u)
#define FDCAN_RXF0S REG32(FDCAN1_BASE + 0x090u)
#define FDCAN_RXF0A REG32(FDCAN1_BASE + 0x094u)
#define FDCAN_TXBC REG32(FDCAN1_BASE + 0x0C0u)
#define FDCAN_TXFQS REG32(FDCAN1_BASE + 0x0C4u)
#define FDCAN_TXBAR REG32(FDCAN1_BASE + 0x0CCu)
#define FDCAN_TXBCR REG32(FDCAN1_BASE + 0x0D0u)
#define FDCAN_TXBTIE REG32(FDCAN1_BASE + 0x0DCu)
#define FDCAN_CCCR_INIT (1u << 0)
#define FDCAN_CCCR_CCE (1u << 1)
#define FDCAN_CCCR_DAR (1u << 6)
#define FDCAN_CCCR_FDOE (1u << 8)
#define FDCAN_CCCR_BRSE (1u << 9)
#define FDCAN_ECR_TEC_MASK 0xFFu
#define FDCAN_ECR_REC_SHIFT 8u
#define FDCAN_ECR_REC_MASK 0x7Fu
#define FDCAN_PSR_EP (1u << 5)
#define FDCAN_PSR_BO (1u << 7)
#define FDCAN_IR_RF0N (1u << 0)
#define FDCAN_IR_RF0L (1u << 2)
#define FDCAN_IR_TC (1u << 7)
#define FDCAN_IR_ALL 0x00FFFFFFu
#define FDCAN_IE_RF0NE (1u << 0)
#define FDCAN_IE_RF0LE (1u << 2)
#define FDCAN_IE_TCE (1u << 7)
#define FDCAN_ILS_SMSG (1u << 2) /* TC, TCF -> interrupt line 1; the rest stays on line 0 */
#define FDCAN_ILE_EINT0 (1u << 0)
#define FDCAN_ILE_EINT1 (1u << 1)
#define FDCAN_RXGFC_RRFE (1u << 0)
#define FDCAN_RXGFC_RRFS (1u << 1)
#define FDCAN_RXGFC_ANFE_REJECT (2u << 2)
#define FDCAN_RXGFC_ANFS_REJECT (2u << 4)
#define FDCAN_RXGFC_LSS_SHIFT 16u
#define FDCAN_RXF0S_F0FL_MASK 0xFu
#define FDCAN_RXF0S_F0GI_SHIFT 8u
#define FDCAN_TXFQS_TFQPI_SHIFT 16u
#define FDCAN_TXFQS_TFQF (1u << 21)
#define FDCAN_TXBC_TFQM (1u << 24) /* 0: FIFO */

/* The message RAM ("FDCAN message RAM"): fixed layout per instance on the STM32G4
 * (28 standard filters, 8 extended, RX FIFO 0 and 1 of 3 elements, TX event FIFO of 3,
 * 3 TX buffers; 18 words per RX/TX element). */
#define SRAMCAN_BASE 0x4000A400u
#define SRAMCAN_FLS 0x000u  /* standard filter elements, 1 word each */
#define SRAMCAN_RF0 0x0B0u  /* RX FIFO 0 */
#define SRAMCAN_TB 0x278u   /* TX buffers */
#define SRAMCAN_BYTES 0x350u
#define SRAMCAN_ELEMENT_BYTES 72u
#define SRAMCAN_STD_FILTERS 28u
/* Standard filter element: SFT [31:30], SFEC [29:27], SFID1 [26:16], SFID2 [10:0]. */
#define FDCAN_SFT_DUAL (1u << 30)
#define FDCAN_SFEC_FIFO0 (1u << 27)
#define FDCAN_SFID1_SHIFT 16u
/* RX/TX element header: word 0 ESI 31, XTD 30, RTR 29, ID [28:0] (a standard ID in
 * [28:18]); word 1 FDF 21, BRS 20, DLC [19:16]. */
#define FDCAN_E0_XTD (1u << 30)
#define FDCAN_E0_RTR (1u << 29)
#define FDCAN_E0_STDID_SHIFT 18u
#define FDCAN_E0_EXTID_MASK 0x1FFFFFFFu
#define FDCAN_E1_FDF (1u << 21)
#define FDCAN_E1_DLC_SHIFT 16u

#endif /* STM32G431_REGS_H */

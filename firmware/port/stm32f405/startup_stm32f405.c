/* startup_stm32f405.c - reset and the vector table of the controller port.
 *
 * The table (RM0090 "Vector table for STM32F405xx/07xx and STM32F415xx/17xx"; PM0214
 * "Vector table"): the initial stack pointer, the 15 Cortex-M4 exception slots, then the 82
 * STM32F405 interrupt slots. The port's handlers sit at their IRQ numbers (CAN1_TX 19,
 * CAN1_RX0 20, TIM2 28; TIM3 29 in the QEMU build, its simulated drive); HardFault, NMI,
 * MemManage, BusFault, UsageFault and every other slot stop safely (board_fault_stop:
 * CAN off the bus, drive-enable low, no IWDG feed). tests/firmware/test_stm32f405_port.py
 * reads the linked table back.
 *
 * The FPU stays off (CPACR reset value): the port has no floating point, the tests check
 * there is no FPU instruction in the image, and one that crept in would fault (NOCP) here
 * instead of silently growing every exception frame by 72 bytes.
 */
#include <stddef.h>
#include <stdint.h>

#include "ctrl_board.h"

extern uint32_t _estack;
extern uint32_t _sidata;
extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _sbss;
extern uint32_t _ebss;

int main(void);
void Reset_Handler(void);
void fault_handler(void);
void HardFault_Handler(void);
void NMI_Handler(void);
void CAN1_TX_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);
void TIM2_IRQHandler(void);
#if defined(F405_QEMU)
void TIM3_IRQHandler(void);
#define T3 TIM3_IRQHandler
#else
#define T3 fault_handler
#endif

typedef void (*vector_t)(void);

#define VECTORS (16u + 82u)

/* .data from flash, .bss zeroed, then main. main returns only when the board or the
 * configuration failed: the controller then stays off the bus. */
void Reset_Handler(void)
{
    const uint32_t *src_p = &_sidata;
    uint32_t *dst_p;

    for (dst_p = &_sdata; dst_p < &_edata; dst_p++) {
        *dst_p = *src_p++;
    }
    for (dst_p = &_sbss; dst_p < &_ebss; dst_p++) {
        *dst_p = 0u;
    }
    (void)main();
    board_fault_stop();
}

/* MemManage, BusFault, UsageFault (disabled: they escalate to HardFault anyway), SVCall,
 * DebugMon, PendSV, SysTick and every unused IRQ. */
void fault_handler(void)
{
    board_fault_stop();
}

#define F fault_handler

/* Slot by slot, ten IRQs a row (the row's first IRQ number in its comment). The stack
 * pointer entry is an address, stored through the same type. */
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[VECTORS] = {
    (vector_t)(uintptr_t)&_estack, Reset_Handler,
    NMI_Handler, HardFault_Handler, F, F, F, /* NMI, HardFault, MemManage, BusFault, UsageFault */
    NULL, NULL, NULL, NULL,
    F, F, NULL, F, F, /* SVCall, DebugMon, -, PendSV, SysTick */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 0 */
    F, F, F, F, F, F, F, F, F, CAN1_TX_IRQHandler, /* IRQ 10 */
    CAN1_RX0_IRQHandler, F, F, F, F, F, F, F, TIM2_IRQHandler, T3, /* IRQ 20 */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 30 */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 40 */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 50 */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 60 */
    F, F, F, F, F, F, F, F, F, F, /* IRQ 70 */
    F, F, /* IRQ 80 */
};

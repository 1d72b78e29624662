/* startup_stm32g431.c - reset and the vector table of the example drive port.
 *
 * The table (RM0440 NVIC "Interrupt and exception vectors"; PM0214 "Vector table"): the
 * initial stack pointer, the 15 Cortex-M4 exception slots, then the 102 STM32G431
 * interrupt slots. The port's three handlers sit at their IRQ numbers (FDCAN1_IT0 21,
 * FDCAN1_IT1 22, TIM6_DAC 54); every other slot is default_handler, which stops the
 * bridges and halts (a debugger finds it there). tests/firmware/test_stm32_port.py reads
 * the linked table back.
 */
#include <stddef.h>
#include <stdint.h>

#include "stm32g431_regs.h"

extern uint32_t _estack;
extern uint32_t _sidata;
extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _sbss;
extern uint32_t _ebss;

int main(void);
void Reset_Handler(void);
void default_handler(void);
void FDCAN1_IT0_IRQHandler(void);
void FDCAN1_IT1_IRQHandler(void);
void TIM6_DAC_IRQHandler(void);
void board_fault_stop(void);

typedef void (*vector_t)(void);

#define VECTORS (16u + IRQ_COUNT)

/* The FPU first (hard-float ABI: any FP instruction before it would fault), then .data
 * from flash and .bss zeroed, then main. main returns only when the kit refused its
 * config: the bridges stay off. */
void Reset_Handler(void)
{
    const uint32_t *src_p = &_sidata;
    uint32_t *dst_p;

    SCB_CPACR |= SCB_CPACR_CP10_CP11_FULL;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (dst_p = &_sdata; dst_p < &_edata; dst_p++) {
        *dst_p = *src_p++;
    }
    for (dst_p = &_sbss; dst_p < &_ebss; dst_p++) {
        *dst_p = 0u;
    }
    (void)main();
    default_handler();
}

void default_handler(void)
{
    board_fault_stop();
    for (;;) {
        __asm__ volatile("bkpt #0");
    }
}

#define D default_handler

/* Slot by slot, ten IRQs a row (the row's first IRQ number in its comment). The stack
 * pointer entry is an address, stored through the same type. */
__attribute__((section(".isr_vector"), used)) static const vector_t vectors[VECTORS] = {
    (vector_t)(uintptr_t)&_estack, Reset_Handler,
    default_handler, default_handler, default_handler, default_handler, default_handler, /* NMI..UsageFault */
    NULL, NULL, NULL, NULL,
    default_handler, default_handler, NULL, default_handler, default_handler, /* SVCall, DebugMon, -, PendSV, SysTick */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 0 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 10 */
    D, FDCAN1_IT0_IRQHandler, FDCAN1_IT1_IRQHandler, D, D, D, D, D, D, D, /* IRQ 20 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 30 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 40 */
    D, D, D, D, TIM6_DAC_IRQHandler, D, D, D, D, D, /* IRQ 50 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 60 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 70 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 80 */
    D, D, D, D, D, D, D, D, D, D, /* IRQ 90 */
    D, D, /* IRQ 100 */
};

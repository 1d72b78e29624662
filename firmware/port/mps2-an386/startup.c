/* Cortex-M4 startup for mps2-an386: vector table, .data copy, .bss clear, main, exit. */
#include <stdint.h>

#include "semihost.h"

extern uint32_t _stack_top;
extern uint32_t _data_load;
extern uint32_t _data_start;
extern uint32_t _data_end;
extern uint32_t _bss_start;
extern uint32_t _bss_end;

int main(void);
void fm_reset_handler(void);
void fm_fault_handler(void);

void fm_reset_handler(void)
{
    const uint32_t *src = &_data_load;
    uint32_t *dst = &_data_start;
    while (dst < &_data_end) {
        *dst++ = *src++;
    }
    for (dst = &_bss_start; dst < &_bss_end; dst++) {
        *dst = 0u;
    }
    sh_exit(main());
}

/* Any fault ends the run with a message and a failing exit status. */
void fm_fault_handler(void)
{
    sh_write0("fault\n");
    sh_exit(3);
}

typedef void (*fm_vector_t)(void);

/* Initial stack pointer, then the handlers: reset, NMI, HardFault, MemManage, BusFault,
 * UsageFault. The stack pointer entry is an address, stored through the same type. */
__attribute__((section(".vectors"), used)) static const fm_vector_t fm_vectors[7] = {
    (fm_vector_t)(uintptr_t)&_stack_top, fm_reset_handler, fm_fault_handler, fm_fault_handler,
    fm_fault_handler, fm_fault_handler, fm_fault_handler,
};

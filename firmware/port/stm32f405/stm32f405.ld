/* stm32f405.ld - linker script of the controller port: STM32F405xG (RM0090 "Memory map" and
 * "Embedded Flash memory"): 1 MB flash at 0x08000000 in sectors 0-3 of 16 KB, 4 of 64 KB,
 * 5-11 of 128 KB; SRAM1 + SRAM2 (112 + 16 KB, contiguous) at 0x20000000; the 64 KB CCM at
 * 0x10000000 is not used. Sectors 10 and 11 hold the session counter (board_session) and are
 * kept out of the image. No heap: nothing allocates, so there is no heap region and no
 * _sbrk. The stack grows down from the top of SRAM; STACK_RESERVE bytes must stay free
 * below it (the link fails otherwise), more than the worst case the report computes. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 768K
    NVM   (r)   : ORIGIN = 0x080C0000, LENGTH = 256K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
STACK_RESERVE = 4K;

ENTRY(Reset_Handler)

SECTIONS
{
    .isr_vector :
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text :
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _sidata = LOADADDR(.data);
    .data :
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) :
    {
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    .noinit (NOLOAD) :
    {
        *(.noinit .noinit.*)
        . = ALIGN(4);
        _end_ram_used = .;
    } > RAM

    ASSERT(_end_ram_used + STACK_RESERVE <= _estack, "RAM: no room for the stack reserve")
}

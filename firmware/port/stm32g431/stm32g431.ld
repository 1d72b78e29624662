/* stm32g431.ld - linker script of the example drive port: STM32G431xB (RM0440 "Memory
 * organization": 128 KB flash at 0x08000000 in 2 KB pages, 32 KB SRAM at 0x20000000 with
 * CCM SRAM aliased at its top). The last two flash pages (62, 63) hold the session counter
 * (board_session) and are kept out of the image. No heap: nothing allocates, so there is no
 * heap region and no _sbrk. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 124K
    NVM   (r)   : ORIGIN = 0x0801F000, LENGTH = 4K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 32K
}

_estack = ORIGIN(RAM) + LENGTH(RAM);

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
}

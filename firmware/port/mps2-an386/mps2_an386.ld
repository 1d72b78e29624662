/* Linker script for QEMU's mps2-an386 (Arm MPS2 FPGA image AN386: Cortex-M4).
 * Code and constants in the 4 MB SSRAM1 at 0x00000000 (the board's "flash": the image is
 * loaded there), data, bss and the stack in the SSRAM2/3 at 0x20000000. No heap: the
 * firmware never allocates, so there is no heap region and no _sbrk. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

_stack_top = ORIGIN(RAM) + LENGTH(RAM);

ENTRY(fm_reset_handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _data_load = LOADADDR(.data);
    .data :
    {
        _data_start = .;
        *(.data .data.*)
        . = ALIGN(4);
        _data_end = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) :
    {
        _bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _bss_end = .;
    } > RAM
}

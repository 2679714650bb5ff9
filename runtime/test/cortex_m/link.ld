/*
 * link.ld - memory map of QEMU's mps2-an386 board (Arm MPS2 with the AN386 FPGA image,
 * Cortex-M4F; QEMU hw/arm/mps2.c, shared with AN385):
 *   0x00000000 .. 0x003fffff  ZBT SSRAM1, 4 MB: the vector table (VTOR = 0), code, constants
 *   0x20000000 .. 0x203fffff  ZBT SSRAM2&3, 4 MB: .data, .bss and the stack (full descending)
 * QEMU loads the ELF's segments and starts from the vector table at address 0: the initial SP
 * is word 0, the reset handler word 1. .data is loaded at its LMA in SSRAM1 and copied by
 * Reset_Handler (startup.c), as it would be from flash on a real part.
 */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

__stack_size = 64K;

SECTIONS
{
    .text :
    {
        KEEP(*(.isr_vector))
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx :
    {
        *(.ARM.exidx .ARM.exidx.* .gnu.linkonce.armexidx.*)
    } > FLASH

    .data :
    {
        . = ALIGN(4);
        __data_start = .;
        *(.data .data.*)
        . = ALIGN(4);
        __data_end = .;
    } > RAM AT > FLASH
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        __bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        __bss_end = .;
    } > RAM

    __stack_top = ORIGIN(RAM) + LENGTH(RAM);
    __stack_limit = __stack_top - __stack_size;
    ASSERT(__bss_end <= __stack_limit, "RAM overflow: .data + .bss reach into the stack")
}

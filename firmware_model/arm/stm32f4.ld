/* stm32f4.ld: the memory map of an STM32F407-class part (Cortex-M4F), for
 * the firmware image `make firmware-arm` links and the processor-in-the-loop
 * back-end runs (firmware_model/pil.py, docs/explanation/pil.md).
 *
 * FLASH: 1 MiB at 0x08000000 (code, constants, the initial values of .data).
 * SRAM:  128 KiB at 0x20000000 (SRAM1 + SRAM2: .data, .bss, the heap the PIL
 *        loader lays the controller's structures out in, and the stack).
 * The 64 KiB CCM at 0x10000000 is not used.
 */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

/* the regions, for the processor-in-the-loop loader */
_flash_origin = ORIGIN(FLASH);
_flash_length = LENGTH(FLASH);
_sram_origin = ORIGIN(SRAM);
_sram_length = LENGTH(SRAM);

/* the stack the firmware is given; the image's worst case must fit in it */
_stack_size = 8K;
_estack = ORIGIN(SRAM) + LENGTH(SRAM);

SECTIONS
{
    .isr_vector : {
        . = ALIGN(4);
        KEEP(*(.isr_vector))
    } > FLASH

    .text : {
        . = ALIGN(4);
        *(.text .text.*)
        *(.rodata .rodata.*)
        *(.glue_7 .glue_7t .eh_frame)
        . = ALIGN(4);
        _etext = .;
    } > FLASH

    .ARM.exidx : {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    _sidata = LOADADDR(.data);
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > SRAM AT > FLASH

    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(8);
        _ebss = .;
    } > SRAM

    /* from here to the stack: free SRAM (the PIL loader's heap) */
    _heap_start = .;
    _stack_limit = _estack - _stack_size;
    ASSERT(_heap_start <= _stack_limit, "SRAM overflow: .data + .bss leave no room for the stack")
}

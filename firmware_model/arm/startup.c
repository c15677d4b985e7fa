/* startup.c: the reset handler and the vector table of the firmware image
 * (firmware_model/arm/stm32f4.ld). Reset copies .data from flash, clears
 * .bss, turns the FPU on (CPACR: full access to CP10 and CP11) and idles:
 * the board's main loop (docs/how-to/real-board.md) calls fa_node_rx from its CAN
 * interrupt, and the processor-in-the-loop back-end calls fa_fw_init,
 * fa_fw_reset and fa_fw_tick directly (firmware_model/pil.py).
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

void Reset_Handler(void);
void Default_Handler(void);

#define CPACR (*(volatile uint32_t *)0xE000ED88u)

void Reset_Handler(void) {
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (uint32_t *dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb");
    for (;;) __asm__ volatile("wfi");
}

void Default_Handler(void) {
    for (;;) {
    }
}

/* initial stack pointer, reset, then NMI .. SysTick, all to the default handler */
__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&_estack), Reset_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler, Default_Handler, 0, Default_Handler,
    Default_Handler,
};

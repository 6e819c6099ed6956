/* STM32F405 startup: vector table, Reset_Handler (FPU on, .data copy, .bss clear, main), and
 * default handlers. Symbols from stm32f405.ld. */
#include <stdint.h>

#include "stm32f405_regs.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

void Reset_Handler(void);
void Default_Handler(void);
void HardFault_Handler(void) __attribute__((weak));
/* Handlers the HAL defines; any other vector runs Default_Handler. */
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void USART2_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));
void CAN1_RX0_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

#define N_IRQ 82u /* STM32F405: IRQ 0..81 (RM0090 table 61) */
typedef void (*vector_t)(void);

__attribute__((section(".isr_vector"), used)) const vector_t g_vectors[16u + N_IRQ] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler,   /* NMI */
    [3] = HardFault_Handler,
    [4] = Default_Handler,   /* MemManage */
    [5] = Default_Handler,   /* BusFault */
    [6] = Default_Handler,   /* UsageFault */
    [11] = Default_Handler,  /* SVCall */
    [12] = Default_Handler,  /* DebugMon */
    [14] = Default_Handler,  /* PendSV */
    [15] = SysTick_Handler,
    [16u + IRQ_CAN1_RX0] = CAN1_RX0_IRQHandler,
    [16u + IRQ_USART2] = USART2_IRQHandler,
};

/* Runs before .data/.bss exist: no globals, no FPU instructions before CPACR is set. */
__attribute__((noreturn, used)) void Reset_Handler(void)
{
    SCB_CPACR |= (0xFu << 20); /* CP10, CP11: full access (the FPU) */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    SCB_VTOR = (uint32_t)(uintptr_t)g_vectors;
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    (void)main();
    for (;;) {
        __asm__ volatile("wfi");
    }
}

/* Unexpected exception or interrupt: stop here (a debugger shows the active vector in IPSR). */
void Default_Handler(void)
{
    for (;;) {
    }
}

__attribute__((weak)) void HardFault_Handler(void)
{
    for (;;) {
    }
}

/* Cortex-M4 (STM32F405, QEMU netduinoplus2) platform of the solver bench: startup, SysTick as
 * the instruction counter under -icount shift=0 (calibrated with a loop of known length),
 * semihosting output and exit. Run:
 *   qemu-system-arm -M netduinoplus2 -display none -monitor none -serial null -icount shift=0 \
 *       -semihosting-config enable=on,target=native -kernel solver_bench_m4.elf */
#include <stdint.h>

#define REG32(a) (*(volatile uint32_t *)(a))
#define SYST_CSR REG32(0xE000E010u)
#define SYST_RVR REG32(0xE000E014u)
#define SYST_CVR REG32(0xE000E018u)
#define SCB_VTOR REG32(0xE000ED08u)
#define SCB_CPACR REG32(0xE000ED88u)

int sb_main(void);
extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

static uint32_t semihost(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}
void sb_puts(const char *s) { (void)semihost(0x04u, s); }
void sb_exit(int ok)
{
    (void)semihost(0x18u, (const void *)(uintptr_t)(ok ? 0x20026u : 0x20023u));
    for (;;) {
    }
}

static volatile uint32_t g_wraps;
void SysTick_Handler(void) { g_wraps++; }
void HardFault_Handler(void)
{
    sb_puts("{\"error\": \"HardFault\"}\n");
    sb_exit(0);
}
void Default_Handler(void)
{
    sb_puts("{\"error\": \"unexpected exception\"}\n");
    sb_exit(0);
}

static uint64_t ticks(void)
{
    uint32_t w, v;
    do {
        w = g_wraps;
        v = SYST_CVR;
    } while (w != g_wraps || (SYST_CSR & (1u << 16)));
    return (uint64_t)w * 0x1000000u + (0xFFFFFFu - v);
}

static uint64_t g_t0;
static uint64_t g_cal_ticks = 1u;
#define CAL_ITERS 1000000u /* 2 instructions each: subs, bne */

void sb_count_begin(void) { g_t0 = ticks(); }
uint64_t sb_count_end(void)
{
    const uint64_t d = ticks() - g_t0;
    return (d * 2u * CAL_ITERS + g_cal_ticks / 2u) / g_cal_ticks;
}

int main(void)
{
    uint32_t n = CAL_ITERS;
    uint64_t a, b;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = (1u << 2) | (1u << 1) | 1u; /* processor clock, interrupt, enable */
    a = ticks();
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n)::"cc");
    b = ticks();
    g_cal_ticks = (b > a) ? b - a : 1u;
    return sb_main();
}

typedef void (*vector_t)(void);
__attribute__((noreturn, used)) void Reset_Handler(void);
__attribute__((section(".isr_vector"), used)) const vector_t g_vectors[16] = {
    (vector_t)(uintptr_t)&_estack, Reset_Handler, Default_Handler, HardFault_Handler,
    Default_Handler, Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler,
    Default_Handler, 0, Default_Handler, SysTick_Handler,
};

__attribute__((noreturn, used)) void Reset_Handler(void)
{
    SCB_CPACR |= (0xFu << 20);
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    SCB_VTOR = (uint32_t)(uintptr_t)g_vectors;
    {
        const uint32_t *src = &_sidata;
        uint32_t *dst;
        for (dst = &_sdata; dst < &_edata;) *dst++ = *src++;
        for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    }
    (void)main();
    sb_exit(0);
    for (;;) {
    }
}

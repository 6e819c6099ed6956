/* SoftLoop firmware image for the STM32F405: init, then the control loop. The SysTick
 * interrupt runs fw_tick() every ms (hal_stm32_run_ticks); this main loop decodes the link
 * (fw_on_message, which masks the tick while it dispatches a frame: hal_tick_lock) and runs
 * fw_background(), the predictive step's solve, which the tick preempts: the 1 kHz pressure
 * loop runs on time while a step is being solved (core/firmware.h). SENSOR_ADC_BITS keeps its
 * default, 12 = ADC1's resolution.
 *
 * With -DSL_BENCH_TICKS=N the image runs N ticks in pressure mode with synthetic sensor
 * readings (fw_emu --bench-ticks' workload), then lets SysTick run the ticks while the main loop
 * is busy for 20 M instructions (busy_*: the SysTick interrupts of that time and the ticks they
 * ran, which must be equal), prints one JSON line over semihosting and exits with SYS_EXIT
 * (qemu-system-arm -M netduinoplus2 -semihosting-config enable=on,target=native).
 *
 * With -DSL_BOARD_HIL (the softloop_stm32f405_hil image) it runs in lockstep with the HIL
 * simulator over USART2 (processor in the loop; see hil_wait_for_input below): there the
 * HIL_SENSOR frame runs the tick, in this main loop, and the firmware solves a requested
 * predictive step before it decodes the next frame. */
#include <stdint.h>

#include "../../core/bench.h"
#include "../../core/firmware.h"
#include "../hal.h"
#include "hal_stm32f4.h"
#include "softloop_dbc.h"

#ifdef SL_BENCH_TICKS
/* ---- semihosting (ARM "Semihosting for AArch32 and AArch64", bkpt 0xAB on M-profile) ---- */
#define SYS_WRITE0 0x04u
#define SYS_ELAPSED 0x30u
#define SYS_EXIT 0x18u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u
#define ADP_STOPPED_RUNTIME_ERROR 0x20023u

static uint32_t semihost(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static void semihost_exit(int ok)
{
    (void)semihost(SYS_EXIT, (const void *)(uintptr_t)(ok ? ADP_STOPPED_APPLICATION_EXIT : ADP_STOPPED_RUNTIME_ERROR));
    for (;;) {
    }
}

/* ns since start; QEMU 7.2 answers from the host's clock, not the virtual one. */
static uint64_t semihost_elapsed(void)
{
    uint32_t t[2] = { 0u, 0u };
    if (semihost(SYS_ELAPSED, t) != 0u) return 0u;
    return ((uint64_t)t[1] << 32) | t[0];
}

void HardFault_Handler(void)
{
    (void)semihost(SYS_WRITE0, "{\"error\": \"HardFault\"}\n");
    semihost_exit(0);
}

static void run_bench(void)
{
    sl_bench_start();
    /* Instruction counts in QEMU: with -icount shift=0 its virtual clock advances 1 ns per
     * instruction, and SysTick counts that clock; a loop of a known instruction count gives the
     * SysTick counts per instruction, whatever clock QEMU gives SysTick. */
    const uint32_t calib_iters = 200000u; /* 2 instructions each: subs, bne */
    uint32_t n = calib_iters;
    const uint64_t q0 = hal_stm32_systick_count();
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n)::"cc");
    const uint64_t q1 = hal_stm32_systick_count();
    const uint32_t c0 = hal_cycle_count();
    const uint64_t e0 = semihost_elapsed();
    const uint64_t t0 = hal_stm32_systick_count();
    for (uint32_t k = 0; k < (uint32_t)SL_BENCH_TICKS; ++k) {
        hal_stm32_bench_set_adc(0, sl_bench_counts(0, k, 410u, 200u));
        hal_stm32_bench_set_adc(1, sl_bench_counts(1, k, 410u, 200u));
        sl_bench_host_heartbeat();
        fw_tick();
    }
    const uint64_t t1 = hal_stm32_systick_count();
    const uint64_t e1 = semihost_elapsed();
    const uint32_t cycles = hal_cycle_count() - c0;
    const uint64_t calib = q1 > q0 ? q1 - q0 : 1u;
    const uint64_t insn_per_tick = ((t1 - t0) * 2u * calib_iters + calib * SL_BENCH_TICKS / 2u) /
                                   (calib * (uint64_t)SL_BENCH_TICKS);
    const sl_fw_state_t *s = fw_state();
    const int bench_ok = s->sup.state == SL_STATE_PRESSURE; /* the bench's ticks (before the busy phase) */
    static char line[512];
    char *o = line;
    o = sl_bench_put_common(o, "stm32f405", (uint32_t)SL_BENCH_TICKS);
    o = sl_bench_put_s(o, ", \"sysclk_hz\": ");
    o = sl_bench_put_u64(o, hal_stm32_clocks()->sysclk_hz);
    o = sl_bench_put_s(o, ", \"dwt_cycles_per_tick\": ");
    o = sl_bench_put_u64(o, cycles / (uint32_t)SL_BENCH_TICKS);
    o = sl_bench_put_s(o, ", \"host_ns_per_tick\": ");
    o = sl_bench_put_u64(o, (e1 - e0) / (uint32_t)SL_BENCH_TICKS);
    o = sl_bench_put_s(o, ", \"systick_per_tick\": ");
    o = sl_bench_put_u64(o, (t1 - t0) / (uint32_t)SL_BENCH_TICKS);
    o = sl_bench_put_s(o, ", \"icount_insn_per_tick\": ");
    o = sl_bench_put_u64(o, insn_per_tick);
    {
        /* The real-time image's split (core/firmware.h): SysTick runs fw_tick() while the main
         * loop is busy for BUSY_ITERS x 2 instructions (a long predictive solve stands for it):
         * every SysTick interrupt of that time must have run one tick (none skipped). */
        const uint32_t busy_iters = 10000000u;
        const uint32_t tick0 = s->tick, irq0 = hal_stm32_systick_interrupts(), over0 = hal_stm32_overruns();
        hal_stm32_run_ticks();
        uint32_t b = busy_iters;
        __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(b)::"cc", "memory"); /* the ticks write fw_state() */
        const uint32_t irq1 = hal_stm32_systick_interrupts();
        const uint32_t tick1 = s->tick;
        o = sl_bench_put_s(o, ", \"busy_insn\": ");
        o = sl_bench_put_u64(o, 2u * (uint64_t)busy_iters);
        o = sl_bench_put_s(o, ", \"busy_systick_interrupts\": ");
        o = sl_bench_put_u64(o, irq1 - irq0);
        o = sl_bench_put_s(o, ", \"busy_ticks_run\": ");
        o = sl_bench_put_u64(o, tick1 - tick0);
        o = sl_bench_put_s(o, ", \"busy_overruns\": ");
        o = sl_bench_put_u64(o, hal_stm32_overruns() - over0);
    }
    o = sl_bench_put_s(o, "}\n");
    *o = '\0';
    (void)semihost(SYS_WRITE0, line);
    semihost_exit(bench_ok);
}
#endif

#ifdef SL_BOARD_HIL
/* The HIL image (softloop_stm32f405_hil.elf, cmake/targets.cmake): processor in the loop. The
 * simulator owns the clock: each HIL_SENSOR frame with LAST=1 runs one tick (fw_init
 * SL_CLOCK_LOCKSTEP; the portable firmware reads its counts instead of the ADC and answers with
 * HIL_ACTUATOR), so SysTick only counts. Between frames the core sleeps in WFI until an
 * interrupt (USART2 RX, SysTick: a CAN frame waits up to one SysTick period, CAN is polled);
 * PRIMASK is set around the check so that a byte that arrives
 * between the check and the WFI still wakes it (WFI wakes on a pending interrupt while masked). */
static void hil_wait_for_input(void)
{
    __asm__ volatile("cpsid i" ::: "memory");
    if (!hal_stm32_io_pending()) {
        __asm__ volatile("dsb\n\twfi" ::: "memory");
    }
    __asm__ volatile("cpsie i" ::: "memory");
}
#endif

int main(void)
{
    hal_stm32_init();
#ifdef SL_BOARD_HIL
    fw_init(SL_CLOCK_LOCKSTEP);
    for (;;) {
        hal_stm32_poll_links();
        (void)hal_stm32_take_tick(); /* the 1 kHz flag is not the clock here */
        fw_background(); /* nothing left: fw_on_message solved the step its frame requested */
        hil_wait_for_input();
    }
#else
    fw_init(SL_CLOCK_REALTIME);
#ifdef SL_BENCH_TICKS
    run_bench();
#endif
    hal_stm32_run_ticks(); /* from here fw_tick() runs in the SysTick interrupt */
    for (;;) {
        hal_stm32_poll_links();
        fw_background();
    }
#endif
}

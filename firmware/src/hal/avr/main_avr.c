/* SoftLoop firmware image for the ATmega2560: init, then the control loop.
 *
 * The Timer0 compare interrupt runs fw_tick() once per millisecond (hal_avr_run_ticks, with
 * the link's interrupts still enabled); this main loop decodes the frames from the bytes the
 * USART0 interrupt has queued (fw_on_message masks the tick while it dispatches one:
 * hal_tick_lock) and runs fw_background(), so no predictive work can stop the pressure loop
 * (core/firmware.h).
 *
 * SENSOR_ADC_BITS: this part's ADC has 10 bits. The image is built with
 * SL_SENSOR_ADC_BITS_DEFAULT=10 (cmake/targets.cmake), so sl_params_default() already gives
 * SENSOR_ADC_BITS = 10 and the matching 5 % / 95 % sensor bands (ADC_MIN_COUNTS 51,
 * ADC_MAX_COUNTS 972); main() checks that at boot and, failing that, sets them through
 * PARAM_SET like a host would (sl_params_set, which refuses an inconsistent set).
 *
 * With -DSL_BENCH_TICKS=N the image instead runs N ticks in pressure mode with synthetic sensor
 * readings, then lets Timer0 run the ticks while the main loop busy-waits 200 ms (busy_*: the
 * compare interrupts of that time and the ticks they ran, which must be equal), prints one JSON
 * line on USART0 and stops (cli; sleep: simavr exits there).
 *
 * With -DSL_BOARD_HIL (the softloop_atmega2560_hil image) it runs in lockstep with the HIL
 * simulator over USART0 (processor in the loop): the HIL_SENSOR frames run the ticks and carry
 * the sensor counts (the ADC is not started), HIL_ACTUATOR answers them, Timer0 only counts. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <stdint.h>

#include "../../core/bench.h"
#include "../../core/firmware.h"
#include "../hal.h"
#include "hal_avr.h"
#include "softloop_dbc.h"

static void send_to_fw(uint16_t id, const uint8_t *data, int len)
{
    sl_msg_t m;
    m.id = id;
    m.len = (uint8_t)len;
    for (int i = 0; i < len && i < (int)sizeof m.data; ++i) m.data[i] = data[i];
    fw_on_message(&m);
}

static void param_set(uint16_t id, float value)
{
    struct softloop_dbc_param_set_t p;
    uint8_t buf[8];
    softloop_dbc_param_set_init(&p);
    p.id = id;
    p.value = value;
    send_to_fw(SOFTLOOP_DBC_PARAM_SET_FRAME_ID, buf, softloop_dbc_param_set_pack(buf, &p, sizeof buf));
}

/* The ADC's resolution, should the image have been built without the 10-bit default. */
static void ensure_adc_bits(void)
{
    const sl_params_t *p = &fw_state()->params;
    if (p->sensor_adc_bits == HAL_AVR_ADC_BITS) {
        return;
    }
    /* band first (it must fit 10 bits before the resolution may drop), then the resolution */
    param_set(SOFTLOOP_DBC_PARAM_SET_ID_ADC_MIN_COUNTS_CHOICE, 51.0f);
    param_set(SOFTLOOP_DBC_PARAM_SET_ID_ADC_MAX_COUNTS_CHOICE, 972.0f);
    param_set(SOFTLOOP_DBC_PARAM_SET_ID_SENSOR_ADC_BITS_CHOICE, (float)HAL_AVR_ADC_BITS);
}

#ifdef SL_BENCH_TICKS
static void run_bench(void)
{
    sl_bench_start();
    /* fw_emu's bench readings (410 + k % 200 of 12 bits) at 10 bits: sl_bench_counts(c, k, 103,
     * 50), made incrementally (103 + k % 50 and 103 + 7 k % 25), so that the cycles counted are the
     * tick's and not two 32-bit divisions of the synthetic input per tick (~1,200 cycles here; the
     * real image's readings come from the ADC); checked against sl_bench_counts after the loop */
    uint16_t r0 = 0u, r1 = 0u;
    const uint32_t c0 = hal_cycle_count();
    for (uint32_t k = 0; k < (uint32_t)SL_BENCH_TICKS; ++k) {
        hal_avr_bench_set_adc(0, (uint16_t)(103u + r0));
        hal_avr_bench_set_adc(1, (uint16_t)(103u + r1));
        sl_bench_host_heartbeat();
        fw_tick();
        if (++r0 == 50u) r0 = 0u;
        r1 = (uint16_t)(r1 + 7u);
        if (r1 >= 25u) r1 = (uint16_t)(r1 - 25u);
    }
    const uint32_t cycles = hal_cycle_count() - c0;
    if (sl_bench_counts(0, (uint32_t)SL_BENCH_TICKS, 103u, 50u) != (uint16_t)(103u + r0) ||
        sl_bench_counts(1, (uint32_t)SL_BENCH_TICKS, 103u, 50u) != (uint16_t)(103u + r1)) {
        hal_avr_bench_puts("{\"error\": \"bench readings differ from sl_bench_counts\"}\n");
        return;
    }
    static char line[320];
    char *o = line;
    o = sl_bench_put_common(o, "atmega2560", (uint32_t)SL_BENCH_TICKS);
    o = sl_bench_put_s(o, ", \"cycles_per_tick\": ");
    o = sl_bench_put_u64(o, cycles / (uint32_t)SL_BENCH_TICKS);
    {
        /* The real-time image's split (core/firmware.h): Timer0 runs fw_tick() while the main
         * loop is busy for BUSY_MS ms (a long predictive solve stands for it): the ticks run
         * and the compare interrupts of that time, which are equal unless a tick overran. */
        const uint32_t busy_ms = 200u;
        const uint32_t tick0 = fw_state()->tick, irq0 = hal_avr_timer_interrupts();
        const uint16_t over0 = hal_avr_overruns();
        hal_avr_run_ticks();
        while (hal_avr_timer_interrupts() - irq0 < busy_ms) {
        }
        const uint32_t irq1 = hal_avr_timer_interrupts();
        const uint32_t tick1 = fw_state()->tick;
        o = sl_bench_put_s(o, ", \"busy_timer_interrupts\": ");
        o = sl_bench_put_u64(o, irq1 - irq0);
        o = sl_bench_put_s(o, ", \"busy_ticks_run\": ");
        o = sl_bench_put_u64(o, tick1 - tick0);
        o = sl_bench_put_s(o, ", \"busy_overruns\": ");
        o = sl_bench_put_u64(o, (uint16_t)(hal_avr_overruns() - over0));
    }
    o = sl_bench_put_s(o, "}\n");
    *o = '\0';
    hal_avr_bench_puts(line);
}
#endif

int main(void)
{
    hal_avr_init();
#ifdef SL_BOARD_HIL
    fw_init(SL_CLOCK_LOCKSTEP); /* processor in the loop: HIL_SENSOR (LAST=1) runs the tick */
#else
    fw_init(SL_CLOCK_REALTIME);
#endif
    ensure_adc_bits();
#ifdef SL_BENCH_TICKS
    run_bench();
    for (volatile uint16_t i = 0; i < 2000u; ++i) {
    } /* let the last byte leave the shift register */
    cli();
    SMCR = (uint8_t)(SLEEP_MODE_PWR_DOWN | (1u << SE)); /* set_sleep_mode + sleep_enable */
    sleep_cpu();
    for (;;) {
    }
#elif defined(SL_BOARD_HIL)
    for (;;) {
        hal_avr_poll_link();
        (void)hal_avr_take_tick(); /* the 1 kHz flag is not the clock here */
        fw_background();           /* nothing left: fw_on_message solved what its frame requested */
        /* no SLEEP between frames: simavr 1.6 simulates an idle-sleeping ATmega2560 about 2.5x
         * slower than this polling loop (measured: 5.8 vs 15 M cycles per wall second; a cycle
         * timer fires every cycle while it sleeps), and that time is the loop's latency */
    }
#else
    hal_avr_run_ticks(); /* from here fw_tick() runs in the Timer0 compare interrupt */
    for (;;) {
        hal_avr_poll_link();
        fw_background();
    }
#endif
}

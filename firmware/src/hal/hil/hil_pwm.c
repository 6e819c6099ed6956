/* The PWM timer model of the emulated boards (hil_pwm.h): fw_emu's HAL and the HIL board images. */
#include "hil_pwm.h"

#include <math.h>
#include <stddef.h>

#include "../../core/sl_config.h"

static sl_pwm_t g_inlet[SL_MAX_CHAMBERS];
static sl_pwm_t g_exhaust[SL_MAX_CHAMBERS];
static uint16_t g_on_in[SL_MAX_CHAMBERS];
static uint16_t g_on_ex[SL_MAX_CHAMBERS];
static uint64_t g_tick_start_us;
static bool g_ready;

void sl_pwm_init(sl_pwm_t *t)
{
    t->period_start_us = 0u;
    t->period_us = 10000u;
    t->latched = 0.0f;
    t->pending = 0.0f;
}

uint16_t sl_pwm_on_us(sl_pwm_t *t, uint64_t t_us, uint32_t dt_us)
{
    const uint64_t end = t_us + dt_us;
    uint64_t on = 0u;
    if (t->period_us == 0u) {
        return 0u;
    }
    /* catch up to the period containing t_us: a new duty takes effect at each period start */
    while (t->period_start_us + t->period_us <= t_us) {
        t->period_start_us += t->period_us;
        t->latched = t->pending;
    }
    for (uint64_t ps = t->period_start_us; ps < end; ps += t->period_us) {
        if (ps != t->period_start_us) {
            t->period_start_us = ps;
            t->latched = t->pending;
        }
        const uint64_t on_end = ps + (uint64_t)lroundf(t->latched * (float)t->period_us);
        const uint64_t a = ps > t_us ? ps : t_us;
        const uint64_t b = on_end < end ? on_end : end;
        if (b > a) {
            on += b - a;
        }
    }
    return (uint16_t)(on > dt_us ? dt_us : on);
}

void sl_pwm_force(sl_pwm_t *t, float level)
{
    /* the output changes now: the running period goes on at this level, and so do the next
     * ones until the firmware writes another duty */
    t->latched = level;
    t->pending = level;
}

void sl_hil_pwm_tick_begin(uint32_t tick)
{
    const uint64_t start_us = (uint64_t)(tick - 1u) * SL_TICK_US;
    /* first tick, or the firmware restarted its clock (fw_init again): restart the timers */
    if (!g_ready || start_us < g_tick_start_us) {
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
            sl_pwm_init(&g_inlet[c]);
            sl_pwm_init(&g_exhaust[c]);
        }
        g_ready = true;
    }
    g_tick_start_us = start_us;
}

static void set_timer(sl_pwm_t *t, float duty, uint32_t period_us)
{
    if (!(duty >= 0.0f)) duty = 0.0f; /* NaN-safe */
    if (duty > 1.0f) duty = 1.0f;
    t->pending = duty;
    if (t->period_us != period_us) {
        /* a period change restarts the timer at the current tick */
        t->period_us = period_us;
        t->period_start_us = g_tick_start_us;
        t->latched = duty;
    }
}

void sl_hil_pwm_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    if (!g_ready) {
        sl_hil_pwm_tick_begin(1u);
    }
    uint32_t period_us = (uint32_t)lroundf(period_s * 1.0e6f);
    if (period_us == 0u) period_us = SL_TICK_US;
    set_timer(&g_inlet[chamber], inlet_duty, period_us);
    set_timer(&g_exhaust[chamber], exhaust_duty, period_us);
    g_on_in[chamber] = sl_pwm_on_us(&g_inlet[chamber], g_tick_start_us, SL_TICK_US);
    g_on_ex[chamber] = sl_pwm_on_us(&g_exhaust[chamber], g_tick_start_us, SL_TICK_US);
}

void sl_hil_pwm_force_safe(uint8_t chamber, bool exhaust_open)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    if (!g_ready) {
        sl_hil_pwm_tick_begin(1u);
    }
    sl_pwm_force(&g_inlet[chamber], 0.0f);
    sl_pwm_force(&g_exhaust[chamber], exhaust_open ? 1.0f : 0.0f);
    /* the firmware forces in its tick's checks, right after reading the sensors: the whole
     * tick is reported at the forced levels */
    g_on_in[chamber] = 0u;
    g_on_ex[chamber] = exhaust_open ? (uint16_t)SL_TICK_US : 0u;
}

void sl_hil_pwm_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us)
{
    if (inlet_us == NULL || exhaust_us == NULL) {
        return;
    }
    if (chamber >= SL_MAX_CHAMBERS) {
        *inlet_us = 0u;
        *exhaust_us = 0u;
        return;
    }
    *inlet_us = g_on_in[chamber];
    *exhaust_us = g_on_ex[chamber];
}

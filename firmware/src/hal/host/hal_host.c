/* Host HAL: sensors and valves of the emulated board. The HIL simulator supplies sensor
 * readings through HIL_SENSOR frames (handled by the portable firmware); the valves are a
 * software model of the board's PWM timers, reported per tick in HIL_ACTUATOR frames. */
#include "hal_host.h"

#include <fcntl.h>
#include <math.h>
#include <stddef.h>
#include <time.h>
#include <unistd.h>

#include "../../core/sl_config.h"
#include "../hal.h"

static hal_host_tx_fn g_tx;
static void *g_tx_ctx;
static uint16_t g_adc[SL_MAX_CHAMBERS] = { 410, 410, 410, 410, 410, 410, 410, 410 };
static int32_t g_enc[SL_MAX_CHAMBERS];
static uint8_t g_enc_fail; /* bit c: channel c reads as not wired */
static hal_host_pwm_t g_inlet[SL_MAX_CHAMBERS];
static hal_host_pwm_t g_exhaust[SL_MAX_CHAMBERS];
static uint16_t g_on_in[SL_MAX_CHAMBERS];
static uint16_t g_on_ex[SL_MAX_CHAMBERS];
static uint64_t g_tick_start_us;
static int g_pwm_ready;

void hal_host_set_link(hal_host_tx_fn fn, void *ctx)
{
    g_tx = fn;
    g_tx_ctx = ctx;
}

void hal_host_set_adc(uint8_t chamber, uint16_t counts)
{
    if (chamber < SL_MAX_CHAMBERS) {
        g_adc[chamber] = counts;
    }
}

void hal_host_set_encoder(uint8_t channel, int32_t counts, int ok)
{
    if (channel < SL_MAX_CHAMBERS) {
        g_enc[channel] = counts;
        if (ok) {
            g_enc_fail = (uint8_t)(g_enc_fail & ~(1u << channel));
        } else {
            g_enc_fail = (uint8_t)(g_enc_fail | (1u << channel));
        }
    }
}

sl_err_t hal_encoder_read(uint8_t channel, int32_t *counts)
{
    if (counts == NULL) {
        return SL_ERR_NULL;
    }
    if (channel >= SL_MAX_CHAMBERS) {
        return SL_ERR_RANGE;
    }
    if (g_enc_fail & (1u << channel)) {
        return SL_ERR_IO;
    }
    *counts = g_enc[channel];
    return SL_OK;
}

void hal_host_pwm_init(hal_host_pwm_t *t)
{
    t->period_start_us = 0u;
    t->period_us = 10000u;
    t->latched = 0.0f;
    t->pending = 0.0f;
}

uint16_t hal_host_pwm_on_us(hal_host_pwm_t *t, uint64_t t_us, uint32_t dt_us)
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

void hal_host_pwm_force(hal_host_pwm_t *t, float level)
{
    /* the output changes now: the running period goes on at this level, and so do the next
     * ones until the firmware writes another duty */
    t->latched = level;
    t->pending = level;
}

void hal_tick_begin(uint32_t tick)
{
    const uint64_t start_us = (uint64_t)(tick - 1u) * SL_TICK_US;
    /* first tick, or the firmware restarted its clock (fw_init again): restart the timers */
    if (!g_pwm_ready || start_us < g_tick_start_us) {
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
            hal_host_pwm_init(&g_inlet[c]);
            hal_host_pwm_init(&g_exhaust[c]);
        }
        g_pwm_ready = 1;
    }
    g_tick_start_us = start_us;
}

sl_err_t hal_adc_read(uint8_t chamber, uint16_t *counts)
{
    if (counts == NULL) {
        return SL_ERR_NULL;
    }
    if (chamber >= SL_MAX_CHAMBERS) {
        return SL_ERR_RANGE;
    }
    *counts = g_adc[chamber];
    return SL_OK;
}

static void set_timer(hal_host_pwm_t *t, float duty, uint32_t period_us)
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

void hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    if (!g_pwm_ready) {
        hal_tick_begin(1u);
    }
    uint32_t period_us = (uint32_t)lroundf(period_s * 1.0e6f);
    if (period_us == 0u) period_us = SL_TICK_US;
    set_timer(&g_inlet[chamber], inlet_duty, period_us);
    set_timer(&g_exhaust[chamber], exhaust_duty, period_us);
    g_on_in[chamber] = hal_host_pwm_on_us(&g_inlet[chamber], g_tick_start_us, SL_TICK_US);
    g_on_ex[chamber] = hal_host_pwm_on_us(&g_exhaust[chamber], g_tick_start_us, SL_TICK_US);
}

void hal_valves_force_safe(uint8_t chamber, bool exhaust_open)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    if (!g_pwm_ready) {
        hal_tick_begin(1u);
    }
    hal_host_pwm_force(&g_inlet[chamber], 0.0f);
    hal_host_pwm_force(&g_exhaust[chamber], exhaust_open ? 1.0f : 0.0f);
    /* the firmware forces in its tick's checks, right after reading the sensors: the whole
     * tick is reported at the forced levels */
    g_on_in[chamber] = 0u;
    g_on_ex[chamber] = exhaust_open ? (uint16_t)SL_TICK_US : 0u;
}

void hal_valves_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us)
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

sl_err_t hal_link_send(const sl_msg_t *msg)
{
    if (msg == NULL) {
        return SL_ERR_NULL;
    }
    if (g_tx == NULL) {
        return SL_OK; /* no link attached (unit tests): the message goes nowhere */
    }
    return g_tx(msg, g_tx_ctx);
}

/* xorshift32 state of the boot ids: seeded once from /dev/urandom, the pid and the clocks */
static uint32_t g_boot_rng;
static uint8_t g_boot_id;

uint8_t hal_boot_id(void)
{
    if (g_boot_rng == 0u) {
        uint32_t seed = 0u;
        const int fd = open("/dev/urandom", O_RDONLY | O_CLOEXEC);
        if (fd >= 0) {
            if (read(fd, &seed, sizeof seed) != (ssize_t)sizeof seed) {
                seed = 0u;
            }
            (void)close(fd);
        }
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        seed ^= (uint32_t)getpid() * 2654435761u;
        seed ^= (uint32_t)ts.tv_sec ^ ((uint32_t)ts.tv_nsec << 7);
        g_boot_rng = seed != 0u ? seed : 0x9E3779B9u;
    }
    g_boot_rng ^= g_boot_rng << 13;
    g_boot_rng ^= g_boot_rng >> 17;
    g_boot_rng ^= g_boot_rng << 5;
    uint8_t id = (uint8_t)(g_boot_rng ^ (g_boot_rng >> 8) ^ (g_boot_rng >> 16) ^ (g_boot_rng >> 24));
    if (id == g_boot_id) {
        id = (uint8_t)(id + 1u); /* never the previous boot's id: a reboot always shows */
    }
    if (id == 0u) {
        id = (uint8_t)(g_boot_id == 1u ? 2u : 1u); /* 0 means "not booted" */
    }
    g_boot_id = id;
    return id;
}

uint32_t hal_cycle_count(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec);
}

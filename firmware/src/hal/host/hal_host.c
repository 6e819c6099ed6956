/* Host HAL: sensors and valves of the emulated board. The HIL simulator supplies sensor
 * readings through HIL_SENSOR frames (handled by the portable firmware); the valves are a
 * software model of the board's PWM timers (hal/hil/hil_pwm.h, the same model as the board
 * images built for the loop), reported per tick in HIL_ACTUATOR frames. */
#include "hal_host.h"

#include <fcntl.h>
#include <stddef.h>
#include <time.h>
#include <unistd.h>

#include "../../core/sl_config.h"
#include "../hal.h"
#include "../hil/hil_pwm.h"

static hal_host_tx_fn g_tx;
static void *g_tx_ctx;
static uint16_t g_adc[SL_MAX_CHAMBERS] = { 410, 410, 410, 410, 410, 410, 410, 410 };
static int32_t g_enc[SL_MAX_CHAMBERS];
static uint8_t g_enc_fail; /* bit c: channel c reads as not wired */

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

void hal_tick_begin(uint32_t tick)
{
    sl_hil_pwm_tick_begin(tick);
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

void hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s)
{
    sl_hil_pwm_set(chamber, inlet_duty, exhaust_duty, period_s);
}

void hal_valves_force_safe(uint8_t chamber, bool exhaust_open)
{
    sl_hil_pwm_force_safe(chamber, exhaust_open);
}

void hal_valves_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us)
{
    sl_hil_pwm_on_time_us(chamber, inlet_us, exhaust_us);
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

static hal_host_cycle_hook_fn g_cycle_hook;
static void *g_cycle_ctx;
static uint32_t g_cycle_offset; /* hal_host_advance_cycles: ns added to the clock */
static int g_cycle_virtual;     /* hal_host_virtual_cycles: the clock is g_cycle_offset alone */

void hal_host_set_cycle_hook(hal_host_cycle_hook_fn fn, void *ctx)
{
    g_cycle_hook = fn;
    g_cycle_ctx = ctx;
}

void hal_host_advance_cycles(uint32_t ns) { g_cycle_offset += ns; }

void hal_host_virtual_cycles(int on) { g_cycle_virtual = on; }

uint32_t hal_cycle_count(void)
{
    static int in_hook;
    if (g_cycle_hook != NULL && !in_hook) {
        in_hook = 1;
        g_cycle_hook(g_cycle_ctx); /* a test's stand-in for the interrupts that preempt a solve */
        in_hook = 0;
    }
    if (g_cycle_virtual) {
        return g_cycle_offset;
    }
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec) + g_cycle_offset;
}

uint32_t hal_cycles_per_ms(void) { return 1000000u; /* hal_cycle_count is in ns */ }

/* One thread: the tick never preempts the dispatch or fw_background (hal.h). */
uint32_t hal_tick_lock(void) { return 0u; }

void hal_tick_unlock(uint32_t saved) { (void)saved; }

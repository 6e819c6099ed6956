/* Host (emulator) HAL: what the links and main_emu.c use besides hal.h. */
#ifndef SL_HAL_HOST_H
#define SL_HAL_HOST_H

#include <stdint.h>
#include "../../comm/frame.h"
#include "../../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The active link's transmit function (set by main_emu.c). */
typedef sl_err_t (*hal_host_tx_fn)(const sl_msg_t *msg, void *ctx);
void hal_host_set_link(hal_host_tx_fn fn, void *ctx);

/* Counts returned by hal_adc_read when no HIL frames arrive (0 Pa on the default sensor). */
void hal_host_set_adc(uint8_t chamber, uint16_t counts);
/* Counts returned by hal_encoder_read when no HIL_ENCODER frames arrive (tests inject them;
 * 0 at start). ok = 0 makes the channel read as not wired (SL_ERR_IO). */
void hal_host_set_encoder(uint8_t channel, int32_t counts, int ok);

/* Host PWM timer model: edge-aligned PWM, a new duty is latched at the start of each period,
 * the valve is open for the first duty*period of the period. Returns the open time, in
 * microseconds, within the window [t_us, t_us + dt_us). Exposed for the unit tests. */
typedef struct {
    uint64_t period_start_us;
    uint32_t period_us;
    float latched;  /* duty of the current period */
    float pending;  /* duty written by the firmware, latched at the next period start */
} hal_host_pwm_t;
void hal_host_pwm_init(hal_host_pwm_t *t);
/* The fail-safe override (hal_valves_force_safe): the output goes to level (0 or 1) at once,
 * mid-period, and stays there until another duty is written and latched. */
void hal_host_pwm_force(hal_host_pwm_t *t, float level);
uint16_t hal_host_pwm_on_us(hal_host_pwm_t *t, uint64_t t_us, uint32_t dt_us);

#ifdef __cplusplus
}
#endif

#endif

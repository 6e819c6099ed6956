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

/* Tests: fn(ctx) runs at every hal_cycle_count() call (not nested), before the clock is read.
 * The QP reads the clock before each iteration, so a test's fn that calls fw_tick() stands in
 * for the board's 1 kHz timer interrupt preempting a solve in fw_background(). NULL: none. */
typedef void (*hal_host_cycle_hook_fn)(void *ctx);
void hal_host_set_cycle_hook(hal_host_cycle_hook_fn fn, void *ctx);
/* Tests: moves hal_cycle_count() ahead by ns (wall time a test makes a solve appear to take). */
void hal_host_advance_cycles(uint32_t ns);
/* Tests: on != 0: hal_cycle_count() is a virtual clock that only hal_host_advance_cycles moves
 * (the real-time deadline without the wall clock: deterministic tests); 0: CLOCK_MONOTONIC. */
void hal_host_virtual_cycles(int on);

/* The valves' PWM timer model is hal/hil/hil_pwm.h (sl_pwm_*, shared with the HIL board images). */

#ifdef __cplusplus
}
#endif

#endif

/* The valve PWM of a board image built for the loop (-DSL_BOARD_HIL, cmake/targets.cmake: the
 * softloop_<target>_hil images): the same software model of the PWM timers as fw_emu's
 * (hal/host/hal_host.c), so that HIL_ACTUATOR reports the same per-tick on-times for the same
 * duties on every target and the traces of fw_emu, QEMU and simavr can be compared.
 *
 * Edge-aligned PWM; a new duty is latched at the start of the next period; a period change
 * restarts the timer at the current tick; the fail-safe override goes to its level at once,
 * mid-period, and the whole tick in which it is called is reported at the forced levels.
 * The board's HAL still drives its real timers as in the production image; this model only
 * answers hal_valves_on_time_us. Ticks come from hal_tick_begin (tick k covers
 * [(k - 1) ms, k ms)). Plain C99, no platform headers: the host, the AVR and the M4 compile it. */
#ifndef SL_HIL_PWM_H
#define SL_HIL_PWM_H

#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

void sl_hil_pwm_tick_begin(uint32_t tick);
void sl_hil_pwm_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s);
void sl_hil_pwm_force_safe(uint8_t chamber, bool exhaust_open);
void sl_hil_pwm_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us);

#ifdef __cplusplus
}
#endif

#endif

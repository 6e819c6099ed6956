/* The software model of the valve PWM timers that the emulated boards report: fw_emu's HAL
 * (hal/host/hal_host.c) and the board images built for the loop (-DSL_BOARD_HIL,
 * cmake/targets.cmake: the softloop_<target>_hil images) both answer hal_valves_on_time_us from
 * it, so that HIL_ACTUATOR reports the same per-tick on-times for the same duties on every target
 * and the traces of fw_emu, QEMU and simavr can be compared.
 *
 * Edge-aligned PWM; a new duty is latched at the start of the next period; a period change
 * restarts the timer at the current tick; the fail-safe override goes to its level at once,
 * mid-period, and the whole tick in which it is called is reported at the forced levels.
 * A board's HAL still drives its real timers as in the production image; this model only
 * answers hal_valves_on_time_us. Ticks come from hal_tick_begin (tick k covers
 * [(k - 1) ms, k ms)). Plain C99, no platform headers: the host, the AVR and the M4 compile it. */
#ifndef SL_HIL_PWM_H
#define SL_HIL_PWM_H

#include <stdbool.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* One timer: the valve is open for the first duty*period of each period. */
typedef struct {
    uint64_t period_start_us;
    uint32_t period_us;
    float latched;  /* duty of the current period */
    float pending;  /* duty written by the firmware, latched at the next period start */
} sl_pwm_t;
/* a 10 ms period, closed */
void sl_pwm_init(sl_pwm_t *t);
/* The fail-safe override: the output goes to level (0 or 1) at once, mid-period, and stays
 * there until another duty is written and latched. */
void sl_pwm_force(sl_pwm_t *t, float level);
/* The open time, in microseconds, within the window [t_us, t_us + dt_us). */
uint16_t sl_pwm_on_us(sl_pwm_t *t, uint64_t t_us, uint32_t dt_us);

/* The board's timers, one inlet and one exhaust per chamber (hal_tick_begin, hal_valves_set,
 * hal_valves_force_safe and hal_valves_on_time_us call these). */
void sl_hil_pwm_tick_begin(uint32_t tick);
void sl_hil_pwm_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s);
void sl_hil_pwm_force_safe(uint8_t chamber, bool exhaust_open);
void sl_hil_pwm_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us);

#ifdef __cplusplus
}
#endif

#endif

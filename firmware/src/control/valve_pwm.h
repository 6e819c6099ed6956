/* Valve PWM driver: a PID command u in [-1, 1] -> duty of the inlet/exhaust valve pair.
 *
 * |u| < dead_band           -> both valves closed (duty 0)
 * u > 0                      -> inlet duty = u, exhaust closed
 * u < 0                      -> exhaust duty = -u, inlet closed
 * on-time duty*period shorter than min_pulse_s: rounded to 0 if below min_pulse_s/2, else to
 * min_pulse_s (the valve cannot open for less); off-time shorter than min_pulse_s likewise
 * rounds to fully open or to min_pulse_s off. The two valves are never open together.
 * Boundaries: |u| == dead_band is outside the band (active); exactly half a min pulse rounds up
 * (to min_pulse_s on, resp. min_pulse_s off). Duty = |u|, not rescaled over the dead band.
 */
#ifndef SL_VALVE_PWM_H
#define SL_VALVE_PWM_H

#include <stdint.h>

#include "../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float period_s;     /* PWM period, > 0 */
    float min_pulse_s;  /* shortest valve opening, 0 <= min_pulse_s <= period_s/2 */
    float dead_band;    /* 0 <= dead_band < 1, in units of u */
} sl_pwm_config_t;

typedef struct {
    float inlet;   /* duty in [0, 1] */
    float exhaust; /* duty in [0, 1] */
} sl_valve_duty_t;

sl_err_t sl_pwm_config_check(const sl_pwm_config_t *cfg);
/* Non-finite u: SL_ERR_NONFINITE and both duties 0. u outside [-1, 1] is clamped (SL_OK).
 * cfg is validated on every call: an invalid cfg returns its sl_pwm_config_check error and both
 * duties 0; NULL out returns SL_ERR_NULL. */
sl_err_t sl_pwm_command(const sl_pwm_config_t *cfg, float u, sl_valve_duty_t *out);

/* A configuration checked once and its per-call constants, for a caller that commands the same cfg
 * at every tick (on the ATmega2560 the check and these products are a tenth of a soft-float tick):
 * sl_pwm_prepare checks cfg (sl_pwm_config_check's errors; *out untouched on error) and stores it
 * with min_pulse_s / 2, min_pulse_s / period_s and 1 - that, computed as sl_pwm_command computes
 * them. sl_pwm_command_prepared then gives the same duties as sl_pwm_command(&p->cfg, ...) for
 * every u, bit for bit (its comparisons of the non-negative times and duties are done on their
 * bits, which order them as the float comparisons do). NULL p or out: SL_ERR_NULL; non-finite u:
 * SL_ERR_NONFINITE and both duties 0. */
typedef struct {
    sl_pwm_config_t cfg;
    uint32_t period_bits, min_pulse_bits, half_pulse_bits, dead_band_bits; /* (+0 for -0) */
    float m;        /* min_pulse_s / period_s: the duty of one minimum pulse */
    float one_m;    /* 1 - m */
} sl_pwm_prepared_t;

sl_err_t sl_pwm_prepare(const sl_pwm_config_t *cfg, sl_pwm_prepared_t *out);
sl_err_t sl_pwm_command_prepared(const sl_pwm_prepared_t *p, float u, sl_valve_duty_t *out);

#ifdef __cplusplus
}
#endif

#endif

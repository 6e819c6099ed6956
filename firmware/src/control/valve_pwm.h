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

#ifdef __cplusplus
}
#endif

#endif

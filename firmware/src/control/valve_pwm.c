/* Valve PWM driver: PID command u -> inlet/exhaust duty pair. See valve_pwm.h for the rules.
 *
 * The min-pulse rules are evaluated in duty units: m = min_pulse_s / period_s (m <= 0.5).
 *   0 < d < m/2        -> 0      (on-time too short, below half a min pulse)
 *   m/2 <= d < m       -> m      (rounded up to one min pulse; exactly half-way rounds up)
 *   off = 1-d:
 *   m/2 <= off < m     -> 1 - m  (off-time rounded up to one min pulse; half-way rounds up)
 *   off < m/2          -> 1      (off-time below half a min pulse: fully open)
 * The dead band is applied to |u| before that (|u| == dead_band is outside the band); duty is
 * |u| itself, not rescaled over the band.
 */
#include "valve_pwm.h"

#include <math.h>
#include <stddef.h>

sl_err_t sl_pwm_config_check(const sl_pwm_config_t *cfg)
{
    if (cfg == NULL) {
        return SL_ERR_NULL;
    }
    if (!isfinite(cfg->period_s) || !isfinite(cfg->min_pulse_s) || !isfinite(cfg->dead_band)) {
        return SL_ERR_NONFINITE;
    }
    if (!(cfg->period_s > 0.0f) || cfg->min_pulse_s < 0.0f ||
        cfg->min_pulse_s > 0.5f * cfg->period_s || cfg->dead_band < 0.0f ||
        !(cfg->dead_band < 1.0f)) {
        return SL_ERR_RANGE;
    }
    return SL_OK;
}

sl_err_t sl_pwm_command(const sl_pwm_config_t *cfg, float u, sl_valve_duty_t *out)
{
    sl_err_t err;
    float mag;
    float duty;
    float m;

    if (out == NULL) {
        return SL_ERR_NULL;
    }
    out->inlet = 0.0f;
    out->exhaust = 0.0f;
    err = sl_pwm_config_check(cfg);
    if (err != SL_OK) {
        return err;
    }
    if (!isfinite(u)) {
        return SL_ERR_NONFINITE;
    }

    mag = fabsf(u);
    if (mag > 1.0f) {
        mag = 1.0f;
    }
    if (mag < cfg->dead_band || mag == 0.0f) {
        return SL_OK;
    }

    duty = mag;
    if (cfg->min_pulse_s > 0.0f) {
        /* compare times (duty * period against the minimum pulse): the division that gives the
         * minimum pulse as a duty is only needed when a pulse is rounded */
        const float on_s = duty * cfg->period_s;
        const float off_s = cfg->period_s - on_s;
        const float half_s = 0.5f * cfg->min_pulse_s;
        if (on_s < cfg->min_pulse_s) {
            if (on_s < half_s) {
                duty = 0.0f;
            } else {
                m = cfg->min_pulse_s / cfg->period_s;
                duty = m;
            }
        } else if (off_s < cfg->min_pulse_s) {
            if (off_s < half_s) {
                duty = 1.0f;
            } else {
                m = cfg->min_pulse_s / cfg->period_s;
                duty = 1.0f - m;
            }
        }
    }

    if (u > 0.0f) {
        out->inlet = duty;
    } else {
        out->exhaust = duty;
    }
    return SL_OK;
}

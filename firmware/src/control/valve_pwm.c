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
#include <string.h>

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

/* The bits of a float, -0 as +0: for non-negative non-NaN floats, a < b exactly when bits(a) < bits(b). */
static uint32_t nonneg_bits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b == 0x80000000UL ? 0u : b;
}

sl_err_t sl_pwm_prepare(const sl_pwm_config_t *cfg, sl_pwm_prepared_t *out)
{
    sl_err_t err;

    if (out == NULL) {
        return SL_ERR_NULL;
    }
    err = sl_pwm_config_check(cfg);
    if (err != SL_OK) {
        return err;
    }
    out->cfg = *cfg;
    out->period_bits = nonneg_bits(cfg->period_s);
    out->min_pulse_bits = nonneg_bits(cfg->min_pulse_s);
    out->half_pulse_bits = nonneg_bits(0.5f * cfg->min_pulse_s);
    out->dead_band_bits = nonneg_bits(cfg->dead_band);
    out->m = cfg->min_pulse_s / cfg->period_s;
    out->one_m = 1.0f - out->m;
    return SL_OK;
}

sl_err_t sl_pwm_command(const sl_pwm_config_t *cfg, float u, sl_valve_duty_t *out)
{
    sl_pwm_prepared_t p;
    sl_err_t err;

    if (out == NULL) {
        return SL_ERR_NULL;
    }
    out->inlet = 0.0f;
    out->exhaust = 0.0f;
    err = sl_pwm_prepare(cfg, &p);
    if (err != SL_OK) {
        return err;
    }
    return sl_pwm_command_prepared(&p, u, out);
}

sl_err_t sl_pwm_command_prepared(const sl_pwm_prepared_t *p, float u, sl_valve_duty_t *out)
{
    uint32_t ub;
    uint32_t mag; /* bits of |u| clamped to 1 */
    float duty;

    if (out == NULL) {
        return SL_ERR_NULL;
    }
    out->inlet = 0.0f;
    out->exhaust = 0.0f;
    if (p == NULL) {
        return SL_ERR_NULL;
    }
    memcpy(&ub, &u, sizeof ub);
    mag = ub & 0x7FFFFFFFUL; /* fabsf(u) */
    if (mag >= 0x7F800000UL) {
        return SL_ERR_NONFINITE;
    }
    if (mag > 0x3F800000UL) {
        mag = 0x3F800000UL; /* 1.0f */
    }
    if (mag < p->dead_band_bits || mag == 0u) {
        return SL_OK;
    }

    memcpy(&duty, &mag, sizeof duty);
    if (p->min_pulse_bits != 0u) {
        /* compare times (duty * period against the minimum pulse); the minimum pulse as a duty
         * (m) was divided out by sl_pwm_prepare */
        const float on_s = duty * p->cfg.period_s;
        const float off_s = p->cfg.period_s - on_s; /* >= +0: duty <= 1 */
        const uint32_t on_b = nonneg_bits(on_s);
        const uint32_t off_b = nonneg_bits(off_s);
        if (on_b < p->min_pulse_bits) {
            duty = on_b < p->half_pulse_bits ? 0.0f : p->m;
        } else if (off_b < p->min_pulse_bits) {
            duty = off_b < p->half_pulse_bits ? 1.0f : p->one_m;
        }
    }

    if ((ub & 0x80000000UL) == 0u) { /* u > 0 (u != 0 here) */
        out->inlet = duty;
    } else {
        out->exhaust = duty;
    }
    return SL_OK;
}

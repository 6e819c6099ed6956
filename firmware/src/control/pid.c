/* Pressure PID: derivative on measurement with a first-order filter, conditional-integration
 * anti-windup, output limits. See pid.h for the contract.
 *
 * Discretisation (backward Euler of tau*dD/dt + D = -kd*dy/dt):
 *   D[k] = (tau*D[k-1] - kd*(y[k] - y[k-1])) / (tau + dt)
 * so tau = 0 gives the plain backward difference D[k] = -kd*(y[k]-y[k-1])/dt, and a measurement
 * ramp of slope s drives D towards -kd*s as 1 - (tau/(tau+dt))^k (~ 1 - exp(-k*dt/tau)).
 *
 * Anti-windup (conditional integration with clamping at the limit):
 *   pd = P + D; inc = ki*e*dt.
 *   inc > 0: the integrator may grow only until pd + I reaches out_max (and I alone never grows
 *            past max(out_max, 0)); if it is already beyond that point it is frozen, never
 *            pulled back, so the clamp itself does not destroy the integral state.
 *   inc < 0: the mirror image with out_min (and min(out_min, 0)).
 * While the output sits at a limit in the direction of the error, I does not grow at all, so the
 * output leaves the limit on the first step after the error changes sign.
 */
#include "pid.h"

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* isfinite on the bits (exponent not all ones): the same answer as isfinite() for every float,
 * inline (avr-libc's isfinite is a call on a double, and the step makes six of them). */
static bool finite_f(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return (b & 0x7F800000UL) != 0x7F800000UL;
}

static bool cfg_finite(const sl_pid_config_t *c)
{
    return isfinite(c->kp) && isfinite(c->ki) && isfinite(c->kd) && isfinite(c->d_filter_tau_s) &&
           isfinite(c->out_min) && isfinite(c->out_max) && isfinite(c->dt_s);
}

sl_err_t sl_pid_init(sl_pid_t *pid, const sl_pid_config_t *cfg)
{
    if (pid == NULL || cfg == NULL) {
        return SL_ERR_NULL;
    }
    if (!cfg_finite(cfg)) {
        return SL_ERR_NONFINITE;
    }
    if (!(cfg->dt_s > 0.0f) || cfg->d_filter_tau_s < 0.0f || cfg->kp < 0.0f || cfg->ki < 0.0f ||
        cfg->kd < 0.0f || !(cfg->out_min < cfg->out_max)) {
        return SL_ERR_RANGE;
    }
    pid->cfg = *cfg;
    pid->d_gain_a = cfg->d_filter_tau_s / (cfg->d_filter_tau_s + cfg->dt_s);
    pid->d_gain_b = cfg->kd / (cfg->d_filter_tau_s + cfg->dt_s);
    pid->i_ceiling = fmaxf(cfg->out_max, 0.0f);
    pid->i_floor = fminf(cfg->out_min, 0.0f);
    sl_pid_reset(pid);
    return SL_OK;
}

void sl_pid_reset(sl_pid_t *pid)
{
    if (pid == NULL) {
        return;
    }
    pid->integ = 0.0f;
    pid->prev_meas = 0.0f;
    pid->d_filt = 0.0f;
    pid->primed = false;
}

static float clampf(float x, float lo, float hi)
{
    return (x < lo) ? lo : ((x > hi) ? hi : x);
}

sl_err_t sl_pid_step(sl_pid_t *pid, float setpoint, float measurement, float *out)
{
    const sl_pid_config_t *c;
    float e;
    float p;
    float d;
    float pd;
    float inc;
    float integ;
    float u;

    if (out != NULL) {
        *out = 0.0f;
    }
    if (pid == NULL || out == NULL) {
        return SL_ERR_NULL;
    }
    if (!finite_f(setpoint) || !finite_f(measurement)) {
        return SL_ERR_NONFINITE;
    }
    c = &pid->cfg;

    e = setpoint - measurement;
    p = c->kp * e;

    if (pid->primed) {
        /* = (tau * D[k-1] - kd * (y[k] - y[k-1])) / (tau + dt) */
        d = pid->d_gain_a * pid->d_filt - pid->d_gain_b * (measurement - pid->prev_meas);
    } else {
        d = 0.0f;
    }
    pd = p + d;

    integ = pid->integ;
    inc = c->ki * e * c->dt_s;
    if (inc > 0.0f) {
        float limit = fminf(c->out_max - pd, pid->i_ceiling);
        float ceiling = fmaxf(integ, limit);
        integ = fminf(integ + inc, ceiling);
    } else if (inc < 0.0f) {
        float limit = fmaxf(c->out_min - pd, pid->i_floor);
        float floor_ = fminf(integ, limit);
        integ = fmaxf(integ + inc, floor_);
    }

    u = pd + integ;
    /* Overflow from huge (finite) inputs: reject the step rather than store Inf/NaN. */
    if (!finite_f(e) || !finite_f(d) || !finite_f(integ) || !finite_f(u)) {
        return SL_ERR_NONFINITE;
    }

    pid->integ = integ;
    pid->d_filt = d;
    pid->prev_meas = measurement;
    pid->primed = true;
    *out = clampf(u, c->out_min, c->out_max);
    return SL_OK;
}

/* Pressure PID, one instance per chamber.
 *
 * u = kp*e + I + D, e = setpoint - measurement (Pa)
 *   derivative on the measurement (no kick on set-point steps), filtered by a first-order
 *   low-pass with time constant d_filter_tau_s;
 *   D[k] = (tau*D[k-1] - kd*(y[k]-y[k-1])) / (tau + dt)  (backward Euler; tau = 0: plain
 *   backward difference);
 *   anti-windup: the integrator is clamped so that it never drives the output past its limits
 *   (integration stops while the output is saturated in the direction of the error; I grows
 *   at most to out_max - (P + D), resp. down to out_min - (P + D), and is frozen, not pulled
 *   back, when already beyond; I alone stays within [min(out_min,0), max(out_max,0)] by
 *   integration). The output of step k already includes step k's integrator increment;
 *   output clamped to [out_min, out_max]. Positive output = fill (inlet), negative = exhaust.
 * Units: gains are output-per-Pa (kp), output-per-(Pa*s) (ki), output-per-(Pa/s) (kd).
 */
#ifndef SL_PID_H
#define SL_PID_H

#include <stdbool.h>
#include "../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    float kp;
    float ki;
    float kd;
    float d_filter_tau_s; /* >= 0; 0 = unfiltered derivative */
    float out_min;        /* < out_max */
    float out_max;
    float dt_s;           /* > 0, the control tick period */
} sl_pid_config_t;

typedef struct {
    sl_pid_config_t cfg;
    float integ;      /* integrator contribution, in output units */
    float prev_meas;  /* last measurement, Pa */
    float d_filt;     /* filtered derivative term, in output units */
    bool primed;      /* false until the first step (no derivative on the first sample) */
    float d_gain_a;   /* tau / (tau + dt), cached by sl_pid_init (no division per step) */
    float d_gain_b;   /* kd / (tau + dt) */
    float i_ceiling;  /* fmaxf(out_max, 0): the integrator's own upper bound, cached by sl_pid_init */
    float i_floor;    /* fminf(out_min, 0): its lower bound */
} sl_pid_t;

/* Validates cfg (finite, dt > 0, tau >= 0, gains >= 0, out_min < out_max) and resets the state.
 * SL_ERR_NULL / SL_ERR_NONFINITE (checked first) / SL_ERR_RANGE; on error *pid is untouched. */
sl_err_t sl_pid_init(sl_pid_t *pid, const sl_pid_config_t *cfg);
/* Clears integrator and derivative memory; keeps the configuration. */
void sl_pid_reset(sl_pid_t *pid);
/* One step. Non-finite setpoint or measurement: returns SL_ERR_NONFINITE, *out = 0, state untouched.
 * The same holds when finite but huge inputs overflow an intermediate (e.g. the error). */
sl_err_t sl_pid_step(sl_pid_t *pid, float setpoint, float measurement, float *out);

#ifdef __cplusplus
}
#endif

#endif

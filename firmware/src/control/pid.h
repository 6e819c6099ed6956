/* Pressure PID, one instance per chamber.
 *
 * u = kp*e + I + D, e = setpoint - measurement (Pa)
 *   derivative on the measurement (no kick on set-point steps), filtered by a first-order
 *   low-pass with time constant d_filter_tau_s;
 *   anti-windup: the integrator is clamped so that it never drives the output past its limits
 *   (integration stops while the output is saturated in the direction of the error);
 *   output clamped to [out_min, out_max]. Positive output = fill (inlet), negative = exhaust.
 * Units: gains are output-per-Pa (kp), output-per-(Pa*s) (ki), output-per-(Pa/s) (kd).
 */
#ifndef SL_PID_H
#define SL_PID_H

#include <stdbool.h>
#include "../core/sl_error.h"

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
} sl_pid_t;

/* Validates cfg (finite, dt > 0, tau >= 0, gains >= 0, out_min < out_max) and resets the state. */
sl_err_t sl_pid_init(sl_pid_t *pid, const sl_pid_config_t *cfg);
/* Clears integrator and derivative memory; keeps the configuration. */
void sl_pid_reset(sl_pid_t *pid);
/* One step. Non-finite setpoint or measurement: returns SL_ERR_NONFINITE, *out = 0, state untouched. */
sl_err_t sl_pid_step(sl_pid_t *pid, float setpoint, float measurement, float *out);

#endif

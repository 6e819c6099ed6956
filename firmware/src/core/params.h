/* Firmware parameters: one table, ids and names from the DBC (PARAM_SET.ID value table).
 * Values are SI floats on the wire; each has a range, and a set is refused (nothing changes)
 * unless the whole parameter set stays consistent. */
#ifndef SL_PARAMS_H
#define SL_PARAMS_H

#include <stdint.h>
#include "sl_config.h"
#include "sl_error.h"
#include "../control/pid.h"
#include "../control/valve_pwm.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    uint8_t n_chambers;
    sl_pwm_config_t pwm;
    float pid_kp, pid_ki, pid_kd, pid_d_tau_s;
    uint32_t heartbeat_timeout_ms;
    float sensor_p_max_pa;   /* pressure at the sensor's v_max_frac output */
    uint8_t sensor_adc_bits; /* 10 or 12 */
    float sensor_v_min_frac; /* sensor output at 0 Pa, fraction of supply */
    float sensor_v_max_frac; /* sensor output at p_max, fraction of supply */
    uint16_t adc_min_counts; /* readings below: sensor fault (open wire, short) */
    uint16_t adc_max_counts;
    uint16_t telemetry_period_ms;
    float cap_pa[SL_MAX_CHAMBERS];          /* hard cap: above it the supervisor vents and faults */
    float setpoint_max_pa[SL_MAX_CHAMBERS]; /* set-points are clamped to this (< cap) */
    /* actuator kind (ids 32..53): the same image drives pneumatic chambers or DC motors */
    uint8_t actuator_kind;        /* sl_actuator_kind_t */
    float encoder_m_per_count;    /* rod travel per encoder count, m */
    float motor_kp, motor_ki, motor_kd, motor_d_tau_s; /* position PID: duty/m, duty/(m s), duty s/m, s */
    float travel_max_m[SL_MAX_CHAMBERS];   /* hard travel limit +-: beyond it OVER_TRAVEL, motors stop */
    float position_max_m[SL_MAX_CHAMBERS]; /* position set-points are clamped to +- this (<= travel) */
} sl_params_t;

/* ACTUATOR_KIND values. Channel c (0..n_chambers-1) is a pneumatic chamber (ADC -> pressure PID
 * -> inlet/exhaust valve PWM) or a DC motor with a quadrature encoder (encoder counts -> position
 * PID -> H-bridge PWM: u > 0 forward on the inlet output, u < 0 reverse on the exhaust output). */
typedef enum {
    SL_ACTUATOR_PNEUMATIC = 0,
    SL_ACTUATOR_MOTOR = 1
} sl_actuator_kind_t;

typedef enum {
    SL_PARAM_OK = 0,        /* DBC PARAM_VALUE.STATUS values */
    SL_PARAM_UNKNOWN_ID = 1,
    SL_PARAM_OUT_OF_RANGE = 2,
    SL_PARAM_NOT_FINITE = 3,
    SL_PARAM_BUSY = 4
} sl_param_status_t;

#define SL_PARAM_COUNT 54u

/* Longest PWM_PERIOD_S. A fault, VENT, IDLE or a motor stop reaches the outputs at once, whatever
 * the period (hal_valves_force_safe), but a new duty from the PID or the predictor, and a zero
 * set-point's vent, wait for the next period start: the period is a dead time of up to one period
 * in the control loop. 0.1 s keeps it within one step of the slowest predictive rate the design
 * names (10 Hz) and below the default heartbeat timeout (0.3 s), and is 10 times the valve
 * period of every robot file (0.01 s; the tendon arm's H-bridges 0.001 s). */
#define SL_PWM_PERIOD_MAX_S 0.1f

/* Defaults: the planar two-chamber arm (host/hil_sim/robots/planar_arm.toml). */
void sl_params_default(sl_params_t *p);
/* Whole-set consistency (ranges, setpoint_max <= cap, position_max <= travel_max, adc_min <
 * adc_max, PWM, pressure PID and motor PID configs). */
sl_err_t sl_params_check(const sl_params_t *p);
/* Reads parameter id as a float. */
sl_param_status_t sl_params_get(const sl_params_t *p, uint16_t id, float *value);
/* Writes parameter id; on any refusal p is unchanged. */
sl_param_status_t sl_params_set(sl_params_t *p, uint16_t id, float value);
const char *sl_param_name(uint16_t id);
/* Sensor transfer: counts -> gauge Pa. */
float sl_params_counts_to_pa(const sl_params_t *p, uint16_t counts);

#ifdef __cplusplus
}
#endif

#endif

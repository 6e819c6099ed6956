#include "params.h"
#include <math.h>
#include <stddef.h>
#include <string.h>
#include "sl_assert.h"
#include "softloop_dbc.h"

typedef enum { PT_U8, PT_U16, PT_U32, PT_F32 } param_type_t;

typedef struct {
    const char *name;
    size_t offset;
    param_type_t type;
    float min;
    float max;
} param_desc_t;

#define F(field) offsetof(sl_params_t, field)
#define CAP(c) { "CAP_PA_" #c, F(cap_pa[c]), PT_F32, 0.0f, 1.0e6f }
#define SPM(c) { "SETPOINT_MAX_PA_" #c, F(setpoint_max_pa[c]), PT_F32, 0.0f, 1.0e6f }
/* travel limits up to 2 m: MOTOR_TELEMETRY and HIL_ENCODER (22 bits at 1 um) carry +-2.097 m */
#define TRV(c) { "TRAVEL_MAX_M_" #c, F(travel_max_m[c]), PT_F32, 0.0f, 2.0f }
/* POSITION_SETPOINT carries +-0.524 m */
#define PSM(c) { "POSITION_MAX_M_" #c, F(position_max_m[c]), PT_F32, 0.0f, 0.5f }

/* Indexed by the DBC's PARAM_SET.ID value table. */
static const param_desc_t k_params[SL_PARAM_COUNT] = {
    { "N_CHAMBERS", F(n_chambers), PT_U8, 1.0f, (float)SL_MAX_CHAMBERS },
    /* PWM period 1 ms .. SL_PWM_PERIOD_MAX_S (params.h: why 0.1 s); a min pulse is at most half
     * a period (sl_pwm_config_check), so at most 50 ms */
    { "PWM_PERIOD_S", F(pwm.period_s), PT_F32, 0.001f, SL_PWM_PERIOD_MAX_S },
    { "PWM_MIN_PULSE_S", F(pwm.min_pulse_s), PT_F32, 0.0f, 0.5f * SL_PWM_PERIOD_MAX_S },
    { "PWM_DEAD_BAND", F(pwm.dead_band), PT_F32, 0.0f, 0.99f },
    { "PID_KP", F(pid_kp), PT_F32, 0.0f, 1.0f },
    { "PID_KI", F(pid_ki), PT_F32, 0.0f, 1.0f },
    { "PID_KD", F(pid_kd), PT_F32, 0.0f, 1.0f },
    { "PID_D_TAU_S", F(pid_d_tau_s), PT_F32, 0.0f, 1.0f },
    { "HEARTBEAT_TIMEOUT_MS", F(heartbeat_timeout_ms), PT_U32, 10.0f, 60000.0f },
    { "SENSOR_P_MAX_PA", F(sensor_p_max_pa), PT_F32, 1000.0f, 1.0e7f },
    { "SENSOR_ADC_BITS", F(sensor_adc_bits), PT_U8, 8.0f, 16.0f },
    { "SENSOR_V_MIN_FRAC", F(sensor_v_min_frac), PT_F32, 0.0f, 1.0f },
    { "SENSOR_V_MAX_FRAC", F(sensor_v_max_frac), PT_F32, 0.0f, 1.0f },
    { "ADC_MIN_COUNTS", F(adc_min_counts), PT_U16, 0.0f, 65535.0f },
    { "ADC_MAX_COUNTS", F(adc_max_counts), PT_U16, 0.0f, 65535.0f },
    { "TELEMETRY_PERIOD_MS", F(telemetry_period_ms), PT_U16, 1.0f, 10000.0f },
    CAP(0), CAP(1), CAP(2), CAP(3), CAP(4), CAP(5), CAP(6), CAP(7),
    SPM(0), SPM(1), SPM(2), SPM(3), SPM(4), SPM(5), SPM(6), SPM(7),
    { "ACTUATOR_KIND", F(actuator_kind), PT_U8, 0.0f, 1.0f },
    { "ENCODER_M_PER_COUNT", F(encoder_m_per_count), PT_F32, 1.0e-9f, 1.0e-3f },
    { "MOTOR_KP", F(motor_kp), PT_F32, 0.0f, 1.0e6f },
    { "MOTOR_KI", F(motor_ki), PT_F32, 0.0f, 1.0e7f },
    { "MOTOR_KD", F(motor_kd), PT_F32, 0.0f, 1.0e4f },
    { "MOTOR_D_TAU_S", F(motor_d_tau_s), PT_F32, 0.0f, 1.0f },
    TRV(0), TRV(1), TRV(2), TRV(3), TRV(4), TRV(5), TRV(6), TRV(7),
    PSM(0), PSM(1), PSM(2), PSM(3), PSM(4), PSM(5), PSM(6), PSM(7),
};
SL_STATIC_ASSERT(sizeof(k_params) / sizeof(k_params[0]) == SL_PARAM_COUNT, param_table_in_sync);
/* The table order is the DBC's id table. */
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_N_CHAMBERS_CHOICE == 0u, param_id_n_chambers);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_TELEMETRY_PERIOD_MS_CHOICE == 15u, param_id_telemetry);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_CAP_PA_0_CHOICE == 16u, param_id_cap0);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_SETPOINT_MAX_PA_0_CHOICE == 24u, param_id_spm0);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_SETPOINT_MAX_PA_7_CHOICE == 31u, param_id_spm7);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE == 32u, param_id_kind);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_MOTOR_D_TAU_S_CHOICE == 37u, param_id_motor_tau);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_TRAVEL_MAX_M_0_CHOICE == 38u, param_id_travel0);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_POSITION_MAX_M_0_CHOICE == 46u, param_id_psm0);
SL_STATIC_ASSERT(SOFTLOOP_DBC_PARAM_SET_ID_POSITION_MAX_M_7_CHOICE == SL_PARAM_COUNT - 1u, param_id_last);

/* The sensor ADC's resolution of the image: 12 (host, STM32) unless the target says otherwise
 * (the ATmega2560's ADC has 10 bits). The sensor band follows it: 5 % .. 95 % of full scale. */
#ifndef SL_SENSOR_ADC_BITS_DEFAULT
#define SL_SENSOR_ADC_BITS_DEFAULT 12u
#endif
#define SL_ADC_FULL_SCALE ((1UL << SL_SENSOR_ADC_BITS_DEFAULT) - 1UL)
SL_STATIC_ASSERT(SL_SENSOR_ADC_BITS_DEFAULT >= 8u && SL_SENSOR_ADC_BITS_DEFAULT <= 16u, adc_bits_default);

void sl_params_default(sl_params_t *p)
{
    if (p == NULL) {
        return;
    }
    memset(p, 0, sizeof(*p));
    p->n_chambers = 2u;
    p->pwm.period_s = 0.01f;
    p->pwm.min_pulse_s = 0.001f;
    p->pwm.dead_band = 0.02f;
    p->pid_kp = 6.0e-5f;
    p->pid_ki = 3.0e-5f;
    p->pid_kd = 5.0e-8f;
    p->pid_d_tau_s = 0.005f;
    p->heartbeat_timeout_ms = 300u;
    p->sensor_p_max_pa = 689476.0f; /* Honeywell SSCDANN100PGAA5: 0-100 psi */
    p->sensor_adc_bits = (uint8_t)SL_SENSOR_ADC_BITS_DEFAULT;
    p->sensor_v_min_frac = 0.1f;
    p->sensor_v_max_frac = 0.9f;
    p->adc_min_counts = (uint16_t)(SL_ADC_FULL_SCALE * 5UL / 100UL);          /* floor(5 %): 204 at 12 bits */
    p->adc_max_counts = (uint16_t)((SL_ADC_FULL_SCALE * 95UL + 99UL) / 100UL); /* ceil(95 %): 3891 at 12 bits */
    p->telemetry_period_ms = 10u;
    for (unsigned c = 0; c < SL_MAX_CHAMBERS; ++c) {
        p->cap_pa[c] = 655000.0f;          /* 95 psi, below the sensor's 100 psi */
        p->setpoint_max_pa[c] = 620528.0f; /* 90 psi, the paper's input limit */
    }
    /* motor kind: the tendon-driven extensible arm (Neural-ODE paper: rods pushed and pulled by
     * lead-screw DC motors, a few mm around their 0.1 m initial length) */
    p->actuator_kind = (uint8_t)SL_ACTUATOR_PNEUMATIC;
    p->encoder_m_per_count = 1.0e-6f;
    p->motor_kp = 8000.0f; /* duty per metre: 125 um of error saturates */
    p->motor_ki = 4000.0f;
    p->motor_kd = 40.0f;
    p->motor_d_tau_s = 0.005f;
    for (unsigned c = 0; c < SL_MAX_CHAMBERS; ++c) {
        p->travel_max_m[c] = 0.05f;
        p->position_max_m[c] = 0.04f;
    }
}

static void *field_ptr(sl_params_t *p, const param_desc_t *d) { return (uint8_t *)p + d->offset; }
static const void *field_cptr(const sl_params_t *p, const param_desc_t *d)
{
    return (const uint8_t *)p + d->offset;
}

static float read_field(const sl_params_t *p, const param_desc_t *d)
{
    const void *f = field_cptr(p, d);
    switch (d->type) {
    case PT_U8: return (float)*(const uint8_t *)f;
    case PT_U16: return (float)*(const uint16_t *)f;
    case PT_U32: return (float)*(const uint32_t *)f;
    case PT_F32: return *(const float *)f;
    default: return 0.0f;
    }
}

static void write_field(sl_params_t *p, const param_desc_t *d, float v)
{
    void *f = field_ptr(p, d);
    switch (d->type) {
    case PT_U8: *(uint8_t *)f = (uint8_t)lroundf(v); break;
    case PT_U16: *(uint16_t *)f = (uint16_t)lroundf(v); break;
    case PT_U32: *(uint32_t *)f = (uint32_t)lroundf(v); break;
    case PT_F32: *(float *)f = v; break;
    default: break;
    }
}

sl_err_t sl_params_check(const sl_params_t *p)
{
    if (p == NULL) {
        return SL_ERR_NULL;
    }
    for (uint16_t i = 0; i < SL_PARAM_COUNT; ++i) {
        float v = read_field(p, &k_params[i]);
        if (!isfinite(v)) {
            return SL_ERR_NONFINITE;
        }
        if (v < k_params[i].min || v > k_params[i].max) {
            return SL_ERR_RANGE;
        }
    }
    if (p->adc_min_counts >= p->adc_max_counts ||
        p->adc_max_counts > (uint16_t)((1UL << p->sensor_adc_bits) - 1UL)) {
        return SL_ERR_RANGE;
    }
    if (p->sensor_v_min_frac >= p->sensor_v_max_frac) {
        return SL_ERR_RANGE;
    }
    for (unsigned c = 0; c < SL_MAX_CHAMBERS; ++c) {
        if (p->setpoint_max_pa[c] > p->cap_pa[c] || p->position_max_m[c] > p->travel_max_m[c]) {
            return SL_ERR_RANGE;
        }
    }
    sl_err_t err = sl_pwm_config_check(&p->pwm);
    if (err != SL_OK) {
        return err;
    }
    sl_pid_t probe;
    const sl_pid_config_t cfg = { p->pid_kp, p->pid_ki, p->pid_kd, p->pid_d_tau_s, -1.0f, 1.0f,
                                  1.0f / (float)SL_TICK_HZ };
    err = sl_pid_init(&probe, &cfg);
    if (err != SL_OK) {
        return err;
    }
    const sl_pid_config_t mcfg = { p->motor_kp, p->motor_ki, p->motor_kd, p->motor_d_tau_s, -1.0f,
                                   1.0f, 1.0f / (float)SL_TICK_HZ };
    return sl_pid_init(&probe, &mcfg);
}

sl_param_status_t sl_params_get(const sl_params_t *p, uint16_t id, float *value)
{
    if (p == NULL || value == NULL || id >= SL_PARAM_COUNT) {
        return SL_PARAM_UNKNOWN_ID;
    }
    *value = read_field(p, &k_params[id]);
    return SL_PARAM_OK;
}

sl_param_status_t sl_params_set(sl_params_t *p, uint16_t id, float value)
{
    if (p == NULL || id >= SL_PARAM_COUNT) {
        return SL_PARAM_UNKNOWN_ID;
    }
    if (!isfinite(value)) {
        return SL_PARAM_NOT_FINITE;
    }
    const param_desc_t *d = &k_params[id];
    if (value < d->min || value > d->max) {
        return SL_PARAM_OUT_OF_RANGE;
    }
    sl_params_t trial = *p;
    write_field(&trial, d, value);
    if (sl_params_check(&trial) != SL_OK) {
        return SL_PARAM_OUT_OF_RANGE;
    }
    *p = trial;
    return SL_PARAM_OK;
}

const char *sl_param_name(uint16_t id)
{
    return id < SL_PARAM_COUNT ? k_params[id].name : "unknown";
}

float sl_params_counts_to_pa(const sl_params_t *p, uint16_t counts)
{
    const float full = (float)((1UL << p->sensor_adc_bits) - 1UL);
    const float frac = (float)counts / full;
    return (frac - p->sensor_v_min_frac) / (p->sensor_v_max_frac - p->sensor_v_min_frac) *
           p->sensor_p_max_pa;
}

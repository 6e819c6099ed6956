/* The firmware application. Portable C99: everything here builds for the host, AVR and M4. */
#include "firmware.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#include "../control/pid.h"
#include "../control/valve_pwm.h"
#include "../hal/hal.h"
#include "../predict/predictor.h"
#include "imu.h"
#include "scheduler.h"
#include "sl_assert.h"
#include "softloop_dbc.h"

#if defined(SL_MODEL_HEADER)
#include "../models/model_check.h" /* includes SL_MODEL_HEADER; stops a mis-sized header */
#endif

#define HEARTBEAT_PERIOD_MS 100u
#define LINK_STATUS_PERIOD_MS 1000u
#define MODEL_INFO_PERIOD_MS 1000u /* and once at boot: a host that connects later learns it */
#define HIL_ADC_PER_FRAME 3u
#define HIL_VALVES_PER_FRAME 2u
#define TELEMETRY_PER_FRAME 2u
#define SETPOINTS_PER_FRAME 3u
#define POSITIONS_PER_FRAME 3u
#define HIL_ENC_PER_FRAME 2u
#define MOTOR_TM_PER_FRAME 2u

static sl_fw_state_t g;
static sl_pid_t g_pid[SL_MAX_CHAMBERS];
static uint16_t g_hil_adc[SL_MAX_CHAMBERS];
static bool g_hil_active;
static bool g_hil_have_tick;
static uint16_t g_hil_tick;
/* motor kind: encoder counts from HIL_ENCODER frames, and which groups of which tick arrived */
static int32_t g_hil_enc[SL_MAX_CHAMBERS];
static bool g_hil_enc_active;
static uint16_t g_hil_enc_tick;
static uint8_t g_hil_enc_mask;
static uint8_t g_hb_seq;
/* IMU samples (HIL_IMU), per IMU, forwarded as IMU_TELEMETRY (core/imu.h) */
static sl_imu_bank_t g_imu;
static sl_job_t g_jobs[4];
/* sensor transfer counts -> Pa as one multiply-add (sl_params_counts_to_pa, precomputed) */
static float g_pa_per_count;
static float g_pa_offset;
/* what the tick needs of the parameters, made once per parameter change (apply_params), not per
 * tick: the supervisor's limits, and whether the PWM configuration passed its check (the tick
 * then calls sl_pwm_command_prepared: the same duties, without the per-call check) */
static sl_safety_config_t g_safety_cfg;
static sl_pwm_prepared_t g_pwm;
static bool g_pwm_cfg_ok;
/* the supervisor's inputs: entries below n_chambers are written every tick; the others are never
 * read (sl_sup_check reads [0, n_chambers)) and stay as apply_params zeroed them */
static sl_safety_inputs_t g_safety_in;
/* predictive mode (firmware.h: the tick requests, fw_background solves, the tick applies) */
static uint32_t g_pred_next_tick;  /* tick of the next predictive step */
static uint32_t g_y_fresh_mask;    /* MEASUREMENT indices received since the last step */
#if defined(SL_MODEL_HEADER)
#define FW_PRED_NY ((uint32_t)SL_MODEL_NY)
#else
#define FW_PRED_NY 1u
#endif
typedef struct {
    uint32_t session;              /* g_pred_session when requested */
    uint32_t step;                 /* step index since entering PREDICTIVE */
    float y[FW_PRED_NY];           /* the measurement vector at the request's tick */
    bool fresh;                    /* all of it received since the previous step */
} pred_request_t;
typedef struct {
    uint32_t session;
    uint32_t step;
    float u[SL_MAX_CHAMBERS];      /* n_inputs set-points (the held ones when info.held) */
    sl_pred_info_t info;
} pred_result_t;
/* Written by the tick, read by fw_background under hal_tick_lock (and the reverse for the
 * result); a flag is set after its data, in the same critical section. */
static pred_request_t g_pred_req;
static volatile bool g_pred_req_posted;  /* g_pred_req not taken by fw_background yet */
static pred_result_t g_pred_res;
static volatile bool g_pred_res_ready;   /* g_pred_res not looked at by the tick yet */
/* +1 at every entry into and exit from PREDICTIVE: a request or result of another session is
 * stale (dropped). */
static volatile uint32_t g_pred_session;
/* main-loop side: the predictor runs the session g_pred_live_session (sl_pred_begin); the exit
 * of a session that ended in the tick is done there (pred_sync: sl_pred_end) */
static bool g_pred_live;
static uint32_t g_pred_live_session;
/* tick side: the step awaited (requested, not judged yet), the next step index to request, the
 * last step applied in this session (fw_background tells the predictor about the others) */
static uint32_t g_pred_await_step;
static uint32_t g_pred_req_step;
static bool g_pred_applied_any;
static uint32_t g_pred_applied_step;
static volatile bool g_pred_lockstep_bg; /* lockstep: a step was requested by this frame's tick */

/* ------------------------------------------------------------------ sending */

static void send(uint16_t id, const uint8_t *data, int len)
{
    if (len < 0) {
        g.counters.tx_dropped++;
        return;
    }
    sl_msg_t m;
    m.id = id;
    m.len = (uint8_t)len;
    memcpy(m.data, data, (size_t)len);
    if (hal_link_send(&m) != SL_OK) {
        g.counters.tx_dropped++;
    }
}

/* FW_HEARTBEAT.FAULT_BITS is 8 bits wide: bit (code - 1) of every fault code must fit */
SL_STATIC_ASSERT(SL_FAULT_COUNT <= 9u, heartbeat_fault_bits_fit);

static void send_fw_heartbeat(uint32_t tick)
{
    (void)tick;
    struct softloop_dbc_fw_heartbeat_t hb;
    uint8_t buf[8];
    softloop_dbc_fw_heartbeat_init(&hb);
    hb.state = (uint8_t)g.sup.state;
    hb.n_chambers = g.params.n_chambers;
    hb.seq = g_hb_seq++;
    hb.fault_bits = (uint8_t)(g.sup.fault_bits & 0xFFu); /* SL_FAULT_COUNT - 1 <= 8 codes */
    hb.boot_id = g.boot_id;
    hb.uptime_ms = g.tick;
    send(SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID, buf, softloop_dbc_fw_heartbeat_pack(buf, &hb, sizeof buf));
}

static int8_t duty_percent(uint8_t c)
{
    float u = g.command[c];
    if (u > 1.0f) u = 1.0f;
    if (u < -1.0f) u = -1.0f;
    return (int8_t)lroundf(u * 100.0f);
}

/* Telemetry pressure as its DBC raw value, saturated to the signal's physical range. */
static uint16_t pressure_raw(float pa)
{
    if (!isfinite(pa)) {
        pa = 0.0f;
    }
    if (pa > 1.0e6f) pa = 1.0e6f;
    if (pa < -1.0e5f) pa = -1.0e5f;
    return softloop_dbc_pressure_telemetry_pressure_0_encode(pa);
}

static bool motor_kind(void) { return g.params.actuator_kind == (uint8_t)SL_ACTUATOR_MOTOR; }
static void send_motor_telemetry(void);

static void send_imu_telemetry(uint8_t imu);

static void send_telemetry(uint32_t tick)
{
    (void)tick; /* the scheduler runs this job every telemetry_period_ms */
    {
        /* an IMU that went quiet: reported once (nothing to do while no IMU ever sent) */
        const uint8_t stale = sl_imu_check_stale(&g_imu, g.tick, SL_IMU_STALE_MS);
        for (uint8_t k = 0; stale != 0u && k < SL_MAX_IMUS; ++k) {
            if (stale & (1u << k)) {
                send_imu_telemetry(k);
            }
        }
    }
    if (motor_kind()) {
        send_motor_telemetry();
        return;
    }
    const uint8_t n = g.params.n_chambers;
    for (uint8_t grp = 0; grp * TELEMETRY_PER_FRAME < n; ++grp) {
        struct softloop_dbc_pressure_telemetry_t t;
        uint8_t buf[8];
        const uint8_t c0 = (uint8_t)(grp * TELEMETRY_PER_FRAME);
        const uint8_t c1 = (uint8_t)(c0 + 1u);
        softloop_dbc_pressure_telemetry_init(&t);
        t.group = grp;
        switch (grp) {
        case 0:
            t.pressure_0 = pressure_raw(g.pressure_pa[c0]); t.duty_0 = duty_percent(c0);
            t.pressure_1 = pressure_raw(g.pressure_pa[c1]); t.duty_1 = duty_percent(c1);
            break;
        case 1:
            t.pressure_2 = pressure_raw(g.pressure_pa[c0]); t.duty_2 = duty_percent(c0);
            t.pressure_3 = pressure_raw(g.pressure_pa[c1]); t.duty_3 = duty_percent(c1);
            break;
        case 2:
            t.pressure_4 = pressure_raw(g.pressure_pa[c0]); t.duty_4 = duty_percent(c0);
            t.pressure_5 = pressure_raw(g.pressure_pa[c1]); t.duty_5 = duty_percent(c1);
            break;
        default:
            t.pressure_6 = pressure_raw(g.pressure_pa[c0]); t.duty_6 = duty_percent(c0);
            t.pressure_7 = pressure_raw(g.pressure_pa[c1]); t.duty_7 = duty_percent(c1);
            break;
        }
        send(SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID, buf,
             softloop_dbc_pressure_telemetry_pack(buf, &t, sizeof buf));
    }
}

/* Telemetry position as its DBC raw value (1 um), saturated to the signal's range. */
static int32_t position_raw(float m)
{
    if (!isfinite(m)) {
        m = 0.0f;
    }
    if (m > 2.097151f) m = 2.097151f;
    if (m < -2.097152f) m = -2.097152f;
    return (int32_t)lroundf(m * 1.0e6f);
}

/* MOTOR_TELEMETRY, instead of PRESSURE_TELEMETRY in ACTUATOR_KIND MOTOR. */
static void send_motor_telemetry(void)
{
    const uint8_t n = g.params.n_chambers;
    for (uint8_t grp = 0; grp * MOTOR_TM_PER_FRAME < n; ++grp) {
        struct softloop_dbc_motor_telemetry_t t;
        uint8_t buf[8];
        const uint8_t c0 = (uint8_t)(grp * MOTOR_TM_PER_FRAME);
        const uint8_t c1 = (uint8_t)(c0 + 1u);
        softloop_dbc_motor_telemetry_init(&t);
        t.group = grp;
        switch (grp) {
        case 0:
            t.position_0 = position_raw(g.position_m[c0]); t.duty_0 = duty_percent(c0);
            t.position_1 = position_raw(g.position_m[c1]); t.duty_1 = duty_percent(c1);
            break;
        case 1:
            t.position_2 = position_raw(g.position_m[c0]); t.duty_2 = duty_percent(c0);
            t.position_3 = position_raw(g.position_m[c1]); t.duty_3 = duty_percent(c1);
            break;
        case 2:
            t.position_4 = position_raw(g.position_m[c0]); t.duty_4 = duty_percent(c0);
            t.position_5 = position_raw(g.position_m[c1]); t.duty_5 = duty_percent(c1);
            break;
        default:
            t.position_6 = position_raw(g.position_m[c0]); t.duty_6 = duty_percent(c0);
            t.position_7 = position_raw(g.position_m[c1]); t.duty_7 = duty_percent(c1);
            break;
        }
        send(SOFTLOOP_DBC_MOTOR_TELEMETRY_FRAME_ID, buf,
             softloop_dbc_motor_telemetry_pack(buf, &t, sizeof buf));
    }
}

SL_STATIC_ASSERT(SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_OK_CHOICE == SL_IMU_OK &&
                     SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_SATURATED_CHOICE == SL_IMU_SATURATED &&
                     SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_STALE_CHOICE == SL_IMU_STALE &&
                     SOFTLOOP_DBC_IMU_TELEMETRY_KIND_GYRO_CHOICE == SL_IMU_GYRO &&
                     SOFTLOOP_DBC_HIL_IMU_KIND_ACCEL_CHOICE == SL_IMU_ACCEL,
                 imu_tables_in_sync);

/* IMU_TELEMETRY: IMU imu's latest sample as counts (the HIL_IMU layout), accel then gyro. */
static void send_imu_telemetry(uint8_t imu)
{
    const sl_imu_sample_t *s = &g_imu.slot[imu].last;
    for (uint8_t kind = 0; kind < 2u; ++kind) {
        struct softloop_dbc_imu_telemetry_t t;
        uint8_t buf[8];
        softloop_dbc_imu_telemetry_init(&t);
        t.kind = kind;
        t.imu = imu;
        t.status = s->status;
        t.counter = s->counter;
        if (kind == (uint8_t)SL_IMU_ACCEL) {
            t.accel_x = s->accel[0]; t.accel_y = s->accel[1]; t.accel_z = s->accel[2];
        } else {
            t.gyro_x = s->gyro[0]; t.gyro_y = s->gyro[1]; t.gyro_z = s->gyro[2];
        }
        send(SOFTLOOP_DBC_IMU_TELEMETRY_FRAME_ID, buf, softloop_dbc_imu_telemetry_pack(buf, &t, sizeof buf));
    }
}

static void send_link_status(uint32_t tick)
{
    (void)tick;
    struct softloop_dbc_link_status_t s;
    uint8_t buf[8];
    softloop_dbc_link_status_init(&s);
    s.rx_ok = g.counters.rx_ok & 0xFFFFFFu; /* modulo 2^24, as the DBC says */
    s.rx_dropped = (uint16_t)(g.counters.rx_dropped > 0xFFFFu ? 0xFFFFu : g.counters.rx_dropped);
    s.resync = (uint16_t)(g.counters.resync > 0xFFFFu ? 0xFFFFu : g.counters.resync);
    s.tx_dropped = (uint8_t)(g.counters.tx_dropped > 0xFFu ? 0xFFu : g.counters.tx_dropped);
    send(SOFTLOOP_DBC_LINK_STATUS_FRAME_ID, buf, softloop_dbc_link_status_pack(buf, &s, sizeof buf));
}

static void send_fault(void)
{
    struct softloop_dbc_fault_t f;
    uint8_t buf[8];
    softloop_dbc_fault_init(&f);
    f.code = (uint8_t)g.sup.last_fault;
    f.chamber = g.sup.last_chamber;
    f.fault_bits = g.sup.fault_bits;
    int32_t v = g.sup.last_value;
    if (v > 8388607) v = 8388607;
    if (v < -8388608) v = -8388608;
    f.value = v;
    f.count = g.sup.fault_count;
    send(SOFTLOOP_DBC_FAULT_FRAME_ID, buf, softloop_dbc_fault_pack(buf, &f, sizeof buf));
}

#if defined(SL_MODEL_HEADER)
SL_STATIC_ASSERT(SOFTLOOP_DBC_MODEL_INFO_KIND_DEEPC_CHOICE == SL_MODEL_KIND_DEEPC &&
                     SOFTLOOP_DBC_MODEL_INFO_KIND_ROM_MPC_CHOICE == SL_MODEL_KIND_ROM_MPC,
                 model_kind_table_in_sync);
#endif

static void send_model_info(void)
{
    struct softloop_dbc_model_info_t mi;
    uint8_t buf[8];
    softloop_dbc_model_info_init(&mi);
#if defined(SL_MODEL_HEADER)
    mi.kind = (uint8_t)SL_MODEL_KIND; /* the model this image was built with */
    mi.nu = (uint8_t)SL_MODEL_NU;
    mi.ny = (uint8_t)SL_MODEL_NY;
    mi.nx = (uint8_t)SL_MODEL_NX;
    mi.hash = (uint32_t)SL_MODEL_HASH;
#else
    mi.kind = SOFTLOOP_DBC_MODEL_INFO_KIND_NONE_CHOICE; /* no predictive model in this image */
#endif
    send(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID, buf, softloop_dbc_model_info_pack(buf, &mi, sizeof buf));
}

SL_STATIC_ASSERT(SOFTLOOP_DBC_SOLVER_STATUS_STATUS_REFUSED_CHOICE == SL_PRED_REFUSED &&
                     SOFTLOOP_DBC_SOLVER_STATUS_STATUS_SOLVED_CHOICE == SL_PRED_SOLVED,
                 solver_status_table_in_sync);

static void send_solver_status(const sl_pred_info_t *inf)
{
    struct softloop_dbc_solver_status_t st;
    uint8_t buf[8];
    softloop_dbc_solver_status_init(&st);
    st.status = (uint8_t)inf->status;
    st.error = (uint8_t)inf->err;
    st.iterations = (uint16_t)(inf->iter > 0xFFFFu ? 0xFFFFu : inf->iter);
    st.step = (uint16_t)inf->step;
    st.fail_streak = inf->fail_streak;
    st.held = inf->held ? 1u : 0u;
    send(SOFTLOOP_DBC_SOLVER_STATUS_FRAME_ID, buf, softloop_dbc_solver_status_pack(buf, &st, sizeof buf));
}

static void send_predict_input(uint32_t step, uint8_t index, float value)
{
    struct softloop_dbc_predict_input_t pi;
    uint8_t buf[8];
    softloop_dbc_predict_input_init(&pi);
    pi.step = (uint16_t)step;
    pi.index = index;
    pi.value = value;
    send(SOFTLOOP_DBC_PREDICT_INPUT_FRAME_ID, buf, softloop_dbc_predict_input_pack(buf, &pi, sizeof buf));
}

static void send_model_info_job(uint32_t tick)
{
    (void)tick;
    send_model_info();
}

static void send_param_value(uint16_t id, sl_param_status_t status)
{
    struct softloop_dbc_param_value_t pv;
    uint8_t buf[8];
    float v = 0.0f;
    softloop_dbc_param_value_init(&pv);
    (void)sl_params_get(&g.params, id, &v);
    pv.id = id;
    pv.status = (uint8_t)status;
    pv.value = v;
    send(SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID, buf, softloop_dbc_param_value_pack(buf, &pv, sizeof buf));
}

static void send_hil_actuator(uint16_t tick)
{
    const uint8_t n = g.params.n_chambers;
    const uint8_t groups = (uint8_t)((n + HIL_VALVES_PER_FRAME - 1u) / HIL_VALVES_PER_FRAME);
    for (uint8_t grp = 0; grp < groups; ++grp) {
        struct softloop_dbc_hil_actuator_t a;
        uint8_t buf[8];
        uint16_t in0 = 0, ex0 = 0, in1 = 0, ex1 = 0;
        const uint8_t c0 = (uint8_t)(grp * HIL_VALVES_PER_FRAME);
        hal_valves_on_time_us(c0, &in0, &ex0);
        if (c0 + 1u < n) {
            hal_valves_on_time_us((uint8_t)(c0 + 1u), &in1, &ex1);
        }
        softloop_dbc_hil_actuator_init(&a);
        a.tick = tick;
        a.group = grp;
        a.last = (grp + 1u == groups) ? 1u : 0u;
        switch (grp) {
        case 0: a.inlet_on_us_0 = in0; a.exhaust_on_us_0 = ex0; a.inlet_on_us_1 = in1; a.exhaust_on_us_1 = ex1; break;
        case 1: a.inlet_on_us_2 = in0; a.exhaust_on_us_2 = ex0; a.inlet_on_us_3 = in1; a.exhaust_on_us_3 = ex1; break;
        case 2: a.inlet_on_us_4 = in0; a.exhaust_on_us_4 = ex0; a.inlet_on_us_5 = in1; a.exhaust_on_us_5 = ex1; break;
        default: a.inlet_on_us_6 = in0; a.exhaust_on_us_6 = ex0; a.inlet_on_us_7 = in1; a.exhaust_on_us_7 = ex1; break;
        }
        send(SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID, buf, softloop_dbc_hil_actuator_pack(buf, &a, sizeof buf));
    }
}

/* ------------------------------------------------------------------ configuration */

static void apply_params(void)
{
    /* one PID per channel: pressure gains (output per Pa) for chambers, motor gains (duty per
     * metre) for motors; a pneumatic parameter set is never reinterpreted */
    const sl_pid_config_t cfg_pa = { g.params.pid_kp, g.params.pid_ki, g.params.pid_kd,
                                     g.params.pid_d_tau_s, -1.0f, 1.0f, 1.0f / (float)SL_TICK_HZ };
    const sl_pid_config_t cfg_m = { g.params.motor_kp, g.params.motor_ki, g.params.motor_kd,
                                    g.params.motor_d_tau_s, -1.0f, 1.0f, 1.0f / (float)SL_TICK_HZ };
    const sl_pid_config_t cfg = motor_kind() ? cfg_m : cfg_pa;
    for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
        (void)sl_pid_init(&g_pid[c], &cfg); /* cfg validated by sl_params_check */
    }
    for (uint8_t c = g.params.n_chambers; c < SL_MAX_CHAMBERS; ++c) {
        g.command[c] = 0.0f;
        hal_valves_set(c, 0.0f, 0.0f, g.params.pwm.period_s); /* unused chambers: closed */
    }
    {
        /* p = (counts / full - v_min) / (v_max - v_min) * p_max = counts * scale + offset */
        const float span = g.params.sensor_v_max_frac - g.params.sensor_v_min_frac;
        const float full = (float)((1UL << g.params.sensor_adc_bits) - 1UL);
        g_pa_per_count = g.params.sensor_p_max_pa / (span * full);
        g_pa_offset = -g.params.sensor_v_min_frac * g.params.sensor_p_max_pa / span;
    }
    {
        const bool motor = motor_kind();
        sl_safety_config_t *sc = &g_safety_cfg;
        memset(sc, 0, sizeof *sc);
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
            sc->cap_pa[c] = g.params.cap_pa[c];
            sc->travel_max_m[c] = g.params.travel_max_m[c];
        }
        sc->adc_min = g.params.adc_min_counts;
        sc->adc_max = g.params.adc_max_counts;
        sc->heartbeat_timeout_ms = g.params.heartbeat_timeout_ms;
        sc->n_chambers = g.params.n_chambers;
        sc->motor = motor;
        memset(&g_safety_in, 0, sizeof g_safety_in);
    }
    g_pwm_cfg_ok = sl_pwm_prepare(&g.params.pwm, &g_pwm) == SL_OK;
    g_jobs[0] = (sl_job_t){ "telemetry", g.params.telemetry_period_ms, 0u, send_telemetry, 0u, 0u };
    g_jobs[1] = (sl_job_t){ "fw_heartbeat", HEARTBEAT_PERIOD_MS, 0u, send_fw_heartbeat, 0u, 0u };
    g_jobs[2] = (sl_job_t){ "link_status", LINK_STATUS_PERIOD_MS, 500u, send_link_status, 0u, 0u };
    g_jobs[3] = (sl_job_t){ "model_info", MODEL_INFO_PERIOD_MS, 0u, send_model_info_job, 0u, 0u };
}

/* The supervisor entered a state whose action is not PID (FAULT, VENT, IDLE, ...): its action
 * is applied to the outputs at once, through the HAL's override, not at the next PWM period
 * start: every inlet shut, every exhaust open (VENT, FAULT) or shut (HOLD); in ACTUATOR_KIND
 * MOTOR both H-bridge outputs off. The tick's run_actuators then writes the same duties. */
static void force_outputs(sl_action_t act)
{
    const bool vent = act == SL_ACT_VENT && !motor_kind();
    for (uint8_t c = 0; c < g.params.n_chambers; ++c) {
        hal_valves_force_safe(c, vent);
        g.command[c] = vent ? -1.0f : 0.0f;
    }
}

/* After every event or fault: a new non-PID state takes effect at once (force_outputs); the
 * supervisor left PREDICTIVE (by command or fault): the reference ring is emptied and the
 * predictor's set-points stay as they were (PRESSURE then holds them; VENT/FAULT vent). */
static void after_state_change(sl_state_t before)
{
    if (g.sup.state != before) {
        const sl_action_t act = sl_sup_action(&g.sup);
        if (act != SL_ACT_PID) {
            force_outputs(act);
        }
    }
    if (before == SL_STATE_PREDICTIVE && g.sup.state != SL_STATE_PREDICTIVE) {
        /* a step in flight is dropped: its result (if fw_background finishes it) belongs to an
         * ended session. The predictor's sl_pred_end follows in the main loop (pred_sync):
         * this may run in the tick's interrupt while a solve is under way. */
        g_pred_session++;
        g_pred_req_posted = false;
        g_pred_res_ready = false;
        g.pred_in_flight = false;
    }
}

/* Main-loop context (fw_on_message, fw_background), with the tick masked: ends the predictor's
 * session once the firmware has left it. */
static void pred_sync(void)
{
    if (g_pred_live && g_pred_live_session != g_pred_session) {
        sl_pred_end();
        g_pred_live = false;
    }
}

static void sup_event(sl_event_t ev)
{
    const sl_state_t before = g.sup.state;
    (void)sl_sup_event(&g.sup, ev);
    if (g.sup.state == SL_STATE_PRESSURE && before != SL_STATE_PRESSURE && before != SL_STATE_PREDICTIVE) {
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
            sl_pid_reset(&g_pid[c]);
        }
    }
    if (g.sup.state == SL_STATE_PREDICTIVE && before != SL_STATE_PREDICTIVE) {
        /* from IDLE the PIDs start fresh; from PRESSURE they go on (bumpless) */
        if (before != SL_STATE_PRESSURE) {
            for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
                sl_pid_reset(&g_pid[c]);
            }
        }
        /* the predictor starts from the set-points in force; the chambers it does not drive
         * vent (set-point 0). Entry is by MODE_CMD only: main-loop context, no solve running. */
        pred_sync();
        g_pred_session++;
        sl_pred_begin(g.setpoint_pa);
        g_pred_live = true;
        g_pred_live_session = g_pred_session;
        for (uint8_t c = sl_pred_n_inputs(); c < SL_MAX_CHAMBERS; ++c) {
            g.setpoint_pa[c] = 0.0f;
        }
        g_pred_next_tick = g.tick + 1u;
        g_y_fresh_mask = 0u;
        g_pred_req_posted = false;
        g_pred_res_ready = false;
        g_pred_req_step = 0u;
        g_pred_applied_any = false;
        g.pred_in_flight = false;
        g.pred_steps = 0u;
        g.pred_fail_streak = 0u;
    }
    after_state_change(before);
}

/* Latches a fault and reports it (and leaves PREDICTIVE cleanly). */
static void raise_fault(sl_fault_t code, uint8_t chamber, int32_t value)
{
    const sl_state_t before = g.sup.state;
    if (sl_sup_raise(&g.sup, code, chamber, value)) {
        send_fault();
    }
    after_state_change(before);
}

void fw_init(sl_clock_mode_t clock)
{
    memset(&g, 0, sizeof g);
    memset(g_hil_adc, 0, sizeof g_hil_adc);
    memset(g_hil_enc, 0, sizeof g_hil_enc);
    g_hil_enc_active = false;
    g_hil_enc_tick = 0u;
    g_hil_enc_mask = 0u;
    g_hil_active = false;
    g_hil_have_tick = false;
    g_hil_tick = 0u;
    g_hb_seq = 0u;
    sl_imu_init(&g_imu);
    g.clock = clock;
    g_pred_next_tick = 0u;
    g_y_fresh_mask = 0u;
    memset(&g_pred_req, 0, sizeof g_pred_req);
    memset(&g_pred_res, 0, sizeof g_pred_res);
    g_pred_req_posted = false;
    g_pred_res_ready = false;
    g_pred_session = 0u;
    g_pred_live = false;
    g_pred_live_session = 0u;
    g_pred_await_step = 0u;
    g_pred_req_step = 0u;
    g_pred_applied_any = false;
    g_pred_applied_step = 0u;
    g_pred_lockstep_bg = false;
    /* the deadline: in real time SL_PRED_DEADLINE_PCT % of the period on the HAL's counter;
     * none in lockstep (deterministic runs: the simulator owns the clock) */
    g.pred_max_cycles = clock == SL_CLOCK_REALTIME ? sl_pred_deadline_cycles(hal_cycles_per_ms()) : 0u;
    g.pred_ok = (g.pred_max_cycles != 0u ? sl_pred_init_deadline(hal_cycle_count, g.pred_max_cycles)
                                         : sl_pred_init()) == SL_OK;
    g.boot_id = hal_boot_id();
    sl_params_default(&g.params);
    sl_sup_init(&g.sup);
    apply_params();
    if (sl_params_check(&g.params) == SL_OK) {
        sup_event(SL_EV_BOOT_DONE);
    }
    send_model_info();
}

const sl_fw_state_t *fw_state(void) { return &g; }

const sl_imu_bank_t *fw_imu(void) { return &g_imu; }

/* ------------------------------------------------------------------ control tick */

/* The PID command as valve duties: the configuration was checked once by apply_params (the
 * checking call, with its error, should it ever have failed). */
static sl_err_t pwm_command(float u, sl_valve_duty_t *d)
{
    return g_pwm_cfg_ok ? sl_pwm_command_prepared(&g_pwm, u, d) : sl_pwm_command(&g.params.pwm, u, d);
}

/* ACTUATOR_KIND MOTOR: the position PID drives each motor's H-bridge through the valve PWM
 * path (u > 0 forward = inlet output, u < 0 reverse = exhaust output). Every supervisor action
 * but PID (IDLE, VENT, FAULT, heartbeat loss, BOOT) stops the motors: duty 0 on both outputs,
 * never "vent" (a vent would drive a motor to its end). */
static void run_motors(void)
{
    const uint8_t n = g.params.n_chambers;
    sl_action_t act = sl_sup_action(&g.sup);
    for (uint8_t c = 0; c < n; ++c) {
        sl_valve_duty_t d = { 0.0f, 0.0f };
        float u = 0.0f;
        if (act == SL_ACT_PID) {
            const float lim = g.params.position_max_m[c];
            float sp = g.position_setpoint_m[c];
            if (sp > lim) sp = lim;
            if (sp < -lim) sp = -lim;
            if (sl_pid_step(&g_pid[c], sp, g.position_m[c], &u) != SL_OK || pwm_command(u, &d) != SL_OK) {
                raise_fault(SL_FAULT_NONFINITE, c, 0);
                act = sl_sup_action(&g.sup); /* FAULT: the later channels stop this tick too */
                d.inlet = 0.0f;
                d.exhaust = 0.0f;
                u = 0.0f;
            }
        }
        g.command[c] = u;
        hal_valves_set(c, d.inlet, d.exhaust, g.params.pwm.period_s);
    }
}

static void run_actuators(void)
{
    const uint8_t n = g.params.n_chambers;
    if (motor_kind()) {
        run_motors();
        return;
    }
    /* chambers beyond n_chambers are closed once, by apply_params */
    sl_action_t act = sl_sup_action(&g.sup);
    for (uint8_t c = 0; c < n; ++c) {
        sl_valve_duty_t d = { 0.0f, 0.0f };
        float u = 0.0f;
        {
            if (act == SL_ACT_PID) {
                float sp = g.setpoint_pa[c];
                if (sp > g.params.setpoint_max_pa[c]) sp = g.params.setpoint_max_pa[c];
                if (sp <= 0.0f) {
                    /* a zero set-point is atmosphere: vent. A PID cannot reach it (the exhaust
                     * only falls toward ambient) and its integrator would wind up below zero. */
                    sl_pid_reset(&g_pid[c]);
                    d.exhaust = 1.0f;
                    u = -1.0f;
                } else if (sl_pid_step(&g_pid[c], sp, g.pressure_pa[c], &u) != SL_OK ||
                    pwm_command(u, &d) != SL_OK) {
                    raise_fault(SL_FAULT_NONFINITE, c, 0);
                    /* FAULT: force_outputs vented the chambers before this one, the later
                     * ones vent this tick too (not on the PID a fault has stopped) */
                    act = sl_sup_action(&g.sup);
                    d.inlet = 0.0f;
                    d.exhaust = 1.0f;
                    u = -1.0f;
                }
            } else if (act == SL_ACT_VENT) {
                d.exhaust = 1.0f;
                u = -1.0f;
            }
        }
        g.command[c] = u;
        hal_valves_set(c, d.inlet, d.exhaust, g.params.pwm.period_s);
    }
}

/* The failure streak and its SOLVER fault, the status counters, SOLVER_STATUS and the
 * PREDICT_INPUT of every input, for one judged step (applied or missed). */
static void pred_report(sl_pred_info_t *inf, const float *u)
{
    const uint8_t nu = sl_pred_n_inputs();
    if (inf->status == SL_PRED_SOLVED || inf->status == SL_PRED_WARMUP) {
        g.pred_fail_streak = 0u;
    } else if (g.pred_fail_streak < 255u) {
        g.pred_fail_streak++;
    }
    inf->fail_streak = g.pred_fail_streak;
    g.pred_steps++;
    g.pred_last_status = (uint8_t)inf->status;
    if (inf->status < SL_PRED_STATUS_COUNT && g.pred_status_counts[inf->status] < UINT32_MAX) {
        g.pred_status_counts[inf->status]++;
    }
    send_solver_status(inf);
    for (uint8_t j = 0; j < nu; ++j) {
        send_predict_input(inf->step, j, u[j]);
    }
    if (g.pred_fail_streak >= SL_PREDICT_FAIL_LIMIT) {
        raise_fault(SL_FAULT_SOLVER, 0xFFu, (int32_t)inf->status);
    }
}

/* Tick side of PREDICTIVE, after the supervisor's checks: a finished result of the step awaited
 * is applied (the input chambers' set-points: the PID follows them this tick); at the tick a
 * step is due, the step still awaited (if any) missed its deadline, and the new step's request
 * is posted for fw_background. */
static void pred_tick(void)
{
    if (g.sup.state != SL_STATE_PREDICTIVE) {
        return;
    }
    if (g_pred_res_ready) {
        g_pred_res_ready = false;
        if (g.pred_in_flight && g_pred_res.session == g_pred_session && g_pred_res.step == g_pred_await_step) {
            const uint8_t nu = sl_pred_n_inputs();
            g.pred_in_flight = false;
            for (uint8_t j = 0; j < nu; ++j) {
                g.setpoint_pa[j] = g_pred_res.u[j]; /* run_actuators clamps to the limit; <= 0 vents */
            }
            g_pred_applied_any = true;
            g_pred_applied_step = g_pred_res.step;
            pred_report(&g_pred_res.info, g_pred_res.u);
            if (g.sup.state != SL_STATE_PREDICTIVE) {
                return; /* the SOLVER fault */
            }
        }
    }
    if ((int32_t)(g.tick - g_pred_next_tick) < 0) {
        return;
    }
    g_pred_next_tick += sl_pred_period_ms();
    if (g.pred_in_flight) {
        /* not back by now: a missed deadline. The set-points stay; a late result is dropped
         * (its step is no longer awaited) and fw_background replaces its input in the
         * predictor's windows by the held one (sl_pred_reject_last). */
        sl_pred_info_t inf;
        memset(&inf, 0, sizeof inf);
        inf.status = SL_PRED_DEADLINE_REACHED;
        inf.err = SL_OK;
        inf.step = g_pred_await_step;
        inf.held = true;
        g.pred_in_flight = false;
        if (g.pred_deadline_missed < UINT32_MAX) g.pred_deadline_missed++;
        pred_report(&inf, g.setpoint_pa);
        if (g.sup.state != SL_STATE_PREDICTIVE) {
            return;
        }
    }
    const uint8_t ny = sl_pred_n_outputs();
    const uint32_t need = (uint32_t)((1UL << ((ny + 1u) / 2u)) - 1UL);
    g_pred_req.session = g_pred_session;
    g_pred_req.step = g_pred_req_step++;
    for (uint32_t i = 0; i < FW_PRED_NY && i < SL_MAX_OUTPUTS; ++i) {
        g_pred_req.y[i] = g.y[i];
    }
    g_pred_req.fresh = (g_y_fresh_mask & need) == need;
    g_y_fresh_mask = 0u;
    g_pred_await_step = g_pred_req.step;
    g.pred_in_flight = true;
    g_pred_req_posted = true;
    if (g.clock == SL_CLOCK_LOCKSTEP) {
        g_pred_lockstep_bg = true;
    }
}

void fw_background(void)
{
    pred_request_t rq;
    bool have = false;
    bool prev_applied = false;
    uint32_t lk = hal_tick_lock();
    pred_sync();
    if (g_pred_req_posted) {
        g_pred_req_posted = false;
        if (g_pred_live && g_pred_req.session == g_pred_session && g_pred_req.session == g_pred_live_session) {
            rq = g_pred_req;
            have = true;
        }
    }
    /* the predictor's last step (sl_pred_next_step() - 1) was applied, or it missed its
     * deadline: judged by the tick that posted this request at the latest */
    prev_applied = g_pred_applied_any && g_pred_applied_step + 1u == sl_pred_next_step();
    hal_tick_unlock(lk);
    if (!have) {
        return;
    }
    float u[SL_MAX_CHAMBERS];
    sl_pred_info_t inf;
    memset(u, 0, sizeof u);
    if (!prev_applied) {
        (void)sl_pred_reject_last(); /* nothing when no step ran yet */
    }
    while (sl_pred_next_step() < rq.step) {
        /* steps that missed their deadline before the solve could start (the main loop was
         * busy): held, so that the windows stay aligned in time */
        (void)sl_pred_step(NULL, false, u, &inf);
    }
    (void)sl_pred_step(rq.y, rq.fresh, u, &inf);
    lk = hal_tick_lock();
    if (rq.session == g_pred_session) {
        g_pred_res.session = rq.session;
        g_pred_res.step = rq.step;
        memcpy(g_pred_res.u, u, sizeof g_pred_res.u);
        g_pred_res.info = inf;
        g_pred_res.info.step = rq.step;
        g_pred_res_ready = true;
    }
    hal_tick_unlock(lk);
}

void fw_tick(void)
{
    g.tick++;
    hal_tick_begin(g.tick);

    sl_safety_inputs_t *const in = &g_safety_in;
    const bool motor = g_safety_cfg.motor;
    for (uint8_t c = 0; motor && c < g.params.n_chambers; ++c) {
        int32_t counts = g.encoder_counts[c];
        if (g_hil_enc_active) {
            counts = g_hil_enc[c];
        } else {
            const sl_err_t err = hal_encoder_read(c, &counts);
            if (err != SL_OK) {
                /* no encoder (or it failed): the position is unknown, the motors stop */
                counts = g.encoder_counts[c];
                raise_fault(SL_FAULT_SENSOR_RANGE, c, (int32_t)err);
            }
        }
        g.encoder_counts[c] = counts;
        g.position_m[c] = (float)counts * g.params.encoder_m_per_count;
        in->position_m[c] = g.position_m[c];
    }
    for (uint8_t c = 0; !motor && c < g.params.n_chambers; ++c) {
        uint16_t counts = 0u;
        if (g_hil_active) {
            counts = g_hil_adc[c];
        } else if (hal_adc_read(c, &counts) != SL_OK) {
            counts = 0u; /* outside the valid band: SENSOR_RANGE */
        }
        in->adc[c] = counts;
        in->pressure_pa[c] = (float)counts * g_pa_per_count + g_pa_offset;
        g.pressure_pa[c] = in->pressure_pa[c];
    }
    in->heartbeat_seen = g.heartbeat_seen;
    in->ms_since_heartbeat = g.tick - g.last_heartbeat_tick;

    {
        const sl_state_t before = g.sup.state;
        if (sl_sup_check(&g.sup, &g_safety_cfg, in) > 0) {
            send_fault();
        }
        after_state_change(before);
    }
    if (g.sup.state == SL_STATE_PREDICTIVE) {
        pred_tick();
    }
    run_actuators();
    (void)sl_sched_run(g_jobs, (uint8_t)(sizeof g_jobs / sizeof g_jobs[0]), g.tick);
}

/* ------------------------------------------------------------------ dispatch */

static bool on_host_heartbeat(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_host_heartbeat_t hb;
    if (softloop_dbc_host_heartbeat_unpack(&hb, d, len) != 0) return false;
    if (!g.heartbeat_seen) {
        send_model_info(); /* a host that connected after boot learns the model at once */
    }
    g.heartbeat_seen = true;
    sl_sup_host_seen(&g.sup); /* the watchdog is armed: active modes may be entered */
    g.last_heartbeat_tick = g.tick;
    return true;
}

SL_STATIC_ASSERT(SOFTLOOP_DBC_MODE_CMD_MODE_CLEAR_FAULT_CHOICE == 3u &&
                     SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE == 4u, mode_table_in_sync);

static bool on_mode_cmd(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_mode_cmd_t m;
    if (softloop_dbc_mode_cmd_unpack(&m, d, len) != 0 ||
        !softloop_dbc_mode_cmd_mode_is_in_range(m.mode)) {
        return false;
    }
    static const sl_event_t k_mode_event[] = {
        SL_EV_CMD_IDLE,     /* SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE */
        SL_EV_CMD_VENT,     /* ..._VENT_CHOICE */
        SL_EV_CMD_PRESSURE, /* ..._PRESSURE_CHOICE */
        SL_EV_CMD_CLEAR,    /* ..._CLEAR_FAULT_CHOICE */
        SL_EV_CMD_PREDICTIVE, /* ..._PREDICTIVE_CHOICE */
    };
    if (k_mode_event[m.mode] == SL_EV_CMD_PREDICTIVE && (!g.pred_ok || motor_kind())) {
        /* no predictive model in this image (or it failed its check at boot): refused. PREDICTIVE
         * is pneumatic-only: its models map chamber pressures to outputs, and its inputs are
         * pressure set-points; in ACTUATOR_KIND MOTOR it is refused the same way. */
        if (g.sup.rejected_events < UINT16_MAX) g.sup.rejected_events++;
        return true;
    }
    /* PRESSURE / PREDICTIVE before the first host heartbeat: refused and counted by the
     * supervisor (no active mode while no host watches, supervisor.h) */
    sup_event(k_mode_event[m.mode]);
    return true;
}

static bool set_setpoint(uint8_t c, uint16_t raw)
{
    if (c >= SL_MAX_CHAMBERS) return false;
    g.setpoint_pa[c] = softloop_dbc_pressure_setpoint_setpoint_0_decode(raw);
    return true;
}

static bool on_pressure_setpoint(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_pressure_setpoint_t s;
    if (softloop_dbc_pressure_setpoint_unpack(&s, d, len) != 0) return false;
    uint16_t raw[SETPOINTS_PER_FRAME];
    switch (s.group) {
    case 0: raw[0] = s.setpoint_0; raw[1] = s.setpoint_1; raw[2] = s.setpoint_2; break;
    case 1: raw[0] = s.setpoint_3; raw[1] = s.setpoint_4; raw[2] = s.setpoint_5; break;
    case 2: raw[0] = s.setpoint_6; raw[1] = s.setpoint_7; raw[2] = s.setpoint_8; break;
    default: return false;
    }
    for (uint8_t j = 0; j < SETPOINTS_PER_FRAME; ++j) {
        if (!softloop_dbc_pressure_setpoint_setpoint_0_is_in_range(raw[j])) return false;
    }
    for (uint8_t j = 0; j < SETPOINTS_PER_FRAME; ++j) {
        const uint8_t c = (uint8_t)(s.group * SETPOINTS_PER_FRAME + j);
        if (g.sup.state == SL_STATE_PREDICTIVE && c < sl_pred_n_inputs()) {
            continue; /* the predictor owns these set-points */
        }
        (void)set_setpoint(c, raw[j]);
    }
    return true;
}

/* POSITION_SETPOINT (ACTUATOR_KIND MOTOR; stored in either kind, used by the motor PID). */
static bool on_position_setpoint(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_position_setpoint_t s;
    if (softloop_dbc_position_setpoint_unpack(&s, d, len) != 0) return false;
    int32_t raw[POSITIONS_PER_FRAME] = { 0, 0, 0 };
    uint8_t k = POSITIONS_PER_FRAME;
    switch (s.group) {
    case 0: raw[0] = s.position_0; raw[1] = s.position_1; raw[2] = s.position_2; break;
    case 1: raw[0] = s.position_3; raw[1] = s.position_4; raw[2] = s.position_5; break;
    case 2: raw[0] = s.position_6; raw[1] = s.position_7; k = 2u; break; /* 8 channels */
    default: return false;
    }
    for (uint8_t j = 0; j < k; ++j) {
        if (!softloop_dbc_position_setpoint_position_0_is_in_range(raw[j])) return false;
    }
    for (uint8_t j = 0; j < k; ++j) {
        const uint8_t c = (uint8_t)(s.group * POSITIONS_PER_FRAME + j);
        g.position_setpoint_m[c] = softloop_dbc_position_setpoint_position_0_decode(raw[j]);
    }
    return true;
}

/* HIL_ENCODER: the simulator's encoder counts for tick TICK, before its HIL_SENSOR frames. */
static bool on_hil_encoder(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_hil_encoder_t e;
    if (softloop_dbc_hil_encoder_unpack(&e, d, len) != 0) return false;
    int32_t v[HIL_ENC_PER_FRAME];
    switch (e.group) {
    case 0: v[0] = e.counts_0; v[1] = e.counts_1; break;
    case 1: v[0] = e.counts_2; v[1] = e.counts_3; break;
    case 2: v[0] = e.counts_4; v[1] = e.counts_5; break;
    case 3: v[0] = e.counts_6; v[1] = e.counts_7; break;
    default: return false;
    }
    if (!g_hil_enc_active || e.tick != g_hil_enc_tick) {
        g_hil_enc_tick = e.tick;
        g_hil_enc_mask = 0u;
    }
    for (uint8_t j = 0; j < HIL_ENC_PER_FRAME; ++j) {
        g_hil_enc[e.group * HIL_ENC_PER_FRAME + j] = v[j];
    }
    g_hil_enc_mask = (uint8_t)(g_hil_enc_mask | (1u << e.group));
    g_hil_enc_active = true;
    return true;
}

/* Lockstep, MOTOR kind: every group of HIL_ENCODER for tick `tick` arrived before the tick. */
static bool hil_encoders_fresh(uint16_t tick)
{
    const uint8_t groups = (uint8_t)((g.params.n_chambers + HIL_ENC_PER_FRAME - 1u) / HIL_ENC_PER_FRAME);
    const uint8_t need = (uint8_t)((1u << groups) - 1u);
    return g_hil_enc_active && g_hil_enc_tick == tick && (g_hil_enc_mask & need) == need;
}

static bool on_measurement(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_measurement_t m;
    if (softloop_dbc_measurement_unpack(&m, d, len) != 0) return false;
    if (m.index >= SL_MAX_OUTPUTS / 2u) return false;
    /* every element of MEASUREMENT shares the scaling of Y_0 */
    int32_t a = 0, b = 0;
    switch (m.index) {
#define Y_CASE(i, e0, e1) case i: a = m.y_##e0; b = m.y_##e1; break;
        Y_CASE(0, 0, 1) Y_CASE(1, 2, 3) Y_CASE(2, 4, 5) Y_CASE(3, 6, 7) Y_CASE(4, 8, 9)
        Y_CASE(5, 10, 11) Y_CASE(6, 12, 13) Y_CASE(7, 14, 15) Y_CASE(8, 16, 17)
        Y_CASE(9, 18, 19) Y_CASE(10, 20, 21) Y_CASE(11, 22, 23) Y_CASE(12, 24, 25)
        Y_CASE(13, 26, 27) Y_CASE(14, 28, 29) Y_CASE(15, 30, 31) Y_CASE(16, 32, 33)
        Y_CASE(17, 34, 35) Y_CASE(18, 36, 37) Y_CASE(19, 38, 39) Y_CASE(20, 40, 41)
        Y_CASE(21, 42, 43) Y_CASE(22, 44, 45) Y_CASE(23, 46, 47)
#undef Y_CASE
    default: return false;
    }
    if (!softloop_dbc_measurement_y_0_is_in_range(a) || !softloop_dbc_measurement_y_0_is_in_range(b)) {
        return false;
    }
    g.y[2u * m.index] = softloop_dbc_measurement_y_0_decode(a);
    g.y[2u * m.index + 1u] = softloop_dbc_measurement_y_0_decode(b);
    if (g.y_valid_count < 254u) g.y_valid_count = (uint8_t)(g.y_valid_count + 2u);
    g_y_fresh_mask |= (uint32_t)(1UL << m.index);
    return true;
}

static bool on_reference(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_reference_t r;
    if (softloop_dbc_reference_unpack(&r, d, len) != 0) return false;
    if (!softloop_dbc_reference_y_a_is_in_range(r.y_a) || !softloop_dbc_reference_y_b_is_in_range(r.y_b)) {
        return false;
    }
    return sl_pred_set_reference(r.step, r.pair, softloop_dbc_reference_y_a_decode(r.y_a),
                                 softloop_dbc_reference_y_b_decode(r.y_b));
}

static bool on_param_set(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_param_set_t p;
    if (softloop_dbc_param_set_unpack(&p, d, len) != 0) return false;
    sl_param_status_t st;
    if (g.sup.state != SL_STATE_IDLE && g.sup.state != SL_STATE_BOOT) {
        st = SL_PARAM_BUSY;
    } else {
        st = sl_params_set(&g.params, p.id, p.value);
        if (st == SL_PARAM_OK) {
            apply_params();
        }
    }
    send_param_value(p.id, st);
    return st == SL_PARAM_OK || st == SL_PARAM_BUSY;
}

static bool on_param_get(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_param_get_t p;
    if (softloop_dbc_param_get_unpack(&p, d, len) != 0) return false;
    float v;
    const sl_param_status_t st = sl_params_get(&g.params, p.id, &v);
    send_param_value(p.id, st);
    return st == SL_PARAM_OK;
}

/* HIL_IMU: one half of an IMU sample; a complete sample is checked and forwarded at once
 * (IMU_TELEMETRY, at the IMU's own rate, outside the control tick). */
static bool on_hil_imu(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_hil_imu_t m;
    if (softloop_dbc_hil_imu_unpack(&m, d, len) != 0) return false;
    int16_t xyz[3];
    if (m.kind == (uint8_t)SL_IMU_ACCEL) {
        xyz[0] = m.accel_x; xyz[1] = m.accel_y; xyz[2] = m.accel_z;
    } else {
        xyz[0] = m.gyro_x; xyz[1] = m.gyro_y; xyz[2] = m.gyro_z;
    }
    bool complete = false;
    if (sl_imu_put(&g_imu, m.imu, m.kind, m.counter, xyz, g.tick, &complete) != SL_OK) return false;
    if (complete) {
        send_imu_telemetry(m.imu);
    }
    return true;
}

static bool on_hil_sensor(const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_hil_sensor_t s;
    if (softloop_dbc_hil_sensor_unpack(&s, d, len) != 0) return false;
    uint16_t adc[HIL_ADC_PER_FRAME];
    switch (s.group) {
    case 0: adc[0] = s.adc_0; adc[1] = s.adc_1; adc[2] = s.adc_2; break;
    case 1: adc[0] = s.adc_3; adc[1] = s.adc_4; adc[2] = s.adc_5; break;
    case 2: adc[0] = s.adc_6; adc[1] = s.adc_7; adc[2] = s.adc_8; break;
    default: return false;
    }
    for (uint8_t j = 0; j < HIL_ADC_PER_FRAME; ++j) {
        const unsigned c = (unsigned)s.group * HIL_ADC_PER_FRAME + j;
        if (c < SL_MAX_CHAMBERS) g_hil_adc[c] = adc[j];
    }
    g_hil_active = true;
    if (!s.last || g.clock != SL_CLOCK_LOCKSTEP) {
        return true;
    }
    if (g_hil_have_tick && s.tick == g_hil_tick) {
        /* the simulator repeated a tick (its answer was lost): answer again, do not run twice */
        g.counters.hil_duplicate++;
        send_hil_actuator(s.tick);
        return true;
    }
    if (g_hil_have_tick && s.tick != (uint16_t)(g_hil_tick + 1u)) {
        raise_fault(SL_FAULT_HIL_SEQUENCE, 0xFFu, (int32_t)s.tick);
    }
    if (motor_kind() && !hil_encoders_fresh(s.tick)) {
        /* a motor tick on stale (or no) encoder counts: the motors stop */
        raise_fault(SL_FAULT_HIL_SEQUENCE, 0xFFu, (int32_t)s.tick);
    }
    g_hil_have_tick = true;
    g_hil_tick = s.tick;
    g.counters.hil_ticks++;
    fw_tick();
    send_hil_actuator(s.tick);
    return true;
}

typedef bool (*rx_handler_t)(const uint8_t *data, uint8_t len);
typedef struct {
    uint16_t id;
    rx_handler_t fn;
} rx_entry_t;

/* Messages the firmware receives; everything else is counted and dropped. */
static const rx_entry_t k_rx[] = {
    { SOFTLOOP_DBC_HOST_HEARTBEAT_FRAME_ID, on_host_heartbeat },
    { SOFTLOOP_DBC_MODE_CMD_FRAME_ID, on_mode_cmd },
    { SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, on_pressure_setpoint },
    { SOFTLOOP_DBC_MEASUREMENT_FRAME_ID, on_measurement },
    { SOFTLOOP_DBC_REFERENCE_FRAME_ID, on_reference },
    { SOFTLOOP_DBC_PARAM_SET_FRAME_ID, on_param_set },
    { SOFTLOOP_DBC_PARAM_GET_FRAME_ID, on_param_get },
    { SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, on_hil_sensor },
    { SOFTLOOP_DBC_POSITION_SETPOINT_FRAME_ID, on_position_setpoint },
    { SOFTLOOP_DBC_HIL_ENCODER_FRAME_ID, on_hil_encoder },
    { SOFTLOOP_DBC_HIL_IMU_FRAME_ID, on_hil_imu },
};

static void dispatch(const sl_msg_t *msg)
{
    const int dbc_len = sl_msg_dbc_length(msg->id);
    if (dbc_len < 0 || msg->len != (uint8_t)dbc_len) {
        g.counters.rx_dropped++;
        return;
    }
    for (size_t i = 0; i < sizeof k_rx / sizeof k_rx[0]; ++i) {
        if (k_rx[i].id == msg->id) {
            if (k_rx[i].fn(msg->data, msg->len)) {
                g.counters.rx_ok++;
            } else {
                g.counters.rx_dropped++;
            }
            return;
        }
    }
    g.counters.rx_dropped++;
}

void fw_on_message(const sl_msg_t *msg)
{
    if (msg == NULL) {
        return;
    }
    /* the frame's dispatch and the tick never interleave (firmware.h) */
    const uint32_t lk = hal_tick_lock();
    pred_sync();
    dispatch(msg);
    const bool bg = g_pred_lockstep_bg;
    g_pred_lockstep_bg = false;
    hal_tick_unlock(lk);
    if (bg) {
        /* lockstep: the step this frame's tick requested, solved before the next frame */
        fw_background();
    }
}

void fw_on_link_error(sl_err_t reason)
{
    const uint32_t lk = hal_tick_lock();
    g.counters.rx_dropped++;
    /* The receiver discarded bytes that were not a frame to find the next boundary (a 0x00, an
     * slcan line end): garbage, a frame cut short, an over-long run, bytes lost in the UART.
     * A well-formed frame it refuses (version, id, length, a closed slcan channel) is not. */
    if (reason == SL_ERR_COBS || reason == SL_ERR_TRUNCATED || reason == SL_ERR_OVERSIZE ||
        reason == SL_ERR_CRC || reason == SL_ERR_RANGE || reason == SL_ERR_IO) {
        g.counters.resync++;
    }
    hal_tick_unlock(lk);
}

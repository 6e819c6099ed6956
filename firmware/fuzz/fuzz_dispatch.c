/* libFuzzer harness: the firmware's dispatch and control tick (core/firmware.c) with the
 * supervisor's invariants as assertions. Built twice: fuzz_dispatch (the image without a model)
 * and fuzz_dispatch_model (the committed default DeePC model, so PREDICTIVE runs).
 *
 * Input: byte 0 picks the clock (bit 0: lockstep, else realtime); then a sequence of ops
 *   0x00-0x3F  a message to a receivable id (k_ids[op % N]) with the DBC's length; 8 payload
 *              bytes follow (missing bytes read as 0)
 *   0x40-0x7F  a raw message: id (2 bytes, & 0x7FF), len (1 byte, & 0x0F), 8 payload bytes
 *   0x80-0xBF  ticks: (op & 0x1F) + 1, times 64 if op & 0x20. Realtime: fw_tick() then
 *              fw_background() (the main loop's predictive solve, as the images run it); lockstep:
 *              the HIL_ENCODER (motor kind) and HIL_SENSOR frames of the next tick, LAST=1 on
 *              the last group, as the simulator sends them
 *   0xC0-0xDF  ADC counts of chamber op & 7 (2 bytes, & 0xFFF) for the following ticks
 *   0xE0-0xFF  encoder counts of channel op & 7 (4 bytes; bit 3 of op: not wired, realtime)
 * At most MAX_TICKS ticks per input.
 *
 * Checked after every op (the supervisor's invariants, supervisor.h and firmware.c):
 *   - state in range, never BOOT after boot, PREDICTIVE only with a model that passed its check
 *   - an active state (PRESSURE, PREDICTIVE) only after a host heartbeat (watchdog armed)
 *   - FAULT left only by an accepted MODE_CMD CLEAR_FAULT, and then to IDLE; fault bits only in FAULT
 *   - the outputs the HAL was last given (hal_valves_set, hal_valves_force_safe): IDLE every
 *     valve shut; VENT / FAULT every inlet shut, every exhaust open (motor: both off), at once,
 *     not at the next tick; chambers beyond N_CHAMBERS shut
 * after every tick:
 *   - the watchdog: heartbeat seen and silent > HEARTBEAT_TIMEOUT ms -> HEARTBEAT_LOST latched
 *   - a chamber above its cap -> FAULT (OVERPRESSURE, or SENSOR_RANGE first; pneumatic)
 * and on every call into the HAL / PID (link wrappers, -Wl,--wrap):
 *   - hal_valves_force_safe never opens a motor's output
 *   - valve duties finite and in [0, 1], period finite and > 0; a motor never driven both ways
 *   - IDLE: all closed; VENT / FAULT: inlet closed (pneumatic: exhaust open)
 *   - a PID step that succeeds had finite set-point, measurement and output, |u| <= 1, and its
 *     set-point within the chamber's SETPOINT_MAX and cap (motor: within +-POSITION_MAX)
 * A violation traps (__builtin_trap): libFuzzer reports it as a crash with the input. */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#ifdef SL_FUZZ_TRACE
#include <stdio.h> /* -DSL_FUZZ_TRACE: one line per op on stderr, to follow one input */
#endif

#include "control/pid.h"
#include "core/firmware.h"
#include "core/supervisor.h"
#include "hal/host/hal_host.h"
#include "softloop_dbc.h"

#include "fuzz_check.h"
#define MAX_TICKS 2000u /* > the default HEARTBEAT_TIMEOUT_MS (300): the watchdog trips */

static const uint16_t k_ids[] = {
    SOFTLOOP_DBC_HOST_HEARTBEAT_FRAME_ID, SOFTLOOP_DBC_MODE_CMD_FRAME_ID,
    SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, SOFTLOOP_DBC_MEASUREMENT_FRAME_ID,
    SOFTLOOP_DBC_REFERENCE_FRAME_ID, SOFTLOOP_DBC_PARAM_SET_FRAME_ID,
    SOFTLOOP_DBC_PARAM_GET_FRAME_ID, SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID,
    SOFTLOOP_DBC_POSITION_SETPOINT_FRAME_ID, SOFTLOOP_DBC_HIL_ENCODER_FRAME_ID,
};
#define N_IDS (sizeof k_ids / sizeof k_ids[0])

/* ------------------------------------------------------------ HAL / PID wrappers */

static float g_inlet[SL_MAX_CHAMBERS];
static float g_exhaust[SL_MAX_CHAMBERS];
static bool g_pid_called;
static float g_pid_sp;

void __real_hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s);
sl_err_t __real_sl_pid_step(sl_pid_t *pid, float setpoint, float measurement, float *u);

static bool motor(const sl_fw_state_t *s) { return s->params.actuator_kind == (uint8_t)SL_ACTUATOR_MOTOR; }

void __wrap_hal_valves_set(uint8_t c, float in, float ex, float period_s)
{
    const sl_fw_state_t *s = fw_state();
    const sl_state_t st = s->sup.state;
    CHECK(c < SL_MAX_CHAMBERS);
    CHECK(isfinite(in) && in >= 0.0f && in <= 1.0f);
    CHECK(isfinite(ex) && ex >= 0.0f && ex <= 1.0f);
    CHECK(isfinite(period_s) && period_s > 0.0f);
    if (c < s->params.n_chambers) {
        if (motor(s)) {
            CHECK(in == 0.0f || ex == 0.0f);
            if (st != SL_STATE_PRESSURE) CHECK(in == 0.0f && ex == 0.0f); /* every action but PID stops */
        } else if (st == SL_STATE_IDLE || st == SL_STATE_BOOT) {
            CHECK(in == 0.0f && ex == 0.0f);
        } else if (st == SL_STATE_VENT || st == SL_STATE_FAULT) {
            CHECK(in == 0.0f && ex == 1.0f);
        }
        if (g_pid_called) {
            const float sp = g_pid_sp;
            if (motor(s)) {
                CHECK(fabsf(sp) <= s->params.position_max_m[c]);
                CHECK(s->params.position_max_m[c] <= s->params.travel_max_m[c]);
            } else {
                CHECK(sp > 0.0f && sp <= s->params.setpoint_max_pa[c] && sp <= s->params.cap_pa[c]);
            }
        } else if (!motor(s) && (st == SL_STATE_PRESSURE || st == SL_STATE_PREDICTIVE)) {
            CHECK(in == 0.0f); /* no PID step: the set-point was <= 0 (vent) or it failed */
        }
    } else {
        CHECK(in == 0.0f && ex == 0.0f); /* unused chambers are closed */
    }
    g_pid_called = false;
    g_inlet[c] = in;
    g_exhaust[c] = ex;
    __real_hal_valves_set(c, in, ex, period_s);
}

/* the fail-safe override (hal.h): inlet shut at once, exhaust open (vent) or shut */
/* weak: the harness also links against a tree from before the override (issue 21.2), to show
 * that its checks fail there */
__attribute__((weak)) void __real_hal_valves_force_safe(uint8_t chamber, bool exhaust_open);
void __wrap_hal_valves_force_safe(uint8_t c, bool exhaust_open)
{
    CHECK(c < SL_MAX_CHAMBERS);
    CHECK(!exhaust_open || !motor(fw_state())); /* a motor is stopped, never driven to its end */
    g_inlet[c] = 0.0f;
    g_exhaust[c] = exhaust_open ? 1.0f : 0.0f;
    __real_hal_valves_force_safe(c, exhaust_open);
}

sl_err_t __wrap_sl_pid_step(sl_pid_t *pid, float setpoint, float measurement, float *u)
{
    const sl_err_t err = __real_sl_pid_step(pid, setpoint, measurement, u);
    if (err == SL_OK) {
        CHECK(isfinite(setpoint) && isfinite(measurement));
        CHECK(u != NULL && isfinite(*u) && *u >= -1.0f && *u <= 1.0f);
        g_pid_called = true;
        g_pid_sp = setpoint;
    } else {
        g_pid_called = false;
    }
    return err;
}

/* ------------------------------------------------------------ driving the firmware */

static uint16_t g_adc[SL_MAX_CHAMBERS];
static int32_t g_enc[SL_MAX_CHAMBERS];
static uint16_t g_hil_tick;
static bool g_lockstep;

static sl_err_t drop_tx(const sl_msg_t *m, void *ctx)
{
    (void)ctx;
    CHECK(m != NULL && m->len <= SL_FRAME_MAX_PAYLOAD && m->id <= SL_FRAME_ID_MAX);
    CHECK(sl_msg_dbc_length(m->id) == (int)m->len); /* the firmware sends only DBC messages */
    return SL_OK;
}

static void deliver(uint16_t id, const uint8_t *d, int len)
{
    sl_msg_t m;
    memset(&m, 0, sizeof m);
    CHECK(len >= 0 && len <= (int)SL_FRAME_MAX_PAYLOAD);
    m.id = id;
    m.len = (uint8_t)len;
    memcpy(m.data, d, (size_t)len);
    fw_on_message(&m);
}

static void hil_tick(void)
{
    const sl_fw_state_t *s = fw_state();
    const uint8_t n = s->params.n_chambers;
    uint8_t buf[8];
    ++g_hil_tick;
    if (motor(s)) {
        const uint8_t groups = (uint8_t)((n + 1u) / 2u);
        for (uint8_t grp = 0; grp < groups; ++grp) {
            struct softloop_dbc_hil_encoder_t e;
            softloop_dbc_hil_encoder_init(&e);
            e.tick = g_hil_tick;
            e.group = grp;
            switch (grp) {
            case 0: e.counts_0 = g_enc[0]; e.counts_1 = g_enc[1]; break;
            case 1: e.counts_2 = g_enc[2]; e.counts_3 = g_enc[3]; break;
            case 2: e.counts_4 = g_enc[4]; e.counts_5 = g_enc[5]; break;
            default: e.counts_6 = g_enc[6]; e.counts_7 = g_enc[7]; break;
            }
            deliver(SOFTLOOP_DBC_HIL_ENCODER_FRAME_ID, buf, softloop_dbc_hil_encoder_pack(buf, &e, sizeof buf));
        }
    }
    const uint8_t groups = (uint8_t)((n + 2u) / 3u);
    for (uint8_t grp = 0; grp < groups || grp == 0; ++grp) {
        struct softloop_dbc_hil_sensor_t h;
        softloop_dbc_hil_sensor_init(&h);
        h.tick = g_hil_tick;
        h.group = grp;
        h.last = (grp + 1u >= groups) ? 1u : 0u;
        switch (grp) {
        case 0: h.adc_0 = g_adc[0]; h.adc_1 = g_adc[1]; h.adc_2 = g_adc[2]; break;
        case 1: h.adc_3 = g_adc[3]; h.adc_4 = g_adc[4]; h.adc_5 = g_adc[5]; break;
        default: h.adc_6 = g_adc[6]; h.adc_7 = g_adc[7]; break;
        }
        deliver(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, buf, softloop_dbc_hil_sensor_pack(buf, &h, sizeof buf));
    }
}

/* invariants that hold after anything */
static void check_always(sl_state_t before, bool was_clear)
{
    const sl_fw_state_t *s = fw_state();
    const sl_state_t st = s->sup.state;
    CHECK((unsigned)st < (unsigned)SL_STATE_COUNT);
    CHECK(st != SL_STATE_BOOT);
    CHECK(st != SL_STATE_PREDICTIVE || s->pred_ok);
    CHECK((st != SL_STATE_PRESSURE && st != SL_STATE_PREDICTIVE) || s->heartbeat_seen);
    if (before == SL_STATE_FAULT && st != SL_STATE_FAULT) {
        CHECK(was_clear && st == SL_STATE_IDLE);
    }
    CHECK(s->sup.fault_bits == 0u || st == SL_STATE_FAULT);
    CHECK(s->params.n_chambers >= 1u && s->params.n_chambers <= SL_MAX_CHAMBERS);
    /* the outputs as the HAL was last told (hal_valves_set or the override): a state whose
     * action is not PID holds (everything shut) or vents (inlets shut, exhausts open) at once,
     * after the message that entered it, not at the next tick */
    for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
        if (c >= s->params.n_chambers) {
            CHECK(g_inlet[c] == 0.0f && g_exhaust[c] == 0.0f);
        } else if (st == SL_STATE_VENT || st == SL_STATE_FAULT) {
            CHECK(g_inlet[c] == 0.0f && g_exhaust[c] == (motor(s) ? 0.0f : 1.0f));
        } else if (st == SL_STATE_IDLE || st == SL_STATE_BOOT) {
            CHECK(g_inlet[c] == 0.0f && g_exhaust[c] == 0.0f);
        }
    }
#ifdef SL_FUZZ_TRACE /* a debug build of one input: what each op did */
    fprintf(stderr, "tick %u state %d bits %#x hb %d sp0 %.0f p0 %.0f in0 %.2f ex0 %.2f\n", (unsigned)s->tick,
            (int)st, (unsigned)s->sup.fault_bits, (int)s->heartbeat_seen, (double)s->setpoint_pa[0],
            (double)s->pressure_pa[0], (double)g_inlet[0], (double)g_exhaust[0]);
#endif
}

/* invariants that hold right after a control tick */
static void check_after_tick(void)
{
    const sl_fw_state_t *s = fw_state();
    const sl_state_t st = s->sup.state;
    if (s->heartbeat_seen && s->tick - s->last_heartbeat_tick > s->params.heartbeat_timeout_ms) {
        CHECK(st == SL_STATE_FAULT && (s->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST)));
    }
    if (!motor(s)) {
        for (uint8_t c = 0; c < s->params.n_chambers; ++c) {
            if (!(s->pressure_pa[c] <= s->params.cap_pa[c])) {
                CHECK(st == SL_STATE_FAULT); /* OVERPRESSURE, or SENSOR_RANGE if out of the band */
            }
        }
    }
}

static bool is_clear_cmd(uint16_t id, const uint8_t *d, uint8_t len)
{
    struct softloop_dbc_mode_cmd_t m;
    return id == SOFTLOOP_DBC_MODE_CMD_FRAME_ID && len == 1u &&
           softloop_dbc_mode_cmd_unpack(&m, d, len) == 0 &&
           m.mode == SOFTLOOP_DBC_MODE_CMD_MODE_CLEAR_FAULT_CHOICE;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t i = 0;
    uint32_t ticks = 0;
    if (size < 1u) return 0;
    g_lockstep = (data[i++] & 1u) != 0u;
    for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
        g_adc[c] = 410u; /* 0 Pa on the default sensor */
        g_enc[c] = 0;
        g_inlet[c] = 0.0f;
        g_exhaust[c] = 0.0f;
        hal_host_set_adc(c, g_adc[c]);
        hal_host_set_encoder(c, 0, 1);
    }
    g_hil_tick = 0u;
    g_pid_called = false;
    hal_host_set_link(drop_tx, NULL);
    fw_init(g_lockstep ? SL_CLOCK_LOCKSTEP : SL_CLOCK_REALTIME);
    check_always(SL_STATE_IDLE, false);

    while (i < size) {
        const uint8_t op = data[i++];
        const sl_state_t before = fw_state()->sup.state;
        if (op < 0x80u) {
            uint8_t d[8] = { 0 };
            uint16_t id;
            int len;
            if (op < 0x40u) {
                id = k_ids[op % N_IDS];
                len = sl_msg_dbc_length(id);
            } else {
                uint8_t h[3] = { 0, 0, 0 };
                for (int k = 0; k < 3 && i < size; ++k) h[k] = data[i++];
                id = (uint16_t)(((unsigned)h[0] << 8 | h[1]) & SL_FRAME_ID_MAX);
                len = h[2] & 0x0F;
            }
            for (int k = 0; k < 8 && i < size; ++k) d[k] = data[i++];
            sl_msg_t m;
            memset(&m, 0, sizeof m);
            m.id = id;
            m.len = (uint8_t)len; /* up to 15: fw_on_message must refuse a length the DBC does not give */
            memcpy(m.data, d, sizeof m.data);
            const bool clear = is_clear_cmd(id, d, (uint8_t)len);
            const uint32_t t0 = fw_state()->tick;
            fw_on_message(&m);
            check_always(before, clear);
            if (fw_state()->tick != t0) check_after_tick(); /* a HIL_SENSOR frame ran a tick */
        } else if (op < 0xC0u) {
            uint32_t n = (op & 0x1Fu) + 1u;
            if (op & 0x20u) n *= 64u;
            for (uint32_t k = 0; k < n && ticks < MAX_TICKS; ++k, ++ticks) {
                const sl_state_t b = fw_state()->sup.state;
                if (g_lockstep) hil_tick();
                else { fw_tick(); fw_background(); }
                check_always(b, false);
                check_after_tick();
            }
        } else if (op < 0xE0u) {
            uint8_t h[2] = { 0, 0 };
            for (int k = 0; k < 2 && i < size; ++k) h[k] = data[i++];
            g_adc[op & 7u] = (uint16_t)(((unsigned)h[0] << 8 | h[1]) & 0x0FFFu);
            hal_host_set_adc(op & 7u, g_adc[op & 7u]);
        } else {
            uint8_t h[4] = { 0, 0, 0, 0 };
            for (int k = 0; k < 4 && i < size; ++k) h[k] = data[i++];
            g_enc[op & 7u] = (int32_t)((uint32_t)h[0] << 24 | (uint32_t)h[1] << 16 | (uint32_t)h[2] << 8 | h[3]);
            hal_host_set_encoder(op & 7u, g_enc[op & 7u], (op & 8u) == 0u);
        }
    }
    return 0;
}

/* Safety supervisor: transitions, actions and names are const tables, each kept in sync with
 * its enum by SL_STATIC_ASSERT. See supervisor.h for the contract.
 */
#include "supervisor.h"

#include <math.h>
#include <stddef.h>

#include "sl_assert.h"

/* Next-state entry meaning "this event is refused in this state". */
#define SUP_REFUSED ((uint8_t)0xFFu)
#define SUP_NO_CHAMBER ((uint8_t)0xFFu)

SL_STATIC_ASSERT((unsigned)SL_STATE_COUNT < 0xFFu, state_fits_table_entry);
SL_STATIC_ASSERT((unsigned)SL_FAULT_COUNT - 1u <= 16u, fault_bits_fit_uint16);

#define B SL_STATE_BOOT
#define I SL_STATE_IDLE
#define P SL_STATE_PRESSURE
#define V SL_STATE_VENT
#define F SL_STATE_FAULT
#define D SL_STATE_PREDICTIVE
#define X SUP_REFUSED

/* k_next[state][event]: next state, or X (refused); an entry that is an active state (P, D) is
 * refused as well until sl_sup_host_seen (sl_sup_event). Columns follow sl_event_t:
 *                 BOOT_DONE CMD_IDLE CMD_VENT CMD_PRESSURE CMD_CLEAR FAULT CMD_PREDICTIVE
 * PREDICTIVE is entered from IDLE or PRESSURE only (not from VENT: the arm is deflating toward
 * a state the predictor's past window does not describe). */
static const uint8_t k_next[SL_STATE_COUNT][SL_EV_COUNT] = {
    /* BOOT       */ {I, X, X, X, X, F, X},
    /* IDLE       */ {X, I, V, P, I, F, D},
    /* PRESSURE   */ {X, I, V, P, P, F, D},
    /* VENT       */ {X, I, V, P, V, F, X},
    /* FAULT      */ {X, X, X, X, I, F, X},
    /* PREDICTIVE */ {X, I, V, P, D, F, D},
};
SL_STATIC_ASSERT(sizeof(k_next) / sizeof(k_next[0]) == SL_STATE_COUNT, next_rows_in_sync);
SL_STATIC_ASSERT(sizeof(k_next[0]) / sizeof(k_next[0][0]) == SL_EV_COUNT, next_cols_in_sync);

#undef B
#undef I
#undef P
#undef V
#undef F
#undef D
#undef X

static const sl_action_t k_action[] = {
    SL_ACT_HOLD, /* BOOT */
    SL_ACT_HOLD, /* IDLE */
    SL_ACT_PID,  /* PRESSURE */
    SL_ACT_VENT, /* VENT */
    SL_ACT_VENT, /* FAULT */
    SL_ACT_PID,  /* PREDICTIVE: the predictor writes the set-points, the PID follows them */
};
SL_STATIC_ASSERT(sizeof(k_action) / sizeof(k_action[0]) == SL_STATE_COUNT, action_in_sync);

static const char *const k_state_names[] = {"BOOT", "IDLE", "PRESSURE", "VENT", "FAULT", "PREDICTIVE"};
SL_STATIC_ASSERT(sizeof(k_state_names) / sizeof(k_state_names[0]) == SL_STATE_COUNT,
                 state_names_in_sync);

static const char *const k_event_names[] = {"BOOT_DONE", "CMD_IDLE",  "CMD_VENT",
                                            "CMD_PRESSURE", "CMD_CLEAR", "FAULT",
                                            "CMD_PREDICTIVE"};
SL_STATIC_ASSERT(sizeof(k_event_names) / sizeof(k_event_names[0]) == SL_EV_COUNT,
                 event_names_in_sync);

static const char *const k_fault_names[] = {"NONE",           "OVERPRESSURE", "HEARTBEAT_LOST",
                                            "SENSOR_RANGE",   "NONFINITE",    "HIL_SEQUENCE",
                                            "SOLVER",         "OVER_TRAVEL"};
SL_STATIC_ASSERT(sizeof(k_fault_names) / sizeof(k_fault_names[0]) == SL_FAULT_COUNT,
                 fault_names_in_sync);

static const char k_invalid_name[] = "INVALID";

static uint16_t sat_inc16(uint16_t x)
{
    return (x == UINT16_MAX) ? x : (uint16_t)(x + 1u);
}

void sl_sup_init(sl_supervisor_t *sup)
{
    if (sup == NULL) {
        return;
    }
    sup->state = SL_STATE_BOOT;
    sup->fault_bits = 0u;
    sup->last_fault = SL_FAULT_NONE;
    sup->last_chamber = SUP_NO_CHAMBER;
    sup->last_value = 0;
    sup->fault_count = 0u;
    sup->rejected_events = 0u;
    sup->host_seen = false;
}

void sl_sup_host_seen(sl_supervisor_t *sup)
{
    if (sup != NULL) {
        sup->host_seen = true;
    }
}

bool sl_state_is_active(sl_state_t s)
{
    return s == SL_STATE_PRESSURE || s == SL_STATE_PREDICTIVE;
}

sl_err_t sl_sup_event(sl_supervisor_t *sup, sl_event_t ev)
{
    uint8_t next;

    if (sup == NULL) {
        return SL_ERR_NULL;
    }
    if ((unsigned)sup->state >= (unsigned)SL_STATE_COUNT) {
        /* Corrupted state: fail safe. */
        sup->state = SL_STATE_FAULT;
        sup->rejected_events = sat_inc16(sup->rejected_events);
        return SL_ERR_STATE;
    }
    if ((unsigned)ev >= (unsigned)SL_EV_COUNT) {
        sup->rejected_events = sat_inc16(sup->rejected_events);
        return SL_ERR_RANGE;
    }
    next = k_next[sup->state][ev];
    if (next == SUP_REFUSED || (sl_state_is_active((sl_state_t)next) && !sup->host_seen)) {
        /* refused by the table, or an active state before the host watchdog is armed */
        sup->rejected_events = sat_inc16(sup->rejected_events);
        return SL_ERR_STATE;
    }
    if (ev == SL_EV_CMD_CLEAR) {
        sup->fault_bits = 0u;
    }
    sup->state = (sl_state_t)next;
    return SL_OK;
}

bool sl_sup_raise(sl_supervisor_t *sup, sl_fault_t code, uint8_t chamber, int32_t value)
{
    uint16_t bit;
    bool fresh;

    if (sup == NULL || (unsigned)code == (unsigned)SL_FAULT_NONE ||
        (unsigned)code >= (unsigned)SL_FAULT_COUNT) {
        return false;
    }
    bit = SL_FAULT_BIT(code);
    fresh = (sup->fault_bits & bit) == 0u;
    sup->fault_bits = (uint16_t)(sup->fault_bits | bit);
    if (fresh) {
        sup->last_fault = code;
        sup->last_chamber = chamber;
        sup->last_value = value;
        if (sup->fault_count != UINT8_MAX) {
            sup->fault_count = (uint8_t)(sup->fault_count + 1u);
        }
    }
    /* FAULT is accepted in every state (table column SL_EV_FAULT); this also repairs a
     * corrupted state value. */
    (void)sl_sup_event(sup, SL_EV_FAULT);
    return fresh;
}

/* Pa (float) -> int32, rounded half away from zero, saturated. */
static int32_t pa_to_i32(float pa)
{
    if (pa >= 2147483648.0f) {
        return INT32_MAX;
    }
    if (pa <= -2147483648.0f) {
        return INT32_MIN;
    }
    return (int32_t)roundf(pa);
}

int sl_sup_check(sl_supervisor_t *sup, const sl_safety_config_t *cfg, const sl_safety_inputs_t *in)
{
    int fresh = 0;
    unsigned n;
    unsigned i;

    if (sup == NULL || cfg == NULL || in == NULL) {
        return -1;
    }
    n = cfg->n_chambers;
    if (n > SL_MAX_CHAMBERS) {
        n = SL_MAX_CHAMBERS;
    }
    for (i = 0u; cfg->motor && i < n; ++i) {
        const float x = in->position_m[i];
        const float ax = (x < 0.0f) ? -x : x; /* not fabsf: avr-libc's returns double */
        const uint8_t ch = (uint8_t)i;

        if (!isfinite(x)) {
            int32_t kind = isnan(x) ? 0 : ((x > 0.0f) ? 1 : -1);
            fresh += sl_sup_raise(sup, SL_FAULT_NONFINITE, ch, kind) ? 1 : 0;
        } else if (!(ax <= cfg->travel_max_m[i])) {
            /* !(|x| <= limit): a NaN limit trips too */
            fresh += sl_sup_raise(sup, SL_FAULT_OVER_TRAVEL, ch, pa_to_i32(x * 1.0e6f)) ? 1 : 0;
        }
    }
    for (i = 0u; !cfg->motor && i < n; ++i) {
        const float p = in->pressure_pa[i];
        const uint16_t counts = in->adc[i];
        const uint8_t ch = (uint8_t)i;

        if (counts < cfg->adc_min || counts > cfg->adc_max) {
            /* A reading outside the sensor's band says nothing about the pressure: the fault is
             * the sensor's (one FAULT frame naming it), not an overpressure computed from it. */
            fresh += sl_sup_raise(sup, SL_FAULT_SENSOR_RANGE, ch, (int32_t)counts) ? 1 : 0;
        } else if (!isfinite(p)) {
            int32_t kind = isnan(p) ? 0 : ((p > 0.0f) ? 1 : -1);
            fresh += sl_sup_raise(sup, SL_FAULT_NONFINITE, ch, kind) ? 1 : 0;
        } else if (!(p <= cfg->cap_pa[i])) {
            /* Written as !(p <= cap) so that a NaN cap trips rather than disables the cap. */
            fresh += sl_sup_raise(sup, SL_FAULT_OVERPRESSURE, ch, pa_to_i32(p)) ? 1 : 0;
        }
    }
    if ((in->heartbeat_seen || sl_state_is_active(sup->state)) &&
        in->ms_since_heartbeat > cfg->heartbeat_timeout_ms) {
        int32_t ms = (in->ms_since_heartbeat > (uint32_t)INT32_MAX) ? INT32_MAX
                                                                    : (int32_t)in->ms_since_heartbeat;
        fresh += sl_sup_raise(sup, SL_FAULT_HEARTBEAT_LOST, SUP_NO_CHAMBER, ms) ? 1 : 0;
    }
    return fresh;
}

sl_action_t sl_state_action(sl_state_t s)
{
    if ((unsigned)s >= (unsigned)SL_STATE_COUNT) {
        return SL_ACT_VENT; /* fail safe */
    }
    return k_action[s];
}

sl_action_t sl_sup_action(const sl_supervisor_t *sup)
{
    return (sup == NULL) ? SL_ACT_VENT : sl_state_action(sup->state); /* fail safe */
}

const char *sl_state_name(sl_state_t s)
{
    return ((unsigned)s < (unsigned)SL_STATE_COUNT) ? k_state_names[s] : k_invalid_name;
}

const char *sl_fault_name(sl_fault_t f)
{
    return ((unsigned)f < (unsigned)SL_FAULT_COUNT) ? k_fault_names[f] : k_invalid_name;
}

const char *sl_event_name(sl_event_t e)
{
    return ((unsigned)e < (unsigned)SL_EV_COUNT) ? k_event_names[e] : k_invalid_name;
}

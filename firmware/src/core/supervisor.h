/* Safety supervisor: a table-driven state machine.
 *
 * States: BOOT -> IDLE <-> PRESSURE, VENT, PREDICTIVE (from IDLE or PRESSURE); any -> FAULT on a fault; FAULT -> IDLE only by a
 * CLEAR command. CLEAR is always accepted in FAULT and clears fault_bits; if a fault condition
 * is still present, the next sl_sup_check re-latches it and the state returns to FAULT.
 * Commands in BOOT (CLEAR included) and commands other than CLEAR in FAULT are refused;
 * repeated commands (IDLE in IDLE, ...) and CLEAR outside FAULT are accepted no-ops;
 * BOOT_DONE outside BOOT is refused.
 * The active states (PRESSURE, PREDICTIVE: the only ones that fill) are entered only once a
 * host heartbeat has been seen (sl_sup_host_seen): until then the host watchdog is not armed,
 * so a board that no host watches never drives its actuators; such a command is refused and
 * counted in rejected_events like any refusal.
 * The state decides what the actuators do (sl_sup_action): BOOT/IDLE hold (all valves
 * closed), PRESSURE and PREDICTIVE run the PID (in PREDICTIVE on the predictor's set-points),
 * VENT and FAULT open the exhausts (firmware.c: in ACTUATOR_KIND MOTOR every action but PID
 * stops the motors).
 * Faults latch a bit in fault_bits (bit code-1) and stay until CLEAR.
 * State and fault numbering equal the DBC's value tables (FW_HEARTBEAT.STATE, FAULT.CODE).
 */
#ifndef SL_SUPERVISOR_H
#define SL_SUPERVISOR_H

#include <stdbool.h>
#include <stdint.h>
#include "sl_config.h"
#include "sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    SL_STATE_BOOT = 0,
    SL_STATE_IDLE = 1,
    SL_STATE_PRESSURE = 2,
    SL_STATE_VENT = 3,
    SL_STATE_FAULT = 4,
    SL_STATE_PREDICTIVE = 5, /* the predictive controller writes the pressure set-points */
    SL_STATE_COUNT
} sl_state_t;

typedef enum {
    SL_EV_BOOT_DONE = 0, /* self-test passed */
    SL_EV_CMD_IDLE,      /* MODE_CMD IDLE */
    SL_EV_CMD_VENT,      /* MODE_CMD VENT */
    SL_EV_CMD_PRESSURE,  /* MODE_CMD PRESSURE */
    SL_EV_CMD_CLEAR,     /* MODE_CMD CLEAR_FAULT */
    SL_EV_FAULT,         /* a fault latched (raised internally by sl_sup_raise) */
    SL_EV_CMD_PREDICTIVE,/* MODE_CMD PREDICTIVE (firmware.c refuses it in an image without a model) */
    SL_EV_COUNT
} sl_event_t;

typedef enum {
    SL_FAULT_NONE = 0,
    SL_FAULT_OVERPRESSURE = 1,   /* a chamber above its hard cap */
    SL_FAULT_HEARTBEAT_LOST = 2, /* host silent longer than the watchdog timeout */
    SL_FAULT_SENSOR_RANGE = 3,   /* ADC counts outside the sensor's valid band */
    SL_FAULT_NONFINITE = 4,      /* a NaN/Inf reached a control input */
    SL_FAULT_HIL_SEQUENCE = 5,   /* lockstep frames out of order */
    SL_FAULT_SOLVER = 6,         /* the predictive step failed SL_PREDICT_FAIL_LIMIT times in a row */
    SL_FAULT_OVER_TRAVEL = 7,    /* a motor channel beyond its hard travel limit (ACTUATOR_KIND MOTOR) */
    SL_FAULT_COUNT
} sl_fault_t;

#define SL_FAULT_BIT(code) ((uint16_t)(1u << ((unsigned)(code) - 1u)))

typedef enum {
    SL_ACT_HOLD = 0, /* all valves closed */
    SL_ACT_PID,      /* pressure PID drives the valves */
    SL_ACT_VENT      /* exhaust valves fully open, inlets closed */
} sl_action_t;

typedef struct {
    float cap_pa[SL_MAX_CHAMBERS];   /* hard pressure cap per chamber, Pa (gauge) */
    uint16_t adc_min;                /* lowest valid sensor reading, counts */
    uint16_t adc_max;                /* highest valid sensor reading, counts */
    uint32_t heartbeat_timeout_ms;   /* host silence that trips the watchdog */
    uint8_t n_chambers;              /* active chambers, 1..SL_MAX_CHAMBERS */
    /* ACTUATOR_KIND MOTOR: channels are DC motors with encoders. Then the ADC band and the
     * pressure cap are not checked; position_m must be finite and |position_m| <= travel_max_m. */
    bool motor;
    float travel_max_m[SL_MAX_CHAMBERS]; /* hard travel limit per channel, m (symmetric) */
} sl_safety_config_t;

typedef struct {
    float pressure_pa[SL_MAX_CHAMBERS];  /* converted sensor readings */
    uint16_t adc[SL_MAX_CHAMBERS];       /* raw counts */
    uint32_t ms_since_heartbeat;         /* time since the last host heartbeat */
    bool heartbeat_seen;                 /* a host heartbeat arrived since boot: the watchdog runs
                                          * in every state (without: in active states only) */
    float position_m[SL_MAX_CHAMBERS];   /* motor kind: encoder position, m */
} sl_safety_inputs_t;

typedef struct {
    sl_state_t state;
    uint16_t fault_bits;       /* latched faults */
    sl_fault_t last_fault;     /* most recent fault code */
    uint8_t last_chamber;      /* chamber of the most recent fault (0xFF: none) */
    int32_t last_value;        /* offending value (Pa, counts, ms or um) */
    uint8_t fault_count;       /* faults latched since boot, saturating */
    uint16_t rejected_events;  /* events the table refused, saturating */
    bool host_seen;            /* a host heartbeat arrived since boot: active states allowed */
} sl_supervisor_t;

void sl_sup_init(sl_supervisor_t *sup);
/* The first host heartbeat arrived (the watchdog is armed from now on): active states may be
 * entered. Stays set until sl_sup_init (the next boot). */
void sl_sup_host_seen(sl_supervisor_t *sup);
/* Applies an event through the transition table. Refused transitions return SL_ERR_STATE and
 * leave the state unchanged; so does a transition into an active state before
 * sl_sup_host_seen. CLEAR clears fault_bits (the next check re-latches any fault whose
 * condition persists). */
sl_err_t sl_sup_event(sl_supervisor_t *sup, sl_event_t ev);
/* Latches a fault and enters FAULT. Returns true if this fault bit was newly latched.
 * last_fault/last_chamber/last_value and fault_count (saturating at 255) are updated only when
 * the bit is newly latched. code NONE or out of range: no effect, returns false. */
bool sl_sup_raise(sl_supervisor_t *sup, sl_fault_t code, uint8_t chamber, int32_t value);
/* Per-tick safety checks (cap, sensor range, non-finite pressures, watchdog); raises faults.
 * Runs in every state. Per chamber 0..n_chambers-1 (n_chambers above SL_MAX_CHAMBERS is clamped
 * to it; 0 checks no chamber, the watchdog still runs):
 *   adc outside [adc_min, adc_max]  -> SENSOR_RANGE, value = counts
 *   pressure not finite             -> NONFINITE, value = 0 (NaN), +1 (+Inf), -1 (-Inf)
 *   !(pressure <= cap) otherwise    -> OVERPRESSURE, value = Pa rounded (a NaN cap trips too)
 * With cfg->motor (ACTUATOR_KIND MOTOR) instead, per channel:
 *   position not finite             -> NONFINITE, value as above
 *   !(|position| <= travel_max)     -> OVER_TRAVEL, value = micrometres rounded (saturated)
 * ms_since_heartbeat > heartbeat_timeout_ms with heartbeat_seen, or in an active state without
 * (then ms_since_heartbeat counts from boot: an active state that no host has ever watched, only
 * reachable through a corrupted state, trips as silence) -> HEARTBEAT_LOST, chamber 0xFF,
 * value = ms. Returns the number of newly latched faults, or -1 if an argument is NULL. */
int sl_sup_check(sl_supervisor_t *sup, const sl_safety_config_t *cfg, const sl_safety_inputs_t *in);
sl_action_t sl_sup_action(const sl_supervisor_t *sup);
/* The action of a state (the table sl_sup_action reads); VENT for a value out of range. */
sl_action_t sl_state_action(sl_state_t s);
/* PRESSURE and PREDICTIVE: the states whose action is PID (they may fill). */
bool sl_state_is_active(sl_state_t s);
const char *sl_state_name(sl_state_t s);
const char *sl_fault_name(sl_fault_t f);
const char *sl_event_name(sl_event_t e);

#ifdef __cplusplus
}
#endif

#endif

/* The firmware application: message dispatch, the 1 kHz control tick and its periodic jobs,
 * and the predictive step's solve in the background. Platform code (hal/<target>/) calls only
 * these. One static instance; no heap.
 *
 * Contexts. fw_tick() is the real-time part: sensors, supervisor, PID, valves, telemetry. In
 * PREDICTIVE it never runs the predictor: at the tick a step is due it snapshots what the step
 * needs (the measurement vector, its freshness, the step index) into a request; fw_background()
 * solves the request (predict/predictor.h) and hands the result back; the first tick after
 * that applies it (set-points, SOLVER_STATUS, PREDICT_INPUT, the failure streak and the SOLVER
 * fault). A step requested at tick t is applied at tick t + 1 at the earliest and at tick
 * t + P at the latest (P: the model's period in ticks); a result not back by the tick that
 * requests the next step is a missed deadline: SOLVER_STATUS DEADLINE_REACHED, the set-points
 * held, the failure streak + 1, its late result dropped (never applied). Leaving PREDICTIVE
 * (command, vent, fault) drops a step in flight: no set-point from it after the state change.
 *   Boards, real time: the 1 kHz timer interrupt runs fw_tick(); the main loop decodes the
 *     link (fw_on_message, fw_on_link_error) and calls fw_background(). fw_on_message and the
 *     hand-off in fw_background mask the tick (hal_tick_lock: short sections), so the tick and
 *     the dispatch never interleave; the predictor's state is only touched by the main loop.
 *   Lockstep (fw_emu --lockstep, the HIL board images): the HIL_SENSOR frame runs the tick;
 *     fw_on_message runs fw_background() after the frame that requested a step has been
 *     answered (HIL_ACTUATOR sent), before the next frame: the result lands at tick t + 1,
 *     deterministically, whatever the link's batching. No cycle deadline in lockstep (the
 *     simulator owns the clock; the solve's time does not advance it): the iteration cap only.
 *   fw_emu, real time: one thread: its loop runs fw_background() after the ticks and frames
 *     of each wake-up (a long solve delays the ticks behind it, caught up from the timer's
 *     expiration count). The deadline: CLOCK_MONOTONIC ns (hal_cycles_per_ms), wall time. */
#ifndef SL_FIRMWARE_H
#define SL_FIRMWARE_H

#include <stdbool.h>
#include <stdint.h>
#include "../comm/frame.h"
#include "imu.h"
#include "params.h"
#include "supervisor.h"
#include "../predict/predictor.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    SL_CLOCK_REALTIME = 0, /* the platform's timer calls fw_tick() at 1 kHz */
    SL_CLOCK_LOCKSTEP = 1  /* HIL: the HIL_SENSOR frame with LAST=1 runs the tick (in ACTUATOR_KIND
                            * MOTOR after the HIL_ENCODER frames of the same tick) */
} sl_clock_mode_t;

typedef struct {
    uint32_t rx_ok;        /* messages accepted by dispatch */
    uint32_t rx_dropped;   /* malformed frames and messages refused (bad CRC, length, unknown id, range) */
    uint32_t tx_dropped;   /* messages the link could not send */
    uint32_t resync;       /* times the link receiver discarded bytes to find the next frame
                            * boundary (garbage, a frame cut short, an over-long run) */
    uint32_t hil_ticks;    /* ticks run by HIL frames */
    uint32_t hil_duplicate;/* repeated HIL ticks answered again without running */
} sl_fw_counters_t;

/* Read-only view of the firmware state, for the emulator's tests and debug output. */
typedef struct {
    sl_supervisor_t sup;
    sl_params_t params;
    float setpoint_pa[SL_MAX_CHAMBERS];
    float pressure_pa[SL_MAX_CHAMBERS];
    float command[SL_MAX_CHAMBERS];  /* PID output u in [-1, 1] */
    float y[SL_MAX_OUTPUTS];         /* last measurement vector from the host */
    uint8_t y_valid_count;           /* measurement elements received since boot (saturating) */
    uint32_t tick;                   /* control ticks since boot (= ms) */
    uint32_t last_heartbeat_tick;
    bool heartbeat_seen;             /* a host heartbeat arrived since boot (arms the watchdog;
                                      * MODE_CMD PRESSURE / PREDICTIVE are refused before) */
    uint8_t boot_id;                 /* FW_HEARTBEAT.BOOT_ID: hal_boot_id() of this boot, != 0 */
    sl_fw_counters_t counters;
    sl_clock_mode_t clock;
    /* predictive mode (predict/predictor.h) */
    bool pred_ok;                    /* the image has a model and it passed its check at boot */
    uint32_t pred_steps;             /* steps since entering PREDICTIVE */
    uint8_t pred_fail_streak;        /* consecutive failed steps */
    uint8_t pred_last_status;        /* sl_pred_status_t of the last step */
    uint32_t pred_status_counts[SL_PRED_STATUS_COUNT]; /* steps by status since boot */
    bool pred_in_flight;             /* a step was requested and its result is not applied yet */
    uint32_t pred_deadline_missed;   /* steps since boot whose result missed its deadline (not
                                      * back by the next step's tick; counted DEADLINE_REACHED) */
    uint32_t pred_max_cycles;        /* the QP's cycle budget per step (hal_cycle_count units),
                                      * SL_PRED_DEADLINE_PCT % of the period; 0: no deadline
                                      * (lockstep, or no model) */
    /* ACTUATOR_KIND MOTOR (params.actuator_kind): channel c is a DC motor with an encoder */
    float position_m[SL_MAX_CHAMBERS];          /* encoder counts x ENCODER_M_PER_COUNT */
    float position_setpoint_m[SL_MAX_CHAMBERS]; /* last POSITION_SETPOINT (clamped when used) */
    int32_t encoder_counts[SL_MAX_CHAMBERS];    /* counts used by the last tick */
} sl_fw_state_t;

void fw_init(sl_clock_mode_t clock);
/* One control tick: sensors, supervisor, PID, PWM, periodic telemetry; in PREDICTIVE the
 * step's request and the application of a finished result (never the solve). */
void fw_tick(void);
/* The predictive step's solve, if one was requested and not taken yet; returns at once
 * otherwise. Main-loop context only (never from the tick's interrupt): a board's main loop
 * calls it whenever it has nothing else to do. */
void fw_background(void);
/* A message from the link (already de-framed / CAN-received). */
void fw_on_message(const sl_msg_t *msg);
/* The link layer rejected a frame (bad CRC, COBS, ...): counted in LINK_STATUS.RX_DROPPED, and
 * in RESYNC when the bytes were not a frame (COBS, TRUNCATED, OVERSIZE, CRC, RANGE: a malformed
 * slcan line, IO: bytes lost in the receiver). */
void fw_on_link_error(sl_err_t reason);
const sl_fw_state_t *fw_state(void);
/* The IMU samples received (HIL_IMU; core/imu.h): latest per IMU and the counters. */
const sl_imu_bank_t *fw_imu(void);

#ifdef __cplusplus
}
#endif

#endif

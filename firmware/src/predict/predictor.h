/* The firmware's predictive controller (predict/predictor.c): one interface over the model the
 * image was built with (DeePC or ROM-MPC, from the model header), used by the PREDICTIVE state
 * of core/firmware.c.
 *
 * Every predictive step k (one every model sample time, SL_MODEL_DT_S, counted from entering
 * PREDICTIVE: step 0 runs at the first tick after the mode command):
 *   1. the measurement y(k) is the latest MEASUREMENT vector; it must be complete and fresh
 *      (every element received since step k-1), else NO_MEASUREMENT;
 *   2. the reference window comes from the reference ring (REFERENCE messages, uploaded ahead
 *      of time): DeePC uses y_ref(k) .. y_ref(k+N-1), ROM-MPC y_ref(k+1) .. y_ref(k+N). Its
 *      first sample must be there (else NO_REFERENCE); a later sample missing (the end of a
 *      finite reference) repeats the last one present and is counted in ref_short;
 *   3. the model's step gives u(k) (DeePC: from the past windows; ROM-MPC: from the observer's
 *      state), then the pair (u(k), y(k)) joins the DeePC windows / corrects the observer (a
 *      missing measurement is replaced by the last one received: zero-order hold). The pair
 *      is pushed at the start of step k+1, so that a caller who could not apply u(k) in time
 *      (core/firmware.c: a result that missed its deadline) replaces it first with the input
 *      it held (sl_pred_reject_last): the windows always hold the inputs that were applied;
 *   4. during the first T_INI steps of DeePC (T_INI + 1 for the offset-free DeePC:
 *      SL_DEEPC_WINDOW) the windows fill (WARMUP): the input is held.
 * A step without a solved input (any status but SOLVED and WARMUP) holds the last safe input
 * (the previous step's u) and adds one to the failure streak; a solved step ends the streak.
 * The caller latches the SOLVER fault when the streak reaches SL_PREDICT_FAIL_LIMIT.
 *
 * Without a model header (or with a model of a kind this image cannot run) only
 * sl_pred_available() == false and the no-op rest exist. One static instance; no heap.
 */
#ifndef SL_PREDICTOR_H
#define SL_PREDICTOR_H

#include <stdbool.h>
#include <stdint.h>

#include "../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Consecutive failed steps that latch the SOLVER fault (at 8 Hz .. 20 Hz: 0.25 .. 0.6 s). */
#ifndef SL_PREDICT_FAIL_LIMIT
#define SL_PREDICT_FAIL_LIMIT 5u
#endif

/* The step's deadline, in percent of the model's period (sl_pred_deadline_cycles). The solve
 * runs in the background (core/firmware.c: fw_background) from the tick that requests step k;
 * its result must be back by the tick that requests step k+1, one period later. Half the period
 * leaves the other half for what follows the deadline check: the solver's last iteration and
 * residual evaluation, the input's post-processing, the hand-off, the link's dispatch in the
 * same main loop. The budget is wall time: hal_cycle_count() also counts the cycles of the
 * interrupts that preempt the solve (the 1 kHz tick's included), so the solve returns by then
 * whatever the tick's load; the solver's own share of it is (1 - the tick's load). */
#ifndef SL_PRED_DEADLINE_PCT
#define SL_PRED_DEADLINE_PCT 50u
#endif

/* Step status: the values 0..5 are the QP solver's (sl_qp_status_t); 6.. are the reasons the
 * step did not reach the solver. Equal to the DBC's SOLVER_STATUS.STATUS value table. */
typedef enum {
    SL_PRED_UNSOLVED = 0,
    SL_PRED_SOLVED = 1,
    SL_PRED_MAX_ITER_REACHED = 2,
    SL_PRED_DEADLINE_REACHED = 3,
    SL_PRED_PRIMAL_INFEASIBLE = 4,
    SL_PRED_DUAL_INFEASIBLE = 5,
    SL_PRED_WARMUP = 6,         /* DeePC: fewer than SL_DEEPC_WINDOW past samples yet; held */
    SL_PRED_NO_MEASUREMENT = 7, /* the measurement vector was not complete and fresh */
    SL_PRED_NO_REFERENCE = 8,   /* no reference uploaded for this step */
    SL_PRED_REFUSED = 9,        /* the model's step refused the call (info.err says why) */
    SL_PRED_STATUS_COUNT
} sl_pred_status_t;

typedef struct {
    sl_pred_status_t status;
    sl_err_t err;         /* the model step's error code (SL_OK unless REFUSED) */
    uint32_t step;        /* index of this step since entering PREDICTIVE */
    uint32_t iter;        /* ADMM iterations of this step's solve (0 if none) */
    uint32_t cycles;      /* the solve's cycles (0 without a cycle counter) */
    uint8_t fail_streak;  /* consecutive failed steps, saturating at 255 */
    bool held;            /* u_out is the last safe input, not this step's solution */
} sl_pred_info_t;

/* true when this image has a predictive model and its workspace was set up (sl_pred_init). */
bool sl_pred_available(void);
/* Physical inputs (the chambers 0..n-1 whose set-points the predictor writes), outputs (the
 * first n elements of MEASUREMENT), sample period in ms (>= 1); 0 without a model. */
uint8_t sl_pred_n_inputs(void);
uint8_t sl_pred_n_outputs(void);
uint32_t sl_pred_period_ms(void);
/* Sets up the model's workspace (checks the model, factors the QP): once at boot. Errors as
 * the model's init; SL_ERR_STATE without a model. sl_pred_init: no cycle deadline (the
 * iteration cap only); sl_pred_init_deadline: the QP stops at max_cycles of cycle_fn
 * (status DEADLINE_REACHED, the input held); cycle_fn NULL = no deadline, a zero budget with
 * a cycle_fn is SL_ERR_RANGE. */
sl_err_t sl_pred_init(void);
sl_err_t sl_pred_init_deadline(uint32_t (*cycle_fn)(void), uint32_t max_cycles);
/* The deadline budget of one step: SL_PRED_DEADLINE_PCT % of the model's period in cycles of a
 * counter with cycles_per_ms per ms (hal_cycles_per_ms()), saturating at 2^32 - 1; 0 without a
 * model. */
uint32_t sl_pred_deadline_cycles(uint32_t cycles_per_ms);
/* A predictive session starts: empty windows / zero state estimate, step counter 0, last safe
 * input = u_now (n_inputs values, the set-points in force; non-finite ones become 0). The
 * reference ring is kept (the host uploads it before the mode command). */
void sl_pred_begin(const float *u_now);
/* The session ends: the reference ring is emptied. */
void sl_pred_end(void);
/* Index of the next step sl_pred_step will run (0 after sl_pred_begin / sl_pred_end). */
uint32_t sl_pred_next_step(void);
/* The last step's input was not applied (its result came too late): the input held before it
 * takes its place in the past windows / the observer's input and as the last safe input, and
 * the failure streak grows by one. false (nothing done) when no step ran since sl_pred_begin or
 * the last call, or without a model. */
bool sl_pred_reject_last(void);
/* Stores y_ref(step) outputs 2*pair and 2*pair+1 (the second ignored past n_outputs).
 * Returns false (nothing stored) for a pair beyond the outputs, a non-finite value, a step
 * outside [next step, next step + sl_pred_ring_steps()) (modulo 2^16; before a session the
 * next step is 0), or no model. */
bool sl_pred_set_reference(uint16_t step, uint8_t pair, float y_a, float y_b);
/* One step (see the top). y (n_outputs) the latest measurement, y_fresh whether all of it
 * arrived since the previous step (y NULL: none, as y_fresh false); u_out (n_inputs): this
 * step's input (the last safe input when info->held). Returns info->status. */
sl_pred_status_t sl_pred_step(const float *y, bool y_fresh, float *u_out, sl_pred_info_t *info);
/* Capacity of the reference ring in steps (a power of two >= 2 (N + 2)); 0 without a model. */
uint32_t sl_pred_ring_steps(void);
/* Steps since sl_pred_begin whose reference window was cut short (finite reference). */
uint32_t sl_pred_ref_short(void);
/* The model's content hash (SL_MODEL_HASH), 0 without a model. */
uint32_t sl_pred_model_hash(void);

#ifdef __cplusplus
}
#endif

#endif

/* Cooperative tick scheduler: periodic jobs run from the 1 kHz control tick.
 * A job runs on ticks where (tick + offset) % period == 0. sl_sched_run is called once per tick
 * with consecutive tick numbers: after one modulo to synchronise, each job counts down (no
 * 32-bit division per tick, which costs ~600 cycles a job on an 8-bit AVR). */
#ifndef SL_SCHEDULER_H
#define SL_SCHEDULER_H

#include <stdint.h>
#include "sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef void (*sl_job_fn)(uint32_t tick);

typedef struct {
    const char *name;
    uint16_t period_ticks; /* >= 1 */
    uint16_t offset;       /* spreads jobs over ticks */
    sl_job_fn fn;
    /* runtime state, zero-initialise: */
    uint16_t left;         /* ticks until the job is due */
    uint8_t synced;        /* left has been computed from the tick number */
} sl_job_t;

/* Runs every job due at this tick, in table order. Jobs with period 0 or a NULL fn are skipped.
 * Zeroing a job's runtime state (or rebuilding the table) resynchronises it. */
sl_err_t sl_sched_run(sl_job_t *jobs, uint8_t n_jobs, uint32_t tick);

#ifdef __cplusplus
}
#endif

#endif

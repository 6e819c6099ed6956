/* Cooperative tick scheduler: periodic jobs run from the 1 kHz control tick.
 * A job runs on ticks where (tick + offset) % period == 0. */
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
} sl_job_t;

/* Runs every job due at this tick, in table order. Jobs with period 0 or a NULL fn are skipped. */
sl_err_t sl_sched_run(const sl_job_t *jobs, uint8_t n_jobs, uint32_t tick);

#ifdef __cplusplus
}
#endif

#endif

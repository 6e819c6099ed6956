#include "scheduler.h"
#include <stddef.h>

sl_err_t sl_sched_run(const sl_job_t *jobs, uint8_t n_jobs, uint32_t tick)
{
    if (jobs == NULL) {
        return SL_ERR_NULL;
    }
    for (uint8_t i = 0; i < n_jobs; ++i) {
        const sl_job_t *j = &jobs[i];
        if (j->fn == NULL || j->period_ticks == 0u) {
            continue;
        }
        if (((tick + j->offset) % j->period_ticks) == 0u) {
            j->fn(tick);
        }
    }
    return SL_OK;
}

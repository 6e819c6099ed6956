#include "scheduler.h"
#include <stddef.h>

sl_err_t sl_sched_run(sl_job_t *jobs, uint8_t n_jobs, uint32_t tick)
{
    if (jobs == NULL) {
        return SL_ERR_NULL;
    }
    for (uint8_t i = 0; i < n_jobs; ++i) {
        sl_job_t *j = &jobs[i];
        if (j->fn == NULL || j->period_ticks == 0u) {
            continue;
        }
        if (!j->synced) {
            const uint32_t r = (tick + j->offset) % j->period_ticks;
            j->left = (uint16_t)((j->period_ticks - r) % j->period_ticks);
            j->synced = 1u;
        }
        if (j->left == 0u) {
            j->fn(tick);
            j->left = j->period_ticks;
        }
        j->left--;
    }
    return SL_OK;
}

/* IMU samples: pairing, checks, fixed per-IMU storage (imu.h). */
#include "imu.h"

#include <stddef.h>
#include <string.h>

void sl_imu_init(sl_imu_bank_t *b)
{
    if (b != NULL) {
        memset(b, 0, sizeof *b);
    }
}

static bool saturated(const int16_t v[3])
{
    for (uint8_t i = 0; i < 3u; ++i) {
        if (v[i] == INT16_MAX || v[i] == INT16_MIN) {
            return true;
        }
    }
    return false;
}

sl_err_t sl_imu_put(sl_imu_bank_t *b, uint8_t imu, uint8_t kind, uint8_t counter, const int16_t xyz[3],
                    uint32_t now, bool *complete)
{
    if (b == NULL || xyz == NULL || complete == NULL) {
        return SL_ERR_NULL;
    }
    *complete = false;
    if (imu >= SL_MAX_IMUS || kind > (uint8_t)SL_IMU_GYRO) {
        return SL_ERR_RANGE;
    }
    sl_imu_slot_t *s = &b->slot[imu];
    const uint8_t bit = (uint8_t)(1u << kind);
    if (s->half_mask != 0u && (s->half_counter != counter || (s->half_mask & bit) != 0u)) {
        b->unpaired++; /* the pending half's partner never came (or this half came twice) */
        s->half_mask = 0u;
    }
    s->half_counter = counter;
    memcpy(s->half[kind], xyz, sizeof s->half[kind]);
    s->half_mask = (uint8_t)(s->half_mask | bit);
    if (s->half_mask != 3u) {
        return SL_OK;
    }
    s->half_mask = 0u;
    if (s->seen) {
        const uint8_t gap = (uint8_t)(counter - s->last.counter); /* modulo 256 */
        if (gap != 1u) {
            b->lost += (gap == 0u) ? 0u : (uint32_t)(gap - 1u);
        }
    }
    memcpy(s->last.accel, s->half[SL_IMU_ACCEL], sizeof s->last.accel);
    memcpy(s->last.gyro, s->half[SL_IMU_GYRO], sizeof s->last.gyro);
    s->last.counter = counter;
    s->last.tick = now;
    s->last.status = (uint8_t)SL_IMU_OK;
    if (saturated(s->last.accel) || saturated(s->last.gyro)) {
        s->last.status = (uint8_t)SL_IMU_SATURATED;
        b->saturated++;
    }
    s->seen = true;
    s->stale = false;
    b->seen_mask = (uint8_t)(b->seen_mask | (1u << imu));
    b->samples++;
    *complete = true;
    return SL_OK;
}

uint8_t sl_imu_check_stale(sl_imu_bank_t *b, uint32_t now, uint32_t timeout_ms)
{
    if (b == NULL || b->seen_mask == 0u) {
        return 0u;
    }
    uint8_t out = 0u;
    for (uint8_t k = 0; k < SL_MAX_IMUS; ++k) {
        sl_imu_slot_t *s = &b->slot[k];
        if (!s->seen || s->stale || now - s->last.tick <= timeout_ms) {
            continue;
        }
        s->stale = true;
        s->last.status = (uint8_t)SL_IMU_STALE;
        b->stale_events++;
        out = (uint8_t)(out | (1u << k));
    }
    return out;
}

/* IMU samples on the board's bus (HIL_IMU in the loop, a driver on a board): each sample
 * arrives as two halves (accelerometer, gyro) of int16 register counts sharing a sample counter,
 * is paired, checked and kept per IMU in fixed storage. No heap, no floats: the firmware
 * forwards counts; the DBC's scale turns them into m/s^2 and rad/s on the host.
 *
 * Checks (the IMU's counterpart of the pressure sensors' range check; an IMU does not steer
 * the pressure loop, so none of them latches a fault or vents):
 *   - saturation: an axis at the int16 limit (-32768 or 32767) is beyond the IMU's full scale,
 *     the sample is kept and marked SL_IMU_SATURATED;
 *   - pairing: a half whose counter differs from the pending half's drops the pending half
 *     (counted in `unpaired`);
 *   - lost samples: a complete sample whose counter is not the last one + 1 (modulo 256)
 *     counts the gap in `lost`;
 *   - staleness: an IMU that has delivered a sample and then none for more than timeout_ms
 *     is marked SL_IMU_STALE once (sl_imu_check_stale); a new sample makes it fresh again.
 * The counts are integers: a non-finite value cannot reach this module (the host refuses to
 * encode one, host/protocol/imu.py). */
#ifndef SL_IMU_H
#define SL_IMU_H

#include <stdbool.h>
#include <stdint.h>
#include "sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SL_MAX_IMUS 4u          /* IMUs an image keeps (DBC HIL_IMU / IMU_TELEMETRY: IMU 0..3) */
#define SL_IMU_STALE_MS 50u     /* no sample for this long: stale (5 periods at 100 Hz) */

/* The DBC's IMU_TELEMETRY STATUS and KIND tables (core/firmware.c checks them). */
typedef enum { SL_IMU_OK = 0, SL_IMU_SATURATED = 1, SL_IMU_STALE = 2 } sl_imu_status_t;
typedef enum { SL_IMU_ACCEL = 0, SL_IMU_GYRO = 1 } sl_imu_kind_t;

typedef struct {
    int16_t accel[3];     /* specific force, accelerometer counts (x, y, z of the IMU frame) */
    int16_t gyro[3];      /* angular rate, gyro counts */
    uint8_t counter;      /* the sample's counter (modulo 256) */
    uint8_t status;       /* sl_imu_status_t */
    uint32_t tick;        /* firmware tick (ms) at which the sample became complete */
} sl_imu_sample_t;

typedef struct {
    sl_imu_sample_t last;     /* the latest complete sample */
    int16_t half[2][3];       /* the pending halves, by sl_imu_kind_t */
    uint8_t half_counter;     /* counter of the pending halves */
    uint8_t half_mask;        /* bit kind: that half is pending */
    bool seen;                /* a complete sample arrived since init */
    bool stale;               /* reported stale since its last sample */
} sl_imu_slot_t;

typedef struct {
    sl_imu_slot_t slot[SL_MAX_IMUS];
    uint8_t seen_mask;        /* bit k: IMU k delivered a sample */
    uint32_t samples;         /* complete samples */
    uint32_t lost;            /* samples missing between counters */
    uint32_t unpaired;        /* halves dropped for want of their other half */
    uint32_t saturated;       /* samples with an axis at the int16 limit */
    uint32_t stale_events;    /* times an IMU went stale */
} sl_imu_bank_t;

void sl_imu_init(sl_imu_bank_t *b);

/* One half of a sample of IMU `imu` (kind: SL_IMU_ACCEL or SL_IMU_GYRO), received at tick `now`.
 * Returns SL_OK and sets *complete when the sample is now complete (b->slot[imu].last holds it),
 * SL_ERR_NULL / SL_ERR_RANGE (imu >= SL_MAX_IMUS or a kind outside the table) with nothing kept. */
sl_err_t sl_imu_put(sl_imu_bank_t *b, uint8_t imu, uint8_t kind, uint8_t counter, const int16_t xyz[3],
                    uint32_t now, bool *complete);

/* IMUs that delivered samples but none for more than timeout_ms ticks before `now`, not yet
 * reported: marked stale (their last sample's status becomes SL_IMU_STALE) and returned as a bit
 * mask (bit k: IMU k). 0 at once when no IMU has delivered a sample. */
uint8_t sl_imu_check_stale(sl_imu_bank_t *b, uint32_t now, uint32_t timeout_ms);

#ifdef __cplusplus
}
#endif

#endif

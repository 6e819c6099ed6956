/* The firmware application: message dispatch, the 1 kHz control tick and its periodic jobs.
 * Platform code (hal/<target>/) calls only these. One static instance; no heap. */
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
    /* ACTUATOR_KIND MOTOR (params.actuator_kind): channel c is a DC motor with an encoder */
    float position_m[SL_MAX_CHAMBERS];          /* encoder counts x ENCODER_M_PER_COUNT */
    float position_setpoint_m[SL_MAX_CHAMBERS]; /* last POSITION_SETPOINT (clamped when used) */
    int32_t encoder_counts[SL_MAX_CHAMBERS];    /* counts used by the last tick */
} sl_fw_state_t;

void fw_init(sl_clock_mode_t clock);
/* One control tick: sensors, supervisor, PID, PWM, periodic telemetry. */
void fw_tick(void);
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

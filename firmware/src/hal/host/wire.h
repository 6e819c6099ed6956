/* The "wiring" file: a shared-memory file that stands for the wires between a board and its
 * robot when the robot is the simulator running on the wall clock (softloop robot-sim).
 *
 *   fw_emu --serial pty --wire PATH        the emulated board reads its ADC / encoder counts
 *                                          from PATH at each of its own 1 kHz ticks and writes
 *                                          its valve / H-bridge outputs there after each tick
 *   softloop robot-sim --robot R --wire PATH
 *                                          the simulator: its chambers driven by those outputs,
 *                                          its sensor counts and its mocap written to PATH
 *
 * One fixed layout (no pointers, naturally aligned, little-endian as the host), mirrored by
 * host/sense/wire.py (tests/test_live.py checks the sizes and offsets against fw_emu
 * --wire-layout). Each section has one writer and a seqlock: the writer makes its sequence
 * odd, writes, makes it even again (release order); a reader copies the section and keeps the
 * copy only when the sequence was the same even number before and after. Times are
 * CLOCK_MONOTONIC nanoseconds (Python's time.monotonic on Linux). */
#ifndef SL_HAL_HOST_WIRE_H
#define SL_HAL_HOST_WIRE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define SL_WIRE_MAGIC 0x52574C53u /* "SLWR" read as bytes */
#define SL_WIRE_VERSION 1u
#define SL_WIRE_CHANNELS 8u
#define SL_WIRE_MOCAP_MAX 64u

typedef struct {
    /* header (written once by whoever creates the file) */
    uint32_t magic;
    uint32_t version;
    uint32_t size;       /* sizeof(sl_wire_t) */
    uint32_t channels;   /* SL_WIRE_CHANNELS */

    /* robot -> board: the board's own sensors (writer: the robot) */
    uint32_t sensor_seq;
    uint32_t robot_pid;
    uint64_t sensor_count;   /* writes so far */
    uint64_t sensor_time_ns; /* when the robot wrote them */
    uint16_t adc[SL_WIRE_CHANNELS];      /* raw ADC counts per chamber */
    int32_t encoder[SL_WIRE_CHANNELS];   /* signed quadrature counts per motor */

    /* board -> robot: the outputs (writer: the board) */
    uint32_t out_seq;
    uint32_t board_pid;
    uint64_t out_tick;      /* board ticks run so far (its heartbeat on the wire) */
    uint64_t out_time_ns;   /* when the board wrote them */
    uint16_t inlet_us[SL_WIRE_CHANNELS];   /* on-times of the last tick (HIL_ACTUATOR's content) */
    uint16_t exhaust_us[SL_WIRE_CHANNELS];
    uint64_t inlet_total_us[SL_WIRE_CHANNELS];   /* on-time summed over every tick since boot: */
    uint64_t exhaust_total_us[SL_WIRE_CHANNELS]; /* the robot integrates these exactly */

    /* robot -> host: the motion capture (writer: the robot) */
    uint32_t mocap_seq;
    uint32_t mocap_dim;
    uint64_t mocap_count;       /* samples written so far (the sample's number) */
    uint64_t mocap_capture_ns;  /* when the sample was captured */
    double mocap[SL_WIRE_MOCAP_MAX];   /* m, in the robot's outputs order */
} sl_wire_t;

/* The fields whose offsets fw_emu --wire-layout prints (for the Python mirror's test). */
#define SL_WIRE_FIELDS(X) \
    X(magic) X(version) X(size) X(channels) \
    X(sensor_seq) X(robot_pid) X(sensor_count) X(sensor_time_ns) X(adc) X(encoder) \
    X(out_seq) X(board_pid) X(out_tick) X(out_time_ns) X(inlet_us) X(exhaust_us) \
    X(inlet_total_us) X(exhaust_total_us) \
    X(mocap_seq) X(mocap_dim) X(mocap_count) X(mocap_capture_ns) X(mocap)

/* Map PATH (created with this layout if it does not exist or is empty). Returns the mapping,
 * or NULL with a one-line reason in err (a file of another layout: magic, version or size). */
sl_wire_t *sl_wire_open(const char *path, char *err, size_t err_len);
void sl_wire_close(sl_wire_t *w);

/* Board side, once per tick: the latest consistent sensor counts into the HAL
 * (hal_host_set_adc / hal_host_set_encoder); returns 1 when a write of the robot was read. */
int sl_wire_read_sensors(sl_wire_t *w);
/* Board side, after each tick: its valve / H-bridge on-times of that tick. */
void sl_wire_write_outputs(sl_wire_t *w);

/* The layout as JSON on one line (fw_emu --wire-layout). */
void sl_wire_print_layout(void);

#ifdef __cplusplus
}
#endif

#endif

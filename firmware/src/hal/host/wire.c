/* The wiring file of fw_emu --wire (wire.h): mmap, seqlock reads and writes. Host glue: it
 * uses the OS (open, mmap, flock); the firmware's own code paths allocate nothing. */
#include "wire.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/file.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "../../core/sl_config.h"
#include "../hal.h"
#include "hal_host.h"

_Static_assert(sizeof(sl_wire_t) == 808u, "wire layout changed: bump SL_WIRE_VERSION and host/sense/wire.py");
_Static_assert(offsetof(sl_wire_t, inlet_total_us) % 8u == 0u, "64-bit fields aligned");
_Static_assert(SL_WIRE_CHANNELS >= SL_MAX_CHAMBERS, "a wire channel per firmware channel");

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

sl_wire_t *sl_wire_open(const char *path, char *err, size_t err_len)
{
    const int fd = open(path, O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd < 0) {
        snprintf(err, err_len, "cannot open the wiring file %s: %s", path, strerror(errno));
        return NULL;
    }
    (void)flock(fd, LOCK_EX); /* the robot may be creating it at the same moment */
    struct stat st;
    if (fstat(fd, &st) != 0) {
        snprintf(err, err_len, "cannot stat the wiring file %s: %s", path, strerror(errno));
        (void)close(fd);
        return NULL;
    }
    const int fresh = st.st_size == 0;
    if (fresh && ftruncate(fd, (off_t)sizeof(sl_wire_t)) != 0) {
        snprintf(err, err_len, "cannot size the wiring file %s: %s", path, strerror(errno));
        (void)close(fd);
        return NULL;
    }
    if (!fresh && st.st_size != (off_t)sizeof(sl_wire_t)) {
        snprintf(err, err_len, "%s is not a wiring file of this layout (%ld bytes, expected %zu)", path,
                 (long)st.st_size, sizeof(sl_wire_t));
        (void)close(fd);
        return NULL;
    }
    void *p = mmap(NULL, sizeof(sl_wire_t), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (p == MAP_FAILED) {
        snprintf(err, err_len, "cannot map the wiring file %s: %s", path, strerror(errno));
        (void)close(fd);
        return NULL;
    }
    sl_wire_t *w = (sl_wire_t *)p;
    if (fresh || w->magic == 0u) {
        memset(w, 0, sizeof *w);
        w->version = SL_WIRE_VERSION;
        w->size = (uint32_t)sizeof *w;
        w->channels = SL_WIRE_CHANNELS;
        for (unsigned c = 0; c < SL_WIRE_CHANNELS; ++c) w->adc[c] = 410u; /* 0 Pa on the default sensor */
        __atomic_store_n(&w->magic, SL_WIRE_MAGIC, __ATOMIC_RELEASE);
    } else if (w->magic != SL_WIRE_MAGIC || w->version != SL_WIRE_VERSION || w->size != sizeof *w) {
        snprintf(err, err_len, "%s is not a wiring file of this version (magic 0x%08X version %u size %u; "
                 "expected 0x%08X, %u, %zu)", path, (unsigned)w->magic, (unsigned)w->version,
                 (unsigned)w->size, (unsigned)SL_WIRE_MAGIC, (unsigned)SL_WIRE_VERSION, sizeof *w);
        (void)munmap(p, sizeof(sl_wire_t));
        (void)close(fd);
        return NULL;
    }
    (void)flock(fd, LOCK_UN);
    (void)close(fd); /* the mapping stays */
    w->board_pid = (uint32_t)getpid();
    return w;
}

void sl_wire_close(sl_wire_t *w)
{
    if (w != NULL) {
        (void)munmap((void *)w, sizeof(sl_wire_t));
    }
}

int sl_wire_read_sensors(sl_wire_t *w)
{
    uint16_t adc[SL_WIRE_CHANNELS];
    int32_t enc[SL_WIRE_CHANNELS];
    for (int attempt = 0; attempt < 8; ++attempt) {
        const uint32_t s0 = __atomic_load_n(&w->sensor_seq, __ATOMIC_ACQUIRE);
        if (s0 & 1u) continue; /* the robot is writing */
        memcpy(adc, (const void *)w->adc, sizeof adc);
        memcpy(enc, (const void *)w->encoder, sizeof enc);
        __atomic_thread_fence(__ATOMIC_ACQUIRE);
        const uint32_t s1 = __atomic_load_n(&w->sensor_seq, __ATOMIC_RELAXED);
        if (s0 != s1) continue;
        if (s0 == 0u) return 0; /* the robot has written nothing yet: the HAL keeps its defaults */
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
            hal_host_set_adc(c, adc[c]);
            hal_host_set_encoder(c, enc[c], 1);
        }
        return 1;
    }
    return 0; /* torn on every try: the previous counts stay (a sensor read a tick late) */
}

void sl_wire_write_outputs(sl_wire_t *w)
{
    const uint32_t s = __atomic_load_n(&w->out_seq, __ATOMIC_RELAXED);
    __atomic_store_n(&w->out_seq, s + 1u, __ATOMIC_RELAXED);
    __atomic_thread_fence(__ATOMIC_RELEASE);
    for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
        uint16_t a = 0u, b = 0u;
        hal_valves_on_time_us(c, &a, &b);
        w->inlet_us[c] = a;
        w->exhaust_us[c] = b;
        w->inlet_total_us[c] += a;
        w->exhaust_total_us[c] += b;
    }
    w->out_tick += 1u;
    w->out_time_ns = now_ns();
    __atomic_store_n(&w->out_seq, s + 2u, __ATOMIC_RELEASE);
}

void sl_wire_print_layout(void)
{
    printf("{\"magic\": %u, \"version\": %u, \"size\": %zu, \"channels\": %u, \"mocap_max\": %u, \"offsets\": {",
           (unsigned)SL_WIRE_MAGIC, (unsigned)SL_WIRE_VERSION, sizeof(sl_wire_t), (unsigned)SL_WIRE_CHANNELS,
           (unsigned)SL_WIRE_MOCAP_MAX);
    const char *sep = "";
#define SL_WIRE_PRINT(f) printf("%s\"" #f "\": %zu", sep, offsetof(sl_wire_t, f)); sep = ", ";
    SL_WIRE_FIELDS(SL_WIRE_PRINT)
#undef SL_WIRE_PRINT
    printf("}}\n");
}

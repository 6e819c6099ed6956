#include "bench.h"

#include <string.h>

#include "firmware.h"
#include "softloop_dbc.h"

static void deliver(uint16_t id, const uint8_t *data, int len)
{
    sl_msg_t m;
    if (len < 0) {
        return;
    }
    m.id = id;
    m.len = (uint8_t)len;
    memcpy(m.data, data, (size_t)len);
    fw_on_message(&m);
}

static void host_heartbeat(void)
{
    uint8_t buf[8];
    struct softloop_dbc_host_heartbeat_t hb;
    softloop_dbc_host_heartbeat_init(&hb);
    deliver(SOFTLOOP_DBC_HOST_HEARTBEAT_FRAME_ID, buf, softloop_dbc_host_heartbeat_pack(buf, &hb, sizeof buf));
}

/* ticks to the next heartbeat: a countdown, not k % 100 (a 32-bit division costs hundreds of
 * cycles on the AVR, more than the bench should measure) */
static uint8_t g_hb_left;

void sl_bench_host_heartbeat(void)
{
    if (g_hb_left == 0u) {
        host_heartbeat();
        g_hb_left = 100u;
    }
    g_hb_left--;
}

void sl_bench_start(void)
{
    uint8_t buf[8];
    host_heartbeat(); /* a host is watching: pressure mode may be entered */
    g_hb_left = 100u; /* the next one before bench tick 100 */
    struct softloop_dbc_mode_cmd_t mc;
    softloop_dbc_mode_cmd_init(&mc);
    mc.mode = SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE;
    deliver(SOFTLOOP_DBC_MODE_CMD_FRAME_ID, buf, softloop_dbc_mode_cmd_pack(buf, &mc, sizeof buf));
    struct softloop_dbc_pressure_setpoint_t sp;
    softloop_dbc_pressure_setpoint_init(&sp);
    sp.group = 0;
    sp.setpoint_0 = softloop_dbc_pressure_setpoint_setpoint_0_encode(30000.0f);
    sp.setpoint_1 = softloop_dbc_pressure_setpoint_setpoint_1_encode(10000.0f);
    deliver(SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, buf, softloop_dbc_pressure_setpoint_pack(buf, &sp, sizeof buf));
}

uint16_t sl_bench_counts(uint8_t chamber, uint32_t k, uint16_t zero, uint16_t span)
{
    if (span < 2u) {
        return zero;
    }
    if (chamber == 0u) {
        return (uint16_t)(zero + (uint16_t)(k % span));
    }
    return (uint16_t)(zero + (uint16_t)((k * 7u) % (uint32_t)(span / 2u)));
}

char *sl_bench_put_s(char *o, const char *s)
{
    while (*s) *o++ = *s++;
    return o;
}

char *sl_bench_put_u64(char *o, uint64_t v)
{
    char tmp[20];
    unsigned n = 0;
    do {
        tmp[n++] = (char)('0' + (unsigned)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n) *o++ = tmp[--n];
    return o;
}

char *sl_bench_put_common(char *o, const char *target, uint32_t ticks)
{
    const sl_fw_state_t *s = fw_state();
    o = sl_bench_put_s(o, "{\"target\": \"");
    o = sl_bench_put_s(o, target);
    o = sl_bench_put_s(o, "\", \"ticks\": ");
    o = sl_bench_put_u64(o, ticks);
    o = sl_bench_put_s(o, ", \"state\": \"");
    o = sl_bench_put_s(o, sl_state_name(s->sup.state));
    o = sl_bench_put_s(o, "\", \"fault_bits\": ");
    o = sl_bench_put_u64(o, s->sup.fault_bits);
    o = sl_bench_put_s(o, ", \"adc_bits\": ");
    o = sl_bench_put_u64(o, s->params.sensor_adc_bits);
    o = sl_bench_put_s(o, ", \"adc_max_counts\": ");
    o = sl_bench_put_u64(o, s->params.adc_max_counts);
    o = sl_bench_put_s(o, ", \"pressure_pa_0\": ");
    o = sl_bench_put_u64(o, (uint64_t)(s->pressure_pa[0] > 0.0f ? s->pressure_pa[0] : 0.0f));
    return o;
}

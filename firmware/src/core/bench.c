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

void sl_bench_start(void)
{
    uint8_t buf[8];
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

// Six and eight pneumatic chambers end to end in lockstep (robots with 6 and 8 chambers): the
// multiplexed families carry every chamber in its group and the tick answers all of them.
//   PRESSURE_SETPOINT 3 per group (8: groups 0..2)   HIL_SENSOR 3 per group (8: 0..2, LAST on 2)
//   HIL_ACTUATOR 2 per group (8: 0..3, LAST on 3)    PRESSURE_TELEMETRY 2 per group (8: 0..3)
#include <gtest/gtest.h>

#include <cmath>
#include <set>
#include <vector>

#include "core/firmware.h"
#include "hal/host/hal_host.h"
#include "softloop_dbc.h"
#include "fw_msgs.h"

namespace {

using fwt::capture;
using fwt::g_sent;
using fwt::make;
using fwt::deliver;

uint16_t counts_for(double pa) {  // default sensor: 12 bit, 10-90 %, 689476 Pa
    return static_cast<uint16_t>(std::lround((0.1 + 0.8 * pa / 689476.0) * 4095.0));
}

class Chambers : public ::testing::TestWithParam<int> {
protected:
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        fw_init(SL_CLOCK_LOCKSTEP);
        softloop_dbc_param_set_t p{};
        p.id = SOFTLOOP_DBC_PARAM_SET_ID_N_CHAMBERS_CHOICE;
        p.value = static_cast<float>(GetParam());
        deliver(make(SOFTLOOP_DBC_PARAM_SET_FRAME_ID, p, softloop_dbc_param_set_pack));
        ASSERT_EQ(fw_state()->params.n_chambers, GetParam());
    }
    void TearDown() override { hal_host_set_link(nullptr, nullptr); }
};

TEST_P(Chambers, EveryChamberInEveryFamily) {
    const int n = GetParam();
    // set-points 50, 100, ... 400 kPa; measured pressures alternate 30 kPa below / above them
    std::vector<double> sp(n), pa(n);
    for (int c = 0; c < n; ++c) {
        sp[c] = 50e3 * (c + 1);
        pa[c] = sp[c] + ((c % 2 == 0) ? -30e3 : 30e3);
    }
    fwt::heartbeat();  // a host is watching: pressure mode may be entered
    {
        softloop_dbc_mode_cmd_t m{};
        m.mode = SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE;
        deliver(make(SOFTLOOP_DBC_MODE_CMD_FRAME_ID, m, softloop_dbc_mode_cmd_pack));
    }
    for (int g = 0; 3 * g < n; ++g) {
        softloop_dbc_pressure_setpoint_t s{};
        s.group = static_cast<uint8_t>(g);
        uint16_t raw[3] = { 0, 0, 0 };
        for (int j = 0; j < 3; ++j) {
            if (3 * g + j < n) raw[j] = softloop_dbc_pressure_setpoint_setpoint_0_encode(static_cast<float>(sp[3 * g + j]));
        }
        switch (g) {
        case 0: s.setpoint_0 = raw[0]; s.setpoint_1 = raw[1]; s.setpoint_2 = raw[2]; break;
        case 1: s.setpoint_3 = raw[0]; s.setpoint_4 = raw[1]; s.setpoint_5 = raw[2]; break;
        default: s.setpoint_6 = raw[0]; s.setpoint_7 = raw[1]; s.setpoint_8 = raw[2]; break;
        }
        deliver(make(SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, s, softloop_dbc_pressure_setpoint_pack));
    }
    for (int c = 0; c < n; ++c) EXPECT_FLOAT_EQ(fw_state()->setpoint_pa[c], static_cast<float>(sp[c])) << c;

    for (uint16_t tick = 1; tick <= 10; ++tick) {
        g_sent.clear();
        const int groups = (n + 2) / 3;
        for (int g = 0; g < groups; ++g) {
            softloop_dbc_hil_sensor_t s{};
            s.tick = tick;
            s.group = static_cast<uint8_t>(g);
            s.last = (g + 1 == groups) ? 1u : 0u;
            uint16_t a[3] = { 0, 0, 0 };
            for (int j = 0; j < 3; ++j) {
                if (3 * g + j < n) a[j] = counts_for(pa[3 * g + j]);
            }
            switch (g) {
            case 0: s.adc_0 = a[0]; s.adc_1 = a[1]; s.adc_2 = a[2]; break;
            case 1: s.adc_3 = a[0]; s.adc_4 = a[1]; s.adc_5 = a[2]; break;
            default: s.adc_6 = a[0]; s.adc_7 = a[1]; s.adc_8 = a[2]; break;
            }
            if (g + 1 < groups) {
                deliver(make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack));
                EXPECT_EQ(fw_state()->tick, tick - 1u) << "only the LAST frame runs the tick";
            } else {
                deliver(make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack));
            }
        }
        ASSERT_EQ(fw_state()->tick, tick);
        // HIL_ACTUATOR: ceil(n / 2) groups, in order, LAST on the final one
        std::vector<int> act_groups;
        for (const auto &m : g_sent) {
            if (m.id != SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID) continue;
            softloop_dbc_hil_actuator_t a{};
            ASSERT_EQ(softloop_dbc_hil_actuator_unpack(&a, m.data, m.len), 0);
            EXPECT_EQ(a.tick, tick);
            EXPECT_EQ(a.last, static_cast<int>(a.group) + 1 == (n + 1) / 2 ? 1u : 0u);
            act_groups.push_back(a.group);
        }
        std::vector<int> want;
        for (int g = 0; g < (n + 1) / 2; ++g) want.push_back(g);
        EXPECT_EQ(act_groups, want);
    }
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    for (int c = 0; c < n; ++c) {
        SCOPED_TRACE(c);
        EXPECT_NEAR(fw_state()->pressure_pa[c], pa[c], 220.0);  // one ADC count ~ 210 Pa
        // 30 kPa below its set-point fills, above it exhausts (saturated: kp 6e-5 per Pa)
        EXPECT_FLOAT_EQ(fw_state()->command[c], (c % 2 == 0) ? 1.0f : -1.0f);
    }
    // PRESSURE_TELEMETRY at tick 10: ceil(n / 2) groups with every chamber's pressure and duty
    std::set<int> seen;
    for (const auto &m : g_sent) {
        if (m.id != SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID) continue;
        softloop_dbc_pressure_telemetry_t t{};
        ASSERT_EQ(softloop_dbc_pressure_telemetry_unpack(&t, m.data, m.len), 0);
        const uint16_t p[8] = { t.pressure_0, t.pressure_1, t.pressure_2, t.pressure_3,
                                t.pressure_4, t.pressure_5, t.pressure_6, t.pressure_7 };
        const int8_t d[8] = { t.duty_0, t.duty_1, t.duty_2, t.duty_3, t.duty_4, t.duty_5, t.duty_6, t.duty_7 };
        for (int j = 0; j < 2; ++j) {
            const int c = 2 * t.group + j;
            if (c >= n) continue;
            seen.insert(c);
            EXPECT_NEAR(softloop_dbc_pressure_telemetry_pressure_0_decode(p[c]), pa[c], 240.0) << c;
            EXPECT_EQ(d[c], (c % 2 == 0) ? 100 : -100) << c;
        }
    }
    EXPECT_EQ(static_cast<int>(seen.size()), n);
    // the heartbeat reports the chamber count
    for (int k = 0; k < 90; ++k) {
        softloop_dbc_hil_sensor_t s{};  // keep ticking; groups beyond 0 keep their last counts
        s.tick = static_cast<uint16_t>(11 + k);
        s.group = static_cast<uint8_t>((n + 2) / 3 - 1);
        s.last = 1;
        const int g = s.group;
        uint16_t a[3] = { 0, 0, 0 };
        for (int j = 0; j < 3; ++j) {
            if (3 * g + j < n) a[j] = counts_for(pa[3 * g + j]);
        }
        s.adc_6 = a[0]; s.adc_7 = a[1]; s.adc_8 = a[2];
        s.adc_3 = a[0]; s.adc_4 = a[1]; s.adc_5 = a[2];
        deliver(make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack));
    }
    bool hb = false;
    for (const auto &m : g_sent) {
        if (m.id != SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID) continue;
        softloop_dbc_fw_heartbeat_t h{};
        ASSERT_EQ(softloop_dbc_fw_heartbeat_unpack(&h, m.data, m.len), 0);
        EXPECT_EQ(h.n_chambers, n);
        hb = true;
    }
    EXPECT_TRUE(hb);
}

INSTANTIATE_TEST_SUITE_P(SixAndEight, Chambers, ::testing::Values(6, 8));

}  // namespace

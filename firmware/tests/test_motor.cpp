// ACTUATOR_KIND MOTOR (core/firmware.c, params, supervisor): DC motors with quadrature encoders
// on the same firmware as the pneumatic chambers. Each channel: encoder counts (HIL_ENCODER in
// lockstep, hal_encoder_read otherwise) x ENCODER_M_PER_COUNT -> position PID (MOTOR_* gains)
// -> H-bridge PWM (u > 0 forward = INLET_ON_US, u < 0 reverse = EXHAUST_ON_US). The loop is
// closed against a motor-plus-lead-screw model inside the test:
//   x'' = (F - b x') / m_eff,  F = k_f * V_supply * duty,  duty = (inlet_us - exhaust_us) / 1000
// m_eff 20 kg and b 2000 N s/m (reflected through a 150:1 gearhead and the screw: mechanical
// time constant 10 ms), k_f * V_supply = 10 N: 5 mm/s at full duty, the paper's rods moving a
// few mm.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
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
using fwt::mode;
using fwt::heartbeat;

// PARAM_SET; returns the PARAM_VALUE status
uint8_t param(uint16_t id, float v) {
    softloop_dbc_param_set_t s{};
    s.id = id;
    s.value = v;
    g_sent.clear();
    deliver(make(SOFTLOOP_DBC_PARAM_SET_FRAME_ID, s, softloop_dbc_param_set_pack));
    for (const auto &m : g_sent) {
        if (m.id != SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID) continue;
        softloop_dbc_param_value_t r{};
        EXPECT_EQ(softloop_dbc_param_value_unpack(&r, m.data, m.len), 0);
        EXPECT_EQ(r.id, id);
        return r.status;
    }
    ADD_FAILURE() << "no PARAM_VALUE for id " << id;
    return 0xFF;
}

// POSITION_SETPOINT for channels 0..n-1 (m)
void positions(const std::vector<float> &x) {
    const size_t n = x.size();
    for (uint8_t g = 0; 3u * g < n; ++g) {
        softloop_dbc_position_setpoint_t s{};
        s.group = g;
        int32_t raw[3] = { 0, 0, 0 };
        for (unsigned j = 0; j < 3; ++j) {
            const size_t c = 3u * g + j;
            if (c < n) raw[j] = static_cast<int32_t>(std::lround(x[c] * 1.0e6));
        }
        switch (g) {
        case 0: s.position_0 = raw[0]; s.position_1 = raw[1]; s.position_2 = raw[2]; break;
        case 1: s.position_3 = raw[0]; s.position_4 = raw[1]; s.position_5 = raw[2]; break;
        default: s.position_6 = raw[0]; s.position_7 = raw[1]; break;
        }
        deliver(make(SOFTLOOP_DBC_POSITION_SETPOINT_FRAME_ID, s, softloop_dbc_position_setpoint_pack));
    }
}

struct OnTimes {
    std::vector<uint16_t> in, ex;
    bool last = false;
};

// one lockstep tick: HIL_ENCODER frames (unless skipped), then HIL_SENSOR (LAST runs the tick);
// returns the HIL_ACTUATOR on-times of the tick
OnTimes hil_tick(uint16_t tick, const std::vector<int32_t> &counts, bool send_encoders = true) {
    const size_t n = counts.size();
    g_sent.clear();
    if (send_encoders) {
        const uint8_t groups = static_cast<uint8_t>((n + 1u) / 2u);
        for (uint8_t g = 0; g < groups; ++g) {
            softloop_dbc_hil_encoder_t e{};
            e.tick = tick;
            e.group = g;
            e.last = (g + 1u == groups) ? 1u : 0u;
            const int32_t a = counts[2u * g], b = (2u * g + 1u < n) ? counts[2u * g + 1u] : 0;
            switch (g) {
            case 0: e.counts_0 = a; e.counts_1 = b; break;
            case 1: e.counts_2 = a; e.counts_3 = b; break;
            case 2: e.counts_4 = a; e.counts_5 = b; break;
            default: e.counts_6 = a; e.counts_7 = b; break;
            }
            deliver(make(SOFTLOOP_DBC_HIL_ENCODER_FRAME_ID, e, softloop_dbc_hil_encoder_pack));
        }
    }
    const uint8_t sgroups = static_cast<uint8_t>((n + 2u) / 3u);
    for (uint8_t g = 0; g < sgroups; ++g) {
        softloop_dbc_hil_sensor_t s{};  // motors have no pressure sensors: counts 0, not checked
        s.tick = tick;
        s.group = g;
        s.last = (g + 1u == sgroups) ? 1u : 0u;
        deliver(make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack));
    }
    OnTimes o;
    o.in.assign(n, 0);
    o.ex.assign(n, 0);
    for (const auto &m : g_sent) {
        if (m.id != SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID) continue;
        softloop_dbc_hil_actuator_t a{};
        EXPECT_EQ(softloop_dbc_hil_actuator_unpack(&a, m.data, m.len), 0);
        EXPECT_EQ(a.tick, tick);
        const uint16_t in[8] = { a.inlet_on_us_0, a.inlet_on_us_1, a.inlet_on_us_2, a.inlet_on_us_3,
                                 a.inlet_on_us_4, a.inlet_on_us_5, a.inlet_on_us_6, a.inlet_on_us_7 };
        const uint16_t ex[8] = { a.exhaust_on_us_0, a.exhaust_on_us_1, a.exhaust_on_us_2, a.exhaust_on_us_3,
                                 a.exhaust_on_us_4, a.exhaust_on_us_5, a.exhaust_on_us_6, a.exhaust_on_us_7 };
        for (unsigned j = 0; j < 2; ++j) {
            const size_t c = 2u * a.group + j;
            if (c < n) {
                o.in[c] = in[c];
                o.ex[c] = ex[c];
            }
        }
        if (a.last) o.last = true;
    }
    return o;
}

// first-order DC motor on a lead screw (see the file comment)
struct Motor {
    double x = 0.0, v = 0.0;
    static constexpr double m_eff = 20.0, b = 2000.0, f_max = 10.0;  // kg, N s/m, N at duty 1
    void step(uint16_t in_us, uint16_t ex_us) {
        const double duty = (static_cast<double>(in_us) - static_cast<double>(ex_us)) / 1000.0;
        const double f = f_max * duty;
        for (int k = 0; k < 10; ++k) {  // 0.1 ms substeps of the 1 ms tick
            v += (f - b * v) / m_eff * 1e-4;
            x += v * 1e-4;
        }
    }
    int32_t counts() const { return static_cast<int32_t>(std::floor(x / 1.0e-6 + 0.5)); }
};

class Motors : public ::testing::Test {
protected:
    static constexpr uint8_t kN = 4;  // the four rods of the extensible arm
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) hal_host_set_encoder(c, 0, 1);
        fw_init(SL_CLOCK_LOCKSTEP);
        // an H-bridge PWM: one period per control tick, 20 us shortest pulse
        ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_PWM_MIN_PULSE_S_CHOICE, 2.0e-5f), SL_PARAM_OK);
        ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_PWM_PERIOD_S_CHOICE, 0.001f), SL_PARAM_OK);
        ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_N_CHAMBERS_CHOICE, kN), SL_PARAM_OK);
        ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, 1.0f), SL_PARAM_OK);
        motors_.assign(kN, Motor{});
    }
    void TearDown() override { hal_host_set_link(nullptr, nullptr); }
    std::vector<int32_t> counts() const {
        std::vector<int32_t> c;
        for (const auto &m : motors_) c.push_back(m.counts());
        return c;
    }
    OnTimes run(int ticks, bool beat = true) {
        OnTimes o;
        for (int k = 0; k < ticks; ++k) {
            if (beat && tick_ % 100u == 0u) heartbeat();
            o = hil_tick(++tick_, counts());
            for (uint8_t c = 0; c < kN; ++c) motors_[c].step(o.in[c], o.ex[c]);
        }
        return o;
    }
    uint16_t tick_ = 0;
    std::vector<Motor> motors_;
};

TEST_F(Motors, DefaultsArePneumaticAndMotorParamsAreSeparate) {
    fw_init(SL_CLOCK_LOCKSTEP);
    const sl_params_t &p = fw_state()->params;
    EXPECT_EQ(p.actuator_kind, SL_ACTUATOR_PNEUMATIC);
    EXPECT_FLOAT_EQ(p.encoder_m_per_count, 1.0e-6f);
    EXPECT_FLOAT_EQ(p.motor_kp, 8000.0f);
    EXPECT_FLOAT_EQ(p.pid_kp, 6.0e-5f);  // the pressure gains are untouched
    for (uint8_t c = 0; c < SL_MAX_CHAMBERS; ++c) {
        EXPECT_LE(p.position_max_m[c], p.travel_max_m[c]);
    }
}

TEST_F(Motors, PositionPidReachesAStepSetpoint) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);  // the set-point mode of either kind
    ASSERT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    const std::vector<float> sp = { 0.002f, -0.001f, 0.0f, 0.0005f };
    positions(sp);
    std::vector<double> peak(kN, 0.0);
    std::vector<int> t90(kN, -1);
    size_t motor_tm = 0, pressure_tm = 0;
    for (int k = 1; k <= 1500; ++k) {
        run(1);
        for (uint8_t c = 0; c < kN; ++c) {
            const double x = motors_[c].x, s = sp[c];
            if (s != 0.0) {
                peak[c] = std::fmax(peak[c], x / s);
                if (t90[c] < 0 && x / s >= 0.9) t90[c] = k;
            }
        }
        for (const auto &m : g_sent) {
            motor_tm += m.id == SOFTLOOP_DBC_MOTOR_TELEMETRY_FRAME_ID;
            pressure_tm += m.id == SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID;
        }
    }
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    for (uint8_t c = 0; c < kN; ++c) {
        SCOPED_TRACE(c);
        EXPECT_NEAR(motors_[c].x, sp[c], 10e-6);  // within 10 um after 1.5 s
        EXPECT_NEAR(fw_state()->position_m[c], motors_[c].x, 1.5e-6);
        if (sp[c] != 0.0f) {
            EXPECT_LT(peak[c], 1.05);  // < 5 % overshoot
            EXPECT_GT(t90[c], 0);
        }
    }
    // 2 mm at 5 mm/s full speed: 90 % in ~0.37 s
    EXPECT_LT(t90[0], 450);
    std::printf("[ motor step ] 2 mm: t90 %d ms, peak %.4f of the step, error %.2f um after 1.5 s\n",
                t90[0], peak[0], (motors_[0].x - sp[0]) * 1e6);
    // telemetry: MOTOR_TELEMETRY (2 groups for 4 channels) every 10 ms, no PRESSURE_TELEMETRY
    EXPECT_EQ(motor_tm, 2u * 150u);
    EXPECT_EQ(pressure_tm, 0u);
    const auto &last = *std::find_if(g_sent.rbegin(), g_sent.rend(), [](const sl_msg_t &m) {
        return m.id == SOFTLOOP_DBC_MOTOR_TELEMETRY_FRAME_ID;
    });
    softloop_dbc_motor_telemetry_t t{};
    ASSERT_EQ(softloop_dbc_motor_telemetry_unpack(&t, last.data, last.len), 0);
    ASSERT_EQ(t.group, 1u);
    EXPECT_NEAR(softloop_dbc_motor_telemetry_position_2_decode(t.position_2), 0.0, 10e-6);
    EXPECT_NEAR(softloop_dbc_motor_telemetry_position_3_decode(t.position_3), 0.0005, 10e-6);
}

TEST_F(Motors, HBridgeOnTimesFollowTheSignOfTheError) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    positions({ 0.001f, -0.001f, 0.0f, 0.0f });
    const OnTimes o = run(1);
    EXPECT_TRUE(o.last);
    EXPECT_EQ(o.in[0], 1000u);  // 1 mm of error saturates forward
    EXPECT_EQ(o.ex[0], 0u);
    EXPECT_EQ(o.in[1], 0u);     // reverse
    EXPECT_EQ(o.ex[1], 1000u);
    EXPECT_EQ(o.in[2] + o.ex[2], 0u);  // at its set-point
    EXPECT_FLOAT_EQ(fw_state()->command[0], 1.0f);
    EXPECT_FLOAT_EQ(fw_state()->command[1], -1.0f);
}

TEST_F(Motors, SetpointsAreClampedToPositionMax) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    ASSERT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    positions({ 0.3f, 0.0f, 0.0f, 0.0f });  // beyond POSITION_MAX_M_0 (40 mm), inside the DBC's range
    EXPECT_FLOAT_EQ(fw_state()->position_setpoint_m[0], 0.3f);
    motors_[0].x = 0.04;  // at the limit: the PID must not push further
    run(1);
    EXPECT_LE(fw_state()->command[0], 0.02f);
}

TEST_F(Motors, IdleVentAndHeartbeatLossStopTheMotors) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    positions({ 0.01f, -0.01f, 0.01f, -0.01f });
    OnTimes o = run(20);
    ASSERT_EQ(o.in[0], 1000u);
    // VENT: a motor is stopped, never driven (a pneumatic VENT opens the exhausts)
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_VENT_CHOICE);
    o = run(1);
    for (uint8_t c = 0; c < kN; ++c) {
        EXPECT_EQ(o.in[c], 0u) << c;
        EXPECT_EQ(o.ex[c], 0u) << c;
        EXPECT_FLOAT_EQ(fw_state()->command[c], 0.0f);
    }
    // IDLE holds: stopped too
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE);
    o = run(1);
    for (uint8_t c = 0; c < kN; ++c) EXPECT_EQ(o.in[c] + o.ex[c], 0u) << c;
    // heartbeat loss while driving: FAULT, stopped in the very tick it latches
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    heartbeat();
    o = run(300, false);  // exactly the 300 ms timeout: still driving
    ASSERT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    EXPECT_GT(o.in[0] + o.ex[0], 0u);
    o = run(1, false);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST));
    for (uint8_t c = 0; c < kN; ++c) {
        EXPECT_EQ(o.in[c], 0u) << c;
        EXPECT_EQ(o.ex[c], 0u) << c;
    }
    const double x = motors_[0].x;
    run(200, false);
    EXPECT_NEAR(motors_[0].x, x, 60e-6);  // coasts to a stop (v * tau), not driven to an end
}

// With a PWM period of 10 ticks the stop still comes at once, mid-period: VENT and a fault
// shut both H-bridge outputs in the tick they happen (the old firmware drove on at the latched
// duty to the period's end).
TEST_F(Motors, StopsMidPeriodAtOnce) {
    ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_PWM_PERIOD_S_CHOICE, 0.01f), SL_PARAM_OK);
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    positions({ 0.01f, -0.01f, 0.01f, -0.01f });
    OnTimes o = run(13);  // the period that latched the full duty began at tick 11
    ASSERT_EQ(o.in[0], 1000u);
    ASSERT_EQ(o.ex[1], 1000u);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_VENT_CHOICE);  // 3 ms into the period
    for (int k = 14; k <= 20; ++k) {
        o = run(1);
        for (uint8_t c = 0; c < kN; ++c) {
            EXPECT_EQ(o.in[c] + o.ex[c], 0u) << "tick " << k << " motor " << int(c);
        }
    }
    // back to driving, then over travel of rod 0 in the middle of a period
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    o = run(13);  // ticks 21..33: driving again from tick 21, a period start
    ASSERT_EQ(o.ex[1], 1000u);
    motors_[0].x = 0.06;  // beyond TRAVEL_MAX_M_0 (50 mm)
    o = run(1);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_EQ(fw_state()->sup.last_fault, SL_FAULT_OVER_TRAVEL);
    for (uint8_t c = 0; c < kN; ++c) EXPECT_EQ(o.in[c] + o.ex[c], 0u) << c;
}

TEST_F(Motors, OverTravelFaultsAndStops) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    positions({ 0.0f, 0.0f, 0.0f, 0.0f });
    run(5);
    motors_[2].x = -0.0512;  // beyond TRAVEL_MAX_M_2 (50 mm)
    g_sent.clear();
    const OnTimes o = run(1);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_OVER_TRAVEL));
    for (uint8_t c = 0; c < kN; ++c) EXPECT_EQ(o.in[c] + o.ex[c], 0u) << c;
    const auto f = std::find_if(g_sent.begin(), g_sent.end(),
                                [](const sl_msg_t &m) { return m.id == SOFTLOOP_DBC_FAULT_FRAME_ID; });
    ASSERT_NE(f, g_sent.end());
    softloop_dbc_fault_t s{};
    ASSERT_EQ(softloop_dbc_fault_unpack(&s, f->data, f->len), 0);
    EXPECT_EQ(s.code, SOFTLOOP_DBC_FAULT_CODE_OVER_TRAVEL_CHOICE);
    EXPECT_EQ(s.chamber, 2u);
    EXPECT_EQ(s.value, -51200);  // micrometres
    EXPECT_STREQ(sl_fault_name(SL_FAULT_OVER_TRAVEL), "OVER_TRAVEL");
}

TEST_F(Motors, NoPressureChecksOnMotorChannelsButNonFinite) {
    // HIL_SENSOR carries 0 counts (below the ADC band) and pressures would read -86 kPa: no
    // SENSOR_RANGE or OVERPRESSURE in motor kind
    run(50);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.fault_bits, 0u);
    // a NaN position (a NaN metres-per-count cannot be set: the supervisor check still runs)
    sl_supervisor_t sup;
    sl_sup_init(&sup);
    sl_sup_event(&sup, SL_EV_BOOT_DONE);
    sl_safety_config_t cfg{};
    cfg.n_chambers = 2;
    cfg.heartbeat_timeout_ms = 300;
    cfg.motor = true;
    cfg.travel_max_m[0] = cfg.travel_max_m[1] = 0.05f;
    sl_safety_inputs_t in{};
    in.position_m[1] = NAN;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_TRUE(sup.fault_bits & SL_FAULT_BIT(SL_FAULT_NONFINITE));
    EXPECT_EQ(sup.last_chamber, 1u);
    EXPECT_FALSE(sup.fault_bits & SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
}

TEST_F(Motors, ParameterChangesAreRefusedWhileRunning) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, 0.0f), SL_PARAM_BUSY);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_MOTOR_KP_CHOICE, 100.0f), SL_PARAM_BUSY);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_TRAVEL_MAX_M_0_CHOICE, 0.1f), SL_PARAM_BUSY);
    EXPECT_EQ(fw_state()->params.actuator_kind, SL_ACTUATOR_MOTOR);
    EXPECT_FLOAT_EQ(fw_state()->params.motor_kp, 8000.0f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_MOTOR_KP_CHOICE, 100.0f), SL_PARAM_OK);
    EXPECT_FLOAT_EQ(fw_state()->params.motor_kp, 100.0f);
}

TEST_F(Motors, ActuatorKindAndLimitsAreRangeChecked) {
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, 2.0f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, -1.0f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, NAN), SL_PARAM_NOT_FINITE);
    EXPECT_EQ(fw_state()->params.actuator_kind, SL_ACTUATOR_MOTOR);
    // set-point limit above the travel limit: the whole set would be inconsistent
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_POSITION_MAX_M_3_CHOICE, 0.06f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_TRAVEL_MAX_M_3_CHOICE, 0.03f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ENCODER_M_PER_COUNT_CHOICE, 0.0f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_MOTOR_KD_CHOICE, -1.0f), SL_PARAM_OUT_OF_RANGE);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_TRAVEL_MAX_M_3_CHOICE, 0.1f), SL_PARAM_OK);
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_POSITION_MAX_M_3_CHOICE, 0.06f), SL_PARAM_OK);
    // and back to pneumatic
    EXPECT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, 0.0f), SL_PARAM_OK);
    EXPECT_EQ(fw_state()->params.actuator_kind, SL_ACTUATOR_PNEUMATIC);
}

TEST_F(Motors, RefusesPredictive) {
    // (this image has no model either; tests/model/test_motor_predictive.cpp checks the image
    // with one)
    const uint16_t before = fw_state()->sup.rejected_events;
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.rejected_events, before + 1u);
}

TEST_F(Motors, LockstepTickWithoutEncoderFramesFaults) {
    heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    positions({ 0.01f, 0.0f, 0.0f, 0.0f });
    run(3);
    const OnTimes o = hil_tick(++tick_, counts(), false);  // stale counts of the last tick
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_HIL_SEQUENCE));
    EXPECT_EQ(o.in[0] + o.ex[0], 0u);
    // a repeated tick (the simulator lost the answer) is answered again and needs no new frames
    const uint16_t again = tick_;
    const OnTimes o2 = hil_tick(again, counts());
    EXPECT_TRUE(o2.last);
    EXPECT_EQ(fw_state()->counters.hil_duplicate, 1u);
}

TEST_F(Motors, RealtimeClockReadsTheHalEncoder) {
    fw_init(SL_CLOCK_REALTIME);
    ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE, 1.0f), SL_PARAM_OK);
    ASSERT_EQ(param(SOFTLOOP_DBC_PARAM_SET_ID_ENCODER_M_PER_COUNT_CHOICE, 2.5e-6f), SL_PARAM_OK);
    hal_host_set_encoder(0, 1234, 1);
    hal_host_set_encoder(1, -800, 1);
    fw_tick();
    EXPECT_EQ(fw_state()->encoder_counts[0], 1234);
    EXPECT_NEAR(fw_state()->position_m[0], 1234 * 2.5e-6, 1e-9);
    EXPECT_NEAR(fw_state()->position_m[1], -800 * 2.5e-6, 1e-9);
    EXPECT_EQ(fw_state()->sup.fault_bits, 0u);
    // an encoder that is not wired (SL_ERR_IO): SENSOR_RANGE, motors stopped
    hal_host_set_encoder(1, 0, 0);
    fw_tick();
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
    EXPECT_EQ(fw_state()->sup.last_chamber, 1u);
    EXPECT_EQ(fw_state()->sup.last_value, static_cast<int32_t>(SL_ERR_IO));
    hal_host_set_encoder(1, 0, 1);
}

}  // namespace

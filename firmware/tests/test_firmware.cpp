// The firmware application (core/firmware.c): dispatch, parameters over the wire, the control
// tick through the supervisor, HIL lockstep, watchdog venting and fault clearing. Messages are
// built with the cantools-generated pack functions and captured from the host HAL's link.
#include <gtest/gtest.h>

#include <cmath>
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

sl_msg_t mode(uint8_t mode_value) {
    softloop_dbc_mode_cmd_t s{};
    s.mode = mode_value;
    return make(SOFTLOOP_DBC_MODE_CMD_FRAME_ID, s, softloop_dbc_mode_cmd_pack);
}

sl_msg_t heartbeat(uint8_t seq) {
    softloop_dbc_host_heartbeat_t s{};
    s.seq = seq;
    return make(SOFTLOOP_DBC_HOST_HEARTBEAT_FRAME_ID, s, softloop_dbc_host_heartbeat_pack);
}

sl_msg_t setpoints(float p0, float p1) {
    softloop_dbc_pressure_setpoint_t s{};
    s.group = 0;
    s.setpoint_0 = softloop_dbc_pressure_setpoint_setpoint_0_encode(p0);
    s.setpoint_1 = softloop_dbc_pressure_setpoint_setpoint_1_encode(p1);
    return make(SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, s, softloop_dbc_pressure_setpoint_pack);
}

sl_msg_t param_set(uint16_t id, float v) {
    softloop_dbc_param_set_t s{};
    s.id = id;
    s.value = v;
    return make(SOFTLOOP_DBC_PARAM_SET_FRAME_ID, s, softloop_dbc_param_set_pack);
}

sl_msg_t hil_sensor(uint16_t tick, uint16_t a0, uint16_t a1) {
    softloop_dbc_hil_sensor_t s{};
    s.tick = tick;
    s.group = 0;
    s.last = 1;
    s.adc_0 = a0;
    s.adc_1 = a1;
    return make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack);
}

// ADC counts for a gauge pressure with the default sensor (12 bit, 10-90 %, 689476 Pa).
uint16_t counts_for(float pa) {
    return static_cast<uint16_t>(std::lround((0.1 + 0.8 * pa / 689476.0) * 4095.0));
}

std::vector<sl_msg_t> sent_with_id(uint16_t id) {
    std::vector<sl_msg_t> out;
    for (const auto &m : g_sent)
        if (m.id == id) out.push_back(m);
    return out;
}

class Firmware : public ::testing::Test {
protected:
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        fw_init(SL_CLOCK_LOCKSTEP);
    }
    void TearDown() override { hal_host_set_link(nullptr, nullptr); }
    uint16_t tick_ = 0;
    static void deliver(const sl_msg_t m) { fw_on_message(&m); }
    void hil_tick(float p0, float p1) { deliver(hil_sensor(++tick_, counts_for(p0), counts_for(p1))); }
};

TEST_F(Firmware, BootsToIdleAndReportsNoModel) {
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    auto mi = sent_with_id(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID);
    ASSERT_EQ(mi.size(), 1u);  // at boot (then every 1000 ticks: RepeatsModelInfoEvery1000Ticks)
    softloop_dbc_model_info_t s{};
    ASSERT_EQ(softloop_dbc_model_info_unpack(&s, mi[0].data, mi[0].len), 0);
    EXPECT_EQ(s.kind, SOFTLOOP_DBC_MODEL_INFO_KIND_NONE_CHOICE);
}

TEST_F(Firmware, RepeatsModelInfoEvery1000Ticks) {
    // once at boot, then every 1000 ms (ticks 1000, 2000, ...) so that a host connecting later
    // learns the model
    auto count = [] { return sent_with_id(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID).size(); };
    ASSERT_EQ(count(), 1u);
    for (int i = 0; i < 999; ++i) hil_tick(0.0f, 0.0f);
    EXPECT_EQ(count(), 1u);  // tick 999: not yet
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(count(), 2u);  // tick 1000
    for (int i = 0; i < 999; ++i) hil_tick(0.0f, 0.0f);
    EXPECT_EQ(count(), 2u);
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(count(), 3u);  // tick 2000
    EXPECT_EQ(fw_state()->tick, 2000u);
    for (const auto &m : sent_with_id(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID)) {
        softloop_dbc_model_info_t s{};
        ASSERT_EQ(softloop_dbc_model_info_unpack(&s, m.data, m.len), 0);
        EXPECT_EQ(s.kind, SOFTLOOP_DBC_MODEL_INFO_KIND_NONE_CHOICE);  // this image has no model
    }
}

TEST_F(Firmware, DropsUnknownIdsWrongLengthsAndOutOfRangeValues) {
    sl_msg_t m{};
    m.id = 0x7F0;  // not in the DBC
    m.len = 8;
    fw_on_message(&m);
    sl_msg_t hb = heartbeat(1);
    hb.len = 2;  // DBC says 1
    fw_on_message(&hb);
    sl_msg_t bad_mode = mode(9);  // outside MODE's value range
    fw_on_message(&bad_mode);
    sl_msg_t fw_only{};  // a message the firmware sends, never receives
    fw_only.id = SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID;
    fw_only.len = 8;
    fw_on_message(&fw_only);
    EXPECT_EQ(fw_state()->counters.rx_dropped, 4u);
    EXPECT_EQ(fw_state()->counters.rx_ok, 0u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);  // nothing acted on
}

TEST_F(Firmware, ParamSetAnswersWithStatusAndRefusesWhileRunning) {
    sl_msg_t m = param_set(SOFTLOOP_DBC_PARAM_SET_ID_PID_KP_CHOICE, 3.0e-5f);
    fw_on_message(&m);
    EXPECT_FLOAT_EQ(fw_state()->params.pid_kp, 3.0e-5f);
    auto pv = sent_with_id(SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID);
    ASSERT_EQ(pv.size(), 1u);
    softloop_dbc_param_value_t r{};
    softloop_dbc_param_value_unpack(&r, pv[0].data, pv[0].len);
    EXPECT_EQ(r.status, SL_PARAM_OK);
    EXPECT_FLOAT_EQ(r.value, 3.0e-5f);

    // NaN and out of range are refused, nothing changes
    m = param_set(SOFTLOOP_DBC_PARAM_SET_ID_PID_KP_CHOICE, NAN);
    fw_on_message(&m);
    m = param_set(SOFTLOOP_DBC_PARAM_SET_ID_SETPOINT_MAX_PA_0_CHOICE, 700000.0f);  // above the cap
    fw_on_message(&m);
    pv = sent_with_id(SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID);
    ASSERT_EQ(pv.size(), 3u);
    softloop_dbc_param_value_unpack(&r, pv[1].data, pv[1].len);
    EXPECT_EQ(r.status, SL_PARAM_NOT_FINITE);
    softloop_dbc_param_value_unpack(&r, pv[2].data, pv[2].len);
    EXPECT_EQ(r.status, SL_PARAM_OUT_OF_RANGE);
    EXPECT_FLOAT_EQ(fw_state()->params.pid_kp, 3.0e-5f);
    EXPECT_FLOAT_EQ(fw_state()->params.setpoint_max_pa[0], 620528.0f);

    m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    m = param_set(SOFTLOOP_DBC_PARAM_SET_ID_PID_KP_CHOICE, 1.0e-5f);
    fw_on_message(&m);
    pv = sent_with_id(SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID);
    softloop_dbc_param_value_unpack(&r, pv.back().data, pv.back().len);
    EXPECT_EQ(r.status, SL_PARAM_BUSY);
    EXPECT_FLOAT_EQ(fw_state()->params.pid_kp, 3.0e-5f);
}

TEST_F(Firmware, LockstepTickRunsPidAndAnswersActuatorFrame) {
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    m = setpoints(30000.0f, 20000.0f);
    fw_on_message(&m);
    g_sent.clear();
    hil_tick(0.0f, 20000.0f);
    EXPECT_EQ(fw_state()->tick, 1u);
    auto act = sent_with_id(SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID);
    ASSERT_EQ(act.size(), 1u);
    softloop_dbc_hil_actuator_t a{};
    softloop_dbc_hil_actuator_unpack(&a, act[0].data, act[0].len);
    EXPECT_EQ(a.tick, 1u);
    EXPECT_EQ(a.last, 1u);
    EXPECT_FLOAT_EQ(fw_state()->command[0], 1.0f);  // 30 kPa error, kp 6e-5: saturated fill
    // the PWM timer latches a new duty at its next period start (10 ms): closed until then
    uint32_t inlet = a.inlet_on_us_0, exhaust = a.exhaust_on_us_0, other = a.inlet_on_us_1 + a.exhaust_on_us_1;
    float duty_at_latch = 0.0f;
    for (int k = 2; k <= 20; ++k) {
        g_sent.clear();
        hil_tick(0.0f, 20000.0f);
        if (k == 11) duty_at_latch = fw_state()->command[0];
        auto f = sent_with_id(SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID);
        ASSERT_EQ(f.size(), 1u);
        softloop_dbc_hil_actuator_unpack(&a, f[0].data, f[0].len);
        EXPECT_EQ(a.tick, k);
        if (k <= 10) {
            EXPECT_EQ(a.inlet_on_us_0, 0u) << "tick " << k;
        }
        inlet += a.inlet_on_us_0;
        exhaust += a.exhaust_on_us_0;
        other += a.inlet_on_us_1 + a.exhaust_on_us_1;
    }
    // ticks 11..20 are one PWM period at the duty latched at tick 11
    EXPECT_NEAR(static_cast<double>(inlet), duty_at_latch * 10000.0, 1.0);
    EXPECT_EQ(exhaust, 0u);
    EXPECT_EQ(other, 0u);  // chamber 1 sits at its set-point (inside the dead band)
}

TEST_F(Firmware, ZeroSetpointVentsWithoutIntegratorWindup) {
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    m = setpoints(0.0f, 30000.0f);
    fw_on_message(&m);
    for (int k = 0; k < 3000; ++k) hil_tick(150.0f, 30000.0f);  // 3 s at a zero set-point
    EXPECT_FLOAT_EQ(fw_state()->command[0], -1.0f);  // exhaust wide open: atmosphere
    m = setpoints(300000.0f, 30000.0f);
    fw_on_message(&m);
    hil_tick(150.0f, 30000.0f);
    EXPECT_FLOAT_EQ(fw_state()->command[0], 1.0f);  // fills at once, no integrator to unwind
}

TEST_F(Firmware, RepeatedTickIsAnsweredWithoutRunningTwice) {
    hil_tick(0.0f, 0.0f);
    const sl_msg_t again = hil_sensor(tick_, counts_for(0.0f), counts_for(0.0f));
    g_sent.clear();
    fw_on_message(&again);
    EXPECT_EQ(fw_state()->tick, 1u);
    EXPECT_EQ(fw_state()->counters.hil_duplicate, 1u);
    EXPECT_EQ(sent_with_id(SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID).size(), 1u);
    // a skipped tick latches HIL_SEQUENCE
    const sl_msg_t skip = hil_sensor(static_cast<uint16_t>(tick_ + 2), counts_for(0.0f), counts_for(0.0f));
    fw_on_message(&skip);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_HIL_SEQUENCE));
}

TEST_F(Firmware, OverpressureVentsAndLatches) {
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    hil_tick(680000.0f, 0.0f);  // cap is 655 kPa
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
    auto f = sent_with_id(SOFTLOOP_DBC_FAULT_FRAME_ID);
    ASSERT_EQ(f.size(), 1u);
    softloop_dbc_fault_t s{};
    softloop_dbc_fault_unpack(&s, f[0].data, f[0].len);
    EXPECT_EQ(s.code, SL_FAULT_OVERPRESSURE);
    EXPECT_EQ(s.chamber, 0u);
    EXPECT_NEAR(s.value, 680000, 300);  // one ADC count is ~210 Pa
    // venting: exhausts open on both chambers, inlets closed
    EXPECT_FLOAT_EQ(fw_state()->command[0], -1.0f);
    EXPECT_FLOAT_EQ(fw_state()->command[1], -1.0f);
    // still latched after the pressure is back to normal, until CLEAR
    hil_tick(10000.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);  // refused in FAULT
    m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_CLEAR_FAULT_CHOICE);
    fw_on_message(&m);
    hil_tick(10000.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.fault_bits, 0u);
}

TEST_F(Firmware, HeartbeatSilenceVentsAndClearRecovers) {
    sl_msg_t hb = heartbeat(0);
    fw_on_message(&hb);
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    for (int k = 0; k < 300; ++k) hil_tick(20000.0f, 0.0f);  // exactly the 300 ms timeout: still fine
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    hil_tick(20000.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST));
    EXPECT_FLOAT_EQ(fw_state()->command[0], -1.0f);
    // clear while the host is still silent: re-latches at the next tick
    m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_CLEAR_FAULT_CHOICE);
    fw_on_message(&m);
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    // the host is back: clear works, pressure mode can be entered again
    fw_on_message(&hb);
    fw_on_message(&m);
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
}

TEST_F(Firmware, SensorOutOfBandIsASensorFault) {
    deliver(hil_sensor(++tick_, 50u, counts_for(0.0f)));  // open wire: near 0 V
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
    EXPECT_EQ(fw_state()->sup.last_chamber, 0u);
    EXPECT_EQ(fw_state()->sup.last_value, 50);
}

TEST_F(Firmware, SetpointsAreClampedToSetpointMax) {
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    m = setpoints(640000.0f, 0.0f);  // above setpoint_max (620.5 kPa), below the cap
    fw_on_message(&m);
    EXPECT_FLOAT_EQ(fw_state()->setpoint_pa[0], 640000.0f);
    hil_tick(620528.0f, 0.0f);  // at setpoint_max: the PID must not fill further
    EXPECT_LE(fw_state()->command[0], 0.02f);
}

TEST_F(Firmware, TelemetryAndHeartbeatScheduled) {
    for (int k = 0; k < 100; ++k) hil_tick(25000.0f, 0.0f);
    EXPECT_EQ(sent_with_id(SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID).size(), 10u);  // every 10 ms
    auto hb = sent_with_id(SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID);
    ASSERT_EQ(hb.size(), 1u);  // every 100 ms
    softloop_dbc_fw_heartbeat_t s{};
    softloop_dbc_fw_heartbeat_unpack(&s, hb[0].data, hb[0].len);
    EXPECT_EQ(s.state, SL_STATE_IDLE);
    EXPECT_EQ(s.n_chambers, 2u);
    EXPECT_EQ(s.uptime_ms, 100u);
    auto tl = sent_with_id(SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID).back();
    softloop_dbc_pressure_telemetry_t t{};
    softloop_dbc_pressure_telemetry_unpack(&t, tl.data, tl.len);
    EXPECT_NEAR(softloop_dbc_pressure_telemetry_pressure_0_decode(t.pressure_0), 25000.0, 220.0);
}

}  // namespace

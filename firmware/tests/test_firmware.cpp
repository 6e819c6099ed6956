// The firmware application (core/firmware.c): dispatch, parameters over the wire, the control
// tick through the supervisor, HIL lockstep, watchdog venting and fault clearing, no active mode
// before a host heartbeat, the fail-safe reaching the valves mid-period, the boot id. Messages are
// built with the cantools-generated pack functions and captured from the host HAL's link.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <utility>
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
    bool beat_ = false;  // host(): a heartbeat now and every 100 ticks, as the host sends them
    static void deliver(const sl_msg_t m) { fw_on_message(&m); }
    void host() {
        deliver(heartbeat(0));
        beat_ = true;
    }
    void hil_tick(float p0, float p1) {
        if (beat_ && tick_ % 100u == 99u) deliver(heartbeat(0));
        deliver(hil_sensor(++tick_, counts_for(p0), counts_for(p1)));
    }
    // the on-times (us) of chamber 0's valves in the HIL_ACTUATOR answer of the last tick
    static std::pair<uint32_t, uint32_t> on_times0() {
        auto act = sent_with_id(SOFTLOOP_DBC_HIL_ACTUATOR_FRAME_ID);
        EXPECT_FALSE(act.empty());
        softloop_dbc_hil_actuator_t a{};
        if (!act.empty()) softloop_dbc_hil_actuator_unpack(&a, act.back().data, act.back().len);
        return {a.inlet_on_us_0, a.exhaust_on_us_0};
    }
    static uint8_t last_param_status() {
        auto pv = sent_with_id(SOFTLOOP_DBC_PARAM_VALUE_FRAME_ID);
        EXPECT_FALSE(pv.empty());
        softloop_dbc_param_value_t r{};
        if (!pv.empty()) softloop_dbc_param_value_unpack(&r, pv.back().data, pv.back().len);
        return r.status;
    }
};

TEST_F(Firmware, BootsToIdleAndReportsNoModel) {
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    auto mi = sent_with_id(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID);
    ASSERT_EQ(mi.size(), 1u);  // at boot (then every 1000 ticks: RepeatsModelInfoEvery1000Ticks)
    softloop_dbc_model_info_t s{};
    ASSERT_EQ(softloop_dbc_model_info_unpack(&s, mi[0].data, mi[0].len), 0);
    EXPECT_EQ(s.kind, SOFTLOOP_DBC_MODEL_INFO_KIND_NONE_CHOICE);
}

TEST_F(Firmware, WithoutAModelTheBackgroundHasNothingToDoAndNoDeadline) {
    EXPECT_FALSE(fw_state()->pred_ok);
    EXPECT_EQ(fw_state()->pred_max_cycles, 0u);
    fw_init(SL_CLOCK_REALTIME);
    EXPECT_EQ(fw_state()->pred_max_cycles, 0u);  // no model period: no budget
    const size_t n = g_sent.size();
    fw_background();
    EXPECT_EQ(g_sent.size(), n);
    EXPECT_FALSE(fw_state()->pred_in_flight);
    EXPECT_EQ(fw_state()->tick, 0u);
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

    host();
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
    host();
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
    host();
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
    host();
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

// The supervisor's limits are made once per parameter change (apply_params), not per tick: a cap
// lowered by PARAM_SET is the one the next tick checks.
TEST_F(Firmware, ACapSetByParamSetIsTheOneTheTickChecks) {
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_SETPOINT_MAX_PA_1_CHOICE, 200000.0f));
    ASSERT_EQ(last_param_status(), SL_PARAM_OK);
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_CAP_PA_1_CHOICE, 300000.0f));
    ASSERT_EQ(last_param_status(), SL_PARAM_OK);
    host();
    sl_msg_t m = mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    fw_on_message(&m);
    hil_tick(10000.0f, 290000.0f);  // under the new cap
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    hil_tick(10000.0f, 320000.0f);  // over it (and far under the default 655 kPa)
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
    EXPECT_EQ(fw_state()->sup.last_chamber, 1u);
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
    host();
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
    EXPECT_EQ(s.boot_id, fw_state()->boot_id);
    EXPECT_NE(s.boot_id, 0u);  // 0 is "not booted"
    auto tl = sent_with_id(SOFTLOOP_DBC_PRESSURE_TELEMETRY_FRAME_ID).back();
    softloop_dbc_pressure_telemetry_t t{};
    softloop_dbc_pressure_telemetry_unpack(&t, tl.data, tl.len);
    EXPECT_NEAR(softloop_dbc_pressure_telemetry_pressure_0_decode(t.pressure_0), 25000.0, 220.0);
}

// ---------------------------------------------------------------- no active mode before a host

TEST_F(Firmware, ModeCmdPressureBeforeAnyHeartbeatIsRefused) {
    const uint16_t rejected = fw_state()->sup.rejected_events;
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE));
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.rejected_events, rejected + 1u);  // counted as a refusal
    EXPECT_EQ(fw_state()->counters.rx_ok, 1u);                  // a well-formed message all the same
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE));
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.rejected_events, rejected + 2u);
    // VENT needs no host: it only empties the chambers
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_VENT_CHOICE));
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_VENT);
    // the host's first heartbeat arms the watchdog: now the command is taken
    deliver(heartbeat(0));
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE));
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
}

// The finding: MODE_CMD PRESSURE with no heartbeat ever, then 3 s of silence. The old
// firmware sat in PRESSURE filling chamber 0 toward its set-point with the watchdog unarmed.
TEST_F(Firmware, ThreeSilentSecondsWithoutAHostNeverDrive) {
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE));
    deliver(setpoints(300000.0f, 0.0f));
    uint32_t inlet_us = 0;
    for (int k = 0; k < 3000; ++k) {
        g_sent.clear();
        hil_tick(0.0f, 0.0f);
        inlet_us += on_times0().first;
        ASSERT_FALSE(sl_state_is_active(fw_state()->sup.state)) << "tick " << tick_;
    }
    EXPECT_EQ(fw_state()->tick, 3000u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(inlet_us, 0u);  // not one microsecond of filling
}

// ---------------------------------------------------------------- the fail-safe reaches the valves at once

// Chamber 0 filling at a saturated duty (300 kPa set-point, 0 Pa measured: u = 1, inlet duty 1)
// in the 10 ms PWM period; the period that latches the duty starts at tick 11 (ticks 1..10 run
// the boot period at duty 0, as LockstepTickRunsPidAndAnswersActuatorFrame shows).
TEST_F(Firmware, OverpressureMidPeriodShutsTheInletInTheSameTick) {
    host();
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE));
    deliver(setpoints(300000.0f, 0.0f));
    for (int k = 1; k <= 11; ++k) {
        g_sent.clear();
        hil_tick(0.0f, 0.0f);
    }
    ASSERT_EQ(on_times0(), std::make_pair(1000u, 0u));  // tick 11: the period opened the inlet
    // tick 12, one ms into the period: the chamber reads 680 kPa, above its 655 kPa cap
    uint32_t inlet_after_fault = 0, exhaust_after_fault = 0;
    for (int k = 12; k <= 30; ++k) {
        g_sent.clear();
        hil_tick(k == 12 ? 680000.0f : 100000.0f, 0.0f);
        const auto on = on_times0();
        EXPECT_EQ(on.first, 0u) << "tick " << k;      // inlet shut from the fault's tick on
        EXPECT_EQ(on.second, 1000u) << "tick " << k;  // exhaust wide open from that tick on
        inlet_after_fault += on.first;
        exhaust_after_fault += on.second;
    }
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_EQ(fw_state()->sup.last_fault, SL_FAULT_OVERPRESSURE);
    // (the old firmware: the inlet stayed open to the period's end, 9000 us of ticks 12..20)
    EXPECT_EQ(inlet_after_fault, 0u);
    EXPECT_EQ(exhaust_after_fault, 19u * 1000u);
}

TEST_F(Firmware, VentCommandMidPeriodVentsAtOnce) {
    host();
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE));
    deliver(setpoints(300000.0f, 0.0f));
    for (int k = 1; k <= 13; ++k) hil_tick(0.0f, 0.0f);
    g_sent.clear();
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_VENT_CHOICE));  // between ticks 13 and 14
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_VENT);
    EXPECT_EQ(on_times0(), std::make_pair(0u, 1000u));  // old firmware: (1000, 0) to tick 20
    // IDLE (hold) shuts both at once as well
    deliver(mode(SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE));
    g_sent.clear();
    hil_tick(0.0f, 0.0f);
    EXPECT_EQ(on_times0(), std::make_pair(0u, 0u));
}

TEST_F(Firmware, PwmPeriodIsBoundedByTheFaultReaction) {
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_PWM_PERIOD_S_CHOICE, 1.0f));
    EXPECT_EQ(last_param_status(), SL_PARAM_OUT_OF_RANGE);
    EXPECT_FLOAT_EQ(fw_state()->params.pwm.period_s, 0.01f);  // unchanged
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_PWM_PERIOD_S_CHOICE, std::nextafter(0.1f, 1.0f)));
    EXPECT_EQ(last_param_status(), SL_PARAM_OUT_OF_RANGE);
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_PWM_PERIOD_S_CHOICE, 0.1f));  // the bound itself
    EXPECT_EQ(last_param_status(), SL_PARAM_OK);
    EXPECT_FLOAT_EQ(fw_state()->params.pwm.period_s, 0.1f);
    deliver(param_set(SOFTLOOP_DBC_PARAM_SET_ID_PWM_MIN_PULSE_S_CHOICE, 0.06f));  // > 0.1 s / 2
    EXPECT_EQ(last_param_status(), SL_PARAM_OUT_OF_RANGE);
}

// ---------------------------------------------------------------- boot id

std::vector<uint8_t> heartbeat_boot_ids() {
    std::vector<uint8_t> ids;
    for (const auto &m : sent_with_id(SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID)) {
        softloop_dbc_fw_heartbeat_t s{};
        EXPECT_EQ(softloop_dbc_fw_heartbeat_unpack(&s, m.data, m.len), 0);
        ids.push_back(s.boot_id);
    }
    return ids;
}

TEST_F(Firmware, BootIdIsNonzeroAndNewAtEveryBoot) {
    for (int k = 0; k < 200; ++k) hil_tick(0.0f, 0.0f);
    const auto first = heartbeat_boot_ids();
    ASSERT_EQ(first.size(), 2u);  // ticks 100, 200
    EXPECT_NE(first[0], 0u);
    EXPECT_EQ(first[1], first[0]);  // one id per boot
    // a reboot (fw_init again, as fw_emu's SIGUSR1 or a watchdog reset): a new id, uptime from 0
    g_sent.clear();
    fw_init(SL_CLOCK_LOCKSTEP);
    tick_ = 0;
    for (int k = 0; k < 100; ++k) hil_tick(0.0f, 0.0f);
    const auto second = heartbeat_boot_ids();
    ASSERT_EQ(second.size(), 1u);
    EXPECT_NE(second[0], 0u);
    EXPECT_NE(second[0], first[0]);
    softloop_dbc_fw_heartbeat_t s{};
    auto hb = sent_with_id(SOFTLOOP_DBC_FW_HEARTBEAT_FRAME_ID);
    softloop_dbc_fw_heartbeat_unpack(&s, hb[0].data, hb[0].len);
    EXPECT_EQ(s.uptime_ms, 100u);
}

}  // namespace

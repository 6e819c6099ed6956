// The PREDICTIVE state end to end, in the firmware built with the committed default model
// header (src/models/default_deepc.h: DeePC, NU 1, NY 2, T_INI 4, N 10, dt 50 ms): mode command,
// reference ring, measurement freshness, the DeePC step (requested by the tick, solved by
// fw_background, applied at the next tick), SOLVER_STATUS and PREDICT_INPUT, held set-points,
// the failure streak that latches the SOLVER fault. The fixture's tick() is a board's main
// loop with time to spare: fw_tick() then fw_background(), so each step's result lands one tick
// after its request (test_background.cpp: a solve held pending, missed deadlines).
// The expected inputs come from the model's own step functions (predict/deepc.h) called by the
// test on its own workspace with the same data: this checks the firmware's wiring (time
// alignment of the past windows, the reference window, u_prev); the numerics of the step
// against a double reference are tested in test_deepc_fw.cpp and by pytest through fw_emu.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <vector>

#include "core/firmware.h"
#include "hal/host/hal_host.h"
#include "predict/deepc.h"
#include "predict/predictor.h"
#include "softloop_dbc.h"
#include "../fw_msgs.h"

namespace {

using fwt::capture;
using fwt::g_sent;
using fwt::make;
using fwt::deliver;
using fwt::mode;
using fwt::heartbeat;

void measurement(float y0, float y1) {
    softloop_dbc_measurement_t s{};
    s.index = 0;
    s.y_0 = softloop_dbc_measurement_y_0_encode(y0);
    s.y_1 = softloop_dbc_measurement_y_1_encode(y1);
    deliver(make(SOFTLOOP_DBC_MEASUREMENT_FRAME_ID, s, softloop_dbc_measurement_pack));
}

// the value the wire carries (1e-6 m steps)
float wire(float y) { return softloop_dbc_measurement_y_0_decode(softloop_dbc_measurement_y_0_encode(y)); }

void reference(uint16_t step, uint8_t pair, float a, float b) {
    softloop_dbc_reference_t s{};
    s.step = step;
    s.pair = pair;
    s.y_a = softloop_dbc_reference_y_a_encode(a);
    s.y_b = softloop_dbc_reference_y_b_encode(b);
    deliver(make(SOFTLOOP_DBC_REFERENCE_FRAME_ID, s, softloop_dbc_reference_pack));
}

float ref_x(uint32_t k) { return wire(0.02f + 0.01f * std::sin(0.3f * static_cast<float>(k))); }
float ref_z(uint32_t k) { return wire(-0.006f - 0.003f * std::sin(0.3f * static_cast<float>(k))); }

void setpoints(float p0, float p1) {
    softloop_dbc_pressure_setpoint_t s{};
    s.group = 0;
    s.setpoint_0 = softloop_dbc_pressure_setpoint_setpoint_0_encode(p0);
    s.setpoint_1 = softloop_dbc_pressure_setpoint_setpoint_1_encode(p1);
    deliver(make(SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, s, softloop_dbc_pressure_setpoint_pack));
}

template <typename T, typename Unpack>
std::vector<T> sent(uint16_t id, Unpack unpack) {
    std::vector<T> out;
    for (const auto &m : g_sent) {
        if (m.id != id) continue;
        T s{};
        EXPECT_EQ(unpack(&s, m.data, m.len), 0);
        out.push_back(s);
    }
    return out;
}

std::vector<softloop_dbc_solver_status_t> statuses() {
    return sent<softloop_dbc_solver_status_t>(SOFTLOOP_DBC_SOLVER_STATUS_FRAME_ID, softloop_dbc_solver_status_unpack);
}

std::vector<softloop_dbc_predict_input_t> inputs() {
    return sent<softloop_dbc_predict_input_t>(SOFTLOOP_DBC_PREDICT_INPUT_FRAME_ID, softloop_dbc_predict_input_unpack);
}

constexpr uint32_t kPeriod = 50;  // ms: SL_MODEL_DT_S 0.05 of the default header

class Predictive : public ::testing::Test {
protected:
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        hal_host_virtual_cycles(1);  // the real-time deadline on a clock this machine's load cannot move
        fw_init(SL_CLOCK_REALTIME);
        heartbeat();
    }
    void TearDown() override {
        hal_host_virtual_cycles(0);
        hal_host_set_link(nullptr, nullptr);
    }
    // one tick and the main loop's background work after it; the host's heartbeat every 100 ms
    // keeps the watchdog quiet
    void tick() {
        if (fw_state()->tick % 100u == 0u) heartbeat();
        fw_tick();
        fw_background();
    }
    // runs up to and including the tick that applies the next predictive step (one tick after
    // the tick that requests it)
    void to_next_step(bool with_measurement, float y0, float y1) {
        const uint32_t before = fw_state()->pred_steps;
        for (uint32_t i = 0; i < 2 * kPeriod && fw_state()->pred_steps == before; ++i) {
            if (with_measurement && i == 0) measurement(y0, y1);
            tick();
        }
        ASSERT_EQ(fw_state()->pred_steps, before + 1) << "no predictive step within two periods";
    }
    void upload(uint32_t from, uint32_t to) {
        for (uint32_t k = from; k < to; ++k) reference(static_cast<uint16_t>(k), 0, ref_x(k), ref_z(k));
    }
};

TEST(PredictiveModel, ImageHasTheDefaultModel) {
    ASSERT_TRUE(sl_deepc_available());
    EXPECT_EQ(sl_pred_n_inputs(), 1u);
    EXPECT_EQ(sl_pred_n_outputs(), 2u);
    EXPECT_EQ(sl_pred_period_ms(), kPeriod);
    EXPECT_EQ(sl_pred_model_hash(), static_cast<uint32_t>(SL_MODEL_HASH));
}

TEST_F(Predictive, ReportsItsModelAtBootAndOnTheFirstHeartbeat) {
    auto mi = sent<softloop_dbc_model_info_t>(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID, softloop_dbc_model_info_unpack);
    ASSERT_EQ(mi.size(), 2u);  // boot, then the host's first heartbeat (SetUp)
    for (const auto &m : mi) {
        EXPECT_EQ(m.kind, SOFTLOOP_DBC_MODEL_INFO_KIND_DEEPC_CHOICE);
        EXPECT_EQ(m.hash, static_cast<uint32_t>(SL_MODEL_HASH));
        EXPECT_EQ(m.nu, 1u);
        EXPECT_EQ(m.ny, 2u);
    }
    heartbeat();
    EXPECT_EQ(sent<softloop_dbc_model_info_t>(SOFTLOOP_DBC_MODEL_INFO_FRAME_ID, softloop_dbc_model_info_unpack).size(),
              2u);  // only the first heartbeat
    EXPECT_TRUE(fw_state()->pred_ok);
}

TEST_F(Predictive, TracksWithTheModelsOwnStepInLockstepWithTheWindows) {
    // the test's own DeePC workspace, fed exactly what the firmware is fed
    static sl_deepc_workspace_t ws;
    sl_deepc_settings_t st;
    sl_deepc_settings_default(&st);
    ASSERT_EQ(sl_deepc_init(&ws, &st), SL_OK);

    setpoints(30000.0f, 5000.0f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    for (int i = 0; i < 20; ++i) tick();
    upload(0, 12);
    g_sent.clear();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    ASSERT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
    EXPECT_FLOAT_EQ(fw_state()->setpoint_pa[1], 0.0f);  // a chamber the predictor does not drive vents

    float u_prev = 30000.0f;  // the set-point in force: the predictor starts from it
    uint32_t solved = 0;
    for (uint32_t k = 0; k < 30; ++k) {
        const float y0 = wire(0.01f + 1e-4f * static_cast<float>(k)), y1 = wire(-0.004f - 5e-5f * static_cast<float>(k));
        upload(k + 12, k + 13);  // one horizon and a bit ahead
        to_next_step(true, y0, y1);
        const auto ss = statuses();
        const auto ui = inputs();
        ASSERT_EQ(ss.size(), k + 1);
        ASSERT_EQ(ui.size(), k + 1);
        EXPECT_EQ(ss.back().step, k);
        EXPECT_EQ(ui.back().step, k);
        EXPECT_EQ(ui.back().index, 0u);
        // the same step by hand
        float u_want = u_prev;
        uint8_t want_status = SL_PRED_WARMUP;
        if (sl_deepc_ready(&ws)) {
            float yref[SL_DEEPC_NYREF];
            for (uint32_t i = 0; i < SL_MODEL_HORIZON; ++i) {
                yref[2 * i] = ref_x(k + i);
                yref[2 * i + 1] = ref_z(k + i);
            }
            sl_deepc_info_t di;
            ASSERT_EQ(sl_deepc_step(&ws, yref, &u_prev, &u_want, &di), SL_OK);
            want_status = static_cast<uint8_t>(di.qp.status);
            EXPECT_EQ(ss.back().iterations, di.qp.iter);
        }
        const float ym[2] = {y0, y1};
        sl_deepc_push(&ws, &u_want, ym);
        EXPECT_EQ(ss.back().status, want_status) << "step " << k;
        EXPECT_EQ(ui.back().value, u_want) << "step " << k;  // bit-identical: same code, same data
        EXPECT_EQ(fw_state()->setpoint_pa[0], u_want);
        EXPECT_EQ(ss.back().held, want_status == SL_PRED_SOLVED ? 0u : 1u);
        if (k < SL_MODEL_T_INI) EXPECT_EQ(ss.back().status, SL_PRED_WARMUP);
        solved += (ss.back().status == SL_PRED_SOLVED);
        u_prev = u_want;
        EXPECT_GE(u_want, 0.0f);
        EXPECT_LE(u_want, 100000.0f);
    }
    EXPECT_GE(solved, 20u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
    EXPECT_EQ(fw_state()->pred_status_counts[SL_PRED_WARMUP], SL_MODEL_T_INI);
}

TEST_F(Predictive, HostSetpointsDoNotOverrideThePredictorsChambers) {
    upload(0, 40);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    to_next_step(true, 0.01f, -0.004f);
    setpoints(77000.0f, 12000.0f);
    EXPECT_NE(fw_state()->setpoint_pa[0], 77000.0f);
    EXPECT_FLOAT_EQ(fw_state()->setpoint_pa[1], 12000.0f);
}

TEST_F(Predictive, MissingMeasurementsHoldTheSetpointAndLatchTheSolverFault) {
    upload(0, 30);
    setpoints(20000.0f, 0.0f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    for (uint32_t k = 0; k < 8; ++k) to_next_step(true, 0.01f, -0.004f);
    ASSERT_EQ(statuses().back().status, SL_PRED_SOLVED);
    const float held = fw_state()->setpoint_pa[0];
    g_sent.clear();
    for (uint32_t k = 0; k + 1 < SL_PREDICT_FAIL_LIMIT; ++k) {
        to_next_step(false, 0, 0);
        const auto s = statuses().back();
        EXPECT_EQ(s.status, SL_PRED_NO_MEASUREMENT);
        EXPECT_EQ(s.held, 1u);
        EXPECT_EQ(s.fail_streak, k + 1);
        EXPECT_EQ(fw_state()->setpoint_pa[0], held);
        EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
    }
    to_next_step(false, 0, 0);  // the SL_PREDICT_FAIL_LIMIT-th failure in a row
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_TRUE(fw_state()->sup.fault_bits & SL_FAULT_BIT(SL_FAULT_SOLVER));
    auto faults = sent<softloop_dbc_fault_t>(SOFTLOOP_DBC_FAULT_FRAME_ID, softloop_dbc_fault_unpack);
    ASSERT_EQ(faults.size(), 1u);
    EXPECT_EQ(faults[0].code, SOFTLOOP_DBC_FAULT_CODE_SOLVER_CHOICE);
    EXPECT_EQ(faults[0].value, SL_PRED_NO_MEASUREMENT);
    tick();
    EXPECT_FLOAT_EQ(fw_state()->command[0], -1.0f);  // FAULT vents
}

TEST_F(Predictive, AMeasurementAfterADropoutResumesControl) {
    upload(0, 30);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    for (uint32_t k = 0; k < 6; ++k) to_next_step(true, 0.01f, -0.004f);
    for (uint32_t k = 0; k + 1 < SL_PREDICT_FAIL_LIMIT; ++k) to_next_step(false, 0, 0);
    EXPECT_EQ(statuses().back().fail_streak, SL_PREDICT_FAIL_LIMIT - 1);
    to_next_step(true, 0.01f, -0.004f);  // the dropout's samples were held: the windows are finite
    EXPECT_EQ(statuses().back().status, SL_PRED_SOLVED);
    EXPECT_EQ(statuses().back().fail_streak, 0u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
}

TEST_F(Predictive, NoReferenceIsAFailureAndLeavingEmptiesTheRing) {
    upload(0, 30);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    for (uint32_t k = 0; k < 6; ++k) to_next_step(true, 0.01f, -0.004f);
    EXPECT_EQ(statuses().back().status, SL_PRED_SOLVED);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);  // nothing uploaded this time
    g_sent.clear();
    for (uint32_t k = 0; k < SL_MODEL_T_INI; ++k) to_next_step(true, 0.01f, -0.004f);
    EXPECT_EQ(statuses().back().status, SL_PRED_WARMUP);
    to_next_step(true, 0.01f, -0.004f);
    EXPECT_EQ(statuses().back().status, SL_PRED_NO_REFERENCE);
    EXPECT_EQ(statuses().back().step, SL_MODEL_T_INI);
}

TEST_F(Predictive, AShortReferenceRepeatsItsLastSample) {
    upload(0, 8);  // steps 0..7 only: the windows of steps >= 0 run past it
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    for (uint32_t k = 0; k < 8; ++k) to_next_step(true, 0.01f, -0.004f);
    EXPECT_EQ(statuses().back().status, SL_PRED_SOLVED);
    EXPECT_EQ(sl_pred_ref_short(), 8u - SL_MODEL_T_INI);
    to_next_step(true, 0.01f, -0.004f);  // step 8: its first sample is missing
    EXPECT_EQ(statuses().back().status, SL_PRED_NO_REFERENCE);
}

TEST_F(Predictive, RefusesReferencesBeyondTheOutputsOrTheRingAndEntryFromVent) {
    const uint32_t dropped = fw_state()->counters.rx_dropped;
    reference(0, 1, 0.0f, 0.0f);  // pair 1 = outputs 2 and 3: the model has 2
    EXPECT_EQ(fw_state()->counters.rx_dropped, dropped + 1);
    const uint32_t ring = sl_pred_ring_steps();
    EXPECT_EQ(ring, 32u);  // 2 (N + 2) = 24, rounded up to a power of two
    reference(static_cast<uint16_t>(ring - 1), 0, 0.0f, 0.0f);  // the farthest step it holds
    EXPECT_EQ(fw_state()->counters.rx_dropped, dropped + 1);
    reference(static_cast<uint16_t>(ring), 0, 0.0f, 0.0f);  // would overwrite step 0's slot
    EXPECT_EQ(fw_state()->counters.rx_dropped, dropped + 2);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_VENT_CHOICE);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_VENT);
}

}  // namespace

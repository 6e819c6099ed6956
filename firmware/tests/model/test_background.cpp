// The predictive step off the control tick (core/firmware.h): fw_tick() requests a step and
// applies a finished result, fw_background() solves it. In the firmware built with the default
// model header (DeePC, NU 1, NY 2, T_INI 4, N 10, dt 50 ms).
//
// The board's preemption is reproduced on the host with the host HAL's cycle hook
// (hal_host_set_cycle_hook): the QP reads hal_cycle_count() before its iterations, and the hook
// runs fw_tick() there, as the 1 kHz timer interrupt does on a board while the main loop
// solves. The deadline's clock is virtual (hal_host_virtual_cycles): it moves by what a test
// says a solve took, never by this machine's load, so every status here is deterministic. Every tick, inside a solve or not, is checked against a PID of the test's own fed the
// same set-point and measurement (bit-identical: same code, same data): the pressure loop runs
// every tick, with no tick skipped or doubled, while a step is being solved.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <vector>

#include "control/pid.h"
#include "core/firmware.h"
#include "hal/hal.h"
#include "hal/host/hal_host.h"
#include "predict/deepc.h"
#include "predict/predictor.h"
#include "softloop_dbc.h"
#include "../fw_msgs.h"

namespace {

using fwt::capture;
using fwt::deliver;
using fwt::g_sent;
using fwt::heartbeat;
using fwt::make;
using fwt::mode;

constexpr uint32_t kPeriod = 50;  // ms: SL_MODEL_DT_S 0.05 of the default header

float wire(float y) { return softloop_dbc_measurement_y_0_decode(softloop_dbc_measurement_y_0_encode(y)); }

void measurement(float y0, float y1) {
    softloop_dbc_measurement_t s{};
    s.index = 0;
    s.y_0 = softloop_dbc_measurement_y_0_encode(y0);
    s.y_1 = softloop_dbc_measurement_y_1_encode(y1);
    deliver(make(SOFTLOOP_DBC_MEASUREMENT_FRAME_ID, s, softloop_dbc_measurement_pack));
}

void reference(uint16_t step, float a, float b) {
    softloop_dbc_reference_t s{};
    s.step = step;
    s.pair = 0;
    s.y_a = softloop_dbc_reference_y_a_encode(a);
    s.y_b = softloop_dbc_reference_y_b_encode(b);
    deliver(make(SOFTLOOP_DBC_REFERENCE_FRAME_ID, s, softloop_dbc_reference_pack));
}

void setpoint0(float p0) {
    softloop_dbc_pressure_setpoint_t s{};
    s.group = 0;
    s.setpoint_0 = softloop_dbc_pressure_setpoint_setpoint_0_encode(p0);
    deliver(make(SOFTLOOP_DBC_PRESSURE_SETPOINT_FRAME_ID, s, softloop_dbc_pressure_setpoint_pack));
}

struct Step {
    uint32_t step;
    uint8_t status;
    uint8_t held;
    uint8_t fail_streak;
    float u;  // PREDICT_INPUT index 0 of the step
};

class Background : public ::testing::Test {
protected:
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        hal_host_set_cycle_hook(nullptr, nullptr);
        hal_host_virtual_cycles(1);  // the deadline's clock moves only where a test moves it
        fw_init(SL_CLOCK_REALTIME);
        heartbeat();
        const sl_params_t &p = fw_state()->params;
        const sl_pid_config_t cfg = {p.pid_kp, p.pid_ki, p.pid_kd, p.pid_d_tau_s, -1.0f, 1.0f, 1.0f / 1000.0f};
        ASSERT_EQ(sl_pid_init(&pid_, &cfg), SL_OK);
    }
    void TearDown() override {
        hal_host_set_cycle_hook(nullptr, nullptr);
        hal_host_virtual_cycles(0);
        hal_host_set_link(nullptr, nullptr);
    }

public:
    // One tick as the timer interrupt runs it, with this tick's sensor reading, then the check
    // of the pressure loop against the test's PID (fed the set-point that tick used).
    void tick() {
        const uint32_t before = fw_state()->tick;
        adc_ = adc_override_ ? adc_override_ : static_cast<uint16_t>(560u + (calls_ * 37u) % 120u);
        hal_host_set_adc(0, adc_);
        hal_host_set_adc(1, 500u);
        fw_tick();
        ++calls_;
        ASSERT_EQ(fw_state()->tick, before + 1u) << "one tick per timer interrupt";
        check_pid();
    }
    // A board's main loop with time to spare: the tick, then the background work.
    void tick_and_background() {
        if (fw_state()->tick % 100u == 0u) heartbeat();
        tick();
        fw_background();
    }
    void check_pid() {
        const sl_fw_state_t *s = fw_state();
        if (s->sup.state != SL_STATE_PRESSURE && s->sup.state != SL_STATE_PREDICTIVE) {
            return;
        }
        float sp = s->setpoint_pa[0];
        if (sp > s->params.setpoint_max_pa[0]) sp = s->params.setpoint_max_pa[0];
        float u = -1.0f;
        if (sp <= 0.0f) {
            sl_pid_reset(&pid_);
        } else {
            ASSERT_EQ(sl_pid_step(&pid_, sp, s->pressure_pa[0], &u), SL_OK);
        }
        EXPECT_EQ(s->command[0], u) << "tick " << s->tick << ": the PID did not run on this tick's data";
        ++pid_checked_;
    }

    // PRESSURE at 30 kPa, the reference uploaded, PREDICTIVE, the warm-up steps and one solved
    // step (a measurement before every step): the next step is a QP solve.
    void start() {
        setpoint0(30000.0f);
        mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
        sl_pid_reset(&pid_);  // the firmware's PIDs start fresh from IDLE
        for (int i = 0; i < 20; ++i) tick_and_background();
        for (uint16_t k = 0; k < 30; ++k) {
            reference(k, wire(0.02f + 0.01f * std::sin(0.3f * k)), wire(-0.006f - 0.003f * std::sin(0.3f * k)));
        }
        mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
        ASSERT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
        while (fw_state()->pred_steps < SL_MODEL_T_INI + 1u) {
            measure();
            to_request();
            finish();
        }
        ASSERT_EQ(steps().back().status, SL_PRED_SOLVED);
        measure();
    }
    void measure() {
        const float k = static_cast<float>(fw_state()->pred_steps);
        measurement(wire(0.01f + 1e-4f * k), wire(-0.004f - 5e-5f * k));
    }
    // ticks (with the background) until the tick that requests the next step has run; the
    // background has not run after it
    void to_request() {
        for (uint32_t i = 0; i < 2 * kPeriod && !fw_state()->pred_in_flight; ++i) {
            if (fw_state()->tick % 100u == 0u) heartbeat();
            tick();
            if (!fw_state()->pred_in_flight) fw_background();
        }
        ASSERT_TRUE(fw_state()->pred_in_flight);
    }
    // the background's solve, then the tick that applies its result
    void finish() {
        fw_background();
        tick();
        ASSERT_FALSE(fw_state()->pred_in_flight);
    }

protected:
    // SOLVER_STATUS + PREDICT_INPUT sent since SetUp, one entry per step
    std::vector<Step> steps() const {
        std::vector<Step> out;
        for (const auto &m : g_sent) {
            if (m.id == SOFTLOOP_DBC_SOLVER_STATUS_FRAME_ID) {
                softloop_dbc_solver_status_t s{};
                EXPECT_EQ(softloop_dbc_solver_status_unpack(&s, m.data, m.len), 0);
                out.push_back({s.step, s.status, s.held, s.fail_streak, NAN});
            } else if (m.id == SOFTLOOP_DBC_PREDICT_INPUT_FRAME_ID) {
                softloop_dbc_predict_input_t p{};
                EXPECT_EQ(softloop_dbc_predict_input_unpack(&p, m.data, m.len), 0);
                EXPECT_FALSE(out.empty());
                if (!out.empty()) {
                    EXPECT_EQ(p.step, out.back().step) << "PREDICT_INPUT follows its SOLVER_STATUS";
                    out.back().u = p.value;
                }
            }
        }
        return out;
    }

    sl_pid_t pid_{};
    uint32_t calls_ = 0;
    uint32_t pid_checked_ = 0;
    uint16_t adc_ = 0;
    uint16_t adc_override_ = 0;
};

// The hook: at the solver's at_call-th clock read, `ticks` timer interrupts, each followed by
// `ns` of wall time (ticks 0: only the time passes).
struct Preempt {
    Background *t;
    uint32_t at_call;
    uint32_t ticks;
    uint32_t ns;
    uint32_t ran;
    uint32_t calls;
    bool in_flight_all;  // the step stayed in flight during every preempting tick
};

class BackgroundHook : public Background {
public:
    static void hook(void *ctx) {
        auto *p = static_cast<Preempt *>(ctx);
        if (++p->calls != p->at_call) return;
        if (p->ticks == 0u) hal_host_advance_cycles(p->ns);
        while (p->ran < p->ticks) {
            p->t->tick();
            hal_host_advance_cycles(p->ns);
            ++p->ran;
            p->in_flight_all = p->in_flight_all && fw_state()->pred_in_flight;
        }
    }
    void solve_preempted(Preempt &p) {
        p.t = this;
        p.in_flight_all = true;
        hal_host_set_cycle_hook(&BackgroundHook::hook, &p);
        fw_background();
        hal_host_set_cycle_hook(nullptr, nullptr);
    }
};

TEST_F(BackgroundHook, TicksRunEveryMillisecondWhileAStepIsSolved) {
    // reference: the same sequence, the solve not preempted
    start();
    to_request();
    const uint32_t k = fw_state()->pred_steps;
    finish();
    const auto plain = steps();
    ASSERT_EQ(plain.back().step, k);
    ASSERT_EQ(plain.back().status, SL_PRED_SOLVED);

    // again, the solve preempted by 10 ticks of 1 ms (10 ms of the 25 ms budget: no deadline)
    SetUp();
    calls_ = 0;
    start();
    to_request();
    const uint32_t t_req = fw_state()->tick;
    const size_t sent_before = steps().size();
    const uint32_t checked = pid_checked_;
    Preempt p{nullptr, 1u, 10u, 1000000u, 0u, 0u, true};
    solve_preempted(p);
    EXPECT_GE(p.calls, 1u) << "the QP reads the clock";
    EXPECT_EQ(p.ran, 10u);
    EXPECT_TRUE(p.in_flight_all) << "the step was in flight during every tick of its solve";
    EXPECT_EQ(fw_state()->tick, t_req + 10u) << "10 ticks, none skipped, none doubled";
    EXPECT_EQ(pid_checked_, checked + 10u) << "the PID ran on each of them";
    EXPECT_EQ(steps().size(), sent_before) << "nothing applied during the solve";
    EXPECT_TRUE(fw_state()->pred_in_flight);
    // the result lands at the first tick after fw_background returned
    tick();
    const auto s = steps();
    ASSERT_EQ(s.size(), sent_before + 1u);
    EXPECT_EQ(s.back().step, k);
    EXPECT_EQ(s.back().status, SL_PRED_SOLVED);
    EXPECT_EQ(s.back().u, plain.back().u) << "the solve used the request's snapshot: the same u";
    EXPECT_EQ(fw_state()->setpoint_pa[0], s.back().u);
    EXPECT_FALSE(fw_state()->pred_in_flight);
    EXPECT_EQ(fw_state()->pred_deadline_missed, 0u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
}

TEST_F(BackgroundHook, AResultLaterThanOnePeriodIsDroppedNeverApplied) {
    start();
    to_request();
    const uint32_t k = fw_state()->pred_steps;
    const float held = fw_state()->setpoint_pa[0];
    const uint32_t t_req = fw_state()->tick;
    // the solve takes one period of ticks (the QP's clock does not move: it solves; too late)
    Preempt p{nullptr, 1u, kPeriod, 0u, 0u, 0u, true};
    solve_preempted(p);
    EXPECT_EQ(fw_state()->tick, t_req + kPeriod);
    auto s = steps();
    // the tick one period after the request judged step k: missed, held
    ASSERT_GE(s.size(), 1u);
    EXPECT_EQ(s.back().step, k);
    EXPECT_EQ(s.back().status, SL_PRED_DEADLINE_REACHED);
    EXPECT_EQ(s.back().held, 1u);
    EXPECT_EQ(s.back().fail_streak, 1u);
    EXPECT_EQ(s.back().u, held);
    EXPECT_EQ(fw_state()->pred_deadline_missed, 1u);
    EXPECT_TRUE(fw_state()->pred_in_flight) << "that tick requested step k + 1";
    // the late result of step k is dropped at the next tick: no second report, no set-point
    tick();
    s = steps();
    EXPECT_EQ(s.back().step, k);
    EXPECT_EQ(fw_state()->setpoint_pa[0], held);
    // step k + 1 was requested without a new measurement (none arrived during the solve)
    finish();
    s = steps();
    EXPECT_EQ(s.back().step, k + 1u);
    EXPECT_EQ(s.back().status, SL_PRED_NO_MEASUREMENT);
    EXPECT_EQ(s.back().fail_streak, 2u);
    // step k + 2 (step k's input replaced by the held one in the windows:
    // sl_pred_reject_last) solves and ends the streak
    measure();
    to_request();
    finish();
    s = steps();
    EXPECT_EQ(s.back().step, k + 2u);
    EXPECT_EQ(s.back().status, SL_PRED_SOLVED);
    EXPECT_EQ(s.back().fail_streak, 0u);
    EXPECT_EQ(fw_state()->setpoint_pa[0], s.back().u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
}

TEST_F(BackgroundHook, TheQpsCycleDeadlineIsAReportedStatusAndHoldsTheSetpoint) {
    start();
    to_request();
    const uint32_t k = fw_state()->pred_steps;
    const float held = fw_state()->setpoint_pa[0];
    // 30 ms of wall time pass after the solver's first clock read (other work preempting it):
    // over the 25 ms budget
    Preempt p{nullptr, 2u, 0u, 30000000u, 0u, 0u, true};
    solve_preempted(p);
    tick();
    const auto s = steps();
    EXPECT_EQ(s.back().step, k);
    EXPECT_EQ(s.back().status, SL_PRED_DEADLINE_REACHED);
    EXPECT_EQ(s.back().held, 1u);
    EXPECT_EQ(s.back().fail_streak, 1u);
    EXPECT_EQ(s.back().u, held);
    EXPECT_EQ(fw_state()->setpoint_pa[0], held);
    EXPECT_EQ(fw_state()->pred_deadline_missed, 0u) << "on time: the QP stopped at its budget";
}

TEST_F(BackgroundHook, AFaultDuringTheSolveDropsItsResult) {
    start();
    to_request();
    const float held = fw_state()->setpoint_pa[0];
    const size_t sent_before = steps().size();
    adc_override_ = 4000u;  // over the cap (and the sensor band): FAULT in the preempting tick
    Preempt p{nullptr, 1u, 2u, 1000000u, 0u, 0u, true};
    solve_preempted(p);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_FAULT);
    EXPECT_FALSE(fw_state()->pred_in_flight);
    tick();
    tick();
    EXPECT_EQ(steps().size(), sent_before) << "no SOLVER_STATUS / PREDICT_INPUT after the fault";
    EXPECT_EQ(fw_state()->setpoint_pa[0], held);
    EXPECT_FLOAT_EQ(fw_state()->command[0], -1.0f);  // FAULT vents
}

TEST_F(Background, LeavingPredictiveWithAStepPendingDropsIt) {
    start();
    to_request();
    const float held = fw_state()->setpoint_pa[0];
    const size_t sent_before = steps().size();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);  // PREDICTIVE -> PRESSURE: holds the set-points
    fw_background();
    for (int i = 0; i < 3; ++i) tick_and_background();
    EXPECT_EQ(steps().size(), sent_before);
    EXPECT_EQ(fw_state()->setpoint_pa[0], held);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    // a new session starts from step 0 with its own uploads
    for (uint16_t k = 0; k < 30; ++k) reference(k, 0.02f, -0.006f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    measure();
    to_request();
    finish();
    EXPECT_EQ(steps().back().step, 0u);
    EXPECT_EQ(steps().back().status, SL_PRED_WARMUP);
}

TEST_F(Background, APendingStepWaitsAndTheMainLoopsDelayIsNotTheTicks) {
    // the background does not run for 30 ticks (a main loop busy with the link): the ticks and
    // the PID go on, then the result lands at the first tick after fw_background
    start();
    to_request();
    const uint32_t t_req = fw_state()->tick;
    const size_t sent_before = steps().size();
    for (int i = 0; i < 30; ++i) {
        tick();
        EXPECT_TRUE(fw_state()->pred_in_flight);
    }
    EXPECT_EQ(steps().size(), sent_before);
    fw_background();
    EXPECT_EQ(steps().size(), sent_before) << "fw_background hands over; the tick applies";
    tick();
    EXPECT_EQ(steps().size(), sent_before + 1u);
    EXPECT_EQ(steps().back().status, SL_PRED_SOLVED);
    EXPECT_EQ(fw_state()->tick, t_req + 31u);
}

TEST(BackgroundDeadline, FollowsThePeriodAndTheClockInRealTimeAndIsOffInLockstep) {
    hal_host_set_link(nullptr, nullptr);
    fw_init(SL_CLOCK_REALTIME);
    EXPECT_EQ(hal_cycles_per_ms(), 1000000u);  // ns
    EXPECT_EQ(fw_state()->pred_max_cycles, sl_pred_deadline_cycles(hal_cycles_per_ms()));
    EXPECT_EQ(fw_state()->pred_max_cycles, kPeriod * 1000000u * SL_PRED_DEADLINE_PCT / 100u);
    EXPECT_TRUE(fw_state()->pred_ok);
    fw_init(SL_CLOCK_LOCKSTEP);
    EXPECT_EQ(fw_state()->pred_max_cycles, 0u) << "lockstep: no wall-clock deadline (deterministic)";
    EXPECT_TRUE(fw_state()->pred_ok);
    EXPECT_EQ(sl_pred_deadline_cycles(168000u), kPeriod * 168000u / 2u);  // STM32F405 at 168 MHz
}

// Lockstep: the HIL_SENSOR frame runs the tick; the step requested at tick t is solved before
// the next frame and applied at tick t + 1, whatever the wall clock.
TEST(BackgroundLockstep, AStepRequestedAtTickTIsAppliedAtTickTPlusOne) {
    g_sent.clear();
    hal_host_set_link(capture, nullptr);
    fw_init(SL_CLOCK_LOCKSTEP);
    heartbeat();
    for (uint16_t k = 0; k < 30; ++k) reference(k, 0.02f, -0.006f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    ASSERT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
    std::vector<uint32_t> request_ticks, status_ticks;
    for (uint16_t t = 1; t <= 3 * kPeriod; ++t) {
        if (t % 50u == 1u) measurement(0.01f, -0.004f);
        if (t % 100u == 0u) heartbeat();
        softloop_dbc_hil_sensor_t s{};
        s.tick = t;
        s.group = 0;
        s.last = 1;
        s.adc_0 = 600;
        s.adc_1 = 600;
        s.adc_2 = 600;
        const size_t n = g_sent.size();
        const bool in_flight_before = fw_state()->pred_in_flight;
        deliver(make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack));
        ASSERT_EQ(fw_state()->tick, t);
        if (!in_flight_before && fw_state()->pred_in_flight) request_ticks.push_back(t);
        for (size_t i = n; i < g_sent.size(); ++i) {
            if (g_sent[i].id == SOFTLOOP_DBC_SOLVER_STATUS_FRAME_ID) status_ticks.push_back(t);
        }
    }
    ASSERT_EQ(request_ticks.size(), 3u);
    ASSERT_EQ(status_ticks.size(), 3u);
    for (size_t i = 0; i < 3; ++i) {
        EXPECT_EQ(request_ticks[i], 1u + kPeriod * i);
        EXPECT_EQ(status_ticks[i], request_ticks[i] + 1u) << "applied one tick after its request";
    }
    hal_host_set_link(nullptr, nullptr);
}

}  // namespace

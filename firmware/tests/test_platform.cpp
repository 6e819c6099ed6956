// Parameters, scheduler, the host PWM timer model and slcan line handling.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "core/params.h"
#include "core/scheduler.h"
#include "hal/hal.h"
#include "hal/hil/hil_pwm.h"
#include "hal/host/hal_host.h"
#include "hal/host/link.h"

namespace {

TEST(Params, DefaultsAreConsistentAndNamed) {
    sl_params_t p;
    sl_params_default(&p);
    EXPECT_EQ(sl_params_check(&p), SL_OK);
    EXPECT_STREQ(sl_param_name(0), "N_CHAMBERS");
    EXPECT_STREQ(sl_param_name(16), "CAP_PA_0");
    EXPECT_STREQ(sl_param_name(31), "SETPOINT_MAX_PA_7");
    EXPECT_STREQ(sl_param_name(32), "ACTUATOR_KIND");
    EXPECT_STREQ(sl_param_name(SL_PARAM_COUNT - 1u), "POSITION_MAX_M_7");
    EXPECT_STREQ(sl_param_name(SL_PARAM_COUNT), "unknown");
}

TEST(Params, SetRefusesWithoutChangingAnything) {
    sl_params_t p;
    sl_params_default(&p);
    const sl_params_t before = p;
    EXPECT_EQ(sl_params_set(&p, 99, 1.0f), SL_PARAM_UNKNOWN_ID);
    EXPECT_EQ(sl_params_set(&p, 4, INFINITY), SL_PARAM_NOT_FINITE);
    EXPECT_EQ(sl_params_set(&p, 0, 9.0f), SL_PARAM_OUT_OF_RANGE);       // 9 chambers > 8
    EXPECT_EQ(sl_params_set(&p, 16, 100000.0f), SL_PARAM_OUT_OF_RANGE); // cap below setpoint_max
    EXPECT_EQ(sl_params_set(&p, 2, 0.009f), SL_PARAM_OUT_OF_RANGE);     // min pulse > period/2
    EXPECT_EQ(std::memcmp(&p, &before, sizeof p), 0);
    EXPECT_EQ(sl_params_set(&p, 0, 3.0f), SL_PARAM_OK);
    float v = 0;
    EXPECT_EQ(sl_params_get(&p, 0, &v), SL_PARAM_OK);
    EXPECT_FLOAT_EQ(v, 3.0f);
}

TEST(Params, SensorTransferMatchesTheDatasheetFormula) {
    sl_params_t p;
    sl_params_default(&p);
    // 10 % of 4095 -> 0 Pa; 90 % -> p_max
    EXPECT_NEAR(sl_params_counts_to_pa(&p, 410), (410.0 / 4095.0 - 0.1) / 0.8 * 689476.0, 0.5);
    EXPECT_NEAR(sl_params_counts_to_pa(&p, 3686), (3686.0 / 4095.0 - 0.1) / 0.8 * 689476.0, 1.0);
}

std::vector<uint32_t> g_runs_a, g_runs_b;
void job_a(uint32_t t) { g_runs_a.push_back(t); }
void job_b(uint32_t t) { g_runs_b.push_back(t); }

TEST(Scheduler, RunsJobsAtTheirPeriodAndOffset) {
    sl_job_t jobs[] = {{"a", 10, 0, job_a, 0, 0}, {"b", 100, 50, job_b, 0, 0}, {"off", 0, 0, job_a, 0, 0}};
    g_runs_a.clear();
    g_runs_b.clear();
    for (uint32_t t = 1; t <= 300; ++t) sl_sched_run(jobs, 3, t);
    EXPECT_EQ(g_runs_a.size(), 30u);
    EXPECT_EQ(g_runs_a.front(), 10u);
    EXPECT_EQ(g_runs_b, (std::vector<uint32_t>{50, 150, 250}));
    // started mid-way (tick 1234): due ticks are still those with (tick + offset) % period == 0
    sl_job_t late[] = {{"b", 100, 50, job_b, 0, 0}, {"c", 7, 3, job_a, 0, 0}};
    g_runs_a.clear();
    g_runs_b.clear();
    for (uint32_t t = 1234; t <= 1500; ++t) sl_sched_run(late, 2, t);
    EXPECT_EQ(g_runs_b, (std::vector<uint32_t>{1250, 1350, 1450}));
    for (uint32_t t : g_runs_a) EXPECT_EQ((t + 3u) % 7u, 0u);
    EXPECT_EQ(g_runs_a.size(), 38u);  // (1500 - 1234 + 1) / 7 rounded per phase
    EXPECT_EQ(sl_sched_run(nullptr, 1, 0), SL_ERR_NULL);
}

TEST(HostPwm, OpenTimePerTickFollowsTheLatchedDuty) {
    sl_pwm_t t;
    sl_pwm_init(&t);  // 10 ms period
    t.pending = 0.35f;
    // the duty latches at the next period start (t = 10 ms): first period stays closed
    uint32_t total = 0;
    for (int k = 0; k < 10; ++k) total += sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u);
    EXPECT_EQ(total, 0u);
    std::vector<uint16_t> on;
    for (int k = 10; k < 20; ++k) on.push_back(sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u));
    EXPECT_EQ(on, (std::vector<uint16_t>{1000, 1000, 1000, 500, 0, 0, 0, 0, 0, 0}));  // 3.5 ms open
    t.pending = 1.0f;
    total = 0;
    for (int k = 20; k < 30; ++k) total += sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u);
    EXPECT_EQ(total, 10000u);
}

TEST(HostPwm, PeriodShorterThanATick) {
    sl_pwm_t t;
    sl_pwm_init(&t);
    t.period_us = 250u;  // four periods per tick
    t.latched = t.pending = 0.5f;
    EXPECT_EQ(sl_pwm_on_us(&t, 0u, 1000u), 500u);
}

// The fail-safe override: the output goes to its level at once, in the middle of the period,
// and the rest of the period stays there (the old model had no override: a duty written mid-period
// waited for the next period start, 7 ms of the open inlet here).
TEST(HostPwm, ForceOverridesTheLatchedDutyMidPeriod) {
    sl_pwm_t t;
    sl_pwm_init(&t);  // 10 ms period
    t.latched = t.pending = 1.0f;
    uint32_t before = 0;
    for (int k = 0; k < 3; ++k) before += sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u);
    EXPECT_EQ(before, 3000u);
    sl_pwm_force(&t, 0.0f);  // 3 ms into the period
    uint32_t after = 0;
    for (int k = 3; k < 30; ++k) after += sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u);
    EXPECT_EQ(after, 0u);  // shut for the rest of this period and every later one
    // a new duty returns to PWM from the next period start (30 ms)
    t.pending = 0.5f;
    std::vector<uint16_t> on;
    for (int k = 30; k < 40; ++k) on.push_back(sl_pwm_on_us(&t, (uint64_t)k * 1000u, 1000u));
    EXPECT_EQ(on, (std::vector<uint16_t>{1000, 1000, 1000, 1000, 1000, 0, 0, 0, 0, 0}));
    // forced open in the closed half of a period: open at once
    EXPECT_EQ(sl_pwm_on_us(&t, 44000u, 1000u), 1000u);  // period 40..50 ms at duty 0.5
    sl_pwm_force(&t, 1.0f);
    EXPECT_EQ(sl_pwm_on_us(&t, 45000u, 1000u), 1000u);  // 0 without the override
}

TEST(HostHal, BootIdIsNeverZeroNorTheSameTwiceInARow) {
    // the emulator's boot is fw_init, which draws one per call (fw_emu's SIGUSR1 reboot too)
    uint8_t prev = hal_boot_id();
    ASSERT_NE(prev, 0u);
    for (int k = 0; k < 5000; ++k) {
        const uint8_t id = hal_boot_id();
        ASSERT_NE(id, 0u);
        ASSERT_NE(id, prev);  // a reboot always shows in BOOT_ID
        prev = id;
    }
}

TEST(Params, PwmPeriodIsBounded) {
    sl_params_t p;
    sl_params_default(&p);
    EXPECT_EQ(sl_params_set(&p, 1, 1.0f), SL_PARAM_OUT_OF_RANGE);  // PWM_PERIOD_S: 999 ms late
    EXPECT_FLOAT_EQ(p.pwm.period_s, 0.01f);
    EXPECT_EQ(sl_params_set(&p, 1, SL_PWM_PERIOD_MAX_S), SL_PARAM_OK);
    EXPECT_FLOAT_EQ(SL_PWM_PERIOD_MAX_S, 0.1f);
    EXPECT_EQ(sl_params_set(&p, 2, 0.5f * SL_PWM_PERIOD_MAX_S), SL_PARAM_OK);  // half a period
    EXPECT_EQ(sl_params_set(&p, 2, 0.06f), SL_PARAM_OUT_OF_RANGE);
}

TEST(Slcan, FormatAndParseRoundTrip) {
    sl_msg_t m{};
    m.id = 0x101;
    m.len = 3;
    m.data[0] = 0xAB;
    m.data[1] = 0x00;
    m.data[2] = 0x7F;
    char line[32];
    const size_t n = sl_slcan_format(&m, line, sizeof line);
    EXPECT_EQ(std::string(line, n), "t1013AB007F\r");
    sl_msg_t back{};
    EXPECT_EQ(sl_slcan_parse(line, n - 1, &back), SL_OK);
    EXPECT_EQ(back.id, 0x101);
    EXPECT_EQ(back.len, 3);
    EXPECT_EQ(std::memcmp(back.data, m.data, 3), 0);
}

TEST(Slcan, MalformedLinesAreRejected) {
    sl_msg_t m{};
    EXPECT_EQ(sl_slcan_parse("t01", 3, &m), SL_ERR_TRUNCATED);
    EXPECT_EQ(sl_slcan_parse("t0201Z1", 7, &m), SL_ERR_RANGE);    // non-hex data
    EXPECT_EQ(sl_slcan_parse("t0209", 5, &m), SL_ERR_OVERSIZE);   // dlc 9
    EXPECT_EQ(sl_slcan_parse("t0202001122", 11, &m), SL_ERR_OVERSIZE);  // dlc 2 with 3 data bytes
    EXPECT_EQ(sl_slcan_parse("t020200", 7, &m), SL_ERR_TRUNCATED);      // dlc 2 with 1 data byte
    EXPECT_EQ(sl_slcan_parse("t8001", 5, &m), SL_ERR_RANGE);            // id above 0x7FF
}

}  // namespace

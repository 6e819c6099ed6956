// Valve PWM driver (firmware/src/control/valve_pwm.c): every rule of valve_pwm.h.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "control/valve_pwm.h"

namespace {

sl_pwm_config_t cfg(float period, float min_pulse, float dead_band)
{
    sl_pwm_config_t c;
    c.period_s = period;
    c.min_pulse_s = min_pulse;
    c.dead_band = dead_band;
    return c;
}

// Binary-exact configuration: period 1/64 s, min pulse 1/512 s -> min-pulse duty m = 0.125,
// half of it 0.0625; dead band 1/32.
const sl_pwm_config_t kExact = cfg(0.015625f, 0.001953125f, 0.03125f);

sl_valve_duty_t cmd(const sl_pwm_config_t &c, float u)
{
    sl_valve_duty_t d{-1.0f, -1.0f};
    EXPECT_EQ(sl_pwm_command(&c, u, &d), SL_OK) << "u=" << u;
    return d;
}

float below(float x) { return std::nextafter(x, -1e9f); }
float above(float x) { return std::nextafter(x, 1e9f); }

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

}  // namespace

TEST(ValvePwm, ConfigCheckAcceptsValidAndBoundaryConfigs)
{
    sl_pwm_config_t c = cfg(0.02f, 0.002f, 0.05f);
    EXPECT_EQ(sl_pwm_config_check(&c), SL_OK);
    c = cfg(0.02f, 0.0f, 0.0f);  // no min pulse, no dead band
    EXPECT_EQ(sl_pwm_config_check(&c), SL_OK);
    c = cfg(0.02f, 0.01f, below(1.0f));  // min pulse exactly period/2, dead band just below 1
    EXPECT_EQ(sl_pwm_config_check(&c), SL_OK);
}

TEST(ValvePwm, ConfigCheckRejectsBadConfigs)
{
    EXPECT_EQ(sl_pwm_config_check(nullptr), SL_ERR_NULL);
    sl_pwm_config_t bad_range[] = {
        cfg(0.0f, 0.0f, 0.0f),          // period 0
        cfg(-0.02f, 0.0f, 0.0f),        // period < 0
        cfg(0.02f, -0.001f, 0.0f),      // min pulse < 0
        cfg(0.02f, above(0.01f), 0.0f), // min pulse > period/2
        cfg(0.02f, 0.002f, -0.01f),     // dead band < 0
        cfg(0.02f, 0.002f, 1.0f),       // dead band == 1
        cfg(0.02f, 0.002f, 2.0f),       // dead band > 1
    };
    for (const auto &c : bad_range) {
        EXPECT_EQ(sl_pwm_config_check(&c), SL_ERR_RANGE)
            << c.period_s << " " << c.min_pulse_s << " " << c.dead_band;
    }
    sl_pwm_config_t bad_nf[] = {cfg(kNaN, 0.0f, 0.0f), cfg(kInf, 0.0f, 0.0f),
                                cfg(0.02f, kNaN, 0.0f), cfg(0.02f, 0.0f, kNaN),
                                cfg(0.02f, 0.0f, -kInf)};
    for (const auto &c : bad_nf) {
        EXPECT_EQ(sl_pwm_config_check(&c), SL_ERR_NONFINITE);
    }
}

TEST(ValvePwm, CommandWithBadConfigOrNullReturnsErrorAndClosesValves)
{
    sl_valve_duty_t d{0.5f, 0.5f};
    sl_pwm_config_t bad = cfg(0.02f, 0.002f, 1.5f);
    EXPECT_EQ(sl_pwm_command(&bad, 0.5f, &d), SL_ERR_RANGE);
    EXPECT_EQ(d.inlet, 0.0f);
    EXPECT_EQ(d.exhaust, 0.0f);
    d = {0.5f, 0.5f};
    EXPECT_EQ(sl_pwm_command(nullptr, 0.5f, &d), SL_ERR_NULL);
    EXPECT_EQ(d.inlet, 0.0f);
    EXPECT_EQ(d.exhaust, 0.0f);
    EXPECT_EQ(sl_pwm_command(&kExact, 0.5f, nullptr), SL_ERR_NULL);
}

TEST(ValvePwm, SignSelectsValveAndDutyIsMagnitude)
{
    sl_valve_duty_t d = cmd(kExact, 0.5f);
    EXPECT_EQ(d.inlet, 0.5f);
    EXPECT_EQ(d.exhaust, 0.0f);
    d = cmd(kExact, -0.5f);
    EXPECT_EQ(d.inlet, 0.0f);
    EXPECT_EQ(d.exhaust, 0.5f);
    d = cmd(kExact, 0.3f);
    EXPECT_EQ(d.inlet, 0.3f);  // not rescaled over the dead band
    d = cmd(kExact, -0.7f);
    EXPECT_EQ(d.exhaust, 0.7f);
}

TEST(ValvePwm, DeadBandBoundary)
{
    // No min pulse, so only the dead band acts.
    const sl_pwm_config_t c = cfg(0.02f, 0.0f, 0.25f);
    for (float s : {1.0f, -1.0f}) {
        sl_valve_duty_t d = cmd(c, s * below(0.25f));  // just inside the band
        EXPECT_EQ(d.inlet, 0.0f);
        EXPECT_EQ(d.exhaust, 0.0f);
        d = cmd(c, s * 0.25f);  // exactly at the dead band: active
        EXPECT_EQ(s > 0 ? d.inlet : d.exhaust, 0.25f);
        EXPECT_EQ(s > 0 ? d.exhaust : d.inlet, 0.0f);
        d = cmd(c, s * 0.1f);
        EXPECT_EQ(d.inlet + d.exhaust, 0.0f);
    }
    sl_valve_duty_t d = cmd(c, 0.0f);
    EXPECT_EQ(d.inlet + d.exhaust, 0.0f);
    d = cmd(c, -0.0f);
    EXPECT_EQ(d.inlet + d.exhaust, 0.0f);
    // Zero dead band: zero command is still both closed, a tiny command passes.
    const sl_pwm_config_t z = cfg(0.02f, 0.0f, 0.0f);
    d = cmd(z, 0.0f);
    EXPECT_EQ(d.inlet + d.exhaust, 0.0f);
    d = cmd(z, 1e-6f);
    EXPECT_EQ(d.inlet, 1e-6f);
}

TEST(ValvePwm, MinOnPulseRounding)
{
    // m = 0.125: on-time below m/2 -> 0, from m/2 up to m -> m, from m on unchanged.
    for (float s : {1.0f, -1.0f}) {
        auto duty = [&](float u) {
            sl_valve_duty_t d = cmd(kExact, s * u);
            EXPECT_EQ(s > 0 ? d.exhaust : d.inlet, 0.0f);
            return s > 0 ? d.inlet : d.exhaust;
        };
        EXPECT_EQ(duty(0.04f), 0.0f);            // outside dead band, below half a pulse
        EXPECT_EQ(duty(below(0.0625f)), 0.0f);   // just below half-way
        EXPECT_EQ(duty(0.0625f), 0.125f);        // exactly half-way rounds up
        EXPECT_EQ(duty(0.1f), 0.125f);
        EXPECT_EQ(duty(below(0.125f)), 0.125f);
        EXPECT_EQ(duty(0.125f), 0.125f);         // exactly one min pulse
        EXPECT_EQ(duty(above(0.125f)), above(0.125f));
        EXPECT_EQ(duty(0.2f), 0.2f);
    }
}

TEST(ValvePwm, MinOffPulseRounding)
{
    // Off-time 1-d: below m/2 -> fully open, from m/2 up to m -> exactly m off.
    for (float s : {1.0f, -1.0f}) {
        auto duty = [&](float u) {
            sl_valve_duty_t d = cmd(kExact, s * u);
            EXPECT_EQ(s > 0 ? d.exhaust : d.inlet, 0.0f);
            return s > 0 ? d.inlet : d.exhaust;
        };
        EXPECT_EQ(duty(0.8f), 0.8f);
        EXPECT_EQ(duty(0.875f), 0.875f);         // off-time exactly one min pulse
        EXPECT_EQ(duty(above(0.875f)), 0.875f);
        EXPECT_EQ(duty(0.9f), 0.875f);
        EXPECT_EQ(duty(0.9375f), 0.875f);        // off-time exactly half-way rounds up
        EXPECT_EQ(duty(above(0.9375f)), 1.0f);   // off-time below half a pulse: fully open
        EXPECT_EQ(duty(0.99f), 1.0f);
        EXPECT_EQ(duty(1.0f), 1.0f);
    }
}

TEST(ValvePwm, MinPulseEqualToHalfPeriod)
{
    // m = 0.5: every duty becomes 0, 0.5 or 1.
    const sl_pwm_config_t c = cfg(0.02f, 0.01f, 0.0f);
    EXPECT_EQ(cmd(c, 0.2f).inlet, 0.0f);
    EXPECT_EQ(cmd(c, 0.25f).inlet, 0.5f);
    EXPECT_EQ(cmd(c, 0.5f).inlet, 0.5f);
    EXPECT_EQ(cmd(c, 0.75f).inlet, 0.5f);
    EXPECT_EQ(cmd(c, 0.8f).inlet, 1.0f);
}

TEST(ValvePwm, CommandsBeyondUnitAreClamped)
{
    for (float u : {1.0f, above(1.0f), 1.5f, 1e30f, std::numeric_limits<float>::max()}) {
        sl_valve_duty_t d = cmd(kExact, u);
        EXPECT_EQ(d.inlet, 1.0f);
        EXPECT_EQ(d.exhaust, 0.0f);
        d = cmd(kExact, -u);
        EXPECT_EQ(d.inlet, 0.0f);
        EXPECT_EQ(d.exhaust, 1.0f);
    }
}

TEST(ValvePwm, NonFiniteCommandClosesBothValves)
{
    for (float u : {kNaN, -kNaN, kInf, -kInf}) {
        sl_valve_duty_t d{0.5f, 0.5f};
        EXPECT_EQ(sl_pwm_command(&kExact, u, &d), SL_ERR_NONFINITE);
        EXPECT_EQ(d.inlet, 0.0f);
        EXPECT_EQ(d.exhaust, 0.0f);
    }
}

TEST(ValvePwm, NeverBothOpenAndPulsesRespectMinimumOverSweep)
{
    const sl_pwm_config_t cfgs[] = {kExact, cfg(0.02f, 0.002f, 0.05f), cfg(0.01f, 0.005f, 0.0f),
                                    cfg(0.05f, 0.0f, 0.1f)};
    for (const auto &c : cfgs) {
        const double period = c.period_s, minp = c.min_pulse_s;
        for (int i = 0; i <= 24000; ++i) {
            float u = -1.2f + 2.4f * static_cast<float>(i) / 24000.0f;
            sl_valve_duty_t d = cmd(c, u);
            ASSERT_TRUE(d.inlet == 0.0f || d.exhaust == 0.0f) << "both open at u=" << u;
            ASSERT_GE(d.inlet, 0.0f);
            ASSERT_LE(d.inlet, 1.0f);
            ASSERT_GE(d.exhaust, 0.0f);
            ASSERT_LE(d.exhaust, 1.0f);
            if (u > 0.0f) {
                ASSERT_EQ(d.exhaust, 0.0f);
            }
            if (u < 0.0f) {
                ASSERT_EQ(d.inlet, 0.0f);
            }
            if (std::fabs(u) < c.dead_band) {
                ASSERT_EQ(d.inlet + d.exhaust, 0.0f);
            }
            const double duty = d.inlet + d.exhaust;
            const double on = duty * period, off = (1.0 - duty) * period;
            const double tol = 1e-6 * period;  // float32 rounding of the duty
            ASSERT_TRUE(on == 0.0 || on >= minp - tol) << "on-time " << on << " at u=" << u;
            ASSERT_TRUE(off <= tol || off >= minp - tol) << "off-time " << off << " at u=" << u;
            // The rounding moves the duty by at most one min pulse.
            double mag = std::min(1.0, std::fabs(static_cast<double>(u)));
            if (mag >= c.dead_band) {
                ASSERT_LE(std::fabs(duty - mag), minp / period + 1e-6);
            }
        }
    }
}

namespace {

// The command as valve_pwm.c computed it before sl_pwm_prepare (float comparisons, the minimum
// pulse's duty divided at use): the prepared command must give the same bits.
sl_valve_duty_t reference_command(const sl_pwm_config_t &c, float u)
{
    sl_valve_duty_t out{0.0f, 0.0f};
    float mag = std::fabs(u);
    if (mag > 1.0f) mag = 1.0f;
    if (mag < c.dead_band || mag == 0.0f) return out;
    float duty = mag;
    if (c.min_pulse_s > 0.0f) {
        const float on_s = duty * c.period_s;
        const float off_s = c.period_s - on_s;
        const float half_s = 0.5f * c.min_pulse_s;
        if (on_s < c.min_pulse_s) {
            duty = on_s < half_s ? 0.0f : c.min_pulse_s / c.period_s;
        } else if (off_s < c.min_pulse_s) {
            duty = off_s < half_s ? 1.0f : 1.0f - c.min_pulse_s / c.period_s;
        }
    }
    (u > 0.0f ? out.inlet : out.exhaust) = duty;
    return out;
}

bool same_bits(float a, float b) { return std::memcmp(&a, &b, sizeof a) == 0; }

}  // namespace

TEST(ValvePwm, PreparedCommandGivesTheSameBitsAsTheCheckedOne)
{
    const sl_pwm_config_t cfgs[] = {
        kExact, cfg(0.01f, 0.001f, 0.02f), cfg(0.01f, 0.0f, 0.0f), cfg(0.01f, -0.0f, -0.0f),
        cfg(0.001f, 0.0005f, 0.0f), cfg(0.1f, 0.05f, 0.98f), cfg(0.0123f, 0.00037f, 0.5f),
    };
    for (const sl_pwm_config_t &c : cfgs) {
        sl_pwm_prepared_t p;
        ASSERT_EQ(sl_pwm_prepare(&c, &p), SL_OK);
        // a sweep, the boundaries of every rule and their float neighbours, zeros and the clamp
        std::vector<float> us = {0.0f, -0.0f, 1.0f, -1.0f, 1e30f, -1e30f, 1e-40f, -1e-40f};
        const float marks[] = {c.dead_band, c.min_pulse_s / c.period_s, 0.5f * c.min_pulse_s / c.period_s,
                               1.0f - c.min_pulse_s / c.period_s, 1.0f - 0.5f * c.min_pulse_s / c.period_s};
        for (float m : marks) {
            for (float x : {below(below(m)), below(m), m, above(m), above(above(m))}) {
                us.push_back(x);
                us.push_back(-x);
            }
        }
        for (int i = 0; i <= 20000; ++i) {
            us.push_back(-1.1f + 2.2f * static_cast<float>(i) / 20000.0f);
        }
        for (float u : us) {
            sl_valve_duty_t d{-1.0f, -1.0f}, e{-1.0f, -1.0f};
            ASSERT_EQ(sl_pwm_command_prepared(&p, u, &d), SL_OK) << "u=" << u;
            ASSERT_EQ(sl_pwm_command(&c, u, &e), SL_OK) << "u=" << u;
            const sl_valve_duty_t r = reference_command(c, u);
            ASSERT_TRUE(same_bits(d.inlet, r.inlet) && same_bits(d.exhaust, r.exhaust))
                << "u=" << u << " prepared " << d.inlet << "/" << d.exhaust << " reference " << r.inlet << "/"
                << r.exhaust;
            ASSERT_TRUE(same_bits(e.inlet, r.inlet) && same_bits(e.exhaust, r.exhaust)) << "u=" << u;
        }
        sl_valve_duty_t d{-1.0f, -1.0f};
        EXPECT_EQ(sl_pwm_command_prepared(&p, kNaN, &d), SL_ERR_NONFINITE);
        EXPECT_TRUE(d.inlet == 0.0f && d.exhaust == 0.0f);
        EXPECT_EQ(sl_pwm_command_prepared(&p, -kInf, &d), SL_ERR_NONFINITE);
    }
    sl_pwm_prepared_t p;
    sl_valve_duty_t d{-1.0f, -1.0f};
    const sl_pwm_config_t bad = cfg(0.01f, 0.006f, 0.0f);  // min pulse over half the period
    EXPECT_EQ(sl_pwm_prepare(&bad, &p), SL_ERR_RANGE);
    EXPECT_EQ(sl_pwm_prepare(nullptr, &p), SL_ERR_NULL);
    EXPECT_EQ(sl_pwm_prepare(&kExact, nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_pwm_command_prepared(nullptr, 0.5f, &d), SL_ERR_NULL);
    EXPECT_TRUE(d.inlet == 0.0f && d.exhaust == 0.0f);
    ASSERT_EQ(sl_pwm_prepare(&kExact, &p), SL_OK);
    EXPECT_EQ(sl_pwm_command_prepared(&p, 0.5f, nullptr), SL_ERR_NULL);
}

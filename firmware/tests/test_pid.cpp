// Pressure PID (firmware/src/control/pid.c): gains, derivative on measurement with filter,
// anti-windup, limits, non-finite rejection, and a closed loop against an Eigen plant.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <unsupported/Eigen/MatrixFunctions>

#include <cmath>
#include <cstring>
#include <limits>
#include <random>

#include "control/pid.h"

namespace {

sl_pid_config_t make_cfg(float kp, float ki, float kd, float tau = 0.0f, float out_min = -1.0f,
                         float out_max = 1.0f, float dt = 0.001f)
{
    sl_pid_config_t c;
    c.kp = kp;
    c.ki = ki;
    c.kd = kd;
    c.d_filter_tau_s = tau;
    c.out_min = out_min;
    c.out_max = out_max;
    c.dt_s = dt;
    return c;
}

float step(sl_pid_t &pid, float sp, float meas)
{
    float u = 12345.0f;
    EXPECT_EQ(sl_pid_step(&pid, sp, meas, &u), SL_OK);
    return u;
}

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

}  // namespace

TEST(Pid, InitRejectsNullArguments)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(1.0f, 0.0f, 0.0f);
    EXPECT_EQ(sl_pid_init(nullptr, &c), SL_ERR_NULL);
    EXPECT_EQ(sl_pid_init(&pid, nullptr), SL_ERR_NULL);
}

TEST(Pid, InitRejectsNonFiniteFields)
{
    float sl_pid_config_t::*fields[] = {&sl_pid_config_t::kp,      &sl_pid_config_t::ki,
                                        &sl_pid_config_t::kd,      &sl_pid_config_t::d_filter_tau_s,
                                        &sl_pid_config_t::out_min, &sl_pid_config_t::out_max,
                                        &sl_pid_config_t::dt_s};
    for (auto f : fields) {
        for (float bad : {kNaN, kInf, -kInf}) {
            sl_pid_config_t c = make_cfg(1.0f, 1.0f, 1.0f, 0.01f);
            c.*f = bad;
            sl_pid_t pid;
            std::memset(&pid, 0xA5, sizeof pid);
            sl_pid_t before;  // the same bytes, padding included (a struct copy need not copy it)
            std::memset(&before, 0xA5, sizeof before);
            EXPECT_EQ(sl_pid_init(&pid, &c), SL_ERR_NONFINITE);
            EXPECT_EQ(std::memcmp(&pid, &before, sizeof pid), 0) << "pid written on error";
        }
    }
}

TEST(Pid, InitRejectsOutOfRangeConfig)
{
    struct Case {
        sl_pid_config_t c;
        const char *what;
    } cases[] = {
        {make_cfg(1, 1, 1, 0.01f, -1, 1, 0.0f), "dt = 0"},
        {make_cfg(1, 1, 1, 0.01f, -1, 1, -0.001f), "dt < 0"},
        {make_cfg(1, 1, 1, -0.001f), "tau < 0"},
        {make_cfg(-1, 1, 1), "kp < 0"},
        {make_cfg(1, -1, 1), "ki < 0"},
        {make_cfg(1, 1, -1), "kd < 0"},
        {make_cfg(1, 1, 1, 0.0f, 1.0f, 1.0f), "out_min == out_max"},
        {make_cfg(1, 1, 1, 0.0f, 1.0f, -1.0f), "out_min > out_max"},
    };
    for (const auto &k : cases) {
        sl_pid_t pid;
        EXPECT_EQ(sl_pid_init(&pid, &k.c), SL_ERR_RANGE) << k.what;
    }
    // Boundary values that are allowed: tau = 0, all gains 0.
    sl_pid_t pid;
    sl_pid_config_t ok = make_cfg(0, 0, 0, 0.0f);
    EXPECT_EQ(sl_pid_init(&pid, &ok), SL_OK);
}

TEST(Pid, InitResetsStateAndStoresConfig)
{
    sl_pid_t pid;
    std::memset(&pid, 0x5A, sizeof pid);
    sl_pid_config_t c = make_cfg(0.5f, 0.25f, 0.125f, 0.02f, -0.5f, 2.0f, 0.004f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    EXPECT_EQ(pid.integ, 0.0f);
    EXPECT_EQ(pid.d_filt, 0.0f);
    EXPECT_EQ(pid.prev_meas, 0.0f);
    EXPECT_FALSE(pid.primed);
    EXPECT_EQ(pid.cfg.kp, 0.5f);
    EXPECT_EQ(pid.cfg.ki, 0.25f);
    EXPECT_EQ(pid.cfg.kd, 0.125f);
    EXPECT_EQ(pid.cfg.d_filter_tau_s, 0.02f);
    EXPECT_EQ(pid.cfg.out_min, -0.5f);
    EXPECT_EQ(pid.cfg.out_max, 2.0f);
    EXPECT_EQ(pid.cfg.dt_s, 0.004f);
}

TEST(Pid, ProportionalOnlyOutputIsKpTimesError)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(0.002f, 0.0f, 0.0f, 0.0f, -10.0f, 10.0f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    const float sps[] = {1000.0f, 0.0f, 2500.0f, -300.0f, 40000.0f};
    const float ys[] = {0.0f, 1500.0f, 2000.0f, 200.0f, 39000.0f};
    for (int i = 0; i < 5; ++i) {
        float e = sps[i] - ys[i];
        EXPECT_FLOAT_EQ(step(pid, sps[i], ys[i]), 0.002f * e) << "i=" << i;
    }
    // Saturates at the limits.
    EXPECT_FLOAT_EQ(step(pid, 10000.0f, 0.0f), 10.0f);
    EXPECT_FLOAT_EQ(step(pid, -10000.0f, 0.0f), -10.0f);
}

TEST(Pid, IntegratorAccumulatesKiTimesErrorTimesDt)
{
    sl_pid_t pid;
    const float ki = 0.5f, dt = 0.002f, e = 10.0f;
    sl_pid_config_t c = make_cfg(0.0f, ki, 0.0f, 0.0f, -1.0f, 1.0f, dt);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    for (int k = 1; k <= 50; ++k) {
        float u = step(pid, e, 0.0f);
        // ki*e*dt = 0.01 per step; the output of step k includes step k's increment.
        EXPECT_NEAR(u, 0.01 * k, 1e-6) << "k=" << k;
        EXPECT_NEAR(pid.integ, 0.01 * k, 1e-6);
    }
    // Negative error integrates back down at the same rate.
    for (int k = 1; k <= 20; ++k) {
        EXPECT_NEAR(step(pid, -e, 0.0f), 0.5 - 0.01 * k, 1e-6);
    }
}

TEST(Pid, NoDerivativeKickOnSetpointStep)
{
    sl_pid_t pid;
    const float kp = 1e-3f;
    sl_pid_config_t c = make_cfg(kp, 0.0f, 0.5f, 0.01f, -100.0f, 100.0f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    const float y = 100.0f;
    for (int k = 0; k < 10; ++k) {
        EXPECT_FLOAT_EQ(step(pid, y, y), 0.0f);
    }
    // Set-point jumps by 4900 Pa with the measurement constant: a derivative on the error would
    // add kd*4900/(tau+dt) = 222727 (clamped to 100); derivative on measurement adds nothing.
    for (int k = 0; k < 10; ++k) {
        EXPECT_FLOAT_EQ(step(pid, 5000.0f, y), kp * 4900.0f) << "k=" << k;
        EXPECT_EQ(pid.d_filt, 0.0f);
    }
}

TEST(Pid, UnfilteredDerivativeIsBackwardDifferenceOfMeasurement)
{
    sl_pid_t pid;
    const float kd = 0.5f, dt = 0.001f, slope = 1000.0f;  // Pa/s
    sl_pid_config_t c = make_cfg(0.0f, 0.0f, kd, 0.0f, -1e6f, 1e6f, dt);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    EXPECT_FLOAT_EQ(step(pid, 0.0f, 0.0f), 0.0f);  // first sample: no derivative
    for (int k = 1; k <= 5; ++k) {
        float y = slope * dt * static_cast<float>(k);
        EXPECT_NEAR(step(pid, 0.0f, y), -kd * slope, 1e-3 * kd * slope) << "k=" << k;
    }
}

TEST(Pid, FilteredDerivativeRampResponseHasTimeConstantTau)
{
    sl_pid_t pid;
    const double kd = 0.5, tau = 0.05, dt = 0.001, slope = 1000.0;  // y ramps at 1000 Pa/s
    sl_pid_config_t c = make_cfg(0.0f, 0.0f, (float)kd, (float)tau, -1e6f, 1e6f, (float)dt);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    const double d_inf = -kd * slope;  // derivative on measurement: D -> -kd * dy/dt
    EXPECT_FLOAT_EQ(step(pid, 0.0f, 0.0f), 0.0f);  // primes
    const int n_tau = static_cast<int>(std::lround(tau / dt));  // 50 steps = one tau
    float u = 0.0f;
    for (int k = 1; k <= 10 * n_tau; ++k) {
        u = step(pid, 0.0f, static_cast<float>(slope * dt * k));
        // Exact discrete response of the backward-Euler filter.
        double frac_discrete = 1.0 - std::pow(tau / (tau + dt), k);
        EXPECT_NEAR(u / d_inf, frac_discrete, 1e-4) << "k=" << k;
        if (k == n_tau) {
            // Continuous first-order response after one tau: 1 - exp(-1) = 0.632. Tolerance 0.01
            // covers the backward-Euler discretisation error, O(dt/(2 tau)) = 0.01.
            EXPECT_NEAR(u / d_inf, 1.0 - std::exp(-1.0), 0.01);
        }
    }
    // After ten time constants the term has converged to -kd*slope (within 1e-3 relative).
    EXPECT_NEAR(u / d_inf, 1.0, 1e-3);
}

namespace {
struct WindupRun {
    float u_during;          // output at the end of the saturation phase
    float integ_during;      // integrator at the end of the saturation phase
    float u_first_after;     // output on the first step after the error changed sign
    int steps_to_leave;      // steps after the sign change until |u| leaves the limit
};

// Holds error e_sat for n_sat steps, then error e_after; all with kd = 0.
WindupRun run_windup(sl_pid_t &pid, float e_sat, int n_sat, float e_after, float limit)
{
    WindupRun r{};
    for (int k = 0; k < n_sat; ++k) {
        r.u_during = step(pid, e_sat, 0.0f);
    }
    r.integ_during = pid.integ;
    r.steps_to_leave = -1;
    for (int k = 1; k <= 100000; ++k) {
        float u = step(pid, e_after, 0.0f);
        if (k == 1) {
            r.u_first_after = u;
        }
        if (u != limit) {
            r.steps_to_leave = k;
            break;
        }
    }
    return r;
}

// Naive PID (unbounded integrator, only the output clamped), double precision.
int naive_steps_to_leave(double kp, double ki, double dt, double lo, double hi, double e_sat,
                         int n_sat, double e_after)
{
    double integ = 0.0;
    for (int k = 0; k < n_sat; ++k) {
        integ += ki * e_sat * dt;
    }
    double limit = (e_sat > 0) ? hi : lo;
    for (int k = 1; k <= 1000000; ++k) {
        integ += ki * e_after * dt;
        double u = std::min(hi, std::max(lo, kp * e_after + integ));
        if (u != limit) {
            return k;
        }
    }
    return -1;
}
}  // namespace

TEST(Pid, AntiWindupLeavesPositiveSaturationOnFirstStepAfterSignChange)
{
    const float kp = 1e-4f, ki = 1e-3f, dt = 0.001f;
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(kp, ki, 0.0f, 0.0f, -1.0f, 1.0f, dt);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    // e = 2000 Pa for 5 s: P = 0.2, the integrator adds 0.002/step and reaches the limit in
    // 400 steps, then stops; a naive one would reach 10.
    WindupRun r = run_windup(pid, 2000.0f, 5000, -200.0f, 1.0f);
    EXPECT_FLOAT_EQ(r.u_during, 1.0f);
    EXPECT_NEAR(r.integ_during, 1.0f - kp * 2000.0f, 1e-5);  // I stopped at out_max - P = 0.8
    // First step with e = -200: u = 0.8 - 0.02 - 0.0002.
    EXPECT_NEAR(r.u_first_after, 0.8f - 0.02f - 0.0002f, 1e-5);
    EXPECT_EQ(r.steps_to_leave, 1);

    int naive = naive_steps_to_leave(kp, ki, dt, -1.0, 1.0, 2000.0, 5000, -200.0);
    // Naive integrator: (10 - 0.02 - 1) / 0.0002 ~ 44900 steps (~45 s) stuck at the limit.
    EXPECT_GT(naive, 40000);
    EXPECT_GT(naive, 1000 * r.steps_to_leave);
}

TEST(Pid, AntiWindupLeavesNegativeSaturationWithAsymmetricLimits)
{
    const float kp = 1e-4f, ki = 1e-3f, dt = 0.001f;
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(kp, ki, 0.0f, 0.0f, -0.5f, 1.0f, dt);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    WindupRun r = run_windup(pid, -2000.0f, 5000, 100.0f, -0.5f);
    EXPECT_FLOAT_EQ(r.u_during, -0.5f);
    EXPECT_NEAR(r.integ_during, -0.5f + kp * 2000.0f, 1e-5);  // out_min - P = -0.3
    EXPECT_NEAR(r.u_first_after, -0.3f + 0.01f + 0.0001f, 1e-5);
    EXPECT_EQ(r.steps_to_leave, 1);
    int naive = naive_steps_to_leave(kp, ki, dt, -0.5, 1.0, -2000.0, 5000, 100.0);
    EXPECT_GT(naive, 1000 * r.steps_to_leave);
}

TEST(Pid, AntiWindupFreezesIntegratorWhenProportionalAloneSaturates)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(1e-3f, 1e-3f, 0.0f, 0.0f, -1.0f, 1.0f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    for (int k = 0; k < 1000; ++k) {
        EXPECT_FLOAT_EQ(step(pid, 5000.0f, 0.0f), 1.0f);  // P = 5 alone saturates
    }
    EXPECT_EQ(pid.integ, 0.0f);
    EXPECT_NEAR(step(pid, -100.0f, 0.0f), -0.1f - 1e-4f, 1e-6);
}

TEST(Pid, OutputAlwaysWithinLimits)
{
    sl_pid_t pid;
    const float lo = -0.3f, hi = 0.7f;
    sl_pid_config_t c = make_cfg(2e-4f, 5e-3f, 1e-5f, 0.002f, lo, hi);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    std::mt19937 rng(1234);
    std::uniform_real_distribution<float> dist(-20000.0f, 20000.0f);
    int n_hi = 0, n_lo = 0, n_in = 0;
    for (int k = 0; k < 20000; ++k) {
        float sp = dist(rng), y = dist(rng);
        float u = step(pid, sp, y);
        ASSERT_GE(u, lo);
        ASSERT_LE(u, hi);
        n_hi += (u == hi);
        n_lo += (u == lo);
        n_in += (u > lo && u < hi);
        ASSERT_GE(pid.integ, lo);  // I alone never integrates past the output range
        ASSERT_LE(pid.integ, hi);
    }
    // The sequence exercises both limits and the interior.
    EXPECT_GT(n_hi, 100);
    EXPECT_GT(n_lo, 100);
    EXPECT_GT(n_in, 100);
}

// Field by field and bit for bit (sl_pid_t has padding after `primed`, which a struct copy need
// not carry: a bytewise memcmp would read those undefined bytes).
static void expect_same_state(const sl_pid_t &a, const sl_pid_t &b)
{
    auto same = [](float x, float y) { return std::memcmp(&x, &y, sizeof x) == 0; };
    EXPECT_TRUE(same(a.cfg.kp, b.cfg.kp) && same(a.cfg.ki, b.cfg.ki) && same(a.cfg.kd, b.cfg.kd));
    EXPECT_TRUE(same(a.cfg.d_filter_tau_s, b.cfg.d_filter_tau_s) && same(a.cfg.out_min, b.cfg.out_min) &&
                same(a.cfg.out_max, b.cfg.out_max) && same(a.cfg.dt_s, b.cfg.dt_s));
    EXPECT_TRUE(same(a.integ, b.integ));
    EXPECT_TRUE(same(a.prev_meas, b.prev_meas));
    EXPECT_TRUE(same(a.d_filt, b.d_filt));
    EXPECT_EQ(a.primed, b.primed);
    EXPECT_TRUE(same(a.d_gain_a, b.d_gain_a) && same(a.d_gain_b, b.d_gain_b));
}

TEST(Pid, NonFiniteInputsRejectedWithStateUntouched)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(1e-3f, 1e-2f, 1e-4f, 0.01f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    for (int k = 0; k < 20; ++k) {
        step(pid, 300.0f, 10.0f * static_cast<float>(k));
    }
    const sl_pid_t before = pid;
    ASSERT_TRUE(before.primed);
    ASSERT_NE(before.integ, 0.0f);
    ASSERT_NE(before.d_filt, 0.0f);
    const float bad[][2] = {{kNaN, 0.0f}, {0.0f, kNaN}, {kInf, 0.0f}, {0.0f, -kInf},
                            {kNaN, kInf}, {3e38f, -3e38f} /* finite, but e overflows */};
    for (const auto &b : bad) {
        float u = 42.0f;
        EXPECT_EQ(sl_pid_step(&pid, b[0], b[1], &u), SL_ERR_NONFINITE);
        EXPECT_EQ(u, 0.0f);
        expect_same_state(pid, before);
    }
    // The controller continues from where it was.
    sl_pid_t copy = before;
    float u1 = step(pid, 300.0f, 200.0f);
    float u2 = step(copy, 300.0f, 200.0f);
    EXPECT_EQ(u1, u2);
}

TEST(Pid, NullArgumentsRejected)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(1.0f, 0.0f, 0.0f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    float u = 7.0f;
    EXPECT_EQ(sl_pid_step(nullptr, 1.0f, 0.0f, &u), SL_ERR_NULL);
    EXPECT_EQ(u, 0.0f);
    EXPECT_EQ(sl_pid_step(&pid, 1.0f, 0.0f, nullptr), SL_ERR_NULL);
    EXPECT_FALSE(pid.primed);
    sl_pid_reset(nullptr);  // must not crash
}

TEST(Pid, ResetClearsMemoryKeepsConfig)
{
    sl_pid_t pid;
    sl_pid_config_t c = make_cfg(0.0f, 1e-2f, 0.1f, 0.0f, -100.0f, 100.0f);
    ASSERT_EQ(sl_pid_init(&pid, &c), SL_OK);
    for (int k = 0; k < 10; ++k) {
        step(pid, 100.0f, static_cast<float>(k));
    }
    ASSERT_NE(pid.integ, 0.0f);
    sl_pid_reset(&pid);
    EXPECT_EQ(pid.integ, 0.0f);
    EXPECT_EQ(pid.d_filt, 0.0f);
    EXPECT_FALSE(pid.primed);
    EXPECT_EQ(pid.cfg.ki, 1e-2f);
    // First step after reset: no derivative from the old measurement, only ki*e*dt.
    EXPECT_NEAR(step(pid, 100.0f, 50.0f), 1e-2 * 50.0 * 1e-3, 1e-7);
}

// Closed loop: chamber pressure p with time constant T and gain K (u = 1 -> K Pa), a constant
// leak, and a first-order pressure sensor. Continuous model, discretised exactly (zero-order
// hold) with Eigen's matrix exponential; simulated in double. The PID runs in float32.
namespace {
struct Plant {
    Eigen::Matrix2d A;
    Eigen::Vector2d B;  // input
    Eigen::Vector2d E;  // constant leak disturbance
    Eigen::RowVector2d C;
};

Plant make_plant(double K, double T, double Ts, double leak_pa_s, double dt)
{
    Eigen::Matrix<double, 4, 4> M = Eigen::Matrix<double, 4, 4>::Zero();
    M(0, 0) = -1.0 / T;
    M(1, 0) = 1.0 / Ts;
    M(1, 1) = -1.0 / Ts;
    M(0, 2) = K / T;
    M(0, 3) = -leak_pa_s;
    Eigen::Matrix<double, 4, 4> Md = (M * dt).exp();
    Plant p;
    p.A = Md.block<2, 2>(0, 0);
    p.B = Md.block<2, 1>(0, 2);
    p.E = Md.block<2, 1>(0, 3);
    p.C << 0.0, 1.0;  // the sensor state is measured
    return p;
}
}  // namespace

TEST(Pid, ClosedLoopFirstOrderPlantSettlesWithZeroSteadyStateError)
{
    const double K = 100e3, T = 0.2, Ts = 0.005, leak = 20e3, dt = 0.001, sp = 40e3;
    Plant plant = make_plant(K, T, Ts, leak, dt);
    // Sanity of the discretisation: A(0,0) = exp(-dt/T).
    ASSERT_NEAR(plant.A(0, 0), std::exp(-dt / T), 1e-12);

    float u_last = 0.0f;
    auto simulate = [&](const sl_pid_config_t &cfg, int n, double *max_y, double *tail_err) {
        sl_pid_t pid;
        EXPECT_EQ(sl_pid_init(&pid, &cfg), SL_OK);
        Eigen::Vector2d x = Eigen::Vector2d::Zero();
        *max_y = 0.0;
        *tail_err = 0.0;
        for (int k = 0; k < n; ++k) {
            double y = plant.C * x;
            float u = 0.0f;
            EXPECT_EQ(sl_pid_step(&pid, static_cast<float>(sp), static_cast<float>(y), &u), SL_OK);
            x = plant.A * x + plant.B * static_cast<double>(u) + plant.E;
            u_last = u;
            *max_y = std::max(*max_y, y);
            if (k >= n - 500) {
                *tail_err = std::max(*tail_err, std::fabs(sp - y));
            }
        }
        return x;
    };

    const int n = 4000;  // 4 s
    double max_y = 0.0, tail_err = 0.0;
    sl_pid_config_t pid_cfg = make_cfg(5e-5f, 2.5e-4f, 1e-7f, 0.01f, -1.0f, 1.0f, (float)dt);
    Eigen::Vector2d x = simulate(pid_cfg, n, &max_y, &tail_err);
    // Zero steady-state error despite the leak: within 1 Pa over the last 0.5 s (float32 PID,
    // integrator resolution ~0.1 Pa at this operating point).
    EXPECT_LT(tail_err, 1.0);
    EXPECT_NEAR(x(0), sp, 1.0);
    EXPECT_LT(max_y, 1.2 * sp);  // bounded overshoot
    // Steady-state input equals the analytic (sp + leak*T)/K = 0.44 (-p/T + K u/T - leak = 0).
    EXPECT_NEAR(u_last, (sp + leak * T) / K, 1e-4);

    // Reference: P-only leaves the analytic steady-state error of the same plant,
    // p = (K kp sp - leak T) / (1 + K kp) = 32666.7 Pa, confirming the plant model.
    sl_pid_config_t p_cfg = make_cfg(5e-5f, 0.0f, 0.0f, 0.0f, -1.0f, 1.0f, (float)dt);
    double max_y_p = 0.0, tail_err_p = 0.0;
    Eigen::Vector2d xp = simulate(p_cfg, n, &max_y_p, &tail_err_p);
    const double kKp = 5e-5;
    double p_ss = (K * kKp * sp - leak * T) / (1.0 + K * kKp);
    EXPECT_NEAR(xp(0), p_ss, 0.01 * (sp - p_ss));
    EXPECT_GT(sp - xp(0), 5000.0);
}

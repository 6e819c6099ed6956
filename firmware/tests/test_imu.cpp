// IMU samples (core/imu.c; HIL_IMU in, IMU_TELEMETRY out through core/firmware.c): pairing of
// the accelerometer and gyro halves by their counter, the saturation, lost-sample and stale
// checks, and the firmware forwarding each complete sample at once, in the DBC's layout, without
// touching the pressure loop (no fault, no state change).
#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

#include "core/firmware.h"
#include "core/imu.h"
#include "hal/host/hal_host.h"
#include "softloop_dbc.h"
#include "fw_msgs.h"

namespace {

using fwt::capture;
using fwt::deliver;
using fwt::g_sent;
using fwt::make;

const int16_t kA[3] = { 120, -340, 8192 };  // ~ +1 g on z (4 g full scale: 8192 counts/g)
const int16_t kG[3] = { -15, 7, 260 };

// ------------------------------------------------------------------ the module alone

TEST(ImuBank, PairsHalvesOfOneCounterInEitherOrder) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    bool done = true;
    ASSERT_EQ(sl_imu_put(&b, 1, SL_IMU_GYRO, 9, kG, 100, &done), SL_OK);
    EXPECT_FALSE(done);
    ASSERT_EQ(sl_imu_put(&b, 1, SL_IMU_ACCEL, 9, kA, 101, &done), SL_OK);
    ASSERT_TRUE(done);
    const sl_imu_sample_t &s = b.slot[1].last;
    EXPECT_EQ(s.counter, 9u);
    EXPECT_EQ(s.status, SL_IMU_OK);
    EXPECT_EQ(s.tick, 101u);
    for (int i = 0; i < 3; ++i) {
        EXPECT_EQ(s.accel[i], kA[i]);
        EXPECT_EQ(s.gyro[i], kG[i]);
    }
    EXPECT_EQ(b.samples, 1u);
    EXPECT_EQ(b.seen_mask, 0x2u);
    EXPECT_EQ(b.unpaired, 0u);
}

TEST(ImuBank, DropsAHalfWhosePartnerNeverCame) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    bool done = false;
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 3, kA, 0, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_GYRO, 4, kG, 0, &done), SL_OK);  // counter 3's gyro lost
    EXPECT_FALSE(done);
    EXPECT_EQ(b.unpaired, 1u);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_GYRO, 4, kG, 0, &done), SL_OK);  // the same half twice
    EXPECT_FALSE(done);
    EXPECT_EQ(b.unpaired, 2u);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 4, kA, 0, &done), SL_OK);
    EXPECT_TRUE(done);
    EXPECT_EQ(b.samples, 1u);
}

TEST(ImuBank, CountsLostSamplesAcrossTheCounterWrap) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    bool done = false;
    const uint8_t counters[] = { 254, 255, 2, 3 };  // 0 and 1 lost, across the wrap
    for (uint8_t c : counters) {
        ASSERT_EQ(sl_imu_put(&b, 2, SL_IMU_ACCEL, c, kA, 0, &done), SL_OK);
        ASSERT_EQ(sl_imu_put(&b, 2, SL_IMU_GYRO, c, kG, 0, &done), SL_OK);
        ASSERT_TRUE(done);
    }
    EXPECT_EQ(b.samples, 4u);
    EXPECT_EQ(b.lost, 2u);
}

TEST(ImuBank, MarksASampleAtTheInt16LimitSaturated) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    bool done = false;
    const int16_t clipped[3] = { 0, INT16_MIN, 5 };
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 1, kA, 0, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_GYRO, 1, clipped, 0, &done), SL_OK);
    ASSERT_TRUE(done);
    EXPECT_EQ(b.slot[0].last.status, SL_IMU_SATURATED);
    EXPECT_EQ(b.saturated, 1u);
    const int16_t top[3] = { INT16_MAX, 0, 0 };
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 2, top, 0, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_GYRO, 2, kG, 0, &done), SL_OK);
    EXPECT_EQ(b.slot[0].last.status, SL_IMU_SATURATED);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 3, kA, 0, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 0, SL_IMU_GYRO, 3, kG, 0, &done), SL_OK);
    EXPECT_EQ(b.slot[0].last.status, SL_IMU_OK);  // in range again
    EXPECT_EQ(b.saturated, 2u);
}

TEST(ImuBank, GoesStaleOnceAfterTheTimeoutAndFreshOnTheNextSample) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    EXPECT_EQ(sl_imu_check_stale(&b, 1000000u, 50u), 0u);  // no IMU ever: nothing stale
    bool done = false;
    ASSERT_EQ(sl_imu_put(&b, 3, SL_IMU_ACCEL, 0, kA, 100, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 3, SL_IMU_GYRO, 0, kG, 100, &done), SL_OK);
    EXPECT_EQ(sl_imu_check_stale(&b, 150u, 50u), 0u);      // exactly the timeout: not yet
    EXPECT_EQ(sl_imu_check_stale(&b, 151u, 50u), 0x8u);
    EXPECT_EQ(b.slot[3].last.status, SL_IMU_STALE);
    EXPECT_EQ(sl_imu_check_stale(&b, 400u, 50u), 0u);      // reported once
    EXPECT_EQ(b.stale_events, 1u);
    ASSERT_EQ(sl_imu_put(&b, 3, SL_IMU_ACCEL, 1, kA, 410, &done), SL_OK);
    ASSERT_EQ(sl_imu_put(&b, 3, SL_IMU_GYRO, 1, kG, 410, &done), SL_OK);
    EXPECT_EQ(b.slot[3].last.status, SL_IMU_OK);
    EXPECT_EQ(sl_imu_check_stale(&b, 461u, 50u), 0x8u);
    EXPECT_EQ(b.stale_events, 2u);
}

TEST(ImuBank, RefusesBadArguments) {
    sl_imu_bank_t b;
    sl_imu_init(&b);
    bool done = false;
    EXPECT_EQ(sl_imu_put(&b, SL_MAX_IMUS, SL_IMU_ACCEL, 0, kA, 0, &done), SL_ERR_RANGE);
    EXPECT_EQ(sl_imu_put(&b, 0, 2, 0, kA, 0, &done), SL_ERR_RANGE);
    EXPECT_EQ(sl_imu_put(nullptr, 0, SL_IMU_ACCEL, 0, kA, 0, &done), SL_ERR_NULL);
    EXPECT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 0, nullptr, 0, &done), SL_ERR_NULL);
    EXPECT_EQ(sl_imu_put(&b, 0, SL_IMU_ACCEL, 0, kA, 0, nullptr), SL_ERR_NULL);
    EXPECT_EQ(b.samples, 0u);
    EXPECT_EQ(b.seen_mask, 0u);
    EXPECT_EQ(sl_imu_check_stale(nullptr, 0u, 50u), 0u);
}

// ------------------------------------------------------------------ through the firmware

sl_msg_t hil_imu(uint8_t imu, uint8_t kind, uint8_t counter, const int16_t v[3]) {
    softloop_dbc_hil_imu_t s{};
    s.kind = kind;
    s.imu = imu;
    s.counter = counter;
    if (kind == 0) {
        s.accel_x = v[0]; s.accel_y = v[1]; s.accel_z = v[2];
    } else {
        s.gyro_x = v[0]; s.gyro_y = v[1]; s.gyro_z = v[2];
    }
    return make(SOFTLOOP_DBC_HIL_IMU_FRAME_ID, s, softloop_dbc_hil_imu_pack);
}

sl_msg_t hil_sensor(uint16_t tick) {
    softloop_dbc_hil_sensor_t s{};
    s.tick = tick;
    s.group = 0;
    s.last = 1;
    s.adc_0 = 410;  // 0 Pa on the default sensor
    s.adc_1 = 410;
    return make(SOFTLOOP_DBC_HIL_SENSOR_FRAME_ID, s, softloop_dbc_hil_sensor_pack);
}

std::vector<softloop_dbc_imu_telemetry_t> imu_telemetry() {
    std::vector<softloop_dbc_imu_telemetry_t> out;
    for (const auto &m : g_sent) {
        if (m.id != SOFTLOOP_DBC_IMU_TELEMETRY_FRAME_ID) continue;
        EXPECT_EQ(m.len, SOFTLOOP_DBC_IMU_TELEMETRY_LENGTH);
        softloop_dbc_imu_telemetry_t t{};
        EXPECT_EQ(softloop_dbc_imu_telemetry_unpack(&t, m.data, m.len), 0);
        out.push_back(t);
    }
    return out;
}

class ImuFirmware : public ::testing::Test {
protected:
    void SetUp() override {
        g_sent.clear();
        hal_host_set_link(capture, nullptr);
        fw_init(SL_CLOCK_LOCKSTEP);
        g_sent.clear();
    }
    void TearDown() override { hal_host_set_link(nullptr, nullptr); }
    uint16_t tick_ = 0;
};

TEST_F(ImuFirmware, ForwardsEachCompleteSampleAtOnceInTheDbcLayout) {
    deliver(hil_imu(1, 0, 42, kA));
    EXPECT_TRUE(imu_telemetry().empty());  // half a sample: nothing yet
    deliver(hil_imu(1, 1, 42, kG));
    const auto t = imu_telemetry();
    ASSERT_EQ(t.size(), 2u);
    EXPECT_EQ(t[0].kind, 0u);
    EXPECT_EQ(t[1].kind, 1u);
    for (const auto &f : t) {
        EXPECT_EQ(f.imu, 1u);
        EXPECT_EQ(f.counter, 42u);
        EXPECT_EQ(f.status, SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_OK_CHOICE);
    }
    EXPECT_EQ(t[0].accel_x, kA[0]);
    EXPECT_EQ(t[0].accel_y, kA[1]);
    EXPECT_EQ(t[0].accel_z, kA[2]);
    EXPECT_EQ(t[1].gyro_x, kG[0]);
    EXPECT_EQ(t[1].gyro_y, kG[1]);
    EXPECT_EQ(t[1].gyro_z, kG[2]);
    // the physical values are the DBC's scale times the counts
    EXPECT_NEAR(softloop_dbc_imu_telemetry_accel_z_decode(t[0].accel_z), 9.80665f, 1e-4f);
    EXPECT_EQ(fw_imu()->samples, 1u);
    EXPECT_EQ(fw_state()->counters.rx_ok, 2u);
    EXPECT_EQ(fw_state()->counters.rx_dropped, 0u);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);  // the pressure loop does not see it
    EXPECT_EQ(fw_state()->sup.fault_bits, 0u);
}

TEST_F(ImuFirmware, EveryIndexTheDbcCarriesIsKeptAndAShortFrameIsDropped) {
    // the DBC's 2-bit IMU signal carries 0..3 = SL_MAX_IMUS: every index it can carry is kept
    static_assert(SL_MAX_IMUS == 4u, "IMU signal range");
    sl_msg_t m = hil_imu(3, 0, 1, kA);
    deliver(m);
    EXPECT_EQ(fw_state()->counters.rx_dropped, 0u);
    // a frame of the wrong length is refused before dispatch
    m.len = 7;
    deliver(m);
    EXPECT_EQ(fw_state()->counters.rx_dropped, 1u);
}

TEST_F(ImuFirmware, AStaleImuIsReportedOnceWithItsLastSample) {
    deliver(hil_imu(0, 0, 7, kA));
    deliver(hil_imu(0, 1, 7, kG));
    g_sent.clear();
    // lockstep ticks with no more IMU samples: past SL_IMU_STALE_MS the telemetry job reports it
    for (unsigned k = 0; k < SL_IMU_STALE_MS + 40u; ++k) {
        deliver(hil_sensor(++tick_));
    }
    auto t = imu_telemetry();
    ASSERT_EQ(t.size(), 2u);
    for (const auto &f : t) {
        EXPECT_EQ(f.status, SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_STALE_CHOICE);
        EXPECT_EQ(f.counter, 7u);
        EXPECT_EQ(f.imu, 0u);
    }
    EXPECT_EQ(t[0].accel_z, kA[2]);
    g_sent.clear();
    for (unsigned k = 0; k < 200u; ++k) {
        deliver(hil_sensor(++tick_));
    }
    EXPECT_TRUE(imu_telemetry().empty());  // once
    deliver(hil_imu(0, 0, 8, kA));
    deliver(hil_imu(0, 1, 8, kG));
    t = imu_telemetry();
    ASSERT_EQ(t.size(), 2u);
    EXPECT_EQ(t[0].status, SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_OK_CHOICE);
    EXPECT_EQ(fw_state()->sup.fault_bits, 0u);
}

TEST_F(ImuFirmware, ASaturatedSampleIsForwardedMarked) {
    const int16_t clipped[3] = { INT16_MAX, 0, 0 };
    deliver(hil_imu(2, 0, 1, clipped));
    deliver(hil_imu(2, 1, 1, kG));
    const auto t = imu_telemetry();
    ASSERT_EQ(t.size(), 2u);
    EXPECT_EQ(t[0].status, SOFTLOOP_DBC_IMU_TELEMETRY_STATUS_SATURATED_CHOICE);
    EXPECT_EQ(t[0].accel_x, INT16_MAX);
    EXPECT_EQ(fw_imu()->saturated, 1u);
}

}  // namespace

// Safety supervisor (firmware/src/core/supervisor.c): the whole transition table, latching,
// every safety check with its boundaries, actions, name tables.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "core/supervisor.h"

namespace {

constexpr uint8_t kNoChamber = 0xFF;
constexpr int kRefused = -1;

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

// Expected next state for every (state, event); kRefused = SL_ERR_STATE. Written out from the
// specification, independently of the firmware's table.
const int kExpected[SL_STATE_COUNT][SL_EV_COUNT] = {
    //                BOOT_DONE        CMD_IDLE         CMD_VENT         CMD_PRESSURE         CMD_CLEAR            FAULT            CMD_PREDICTIVE
    /* BOOT     */ {SL_STATE_IDLE,  kRefused,        kRefused,        kRefused,            kRefused,            SL_STATE_FAULT,  kRefused},
    /* IDLE     */ {kRefused,       SL_STATE_IDLE,   SL_STATE_VENT,   SL_STATE_PRESSURE,   SL_STATE_IDLE,       SL_STATE_FAULT,  SL_STATE_PREDICTIVE},
    /* PRESSURE */ {kRefused,       SL_STATE_IDLE,   SL_STATE_VENT,   SL_STATE_PRESSURE,   SL_STATE_PRESSURE,   SL_STATE_FAULT,  SL_STATE_PREDICTIVE},
    /* VENT     */ {kRefused,       SL_STATE_IDLE,   SL_STATE_VENT,   SL_STATE_PRESSURE,   SL_STATE_VENT,       SL_STATE_FAULT,  kRefused},
    /* FAULT    */ {kRefused,       kRefused,        kRefused,        kRefused,            SL_STATE_IDLE,       SL_STATE_FAULT,  kRefused},
    /* PREDICT. */ {kRefused,       SL_STATE_IDLE,   SL_STATE_VENT,   SL_STATE_PRESSURE,   SL_STATE_PREDICTIVE, SL_STATE_FAULT,  SL_STATE_PREDICTIVE},
};

// Brings a fresh supervisor into state s through legitimate events/faults only.
sl_supervisor_t in_state(sl_state_t s)
{
    sl_supervisor_t sup;
    sl_sup_init(&sup);
    switch (s) {
    case SL_STATE_BOOT:
        break;
    case SL_STATE_IDLE:
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
        break;
    case SL_STATE_PRESSURE:
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_OK);
        break;
    case SL_STATE_VENT:
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_VENT), SL_OK);
        break;
    case SL_STATE_FAULT:
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
        EXPECT_TRUE(sl_sup_raise(&sup, SL_FAULT_OVERPRESSURE, 1, 50000));
        break;
    case SL_STATE_PREDICTIVE:
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PREDICTIVE), SL_OK);
        break;
    default:
        ADD_FAILURE() << "bad state";
    }
    EXPECT_EQ(sup.state, s);
    return sup;
}

sl_safety_config_t safety_cfg()
{
    sl_safety_config_t c;
    std::memset(&c, 0, sizeof c);
    for (unsigned i = 0; i < SL_MAX_CHAMBERS; ++i) {
        c.cap_pa[i] = 60000.0f + 1000.0f * static_cast<float>(i);
    }
    c.adc_min = 100;
    c.adc_max = 3900;
    c.heartbeat_timeout_ms = 500;
    c.n_chambers = 3;
    return c;
}

sl_safety_inputs_t good_inputs()
{
    sl_safety_inputs_t in;
    std::memset(&in, 0, sizeof in);
    for (unsigned i = 0; i < SL_MAX_CHAMBERS; ++i) {
        in.pressure_pa[i] = 20000.0f;
        in.adc[i] = 2000;
    }
    in.ms_since_heartbeat = 10;
    in.heartbeat_seen = true;
    return in;
}

sl_supervisor_t running()
{
    sl_supervisor_t sup = in_state(SL_STATE_PRESSURE);
    return sup;
}

}  // namespace

TEST(Supervisor, InitState)
{
    sl_supervisor_t sup;
    std::memset(&sup, 0xA5, sizeof sup);
    sl_sup_init(&sup);
    EXPECT_EQ(sup.state, SL_STATE_BOOT);
    EXPECT_EQ(sup.fault_bits, 0u);
    EXPECT_EQ(sup.last_fault, SL_FAULT_NONE);
    EXPECT_EQ(sup.last_chamber, kNoChamber);
    EXPECT_EQ(sup.last_value, 0);
    EXPECT_EQ(sup.fault_count, 0u);
    EXPECT_EQ(sup.rejected_events, 0u);
    sl_sup_init(nullptr);  // must not crash
}

TEST(Supervisor, EveryStateEventPairMatchesExpectedTable)
{
    int checked = 0;
    for (int s = 0; s < SL_STATE_COUNT; ++s) {
        for (int e = 0; e < SL_EV_COUNT; ++e) {
            sl_supervisor_t sup = in_state(static_cast<sl_state_t>(s));
            const uint16_t bits_before = sup.fault_bits;
            const uint16_t rej_before = sup.rejected_events;
            sl_err_t err = sl_sup_event(&sup, static_cast<sl_event_t>(e));
            const int want = kExpected[s][e];
            SCOPED_TRACE(std::string(sl_state_name(static_cast<sl_state_t>(s))) + " + " +
                         sl_event_name(static_cast<sl_event_t>(e)));
            if (want == kRefused) {
                EXPECT_EQ(err, SL_ERR_STATE);
                EXPECT_EQ(sup.state, s);
                EXPECT_EQ(sup.rejected_events, rej_before + 1);
                EXPECT_EQ(sup.fault_bits, bits_before);
            } else {
                EXPECT_EQ(err, SL_OK);
                EXPECT_EQ(sup.state, want);
                EXPECT_EQ(sup.rejected_events, rej_before);
                if (e == SL_EV_CMD_CLEAR) {
                    EXPECT_EQ(sup.fault_bits, 0u);
                } else {
                    EXPECT_EQ(sup.fault_bits, bits_before);
                }
            }
            ++checked;
        }
    }
    EXPECT_EQ(checked, 6 * 7);  // every (state, event) pair, PREDICTIVE included
}

TEST(Supervisor, EventRejectsNullInvalidEventAndCorruptState)
{
    EXPECT_EQ(sl_sup_event(nullptr, SL_EV_CMD_IDLE), SL_ERR_NULL);
    sl_supervisor_t sup = in_state(SL_STATE_IDLE);
    EXPECT_EQ(sl_sup_event(&sup, static_cast<sl_event_t>(SL_EV_COUNT)), SL_ERR_RANGE);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
    EXPECT_EQ(sup.rejected_events, 1u);
    // A corrupted state value fails safe into FAULT.
    sup.state = static_cast<sl_state_t>(7);
    EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_ERR_STATE);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
}

TEST(Supervisor, RejectedEventsSaturate)
{
    sl_supervisor_t sup;
    sl_sup_init(&sup);
    sup.rejected_events = 0xFFFE;
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_ERR_STATE);  // refused in BOOT
    EXPECT_EQ(sup.rejected_events, 0xFFFF);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_ERR_STATE);
    EXPECT_EQ(sup.rejected_events, 0xFFFF);
}

TEST(Supervisor, ActionOfEachState)
{
    const sl_action_t want[SL_STATE_COUNT] = {SL_ACT_HOLD, SL_ACT_HOLD, SL_ACT_PID, SL_ACT_VENT,
                                              SL_ACT_VENT, SL_ACT_PID};
    for (int s = 0; s < SL_STATE_COUNT; ++s) {
        sl_supervisor_t sup = in_state(static_cast<sl_state_t>(s));
        EXPECT_EQ(sl_sup_action(&sup), want[s]) << sl_state_name(static_cast<sl_state_t>(s));
    }
    EXPECT_EQ(sl_sup_action(nullptr), SL_ACT_VENT);
}

TEST(Supervisor, RaiseLatchesRecordsAndEntersFault)
{
    sl_supervisor_t sup = running();
    EXPECT_TRUE(sl_sup_raise(&sup, SL_FAULT_SENSOR_RANGE, 2, 4095));
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
    EXPECT_EQ(sup.fault_bits, 1u << 2);
    EXPECT_EQ(sup.last_fault, SL_FAULT_SENSOR_RANGE);
    EXPECT_EQ(sup.last_chamber, 2u);
    EXPECT_EQ(sup.last_value, 4095);
    EXPECT_EQ(sup.fault_count, 1u);
    // Same bit again: not new, record and count unchanged.
    EXPECT_FALSE(sl_sup_raise(&sup, SL_FAULT_SENSOR_RANGE, 0, 5));
    EXPECT_EQ(sup.last_chamber, 2u);
    EXPECT_EQ(sup.last_value, 4095);
    EXPECT_EQ(sup.fault_count, 1u);
    // A second, different fault latches too.
    EXPECT_TRUE(sl_sup_raise(&sup, SL_FAULT_HIL_SEQUENCE, kNoChamber, 17));
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE) | SL_FAULT_BIT(SL_FAULT_HIL_SEQUENCE));
    EXPECT_EQ(sup.last_fault, SL_FAULT_HIL_SEQUENCE);
    EXPECT_EQ(sup.fault_count, 2u);
}

TEST(Supervisor, RaiseIgnoresNullAndInvalidCodes)
{
    EXPECT_FALSE(sl_sup_raise(nullptr, SL_FAULT_OVERPRESSURE, 0, 0));
    sl_supervisor_t sup = running();
    const sl_supervisor_t before = sup;
    EXPECT_FALSE(sl_sup_raise(&sup, SL_FAULT_NONE, 0, 0));
    EXPECT_FALSE(sl_sup_raise(&sup, SL_FAULT_COUNT, 0, 0));
    EXPECT_EQ(std::memcmp(&sup, &before, sizeof sup), 0);
}

TEST(Supervisor, FaultCountSaturates)
{
    sl_supervisor_t sup = running();
    for (int k = 0; k < 300; ++k) {
        ASSERT_TRUE(sl_sup_raise(&sup, SL_FAULT_OVERPRESSURE, 0, k));
        ASSERT_EQ(sl_sup_event(&sup, SL_EV_CMD_CLEAR), SL_OK);
        ASSERT_EQ(sup.fault_count, static_cast<uint8_t>(std::min(k + 1, 255)));
    }
    EXPECT_EQ(sup.fault_count, 255u);
}

TEST(Supervisor, LatchedFaultStaysUntilClear)
{
    sl_supervisor_t sup = running();
    sl_safety_config_t cfg = safety_cfg();
    sl_safety_inputs_t in = good_inputs();
    in.pressure_pa[1] = 70000.0f;  // cap[1] = 61000
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    in = good_inputs();  // the condition is gone
    for (int k = 0; k < 100; ++k) {
        ASSERT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    }
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
    EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);
    // Mode commands do not leave FAULT.
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_ERR_STATE);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_IDLE), SL_ERR_STATE);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
    // CLEAR does.
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_CLEAR), SL_OK);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
    EXPECT_EQ(sup.fault_bits, 0u);
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
    // The record of the last fault survives the clear.
    EXPECT_EQ(sup.last_fault, SL_FAULT_OVERPRESSURE);
    EXPECT_EQ(sup.last_chamber, 1u);
    EXPECT_EQ(sup.last_value, 70000);
}

TEST(Supervisor, ClearWhileConditionPersistsRelatchesAtNextCheck)
{
    sl_supervisor_t sup = running();
    sl_safety_config_t cfg = safety_cfg();
    sl_safety_inputs_t in = good_inputs();
    in.adc[0] = 50;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_CLEAR), SL_OK);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
    EXPECT_EQ(sup.fault_bits, 0u);
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);  // newly latched again
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
    EXPECT_EQ(sup.fault_count, 2u);
}

TEST(Supervisor, PressureCapBoundary)
{
    sl_safety_config_t cfg = safety_cfg();
    for (unsigned ch = 0; ch < cfg.n_chambers; ++ch) {
        sl_supervisor_t sup = running();
        sl_safety_inputs_t in = good_inputs();
        in.pressure_pa[ch] = cfg.cap_pa[ch];  // exactly at the cap: allowed
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
        EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
        in.pressure_pa[ch] = std::nextafter(cfg.cap_pa[ch], 1e9f);
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
        EXPECT_EQ(sup.state, SL_STATE_FAULT);
        EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
        EXPECT_EQ(sup.last_fault, SL_FAULT_OVERPRESSURE);
        EXPECT_EQ(sup.last_chamber, ch);
        EXPECT_EQ(sup.last_value, static_cast<int32_t>(cfg.cap_pa[ch]));  // rounded Pa
    }
}

TEST(Supervisor, OverpressureValueIsRoundedPascal)
{
    sl_safety_config_t cfg = safety_cfg();
    struct {
        float p;
        int32_t want;
    } cases[] = {{61234.4f, 61234}, {61234.6f, 61235}, {1e12f, INT32_MAX}};
    for (const auto &c : cases) {
        sl_supervisor_t sup = running();
        sl_safety_inputs_t in = good_inputs();
        in.pressure_pa[0] = c.p;
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
        EXPECT_EQ(sup.last_value, c.want) << c.p;
    }
    // A negative cap (vacuum chamber) rounds negative values too.
    cfg.cap_pa[0] = -30000.0f;
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    in.pressure_pa[0] = -29999.5f;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.last_value, -30000);  // half away from zero
}

TEST(Supervisor, NanCapTripsInsteadOfDisablingTheCap)
{
    sl_safety_config_t cfg = safety_cfg();
    cfg.cap_pa[2] = kNaN;
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.last_fault, SL_FAULT_OVERPRESSURE);
    EXPECT_EQ(sup.last_chamber, 2u);
}

TEST(Supervisor, SensorRangeLowAndHighBoundaries)
{
    sl_safety_config_t cfg = safety_cfg();
    const struct {
        uint16_t counts;
        bool trips;
    } cases[] = {{0, true},    {99, true},    {100, false}, {101, false},
                 {3899, false}, {3900, false}, {3901, true}, {65535, true}};
    for (const auto &c : cases) {
        sl_supervisor_t sup = running();
        sl_safety_inputs_t in = good_inputs();
        in.adc[2] = c.counts;
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), c.trips ? 1 : 0) << c.counts;
        if (c.trips) {
            EXPECT_EQ(sup.state, SL_STATE_FAULT);
            EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
            EXPECT_EQ(sup.last_chamber, 2u);
            EXPECT_EQ(sup.last_value, c.counts);
        } else {
            EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
            EXPECT_EQ(sup.fault_bits, 0u);
        }
    }
}

TEST(Supervisor, NonFinitePressure)
{
    sl_safety_config_t cfg = safety_cfg();
    const struct {
        float p;
        int32_t value;
    } cases[] = {{kNaN, 0}, {kInf, 1}, {-kInf, -1}};
    for (const auto &c : cases) {
        sl_supervisor_t sup = running();
        sl_safety_inputs_t in = good_inputs();
        in.pressure_pa[1] = c.p;
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);  // NONFINITE only, not also OVERPRESSURE
        EXPECT_EQ(sup.state, SL_STATE_FAULT);
        EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_NONFINITE));
        EXPECT_EQ(sup.last_fault, SL_FAULT_NONFINITE);
        EXPECT_EQ(sup.last_chamber, 1u);
        EXPECT_EQ(sup.last_value, c.value);
    }
}

TEST(Supervisor, WatchdogArmedOnlyAfterFirstHeartbeat)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    in.heartbeat_seen = false;
    in.ms_since_heartbeat = 4000000000u;  // long silence, but never heard the host
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
    in.heartbeat_seen = true;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.last_fault, SL_FAULT_HEARTBEAT_LOST);
    EXPECT_EQ(sup.last_value, INT32_MAX);  // ms saturated into int32
}

TEST(Supervisor, WatchdogBoundary)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    in.ms_since_heartbeat = cfg.heartbeat_timeout_ms;  // == timeout: not yet
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
    in.ms_since_heartbeat = cfg.heartbeat_timeout_ms + 1;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST));
    EXPECT_EQ(sup.last_chamber, kNoChamber);
    EXPECT_EQ(sup.last_value, 501);
    EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);  // silence -> vent
}

TEST(Supervisor, CheckCountsOnlyNewlyLatchedFaults)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    in.adc[0] = 4000;               // range
    in.pressure_pa[1] = 99999.0f;   // cap
    in.pressure_pa[2] = 99999.0f;   // cap again, same bit
    in.ms_since_heartbeat = 1000;   // watchdog
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 3);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE) |
                                  SL_FAULT_BIT(SL_FAULT_OVERPRESSURE) |
                                  SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST));
    EXPECT_EQ(sup.fault_count, 3u);
    EXPECT_EQ(sup.last_fault, SL_FAULT_HEARTBEAT_LOST);  // the last check in the order
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);         // all already latched
    EXPECT_EQ(sup.fault_count, 3u);
    // A new fault while in FAULT is counted.
    in.pressure_pa[0] = kNaN;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.fault_count, 4u);
}

TEST(Supervisor, CheckRunsInBoot)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_supervisor_t sup;
    sl_sup_init(&sup);
    sl_safety_inputs_t in = good_inputs();
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    EXPECT_EQ(sup.state, SL_STATE_BOOT);
    in.pressure_pa[0] = 1e6f;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
    // FAULT + CLEAR -> IDLE (the boot self-test is not repeated).
    in = good_inputs();
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_CLEAR), SL_OK);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
}

TEST(Supervisor, OnlyActiveChambersAreChecked)
{
    sl_safety_config_t cfg = safety_cfg();  // 3 chambers
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    for (unsigned i = 3; i < SL_MAX_CHAMBERS; ++i) {
        in.adc[i] = 0;
        in.pressure_pa[i] = kNaN;
    }
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
}

TEST(Supervisor, InvalidChamberCountIsClampedAndNeverReadsOutOfBounds)
{
    sl_safety_inputs_t in = good_inputs();
    in.pressure_pa[SL_MAX_CHAMBERS - 1] = 1e6f;
    {
        // n_chambers = 0: no chamber is checked; the watchdog still is.
        sl_safety_config_t cfg = safety_cfg();
        cfg.n_chambers = 0;
        sl_supervisor_t sup = running();
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
        EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
        sl_safety_inputs_t silent = in;
        silent.ms_since_heartbeat = 10000;
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &silent), 1);
        EXPECT_EQ(sup.last_fault, SL_FAULT_HEARTBEAT_LOST);
    }
    {
        // n_chambers > SL_MAX_CHAMBERS: clamped, the last real chamber is checked.
        sl_safety_config_t cfg = safety_cfg();
        cfg.n_chambers = 200;
        sl_supervisor_t sup = running();
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
        EXPECT_EQ(sup.last_chamber, SL_MAX_CHAMBERS - 1);
    }
}

TEST(Supervisor, CheckRejectsNullArguments)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_safety_inputs_t in = good_inputs();
    sl_supervisor_t sup = running();
    EXPECT_EQ(sl_sup_check(nullptr, &cfg, &in), -1);
    EXPECT_EQ(sl_sup_check(&sup, nullptr, &in), -1);
    EXPECT_EQ(sl_sup_check(&sup, &cfg, nullptr), -1);
    EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
}

TEST(Supervisor, NameTablesNonNullDistinctAndSafeOutOfRange)
{
    std::set<std::string> names;
    for (int s = 0; s < SL_STATE_COUNT; ++s) {
        const char *n = sl_state_name(static_cast<sl_state_t>(s));
        ASSERT_NE(n, nullptr);
        EXPECT_GT(std::strlen(n), 0u);
        names.insert(n);
    }
    EXPECT_EQ(names.size(), static_cast<size_t>(SL_STATE_COUNT));
    names.clear();
    for (int e = 0; e < SL_EV_COUNT; ++e) {
        const char *n = sl_event_name(static_cast<sl_event_t>(e));
        ASSERT_NE(n, nullptr);
        EXPECT_GT(std::strlen(n), 0u);
        names.insert(n);
    }
    EXPECT_EQ(names.size(), static_cast<size_t>(SL_EV_COUNT));
    names.clear();
    for (int f = 0; f < SL_FAULT_COUNT; ++f) {
        const char *n = sl_fault_name(static_cast<sl_fault_t>(f));
        ASSERT_NE(n, nullptr);
        EXPECT_GT(std::strlen(n), 0u);
        names.insert(n);
    }
    EXPECT_EQ(names.size(), static_cast<size_t>(SL_FAULT_COUNT));
    EXPECT_STREQ(sl_event_name(SL_EV_CMD_CLEAR), "CMD_CLEAR");
    EXPECT_NE(sl_state_name(static_cast<sl_state_t>(SL_STATE_COUNT)), nullptr);
    EXPECT_NE(sl_event_name(static_cast<sl_event_t>(7)), nullptr);
    EXPECT_NE(sl_fault_name(static_cast<sl_fault_t>(7)), nullptr);
}

namespace {
// Value table "VAL_ <id> <signal> n "NAME" ..." of message <msg> in the DBC.
std::map<int, std::string> dbc_value_table(const std::string &msg, const std::string &sig)
{
    std::ifstream f(std::string(SL_REPO_ROOT) + "/protocol/softloop.dbc");
    EXPECT_TRUE(f.good());
    std::string line, id;
    std::vector<std::string> lines;
    std::regex bo("^BO_ (\\d+) " + msg + ":");
    std::smatch m;
    while (std::getline(f, line)) {
        lines.push_back(line);
        if (std::regex_search(line, m, bo)) {
            id = m[1];
        }
    }
    EXPECT_FALSE(id.empty()) << msg;
    std::map<int, std::string> out;
    std::regex val("^VAL_ " + id + " " + sig + " (.*);");
    std::regex item("(\\d+) \"([^\"]*)\"");
    for (const auto &l : lines) {
        if (std::regex_search(l, m, val)) {
            std::string body = m[1];
            for (std::sregex_iterator it(body.begin(), body.end(), item), end; it != end; ++it) {
                out[std::stoi((*it)[1])] = (*it)[2];
            }
        }
    }
    return out;
}
}  // namespace

TEST(Supervisor, StateAndFaultNamesEqualDbcValueTables)
{
    auto states = dbc_value_table("FW_HEARTBEAT", "STATE");
    ASSERT_EQ(states.size(), static_cast<size_t>(SL_STATE_COUNT));
    for (int s = 0; s < SL_STATE_COUNT; ++s) {
        EXPECT_EQ(states[s], sl_state_name(static_cast<sl_state_t>(s)));
    }
    auto faults = dbc_value_table("FAULT", "CODE");
    ASSERT_EQ(faults.size(), static_cast<size_t>(SL_FAULT_COUNT - 1));  // NONE is not on the wire
    for (int f = 1; f < SL_FAULT_COUNT; ++f) {
        EXPECT_EQ(faults[f], sl_fault_name(static_cast<sl_fault_t>(f)));
    }
}

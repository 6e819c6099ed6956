// Safety supervisor (firmware/src/core/supervisor.c): the safety properties its transition
// table must have (checked over every state and event, not against a copy of the table),
// latching, every safety check with its boundaries, actions, name tables.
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

const float kNaN = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

const sl_state_t kAllStates[] = {SL_STATE_BOOT,  SL_STATE_IDLE,  SL_STATE_PRESSURE,
                                 SL_STATE_VENT,  SL_STATE_FAULT, SL_STATE_PREDICTIVE};
static_assert(sizeof kAllStates / sizeof kAllStates[0] == SL_STATE_COUNT, "every state listed");

bool is_command(int e)
{
    return e != SL_EV_BOOT_DONE && e != SL_EV_FAULT;
}

// Field by field (the struct has padding, whose bytes a copy need not carry).
void expect_same(const sl_supervisor_t &a, const sl_supervisor_t &b)
{
    EXPECT_EQ(a.state, b.state);
    EXPECT_EQ(a.fault_bits, b.fault_bits);
    EXPECT_EQ(a.last_fault, b.last_fault);
    EXPECT_EQ(a.last_chamber, b.last_chamber);
    EXPECT_EQ(a.last_value, b.last_value);
    EXPECT_EQ(a.fault_count, b.fault_count);
    EXPECT_EQ(a.rejected_events, b.rejected_events);
    EXPECT_EQ(a.host_seen, b.host_seen);
}

// Brings a fresh supervisor into state s through legitimate events/faults only; host: a host
// heartbeat has been seen (sl_sup_host_seen) before the first event.
sl_supervisor_t in_state(sl_state_t s, bool host = true)
{
    sl_supervisor_t sup;
    sl_sup_init(&sup);
    if (host) {
        sl_sup_host_seen(&sup);
    }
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

// Every (state, event) pair: a refused event changes nothing but the refusal count, an accepted
// one changes no fault bit (CLEAR clears them all) and no refusal count.
TEST(Supervisor, RefusedEventsChangeNothingAcceptedOnesOnlyTheState)
{
    int checked = 0;
    for (sl_state_t s : kAllStates) {
        for (int e = 0; e < SL_EV_COUNT; ++e) {
            SCOPED_TRACE(std::string(sl_state_name(s)) + " + " + sl_event_name(static_cast<sl_event_t>(e)));
            sl_supervisor_t sup = in_state(s);
            const sl_supervisor_t before = sup;
            const sl_err_t err = sl_sup_event(&sup, static_cast<sl_event_t>(e));
            ASSERT_TRUE(err == SL_OK || err == SL_ERR_STATE) << err;
            if (err == SL_ERR_STATE) {
                sl_supervisor_t want = before;
                want.rejected_events = static_cast<uint16_t>(before.rejected_events + 1u);
                expect_same(sup, want);
            } else {
                EXPECT_LT(static_cast<unsigned>(sup.state), static_cast<unsigned>(SL_STATE_COUNT));
                EXPECT_EQ(sup.rejected_events, before.rejected_events);
                EXPECT_EQ(sup.fault_bits, e == SL_EV_CMD_CLEAR ? 0u : before.fault_bits);
                EXPECT_EQ(sup.fault_count, before.fault_count);
            }
            ++checked;
        }
    }
    EXPECT_EQ(checked, SL_STATE_COUNT * SL_EV_COUNT);
}

// A fault leads to FAULT from every state, by the FAULT event and by every fault code raised.
TEST(Supervisor, EveryFaultLeadsToFaultFromEveryState)
{
    for (sl_state_t s : kAllStates) {
        for (bool host : {false, true}) {
            if (sl_state_is_active(s) && !host) continue;  // not reachable without a host
            sl_supervisor_t sup = in_state(s, host);
            EXPECT_EQ(sl_sup_event(&sup, SL_EV_FAULT), SL_OK) << sl_state_name(s);
            EXPECT_EQ(sup.state, SL_STATE_FAULT) << sl_state_name(s);
            for (int f = 1; f < SL_FAULT_COUNT; ++f) {
                sup = in_state(s, host);
                sl_sup_raise(&sup, static_cast<sl_fault_t>(f), 0, 1);
                EXPECT_EQ(sup.state, SL_STATE_FAULT) << sl_state_name(s) << " " << f;
                EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);
                EXPECT_TRUE(sup.fault_bits & SL_FAULT_BIT(f));
            }
        }
    }
}

// FAULT is left only by CLEAR, and only to IDLE (which holds: nothing is driven until the host
// commands a mode again); every other event keeps FAULT and its fault bits.
TEST(Supervisor, FaultIsLeftOnlyByClearAndOnlyToIdle)
{
    for (int e = 0; e < SL_EV_COUNT; ++e) {
        sl_supervisor_t sup = in_state(SL_STATE_FAULT);
        (void)sl_sup_event(&sup, static_cast<sl_event_t>(e));
        if (e == SL_EV_CMD_CLEAR) {
            EXPECT_EQ(sup.state, SL_STATE_IDLE);
            EXPECT_EQ(sl_sup_action(&sup), SL_ACT_HOLD);
            EXPECT_EQ(sup.fault_bits, 0u);
        } else {
            EXPECT_EQ(sup.state, SL_STATE_FAULT) << sl_event_name(static_cast<sl_event_t>(e));
            EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_OVERPRESSURE));
        }
    }
}

namespace {
// The states reachable from BOOT by any sequence of events (breadth first over the table as
// sl_sup_event applies it), and every edge (from, event, to) that enters an active state.
struct Reach {
    std::set<int> states;
    std::vector<std::vector<int>> into_active;  // {from, event, to}
};
Reach reachable(bool host)
{
    Reach r;
    std::vector<sl_supervisor_t> todo{in_state(SL_STATE_BOOT, host)};
    r.states.insert(SL_STATE_BOOT);
    while (!todo.empty()) {
        const sl_supervisor_t cur = todo.back();
        todo.pop_back();
        for (int e = 0; e < SL_EV_COUNT; ++e) {
            sl_supervisor_t next = cur;
            if (sl_sup_event(&next, static_cast<sl_event_t>(e)) != SL_OK) continue;
            if (sl_state_is_active(next.state) && !sl_state_is_active(cur.state))
                r.into_active.push_back({cur.state, e, next.state});
            if (r.states.insert(next.state).second) todo.push_back(next);
        }
    }
    return r;
}
}  // namespace

// No active state (one that fills) is reachable before a host heartbeat; with one, an active
// state is entered only by the host's own command for it, from IDLE or from the other active
// state (PRESSURE from VENT too), never from BOOT or FAULT, and PREDICTIVE never from VENT
// (supervisor.c: the predictor's past window does not describe a deflating arm).
TEST(Supervisor, ActiveStatesOnlyByCommandAfterAHostHeartbeat)
{
    const Reach silent = reachable(false);
    EXPECT_EQ(silent.states, (std::set<int>{SL_STATE_BOOT, SL_STATE_IDLE, SL_STATE_VENT, SL_STATE_FAULT}));
    EXPECT_TRUE(silent.into_active.empty());
    const Reach hosted = reachable(true);
    EXPECT_EQ(hosted.states.size(), static_cast<size_t>(SL_STATE_COUNT));  // every state is reachable
    ASSERT_FALSE(hosted.into_active.empty());
    for (const auto &edge : hosted.into_active) {
        const int from = edge[0], ev = edge[1], to = edge[2];
        SCOPED_TRACE(std::string(sl_state_name(static_cast<sl_state_t>(from))) + " -> " +
                     sl_state_name(static_cast<sl_state_t>(to)));
        EXPECT_TRUE(from == SL_STATE_IDLE || from == SL_STATE_VENT);
        EXPECT_EQ(ev, to == SL_STATE_PRESSURE ? SL_EV_CMD_PRESSURE : SL_EV_CMD_PREDICTIVE);
        EXPECT_FALSE(from == SL_STATE_VENT && to == SL_STATE_PREDICTIVE);
    }
    // and within the active states, only the host's commands move between them
    for (sl_state_t s : {SL_STATE_PRESSURE, SL_STATE_PREDICTIVE}) {
        for (int e = 0; e < SL_EV_COUNT; ++e) {
            sl_supervisor_t sup = in_state(s);
            if (sl_sup_event(&sup, static_cast<sl_event_t>(e)) != SL_OK) continue;
            if (sl_state_is_active(sup.state) && sup.state != s) {
                EXPECT_EQ(e, sup.state == SL_STATE_PRESSURE ? SL_EV_CMD_PRESSURE : SL_EV_CMD_PREDICTIVE);
            }
        }
    }
}

// Before a host heartbeat, MODE_CMD PRESSURE and PREDICTIVE are refused (and counted) in every
// state they would otherwise be accepted in.
TEST(Supervisor, ActiveCommandsAreRefusedUntilAHostHeartbeat)
{
    for (sl_state_t s : {SL_STATE_IDLE, SL_STATE_VENT}) {
        for (sl_event_t e : {SL_EV_CMD_PRESSURE, SL_EV_CMD_PREDICTIVE}) {
            sl_supervisor_t sup = in_state(s, false);
            EXPECT_EQ(sl_sup_event(&sup, e), SL_ERR_STATE);
            EXPECT_EQ(sup.state, s);
            EXPECT_EQ(sup.rejected_events, 1u);
        }
        sl_supervisor_t sup = in_state(s, false);
        sl_sup_host_seen(&sup);
        EXPECT_EQ(sl_sup_event(&sup, SL_EV_CMD_PRESSURE), SL_OK);
        EXPECT_EQ(sup.state, SL_STATE_PRESSURE);
    }
    // a new boot forgets the host
    sl_supervisor_t sup = in_state(SL_STATE_IDLE);
    sl_sup_init(&sup);
    EXPECT_FALSE(sup.host_seen);
    sl_sup_host_seen(nullptr);  // must not crash
}

// The actions: only the active states drive (PID); BOOT and IDLE hold (all valves shut), VENT
// and FAULT vent, and so does a state value out of range.
TEST(Supervisor, ActionOfEachStateIsSafe)
{
    for (sl_state_t s : kAllStates) {
        const sl_supervisor_t sup = in_state(s);
        const sl_action_t a = sl_sup_action(&sup);
        EXPECT_EQ(a, sl_state_action(s));
        EXPECT_EQ(a == SL_ACT_PID, sl_state_is_active(s)) << sl_state_name(s);
        if (s == SL_STATE_VENT || s == SL_STATE_FAULT) EXPECT_EQ(a, SL_ACT_VENT) << sl_state_name(s);
        if (s == SL_STATE_BOOT || s == SL_STATE_IDLE) EXPECT_EQ(a, SL_ACT_HOLD) << sl_state_name(s);
    }
    EXPECT_EQ(sl_sup_action(nullptr), SL_ACT_VENT);
    EXPECT_EQ(sl_state_action(SL_STATE_COUNT), SL_ACT_VENT);
    EXPECT_EQ(sl_state_action(static_cast<sl_state_t>(200)), SL_ACT_VENT);
}

// The host can always stop: from every state but BOOT (which holds), VENT and IDLE commands
// never leave the supervisor driving, and VENT vents.
TEST(Supervisor, VentAndIdleCommandsNeverDrive)
{
    for (sl_state_t s : kAllStates) {
        sl_supervisor_t sup = in_state(s);
        (void)sl_sup_event(&sup, SL_EV_CMD_VENT);
        EXPECT_NE(sl_sup_action(&sup), SL_ACT_PID) << sl_state_name(s);
        if (s != SL_STATE_BOOT) EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT) << sl_state_name(s);
        sup = in_state(s);
        (void)sl_sup_event(&sup, SL_EV_CMD_IDLE);
        EXPECT_NE(sl_sup_action(&sup), SL_ACT_PID) << sl_state_name(s);
    }
}

// Host silence in an active state vents (FAULT, HEARTBEAT_LOST) and latches.
TEST(Supervisor, HeartbeatLossFromAnActiveStateVents)
{
    const sl_safety_config_t cfg = safety_cfg();
    for (sl_state_t s : {SL_STATE_PRESSURE, SL_STATE_PREDICTIVE}) {
        sl_supervisor_t sup = in_state(s);
        sl_safety_inputs_t in = good_inputs();
        in.ms_since_heartbeat = cfg.heartbeat_timeout_ms + 1u;
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
        EXPECT_EQ(sup.state, SL_STATE_FAULT);
        EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_HEARTBEAT_LOST));
        EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);
    }
}

// A state value out of range (memory corruption) fails safe: it vents, every event moves it to
// FAULT, and a raised fault repairs it to FAULT too.
TEST(Supervisor, CorruptStateFailsSafe)
{
    for (int bad : {static_cast<int>(SL_STATE_COUNT), 7, 0x7F}) {
        for (int e = 0; e < SL_EV_COUNT; ++e) {
            sl_supervisor_t sup = in_state(SL_STATE_PRESSURE);
            sup.state = static_cast<sl_state_t>(bad);
            EXPECT_EQ(sl_sup_action(&sup), SL_ACT_VENT);
            EXPECT_NE(sl_sup_event(&sup, static_cast<sl_event_t>(e)), SL_OK);
            EXPECT_EQ(sup.state, SL_STATE_FAULT) << bad << " + " << e;
        }
        sl_supervisor_t sup = in_state(SL_STATE_IDLE);
        sup.state = static_cast<sl_state_t>(bad);
        EXPECT_TRUE(sl_sup_raise(&sup, SL_FAULT_SENSOR_RANGE, 0, 1));
        EXPECT_EQ(sup.state, SL_STATE_FAULT);
    }
}

// BOOT: nothing but the self-test's BOOT_DONE (to IDLE) or a fault moves it; no command is taken.
TEST(Supervisor, BootTakesNoCommand)
{
    for (int e = 0; e < SL_EV_COUNT; ++e) {
        sl_supervisor_t sup = in_state(SL_STATE_BOOT);
        const sl_err_t err = sl_sup_event(&sup, static_cast<sl_event_t>(e));
        if (is_command(e)) {
            EXPECT_EQ(err, SL_ERR_STATE) << sl_event_name(static_cast<sl_event_t>(e));
            EXPECT_EQ(sup.state, SL_STATE_BOOT);
        }
    }
    sl_supervisor_t sup = in_state(SL_STATE_BOOT);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_OK);
    EXPECT_EQ(sup.state, SL_STATE_IDLE);
    EXPECT_EQ(sl_sup_event(&sup, SL_EV_BOOT_DONE), SL_ERR_STATE);  // once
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
    expect_same(sup, before);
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

TEST(Supervisor, WatchdogBeforeTheFirstHeartbeat)
{
    sl_safety_config_t cfg = safety_cfg();
    sl_safety_inputs_t in = good_inputs();
    in.heartbeat_seen = false;
    in.ms_since_heartbeat = 4000000000u;  // long since boot, the host never heard
    // a board waiting for its host in IDLE or VENT: no fault
    for (sl_state_t s : {SL_STATE_IDLE, SL_STATE_VENT}) {
        sl_supervisor_t sup = in_state(s, false);
        EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
        EXPECT_EQ(sup.state, s);
    }
    // an active state nobody watches (only reachable by a corrupted state): the silence since
    // boot trips the watchdog
    sl_supervisor_t sup = in_state(SL_STATE_IDLE, false);
    sup.state = SL_STATE_PRESSURE;
    in.ms_since_heartbeat = cfg.heartbeat_timeout_ms;  // == timeout: not yet
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 0);
    in.ms_since_heartbeat = 4000000000u;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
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
    // A new fault while in FAULT is counted (chamber 1: its reading is inside the band).
    in.pressure_pa[1] = kNaN;
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.fault_count, 4u);
}

TEST(Supervisor, ReadingOutsideTheBandIsTheSensorsFaultNotAnOverpressure)
{
    // The pressure converted from a reading outside the sensor's band is meaningless: above the
    // band it would exceed the cap, and the one FAULT frame used to name OVERPRESSURE.
    sl_safety_config_t cfg = safety_cfg();
    sl_supervisor_t sup = running();
    sl_safety_inputs_t in = good_inputs();
    in.adc[0] = 4000;
    in.pressure_pa[0] = 99999.0f;   // what 4000 counts would convert to: above the cap
    EXPECT_EQ(sl_sup_check(&sup, &cfg, &in), 1);
    EXPECT_EQ(sup.fault_bits, SL_FAULT_BIT(SL_FAULT_SENSOR_RANGE));
    EXPECT_EQ(sup.last_fault, SL_FAULT_SENSOR_RANGE);
    EXPECT_EQ(sup.last_value, 4000);
    EXPECT_EQ(sup.state, SL_STATE_FAULT);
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

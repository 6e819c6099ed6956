// Every row of protocol/vectors/messages.tsv through the cantools-generated C (softloop_dbc.h):
// pack the raw values with the generated *_pack and compare bytes with cantools' payload;
// unpack the payload with *_unpack and compare every raw field; check the generated
// *_encode(physical) == raw and *_decode(raw) == physical, and *_is_in_range(raw).
//
// The table below maps DBC signal names to the generated struct fields (C has no reflection).
// It lists every message of the DBC; a row whose message or signal is not in it FAILS, so a
// message added to the DBC (and so to messages.tsv by make_vectors.py) must be added here.
#include <gtest/gtest.h>

#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

extern "C" {
#include "comm/frame.h"
}
#include "softloop_dbc.h"
#include "vector_tsv.h"

#ifndef SL_REPO_ROOT
#error "SL_REPO_ROOT must be defined (the repository root, a string literal)"
#endif

namespace {

// ---- TSV (firmware/tests/vector_tsv.h) ---------------------------------------------------

using Tsv = sl_vectors::Table;
using sl_vectors::split;
using sl_vectors::unhex;

Tsv read_tsv(const std::string &name) { return sl_vectors::read(name); }

std::string hex(const uint8_t *p, size_t n)
{
    static const char *d = "0123456789abcdef";
    std::string s;
    for (size_t i = 0; i < n; ++i) {
        s += d[p[i] >> 4];
        s += d[p[i] & 15];
    }
    return s;
}

// "A=1;B=-2.5" -> ordered (name, text) pairs
std::vector<std::pair<std::string, std::string>> assignments(const std::string &s)
{
    std::vector<std::pair<std::string, std::string>> out;
    for (const auto &item : split(s, ';')) {
        size_t eq = item.find('=');
        EXPECT_NE(eq, std::string::npos) << item;
        if (eq == std::string::npos) continue;
        out.emplace_back(item.substr(0, eq), item.substr(eq + 1));
    }
    return out;
}

bool same_name(const std::string &a, const char *b)
{
    if (a.size() != std::strlen(b)) return false;
    for (size_t i = 0; i < a.size(); ++i) {
        if (std::tolower(static_cast<unsigned char>(a[i])) != std::tolower(static_cast<unsigned char>(b[i])))
            return false;
    }
    return true;
}

// ---- the table: DBC signal -> generated struct field and scaling functions ------------------

struct SigDesc {
    const char *field;                       // struct field = DBC signal name in lower case
    void (*set_raw)(void *s, double raw);    // s->field = raw
    double (*get_raw)(const void *s);        // s->field
    double (*encode)(double phys);           // softloop_dbc_<msg>_<sig>_encode(phys)
    double (*decode)(double raw);            // softloop_dbc_<msg>_<sig>_decode(raw)
    bool (*in_range)(double raw);            // softloop_dbc_<msg>_<sig>_is_in_range(raw)
    bool is_float;                           // IEEE float signal (the field is a float)
};

struct MsgDesc {
    const char *name;
    uint32_t frame_id;
    size_t length;
    size_t struct_size;
    int (*pack)(uint8_t *dst, const void *src, size_t size);
    int (*unpack)(void *dst, const uint8_t *src, size_t size);
    std::vector<SigDesc> sigs;
};

#define SL_FIELD_T(m, s) decltype(softloop_dbc_##m##_t::s)

#define SIG(m, s)                                                                                 \
    SigDesc{#s,                                                                                   \
            [](void *p, double raw) {                                                             \
                static_cast<softloop_dbc_##m##_t *>(p)->s = static_cast<SL_FIELD_T(m, s)>(raw);   \
            },                                                                                    \
            [](const void *p) { return static_cast<double>(static_cast<const softloop_dbc_##m##_t *>(p)->s); }, \
            [](double phys) {                                                                     \
                return static_cast<double>(softloop_dbc_##m##_##s##_encode(static_cast<float>(phys))); \
            },                                                                                    \
            [](double raw) {                                                                      \
                return static_cast<double>(softloop_dbc_##m##_##s##_decode(static_cast<SL_FIELD_T(m, s)>(raw))); \
            },                                                                                    \
            [](double raw) { return softloop_dbc_##m##_##s##_is_in_range(static_cast<SL_FIELD_T(m, s)>(raw)); }, \
            std::is_floating_point<SL_FIELD_T(m, s)>::value}

#define MSG(m, M, ...)                                                                            \
    MsgDesc{SOFTLOOP_DBC_##M##_NAME,                                                              \
            SOFTLOOP_DBC_##M##_FRAME_ID,                                                          \
            SOFTLOOP_DBC_##M##_LENGTH,                                                            \
            sizeof(softloop_dbc_##m##_t),                                                         \
            [](uint8_t *dst, const void *src, size_t size) {                                      \
                return softloop_dbc_##m##_pack(dst, static_cast<const softloop_dbc_##m##_t *>(src), size); \
            },                                                                                    \
            [](void *dst, const uint8_t *src, size_t size) {                                      \
                return softloop_dbc_##m##_unpack(static_cast<softloop_dbc_##m##_t *>(dst), src, size); \
            },                                                                                    \
            {__VA_ARGS__}}

const std::vector<MsgDesc> &table()
{
    static const std::vector<MsgDesc> t = {
    MSG(fw_heartbeat, FW_HEARTBEAT,
        SIG(fw_heartbeat, state), SIG(fw_heartbeat, n_chambers), SIG(fw_heartbeat, seq),
        SIG(fw_heartbeat, fault_bits), SIG(fw_heartbeat, boot_id), SIG(fw_heartbeat, uptime_ms)),
    MSG(host_heartbeat, HOST_HEARTBEAT,
        SIG(host_heartbeat, seq)),
    MSG(mode_cmd, MODE_CMD,
        SIG(mode_cmd, mode)),
    MSG(pressure_setpoint, PRESSURE_SETPOINT,
        SIG(pressure_setpoint, group), SIG(pressure_setpoint, setpoint_0),
        SIG(pressure_setpoint, setpoint_3), SIG(pressure_setpoint, setpoint_6),
        SIG(pressure_setpoint, setpoint_1), SIG(pressure_setpoint, setpoint_4),
        SIG(pressure_setpoint, setpoint_7), SIG(pressure_setpoint, setpoint_2),
        SIG(pressure_setpoint, setpoint_5), SIG(pressure_setpoint, setpoint_8)),
    MSG(position_setpoint, POSITION_SETPOINT,
        SIG(position_setpoint, group), SIG(position_setpoint, position_0), SIG(position_setpoint, position_1),
        SIG(position_setpoint, position_2), SIG(position_setpoint, position_3), SIG(position_setpoint, position_4),
        SIG(position_setpoint, position_5), SIG(position_setpoint, position_6), SIG(position_setpoint, position_7)),
    MSG(motor_telemetry, MOTOR_TELEMETRY,
        SIG(motor_telemetry, group), SIG(motor_telemetry, position_0), SIG(motor_telemetry, position_1),
        SIG(motor_telemetry, position_2), SIG(motor_telemetry, position_3), SIG(motor_telemetry, position_4),
        SIG(motor_telemetry, position_5), SIG(motor_telemetry, position_6), SIG(motor_telemetry, position_7),
        SIG(motor_telemetry, duty_0), SIG(motor_telemetry, duty_1), SIG(motor_telemetry, duty_2),
        SIG(motor_telemetry, duty_3), SIG(motor_telemetry, duty_4), SIG(motor_telemetry, duty_5),
        SIG(motor_telemetry, duty_6), SIG(motor_telemetry, duty_7)),
    MSG(hil_encoder, HIL_ENCODER,
        SIG(hil_encoder, tick), SIG(hil_encoder, group), SIG(hil_encoder, last),
        SIG(hil_encoder, counts_0), SIG(hil_encoder, counts_1), SIG(hil_encoder, counts_2),
        SIG(hil_encoder, counts_3), SIG(hil_encoder, counts_4), SIG(hil_encoder, counts_5),
        SIG(hil_encoder, counts_6), SIG(hil_encoder, counts_7)),
    MSG(hil_imu, HIL_IMU,
        SIG(hil_imu, kind), SIG(hil_imu, imu), SIG(hil_imu, counter),
        SIG(hil_imu, accel_x), SIG(hil_imu, accel_y), SIG(hil_imu, accel_z),
        SIG(hil_imu, gyro_x), SIG(hil_imu, gyro_y), SIG(hil_imu, gyro_z)),
    MSG(imu_telemetry, IMU_TELEMETRY,
        SIG(imu_telemetry, kind), SIG(imu_telemetry, imu), SIG(imu_telemetry, status),
        SIG(imu_telemetry, counter),
        SIG(imu_telemetry, accel_x), SIG(imu_telemetry, accel_y), SIG(imu_telemetry, accel_z),
        SIG(imu_telemetry, gyro_x), SIG(imu_telemetry, gyro_y), SIG(imu_telemetry, gyro_z)),
    MSG(pressure_telemetry, PRESSURE_TELEMETRY,
        SIG(pressure_telemetry, group), SIG(pressure_telemetry, pressure_0),
        SIG(pressure_telemetry, pressure_2), SIG(pressure_telemetry, pressure_4),
        SIG(pressure_telemetry, pressure_6), SIG(pressure_telemetry, duty_0),
        SIG(pressure_telemetry, duty_2), SIG(pressure_telemetry, duty_4),
        SIG(pressure_telemetry, duty_6), SIG(pressure_telemetry, pressure_1),
        SIG(pressure_telemetry, pressure_3), SIG(pressure_telemetry, pressure_5),
        SIG(pressure_telemetry, pressure_7), SIG(pressure_telemetry, duty_1),
        SIG(pressure_telemetry, duty_3), SIG(pressure_telemetry, duty_5),
        SIG(pressure_telemetry, duty_7)),
    MSG(measurement, MEASUREMENT,
        SIG(measurement, index), SIG(measurement, y_0), SIG(measurement, y_2),
        SIG(measurement, y_4), SIG(measurement, y_6), SIG(measurement, y_8),
        SIG(measurement, y_10), SIG(measurement, y_12), SIG(measurement, y_14),
        SIG(measurement, y_16), SIG(measurement, y_18), SIG(measurement, y_20),
        SIG(measurement, y_22), SIG(measurement, y_24), SIG(measurement, y_26),
        SIG(measurement, y_28), SIG(measurement, y_30), SIG(measurement, y_32),
        SIG(measurement, y_34), SIG(measurement, y_36), SIG(measurement, y_38),
        SIG(measurement, y_40), SIG(measurement, y_42), SIG(measurement, y_44),
        SIG(measurement, y_46), SIG(measurement, y_1), SIG(measurement, y_3),
        SIG(measurement, y_5), SIG(measurement, y_7), SIG(measurement, y_9),
        SIG(measurement, y_11), SIG(measurement, y_13), SIG(measurement, y_15),
        SIG(measurement, y_17), SIG(measurement, y_19), SIG(measurement, y_21),
        SIG(measurement, y_23), SIG(measurement, y_25), SIG(measurement, y_27),
        SIG(measurement, y_29), SIG(measurement, y_31), SIG(measurement, y_33),
        SIG(measurement, y_35), SIG(measurement, y_37), SIG(measurement, y_39),
        SIG(measurement, y_41), SIG(measurement, y_43), SIG(measurement, y_45),
        SIG(measurement, y_47)),
    MSG(reference, REFERENCE,
        SIG(reference, step), SIG(reference, pair), SIG(reference, y_a), SIG(reference, y_b)),
    MSG(model_info, MODEL_INFO,
        SIG(model_info, kind), SIG(model_info, nu), SIG(model_info, ny), SIG(model_info, nx),
        SIG(model_info, hash)),
    MSG(solver_status, SOLVER_STATUS,
        SIG(solver_status, status), SIG(solver_status, error), SIG(solver_status, iterations),
        SIG(solver_status, step), SIG(solver_status, fail_streak), SIG(solver_status, held)),
    MSG(predict_input, PREDICT_INPUT,
        SIG(predict_input, step), SIG(predict_input, index), SIG(predict_input, value)),
    MSG(fault, FAULT,
        SIG(fault, code), SIG(fault, chamber), SIG(fault, fault_bits), SIG(fault, value),
        SIG(fault, count)),
    MSG(link_status, LINK_STATUS,
        SIG(link_status, rx_ok), SIG(link_status, rx_dropped), SIG(link_status, resync),
        SIG(link_status, tx_dropped)),
    MSG(param_set, PARAM_SET,
        SIG(param_set, id), SIG(param_set, value)),
    MSG(param_get, PARAM_GET,
        SIG(param_get, id)),
    MSG(param_value, PARAM_VALUE,
        SIG(param_value, id), SIG(param_value, status), SIG(param_value, value)),
    MSG(hil_sensor, HIL_SENSOR,
        SIG(hil_sensor, tick), SIG(hil_sensor, group), SIG(hil_sensor, last),
        SIG(hil_sensor, adc_0), SIG(hil_sensor, adc_3), SIG(hil_sensor, adc_6),
        SIG(hil_sensor, adc_1), SIG(hil_sensor, adc_4), SIG(hil_sensor, adc_7),
        SIG(hil_sensor, adc_2), SIG(hil_sensor, adc_5), SIG(hil_sensor, adc_8)),
    MSG(hil_actuator, HIL_ACTUATOR,
        SIG(hil_actuator, tick), SIG(hil_actuator, group), SIG(hil_actuator, last),
        SIG(hil_actuator, inlet_on_us_0), SIG(hil_actuator, inlet_on_us_2),
        SIG(hil_actuator, inlet_on_us_4), SIG(hil_actuator, inlet_on_us_6),
        SIG(hil_actuator, exhaust_on_us_0), SIG(hil_actuator, exhaust_on_us_2),
        SIG(hil_actuator, exhaust_on_us_4), SIG(hil_actuator, exhaust_on_us_6),
        SIG(hil_actuator, inlet_on_us_1), SIG(hil_actuator, inlet_on_us_3),
        SIG(hil_actuator, inlet_on_us_5), SIG(hil_actuator, inlet_on_us_7),
        SIG(hil_actuator, exhaust_on_us_1), SIG(hil_actuator, exhaust_on_us_3),
        SIG(hil_actuator, exhaust_on_us_5), SIG(hil_actuator, exhaust_on_us_7)),
    };
    return t;
}

#undef SIG
#undef MSG
#undef SL_FIELD_T

const MsgDesc *find_msg(const std::string &name)
{
    for (const auto &m : table()) {
        if (name == m.name) return &m;
    }
    return nullptr;
}

const SigDesc *find_sig(const MsgDesc &m, const std::string &name)
{
    for (const auto &s : m.sigs) {
        if (same_name(name, s.field)) return &s;
    }
    return nullptr;
}

constexpr size_t kStructMax = 256;

// ---- tests ---------------------------------------------------------------------------------

TEST(DbcVectors, FileHasRowsForEveryTableMessage)
{
    Tsv t = read_tsv("messages.tsv");
    ASSERT_TRUE(t.error.empty()) << t.error;
    ASSERT_GT(t.rows.size(), 0u) << "messages.tsv holds no vectors";
    std::set<std::string> names;
    const size_t c_msg = t.col("message");
    for (const auto &r : t.rows) names.insert(r[c_msg]);
    for (const auto &m : table()) {
        EXPECT_TRUE(names.count(m.name)) << "no messages.tsv vector for " << m.name;
    }
    for (const auto &n : names) {
        EXPECT_NE(find_msg(n), nullptr) << "messages.tsv message " << n
                                        << " is not in the C table of test_messages.cpp: add it";
    }
}

TEST(DbcVectors, MsgTableLengthsAreTheDbcs)
{
    // sl_msg_dbc_length (comm/msg_table.c) knows exactly the ids of messages.tsv, with the
    // generated LENGTH of each.
    Tsv t = read_tsv("messages.tsv");
    ASSERT_TRUE(t.error.empty()) << t.error;
    ASSERT_GT(t.rows.size(), 0u);
    std::set<uint16_t> tsv_ids;
    const size_t c_id = t.col("id");
    const size_t c_payload = t.col("payload");
    for (const auto &r : t.rows) {
        const uint16_t id = static_cast<uint16_t>(std::stoul(r[c_id]));
        tsv_ids.insert(id);
        EXPECT_EQ(sl_msg_dbc_length(id), static_cast<int>(r[c_payload].size() / 2u)) << "id " << id;
    }
    std::set<uint16_t> known;
    for (uint32_t id = 0; id <= 0xFFFFu; ++id) {
        if (sl_msg_dbc_length(static_cast<uint16_t>(id)) >= 0) known.insert(static_cast<uint16_t>(id));
    }
    EXPECT_EQ(known, tsv_ids);
    for (const auto &m : table()) {
        EXPECT_EQ(sl_msg_dbc_length(static_cast<uint16_t>(m.frame_id)), static_cast<int>(m.length)) << m.name;
    }
    EXPECT_EQ(sl_msg_dbc_length(0x7FFu), -1);
    EXPECT_EQ(sl_msg_dbc_length(0x000u), -1);
}

TEST(DbcVectors, EveryRowPacksAndUnpacksByteExactly)
{
    Tsv t = read_tsv("messages.tsv");
    ASSERT_TRUE(t.error.empty()) << t.error;
    ASSERT_GT(t.rows.size(), 0u) << "messages.tsv holds no vectors";
    const size_t c_msg = t.col("message"), c_id = t.col("id"), c_kind = t.col("kind");
    const size_t c_mux = t.col("mux"), c_values = t.col("values"), c_raw = t.col("raw");
    const size_t c_payload = t.col("payload");
    size_t checked = 0, encode_checked = 0;

    for (const auto &r : t.rows) {
        const std::string where = r[c_msg] + " mux '" + r[c_mux] + "' " + r[c_kind];
        SCOPED_TRACE(where);
        const MsgDesc *m = find_msg(r[c_msg]);
        ASSERT_NE(m, nullptr) << "message not in the C table";
        ASSERT_LE(m->struct_size, kStructMax);
        EXPECT_EQ(m->frame_id, std::stoul(r[c_id]));
        const std::vector<uint8_t> payload = unhex(r[c_payload]);
        ASSERT_EQ(payload.size(), m->length);

        const auto values = assignments(r[c_values]);
        const auto raws = assignments(r[c_raw]);
        ASSERT_EQ(values.size(), raws.size());

        // pack from the raw values
        alignas(8) unsigned char st[kStructMax];
        std::memset(st, 0, sizeof(st));
        for (const auto &kv : raws) {
            const SigDesc *s = find_sig(*m, kv.first);
            ASSERT_NE(s, nullptr) << "signal " << kv.first << " not in the C table";
            const double raw = std::strtod(kv.second.c_str(), nullptr);
            EXPECT_TRUE(s->in_range(raw)) << kv.first << " raw " << kv.second << " not in range";
            s->set_raw(st, raw);
            EXPECT_EQ(s->get_raw(st), s->is_float ? static_cast<double>(static_cast<float>(raw)) : raw) << kv.first;
        }
        uint8_t buf[8];
        std::memset(buf, 0xA5, sizeof(buf));
        const int n = m->pack(buf, st, sizeof(buf));
        ASSERT_EQ(n, static_cast<int>(m->length));
        EXPECT_EQ(hex(buf, m->length), r[c_payload]) << "pack";
        EXPECT_LT(m->pack(buf, st, m->length - 1u), 0) << "pack must refuse a short buffer";

        // unpack the payload
        alignas(8) unsigned char back[kStructMax];
        std::memset(back, 0x5A, sizeof(back));
        ASSERT_EQ(m->unpack(back, payload.data(), payload.size()), 0);
        for (size_t i = 0; i < raws.size(); ++i) {
            const SigDesc *s = find_sig(*m, raws[i].first);
            ASSERT_NE(s, nullptr);
            const double raw = std::strtod(raws[i].second.c_str(), nullptr);
            const double want_raw = s->is_float ? static_cast<double>(static_cast<float>(raw)) : raw;
            EXPECT_EQ(s->get_raw(back), want_raw) << "unpack " << raws[i].first;

            // scaling: decode(raw) ~ physical, encode(physical) == raw
            ASSERT_EQ(values[i].first, raws[i].first);
            const double phys = std::strtod(values[i].second.c_str(), nullptr);
            const double dec = s->decode(want_raw);
            EXPECT_NEAR(dec, phys, 1e-6 * std::fabs(phys) + 1e-9) << "decode " << raws[i].first;
            // The generated encode works in float and truncates toward zero: exact only where
            // the raw value fits float's 24-bit mantissa (not e.g. a 32-bit UPTIME_MS near 2^32).
            // POSITION_SETPOINT (1e-6 m per count, up to 2^19 counts): phys / 1e-6f in float can
            // land just below the integer and truncate one count toward zero; the firmware only
            // decodes it, and rounds (lroundf) where it encodes 1e-6 m signals (MOTOR_TELEMETRY).
            const bool truncates = r[c_msg] == SOFTLOOP_DBC_POSITION_SETPOINT_NAME;
            if (truncates) {
                EXPECT_NEAR(s->encode(phys), want_raw, 1.0) << "encode " << raws[i].first << "=" << values[i].second;
                ++encode_checked;
            } else if (s->is_float || std::fabs(raw) < 16777216.0) {
                EXPECT_EQ(s->encode(phys), want_raw) << "encode " << raws[i].first << "=" << values[i].second;
                ++encode_checked;
            }
        }
        ++checked;
    }
    EXPECT_EQ(checked, t.rows.size());
    EXPECT_GT(encode_checked, 0u);
}

}  // namespace

// Test helpers shared by the firmware application tests (test_firmware.cpp, test_motor.cpp,
// test_chambers.cpp, and model/test_predictive_fw.cpp, model/test_motor_predictive.cpp in the
// image with a model): capture what the firmware sends on
// the host HAL's link, and build messages with the cantools-generated pack functions.
#ifndef SL_TESTS_FW_MSGS_H
#define SL_TESTS_FW_MSGS_H

#include <gtest/gtest.h>

#include <vector>

#include "comm/frame.h"
#include "core/firmware.h"
#include "core/sl_error.h"
#include "softloop_dbc.h"

namespace fwt {

// every message the firmware sent since the test's SetUp cleared it
inline std::vector<sl_msg_t> g_sent;

// the host HAL's transmit function for hal_host_set_link: appends to g_sent
inline sl_err_t capture(const sl_msg_t *m, void *) {
    g_sent.push_back(*m);
    return SL_OK;
}

// a message of id from a generated struct and its pack function
template <typename T, typename PackFn>
sl_msg_t make(uint16_t id, const T &s, PackFn pack) {
    sl_msg_t m{};
    m.id = id;
    const int n = pack(m.data, &s, sizeof m.data);
    EXPECT_GE(n, 0);
    m.len = static_cast<uint8_t>(n);
    return m;
}

// hand a message to the firmware as its link would
inline void deliver(const sl_msg_t &m) { fw_on_message(&m); }

// MODE_CMD with this DBC MODE value
inline void mode(uint8_t v) {
    softloop_dbc_mode_cmd_t s{};
    s.mode = v;
    deliver(make(SOFTLOOP_DBC_MODE_CMD_FRAME_ID, s, softloop_dbc_mode_cmd_pack));
}

// a host heartbeat
inline void heartbeat() {
    softloop_dbc_host_heartbeat_t s{};
    deliver(make(SOFTLOOP_DBC_HOST_HEARTBEAT_FRAME_ID, s, softloop_dbc_host_heartbeat_pack));
}

}  // namespace fwt

#endif

// ACTUATOR_KIND MOTOR in the image with a model: PREDICTIVE stays pneumatic-only (its models map
// chamber pressures to outputs), so MODE_CMD PREDICTIVE is refused the way an image without a
// model refuses it; with ACTUATOR_KIND PNEUMATIC the same image enters PREDICTIVE.
#include <gtest/gtest.h>

#include "core/firmware.h"
#include "hal/host/hal_host.h"
#include "softloop_dbc.h"
#include "../fw_msgs.h"

namespace {

using fwt::capture;
using fwt::g_sent;
using fwt::make;
using fwt::deliver;
using fwt::mode;

void kind(float v) {
    softloop_dbc_param_set_t s{};
    s.id = SOFTLOOP_DBC_PARAM_SET_ID_ACTUATOR_KIND_CHOICE;
    s.value = v;
    deliver(make(SOFTLOOP_DBC_PARAM_SET_FRAME_ID, s, softloop_dbc_param_set_pack));
}

TEST(MotorKind, RefusesPredictiveInAnImageWithAModel) {
    g_sent.clear();
    hal_host_set_link(capture, nullptr);
    fw_init(SL_CLOCK_REALTIME);
    ASSERT_TRUE(fw_state()->pred_ok);
    kind(1.0f);
    ASSERT_EQ(fw_state()->params.actuator_kind, SL_ACTUATOR_MOTOR);
    const uint16_t rejected = fw_state()->sup.rejected_events;
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_IDLE);
    EXPECT_EQ(fw_state()->sup.rejected_events, rejected + 1u);
    // from PRESSURE too (which needs a host heartbeat first)
    fwt::heartbeat();
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PRESSURE_CHOICE);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PRESSURE);
    // pneumatic: accepted
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_IDLE_CHOICE);
    kind(0.0f);
    mode(SOFTLOOP_DBC_MODE_CMD_MODE_PREDICTIVE_CHOICE);
    EXPECT_EQ(fw_state()->sup.state, SL_STATE_PREDICTIVE);
    hal_host_set_link(nullptr, nullptr);
}

}  // namespace

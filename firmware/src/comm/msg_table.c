/* DBC lengths by id, from the cantools-generated header (protocol/softloop.dbc). Nothing here
 * re-declares a message: ids and lengths are the generated FRAME_ID / LENGTH macros. A message
 * added to the DBC needs one line below (the C test checks every messages.tsv id against it). */
#include "frame.h"
#include "softloop_dbc.h"

#define SL_MSG_CASE(NAME)                    \
    case SOFTLOOP_DBC_##NAME##_FRAME_ID:     \
        return (int)SOFTLOOP_DBC_##NAME##_LENGTH

int sl_msg_dbc_length(uint16_t id)
{
    switch (id) {
        SL_MSG_CASE(FW_HEARTBEAT);
        SL_MSG_CASE(HOST_HEARTBEAT);
        SL_MSG_CASE(MODE_CMD);
        SL_MSG_CASE(PRESSURE_SETPOINT);
        SL_MSG_CASE(POSITION_SETPOINT);
        SL_MSG_CASE(REFERENCE);
        SL_MSG_CASE(PRESSURE_TELEMETRY);
        SL_MSG_CASE(MOTOR_TELEMETRY);
        SL_MSG_CASE(MEASUREMENT);
        SL_MSG_CASE(MODEL_INFO);
        SL_MSG_CASE(SOLVER_STATUS);
        SL_MSG_CASE(PREDICT_INPUT);
        SL_MSG_CASE(FAULT);
        SL_MSG_CASE(LINK_STATUS);
        SL_MSG_CASE(PARAM_SET);
        SL_MSG_CASE(PARAM_GET);
        SL_MSG_CASE(PARAM_VALUE);
        SL_MSG_CASE(HIL_SENSOR);
        SL_MSG_CASE(HIL_ACTUATOR);
        SL_MSG_CASE(HIL_ENCODER);
        SL_MSG_CASE(HIL_IMU);
        SL_MSG_CASE(IMU_TELEMETRY);
    default:
        return -1;
    }
}

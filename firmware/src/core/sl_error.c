#include "sl_error.h"
#include "sl_assert.h"

static const char *const k_err_names[] = {
    "ok",
    "null pointer",
    "non-finite value",
    "value out of range",
    "wrong size",
    "not allowed in this state",
    "unknown id",
    "length differs from the DBC",
    "bad CRC",
    "COBS decoding error",
    "truncated frame",
    "oversized frame",
    "unsupported frame version",
    "frame incomplete",
    "link I/O error",
};
SL_STATIC_ASSERT(sizeof(k_err_names) / sizeof(k_err_names[0]) == SL_ERR_COUNT, err_table_in_sync);

const char *sl_err_str(sl_err_t err)
{
    if ((unsigned)err >= (unsigned)SL_ERR_COUNT) {
        return "invalid error code";
    }
    return k_err_names[err];
}

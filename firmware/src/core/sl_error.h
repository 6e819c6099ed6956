/* SoftLoop firmware: error codes returned by every C function.
 * Errors say why a call could not do its job; solver *status* (predict/) is a separate enum. */
#ifndef SL_ERROR_H
#define SL_ERROR_H

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    SL_OK = 0,
    SL_ERR_NULL,          /* a required pointer was NULL */
    SL_ERR_NONFINITE,     /* NaN or Inf input */
    SL_ERR_RANGE,         /* value outside its allowed range */
    SL_ERR_SIZE,          /* buffer too small / wrong dimension */
    SL_ERR_STATE,         /* not allowed in the current supervisor state */
    SL_ERR_UNKNOWN_ID,    /* message or parameter id not known */
    SL_ERR_LENGTH,        /* message length differs from the DBC's */
    SL_ERR_CRC,           /* serial frame CRC mismatch */
    SL_ERR_COBS,          /* COBS decoding failed */
    SL_ERR_TRUNCATED,     /* frame shorter than its header + CRC */
    SL_ERR_OVERSIZE,      /* frame longer than the largest valid frame */
    SL_ERR_VERSION,       /* frame version not supported */
    SL_ERR_PENDING,       /* stream decoder: no complete frame yet (not a failure) */
    SL_ERR_IO,            /* link I/O failed */
    SL_ERR_COUNT
} sl_err_t;

/* Human-readable message for an error code (never NULL). */
const char *sl_err_str(sl_err_t err);

#ifdef __cplusplus
}
#endif

#endif

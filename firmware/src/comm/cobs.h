/* Consistent Overhead Byte Stuffing (Cheshire & Baker). The encoded block contains no 0x00;
 * the link appends the 0x00 delimiter itself. */
#ifndef SL_COBS_H
#define SL_COBS_H

#include <stddef.h>
#include <stdint.h>
#include "../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Largest encoded size for n input bytes (without delimiter). */
#define SL_COBS_MAX_ENCODED(n) ((n) + ((n) / 254u) + 1u)

/* Encodes n bytes into out (capacity cap); *out_len = encoded length. SL_ERR_SIZE if cap is short. */
sl_err_t sl_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len);
/* Decodes an encoded block (no delimiter). SL_ERR_COBS on a 0x00 inside or a code byte that runs
 * past the end; SL_ERR_SIZE if cap is short. */
sl_err_t sl_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len);
/* Checks an encoded block (no delimiter) without writing anything: SL_ERR_COBS as for
 * sl_cobs_decode, else SL_OK with *out_len = the decoded length. */
sl_err_t sl_cobs_decoded_length(const uint8_t *in, size_t n, size_t *out_len);

#ifdef __cplusplus
}
#endif

#endif

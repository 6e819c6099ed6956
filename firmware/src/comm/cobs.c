/* Consistent Overhead Byte Stuffing (Cheshire & Baker, IEEE/ACM Trans. Networking 1999).
 * Each block starts with a code byte c (1..255): c-1 data bytes follow, then an implied 0x00
 * unless c == 0xFF or the block ends the frame. A final run of 254 non-zero bytes ends with its
 * 0xFF block (no trailing 0x01), as the reference encoder writes it. No allocation. */
#include "cobs.h"

sl_err_t sl_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len)
{
    size_t code_at = 0u; /* where the current block's code byte goes */
    size_t o = 1u;       /* next output index */
    uint8_t code = 1u;   /* current block's code: 1 + data bytes so far */
    size_t i;

    if (out == NULL || out_len == NULL || (in == NULL && n > 0u)) {
        return SL_ERR_NULL;
    }
    if (cap < 1u) {
        return SL_ERR_SIZE;
    }
    for (i = 0u; i < n; ++i) {
        if (in[i] == 0u) {
            /* close the block (its implied zero is this byte) and open the next */
            out[code_at] = code;
            code = 1u;
            if (o >= cap) {
                return SL_ERR_SIZE;
            }
            code_at = o++;
            continue;
        }
        if (o >= cap) {
            return SL_ERR_SIZE;
        }
        out[o++] = in[i];
        ++code;
        if (code == 0xFFu) {
            /* a full block of 254 data bytes, no implied zero */
            out[code_at] = code;
            code = 1u;
            if (i + 1u == n) {
                *out_len = o;
                return SL_OK;
            }
            if (o >= cap) {
                return SL_ERR_SIZE;
            }
            code_at = o++;
        }
    }
    out[code_at] = code;
    *out_len = o;
    return SL_OK;
}

sl_err_t sl_cobs_decoded_length(const uint8_t *in, size_t n, size_t *out_len)
{
    size_t i = 0u;
    size_t len = 0u;

    if (out_len == NULL || (in == NULL && n > 0u)) {
        return SL_ERR_NULL;
    }
    while (i < n) {
        const uint8_t code = in[i];
        size_t j;
        if (code == 0u || (size_t)code > n - i) {
            return SL_ERR_COBS; /* a zero inside, or a block that runs past the end */
        }
        for (j = i + 1u; j < i + code; ++j) {
            if (in[j] == 0u) {
                return SL_ERR_COBS;
            }
        }
        len += (size_t)code - 1u;
        i += code;
        if (code != 0xFFu && i < n) {
            ++len; /* the implied zero */
        }
    }
    *out_len = len;
    return SL_OK;
}

sl_err_t sl_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len)
{
    size_t need = 0u;
    size_t i = 0u;
    size_t o = 0u;
    sl_err_t err;

    if (out_len == NULL || (out == NULL && cap > 0u)) {
        return SL_ERR_NULL;
    }
    /* validate the whole block first: a malformed block is SL_ERR_COBS whatever cap is */
    err = sl_cobs_decoded_length(in, n, &need);
    if (err != SL_OK) {
        return err;
    }
    if (need > cap) {
        return SL_ERR_SIZE;
    }
    while (i < n) {
        const uint8_t code = in[i];
        size_t j;
        for (j = i + 1u; j < i + code; ++j) {
            out[o++] = in[j];
        }
        i += code;
        if (code != 0xFFu && i < n) {
            out[o++] = 0u;
        }
    }
    *out_len = o;
    return SL_OK;
}

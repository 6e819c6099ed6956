/* libFuzzer harness: COBS (comm/cobs.c). Any input is decoded (it must never read or write out
 * of bounds, and agree with sl_cobs_decoded_length), and encoded then decoded again: the round
 * trip must give the input back, the encoding must hold no 0x00 and fit SL_COBS_MAX_ENCODED. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "comm/cobs.h"

#define MAX_IN 4096u
#include "fuzz_check.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static uint8_t enc[SL_COBS_MAX_ENCODED(MAX_IN)];
    static uint8_t dec[MAX_IN + 1u];
    size_t n = size > MAX_IN ? MAX_IN : size;
    size_t enc_len = 0u, dec_len = 0u, len = 0u;

    /* 1. the input as an encoded block: decode must agree with decoded_length, and a decode
     * into a buffer one short must be refused SL_ERR_SIZE without writing past it */
    sl_err_t e_len = sl_cobs_decoded_length(data, n, &len);
    sl_err_t e_dec = sl_cobs_decode(data, n, dec, sizeof dec, &dec_len);
    CHECK(e_len == e_dec);
    if (e_dec == SL_OK) {
        CHECK(dec_len == len);
        CHECK(dec_len <= n);
        if (dec_len > 0u) {
            uint8_t *tight = malloc(dec_len - 1u + 1u); /* heap: ASan sees any overrun */
            size_t l2 = 0u;
            CHECK(tight != NULL);
            CHECK(sl_cobs_decode(data, n, tight, dec_len - 1u, &l2) == SL_ERR_SIZE);
            free(tight);
        }
        /* re-encoding the decoded bytes gives a block that decodes to them again */
        CHECK(sl_cobs_encode(dec, dec_len, enc, sizeof enc, &enc_len) == SL_OK);
        size_t l3 = 0u;
        static uint8_t dec2[MAX_IN + 1u];
        CHECK(sl_cobs_decode(enc, enc_len, dec2, sizeof dec2, &l3) == SL_OK);
        CHECK(l3 == dec_len && memcmp(dec2, dec, dec_len) == 0);
    } else {
        CHECK(e_dec == SL_ERR_COBS);
    }

    /* 2. the input as data: encode, check, decode back */
    {
        uint8_t *exact;
        const size_t max = SL_COBS_MAX_ENCODED(n);
        CHECK(sl_cobs_encode(data, n, enc, sizeof enc, &enc_len) == SL_OK);
        CHECK(enc_len >= 1u && enc_len <= max);
        CHECK(memchr(enc, 0, enc_len) == NULL);
        CHECK(sl_cobs_decode(enc, enc_len, dec, sizeof dec, &dec_len) == SL_OK);
        CHECK(dec_len == n && (n == 0u || memcmp(dec, data, n) == 0));
        /* into a heap buffer of exactly the encoded length: fits; one short: SL_ERR_SIZE */
        exact = malloc(enc_len);
        CHECK(exact != NULL);
        size_t l4 = 0u;
        CHECK(sl_cobs_encode(data, n, exact, enc_len, &l4) == SL_OK && l4 == enc_len);
        CHECK(memcmp(exact, enc, enc_len) == 0);
        CHECK(sl_cobs_encode(data, n, exact, enc_len - 1u, &l4) == SL_ERR_SIZE);
        free(exact);
    }
    return 0;
}

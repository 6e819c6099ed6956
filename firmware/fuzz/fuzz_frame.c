/* libFuzzer harness: serial framing (comm/frame.c). The input is
 *   1. one COBS block given to sl_frame_decode: an accepted frame must be what the DBC allows
 *      (known id, the DBC's length, payload beyond it zero) and encode back to the same block,
 *      between its two delimiters (wire = 0x00, COBS(raw), 0x00);
 *   2. a byte stream fed to sl_frame_stream_push: every message it yields must equal
 *      sl_frame_decode of the bytes since the previous 0x00, every rejection must be one of
 *      frame.h's codes;
 *   3. a message (seq, id, len, payload from the first 12 bytes) encoded (no 0x00 inside,
 *      one at each end) and decoded back.
 * Any violation traps (the fuzzer reports it as a crash). */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "comm/frame.h"

#include "fuzz_check.h"

static int is_rejection(sl_err_t e)
{
    return e == SL_ERR_COBS || e == SL_ERR_TRUNCATED || e == SL_ERR_OVERSIZE || e == SL_ERR_CRC ||
           e == SL_ERR_VERSION || e == SL_ERR_UNKNOWN_ID || e == SL_ERR_LENGTH;
}

static void check_msg(const sl_msg_t *m)
{
    const int dbc = sl_msg_dbc_length(m->id);
    CHECK(m->id <= SL_FRAME_ID_MAX);
    CHECK(dbc >= 0 && (int)m->len == dbc && m->len <= SL_FRAME_MAX_PAYLOAD);
    for (unsigned i = m->len; i < SL_FRAME_MAX_PAYLOAD; ++i) CHECK(m->data[i] == 0u);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    /* 1. one block */
    {
        sl_msg_t m;
        uint8_t seq = 0u;
        memset(&m, 0xA5, sizeof m);
        const sl_err_t e = sl_frame_decode(data, size, &m, &seq);
        if (e == SL_OK) {
            uint8_t wire[SL_FRAME_WIRE_MAX];
            size_t n = 0u;
            check_msg(&m);
            CHECK(sl_frame_encode(&m, seq, wire, sizeof wire, &n) == SL_OK);
            CHECK(n == size + 2u && wire[0] == 0u && memcmp(wire + 1, data, size) == 0 && wire[n - 1u] == 0u);
        } else {
            CHECK(is_rejection(e));
        }
    }
    /* 2. a stream, checked against per-block sl_frame_decode */
    {
        sl_frame_stream_t s;
        uint8_t block[4096];
        size_t bn = 0u;
        sl_frame_stream_init(&s);
        for (size_t i = 0u; i < size; ++i) {
            sl_msg_t m;
            uint8_t seq = 0u;
            memset(&m, 0x5A, sizeof m);
            const sl_err_t e = sl_frame_stream_push(&s, data[i], &m, &seq);
            if (data[i] != 0u) {
                if (bn < sizeof block) block[bn] = data[i];
                ++bn;
            }
            if (e == SL_OK) {
                sl_msg_t ref;
                uint8_t ref_seq = 0u;
                CHECK(data[i] == 0u); /* a message ends at its delimiter */
                check_msg(&m);
                CHECK(bn <= SL_FRAME_BLOCK_MAX);
                CHECK(sl_frame_decode(block, bn, &ref, &ref_seq) == SL_OK);
                CHECK(ref.id == m.id && ref.len == m.len && ref_seq == seq &&
                      memcmp(ref.data, m.data, sizeof m.data) == 0);
            } else if (e != SL_ERR_PENDING) {
                CHECK(is_rejection(e));
            }
            if (data[i] == 0u) bn = 0u;
        }
    }
    /* 3. encode a message built from the input, decode it back */
    if (size >= 4u) {
        sl_msg_t m, back;
        uint8_t wire[SL_FRAME_WIRE_MAX + 8u];
        size_t n = 0u;
        uint8_t seq = 0u;
        memset(&m, 0, sizeof m);
        m.id = (uint16_t)(((unsigned)data[1] << 8 | data[2]) & 0x0FFFu);
        m.len = (uint8_t)(data[3] & 0x0Fu);
        for (unsigned i = 0; i < SL_FRAME_MAX_PAYLOAD && 4u + i < size; ++i) m.data[i] = data[4u + i];
        const sl_err_t e = sl_frame_encode(&m, data[0], wire, sizeof wire, &n);
        if (m.id > SL_FRAME_ID_MAX) {
            CHECK(e == SL_ERR_RANGE);
        } else if (m.len > SL_FRAME_MAX_PAYLOAD) {
            CHECK(e == SL_ERR_OVERSIZE);
        } else {
            CHECK(e == SL_OK && n >= 3u && n <= SL_FRAME_WIRE_MAX && wire[0] == 0u && wire[n - 1u] == 0u);
            CHECK(memchr(wire + 1, 0, n - 2u) == NULL);
            for (unsigned i = m.len; i < SL_FRAME_MAX_PAYLOAD; ++i) m.data[i] = 0u;
            const sl_err_t d = sl_frame_decode(wire + 1, n - 2u, &back, &seq);
            const int dbc = sl_msg_dbc_length(m.id);
            if (dbc < 0) {
                CHECK(d == SL_ERR_UNKNOWN_ID);
            } else if (dbc != (int)m.len) {
                CHECK(d == SL_ERR_LENGTH);
            } else {
                CHECK(d == SL_OK && seq == data[0] && back.id == m.id && back.len == m.len &&
                      memcmp(back.data, m.data, sizeof m.data) == 0);
            }
        }
    }
    return 0;
}

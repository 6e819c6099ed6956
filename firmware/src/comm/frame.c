/* Serial framing: see frame.h and protocol/SERIAL.md.
 *
 * Rejection order (the first failing check wins; host/protocol/framing.py uses the same):
 *   1. SL_ERR_COBS       0x00 inside the block, or a code byte that runs past its end
 *   2. raw length        raw < 7: TRUNCATED; raw > 15 or length byte > 8: OVERSIZE;
 *                        raw != 7 + length byte: TRUNCATED if short, OVERSIZE if long
 *   3. SL_ERR_CRC
 *   4. SL_ERR_VERSION
 *   5. SL_ERR_UNKNOWN_ID id not in the DBC
 *   6. SL_ERR_LENGTH     length differs from the DBC's
 * No allocation; every buffer is sized by the macros of frame.h. */
#include "frame.h"
#include "crc16.h"

sl_err_t sl_frame_encode(const sl_msg_t *msg, uint8_t seq, uint8_t *out, size_t cap, size_t *out_len)
{
    uint8_t raw[SL_FRAME_RAW_MAX];
    size_t n;
    size_t enc_len = 0u;
    uint16_t crc;
    uint8_t i;
    sl_err_t err;

    if (msg == NULL || out == NULL || out_len == NULL) {
        return SL_ERR_NULL;
    }
    if (msg->id > SL_FRAME_ID_MAX) {
        return SL_ERR_RANGE;
    }
    if (msg->len > SL_FRAME_MAX_PAYLOAD) {
        return SL_ERR_OVERSIZE;
    }
    raw[0] = (uint8_t)SL_FRAME_VERSION;
    raw[1] = seq;
    raw[2] = (uint8_t)(msg->id >> 8);
    raw[3] = (uint8_t)(msg->id & 0xFFu);
    raw[4] = msg->len;
    for (i = 0u; i < msg->len; ++i) {
        raw[SL_FRAME_HEADER + i] = msg->data[i];
    }
    n = SL_FRAME_HEADER + (size_t)msg->len;
    crc = sl_crc16_ccitt_false(raw, n);
    raw[n] = (uint8_t)(crc >> 8);
    raw[n + 1u] = (uint8_t)(crc & 0xFFu);
    n += 2u;
    if (cap < 2u) {
        return SL_ERR_SIZE;
    }
    /* leading delimiter: ends whatever the receiver holds (noise, a frame cut short) */
    out[0] = 0u;
    err = sl_cobs_encode(raw, n, out + 1u, cap - 2u, &enc_len); /* room for both delimiters */
    if (err != SL_OK) {
        return err;
    }
    out[enc_len + 1u] = 0u;
    *out_len = enc_len + 2u;
    return SL_OK;
}

sl_err_t sl_frame_decode(const uint8_t *in, size_t n, sl_msg_t *msg, uint8_t *seq)
{
    uint8_t raw[SL_FRAME_RAW_MAX];
    size_t raw_len = 0u;
    size_t need;
    uint8_t len;
    uint16_t id;
    uint16_t crc_wire;
    int dbc_len;
    uint8_t i;
    sl_err_t err;

    if (msg == NULL || (in == NULL && n > 0u)) {
        return SL_ERR_NULL;
    }
    /* 1. COBS: validate the whole block (any length) before looking at sizes */
    err = sl_cobs_decoded_length(in, n, &raw_len);
    if (err != SL_OK) {
        return err;
    }
    /* 2. raw length checks */
    if (raw_len < SL_FRAME_RAW_MIN) {
        return SL_ERR_TRUNCATED;
    }
    if (raw_len > SL_FRAME_RAW_MAX) {
        return SL_ERR_OVERSIZE;
    }
    err = sl_cobs_decode(in, n, raw, sizeof(raw), &raw_len);
    if (err != SL_OK) {
        return err; /* not reached: validated above */
    }
    len = raw[4];
    if (len > SL_FRAME_MAX_PAYLOAD) {
        return SL_ERR_OVERSIZE;
    }
    need = SL_FRAME_RAW_MIN + (size_t)len;
    if (raw_len < need) {
        return SL_ERR_TRUNCATED;
    }
    if (raw_len > need) {
        return SL_ERR_OVERSIZE;
    }
    /* 3. CRC over version..payload, big-endian on the wire */
    crc_wire = (uint16_t)(((uint16_t)raw[raw_len - 2u] << 8) | (uint16_t)raw[raw_len - 1u]);
    if (sl_crc16_ccitt_false(raw, raw_len - 2u) != crc_wire) {
        return SL_ERR_CRC;
    }
    /* 4. version */
    if (raw[0] != (uint8_t)SL_FRAME_VERSION) {
        return SL_ERR_VERSION;
    }
    /* 5. id known to the DBC (ids above 11 bits are never in it) */
    id = (uint16_t)(((uint16_t)raw[2] << 8) | (uint16_t)raw[3]);
    dbc_len = (id <= SL_FRAME_ID_MAX) ? sl_msg_dbc_length(id) : -1;
    if (dbc_len < 0) {
        return SL_ERR_UNKNOWN_ID;
    }
    /* 6. length as the DBC says */
    if ((int)len != dbc_len) {
        return SL_ERR_LENGTH;
    }
    msg->id = id;
    msg->len = len;
    for (i = 0u; i < SL_FRAME_MAX_PAYLOAD; ++i) {
        msg->data[i] = (i < len) ? raw[SL_FRAME_HEADER + i] : 0u;
    }
    if (seq != NULL) {
        *seq = raw[1];
    }
    return SL_OK;
}

void sl_frame_stream_init(sl_frame_stream_t *s)
{
    if (s == NULL) {
        return;
    }
    s->n = 0u;
    s->overflow = 0u;
}

sl_err_t sl_frame_stream_push(sl_frame_stream_t *s, uint8_t byte, sl_msg_t *msg, uint8_t *seq)
{
    size_t n;

    if (s == NULL || msg == NULL) {
        return SL_ERR_NULL;
    }
    if (byte != 0u) {
        if (s->overflow != 0u) {
            return SL_ERR_PENDING; /* drop the rest of an oversized frame */
        }
        if (s->n >= SL_FRAME_BLOCK_MAX) {
            s->overflow = 1u;
            s->n = 0u;
            return SL_ERR_PENDING;
        }
        s->buf[s->n++] = byte;
        return SL_ERR_PENDING;
    }
    /* delimiter: the frame ends here, whatever it was; the next byte starts a new one */
    if (s->overflow != 0u) {
        s->overflow = 0u;
        s->n = 0u;
        return SL_ERR_OVERSIZE;
    }
    n = s->n;
    s->n = 0u;
    if (n == 0u) {
        return SL_ERR_PENDING; /* empty frame */
    }
    return sl_frame_decode(s->buf, n, msg, seq);
}

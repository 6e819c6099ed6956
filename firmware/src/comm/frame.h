/* Serial framing (protocol/SERIAL.md):
 *   raw    = [version, sequence, id_hi, id_lo, length, payload(length), crc_hi, crc_lo]
 *   crc    = CRC-16/CCITT-FALSE over version..payload, big-endian on the wire
 *   id     = 11-bit standard CAN id, big-endian
 *   wire   = 0x00, COBS(raw), 0x00: a delimiter before and after every frame, so whatever a
 *            receiver holds (noise, a frame cut short) ends before the frame starts
 * A frame is accepted only if it decodes, its CRC matches, its version is SL_FRAME_VERSION, its
 * id is in the DBC and its length is the DBC's length for that id. */
#ifndef SL_FRAME_H
#define SL_FRAME_H

#include <stddef.h>
#include <stdint.h>
#include "../core/sl_error.h"
#include "cobs.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SL_FRAME_VERSION 1u
#define SL_FRAME_MAX_PAYLOAD 8u
#define SL_FRAME_HEADER 5u
#define SL_FRAME_RAW_MAX (SL_FRAME_HEADER + SL_FRAME_MAX_PAYLOAD + 2u)            /* 15 */
#define SL_FRAME_RAW_MIN (SL_FRAME_HEADER + 2u)                                   /* 7 */
/* Largest COBS block (without delimiters) of a valid frame; the stream decoder rejects a
 * longer block OVERSIZE at its delimiter without decoding it. */
#define SL_FRAME_BLOCK_MAX (SL_COBS_MAX_ENCODED(SL_FRAME_RAW_MAX))                 /* 16 */
/* Largest wire form: leading 0x00, the block, trailing 0x00. */
#define SL_FRAME_WIRE_MAX (SL_FRAME_BLOCK_MAX + 2u)                                /* 18 */
#define SL_FRAME_ID_MAX 0x7FFu                                                      /* 11-bit */

/* One CAN-style message: what both transports carry. */
typedef struct {
    uint16_t id;
    uint8_t len;
    uint8_t data[SL_FRAME_MAX_PAYLOAD];
} sl_msg_t;

/* Length the DBC gives for an id, or -1 if the id is not in the DBC. Implemented in
 * comm/msg_table.c from the cantools-generated header. */
int sl_msg_dbc_length(uint16_t id);

/* Encodes msg with sequence number seq into out as its wire form: 0x00, COBS(raw), 0x00
 * (*out_len = block + 2, at most SL_FRAME_WIRE_MAX). SL_ERR_SIZE if cap is short. */
sl_err_t sl_frame_encode(const sl_msg_t *msg, uint8_t seq, uint8_t *out, size_t cap, size_t *out_len);
/* Decodes one frame given as its COBS block, without delimiters. On success fills msg and *seq.
 * Rejections: SL_ERR_COBS, SL_ERR_TRUNCATED, SL_ERR_OVERSIZE, SL_ERR_CRC, SL_ERR_VERSION,
 * SL_ERR_UNKNOWN_ID, SL_ERR_LENGTH. */
sl_err_t sl_frame_decode(const uint8_t *in, size_t n, sl_msg_t *msg, uint8_t *seq);

/* Byte-stream decoder: feed bytes one at a time. */
typedef struct {
    uint8_t buf[SL_FRAME_BLOCK_MAX];
    size_t n;
    uint8_t overflow; /* the current block grew past SL_FRAME_BLOCK_MAX: it is rejected OVERSIZE at its delimiter */
} sl_frame_stream_t;

void sl_frame_stream_init(sl_frame_stream_t *s);
/* Returns SL_ERR_PENDING until a delimiter arrives; then SL_OK with msg/seq filled, or the
 * rejection reason. Empty frames (two delimiters in a row: the leading delimiter of every
 * frame after the previous one's trailing one) are skipped silently (SL_ERR_PENDING). Every
 * rejection at a delimiter means the bytes since the previous delimiter were discarded: the
 * receiver resynchronised there (the firmware counts it, fw_on_link_error). */
sl_err_t sl_frame_stream_push(sl_frame_stream_t *s, uint8_t byte, sl_msg_t *msg, uint8_t *seq);

#ifdef __cplusplus
}
#endif

#endif

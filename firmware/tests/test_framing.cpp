// Serial framing (comm/cobs.c, crc16.c, frame.c) against the byte vectors of protocol/vectors/
// (cobs.tsv, crc.tsv, frames.tsv, bad_frames.tsv), and the stream decoder on split, garbage,
// overflowing and empty frames. The vectors are read at run time; a file with no rows fails.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <string>
#include <vector>

extern "C" {
#include "comm/cobs.h"
#include "comm/crc16.h"
#include "comm/frame.h"
#include "core/sl_error.h"
}

#include "vector_tsv.h"

#ifndef SL_REPO_ROOT
#error "SL_REPO_ROOT must be defined (the repository root, a string literal)"
#endif

namespace {

using Bytes = std::vector<uint8_t>;

struct Tsv {
    std::vector<std::string> columns;
    std::vector<std::map<std::string, std::string>> rows;
    std::string error;
};

Tsv read_tsv(const std::string &name)
{
    const sl_vectors::Table t = sl_vectors::read(name);
    return Tsv{t.columns, t.maps(), t.error};
}

Bytes unhex(const std::string &h) { return sl_vectors::unhex(h); }

std::string hex(const uint8_t *p, size_t n)
{
    static const char *d = "0123456789abcdef";
    std::string s;
    for (size_t i = 0; i < n; ++i) {
        s += d[p[i] >> 4];
        s += d[p[i] & 15];
    }
    return s;
}
std::string hex(const Bytes &b) { return hex(b.data(), b.size()); }

// rejection reason strings of bad_frames.tsv (shared with host/protocol/framing.py)
sl_err_t reason_code(const std::string &r)
{
    static const std::map<std::string, sl_err_t> m = {
        {"cobs_error", SL_ERR_COBS},     {"truncated", SL_ERR_TRUNCATED},   {"oversized", SL_ERR_OVERSIZE},
        {"bad_crc", SL_ERR_CRC},         {"bad_version", SL_ERR_VERSION},   {"unknown_id", SL_ERR_UNKNOWN_ID},
        {"bad_length", SL_ERR_LENGTH},
    };
    auto it = m.find(r);
    EXPECT_NE(it, m.end()) << "unknown reason " << r;
    return it == m.end() ? SL_ERR_COUNT : it->second;
}

Tsv load(const char *name)
{
    Tsv t = read_tsv(name);
    EXPECT_TRUE(t.error.empty()) << t.error;
    EXPECT_GT(t.rows.size(), 0u) << name << " holds no vectors";
    return t;
}

// ---- COBS ----------------------------------------------------------------------------------

TEST(SerialCobs, Vectors)
{
    Tsv t = load("cobs.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    for (auto &r : t.rows) {
        SCOPED_TRACE(r["description"]);
        const Bytes dec = unhex(r["decoded"]), enc = unhex(r["encoded"]);
        std::vector<uint8_t> out(SL_COBS_MAX_ENCODED(dec.size()) + 1u);
        size_t n = 0;
        ASSERT_EQ(sl_cobs_encode(dec.data(), dec.size(), out.data(), out.size(), &n), SL_OK);
        EXPECT_EQ(hex(out.data(), n), r["encoded"]);
        EXPECT_LE(n, SL_COBS_MAX_ENCODED(dec.size()));
        // the exact capacity is enough, one less is not
        ASSERT_EQ(sl_cobs_encode(dec.data(), dec.size(), out.data(), enc.size(), &n), SL_OK);
        EXPECT_EQ(sl_cobs_encode(dec.data(), dec.size(), out.data(), enc.size() - 1u, &n), SL_ERR_SIZE);

        std::vector<uint8_t> back(dec.size() + 1u);
        ASSERT_EQ(sl_cobs_decode(enc.data(), enc.size(), back.data(), back.size(), &n), SL_OK);
        EXPECT_EQ(hex(back.data(), n), r["decoded"]);
        size_t len = 99;
        ASSERT_EQ(sl_cobs_decoded_length(enc.data(), enc.size(), &len), SL_OK);
        EXPECT_EQ(len, dec.size());
        if (!dec.empty()) {
            EXPECT_EQ(sl_cobs_decode(enc.data(), enc.size(), back.data(), dec.size() - 1u, &n), SL_ERR_SIZE);
        }
    }
}

TEST(SerialCobs, PublishedExamples)
{
    struct {
        Bytes in;
        const char *out;
    } cases[] = {
        {{0x00}, "0101"},
        {{0x00, 0x00}, "010101"},
        {{0x11, 0x22, 0x00, 0x33}, "0311220233"},
        {{0x11, 0x22, 0x33, 0x44}, "0511223344"},
    };
    for (auto &c : cases) {
        uint8_t out[16];
        size_t n = 0;
        ASSERT_EQ(sl_cobs_encode(c.in.data(), c.in.size(), out, sizeof(out), &n), SL_OK);
        EXPECT_EQ(hex(out, n), c.out);
    }
    Bytes run(255);
    for (size_t i = 0; i < run.size(); ++i) run[i] = static_cast<uint8_t>(i + 1);  // 01..ff
    uint8_t out[300];
    size_t n = 0;
    ASSERT_EQ(sl_cobs_encode(run.data(), 254, out, sizeof(out), &n), SL_OK);
    ASSERT_EQ(n, 255u);
    EXPECT_EQ(out[0], 0xFF);
    EXPECT_EQ(std::memcmp(out + 1, run.data(), 254), 0);
    ASSERT_EQ(sl_cobs_encode(run.data(), 255, out, sizeof(out), &n), SL_OK);
    ASSERT_EQ(n, 257u);
    EXPECT_EQ(out[0], 0xFF);
    EXPECT_EQ(out[255], 0x02);
    EXPECT_EQ(out[256], 0xFF);
}

TEST(SerialCobs, RejectsMalformedBlocks)
{
    const Bytes bad[] = {{0x05, 0x11, 0x22}, {0xFF, 0x01}, {0x03, 0x11, 0x00}, {0x00}, {0x02, 0x11, 0x03, 0x01}};
    for (const auto &b : bad) {
        uint8_t out[16];
        size_t n = 0;
        EXPECT_EQ(sl_cobs_decode(b.data(), b.size(), out, sizeof(out), &n), SL_ERR_COBS) << hex(b);
        EXPECT_EQ(sl_cobs_decode(b.data(), b.size(), out, 0, &n), SL_ERR_COBS) << "COBS before SIZE";
        EXPECT_EQ(sl_cobs_decoded_length(b.data(), b.size(), &n), SL_ERR_COBS) << hex(b);
    }
}

TEST(SerialCobs, RoundTripAllLengths)
{
    static uint8_t in[600], enc[SL_COBS_MAX_ENCODED(600u)], dec[600];
    const uint8_t fills[] = {0x00, 0x01, 0xFF};
    for (uint8_t fill : fills) {
        for (size_t n = 0; n <= 600; ++n) {
            for (size_t i = 0; i < n; ++i) in[i] = (fill == 0x01) ? static_cast<uint8_t>(i % 7u) : fill;
            size_t e = 0, d = 0;
            ASSERT_EQ(sl_cobs_encode(in, n, enc, sizeof(enc), &e), SL_OK) << n;
            ASSERT_LE(e, SL_COBS_MAX_ENCODED(n));
            for (size_t i = 0; i < e; ++i) ASSERT_NE(enc[i], 0u);
            ASSERT_EQ(sl_cobs_decode(enc, e, dec, sizeof(dec), &d), SL_OK) << n;
            ASSERT_EQ(d, n);
            ASSERT_EQ(std::memcmp(in, dec, n), 0);
        }
    }
}

TEST(SerialCobs, NullArguments)
{
    uint8_t b[4] = {1, 2, 3, 4};
    size_t n = 0;
    EXPECT_EQ(sl_cobs_encode(nullptr, 1, b, 4, &n), SL_ERR_NULL);
    EXPECT_EQ(sl_cobs_encode(b, 1, nullptr, 4, &n), SL_ERR_NULL);
    EXPECT_EQ(sl_cobs_encode(b, 1, b, 4, nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_cobs_encode(b, 1, b, 0, &n), SL_ERR_SIZE);
    EXPECT_EQ(sl_cobs_decode(nullptr, 1, b, 4, &n), SL_ERR_NULL);
    EXPECT_EQ(sl_cobs_decode(b, 1, b, 4, nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_cobs_decoded_length(b, 1, nullptr), SL_ERR_NULL);
    ASSERT_EQ(sl_cobs_decode(b, 0, b, 4, &n), SL_OK);  // an empty block decodes to nothing
    EXPECT_EQ(n, 0u);
}

// ---- CRC -----------------------------------------------------------------------------------

TEST(SerialCrc, Vectors)
{
    Tsv t = load("crc.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    for (auto &r : t.rows) {
        SCOPED_TRACE(r["description"]);
        const Bytes d = unhex(r["data"]);
        EXPECT_EQ(sl_crc16_ccitt_false(d.data(), d.size()),
                  static_cast<uint16_t>(std::strtoul(r["crc"].c_str(), nullptr, 16)));
    }
}

TEST(SerialCrc, CheckValue)
{
    const char *s = "123456789";
    EXPECT_EQ(sl_crc16_ccitt_false(reinterpret_cast<const uint8_t *>(s), 9), 0x29B1u);
    EXPECT_EQ(sl_crc16_ccitt_false(nullptr, 0), 0xFFFFu);
}

// ---- frames --------------------------------------------------------------------------------

TEST(SerialFrame, GoodVectorsEncodeAndDecode)
{
    Tsv t = load("frames.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    for (auto &r : t.rows) {
        SCOPED_TRACE(r["message"] + " seq " + r["seq"]);
        const Bytes payload = unhex(r["payload"]), wire = unhex(r["wire"]);
        ASSERT_GE(wire.size(), 3u);
        ASSERT_EQ(wire.front(), 0u);  // the leading delimiter (SERIAL.md 1.3)
        ASSERT_EQ(wire.back(), 0u);
        sl_msg_t msg;
        std::memset(&msg, 0, sizeof(msg));
        msg.id = static_cast<uint16_t>(std::stoul(r["id"]));
        msg.len = static_cast<uint8_t>(payload.size());
        std::memcpy(msg.data, payload.data(), payload.size());
        const uint8_t seq = static_cast<uint8_t>(std::stoul(r["seq"]));

        uint8_t out[SL_FRAME_WIRE_MAX];
        size_t n = 0;
        ASSERT_EQ(sl_frame_encode(&msg, seq, out, sizeof(out), &n), SL_OK);
        EXPECT_EQ(hex(out, n), r["wire"]);
        EXPECT_LE(n, static_cast<size_t>(SL_FRAME_WIRE_MAX));
        EXPECT_EQ(sl_frame_encode(&msg, seq, out, n - 1u, &n), SL_ERR_SIZE);

        sl_msg_t got;
        std::memset(&got, 0xEE, sizeof(got));
        uint8_t got_seq = 0;
        ASSERT_EQ(sl_frame_decode(wire.data() + 1, wire.size() - 2u, &got, &got_seq), SL_OK);
        EXPECT_EQ(got_seq, seq);
        EXPECT_EQ(got.id, msg.id);
        EXPECT_EQ(got.len, msg.len);
        EXPECT_EQ(hex(got.data, got.len), r["payload"]);
        for (size_t i = got.len; i < SL_FRAME_MAX_PAYLOAD; ++i) EXPECT_EQ(got.data[i], 0u);
    }
}

TEST(SerialFrame, BadVectorsRejectedWithTheirReason)
{
    Tsv t = load("bad_frames.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    std::map<sl_err_t, int> seen;
    for (auto &r : t.rows) {
        SCOPED_TRACE(r["reason"] + ": " + r["description"]);
        const Bytes wire = unhex(r["wire"]);
        ASSERT_GE(wire.size(), 1u);
        ASSERT_EQ(wire.back(), 0u);
        sl_msg_t msg;
        std::memset(&msg, 0x11, sizeof(msg));
        uint8_t seq = 0x22;
        const sl_err_t want = reason_code(r["reason"]);
        EXPECT_EQ(sl_frame_decode(wire.data(), wire.size() - 1u, &msg, &seq), want)
            << sl_err_str(sl_frame_decode(wire.data(), wire.size() - 1u, &msg, &seq));
        EXPECT_EQ(seq, 0x22) << "outputs untouched on rejection";
        EXPECT_EQ(msg.id, 0x1111) << "outputs untouched on rejection";
        ++seen[want];
    }
    for (sl_err_t e : {SL_ERR_COBS, SL_ERR_TRUNCATED, SL_ERR_OVERSIZE, SL_ERR_CRC, SL_ERR_VERSION,
                       SL_ERR_UNKNOWN_ID, SL_ERR_LENGTH}) {
        EXPECT_GT(seen[e], 0) << "bad_frames.tsv has no " << sl_err_str(e) << " vector";
    }
}

TEST(SerialFrame, EncodeArgumentChecks)
{
    sl_msg_t msg;
    std::memset(&msg, 0, sizeof(msg));
    uint8_t out[SL_FRAME_WIRE_MAX];
    size_t n = 0;
    msg.id = 0x10;
    msg.len = 9;
    EXPECT_EQ(sl_frame_encode(&msg, 0, out, sizeof(out), &n), SL_ERR_OVERSIZE);
    msg.len = 8;
    msg.id = 0x800;
    EXPECT_EQ(sl_frame_encode(&msg, 0, out, sizeof(out), &n), SL_ERR_RANGE);
    msg.id = 0x10;
    EXPECT_EQ(sl_frame_encode(nullptr, 0, out, sizeof(out), &n), SL_ERR_NULL);
    EXPECT_EQ(sl_frame_encode(&msg, 0, nullptr, sizeof(out), &n), SL_ERR_NULL);
    EXPECT_EQ(sl_frame_encode(&msg, 0, out, sizeof(out), nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_frame_encode(&msg, 0, out, 0, &n), SL_ERR_SIZE);
    EXPECT_EQ(sl_frame_encode(&msg, 0, out, 1, &n), SL_ERR_SIZE);
    // worst case (8 zero bytes, seq 0) fits SL_FRAME_WIRE_MAX: 0x00, a 16-byte block, 0x00
    ASSERT_EQ(sl_frame_encode(&msg, 0, out, sizeof(out), &n), SL_OK);
    EXPECT_EQ(n, static_cast<size_t>(SL_FRAME_WIRE_MAX));
    EXPECT_EQ(n - 2u, static_cast<size_t>(SL_FRAME_BLOCK_MAX));
    EXPECT_EQ(out[0], 0u);
    EXPECT_EQ(out[n - 1u], 0u);
    EXPECT_EQ(std::memchr(out + 1, 0, n - 2u), nullptr);
}

TEST(SerialFrame, DecodeEdgeCases)
{
    sl_msg_t msg;
    uint8_t seq = 0;
    EXPECT_EQ(sl_frame_decode(nullptr, 0, &msg, &seq), SL_ERR_TRUNCATED);  // empty block
    const uint8_t b[2] = {0x01, 0x01};
    EXPECT_EQ(sl_frame_decode(b, 2, nullptr, &seq), SL_ERR_NULL);
    EXPECT_EQ(sl_frame_decode(nullptr, 2, &msg, &seq), SL_ERR_NULL);
    // seq is optional
    Tsv t = load("frames.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    const Bytes wire = unhex(t.rows[0]["wire"]);
    EXPECT_EQ(sl_frame_decode(wire.data() + 1, wire.size() - 2u, &msg, nullptr), SL_OK);
    // a long block with a COBS error is a COBS error (checked before any length)
    Bytes longbad(40, 0x07);  // codes at 0, 7, ..., 35: the last runs past 40
    EXPECT_EQ(sl_frame_decode(longbad.data(), longbad.size(), &msg, &seq), SL_ERR_COBS);
    // a long valid block is oversized
    Bytes longok(40, 0x01);
    EXPECT_EQ(sl_frame_decode(longok.data(), longok.size(), &msg, &seq), SL_ERR_OVERSIZE);
}

// ---- stream decoder ------------------------------------------------------------------------

struct Got {
    std::vector<std::string> frames;  // "seq:id:payload"
    std::map<sl_err_t, int> rejected;
};

void push_all(sl_frame_stream_t *s, const Bytes &data, Got *g)
{
    for (uint8_t b : data) {
        sl_msg_t msg;
        uint8_t seq = 0;
        const sl_err_t e = sl_frame_stream_push(s, b, &msg, &seq);
        if (e == SL_ERR_PENDING) continue;
        if (e == SL_OK) {
            g->frames.push_back(std::to_string(seq) + ":" + std::to_string(msg.id) + ":" + hex(msg.data, msg.len));
        } else {
            ++g->rejected[e];
        }
    }
}

// good and bad vectors interleaved, with a leading delimiter and some empty frames
void mixed_stream(Bytes *data, std::vector<std::string> *expect, std::map<sl_err_t, int> *reasons)
{
    Tsv good = load("frames.tsv"), bad = load("bad_frames.tsv");
    data->assign(1, 0x00);
    const size_t n = std::max(good.rows.size(), bad.rows.size());
    for (size_t i = 0; i < n; ++i) {
        if (i < good.rows.size()) {
            auto &r = good.rows[i];
            const Bytes w = unhex(r["wire"]);
            data->insert(data->end(), w.begin(), w.end());
            expect->push_back(r["seq"] + ":" + r["id"] + ":" + r["payload"]);
        }
        if (i < bad.rows.size()) {
            auto &r = bad.rows[i];
            const Bytes w = unhex(r["wire"]);
            data->insert(data->end(), w.begin(), w.end());
            ++(*reasons)[reason_code(r["reason"])];
        }
        if (i % 5 == 0) {
            data->push_back(0x00);
            data->push_back(0x00);
        }
    }
}

TEST(SerialStream, MixedGoodAndBadFrames)
{
    Bytes data;
    std::vector<std::string> expect;
    std::map<sl_err_t, int> reasons;
    mixed_stream(&data, &expect, &reasons);
    ASSERT_GT(expect.size(), 0u);
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    Got g;
    push_all(&s, data, &g);
    EXPECT_EQ(g.frames, expect);
    EXPECT_EQ(g.rejected, reasons);
}

TEST(SerialStream, SplitAtEveryByteBoundary)
{
    Bytes data;
    std::vector<std::string> expect;
    std::map<sl_err_t, int> reasons;
    mixed_stream(&data, &expect, &reasons);
    for (size_t k = 0; k <= data.size(); ++k) {
        sl_frame_stream_t s;
        sl_frame_stream_init(&s);
        Got g;
        push_all(&s, Bytes(data.begin(), data.begin() + static_cast<long>(k)), &g);
        push_all(&s, Bytes(data.begin() + static_cast<long>(k), data.end()), &g);
        ASSERT_EQ(g.frames, expect) << "split at " << k;
        ASSERT_EQ(g.rejected, reasons) << "split at " << k;
    }
}

TEST(SerialStream, JoinAtEveryByteOffset)
{
    // A receiver that starts listening at any byte of the stream: the partial frame it joined
    // is rejected once (or skipped if it joined on a delimiter), every later frame is decoded
    // exactly as from the start.
    Tsv good = load("frames.tsv"), bad = load("bad_frames.tsv");
    struct Seg {
        size_t start, end;  // [start, end): the block; data[end] is its delimiter
        std::string frame;  // expected "seq:id:payload", empty for a bad frame
    };
    Bytes data;
    std::vector<Seg> segs;
    const size_t n = std::max(good.rows.size(), bad.rows.size());
    for (size_t i = 0; i < n; ++i) {
        if (i < good.rows.size()) {
            auto &r = good.rows[i];
            const Bytes w = unhex(r["wire"]);
            // after its leading delimiter
            segs.push_back({data.size() + 1u, data.size() + w.size() - 1u, r["seq"] + ":" + r["id"] + ":" + r["payload"]});
            data.insert(data.end(), w.begin(), w.end());
        }
        if (i < bad.rows.size()) {
            const Bytes w = unhex(bad.rows[i]["wire"]);
            segs.push_back({data.size(), data.size() + w.size() - 1u, ""});
            data.insert(data.end(), w.begin(), w.end());
        }
    }
    for (size_t k = 0; k < data.size(); ++k) {
        std::vector<std::string> want;
        int want_rejected = 0;
        for (const auto &sg : segs) {
            if (sg.start >= k) {
                if (sg.frame.empty()) {
                    ++want_rejected;
                } else {
                    want.push_back(sg.frame);
                }
            } else if (k < sg.end) {
                ++want_rejected;  // joined inside this block
            }
        }
        sl_frame_stream_t s;
        sl_frame_stream_init(&s);
        Got g;
        push_all(&s, Bytes(data.begin() + static_cast<long>(k), data.end()), &g);
        int rejected = 0;
        for (auto &kv : g.rejected) rejected += kv.second;
        ASSERT_EQ(g.frames, want) << "joined at " << k;
        ASSERT_EQ(rejected, want_rejected) << "joined at " << k;
    }
}

TEST(SerialStream, GarbageBeforeFirstDelimiterThenResync)
{
    Tsv t = load("frames.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    const Bytes w = unhex(t.rows[0]["wire"]);
    Bytes data(w.begin() + 5, w.end());  // joined half-way through a frame
    data.insert(data.end(), w.begin(), w.end());
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    Got g;
    push_all(&s, data, &g);
    ASSERT_EQ(g.frames.size(), 1u);
    EXPECT_EQ(g.frames[0], t.rows[0]["seq"] + ":" + t.rows[0]["id"] + ":" + t.rows[0]["payload"]);
    int total = 0;
    for (auto &kv : g.rejected) total += kv.second;
    EXPECT_EQ(total, 1);
}

TEST(SerialStream, GarbageRightBeforeAFrameCostsOnlyItself)
{
    // Noise with no 0x00 in it, then a frame as sl_frame_encode sends it: the frame's leading
    // delimiter ends the noise (rejected once, a resync), the frame decodes. Without the
    // leading delimiter the noise merges into the frame's block and the frame is lost.
    Tsv t = load("frames.tsv");
    ASSERT_GT(t.rows.size(), 0u);
    for (size_t noise_len : {1u, 3u, 15u, 16u, 17u, 200u}) {
        SCOPED_TRACE(noise_len);
        sl_msg_t m;
        std::memset(&m, 0, sizeof(m));
        const Bytes payload = unhex(t.rows[0]["payload"]);
        m.id = static_cast<uint16_t>(std::stoul(t.rows[0]["id"]));
        m.len = static_cast<uint8_t>(payload.size());
        std::memcpy(m.data, payload.data(), payload.size());
        uint8_t out[SL_FRAME_WIRE_MAX];
        size_t n = 0;
        ASSERT_EQ(sl_frame_encode(&m, 7, out, sizeof(out), &n), SL_OK);
        Bytes data;
        for (size_t i = 0; i < noise_len; ++i) data.push_back(static_cast<uint8_t>(0x80u + (i * 37u) % 127u));
        data.insert(data.end(), out, out + n);
        sl_frame_stream_t s;
        sl_frame_stream_init(&s);
        Got g;
        push_all(&s, data, &g);
        ASSERT_EQ(g.frames.size(), 1u);
        EXPECT_EQ(g.frames[0], "7:" + t.rows[0]["id"] + ":" + t.rows[0]["payload"]);
        int total = 0;
        for (auto &kv : g.rejected) total += kv.second;
        EXPECT_EQ(total, 1);
    }
}

TEST(SerialStream, OverflowIsOversizedAtDelimiterThenResync)
{
    Tsv t = load("frames.tsv");
    ASSERT_GT(t.rows.size(), 1u);
    const Bytes w = unhex(t.rows[1]["wire"]);
    const std::string want = t.rows[1]["seq"] + ":" + t.rows[1]["id"] + ":" + t.rows[1]["payload"];
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    Got g;
    push_all(&s, Bytes(1000, 0x07), &g);
    EXPECT_TRUE(g.rejected.empty()) << "nothing reported before the delimiter";
    EXPECT_LE(s.n, static_cast<size_t>(SL_FRAME_WIRE_MAX));
    Bytes tail(1, 0x00);
    tail.insert(tail.end(), w.begin(), w.end());
    push_all(&s, tail, &g);
    EXPECT_EQ(g.rejected[SL_ERR_OVERSIZE], 1);
    ASSERT_EQ(g.frames.size(), 1u);
    EXPECT_EQ(g.frames[0], want);

    // exactly SL_FRAME_BLOCK_MAX bytes is decoded; one more is oversized without decoding
    Got h;
    Bytes b16(SL_FRAME_BLOCK_MAX, 0x05);
    b16.push_back(0x00);
    push_all(&s, b16, &h);
    EXPECT_EQ(h.rejected[SL_ERR_COBS], 1);
    Bytes b17(SL_FRAME_BLOCK_MAX + 1u, 0x05);
    b17.push_back(0x00);
    push_all(&s, b17, &h);
    EXPECT_EQ(h.rejected[SL_ERR_OVERSIZE], 1);
    push_all(&s, w, &h);
    ASSERT_EQ(h.frames.size(), 1u);
    EXPECT_EQ(h.frames[0], want);
}

TEST(SerialStream, EmptyFramesAreSkipped)
{
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    sl_msg_t msg;
    uint8_t seq;
    for (int i = 0; i < 10; ++i) EXPECT_EQ(sl_frame_stream_push(&s, 0x00, &msg, &seq), SL_ERR_PENDING);
    EXPECT_EQ(sl_frame_stream_push(nullptr, 0x00, &msg, &seq), SL_ERR_NULL);
    EXPECT_EQ(sl_frame_stream_push(&s, 0x00, nullptr, &seq), SL_ERR_NULL);
}

TEST(SerialStream, EncodeDecodeEveryDbcLength)
{
    // every id the DBC knows, framed by sl_frame_encode and read back by the stream decoder
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    int frames = 0;
    uint8_t seq = 0;
    for (uint32_t id = 0; id <= SL_FRAME_ID_MAX; ++id) {
        const int len = sl_msg_dbc_length(static_cast<uint16_t>(id));
        if (len < 0) continue;
        sl_msg_t m;
        std::memset(&m, 0, sizeof(m));
        m.id = static_cast<uint16_t>(id);
        m.len = static_cast<uint8_t>(len);
        for (int i = 0; i < len; ++i) m.data[i] = static_cast<uint8_t>((id * 7u + static_cast<uint32_t>(i)) & 0xFFu);
        uint8_t out[SL_FRAME_WIRE_MAX];
        size_t n = 0;
        ASSERT_EQ(sl_frame_encode(&m, seq, out, sizeof(out), &n), SL_OK);
        for (size_t i = 0; i < n; ++i) {
            sl_msg_t got;
            uint8_t got_seq = 0;
            const sl_err_t e = sl_frame_stream_push(&s, out[i], &got, &got_seq);
            if (i + 1u < n) {
                ASSERT_EQ(e, SL_ERR_PENDING);
            } else {
                ASSERT_EQ(e, SL_OK);
                EXPECT_EQ(got_seq, seq);
                EXPECT_EQ(got.id, m.id);
                EXPECT_EQ(got.len, m.len);
                EXPECT_EQ(std::memcmp(got.data, m.data, m.len), 0);
            }
        }
        ++seq;
        ++frames;
    }
    EXPECT_GT(frames, 0);
}

}  // namespace

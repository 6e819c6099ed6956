/* libFuzzer harness: the host HAL's link receive path (hal/host/link.c), through its public
 * entry points: the input (after a first byte that picks slcan or framed serial) is written to
 * one end of a socket pair whose other end is the link's fd, and sl_link_poll_rx reads and
 * parses it (slcan_rx / serial_rx) and dispatches to the firmware, which answers on the same
 * link (sl_link_send, sl_link_flush). Every message reaching fw_on_message (-Wl,--wrap) is
 * checked against a reference taken from the same bytes:
 *   slcan:  the lines split at CR/LF (a line longer than SL_SLCAN_LINE_MAX: dropped), the
 *           whole line "O" or "L" opens, "C" closes, a 't' line while open that sl_slcan_parse
 *           accepts -> its message
 *   serial: the messages an sl_frame_stream_t yields on the same bytes
 * and each parsed slcan line formats back (sl_slcan_format) to itself, hex in upper case.
 * Then sl_slcan_handle_line and sl_slcan_parse get the whole input as one line. */
#include <ctype.h>
#include <fcntl.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "comm/frame.h"
#include "core/firmware.h"
#include "hal/host/hal_host.h"
#include "hal/host/link.h"

#include "fuzz_check.h"
#define MAX_MSGS 4096u

static sl_msg_t g_got[MAX_MSGS];
static size_t g_n_got;
static sl_msg_t g_want[MAX_MSGS];
static size_t g_n_want;

void __real_fw_on_message(const sl_msg_t *msg);
void __wrap_fw_on_message(const sl_msg_t *msg)
{
    CHECK(msg != NULL && msg->id <= SL_FRAME_ID_MAX && msg->len <= SL_FRAME_MAX_PAYLOAD);
    if (g_n_got < MAX_MSGS) g_got[g_n_got] = *msg;
    ++g_n_got;
    __real_fw_on_message(msg);
}

static void want(const sl_msg_t *m)
{
    if (g_n_want < MAX_MSGS) g_want[g_n_want] = *m;
    ++g_n_want;
}

static void drain(int fd)
{
    uint8_t sink[4096];
    while (read(fd, sink, sizeof sink) > 0) {
    }
}

static void slcan_line_roundtrip(const char *line, size_t n)
{
    sl_msg_t m;
    char out[32];
    memset(&m, 0, sizeof m);
    if (sl_slcan_parse(line, n, &m) != SL_OK) return;
    CHECK(m.id <= SL_FRAME_ID_MAX && m.len <= SL_FRAME_MAX_PAYLOAD);
    const size_t k = sl_slcan_format(&m, out, sizeof out);
    CHECK(k == n + 1u && out[n] == '\r');
    CHECK(out[0] == 't');
    for (size_t j = 1; j < n; ++j) CHECK(out[j] == (char)toupper((unsigned char)line[j]));
}

static void slcan_reference(const uint8_t *d, size_t n)
{
    char line[SL_SLCAN_LINE_MAX];
    size_t len = 0;
    int overflow = 0, open = 0;
    for (size_t i = 0; i < n; ++i) {
        const char c = (char)d[i];
        if (c == '\r' || c == '\n') {
            if (!overflow && len > 0) {
                sl_msg_t m;
                memset(&m, 0, sizeof m);
                if (len == 1 && (line[0] == 'O' || line[0] == 'L')) open = 1; /* commands match whole */
                else if (len == 1 && line[0] == 'C') open = 0;
                else if (line[0] == 't' && open && sl_slcan_parse(line, len, &m) == SL_OK) want(&m);
                slcan_line_roundtrip(line, len);
            }
            len = 0;
            overflow = 0;
        } else if (len < sizeof line) {
            line[len++] = c;
        } else {
            overflow = 1;
        }
    }
}

static void serial_reference(const uint8_t *d, size_t n)
{
    sl_frame_stream_t s;
    sl_frame_stream_init(&s);
    for (size_t i = 0; i < n; ++i) {
        sl_msg_t m;
        uint8_t seq;
        if (sl_frame_stream_push(&s, d[i], &m, &seq) == SL_OK) want(&m);
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static sl_link_t l;
    int sv[2];
    if (size < 1u || size > 65536u) return 0;
    const int serial = data[0] & 1u;
    const uint8_t *d = data + 1;
    const size_t n = size - 1u;

    memset(&l, 0, sizeof l);
    l.kind = serial ? SL_LINK_SERIAL_PTY : SL_LINK_SLCAN_PTY;
    l.slave_fd = -1;
    l.listen_fd = -1;
    sl_frame_stream_init(&l.stream);
    CHECK(socketpair(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK, 0, sv) == 0);
    int bufsz = 1 << 20;
    (void)setsockopt(sv[0], SOL_SOCKET, SO_SNDBUF, &bufsz, sizeof bufsz);
    (void)setsockopt(sv[1], SOL_SOCKET, SO_RCVBUF, &bufsz, sizeof bufsz);
    l.fd = sv[1];
    hal_host_set_link(sl_link_send, &l);
    fw_init(SL_CLOCK_LOCKSTEP);
    g_n_got = 0;
    g_n_want = 0;

    /* the bytes arrive in up to 64 KiB; poll until everything written was read */
    size_t off = 0;
    while (off < n) {
        const ssize_t w = write(sv[0], d + off, n - off);
        CHECK(w > 0);
        off += (size_t)w;
        CHECK(sl_link_poll_rx(&l) == SL_OK);
        (void)sl_link_flush(&l);
        drain(sv[0]);
    }
    if (serial) serial_reference(d, n);
    else slcan_reference(d, n);
    CHECK(g_n_got == g_n_want);
    for (size_t k = 0; k < g_n_got && k < MAX_MSGS; ++k) {
        CHECK(g_got[k].id == g_want[k].id && g_got[k].len == g_want[k].len &&
              memcmp(g_got[k].data, g_want[k].data, g_got[k].len) == 0);
    }

    /* the whole input as one slcan line */
    {
        const size_t k = n < SL_SLCAN_LINE_MAX ? n : SL_SLCAN_LINE_MAX;
        sl_slcan_handle_line(&l, (const char *)d, k);
        slcan_line_roundtrip((const char *)d, k);
        (void)sl_link_flush(&l);
        drain(sv[0]);
    }
    hal_host_set_link(NULL, NULL);
    close(sv[0]);
    close(sv[1]);
    return 0;
}

/* Emulator links: slcan (Lawicel ASCII) on a pty, the framed serial link on a pty or a Unix
 * socket, SocketCAN. */
#include "link.h"

#include <errno.h>
#include <fcntl.h>
#include <net/if.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>
#include <linux/can.h>
#include <linux/can/raw.h>

#include "../../core/firmware.h"

/* ------------------------------------------------------------------ tx buffer */

static sl_err_t tx_append(sl_link_t *l, const void *data, size_t n)
{
    if (l->tx_len + n > sizeof l->tx) {
        if (sl_link_flush(l) != SL_OK || l->tx_len + n > sizeof l->tx) {
            return SL_ERR_SIZE;
        }
    }
    memcpy(l->tx + l->tx_len, data, n);
    l->tx_len += n;
    return SL_OK;
}

sl_err_t sl_link_flush(sl_link_t *l)
{
    size_t off = 0;
    if (l->kind == SL_LINK_SOCKETCAN || l->fd < 0) {
        l->tx_len = 0;
        return SL_OK;
    }
    while (off < l->tx_len) {
        ssize_t w = write(l->fd, l->tx + off, l->tx_len - off);
        if (w < 0) {
            if (errno == EINTR) continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                /* nobody reads the pty: drop what does not fit, the firmware carries on */
                break;
            }
            if (l->kind == SL_LINK_SERIAL_SOCKET && (errno == EPIPE || errno == ECONNRESET)) {
                close(l->fd); /* the client left */
                l->fd = -1;
                l->tx_len = 0;
                return SL_OK;
            }
            l->tx_len = 0;
            return SL_ERR_IO;
        }
        off += (size_t)w;
    }
    const sl_err_t err = off == l->tx_len ? SL_OK : SL_ERR_IO;
    l->tx_len = 0;
    return err;
}

/* ------------------------------------------------------------------ slcan */

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

sl_err_t sl_slcan_parse(const char *line, size_t n, sl_msg_t *msg)
{
    if (n < 5 || line[0] != 't') return SL_ERR_TRUNCATED;
    int id = 0;
    for (int i = 1; i <= 3; ++i) {
        const int h = hexval(line[i]);
        if (h < 0) return SL_ERR_RANGE;
        id = (id << 4) | h;
    }
    if (id > 0x7FF) return SL_ERR_RANGE;
    const int dlc = hexval(line[4]);
    if (dlc < 0 || dlc > 8) return SL_ERR_OVERSIZE;
    if (n != 5u + 2u * (size_t)dlc) return n < 5u + 2u * (size_t)dlc ? SL_ERR_TRUNCATED : SL_ERR_OVERSIZE;
    for (int i = 0; i < dlc; ++i) {
        const int hi = hexval(line[5 + 2 * i]);
        const int lo = hexval(line[6 + 2 * i]);
        if (hi < 0 || lo < 0) return SL_ERR_RANGE;
        msg->data[i] = (uint8_t)((hi << 4) | lo);
    }
    msg->id = (uint16_t)id;
    msg->len = (uint8_t)dlc;
    return SL_OK;
}

size_t sl_slcan_format(const sl_msg_t *msg, char *out, size_t cap)
{
    static const char hex[] = "0123456789ABCDEF";
    const size_t n = 5u + 2u * msg->len + 1u;
    if (cap < n || msg->len > 8u) return 0;
    out[0] = 't';
    out[1] = hex[(msg->id >> 8) & 0x7u];
    out[2] = hex[(msg->id >> 4) & 0xFu];
    out[3] = hex[msg->id & 0xFu];
    out[4] = hex[msg->len];
    for (unsigned i = 0; i < msg->len; ++i) {
        out[5 + 2 * i] = hex[msg->data[i] >> 4];
        out[6 + 2 * i] = hex[msg->data[i] & 0xFu];
    }
    out[n - 1] = '\r';
    return n;
}

static void slcan_reply(sl_link_t *l, const char *s) { (void)tx_append(l, s, strlen(s)); }

static int all_hex(const char *s, size_t n)
{
    for (size_t i = 0; i < n; ++i) {
        if (hexval(s[i]) < 0) return 0;
    }
    return 1;
}

void sl_slcan_handle_line(sl_link_t *l, const char *line, size_t n)
{
    if (n == 0) {
        return; /* an empty line: the leading CR of a line, or python-can's after Sn */
    }
    /* Commands are matched whole (a noise line that merely starts with 'C' must not close the
     * channel); anything that is no command is noise: an error, counted as a resync. */
    switch (line[0]) {
    case 'O': /* open */
    case 'L': /* listen only: treated as open */
        if (n != 1) goto noise;
        l->slcan_open = 1;
        slcan_reply(l, "\r");
        return;
    case 'C':
        if (n != 1) goto noise;
        l->slcan_open = 0;
        slcan_reply(l, "\r");
        return;
    case 'S': /* bit rate: any of S0..S8 */
        if (n != 2) goto noise;
        slcan_reply(l, line[1] >= '0' && line[1] <= '8' ? "\r" : "\a");
        return;
    case 's': /* BTR registers: accepted, the emulated bus has no bit timing */
        if (n != 5 || !all_hex(line + 1, 4)) goto noise;
        slcan_reply(l, "\r");
        return;
    case 'Z': /* timestamps: not supported, acknowledged off */
        if (n != 2 || (line[1] != '0' && line[1] != '1')) goto noise;
        slcan_reply(l, "\r");
        return;
    case 'M':
    case 'm':
        if (n != 9 || !all_hex(line + 1, 8)) goto noise;
        slcan_reply(l, "\r");
        return;
    case 'V':
    case 'v':
    case 'N':
    case 'F':
        if (n != 1) goto noise;
        slcan_reply(l, line[0] == 'V' ? "V1013\r" : line[0] == 'v' ? "vSL01\r" : line[0] == 'N' ? "NSL01\r" : "F00\r");
        return;
    case 't': {
        sl_msg_t m;
        const sl_err_t err = sl_slcan_parse(line, n, &m);
        if (!l->slcan_open || err != SL_OK) {
            fw_on_link_error(err != SL_OK ? err : SL_ERR_STATE);
            slcan_reply(l, "\a");
        } else {
            fw_on_message(&m);
        }
        return;
    }
    case 'T': case 'r': case 'R': case 'd': case 'D': case 'b': case 'B':
        /* extended, remote and FD frames are not part of the protocol: refused, not noise */
        fw_on_link_error(SL_ERR_UNKNOWN_ID);
        slcan_reply(l, "\a");
        return;
    default:
        break;
    }
noise:
    fw_on_link_error(SL_ERR_RANGE);
    slcan_reply(l, "\a");
}

static void slcan_rx(sl_link_t *l, const uint8_t *buf, size_t n)
{
    for (size_t i = 0; i < n; ++i) {
        const char c = (char)buf[i];
        if (c == '\r' || c == '\n') {
            if (l->line_overflow) {
                fw_on_link_error(SL_ERR_OVERSIZE);
                slcan_reply(l, "\a");
            } else {
                sl_slcan_handle_line(l, l->line, l->line_len);
            }
            l->line_len = 0;
            l->line_overflow = 0;
        } else if (l->line_len < sizeof l->line) {
            l->line[l->line_len++] = c;
        } else {
            l->line_overflow = 1;
        }
    }
}

/* ------------------------------------------------------------------ serial framing */

static void serial_rx(sl_link_t *l, const uint8_t *buf, size_t n)
{
    for (size_t i = 0; i < n; ++i) {
        sl_msg_t m;
        uint8_t seq;
        const sl_err_t err = sl_frame_stream_push(&l->stream, buf[i], &m, &seq);
        if (err == SL_OK) {
            fw_on_message(&m);
        } else if (err != SL_ERR_PENDING) {
            fw_on_link_error(err);
        }
    }
}

/* ------------------------------------------------------------------ open / send / poll */

static sl_err_t open_pty(sl_link_t *l, char *err, size_t errlen)
{
    l->fd = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (l->fd < 0 || grantpt(l->fd) != 0 || unlockpt(l->fd) != 0) {
        snprintf(err, errlen, "cannot open a pty: %s", strerror(errno));
        return SL_ERR_IO;
    }
    const char *path = ptsname(l->fd);
    if (path == NULL) {
        snprintf(err, errlen, "ptsname failed: %s", strerror(errno));
        return SL_ERR_IO;
    }
    snprintf(l->name, sizeof l->name, "%s", path);
    l->slave_fd = open(path, O_RDWR | O_NOCTTY);
    if (l->slave_fd < 0) {
        snprintf(err, errlen, "cannot open %s: %s", path, strerror(errno));
        return SL_ERR_IO;
    }
    struct termios tio;
    if (tcgetattr(l->slave_fd, &tio) == 0) {
        cfmakeraw(&tio);
        (void)tcsetattr(l->slave_fd, TCSANOW, &tio);
    }
    return SL_OK;
}

static sl_err_t open_serial_socket(sl_link_t *l, char *err, size_t errlen)
{
    const char *dir = getenv("TMPDIR");
    struct sockaddr_un addr;
    memset(&addr, 0, sizeof addr);
    addr.sun_family = AF_UNIX;
    snprintf(l->name, sizeof l->name, "%s/fw_emu-%ld.sock", dir && dir[0] ? dir : "/tmp", (long)getpid());
    if (strlen(l->name) >= sizeof addr.sun_path) {
        snprintf(err, errlen, "socket path %s is too long", l->name);
        return SL_ERR_SIZE;
    }
    memcpy(addr.sun_path, l->name, strlen(l->name) + 1);
    (void)unlink(l->name);
    l->listen_fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK, 0);
    if (l->listen_fd < 0 || bind(l->listen_fd, (struct sockaddr *)&addr, sizeof addr) != 0 ||
        listen(l->listen_fd, 1) != 0) {
        snprintf(err, errlen, "cannot listen on %s: %s", l->name, strerror(errno));
        return SL_ERR_IO;
    }
    return SL_OK;
}

void sl_link_accept(sl_link_t *l)
{
    if (l->kind != SL_LINK_SERIAL_SOCKET) return;
    const int c = accept4(l->listen_fd, NULL, NULL, SOCK_NONBLOCK);
    if (c < 0) return;
    if (l->fd >= 0) close(l->fd);
    l->fd = c;
    sl_frame_stream_init(&l->stream);
}

static sl_err_t open_socketcan(sl_link_t *l, const char *iface, char *err, size_t errlen)
{
    if (iface == NULL || iface[0] == '\0' || strlen(iface) >= IFNAMSIZ) {
        snprintf(err, errlen, "socketcan needs an interface name, e.g. --can socketcan:vcan0");
        return SL_ERR_RANGE;
    }
    l->fd = socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK, CAN_RAW);
    if (l->fd < 0) {
        snprintf(err, errlen, "cannot open CAN interface '%s': SocketCAN is not available on this kernel (%s)", iface, strerror(errno));
        return SL_ERR_IO;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", iface);
    if (ioctl(l->fd, SIOCGIFINDEX, &ifr) < 0) {
        snprintf(err, errlen, "CAN interface '%s' does not exist: %s", iface, strerror(errno));
        return SL_ERR_IO;
    }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(l->fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        snprintf(err, errlen, "cannot bind to '%s': %s", iface, strerror(errno));
        return SL_ERR_IO;
    }
    snprintf(l->name, sizeof l->name, "socketcan:%s", iface);
    return SL_OK;
}

sl_err_t sl_link_open(sl_link_t *l, sl_link_kind_t kind, const char *iface, char *err, size_t errlen)
{
    memset(l, 0, sizeof *l);
    l->kind = kind;
    l->fd = -1;
    l->slave_fd = -1;
    l->listen_fd = -1;
    sl_frame_stream_init(&l->stream);
    switch (kind) {
    case SL_LINK_SLCAN_PTY:
    case SL_LINK_SERIAL_PTY:
        return open_pty(l, err, errlen);
    case SL_LINK_SERIAL_SOCKET:
        return open_serial_socket(l, err, errlen);
    case SL_LINK_SOCKETCAN:
        return open_socketcan(l, iface, err, errlen);
    default:
        snprintf(err, errlen, "unknown link kind");
        return SL_ERR_RANGE;
    }
}

void sl_link_close(sl_link_t *l)
{
    (void)sl_link_flush(l);
    if (l->fd >= 0) close(l->fd);
    if (l->slave_fd >= 0) close(l->slave_fd);
    if (l->listen_fd >= 0) {
        close(l->listen_fd);
        (void)unlink(l->name);
    }
    l->fd = -1;
    l->slave_fd = -1;
    l->listen_fd = -1;
}

sl_err_t sl_link_send(const sl_msg_t *msg, void *ctx)
{
    sl_link_t *l = (sl_link_t *)ctx;
    if (l == NULL || msg == NULL) return SL_ERR_NULL;
    switch (l->kind) {
    case SL_LINK_SLCAN_PTY: {
        if (!l->slcan_open) return SL_OK; /* channel closed: the adapter forwards nothing */
        char line[32];
        line[0] = '\r'; /* leading CR: ends whatever line the host holds (noise) before the frame */
        const size_t n = sl_slcan_format(msg, line + 1, sizeof line - 1u);
        return n ? tx_append(l, line, n + 1u) : SL_ERR_SIZE;
    }
    case SL_LINK_SERIAL_PTY:
    case SL_LINK_SERIAL_SOCKET: {
        if (l->fd < 0) return SL_OK; /* no client connected: nothing is listening */
        uint8_t wire[SL_FRAME_WIRE_MAX];
        size_t n = 0;
        const sl_err_t err = sl_frame_encode(msg, l->tx_seq, wire, sizeof wire, &n);
        if (err != SL_OK) return err;
        l->tx_seq++;
        return tx_append(l, wire, n);
    }
    case SL_LINK_SOCKETCAN: {
        struct can_frame f;
        memset(&f, 0, sizeof f);
        f.can_id = msg->id;
        f.can_dlc = msg->len;
        memcpy(f.data, msg->data, msg->len);
        const ssize_t w = write(l->fd, &f, sizeof f);
        return w == (ssize_t)sizeof f ? SL_OK : SL_ERR_IO;
    }
    default:
        return SL_ERR_RANGE;
    }
}

static sl_err_t poll_rx(sl_link_t *l, size_t *nread);

sl_err_t sl_link_poll_rx(sl_link_t *l)
{
    size_t n = 0;
    return poll_rx(l, &n);
}

long sl_link_spin_ns(char *err, size_t errlen)
{
    const char *s = getenv("SOFTLOOP_EMU_SPIN_US");
    if (s == NULL || s[0] == '\0') return SL_LINK_SPIN_NS_DEFAULT;
    char *end = NULL;
    errno = 0;
    const long us = strtol(s, &end, 10);
    if (errno != 0 || end == s || *end != '\0' || us < 0 || us > 1000000L) {
        snprintf(err, errlen, "SOFTLOOP_EMU_SPIN_US must be microseconds, 0..1000000, got '%s'", s);
        return -1;
    }
    return us * 1000L;
}

static long elapsed_ns(const struct timespec *a, const struct timespec *b)
{
    return (b->tv_sec - a->tv_sec) * 1000000000L + (b->tv_nsec - a->tv_nsec);
}

sl_err_t sl_link_spin_rx(sl_link_t *l, long spin_ns, int *got)
{
    *got = 0;
    if (spin_ns <= 0) return SL_OK;
    struct timespec t0, now;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (unsigned k = 0; k < SL_LINK_SPIN_POLLS_MAX && l->fd >= 0; ++k) {
        size_t n = 0;
        const sl_err_t err = poll_rx(l, &n);
        if (err != SL_OK) return err;
        if (n > 0) {
            *got = 1;
            return SL_OK;
        }
        clock_gettime(CLOCK_MONOTONIC, &now);
        if (elapsed_ns(&t0, &now) >= spin_ns) break;
    }
    return SL_OK;
}

/* Reads what is available, dispatches it; *nread: the bytes read. */
static sl_err_t poll_rx(sl_link_t *l, size_t *nread)
{
    *nread = 0;
    if (l->fd < 0) {
        return SL_OK;
    }
    if (l->kind == SL_LINK_SOCKETCAN) {
        for (;;) {
            struct can_frame f;
            const ssize_t r = read(l->fd, &f, sizeof f);
            if (r < 0) {
                if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return SL_OK;
                return SL_ERR_IO;
            }
            *nread += (size_t)r;
            if (r != (ssize_t)sizeof f || (f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) ||
                f.can_dlc > 8u) {
                fw_on_link_error(SL_ERR_UNKNOWN_ID);
                continue;
            }
            sl_msg_t m;
            m.id = (uint16_t)(f.can_id & CAN_SFF_MASK);
            m.len = f.can_dlc;
            memcpy(m.data, f.data, f.can_dlc);
            fw_on_message(&m);
        }
    }
    uint8_t buf[4096];
    for (;;) {
        const ssize_t r = read(l->fd, buf, sizeof buf);
        if (r < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return SL_OK;
            if (errno == EIO) return SL_OK; /* no client on the pty slave yet */
            if (l->kind == SL_LINK_SERIAL_SOCKET && (errno == ECONNRESET || errno == EPIPE)) {
                close(l->fd);
                l->fd = -1;
                return SL_OK;
            }
            return SL_ERR_IO;
        }
        if (r == 0) {
            if (l->kind == SL_LINK_SERIAL_SOCKET) { /* the client left: wait for the next one */
                close(l->fd);
                l->fd = -1;
            }
            return SL_OK;
        }
        *nread += (size_t)r;
        if (l->kind == SL_LINK_SLCAN_PTY) slcan_rx(l, buf, (size_t)r);
        else serial_rx(l, buf, (size_t)r);
        if ((size_t)r < sizeof buf) return SL_OK;
    }
}

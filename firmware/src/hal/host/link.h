/* Emulator links: the transports fw_emu speaks to the host over. */
#ifndef SL_LINK_H
#define SL_LINK_H

#include <stddef.h>
#include <stdint.h>
#include "../../comm/frame.h"
#include "../../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

#define SL_LINK_TXBUF 8192u
#define SL_SLCAN_LINE_MAX 64u

typedef enum {
    SL_LINK_SLCAN_PTY,     /* slcan (Lawicel ASCII) on a pty, like a USB-CAN adapter */
    SL_LINK_SERIAL_PTY,    /* framed serial link on a pty */
    SL_LINK_SERIAL_SOCKET, /* framed serial link on a Unix-domain stream socket (as QEMU's
                              -serial unix:): no tty layer, so a lockstep round trip is a few
                              microseconds instead of the pty's ~60 */
    SL_LINK_SOCKETCAN      /* a SocketCAN interface */
} sl_link_kind_t;

typedef struct {
    sl_link_kind_t kind;
    int fd;          /* pty master or CAN socket */
    int slave_fd;    /* pty slave kept open so the master never sees a hang-up */
    int listen_fd;   /* serial socket: the listening socket (fd is the accepted client, or -1) */
    char name[128];  /* pty path or interface name */
    /* transmit buffer, flushed by sl_link_flush (one write per batch) */
    uint8_t tx[SL_LINK_TXBUF];
    size_t tx_len;
    /* slcan */
    char line[SL_SLCAN_LINE_MAX];
    size_t line_len;
    int line_overflow;
    int slcan_open;
    /* serial framing */
    sl_frame_stream_t stream;
    uint8_t tx_seq;
} sl_link_t;

/* Opens the link. spec: "slcan-pty", "serial-pty", or "socketcan:IFACE". On failure returns an
 * error and writes a message for the user into err (size errlen). */
sl_err_t sl_link_open(sl_link_t *l, sl_link_kind_t kind, const char *iface, char *err, size_t errlen);
void sl_link_close(sl_link_t *l);
/* Queues a message (hal_host tx function). */
sl_err_t sl_link_send(const sl_msg_t *msg, void *ctx);
/* Reads what is available and dispatches every complete message to the firmware.
 * Returns SL_ERR_IO on a fatal link error. */
sl_err_t sl_link_poll_rx(sl_link_t *l);
/* Writes the queued bytes. */
sl_err_t sl_link_flush(sl_link_t *l);
/* Serial socket: accepts a waiting client (replacing a previous one). */
void sl_link_accept(sl_link_t *l);

/* Lockstep on the serial socket: spin briefly (or not at all), then block. fw_emu may read the
 * socket without sleeping -- for at most spin_ns nanoseconds and SL_LINK_SPIN_POLLS_MAX reads --
 * before it sleeps in poll(). Bounded, so that on shared cores the spinning end never holds a
 * core its peer (or other work) needs: a spinner that is preempted waits a scheduler slice
 * (milliseconds) for its turn, a sleeper is woken at once. The default is 0, block at once: the
 * host needs tens of microseconds (its codec and plant) before the next tick's frames, which it
 * writes in one piece, so a short spin never catches them, and a spin long enough to (the old
 * 20 ms busy-poll) collapsed the real-time factor from 13.6 to 0.1-0.8 on shared cores. */
#define SL_LINK_SPIN_NS_DEFAULT 0L
#define SL_LINK_SPIN_POLLS_MAX 4096u    /* reads per spin, whatever the clock says */
/* The spin of this run: SL_LINK_SPIN_NS_DEFAULT, or $SOFTLOOP_EMU_SPIN_US microseconds
 * (0: block at once; at most 1 s). Returns -1 and writes a message into err for a value that
 * is not a number in that range. */
long sl_link_spin_ns(char *err, size_t errlen);
/* Reads the link without sleeping until bytes arrive (dispatched as sl_link_poll_rx does, and
 * *got set to 1), the spin ends (spin_ns or SL_LINK_SPIN_POLLS_MAX reads: *got 0), or the
 * client leaves (*got 0, fd -1). Returns SL_ERR_IO on a fatal link error. */
sl_err_t sl_link_spin_rx(sl_link_t *l, long spin_ns, int *got);

/* slcan line handling (exposed for unit tests): one line without its '\r'. Returns the reply
 * the adapter writes ('\r' ok, '\a' error, or a version string) via the link's tx buffer, and
 * dispatches a 't' frame to the firmware. */
void sl_slcan_handle_line(sl_link_t *l, const char *line, size_t n);
/* Formats a message as an slcan 't' line with '\r'. Returns its length, 0 if out is too small. */
size_t sl_slcan_format(const sl_msg_t *msg, char *out, size_t cap);
/* Parses "tIIILDD..": returns SL_OK and fills msg, or the reason it is malformed. */
sl_err_t sl_slcan_parse(const char *line, size_t n, sl_msg_t *msg);

#ifdef __cplusplus
}
#endif

#endif

/* fw_emu: the SoftLoop firmware built for Linux.
 *
 *   fw_emu --can slcan-pty [--lockstep]        slcan (Lawicel) adapter on a new pty
 *   fw_emu --serial pty [--lockstep]           framed serial link on a new pty
 *   fw_emu --can socketcan:IFACE [--lockstep]  a SocketCAN interface (e.g. vcan0)
 *   fw_emu --bench-ticks N                     run N control ticks with no link (for callgrind)
 *   fw_emu ... --wire PATH                     real time: the board's ADC / encoder counts read
 *                                              from the wiring file PATH at each tick, its valve
 *                                              outputs written there (wire.h; softloop robot-sim)
 *   fw_emu --wire-layout                       print the wiring file's layout (JSON) and exit
 *
 * The first line printed is the pty path (or socketcan:IFACE). With --lockstep the HIL
 * simulator owns the clock: each HIL_SENSOR frame with LAST=1 runs one tick, and a predictive
 * step that tick requests is solved before the next frame (applied at the next tick; no
 * wall-clock deadline: runs are reproducible). Otherwise a 1 kHz monotonic timer runs the
 * ticks and the loop solves a requested step after them (deadline: half the model's period of
 * CLOCK_MONOTONIC time). SIGINT/SIGTERM exit cleanly. SIGUSR1 reboots the firmware
 * (fault injection: a board's watchdog reset) on the same link: fw_init again with default
 * parameters, a new BOOT_ID, uptime and tick back to 0, IDLE with no host heard, the serial
 * receiver's framing state cleared; what was queued for sending is sent first. */
#include <errno.h>
#include <getopt.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/timerfd.h>
#include <time.h>
#include <unistd.h>

#include "../../core/bench.h"
#include "../../core/firmware.h"
#include "hal_host.h"
#include "link.h"
#include "wire.h"
#include "softloop_dbc.h"

static volatile sig_atomic_t g_stop;
static volatile sig_atomic_t g_reboot;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static void on_reboot_signal(int sig)
{
    (void)sig;
    g_reboot = 1;
}

static void usage(FILE *out)
{
    fprintf(out,
            "usage: fw_emu (--can slcan-pty | --can socketcan:IFACE | --serial pty|socket) [--lockstep | --wire PATH]\n"
            "       fw_emu --wire-layout\n"
            "       fw_emu --bench-ticks N\n"
            "\n"
            "The SoftLoop firmware, built for the host.\n"
            "  --can slcan-pty        open a pty speaking slcan (like a USB-CAN adapter); prints its path\n"
            "  --can socketcan:IFACE  use a SocketCAN interface, e.g. socketcan:vcan0\n"
            "  --serial pty           open a pty with the framed serial link (COBS + CRC-16); prints its path\n"
            "  --serial socket        the framed serial link on a Unix-domain socket; prints its path\n"
            "                         (the fastest HIL link; in lockstep fw_emu sleeps in poll() between\n"
            "                         frames, fair on shared cores; SOFTLOOP_EMU_SPIN_US=N: read the\n"
            "                         socket without sleeping for up to N us first, default 0)\n"
            "  --lockstep             HIL lockstep: HIL_SENSOR frames (LAST=1) run the 1 kHz tick\n"
            "                         (default: a real-time 1 kHz timer)\n"
            "  --bench-ticks N        no link: run N ticks in pressure mode and exit (instruction counts)\n"
            "  --wire PATH            (real time only) the board's wires: ADC and encoder counts are read\n"
            "                         from the shared-memory file PATH at each tick and the valve / H-bridge\n"
            "                         on-times written there after it (softloop robot-sim --wire PATH is the\n"
            "                         robot on the other side; created if it does not exist)\n"
            "  --wire-layout          print the wiring file's layout (size, field offsets) as JSON and exit\n"
            "  -h, --help             this text\n"
            "\n"
            "Signals: SIGINT, SIGTERM exit. SIGUSR1 reboots the firmware in place, as a watchdog reset\n"
            "of a board would (fault injection): default parameters, a new FW_HEARTBEAT.BOOT_ID,\n"
            "UPTIME_MS from 0, IDLE, no host heard yet; the link (pty, socket, interface) stays open.\n");
}

/* Deterministic workload for instruction counting: pressure mode, a moving sensor reading. */
static int run_bench(long n)
{
    fw_init(SL_CLOCK_REALTIME);
    sl_bench_start();
    for (long k = 0; k < n; ++k) {
        hal_host_set_adc(0, sl_bench_counts(0, (uint32_t)k, 410u, 200u));
        hal_host_set_adc(1, sl_bench_counts(1, (uint32_t)k, 410u, 200u));
        sl_bench_host_heartbeat();
        fw_tick();
    }
    const sl_fw_state_t *s = fw_state();
    printf("{\"ticks\": %ld, \"state\": \"%s\", \"fault_bits\": %u}\n", n, sl_state_name(s->sup.state),
           (unsigned)s->sup.fault_bits);
    return s->sup.state == SL_STATE_PRESSURE ? 0 : 1;
}

int main(int argc, char **argv)
{
    const char *can_spec = NULL;
    const char *serial_spec = NULL;
    int lockstep = 0;
    long bench_ticks = -1;
    const char *wire_path = NULL;
    int wire_layout = 0;
    static const struct option opts[] = {
        { "can", required_argument, NULL, 'c' },
        { "serial", required_argument, NULL, 's' },
        { "lockstep", no_argument, NULL, 'l' },
        { "bench-ticks", required_argument, NULL, 'b' },
        { "wire", required_argument, NULL, 'w' },
        { "wire-layout", no_argument, NULL, 'W' },
        { "help", no_argument, NULL, 'h' },
        { NULL, 0, NULL, 0 },
    };
    int c;
    while ((c = getopt_long(argc, argv, "h", opts, NULL)) != -1) {
        switch (c) {
        case 'c': can_spec = optarg; break;
        case 's': serial_spec = optarg; break;
        case 'l': lockstep = 1; break;
        case 'w': wire_path = optarg; break;
        case 'W': wire_layout = 1; break;
        case 'b': {
            char *end = NULL;
            bench_ticks = strtol(optarg, &end, 10);
            if (end == optarg || *end != '\0' || bench_ticks < 1) {
                fprintf(stderr, "fw_emu: --bench-ticks needs a positive integer, got '%s'\n", optarg);
                return 2;
            }
            break;
        }
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return 2;
        }
    }
    if (optind < argc) {
        fprintf(stderr, "fw_emu: unexpected argument '%s'\n", argv[optind]);
        usage(stderr);
        return 2;
    }
    if (wire_layout) {
        sl_wire_print_layout();
        return 0;
    }
    if (bench_ticks > 0) {
        return run_bench(bench_ticks);
    }
    if (wire_path != NULL && lockstep) {
        fprintf(stderr, "fw_emu: --wire is the real-time board's wiring; in --lockstep the sensors come in HIL frames\n");
        return 2;
    }
    if ((can_spec == NULL) == (serial_spec == NULL)) {
        fprintf(stderr, "fw_emu: give exactly one link: --can slcan-pty, --can socketcan:IFACE, --serial pty or --serial socket\n");
        usage(stderr);
        return 2;
    }

    sl_link_kind_t kind;
    const char *iface = NULL;
    if (serial_spec != NULL) {
        if (strcmp(serial_spec, "pty") == 0) {
            kind = SL_LINK_SERIAL_PTY;
        } else if (strcmp(serial_spec, "socket") == 0) {
            kind = SL_LINK_SERIAL_SOCKET;
        } else {
            fprintf(stderr, "fw_emu: --serial takes 'pty' or 'socket', got '%s'\n", serial_spec);
            return 2;
        }
    } else if (strcmp(can_spec, "slcan-pty") == 0) {
        kind = SL_LINK_SLCAN_PTY;
    } else if (strncmp(can_spec, "socketcan:", 10) == 0) {
        kind = SL_LINK_SOCKETCAN;
        iface = can_spec + 10;
    } else {
        fprintf(stderr, "fw_emu: --can takes 'slcan-pty' or 'socketcan:IFACE', got '%s'\n", can_spec);
        return 2;
    }

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    struct sigaction sr;
    memset(&sr, 0, sizeof sr);
    sr.sa_handler = on_reboot_signal; /* no SA_RESTART: poll() returns EINTR at once */
    sigaction(SIGUSR1, &sr, NULL);
    signal(SIGPIPE, SIG_IGN);

    static sl_link_t link; /* large tx buffer: static storage, not the stack */
    char err[256] = "";
    sl_wire_t *wire = NULL;
    if (wire_path != NULL) {
        wire = sl_wire_open(wire_path, err, sizeof err);
        if (wire == NULL) {
            fprintf(stderr, "fw_emu: %s\n", err);
            return 1;
        }
    }
    /* lockstep on the socket link: the spin before fw_emu blocks (see the main loop) */
    const long spin_ns = lockstep && kind == SL_LINK_SERIAL_SOCKET ? sl_link_spin_ns(err, sizeof err) : 0;
    if (spin_ns < 0) {
        fprintf(stderr, "fw_emu: %s\n", err);
        return 2;
    }
    if (sl_link_open(&link, kind, iface, err, sizeof err) != SL_OK) {
        fprintf(stderr, "fw_emu: %s\n", err);
        return 1;
    }
    printf("%s\n", link.name);
    fflush(stdout);

    hal_host_set_link(sl_link_send, &link);
    fw_init(lockstep ? SL_CLOCK_LOCKSTEP : SL_CLOCK_REALTIME);

    int tfd = -1;
    if (!lockstep) {
        tfd = timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK);
        struct itimerspec its = { { 0, 1000000 }, { 0, 1000000 } };
        if (tfd < 0 || timerfd_settime(tfd, 0, &its, NULL) != 0) {
            fprintf(stderr, "fw_emu: cannot start the 1 kHz timer: %s\n", strerror(errno));
            return 1;
        }
    }

    /* Lockstep on the socket link: spin briefly, then block (link.h, sl_link_spin_rx): after
     * each frame the socket is read without sleeping for up to spin_ns (default 0), then fw_emu
     * sleeps in poll(). (The pty's own flush work costs ~60 us per round trip whatever the
     * reader does, so the pty links always sleep in poll().) */
    int rc = 0;
    while (!g_stop) {
        if (g_reboot) {
            /* a watchdog reset of the board: the link (the host's side of the wire) stays */
            g_reboot = 0;
            (void)sl_link_flush(&link);
            sl_frame_stream_init(&link.stream);
            link.tx_seq = 0u;
            fw_init(lockstep ? SL_CLOCK_LOCKSTEP : SL_CLOCK_REALTIME);
            (void)sl_link_flush(&link);
            fprintf(stderr, "fw_emu: SIGUSR1: firmware rebooted (boot id %u)\n",
                    (unsigned)fw_state()->boot_id);
        }
        if (spin_ns > 0 && link.fd >= 0) {
            int got = 0;
            if (sl_link_spin_rx(&link, spin_ns, &got) != SL_OK) {
                fprintf(stderr, "fw_emu: link read failed: %s\n", strerror(errno));
                rc = 1;
                break;
            }
            (void)sl_link_flush(&link);
            if (got) {
                continue; /* traffic: spin again for the next frame */
            }
        }
        struct pollfd pfd[3] = { { link.fd, POLLIN, 0 }, { tfd, POLLIN, 0 }, { link.listen_fd, POLLIN, 0 } };
        const int np = poll(pfd, 3, 100);
        if (np < 0) {
            if (errno == EINTR) continue;
            fprintf(stderr, "fw_emu: poll: %s\n", strerror(errno));
            rc = 1;
            break;
        }
        if (pfd[2].revents & POLLIN) {
            sl_link_accept(&link);
        }
        if (pfd[0].revents & (POLLIN | POLLHUP)) {
            if (sl_link_poll_rx(&link) != SL_OK) {
                fprintf(stderr, "fw_emu: link read failed: %s\n", strerror(errno));
                rc = 1;
                break;
            }
        }
        if (tfd >= 0 && (pfd[1].revents & POLLIN)) {
            uint64_t expirations = 0;
            if (read(tfd, &expirations, sizeof expirations) == (ssize_t)sizeof expirations) {
                if (expirations > 50u) expirations = 50u; /* after a stall, do not spin to catch up */
                for (uint64_t k = 0; k < expirations; ++k) {
                    if (wire != NULL) (void)sl_wire_read_sensors(wire); /* the board's ADC at its tick */
                    fw_tick();
                    if (wire != NULL) sl_wire_write_outputs(wire);
                }
            }
        }
        /* the predictive step requested by these ticks (core/firmware.h): one thread here, so a
         * solve delays the ticks behind it (the timer's expirations catch them up); its deadline
         * is CLOCK_MONOTONIC time. In lockstep fw_on_message already solved it. */
        fw_background();
        (void)sl_link_flush(&link);
    }
    sl_link_close(&link);
    sl_wire_close(wire);
    return rc;
}

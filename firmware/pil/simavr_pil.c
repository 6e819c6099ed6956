/* simavr_pil: the ATmega2560 HIL image (softloop_atmega2560_hil.elf) in simavr, its USART0 on a
 * pty (processor in the loop; host/target/pil.py starts it for `softloop run --target
 * simavr-atmega2560`).
 *
 *   simavr_pil [-m MCU] [-f HZ] IMAGE.elf
 *
 * The first line on stdout is the pty's path (/dev/pts/N): the framed serial link of the image.
 * Everything simavr itself prints goes to stderr. SIGTERM / SIGINT (or the parent's exit) stop it.
 *
 * Built with the host compiler against Debian's libsimavr-dev / libsimavrparts1 (the uart_pty
 * part): firmware/pil/CMakeLists.txt.
 *
 * simavr details that matter here:
 * - uart_pty_connect() also points the fixed link name /tmp/simavr-uart0 at its pty (replacing
 *   the link of any other simavr running): the path printed is the pty itself, never the link,
 *   and the link is removed again while it is ours, so several harnesses can run at once.
 * - uart_pty moves bytes between the pty and the UART in its own thread; the UART takes them at
 *   its byte time (simavr counts 1 + 8 + 1 + stop bits of (UBRR + 1) * 8 cycles with U2X, from the
 *   U2X set when UBRR is written: the HAL writes U2X first) and hands them on when the UART
 *   raises XON (its input FIFO not full) or at uart_pty's 1 kHz (simulated) flush timer.
 * - simavr's own sleep callback sleeps the wall clock for the simulated time of a SLEEP (at
 *   least 200 us at a time), which would bind the loop to real time; this harness's callback
 *   sleeps at most SLEEP_CAP_US of wall time per sleep. The HIL image polls instead of sleeping
 *   (main_avr.c: simavr 1.6 simulates the sleeping part more slowly than the polling one), so
 *   the harness keeps one core busy while it runs. The simulated clock runs on between frames;
 *   in lockstep nothing depends on it (the HIL_SENSOR frames run the ticks).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <unistd.h>

#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_time.h"
#include "uart_pty.h"

#define SLEEP_CAP_US 50u

static volatile sig_atomic_t g_stop;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static void sleep_capped(avr_t *avr, avr_cycle_count_t how_long)
{
    const avr_cycle_count_t us = avr_cycles_to_usec(avr, how_long);
    if (us > 0) {
        usleep((useconds_t)(us < SLEEP_CAP_US ? us : SLEEP_CAP_US));
    }
}

static void usage(FILE *out)
{
    fprintf(out, "usage: simavr_pil [-m MCU] [-f HZ] IMAGE.elf\n"
                 "  the SoftLoop HIL image in simavr, USART0 on a pty (its path: the first line printed)\n"
                 "  -m MCU  default atmega2560;  -f HZ  default 16000000\n");
}

int main(int argc, char **argv)
{
    const char *mcu = "atmega2560";
    unsigned long hz = 16000000ul;
    int opt;
    while ((opt = getopt(argc, argv, "m:f:h")) != -1) {
        switch (opt) {
        case 'm': mcu = optarg; break;
        case 'f': {
            char *end = NULL;
            hz = strtoul(optarg, &end, 10);
            if (end == optarg || *end != '\0' || hz == 0ul) {
                fprintf(stderr, "simavr_pil: -f needs a frequency in Hz, got '%s'\n", optarg);
                return 2;
            }
            break;
        }
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return 2;
        }
    }
    if (optind + 1 != argc) {
        usage(stderr);
        return 2;
    }
    const char *image = argv[optind];
    if (access(image, R_OK) != 0) {
        fprintf(stderr, "simavr_pil: cannot read %s: %s\n", image, strerror(errno));
        return 1;
    }
    (void)prctl(PR_SET_PDEATHSIG, SIGTERM); /* never outlive the host that started it */
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    /* uart_pty would open a second (tap) pty and an xterm on it */
    unsetenv("SIMAVR_UART_TAP");
    unsetenv("SIMAVR_UART_XTERM");

    /* the first line of stdout is the pty path: everything else goes to stderr */
    const int out_fd = dup(STDOUT_FILENO);
    FILE *out = out_fd >= 0 ? fdopen(out_fd, "w") : NULL;
    if (out == NULL || dup2(STDERR_FILENO, STDOUT_FILENO) < 0) {
        fprintf(stderr, "simavr_pil: cannot set up stdout: %s\n", strerror(errno));
        return 1;
    }

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    if (elf_read_firmware(image, &fw) != 0) {
        fprintf(stderr, "simavr_pil: %s is not an AVR ELF image simavr can load\n", image);
        return 1;
    }
    if (fw.mmcu[0] == '\0') {
        snprintf(fw.mmcu, sizeof fw.mmcu, "%s", mcu);
    }
    if (fw.frequency == 0u) {
        fw.frequency = (uint32_t)hz;
    }
    avr_t *avr = avr_make_mcu_by_name(fw.mmcu);
    if (avr == NULL) {
        fprintf(stderr, "simavr_pil: simavr has no MCU '%s'\n", fw.mmcu);
        return 1;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->sleep = sleep_capped;

    static uart_pty_t pty;
    uart_pty_init(avr, &pty);
    if (pty.port[0].s <= 0) {
        fprintf(stderr, "simavr_pil: cannot open a pty for USART0\n");
        return 1;
    }
    uart_pty_connect(&pty, '0');
    {
        /* /tmp/simavr-uart0 -> our pty: removed while it is ours (another simavr may own it) */
        char target[128];
        const ssize_t n = readlink("/tmp/simavr-uart0", target, sizeof target - 1u);
        if (n > 0) {
            target[n] = '\0';
            if (strcmp(target, pty.port[0].slavename) == 0) {
                (void)unlink("/tmp/simavr-uart0");
            }
        }
    }
    fprintf(out, "%s\n", pty.port[0].slavename);
    fflush(out);

    int rc = 0;
    while (!g_stop) {
        const int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fprintf(stderr, "simavr_pil: the image stopped (%s) at cycle %llu\n",
                    state == cpu_Done ? "done" : "crashed", (unsigned long long)avr->cycle);
            rc = state == cpu_Done ? 0 : 1;
            break;
        }
    }
    /* no uart_pty_stop(): it joins the pty thread, which can sit in select() on the pty; the
     * process ends here and the kernel closes the pty */
    fflush(stderr);
    _exit(rc);
}

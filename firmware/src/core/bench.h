/* The synthetic workload every per-tick benchmark counts (fw_emu --bench-ticks, the board
 * images built with SL_BENCH_TICKS): pressure mode, set-points 30 kPa / 10 kPa on chambers 0
 * and 1, a sensor reading that moves every tick and a host heartbeat every 100 ticks. One
 * definition, so the host, AVR and M4 numbers are for the same work. */
#ifndef SL_BENCH_H
#define SL_BENCH_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* After fw_init: a host heartbeat (pressure mode needs one), then pressure mode and the
 * set-points, through fw_on_message. */
void sl_bench_start(void);
/* Before every bench tick: a host heartbeat every 100 ticks (ticks 100, 200, ..; sl_bench_start
 * sent the first), as a host sends them, so that the watchdog (300 ms) stays quiet however long
 * the bench runs. */
void sl_bench_host_heartbeat(void);
/* Sensor reading of chamber 0 or 1 at bench tick k for an ADC whose 0 Pa reading is `zero`
 * counts: zero + k % span (chamber 0), zero + (7 k) % (span / 2) (chamber 1). */
uint16_t sl_bench_counts(uint8_t chamber, uint32_t k, uint16_t zero, uint16_t span);

/* The report line the board benches print (no printf on the targets): appenders that return the
 * new end of the text, and the fields every report has:
 * {"target": T, "ticks": N, "state": S, "fault_bits": F, "adc_bits": B, "adc_max_counts": A,
 *  "pressure_pa_0": P   -- the caller appends its own fields and the closing "}\n". */
char *sl_bench_put_s(char *o, const char *s);
char *sl_bench_put_u64(char *o, uint64_t v);
char *sl_bench_put_common(char *o, const char *target, uint32_t ticks);

#ifdef __cplusplus
}
#endif

#endif

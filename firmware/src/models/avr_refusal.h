/* Why the ATmega2560 image refuses predictive models (DeePC and ROM-MPC), measured.
 *
 * The 1 kHz pressure loop runs in the 1 ms timer tick and a predictive step can only use what
 * the tick leaves free: (16,000 - tick) cycles per ms at 16 MHz, times the model's period in ms.
 * Measured in simavr (cycle-exact, 16 MHz, avr-gcc -Os, soft float):
 *   - the pressure tick (softloop_atmega2560_bench.elf: 1000 ticks, pressure mode, 2 chambers,
 *     the ADC and timer interrupts included): SL_AVR_TICK_CYCLES per tick, so
 *     (16,000 - SL_AVR_TICK_CYCLES) x 50 = SL_AVR_FREE_CYCLES per 50 ms period (the planar arm's
 *     ROM-MPC samples at 20 Hz). It was 15,916 before the tick was made cheaper (issue 20: the
 *     supervisor's limits and the PWM configuration's check and constants made once per parameter
 *     change, not per tick; comparisons on bits; the bench's synthetic readings without two
 *     32-bit divisions per tick). What is left is mostly soft-float arithmetic that the
 *     float32 parity with fw_emu and the STM32 keeps as it is: the two chambers' PIDs (about
 *     2,600 cycles each), the PWM's duty products and the timers' compare values (about 1,400
 *     per chamber), the sensor conversion and the supervisor's checks (about 1,500), the ADC's
 *     free-running scan interrupt (about 820 per ms) and the telemetry (about 700 per ms);
 *   - the ROM-MPC step of the planar arm (tests/test_targets.py's header: ERA r 6, N 10, one
 *     input, two outputs, rate limit; softloop_atmega2560_rom_bench.elf, configured with
 *     -DSL_AVR_ROM_BENCH_ONLY=ON, 3 steps): SL_AVR_ROM_STEP_CYCLES_MEAN cycles per step on
 *     average, SL_AVR_ROM_STEP_CYCLES_MAX at most, with the solver of this tree (qp.c: the exact
 *     active-set path; 23.7 M cycles mean, 28.8 M max with the former ADMM-only solver and rho).
 * The worst step needs about 1.09 times the free cycles (the mean 1.07 times), so no predictive
 * model can run on this part with the pressure loop on time: the step would overrun its period
 * (in the main loop, fw_background, it gets exactly these free cycles, and the link's frames are
 * decoded in the same main loop). A prototype that scans only the configured ADC channels, once
 * per tick, measured 10,433 cycles per tick (278,350 free per period): 1 % over the worst step,
 * no margin for those frames, so it does not change this. The image refuses them,
 * at configure time (firmware/cmake/targets.cmake), in `softloop flash` / `softloop run --target simavr-atmega2560`
 * (host/target/flash.py reads SL_AVR_REFUSAL from this file), and here at compile time.
 * tests/test_targets.py keeps both measurements (the tick bench and the ROM-MPC bench in simavr)
 * and checks that the measured worst step still exceeds the free cycles, so that the refusal's
 * reason stays true.
 *
 * Included by models/model_check.h (every image with a model) and predict/rom_mpc.c. The
 * measurement build alone (-DSL_AVR_MEASURE_ONLY, set by targets.cmake for the ROM-MPC bench)
 * compiles a model for the AVR. */
#ifndef SL_AVR_REFUSAL_H
#define SL_AVR_REFUSAL_H

#define SL_AVR_TICK_BUDGET_CYCLES 16000u /* 1 ms at 16 MHz */
#define SL_AVR_TICK_CYCLES 10968u        /* the pressure tick, measured */
#define SL_AVR_PERIOD_MS 50u             /* the measured ROM-MPC's sample period */
#define SL_AVR_FREE_CYCLES 251600u       /* (16000 - 10968) x 50 per period */
#define SL_AVR_ROM_STEP_CYCLES_MEAN 268885u
#define SL_AVR_ROM_STEP_CYCLES_MAX 275136u

/* The reason, one line (the same text as the #error below; a test checks that they agree). */
#define SL_AVR_REFUSAL "the ATmega2560 image refuses predictive models: its 1 kHz pressure tick takes 10968 of the 16000 cycles per ms (simavr, 16 MHz), which leaves (16000 - 10968) x 50 = 251600 cycles per 50 ms period for a predictive step, and the smallest ROM-MPC measured (n 6, N 10) takes 268885 cycles per step on average, 275136 at most. Build predictive models for the STM32F405"

#if defined(__AVR__) && !defined(SL_AVR_MEASURE_ONLY)
#error "the ATmega2560 image refuses predictive models: its 1 kHz pressure tick takes 10968 of the 16000 cycles per ms (simavr, 16 MHz), which leaves (16000 - 10968) x 50 = 251600 cycles per 50 ms period for a predictive step, and the smallest ROM-MPC measured (n 6, N 10) takes 268885 cycles per step on average, 275136 at most. Build predictive models for the STM32F405"
#endif

#endif

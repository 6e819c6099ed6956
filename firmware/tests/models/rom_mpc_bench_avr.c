/* ROM-MPC cycle bench for the ATmega2560 (simavr): built by firmware/cmake/targets.cmake as
 * softloop_atmega2560_rom_bench.elf when the image's model header is a ROM-MPC one.
 *
 * Runs SL_ROM_BENCH_STEPS predictive samples of the model header's own plant (x+ = A x + B du,
 * y = y_op + C x + D du, from x = 0) under ROM-MPC towards a constant reference y_op + 0.5 C 1
 * (an output offset along the model's first state direction), timing sl_rom_mpc_step and
 * sl_rom_mpc_observe with hal_cycle_count (Timer0: 64-cycle resolution, interrupts on), prints one
 * JSON line on USART0 and sleeps with interrupts off (simavr exits there):
 *   {"target": "atmega2560", "rom_steps": K, "cycles_per_step": c, "cycles_per_step_max": c,
 *    "cycles_per_observe": c, "iter_max": i, "solved": s, "init_err": e, "ws_bytes": b}
 * Report only: the test prints the numbers and asserts no timing. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <stdint.h>
#include <string.h>

#include "core/bench.h"
#include "hal/avr/hal_avr.h"
#include "hal/hal.h"
#include "predict/rom_mpc.h"

#ifndef SL_ROM_BENCH_STEPS
#define SL_ROM_BENCH_STEPS 5u
#endif

#if !defined(SL_ROM_MPC_ENABLED)
#error "rom_mpc_bench_avr.c needs a ROM-MPC model header (SL_MODEL_HEADER)"
#endif

static sl_rom_mpc_workspace_t g_ws;
static float g_x[SL_MODEL_NX];
static float g_xn[SL_MODEL_NX];

int main(void)
{
    sl_rom_mpc_settings_t s;
    sl_rom_mpc_info_t info;
    float y_ref[SL_ROM_MPC_NYREF];
    float u_prev[SL_MODEL_NU_PHYS];
    float u[SL_MODEL_NU_PHYS];
    float y[SL_MODEL_NY];
    uint32_t sum_step = 0u, max_step = 0u, sum_obs = 0u, iter_max = 0u, solved = 0u;
    uint16_t i, j, k;
    static char line[256];
    char *o = line;
    sl_err_t init_err;

    hal_avr_init();
    sl_rom_mpc_settings_default(&s);
    init_err = sl_rom_mpc_init(&g_ws, &s);
    for (i = 0; i < SL_MODEL_NY; ++i) {
        float c1 = 0.0f;
        for (k = 0; k < SL_MODEL_NX; ++k) {
            c1 += SL_MODEL_RD(sl_model_C, i * SL_MODEL_NX + k);
        }
        for (j = 0; j < SL_MODEL_HORIZON; ++j) {
            y_ref[j * SL_MODEL_NY + i] = SL_MODEL_RD(sl_model_y_op, i) + 0.5f * c1;
        }
    }
    for (j = 0; j < SL_MODEL_NU_PHYS; ++j) {
        u_prev[j] = SL_MODEL_RD(sl_model_u_op, j);
    }
    memset(g_x, 0, sizeof g_x);
    for (k = 0; k < SL_ROM_BENCH_STEPS && init_err == SL_OK; ++k) {
        const uint32_t c0 = hal_cycle_count();
        (void)sl_rom_mpc_step(&g_ws, y_ref, u_prev, u, &info);
        const uint32_t c1 = hal_cycle_count();
        for (i = 0; i < SL_MODEL_NY; ++i) {
            float v = SL_MODEL_RD(sl_model_y_op, i);
            for (j = 0; j < SL_MODEL_NX; ++j) v += SL_MODEL_RD(sl_model_C, i * SL_MODEL_NX + j) * g_x[j];
            for (j = 0; j < SL_MODEL_NU_PHYS; ++j) {
                v += SL_MODEL_RD(sl_model_D, i * SL_MODEL_NU_PHYS + j) * (u[j] - SL_MODEL_RD(sl_model_u_op, j));
            }
            y[i] = v;
        }
        const uint32_t c2 = hal_cycle_count();
        (void)sl_rom_mpc_observe(&g_ws, u, y);
        const uint32_t c3 = hal_cycle_count();
        for (i = 0; i < SL_MODEL_NX; ++i) {
            float v = 0.0f;
            for (j = 0; j < SL_MODEL_NX; ++j) v += SL_MODEL_RD(sl_model_A, i * SL_MODEL_NX + j) * g_x[j];
            for (j = 0; j < SL_MODEL_NU_PHYS; ++j) {
                v += SL_MODEL_RD(sl_model_B, i * SL_MODEL_NU_PHYS + j) * (u[j] - SL_MODEL_RD(sl_model_u_op, j));
            }
            g_xn[i] = v;
        }
        memcpy(g_x, g_xn, sizeof g_x);
        memcpy(u_prev, u, sizeof u_prev);
        sum_step += c1 - c0;
        max_step = (c1 - c0 > max_step) ? c1 - c0 : max_step;
        sum_obs += c3 - c2;
        iter_max = (info.qp.iter > iter_max) ? info.qp.iter : iter_max;
        solved += (info.qp.status == SL_QP_SOLVED) ? 1u : 0u;
    }
    o = sl_bench_put_s(o, "{\"target\": \"atmega2560\", \"rom_steps\": ");
    o = sl_bench_put_u64(o, SL_ROM_BENCH_STEPS);
    o = sl_bench_put_s(o, ", \"cycles_per_step\": ");
    o = sl_bench_put_u64(o, sum_step / SL_ROM_BENCH_STEPS);
    o = sl_bench_put_s(o, ", \"cycles_per_step_max\": ");
    o = sl_bench_put_u64(o, max_step);
    o = sl_bench_put_s(o, ", \"cycles_per_observe\": ");
    o = sl_bench_put_u64(o, sum_obs / SL_ROM_BENCH_STEPS);
    o = sl_bench_put_s(o, ", \"iter_max\": ");
    o = sl_bench_put_u64(o, iter_max);
    o = sl_bench_put_s(o, ", \"solved\": ");
    o = sl_bench_put_u64(o, solved);
    o = sl_bench_put_s(o, ", \"init_err\": ");
    o = sl_bench_put_u64(o, (uint64_t)init_err);
    o = sl_bench_put_s(o, ", \"ws_bytes\": ");
    o = sl_bench_put_u64(o, sizeof g_ws);
    o = sl_bench_put_s(o, "}\n");
    *o = '\0';
    hal_avr_bench_puts(line);
    for (volatile uint16_t w = 0; w < 2000u; ++w) {
    } /* let the last byte leave the shift register */
    cli();
    SMCR = (uint8_t)(SLEEP_MODE_PWR_DOWN | (1u << SE));
    sleep_cpu();
    for (;;) {
    }
}

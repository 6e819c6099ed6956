/* Hardware abstraction: the only calls the portable firmware makes into a platform.
 * Each target implements them in hal/<target>/ (host: the emulator). Register code lives there
 * and nowhere else. */
#ifndef SL_HAL_H
#define SL_HAL_H

#include <stdbool.h>
#include <stdint.h>
#include "../core/sl_error.h"
#include "../comm/frame.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The control tick `tick` (ms since boot) starts: platforms with software timers advance them. */
void hal_tick_begin(uint32_t tick);
/* Raw pressure-sensor reading of a chamber, ADC counts. */
sl_err_t hal_adc_read(uint8_t chamber, uint16_t *counts);
/* Signed quadrature count of a motor channel's encoder (ACTUATOR_KIND MOTOR; zero at power-up).
 * A channel with no encoder wired returns SL_ERR_IO (the firmware latches SENSOR_RANGE). */
sl_err_t hal_encoder_read(uint8_t channel, int32_t *counts);
/* Valve duties of a chamber's inlet/exhaust pair, each in [0, 1], for PWM period period_s.
 * In ACTUATOR_KIND MOTOR the pair is the H-bridge of motor `chamber`: inlet = forward,
 * exhaust = reverse (the firmware never drives both).
 * The PWM timer latches a new duty at the start of its next period. */
void hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s);
/* The fail-safe override, at once (mid-period, not at the next period start): the chamber's
 * inlet shut, its exhaust fully open (exhaust_open, the vent of VENT and FAULT) or shut too (a
 * motor's H-bridge off, or HOLD). It overrides the duty the timer latched for the running
 * period; hal_valves_set with the same (forced) duties keeps it, another duty returns the
 * channel to PWM from its next period start. The tick in which it is called reports the forced
 * levels in hal_valves_on_time_us. */
void hal_valves_force_safe(uint8_t chamber, bool exhaust_open);
/* Microseconds each valve of a chamber was open during the tick that just ran (HIL frames). */
void hal_valves_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us);
/* Queues a message on the active link (CAN or framed serial). */
sl_err_t hal_link_send(const sl_msg_t *msg);
/* Identifier of this boot, never 0, read by fw_init (FW_HEARTBEAT.BOOT_ID): a board draws it
 * once per reset (an EEPROM boot counter on the AVR, the RNG on the STM32F405); the emulator
 * draws a new one at every call (fw_init is its boot), never equal to the one before. */
uint8_t hal_boot_id(void);
/* Free-running cycle counter (solve-time statistics and the predictive step's deadline). It
 * counts wall time: the cycles of the interrupts that preempt the solve (the control tick's
 * included) count too. Wrap-around is fine (elapsed = unsigned difference). */
uint32_t hal_cycle_count(void);
/* hal_cycle_count() units per millisecond: the core clock / 1000 on a board (STM32F405: DWT
 * CYCCNT at SYSCLK, 168,000 with the PLL, 16,000 on HSI; ATmega2560: 16,000), 1,000,000 on the
 * host (its counter is CLOCK_MONOTONIC in ns). The deadline of the predictive step (core/
 * firmware.c) is derived from it and the model's period. */
uint32_t hal_cycles_per_ms(void);
/* Critical section against the control tick. On a board whose tick runs in its 1 kHz timer
 * interrupt (the real-time images), fw_tick() cannot start between hal_tick_lock() and the
 * matching hal_tick_unlock(): the tick's interrupt is masked, not lost (it runs at the unlock,
 * late by at most the section's length); the link's interrupts stay enabled. Nestable: unlock
 * with the value lock returned. Host and lockstep images: the tick never preempts, the pair
 * costs nothing. Used by core/firmware.c around a frame's dispatch and the predictive step's
 * hand-off; keep the sections short. */
uint32_t hal_tick_lock(void);
void hal_tick_unlock(uint32_t saved);

#ifdef __cplusplus
}
#endif

#endif

/* ATmega2560 HAL: what main_avr.c needs beyond hal.h. Register code lives in hal_avr.c only. */
#ifndef SL_HAL_AVR_H
#define SL_HAL_AVR_H

#include <stdbool.h>
#include <stdint.h>

#ifndef F_CPU
#define F_CPU 16000000UL
#endif
#ifndef SL_UART_BAUD
#define SL_UART_BAUD 1000000UL /* exact at 16 MHz with U2X (UBRR = 1); 500000 and 250000 are exact too */
#endif

#define HAL_AVR_ADC_BITS 10u

/* Timer0 (1 kHz tick, cycle counter), ADC scan, valve PWM timers 1/3/4/5, USART0. Enables
 * interrupts and returns once every pressure channel has been converted at least once. */
void hal_avr_init(void);
/* True once per elapsed 1 ms tick (set by the timer interrupt, consumed here). */
bool hal_avr_take_tick(void);
/* From now on the Timer0 compare interrupt runs fw_tick() every ms (the real-time image, after
 * fw_init; hal_avr_take_tick then stays false). Before, it only raises the flag. */
void hal_avr_run_ticks(void);
/* Moves received bytes from the USART0 ring into the frame decoder -> fw_on_message(). */
void hal_avr_poll_link(void);
/* Ticks the timer raised while the previous tick was still running (overruns). */
uint16_t hal_avr_overruns(void);
/* Timer0 compare interrupts taken since boot (one per ms). */
uint32_t hal_avr_timer_interrupts(void);

/* Bench builds: fixed sensor readings instead of the ADC, link messages discarded, and a
 * polled text output on USART0. */
void hal_avr_bench_set_adc(uint8_t chamber, uint16_t counts);
void hal_avr_bench_puts(const char *s);

#endif

/* ATmega2560 HAL (Arduino Mega 2560 class board, 16 MHz). The only file with AVR register code.
 *
 *   Timer0   CTC, /64, OCR0A = 249: the 1 kHz control tick; with TCNT0 also the cycle counter.
 *            After hal_avr_run_ticks() (the real-time image) its compare interrupt runs fw_tick()
 *            with interrupts re-enabled (the USART's and the ADC's interrupts preempt the tick:
 *            at 1 Mbaud a byte arrives every 160 cycles, the tick takes ~15,700); a compare that
 *            comes while the tick still runs makes it run once more right after (late; a
 *            second one meanwhile is skipped and counted in the overruns). hal_tick_lock
 *            masks the compare interrupt (OCIE0A): a match in the section runs at the unlock.
 *   ADC      AVcc reference, /128 (125 kHz), interrupt-driven scan of ADC0..ADC7 (PF0..PF7 =
 *            A0..A7, chamber c on ADCc); each channel is refreshed every ~0.83 ms
 *   Timers   1/3/4/5 fast PWM mode 14 (TOP = ICRn), non-inverting, OCRnx double-buffered: a new
 *            duty takes effect at the next period start (hal.h). Valve pins (Arduino Mega):
 *              chamber 0  inlet OC1A (PB5, D11)  exhaust OC1B (PB6, D12)
 *              chamber 1  inlet OC3A (PE3, D5)   exhaust OC3B (PE4, D2)
 *              chamber 2  inlet OC4A (PH3, D6)   exhaust OC4B (PH4, D7)
 *              chamber 3  inlet OC5A (PL3, D46)  exhaust OC5B (PL4, D45)
 *              chamber 4  inlet OC1C (PB7, D13)  exhaust OC3C (PE5, D3)
 *              chamber 5  inlet OC4C (PH5, D8)   exhaust OC5C (PL5, D44)
 *            Chambers 6 and 7 have no hardware PWM channel left on this part: their valves stay
 *            closed (an image for more than 6 chambers needs the STM32 target).
 *            The fail-safe override (hal_valves_force_safe) cannot use the compare unit: OCRnx is
 *            double-buffered (updated at BOTTOM in mode 14) and FOCnx works only in non-PWM modes
 *            (ATmega2560 datasheet 17.10/17.11). It disconnects the pin from the compare unit
 *            (COMnx1:0 = 0: the pin is a plain port output again, at once) with PORT set to the
 *            safe level first (high: exhaust open; low: inlet shut, H-bridge off).
 *   EEPROM   one byte (g_ee_boot_count, EEMEM): the boot counter behind hal_boot_id (1..254)
 *   PCINT2   motor encoders (ACTUATOR_KIND MOTOR): quadrature A/B of motor c on PK(2c)/PK(2c+1)
 *            (A8..A15, unused by the ADC scan), c = 0..3, internal pull-ups; the pin-change
 *            interrupt decodes x4 with a transition table (an invalid two-bit jump counts 0).
 *            Motors 4..7 have no encoder pins: hal_encoder_read returns SL_ERR_IO (SENSOR_RANGE)
 *   USART0   framed serial link (PE0 RXD0 / PE1 TXD0, the Mega's USB serial), 8N1, U2X,
 *            SL_UART_BAUD; RX interrupt into a 128-byte ring, TX from a 256-byte ring drained by
 *            the UDRE interrupt.
 * No heap; every buffer is static and fixed. */
#include "hal_avr.h"

#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <stddef.h>
#include <string.h>

#include "../../comm/frame.h"
#include "../../core/firmware.h"
#include "../../core/sl_assert.h"
#include "../../core/sl_config.h"
#include "../hal.h"
#ifdef SL_BOARD_HIL
#include "../hil/hil_pwm.h"
#endif

/* ------------------------------------------------------------------ tick and cycle counter */

#define TICK_PRESCALE 64u
#define TICK_COUNTS 250u /* 16 MHz / 64 / 250 = 1 kHz */
SL_STATIC_ASSERT(F_CPU / TICK_PRESCALE / TICK_COUNTS == SL_TICK_HZ, tick_rate);

static volatile uint32_t g_ms;
static volatile uint8_t g_tick_pending;
static volatile uint16_t g_overruns;
static volatile uint8_t g_run_fw_tick; /* hal_avr_run_ticks: the compare interrupt runs fw_tick() */
static volatile uint8_t g_in_tick;     /* fw_tick() is running (in an outer instance of the ISR) */

ISR(TIMER0_COMPA_vect)
{
    g_ms++;
    if (g_run_fw_tick) {
        if (g_in_tick) {
            /* the running tick took over 1 ms: this one runs right after it (late), a second
             * one meanwhile is skipped and counted */
            if (g_tick_pending) {
                if (g_overruns != 0xFFFFu) g_overruns++;
            } else {
                g_tick_pending = 1u;
            }
            return;
        }
        g_in_tick = 1u;
        uint8_t again;
        do {
            sei(); /* the link's and the ADC's interrupts (and a late compare) may preempt the tick */
            fw_tick();
            cli();
            again = g_tick_pending;
            g_tick_pending = 0u;
        } while (again);
        g_in_tick = 0u;
        return;
    }
    if (g_tick_pending) {
        if (g_overruns != 0xFFFFu) g_overruns++;
    } else {
        g_tick_pending = 1u;
    }
}

void hal_avr_run_ticks(void)
{
    const uint8_t sreg = SREG;
    cli();
    g_tick_pending = 0u;
    g_run_fw_tick = 1u;
    SREG = sreg;
}

uint32_t hal_tick_lock(void)
{
    const uint8_t sreg = SREG;
    cli();
    const uint8_t old = (uint8_t)(TIMSK0 & (1u << OCIE0A));
    TIMSK0 = (uint8_t)(TIMSK0 & ~(1u << OCIE0A));
    SREG = sreg;
    return old;
}

void hal_tick_unlock(uint32_t saved)
{
    if (saved != 0u) {
        const uint8_t sreg = SREG;
        cli();
        TIMSK0 = (uint8_t)(TIMSK0 | (1u << OCIE0A));
        SREG = sreg;
    }
}

uint32_t hal_cycles_per_ms(void) { return (uint32_t)(F_CPU / 1000UL); }

bool hal_avr_take_tick(void)
{
    bool due = false;
    const uint8_t sreg = SREG;
    cli();
    if (g_tick_pending) {
        g_tick_pending = 0u;
        due = true;
    }
    SREG = sreg;
    return due;
}

uint32_t hal_avr_timer_interrupts(void)
{
    const uint8_t sreg = SREG;
    cli();
    const uint32_t n = g_ms;
    SREG = sreg;
    return n;
}

uint16_t hal_avr_overruns(void)
{
    const uint8_t sreg = SREG;
    cli();
    const uint16_t n = g_overruns;
    SREG = sreg;
    return n;
}

/* CPU cycles since boot (mod 2^32), resolution 64 cycles (4 us). */
uint32_t hal_cycle_count(void)
{
    const uint8_t sreg = SREG;
    cli();
    uint32_t ms = g_ms;
    const uint8_t cnt = TCNT0;
    if ((TIFR0 & (1u << OCF0A)) && cnt < TICK_COUNTS / 2u) {
        ms++; /* the counter wrapped after interrupts were disabled: that tick is not counted yet */
    }
    SREG = sreg;
    return (ms * TICK_COUNTS + cnt) * TICK_PRESCALE;
}

void hal_tick_begin(uint32_t tick)
{
#ifdef SL_BOARD_HIL
    sl_hil_pwm_tick_begin(tick); /* the HIL image's PWM model (hal/hil/hil_pwm.h) */
#else
    (void)tick; /* the PWM runs in hardware timers: nothing to advance */
#endif
}

/* ------------------------------------------------------------------ ADC scan */

static volatile uint16_t g_adc[SL_MAX_CHAMBERS];
static volatile uint8_t g_adc_ch;
static volatile uint8_t g_adc_done; /* bit c: channel c has been converted at least once */

static void adc_start(uint8_t ch)
{
    ADMUX = (uint8_t)((1u << REFS0) | (ch & 0x07u)); /* AVcc reference, ADC0..7 (MUX5 = 0) */
    ADCSRA = (uint8_t)(ADCSRA | (1u << ADSC));
}

ISR(ADC_vect)
{
    const uint8_t ch = g_adc_ch;
    g_adc[ch] = ADC;
    g_adc_done = (uint8_t)(g_adc_done | (1u << ch));
    const uint8_t next = (uint8_t)((ch + 1u) % SL_MAX_CHAMBERS);
    g_adc_ch = next;
    adc_start(next);
}

static void adc_init(void)
{
    DIDR0 = 0xFFu; /* PF0..PF7 analog only: no digital input buffers */
    ADCSRB = 0u;
    ADCSRA = (uint8_t)((1u << ADEN) | (1u << ADIE) | (1u << ADPS2) | (1u << ADPS1) | (1u << ADPS0));
    g_adc_ch = 0u;
    g_adc_done = 0u;
    adc_start(0u);
}

#ifdef SL_BENCH_TICKS
static uint16_t g_bench_adc[SL_MAX_CHAMBERS];
void hal_avr_bench_set_adc(uint8_t chamber, uint16_t counts)
{
    if (chamber < SL_MAX_CHAMBERS) g_bench_adc[chamber] = counts;
}
#endif

sl_err_t hal_adc_read(uint8_t chamber, uint16_t *counts)
{
    if (counts == NULL) {
        return SL_ERR_NULL;
    }
    if (chamber >= SL_MAX_CHAMBERS) {
        return SL_ERR_RANGE;
    }
#ifdef SL_BENCH_TICKS
    *counts = g_bench_adc[chamber];
#else
    const uint8_t sreg = SREG;
    cli();
    *counts = g_adc[chamber];
    SREG = sreg;
#endif
    return SL_OK;
}

/* ------------------------------------------------------------------ motor encoders */

#define AVR_ENCODERS 4u
static volatile int32_t g_enc[AVR_ENCODERS];
static volatile uint8_t g_enc_pins; /* PINK at the last interrupt */

/* (previous AB << 2 | new AB) -> step: Gray-code order 00 -> 01 -> 11 -> 10 is +1 */
static const int8_t k_quad[16] = { 0, 1, -1, 0, -1, 0, 0, 1, 1, 0, 0, -1, 0, -1, 1, 0 };

ISR(PCINT2_vect)
{
    const uint8_t now = PINK;
    const uint8_t was = g_enc_pins;
    g_enc_pins = now;
    for (uint8_t c = 0; c < AVR_ENCODERS; ++c) {
        const uint8_t sh = (uint8_t)(2u * c);
        const uint8_t idx = (uint8_t)((((was >> sh) & 3u) << 2) | ((now >> sh) & 3u));
        g_enc[c] += k_quad[idx];
    }
}

static void encoder_init(void)
{
    DDRK = 0u;      /* inputs */
    PORTK = 0xFFu;  /* pull-ups (open-collector encoder outputs) */
    DIDR2 = 0u;     /* digital input buffers on ADC8..15 */
    g_enc_pins = PINK;
    PCMSK2 = 0xFFu; /* PCINT16..23 */
    PCICR = (uint8_t)(PCICR | (1u << PCIE2));
}

sl_err_t hal_encoder_read(uint8_t channel, int32_t *counts)
{
    if (counts == NULL) {
        return SL_ERR_NULL;
    }
    if (channel >= SL_MAX_CHAMBERS) {
        return SL_ERR_RANGE;
    }
    if (channel >= AVR_ENCODERS) {
        return SL_ERR_IO; /* no encoder pins left */
    }
    const uint8_t sreg = SREG;
    cli();
    *counts = g_enc[channel];
    SREG = sreg;
    return SL_OK;
}

/* ------------------------------------------------------------------ valve PWM */

typedef struct {
    volatile uint8_t *tccra;
    volatile uint16_t *ocr;
    uint8_t com_shift;      /* COMnx1:0 position in TCCRnA */
    volatile uint8_t *port; /* output pin, driven low while the channel is disconnected */
    volatile uint8_t *ddr;
    uint8_t bit;
    uint8_t timer;          /* index into k_timers */
    uint16_t on;            /* counts high per period last written (0xFFFF: always) */
} pwm_channel_t;

typedef struct {
    volatile uint8_t *tccra, *tccrb;
    volatile uint16_t *icr, *tcnt;
} pwm_timer_t;

#define AVR_PWM_CHAMBERS 6u
static const pwm_timer_t k_timers[4] = {
    { &TCCR1A, &TCCR1B, &ICR1, &TCNT1 },
    { &TCCR3A, &TCCR3B, &ICR3, &TCNT3 },
    { &TCCR4A, &TCCR4B, &ICR4, &TCNT4 },
    { &TCCR5A, &TCCR5B, &ICR5, &TCNT5 },
};
#define CH(t, x, PORTX, DDRX, b) { &TCCR##t##A, &OCR##t##x, COM##t##x##0, &PORTX, &DDRX, b, 0, 0 }
/* [chamber][0 = inlet, 1 = exhaust] */
static pwm_channel_t k_valves[AVR_PWM_CHAMBERS][2] = {
    { CH(1, A, PORTB, DDRB, 5), CH(1, B, PORTB, DDRB, 6) },
    { CH(3, A, PORTE, DDRE, 3), CH(3, B, PORTE, DDRE, 4) },
    { CH(4, A, PORTH, DDRH, 3), CH(4, B, PORTH, DDRH, 4) },
    { CH(5, A, PORTL, DDRL, 3), CH(5, B, PORTL, DDRL, 4) },
    { CH(1, C, PORTB, DDRB, 7), CH(3, C, PORTE, DDRE, 5) },
    { CH(4, C, PORTH, DDRH, 5), CH(5, C, PORTL, DDRL, 5) },
};
#undef CH

static uint32_t g_period_bits; /* bits of the current PWM period (float), 0 before the first hal_valves_set */
static uint16_t g_top;         /* ICRn of every valve timer */
static float g_top_counts;     /* TOP + 1 */
static float g_duty[SL_MAX_CHAMBERS][2];

static void pwm_init(void)
{
    static const uint8_t timer_of[AVR_PWM_CHAMBERS][2] = { { 0, 0 }, { 1, 1 }, { 2, 2 }, { 3, 3 }, { 0, 1 }, { 2, 3 } };
    for (uint8_t c = 0; c < AVR_PWM_CHAMBERS; ++c) {
        for (uint8_t v = 0; v < 2u; ++v) {
            pwm_channel_t *ch = &k_valves[c][v];
            ch->timer = timer_of[c][v];
            *ch->port = (uint8_t)(*ch->port & ~(1u << ch->bit)); /* valve closed */
            *ch->ddr = (uint8_t)(*ch->ddr | (1u << ch->bit));
        }
    }
}

/* Fast PWM mode 14 (WGMn3:0 = 1110), TOP = ICRn, clock select from the period. A period change
 * restarts every valve timer (as the emulator's PWM model does). */
static void pwm_set_period(float period_s)
{
    static const uint16_t k_div[5] = { 1u, 8u, 64u, 256u, 1024u };
    if (!(period_s >= 0.001f)) period_s = 0.001f; /* PWM_PERIOD_S range: 1 ms .. 0.1 s */
    if (period_s > SL_PWM_PERIOD_MAX_S) period_s = SL_PWM_PERIOD_MAX_S;
    const uint32_t period_us = (uint32_t)(period_s * 1.0e6f + 0.5f);
    const uint32_t counts = period_us * (uint32_t)(F_CPU / 1000000UL);
    uint8_t cs = 0;
    uint32_t top = 0;
    for (cs = 0; cs < 5u; ++cs) {
        top = counts / k_div[cs];
        if (top <= 65536UL) break;
    }
    if (cs == 5u) {
        cs = 4u;
        top = 65536UL;
    }
    g_top = (uint16_t)(top - 1u);
    g_top_counts = (float)top;
    for (uint8_t t = 0; t < 4u; ++t) {
        const pwm_timer_t *tm = &k_timers[t];
        *tm->tccrb = 0u; /* stop */
        *tm->tccra = (uint8_t)((*tm->tccra & 0xFCu) | (1u << 1)); /* WGMn1 */
        *tm->icr = g_top;
        *tm->tcnt = 0u;
        *tm->tccrb = (uint8_t)((1u << 4) | (1u << 3) | (cs + 1u)); /* WGMn3, WGMn2, CSn */
    }
}

/* Soft float is dear here (a compare is a libm call): duties are classified on their bits. */
static uint32_t float_bits(float x)
{
    uint32_t b;
    memcpy(&b, &x, sizeof b);
    return b;
}
#define F32_ONE_BITS 0x3F800000UL

/* Sets a channel's compare value; returns the duty actually set (clamped, NaN -> 0). */
static float pwm_set_duty(pwm_channel_t *ch, float duty)
{
    const uint32_t b = float_bits(duty);
    uint16_t on;
    if (b == 0u || (b & 0x80000000UL) || b > 0x7F800000UL) { /* +0, negative, -0, NaN */
        duty = 0.0f;
        on = 0u;
    } else if (b >= F32_ONE_BITS) {                          /* >= 1, +Inf */
        duty = 1.0f;
        on = 0xFFFFu;
    } else {
        /* high from BOTTOM through the OCRnx match: OCR + 1 counts of TOP + 1 */
        on = (uint16_t)(duty * g_top_counts + 0.5f);
    }
    if (on == ch->on) {
        return duty; /* unchanged: no register write */
    }
    ch->on = on;
    if (on == 0u) {
        /* OCRnx = 0 would still give a one-count spike: disconnect, the pin stays low */
        *ch->port = (uint8_t)(*ch->port & ~(1u << ch->bit)); /* low, also after a forced high */
        *ch->tccra = (uint8_t)(*ch->tccra & ~(3u << ch->com_shift));
        *ch->ocr = 0u;
    } else {
        *ch->ocr = (uint16_t)(on > g_top ? g_top : on - 1u); /* OCR = TOP: constantly high */
        *ch->tccra = (uint8_t)(*ch->tccra | (2u << ch->com_shift)); /* COMnx1: clear on match, set at BOTTOM */
        *ch->port = (uint8_t)(*ch->port & ~(1u << ch->bit)); /* the compare unit drives the pin */
    }
    return duty;
}

/* The pin to a fixed level at once (hal_valves_force_safe): PORT first, then the compare unit
 * disconnected, so the pin goes straight from the waveform to the level. on records it as a
 * duty of 0 or 1 (0xFFFF), so that hal_valves_set with that duty leaves the pin forced. */
static void pwm_force(pwm_channel_t *ch, bool high)
{
    if (high) {
        *ch->port = (uint8_t)(*ch->port | (1u << ch->bit));
    } else {
        *ch->port = (uint8_t)(*ch->port & ~(1u << ch->bit));
    }
    *ch->tccra = (uint8_t)(*ch->tccra & ~(3u << ch->com_shift));
    ch->on = high ? 0xFFFFu : 0u;
}

void hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    if (float_bits(period_s) != g_period_bits) {
        g_period_bits = float_bits(period_s);
        pwm_set_period(period_s);
        for (uint8_t c = 0; c < AVR_PWM_CHAMBERS; ++c) {
            k_valves[c][0].on = 0xFFFEu; /* force the compare values to be rewritten for the new TOP */
            k_valves[c][1].on = 0xFFFEu;
        }
    }
    if (chamber >= AVR_PWM_CHAMBERS) {
        g_duty[chamber][0] = 0.0f; /* no PWM channel: the valves stay closed */
        g_duty[chamber][1] = 0.0f;
#ifdef SL_BOARD_HIL
        sl_hil_pwm_set(chamber, 0.0f, 0.0f, period_s); /* and say so in HIL_ACTUATOR */
#endif
        return;
    }
#ifdef SL_BOARD_HIL
    sl_hil_pwm_set(chamber, inlet_duty, exhaust_duty, period_s);
#endif
    g_duty[chamber][0] = pwm_set_duty(&k_valves[chamber][0], inlet_duty);
    g_duty[chamber][1] = pwm_set_duty(&k_valves[chamber][1], exhaust_duty);
}

void hal_valves_force_safe(uint8_t chamber, bool exhaust_open)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
    g_duty[chamber][0] = 0.0f;
    g_duty[chamber][1] = (exhaust_open && chamber < AVR_PWM_CHAMBERS) ? 1.0f : 0.0f;
#ifdef SL_BOARD_HIL
    sl_hil_pwm_force_safe(chamber, exhaust_open && chamber < AVR_PWM_CHAMBERS);
#endif
    if (chamber >= AVR_PWM_CHAMBERS) {
        return; /* no PWM channel: the valves are closed already */
    }
    const uint8_t sreg = SREG;
    cli(); /* the two pins of a chamber change together */
    pwm_force(&k_valves[chamber][0], false);
    pwm_force(&k_valves[chamber][1], exhaust_open);
    SREG = sreg;
}

/* The hardware does not report per-tick on-times: this is the commanded duty's share of one
 * tick (exact on average; the emulator's hal_host.c models the phase within the period). The
 * HIL image (SL_BOARD_HIL) reports fw_emu's PWM model instead (hal/hil/hil_pwm.h). */
void hal_valves_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us)
{
#ifdef SL_BOARD_HIL
    sl_hil_pwm_on_time_us(chamber, inlet_us, exhaust_us);
    return;
#endif
    if (inlet_us == NULL || exhaust_us == NULL) {
        return;
    }
    if (chamber >= SL_MAX_CHAMBERS) {
        *inlet_us = 0u;
        *exhaust_us = 0u;
        return;
    }
    *inlet_us = (uint16_t)(g_duty[chamber][0] * (float)SL_TICK_US + 0.5f);
    *exhaust_us = (uint16_t)(g_duty[chamber][1] * (float)SL_TICK_US + 0.5f);
}

/* ------------------------------------------------------------------ USART0 framed link */

#define RX_SIZE 128u
#define TX_SIZE 256u /* uint8_t indices wrap by themselves */
SL_STATIC_ASSERT((RX_SIZE & (RX_SIZE - 1u)) == 0u, rx_size_pow2);

static volatile uint8_t g_rx[RX_SIZE];
static volatile uint8_t g_rx_head, g_rx_tail;
static volatile uint8_t g_rx_lost; /* bytes lost to a full ring or a UART overrun/framing error */
static volatile uint8_t g_tx[TX_SIZE];
static volatile uint8_t g_tx_head, g_tx_tail;
#ifndef SL_BENCH_TICKS
static uint8_t g_tx_seq;
#endif
static sl_frame_stream_t g_stream;

ISR(USART0_RX_vect)
{
    const uint8_t status = UCSR0A;
    const uint8_t byte = UDR0;
    if (status & ((1u << FE0) | (1u << DOR0))) {
        g_rx_lost++;
    }
    const uint8_t next = (uint8_t)((g_rx_head + 1u) & (RX_SIZE - 1u));
    if (next == g_rx_tail) {
        g_rx_lost++;
        return;
    }
    g_rx[g_rx_head] = byte;
    g_rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    if (g_tx_head == g_tx_tail) {
        UCSR0B = (uint8_t)(UCSR0B & ~(1u << UDRIE0));
        return;
    }
    UDR0 = g_tx[g_tx_tail];
    g_tx_tail++;
}

static void uart_init(void)
{
    const uint16_t ubrr = (uint16_t)((F_CPU + 4UL * SL_UART_BAUD) / (8UL * SL_UART_BAUD) - 1UL);
    /* U2X before UBRR (the same on the part): simavr computes the byte time when UBRR is
     * written, with the U2X of that moment, and would otherwise run the link at half the rate */
    UCSR0A = (uint8_t)(1u << U2X0);
    UBRR0 = ubrr;
    UCSR0C = (uint8_t)((1u << UCSZ01) | (1u << UCSZ00)); /* 8N1 */
    UCSR0B = (uint8_t)((1u << RXEN0) | (1u << TXEN0) | (1u << RXCIE0));
    sl_frame_stream_init(&g_stream);
}

void hal_avr_poll_link(void)
{
    for (;;) {
        const uint8_t sreg = SREG;
        cli();
        const uint8_t lost = g_rx_lost;
        g_rx_lost = 0u;
        SREG = sreg;
        if (lost) {
            /* the stream decoder resynchronises at the next delimiter; its frame fails its CRC */
            fw_on_link_error(SL_ERR_IO);
        }
        if (g_rx_tail == g_rx_head) {
            return;
        }
        const uint8_t byte = g_rx[g_rx_tail];
        g_rx_tail = (uint8_t)((g_rx_tail + 1u) & (RX_SIZE - 1u));
        sl_msg_t m;
        uint8_t seq;
        const sl_err_t err = sl_frame_stream_push(&g_stream, byte, &m, &seq);
        if (err == SL_OK) {
            fw_on_message(&m);
        } else if (err != SL_ERR_PENDING) {
            fw_on_link_error(err);
        }
    }
}

sl_err_t hal_link_send(const sl_msg_t *msg)
{
    if (msg == NULL) {
        return SL_ERR_NULL;
    }
#ifdef SL_BENCH_TICKS
    return SL_OK; /* bench: no link, as fw_emu --bench-ticks */
#else
    uint8_t wire[SL_FRAME_WIRE_MAX];
    size_t n = 0;
    const sl_err_t err = sl_frame_encode(msg, g_tx_seq, wire, sizeof wire, &n);
    if (err != SL_OK) {
        return err;
    }
    const uint8_t used = (uint8_t)(g_tx_head - g_tx_tail); /* tail moves only forward in the ISR */
    if ((size_t)(TX_SIZE - 1u - used) < n) {
        return SL_ERR_SIZE; /* all or nothing: a partial frame would cost the next one too */
    }
    g_tx_seq++;
    uint8_t head = g_tx_head;
    for (size_t i = 0; i < n; ++i) {
        g_tx[head] = wire[i];
        head++;
    }
    g_tx_head = head;
    UCSR0B = (uint8_t)(UCSR0B | (1u << UDRIE0));
    return SL_OK;
#endif
}

void hal_avr_bench_puts(const char *s)
{
    while (*s) {
        while (!(UCSR0A & (1u << UDRE0))) {
        }
        UDR0 = (uint8_t)*s++;
    }
}

/* ------------------------------------------------------------------ boot id */

static uint8_t EEMEM g_ee_boot_count; /* the boot counter (erased EEPROM reads 0xFF) */
static uint8_t g_boot_id;

/* Counts the boots in EEPROM: 1, 2, .., 254, 1, ..; one write per reset (an EEPROM cell is rated
 * for 100,000 writes: that many resets). Consecutive boots always differ. */
static void boot_id_init(void)
{
    uint8_t n = eeprom_read_byte(&g_ee_boot_count);
    n = (uint8_t)(n + 1u);
    if (n == 0u || n == 0xFFu) {
        n = 1u; /* skip 0 (not booted) and 0xFF (the erased value) */
    }
    eeprom_update_byte(&g_ee_boot_count, n); /* ~3.4 ms, before the first tick */
    g_boot_id = n;
}

uint8_t hal_boot_id(void) { return g_boot_id != 0u ? g_boot_id : 1u; }

/* ------------------------------------------------------------------ init */

void hal_avr_init(void)
{
    cli();
    boot_id_init();
    TCCR0A = (uint8_t)(1u << WGM01);               /* CTC, TOP = OCR0A */
    OCR0A = (uint8_t)(TICK_COUNTS - 1u);
    TCCR0B = (uint8_t)((1u << CS01) | (1u << CS00)); /* clk / 64 */
    TIMSK0 = (uint8_t)(1u << OCIE0A);
    pwm_init();
#ifndef SL_BOARD_HIL
    adc_init();
#else
    (void)adc_init; /* not started: the HIL image reads the simulator's HIL_SENSOR counts */
#endif
    encoder_init();
    uart_init();
    sei();
#ifndef SL_BOARD_HIL
    /* the first tick must not see a channel that was never converted (SENSOR_RANGE fault) */
    while (g_adc_done != (uint8_t)((1u << SL_MAX_CHAMBERS) - 1u) && g_ms < 20u) {
    }
#endif
    const uint8_t sreg = SREG;
    cli();
    g_tick_pending = 0u;
    g_overruns = 0u;
    SREG = sreg;
}

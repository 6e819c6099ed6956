/* STM32F405 HAL (64-pin F405RG pin map; Crazyflie / EPOS class board). Register code lives here.
 *
 *   clocks   HSE SL_HSE_HZ -> PLL 168 MHz, AHB 168, APB1 42 (timers 84), APB2 84 (timers 168),
 *            flash 5 wait states + caches; every wait is bounded: if HSE or the PLL does not
 *            start the part stays on HSI 16 MHz (all buses 16 MHz) and says so (pll_ok)
 *   SysTick  1 kHz from the core clock, priority 0x80 (below USART2's 0x40): after
 *            hal_stm32_run_ticks() (the real-time image) the handler runs fw_tick() itself,
 *            preempting the main loop (link decoding, fw_background's solve); before it (boot,
 *            the bench, the HIL image) it only raises the tick flag. hal_tick_lock masks it with
 *            BASEPRI 0x80 (the UART's interrupt stays live; a SysTick that falls in the section
 *            pends and runs at the unlock)
 *   DWT      CYCCNT: hal_cycle_count()
 *   ADC1     12 bits, /4, 84-cycle sampling, one blocking conversion per read (~4.6 us)
 *            chamber 0..7 -> PC0 PC1 PC2 PC3 PC4 PC5 PA4 PA5 (IN10..IN15, IN4, IN5)
 *   valves   PWM mode 1, preloaded CCR/ARR (a new duty starts with the next period); the
 *            fail-safe override (hal_valves_force_safe) switches a channel's OCxM to forced
 *            inactive / active (not preloaded: the pin changes at once, mid-period), and the
 *            next hal_valves_set with another duty back to PWM mode 1:
 *            chambers 0,1 TIM8 CH1..4 PC6..PC9   chambers 2,3 TIM3 CH1..4 PA6 PA7 PB0 PB1
 *            chambers 4,5 TIM2 CH1..4 PA0 PA1 PB10 PB11   chambers 6,7 TIM1 CH1..4 PA8..PA11
 *            (inlet = odd channel, exhaust = the next one; in ACTUATOR_KIND MOTOR the pair is
 *            a motor's H-bridge: inlet = forward, exhaust = reverse)
 *   encoders quadrature encoders in the timers' encoder interface mode 3 (x4: both edges of A
 *            and B count), CH1 = A, CH2 = B, both inputs filtered (IC1F = IC2F = 0011: 8 samples
 *            at the timer clock against bounce) and pulled up (open-collector encoders). The
 *            counters are read as 16 bits (ARR 0xFFFF, TIM2/TIM5 too) and extended to 32 bits in
 *            hal_encoder_read, called every tick: at most 32767 counts per 1 ms tick per channel.
 *            The faster limit is the input filter: an edge must hold 8 timer clocks, so about
 *            10 M counts/s (TIM2..5, 84 MHz) / 21 M counts/s (TIM1, 168 MHz); a 1000-line encoder
 *            at 10 000 rpm makes 0.67 M counts/s. Two pin maps (the build option
 *            SL_STM32_MOTOR_PINMAP):
 *     0 (default, the pneumatic image): the valves above, and one encoder, motor channel 0 on
 *            TIM4 PB6 (A) / PB7 (B), AF2. Channels 1..7 have none (every other encoder-capable
 *            timer -- TIM1, TIM2, TIM3, TIM8 -- drives valves, and TIM5's only pins on the
 *            64-pin part, PA0/PA1, carry TIM2's PWM of chambers 4, 5): hal_encoder_read returns
 *            SL_ERR_IO and a MOTOR image latches SENSOR_RANGE on them.
 *     1 (the motor image, the tendon arm: 4 motors, 4 encoders): motors 0..3's H-bridges on the
 *            pins of chambers 0..3 above (TIM8 PC6..PC9, TIM3 PA6 PA7 PB0 PB1: forward, reverse,
 *            forward, reverse); TIM1 and TIM2 drive no valves, so four timers count encoders:
 *              motor 0  TIM4 CH1 PB6  / CH2 PB7   AF2
 *              motor 1  TIM1 CH1 PA8  / CH2 PA9   AF1
 *              motor 2  TIM2 CH1 PA15 / CH2 PB3   AF1  (JTDI / JTDO-SWO: flash and debug over
 *                                                      SWD, PA13 / PA14, not JTAG)
 *              motor 3  TIM5 CH1 PA0  / CH2 PA1   AF2
 *            Channels 4..7 have no outputs (hal_valves_set ignores them, their on-times read 0)
 *            and no encoder (SL_ERR_IO). The ADC pins are the same in both maps. TIM9 / TIM12
 *            (the other timers with CH1 / CH2 and a slave mode controller) cannot count a
 *            quadrature: their SMS codes 001..011, the encoder modes, are reserved (RM0090,
 *            TIM9..14 TIMx_SMCR), and TIM9's pins here are USART2's PA2 / PA3.
 *   RNG      hal_boot_id: one 32-bit draw at init, folded to 8 bits (bounded wait; no PLL48CLK,
 *            as without the crystal, or a part/emulator without it: the cycle counter and ADC
 *            noise instead)
 *   USART2   PA2 TX / PA3 RX, 8N1, SL_UART_BAUD: the framed serial link; RX interrupt into a
 *            512-byte ring, TX from a 1 KB ring drained by the TXE interrupt
 *   bxCAN1   PB8 RX / PB9 TX, SL_CAN_BITRATE, classic 11-bit frames, all ids into FIFO 0
 *            (polled from main); the link the host last spoke on carries the replies
 * No heap; every buffer is static and fixed. */
#include "hal_stm32f4.h"

#include <stddef.h>
#include <string.h>

#include "../../comm/frame.h"
#include "../../core/firmware.h"
#include "../../core/sl_assert.h"
#include "../../core/sl_config.h"
#include "../hal.h"
#include "stm32f405_regs.h"
#ifdef SL_BOARD_HIL
#include "../hil/hil_pwm.h"
#endif

#define WAIT_LOOPS 100000u /* bound on every busy wait (~ms at 16..168 MHz) */

#ifndef SL_STM32_MOTOR_PINMAP
#define SL_STM32_MOTOR_PINMAP 0 /* 0: pneumatic pin map (8 chambers, 1 encoder); 1: motor map (header) */
#endif
#if SL_STM32_MOTOR_PINMAP != 0 && SL_STM32_MOTOR_PINMAP != 1
#error "SL_STM32_MOTOR_PINMAP must be 0 (pneumatic pin map) or 1 (motor pin map: 4 motors, 4 encoders)"
#endif
#define PWM_TIMERS (SL_STM32_MOTOR_PINMAP ? 2u : 4u) /* valve / H-bridge timers, 2 channels each */
#define PWM_CHANNELS (2u * PWM_TIMERS)               /* chambers (or motors) with outputs */

static hal_stm32_clocks_t g_clk = { 16000000u, 16000000u, 16000000u, false, false };

static inline uint32_t irq_save(void)
{
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

static inline void irq_restore(uint32_t primask)
{
    __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}

static bool wait_set(volatile uint32_t *reg, uint32_t mask, uint32_t value)
{
    for (uint32_t i = 0; i < WAIT_LOOPS; ++i) {
        if ((*reg & mask) == value) return true;
    }
    return false;
}

/* ------------------------------------------------------------------ clocks */

static void clock_init(void)
{
    RCC_CR |= RCC_CR_HSEON;
    if (!wait_set(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        RCC_CR &= ~RCC_CR_HSEON;
        return; /* no crystal (or an emulator without RCC): HSI 16 MHz */
    }
    /* VCO in = HSE / M = 1 MHz (or 2 MHz), VCO = 336 MHz, SYSCLK = VCO / 2, 48 MHz = VCO / 7 */
    const uint32_t pllm = SL_HSE_HZ / 1000000u;
    RCC_PLLCFGR = pllm | (336u << 6) | (0u << 16) | RCC_PLLCFGR_PLLSRC_HSE | (7u << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_set(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) {
        RCC_CR &= ~(RCC_CR_PLLON | RCC_CR_HSEON);
        return;
    }
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    RCC_CFGR = RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2; /* AHB /1 */
    RCC_CFGR |= RCC_CFGR_SW_PLL;
    if (!wait_set(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) {
        RCC_CFGR = 0u; /* back to HSI, all prescalers 1 */
        return;
    }
    g_clk.sysclk_hz = 168000000u;
    g_clk.pclk1_hz = 42000000u;
    g_clk.pclk2_hz = 84000000u;
    g_clk.pll_ok = true;
}

const hal_stm32_clocks_t *hal_stm32_clocks(void) { return &g_clk; }

/* Timer kernel clock: twice the APB clock when the APB prescaler is not 1 (RM0090 7.2). */
static uint32_t timer_clock(bool apb2)
{
    const uint32_t pclk = apb2 ? g_clk.pclk2_hz : g_clk.pclk1_hz;
    return pclk == g_clk.sysclk_hz ? pclk : 2u * pclk;
}

/* ------------------------------------------------------------------ GPIO */

static void gpio_mode(uint32_t port, uint8_t pin, uint32_t mode, uint32_t af)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (mode << (2u * pin));
    if (mode == GPIO_MODE_AF) {
        const uint32_t n = pin >> 3;
        const uint32_t sh = 4u * (pin & 7u);
        GPIO_AFR(port, n) = (GPIO_AFR(port, n) & ~(0xFu << sh)) | (af << sh);
        GPIO_OSPEEDR(port) |= (2u << (2u * pin)); /* fast */
    }
}

/* ------------------------------------------------------------------ tick, cycle counter */

static volatile uint32_t g_ms;
static volatile uint32_t g_tick_pending;
static volatile uint32_t g_overruns;
static volatile bool g_run_fw_tick; /* hal_stm32_run_ticks: SysTick runs fw_tick() */

#define SCB_ICSR REG32(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define TICK_BASEPRI 0x80u /* SysTick's priority (SCB_SHPR3 below) */

void SysTick_Handler(void)
{
    g_ms++;
    if (g_run_fw_tick) {
        fw_tick();
        if (SCB_ICSR & SCB_ICSR_PENDSTSET) {
            g_overruns++; /* the tick took longer than 1 ms: the next one starts late */
        }
        return;
    }
    if (g_tick_pending) {
        g_overruns++;
    } else {
        g_tick_pending = 1u;
    }
}

void hal_stm32_run_ticks(void)
{
    const uint32_t s = irq_save();
    g_tick_pending = 0u;
    g_run_fw_tick = true;
    irq_restore(s);
}

uint32_t hal_tick_lock(void)
{
    uint32_t old;
    __asm__ volatile("mrs %0, basepri" : "=r"(old)::"memory");
    __asm__ volatile("msr basepri_max, %0" ::"r"(TICK_BASEPRI) : "memory"); /* raises only */
    return old;
}

void hal_tick_unlock(uint32_t saved)
{
    __asm__ volatile("msr basepri, %0" ::"r"(saved) : "memory");
}

uint32_t hal_cycles_per_ms(void) { return g_clk.sysclk_hz / 1000u; /* DWT CYCCNT counts SYSCLK */ }

bool hal_stm32_take_tick(void)
{
    const uint32_t s = irq_save();
    const bool due = g_tick_pending != 0u;
    g_tick_pending = 0u;
    irq_restore(s);
    return due;
}

uint32_t hal_stm32_overruns(void) { return g_overruns; }

uint32_t hal_stm32_systick_interrupts(void) { return g_ms; }

uint64_t hal_stm32_systick_count(void)
{
    uint32_t ms, val;
    do {
        ms = g_ms;
        val = SYST_CVR;
    } while (ms != g_ms || (SYST_CSR & (1u << 16)) /* COUNTFLAG: wrapped while reading */);
    const uint32_t load = SYST_RVR;
    return (uint64_t)ms * (load + 1u) + (load - val);
}

uint32_t hal_cycle_count(void) { return DWT_CYCCNT; }

void hal_tick_begin(uint32_t tick)
{
#ifdef SL_BOARD_HIL
    sl_hil_pwm_tick_begin(tick); /* the HIL image's PWM model (hal/hil/hil_pwm.h) */
#else
    (void)tick; /* PWM runs in the timers */
#endif
}

/* ------------------------------------------------------------------ ADC1 */

static const uint8_t k_adc_channel[SL_MAX_CHAMBERS] = { 10u, 11u, 12u, 13u, 14u, 15u, 4u, 5u };

static void adc_init(void)
{
    for (uint8_t p = 0; p < 6u; ++p) gpio_mode(GPIOC_BASE, p, GPIO_MODE_ANALOG, 0u);
    gpio_mode(GPIOA_BASE, 4u, GPIO_MODE_ANALOG, 0u);
    gpio_mode(GPIOA_BASE, 5u, GPIO_MODE_ANALOG, 0u);
    ADC_CCR = ADC_CCR_ADCPRE_DIV4;  /* 84 / 4 = 21 MHz (max 36) */
    ADC_CR1(ADC1_BASE) = 0u;        /* 12 bits, no scan */
    ADC_SMPR1(ADC1_BASE) = (4u << 0) | (4u << 3) | (4u << 6) | (4u << 9) | (4u << 12) | (4u << 15);
    ADC_SMPR2(ADC1_BASE) = (4u << 12) | (4u << 15); /* ch 4, 5 */
    ADC_SQR1(ADC1_BASE) = 0u;       /* one conversion */
    ADC_CR2(ADC1_BASE) = ADC_CR2_ADON;
}

#ifdef SL_BENCH_TICKS
static uint16_t g_bench_adc[SL_MAX_CHAMBERS];
void hal_stm32_bench_set_adc(uint8_t chamber, uint16_t counts)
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
    (void)k_adc_channel;
    return SL_OK;
#else
    ADC_SQR3(ADC1_BASE) = k_adc_channel[chamber];
    ADC_SR(ADC1_BASE) = 0u;
    ADC_CR2(ADC1_BASE) |= ADC_CR2_SWSTART;
    if (!wait_set(&ADC_SR(ADC1_BASE), ADC_SR_EOC, ADC_SR_EOC)) {
        return SL_ERR_IO; /* the firmware reads 0 counts: SENSOR_RANGE fault */
    }
    *counts = (uint16_t)(ADC_DR(ADC1_BASE) & 0x0FFFu);
    return SL_OK;
#endif
}

/* ------------------------------------------------------------------ motor encoders */

typedef struct {
    uint32_t base;            /* timer in encoder interface mode 3 */
    uint32_t port_a, port_b;  /* CH1 (A), CH2 (B) */
    uint8_t pin_a, pin_b, af;
} encoder_t;

/* motor channel c's encoder is k_encoders[c] (the header's pin maps) */
static const encoder_t k_encoders[] = {
    { TIM4_BASE, GPIOB_BASE, GPIOB_BASE, 6u, 7u, 2u },
#if SL_STM32_MOTOR_PINMAP
    { TIM1_BASE, GPIOA_BASE, GPIOA_BASE, 8u, 9u, 1u },
    { TIM2_BASE, GPIOA_BASE, GPIOB_BASE, 15u, 3u, 1u },
    { TIM5_BASE, GPIOA_BASE, GPIOA_BASE, 0u, 1u, 2u },
#endif
};
#define N_ENCODERS ((uint8_t)(sizeof k_encoders / sizeof k_encoders[0]))
SL_STATIC_ASSERT(N_ENCODERS <= SL_MAX_CHAMBERS, encoders_fit);

static uint16_t g_enc_last[N_ENCODERS]; /* CNT at the last read */
static int32_t g_enc_count[N_ENCODERS]; /* 32-bit extension of CNT */

static void gpio_pull_up(uint32_t port, uint8_t pin)
{
    GPIO_PUPDR(port) = (GPIO_PUPDR(port) & ~(3u << (2u * pin))) | (GPIO_PUPD_UP << (2u * pin));
}

static void encoder_init(void)
{
    /* TIM1, TIM2 and TIM4 are clocked by hal_stm32_init; TIM5 only here (the motor map) */
    if (SL_STM32_MOTOR_PINMAP) {
        RCC_APB1ENR |= RCC_APB1ENR_TIM5;
        (void)RCC_APB1ENR;
    }
    for (uint8_t c = 0; c < N_ENCODERS; ++c) {
        const encoder_t *e = &k_encoders[c];
        gpio_pull_up(e->port_a, e->pin_a);
        gpio_pull_up(e->port_b, e->pin_b);
        gpio_mode(e->port_a, e->pin_a, GPIO_MODE_AF, e->af);
        gpio_mode(e->port_b, e->pin_b, GPIO_MODE_AF, e->af);
        const uint32_t b = e->base;
        TIM_CR1(b) = 0u;
        TIM_SMCR(b) = TIM_SMCR_SMS_ENCODER3;
        /* inputs on TI1/TI2, filter fCK_INT N=8 (IC1F = IC2F = 0011) against contact bounce */
        TIM_CCMR1(b) = TIM_CCMR_CC1S_TI1 | (3u << 4) | TIM_CCMR_CC2S_TI2 | (3u << 12);
        TIM_CCMR2(b) = 0u;
        TIM_CCER(b) = 0u; /* both non-inverted */
        TIM_PSC(b) = 0u;
        TIM_ARR(b) = 0xFFFFu; /* 16 bits on every timer (TIM2/TIM5 have 32): one extension */
        TIM_CNT(b) = 0u;
        TIM_CR1(b) = TIM_CR1_CEN;
        g_enc_last[c] = 0u;
        g_enc_count[c] = 0;
    }
}

sl_err_t hal_encoder_read(uint8_t channel, int32_t *counts)
{
    if (counts == NULL) {
        return SL_ERR_NULL;
    }
    if (channel >= SL_MAX_CHAMBERS) {
        return SL_ERR_RANGE;
    }
    if (channel >= N_ENCODERS) {
        return SL_ERR_IO; /* no encoder wired on this pin map */
    }
    const uint16_t cnt = (uint16_t)(TIM_CNT(k_encoders[channel].base) & 0xFFFFu);
    g_enc_count[channel] += (int32_t)(int16_t)(uint16_t)(cnt - g_enc_last[channel]); /* signed 16-bit delta */
    g_enc_last[channel] = cnt;
    *counts = g_enc_count[channel];
    return SL_OK;
}

/* ------------------------------------------------------------------ valve PWM */

typedef struct {
    uint32_t base;
    bool apb2;     /* TIM1/TIM8: APB2 clock, advanced (MOE) */
} pwm_timer_t;

/* chambers 2k, 2k+1 share timer k: inlet CH1/CH3, exhaust CH2/CH4 (the motor pin map: motors
 * 0..3 on the first two; TIM2 and TIM1 count encoders there) */
static const pwm_timer_t k_timers[PWM_TIMERS] = {
    { TIM8_BASE, true }, { TIM3_BASE, false },
#if !SL_STM32_MOTOR_PINMAP
    { TIM2_BASE, false }, { TIM1_BASE, true },
#endif
};
SL_STATIC_ASSERT(PWM_CHANNELS <= SL_MAX_CHAMBERS, pwm_channels_fit);
static float g_period_s;
static float g_arr1[PWM_TIMERS]; /* ARR + 1 of each timer */
static float g_duty[SL_MAX_CHAMBERS][2];
static uint8_t g_forced; /* bit c: chamber c's two channels are in forced output mode */

/* A chamber's two channels share one CCMR register: chamber 2k CH1/CH2 in CCMR1, 2k+1 CH3/CH4 in
 * CCMR2; the inlet channel in bits 7:0, the exhaust channel in bits 15:8. */
static volatile uint32_t *ccmr_of(uint8_t chamber)
{
    const uint32_t b = k_timers[chamber / 2u].base;
    return (chamber & 1u) ? &TIM_CCMR2(b) : &TIM_CCMR1(b);
}

static void pwm_init(void)
{
    static const struct { uint32_t port; uint8_t pin; uint8_t af; } k_pins[2u * PWM_CHANNELS] = {
        { GPIOC_BASE, 6, 3 }, { GPIOC_BASE, 7, 3 }, { GPIOC_BASE, 8, 3 }, { GPIOC_BASE, 9, 3 },    /* TIM8 */
        { GPIOA_BASE, 6, 2 }, { GPIOA_BASE, 7, 2 }, { GPIOB_BASE, 0, 2 }, { GPIOB_BASE, 1, 2 },    /* TIM3 */
#if !SL_STM32_MOTOR_PINMAP
        { GPIOA_BASE, 0, 1 }, { GPIOA_BASE, 1, 1 }, { GPIOB_BASE, 10, 1 }, { GPIOB_BASE, 11, 1 },  /* TIM2 */
        { GPIOA_BASE, 8, 1 }, { GPIOA_BASE, 9, 1 }, { GPIOA_BASE, 10, 1 }, { GPIOA_BASE, 11, 1 },  /* TIM1 */
#endif
    };
    for (uint8_t t = 0; t < PWM_TIMERS; ++t) {
        const uint32_t b = k_timers[t].base;
        TIM_CR1(b) = TIM_CR1_ARPE;
        TIM_CCMR1(b) = TIM_CCMR_PWM1_PRELOAD | (TIM_CCMR_PWM1_PRELOAD << 8);
        TIM_CCMR2(b) = TIM_CCMR_PWM1_PRELOAD | (TIM_CCMR_PWM1_PRELOAD << 8);
        for (uint32_t ch = 1; ch <= 4u; ++ch) TIM_CCR(b, ch) = 0u; /* valves closed */
        TIM_CCER(b) = (1u << 0) | (1u << 4) | (1u << 8) | (1u << 12); /* CC1E..CC4E, active high */
        if (k_timers[t].apb2) TIM_BDTR(b) = TIM_BDTR_MOE;
    }
    for (uint8_t i = 0; i < 2u * PWM_CHANNELS; ++i) gpio_mode(k_pins[i].port, k_pins[i].pin, GPIO_MODE_AF, k_pins[i].af);
}

/* PSC and ARR for the period; UG loads them at once and restarts every timer (as the
 * emulator's PWM model restarts at a period change). */
static void pwm_set_period(float period_s)
{
    if (!(period_s >= 0.001f)) period_s = 0.001f; /* PWM_PERIOD_S range: 1 ms .. 0.1 s */
    if (period_s > SL_PWM_PERIOD_MAX_S) period_s = SL_PWM_PERIOD_MAX_S;
    const uint32_t period_us = (uint32_t)(period_s * 1.0e6f + 0.5f);
    for (uint8_t t = 0; t < PWM_TIMERS; ++t) {
        const uint32_t b = k_timers[t].base;
        const uint32_t counts = (timer_clock(k_timers[t].apb2) / 1000000u) * period_us;
        const uint32_t psc = (counts - 1u) / 65536u; /* 16-bit ARR for every timer (TIM2 too) */
        const uint32_t arr1 = counts / (psc + 1u);
        TIM_CR1(b) &= ~TIM_CR1_CEN;
        TIM_PSC(b) = psc;
        TIM_ARR(b) = arr1 - 1u;
        TIM_CNT(b) = 0u;
        TIM_EGR(b) = TIM_EGR_UG;
        TIM_CR1(b) |= TIM_CR1_CEN;
        g_arr1[t] = (float)arr1;
    }
}

static float clamp01(float d)
{
    if (!(d > 0.0f)) return 0.0f; /* NaN-safe */
    return d > 1.0f ? 1.0f : d;
}

void hal_valves_set(uint8_t chamber, float inlet_duty, float exhaust_duty, float period_s)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
#ifdef SL_BOARD_HIL
    sl_hil_pwm_set(chamber, inlet_duty, exhaust_duty, period_s);
#endif
    if (period_s != g_period_s) {
        g_period_s = period_s;
        pwm_set_period(period_s);
    }
    if (chamber >= PWM_CHANNELS) {
        return; /* no outputs on this pin map (the motor map's channels 4..7) */
    }
    const uint8_t t = (uint8_t)(chamber / 2u);
    const uint32_t ch = (chamber & 1u) ? 3u : 1u;
    const float in = clamp01(inlet_duty);
    const float ex = clamp01(exhaust_duty);
    const uint8_t bit = (uint8_t)(1u << chamber);
    if ((g_forced & bit) && in == g_duty[chamber][0] && ex == g_duty[chamber][1]) {
        return; /* the forced levels again: the channels stay forced */
    }
    /* PWM mode 1: high while CNT < CCR; CCR = ARR + 1 is always high */
    TIM_CCR(k_timers[t].base, ch) = (uint32_t)(in * g_arr1[t] + 0.5f);
    TIM_CCR(k_timers[t].base, ch + 1u) = (uint32_t)(ex * g_arr1[t] + 0.5f);
    if (g_forced & bit) {
        /* back to PWM mode 1: OCxREF follows CNT < CCR from the next compare change, on the
         * preloaded CCR of the next period (RM0090, TIMx "PWM mode") */
        *ccmr_of(chamber) = TIM_CCMR_PWM1_PRELOAD | (TIM_CCMR_PWM1_PRELOAD << 8);
        g_forced = (uint8_t)(g_forced & ~bit);
    }
    g_duty[chamber][0] = in;
    g_duty[chamber][1] = ex;
}

void hal_valves_force_safe(uint8_t chamber, bool exhaust_open)
{
    if (chamber >= SL_MAX_CHAMBERS) {
        return;
    }
#ifdef SL_BOARD_HIL
    sl_hil_pwm_force_safe(chamber, exhaust_open);
#endif
    if (chamber >= PWM_CHANNELS) {
        return; /* no outputs on this pin map (the motor map's channels 4..7) */
    }
    /* the pins first (one write, both channels, at once), then the compare values of the same
     * levels (CCR = 0 / ARR + 1, latched at the next update) for a later return to PWM mode */
    *ccmr_of(chamber) = TIM_CCMR_FORCE_LOW | ((exhaust_open ? TIM_CCMR_FORCE_HIGH : TIM_CCMR_FORCE_LOW) << 8);
    const uint8_t t = (uint8_t)(chamber / 2u);
    const uint32_t ch = (chamber & 1u) ? 3u : 1u;
    TIM_CCR(k_timers[t].base, ch) = 0u;
    TIM_CCR(k_timers[t].base, ch + 1u) = exhaust_open ? (uint32_t)(g_arr1[t] + 0.5f) : 0u;
    g_forced = (uint8_t)(g_forced | (1u << chamber));
    g_duty[chamber][0] = 0.0f;
    g_duty[chamber][1] = exhaust_open ? 1.0f : 0.0f;
}

/* The timers do not report per-tick on-times: the commanded duty's share of one tick (exact on
 * average; the emulator's hal_host.c models the phase within the period). The HIL image
 * (SL_BOARD_HIL) reports fw_emu's PWM model instead (hal/hil/hil_pwm.h): HIL_ACTUATOR then says
 * what fw_emu says for the same duties. */
void hal_valves_on_time_us(uint8_t chamber, uint16_t *inlet_us, uint16_t *exhaust_us)
{
#ifdef SL_BOARD_HIL
    sl_hil_pwm_on_time_us(chamber, inlet_us, exhaust_us);
    return;
#endif
    if (inlet_us == NULL || exhaust_us == NULL) {
        return;
    }
    if (chamber >= PWM_CHANNELS) { /* beyond SL_MAX_CHAMBERS, or no outputs on this pin map */
        *inlet_us = 0u;
        *exhaust_us = 0u;
        return;
    }
    *inlet_us = (uint16_t)(g_duty[chamber][0] * (float)SL_TICK_US + 0.5f);
    *exhaust_us = (uint16_t)(g_duty[chamber][1] * (float)SL_TICK_US + 0.5f);
}

/* ------------------------------------------------------------------ USART2 framed link */

#define RX_SIZE 512u
#define TX_SIZE 1024u
SL_STATIC_ASSERT((RX_SIZE & (RX_SIZE - 1u)) == 0u && (TX_SIZE & (TX_SIZE - 1u)) == 0u, ring_pow2);

static volatile uint8_t g_rx[RX_SIZE];
static volatile uint32_t g_rx_head, g_rx_tail, g_rx_lost;
static volatile uint8_t g_tx[TX_SIZE];
static volatile uint32_t g_tx_head, g_tx_tail;
static uint8_t g_tx_seq;
static sl_frame_stream_t g_stream;

typedef enum { LINK_SERIAL = 0, LINK_CAN = 1 } link_t;
static link_t g_active = LINK_SERIAL;

void USART2_IRQHandler(void)
{
    const uint32_t sr = USART_SR(USART2_BASE);
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        const uint8_t byte = (uint8_t)USART_DR(USART2_BASE); /* SR then DR also clears ORE/FE/NF */
        if (sr & (USART_SR_ORE | USART_SR_FE | USART_SR_NF)) g_rx_lost++;
        const uint32_t next = (g_rx_head + 1u) & (RX_SIZE - 1u);
        if (next == g_rx_tail) {
            g_rx_lost++;
        } else {
            g_rx[g_rx_head] = byte;
            g_rx_head = next;
        }
    }
    if ((sr & USART_SR_TXE) && (USART_CR1(USART2_BASE) & USART_CR1_TXEIE)) {
        if (g_tx_head == g_tx_tail) {
            USART_CR1(USART2_BASE) &= ~USART_CR1_TXEIE;
        } else {
            USART_DR(USART2_BASE) = g_tx[g_tx_tail];
            g_tx_tail = (g_tx_tail + 1u) & (TX_SIZE - 1u);
        }
    }
}

static void uart_init(void)
{
    gpio_mode(GPIOA_BASE, 2u, GPIO_MODE_AF, 7u);
    gpio_mode(GPIOA_BASE, 3u, GPIO_MODE_AF, 7u);
    GPIO_PUPDR(GPIOA_BASE) = (GPIO_PUPDR(GPIOA_BASE) & ~(3u << 6)) | (1u << 6); /* RX pull-up */
    USART_CR1(USART2_BASE) = 0u;
    USART_BRR(USART2_BASE) = (g_clk.pclk1_hz + SL_UART_BAUD / 2u) / SL_UART_BAUD; /* OVER8 = 0 */
    USART_CR2(USART2_BASE) = 0u;
    USART_CR3(USART2_BASE) = 0u;
    USART_CR1(USART2_BASE) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    sl_frame_stream_init(&g_stream);
    NVIC_IPR8(IRQ_USART2) = 0x40u;
    NVIC_ISER(IRQ_USART2 / 32u) = 1u << (IRQ_USART2 % 32u);
}

#ifdef SL_BOARD_HIL
/* The HIL image drains its TX ring from the main loop (hal_stm32_poll_links) and from
 * serial_send, writing DR while TXE is set, instead of from the TXE interrupt: QEMU 7.2's
 * stm32f2xx_usart (netduinoplus2) never raises TXE or TC interrupts -- it sends each DR write
 * at once and only RXNE interrupts -- so TXEIE would leave the ring full forever. On a real
 * F405 this is the same byte stream, sent one byte per TXE as the interrupt would. Only the
 * TXE interrupt's work moves: the RX interrupt is the production image's. */
static void serial_tx_pump(void)
{
    while (g_tx_head != g_tx_tail && (USART_SR(USART2_BASE) & USART_SR_TXE)) {
        USART_DR(USART2_BASE) = g_tx[g_tx_tail];
        g_tx_tail = (g_tx_tail + 1u) & (TX_SIZE - 1u);
    }
}
#endif

static sl_err_t serial_send(const sl_msg_t *msg)
{
    uint8_t wire[SL_FRAME_WIRE_MAX];
    size_t n = 0;
    const sl_err_t err = sl_frame_encode(msg, g_tx_seq, wire, sizeof wire, &n);
    if (err != SL_OK) {
        return err;
    }
    const uint32_t used = (g_tx_head - g_tx_tail) & (TX_SIZE - 1u);
    if (TX_SIZE - 1u - used < n) {
        return SL_ERR_SIZE; /* all or nothing */
    }
    g_tx_seq++;
    uint32_t head = g_tx_head;
    for (size_t i = 0; i < n; ++i) {
        g_tx[head] = wire[i];
        head = (head + 1u) & (TX_SIZE - 1u);
    }
    g_tx_head = head;
#ifdef SL_BOARD_HIL
    serial_tx_pump();
#else
    USART_CR1(USART2_BASE) |= USART_CR1_TXEIE;
#endif
    return SL_OK;
}

static void serial_poll(void)
{
    const uint32_t s = irq_save();
    const uint32_t lost = g_rx_lost;
    g_rx_lost = 0u;
    irq_restore(s);
    if (lost) {
        fw_on_link_error(SL_ERR_IO); /* the decoder resynchronises at the next delimiter */
    }
    while (g_rx_tail != g_rx_head) {
        const uint8_t byte = g_rx[g_rx_tail];
        g_rx_tail = (g_rx_tail + 1u) & (RX_SIZE - 1u);
        sl_msg_t m;
        uint8_t seq;
        const sl_err_t err = sl_frame_stream_push(&g_stream, byte, &m, &seq);
        if (err == SL_OK) {
            g_active = LINK_SERIAL;
            fw_on_message(&m);
        } else if (err != SL_ERR_PENDING) {
            fw_on_link_error(err);
        }
    }
}

/* ------------------------------------------------------------------ bxCAN1 */

#if SL_STM32_CAN
static void can_init(void)
{
    gpio_mode(GPIOB_BASE, 8u, GPIO_MODE_AF, 9u);
    gpio_mode(GPIOB_BASE, 9u, GPIO_MODE_AF, 9u);
    CAN_MCR = CAN_MCR_INRQ | CAN_MCR_ABOM; /* leave sleep, enter init; automatic bus-off recovery */
    if (!wait_set(&CAN_MSR, CAN_MSR_INAK, CAN_MSR_INAK)) {
        return;
    }
    /* bit = 1 + TS1 + TS2 time quanta, sample point ~ 80-87 %: the largest n in 16..8 that divides */
    uint32_t n = 16u;
    for (; n >= 8u; --n) {
        if (g_clk.pclk1_hz % (SL_CAN_BITRATE * n) == 0u) break;
    }
    if (n < 8u) return;
    const uint32_t brp = g_clk.pclk1_hz / (SL_CAN_BITRATE * n);
    const uint32_t ts2 = 2u, ts1 = n - 1u - ts2;
    CAN_BTR = ((ts2 - 1u) << 20) | ((ts1 - 1u) << 16) | (brp - 1u); /* SJW 1, normal mode */
    /* filter bank 0: 32-bit mask 0 -> every id into FIFO 0 */
    CAN_FMR |= CAN_FMR_FINIT;
    CAN_FA1R &= ~1u;
    CAN_FM1R &= ~1u;
    CAN_FS1R |= 1u;
    CAN_FFA1R &= ~1u;
    CAN_F0R1 = 0u;
    CAN_F0R2 = 0u;
    CAN_FA1R |= 1u;
    CAN_FMR &= ~CAN_FMR_FINIT;
    CAN_MCR &= ~CAN_MCR_INRQ;
    g_clk.can_ok = wait_set(&CAN_MSR, CAN_MSR_INAK, 0u); /* needs 11 recessive bits on the bus */
}

static void can_poll(void)
{
    if (!g_clk.can_ok) return;
    for (uint8_t k = 0; k < 3u && (CAN_RF0R & CAN_RF0R_FMP0); ++k) {
        const uint32_t rir = CAN_RI0R;
        const uint32_t dlc = CAN_RDT0R & 0xFu;
        const uint32_t lo = CAN_RDL0R, hi = CAN_RDH0R;
        CAN_RF0R = CAN_RF0R_RFOM0; /* release the FIFO slot */
        if ((rir & (CAN_RIR_IDE | CAN_RIR_RTR)) || dlc > 8u) {
            fw_on_link_error(SL_ERR_UNKNOWN_ID); /* extended and remote frames are not the protocol's */
            continue;
        }
        sl_msg_t m;
        m.id = (uint16_t)(rir >> 21);
        m.len = (uint8_t)dlc;
        for (uint8_t i = 0; i < 4u; ++i) {
            m.data[i] = (uint8_t)(lo >> (8u * i));
            m.data[4u + i] = (uint8_t)(hi >> (8u * i));
        }
        g_active = LINK_CAN;
        fw_on_message(&m);
    }
    if (CAN_RF0R & CAN_RF0R_FOVR0) {
        CAN_RF0R = CAN_RF0R_FOVR0;
        fw_on_link_error(SL_ERR_IO);
    }
}

static sl_err_t can_send(const sl_msg_t *msg)
{
    if (!g_clk.can_ok) return SL_ERR_IO;
    if (msg->len > 8u || msg->id > SL_FRAME_ID_MAX) return SL_ERR_RANGE;
    const uint32_t tsr = CAN_TSR;
    uint32_t mb = 0;
    while (mb < 3u && !(tsr & (CAN_TSR_TME0 << mb))) ++mb;
    if (mb == 3u) return SL_ERR_SIZE; /* every mailbox busy */
    uint32_t lo = 0, hi = 0;
    for (uint8_t i = 0; i < 4u; ++i) {
        if (i < msg->len) lo |= (uint32_t)msg->data[i] << (8u * i);
        if (4u + i < msg->len) hi |= (uint32_t)msg->data[4u + i] << (8u * i);
    }
    CAN_TDTR(mb) = msg->len;
    CAN_TDLR(mb) = lo;
    CAN_TDHR(mb) = hi;
    CAN_TIR(mb) = ((uint32_t)msg->id << 21) | CAN_TIR_TXRQ;
    return SL_OK;
}
#endif

bool hal_stm32_io_pending(void)
{
    if (g_rx_tail != g_rx_head || g_rx_lost != 0u) return true;
    if (g_tx_head != g_tx_tail && !(USART_CR1(USART2_BASE) & USART_CR1_TXEIE)) return true; /* polled TX */
#if SL_STM32_CAN
    if (g_clk.can_ok && (CAN_RF0R & CAN_RF0R_FMP0)) return true;
#endif
    return false;
}

void hal_stm32_poll_links(void)
{
#ifdef SL_BOARD_HIL
    serial_tx_pump();
#endif
    serial_poll();
#if SL_STM32_CAN
    can_poll();
#endif
}

sl_err_t hal_link_send(const sl_msg_t *msg)
{
    if (msg == NULL) {
        return SL_ERR_NULL;
    }
#ifdef SL_BENCH_TICKS
    if (msg->len < 255u) {
        return SL_OK; /* bench: no link, as fw_emu --bench-ticks */
    }
#endif
#if SL_STM32_CAN
    if (g_active == LINK_CAN) {
        return can_send(msg);
    }
#endif
    return serial_send(msg);
}

/* ------------------------------------------------------------------ boot id */

static uint8_t g_boot_id;

static uint8_t fold8(uint32_t x)
{
    return (uint8_t)(x ^ (x >> 8) ^ (x >> 16) ^ (x >> 24));
}

/* One RNG draw (RM0090, RNG functional description: RNGEN, wait DRDY, DR valid only while SECS and CECS are clear; the
 * first word after enabling is discarded). Without PLL48CLK (no crystal: HSI only) or a working
 * RNG the wait is bounded and the id comes from the cycle counter after the clock start-up and
 * ADC noise: still a draw, less uniform. Never 0. */
static void boot_id_init(void)
{
    uint32_t x = 0u;
    bool ok = false;
    RCC_AHB2ENR |= RCC_AHB2ENR_RNGEN;
    (void)RCC_AHB2ENR;
    RNG_CR = RNG_CR_RNGEN;
    for (uint8_t k = 0; k < 2u; ++k) {
        ok = wait_set(&RNG_SR, RNG_SR_DRDY, RNG_SR_DRDY) && !(RNG_SR & (RNG_SR_SECS | RNG_SR_CECS));
        if (!ok) break;
        x = RNG_DR;
    }
    RNG_CR = 0u;
    RCC_AHB2ENR &= ~RCC_AHB2ENR_RNGEN;
    if (!ok) {
        uint16_t a = 0u;
        (void)hal_adc_read(0u, &a);
        x = DWT_CYCCNT ^ ((uint32_t)a << 16) ^ SYST_CVR;
    }
    g_boot_id = fold8(x);
    if (g_boot_id == 0u) g_boot_id = 1u; /* 0 means "not booted" */
}

uint8_t hal_boot_id(void) { return g_boot_id != 0u ? g_boot_id : 1u; }

/* ------------------------------------------------------------------ init */

void hal_stm32_init(void)
{
    clock_init();
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOA | RCC_AHB1ENR_GPIOB | RCC_AHB1ENR_GPIOC;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2 | RCC_APB1ENR_TIM3 | RCC_APB1ENR_TIM4 | RCC_APB1ENR_USART2 | (SL_STM32_CAN ? RCC_APB1ENR_CAN1 : 0u);
    RCC_APB2ENR |= RCC_APB2ENR_TIM1 | RCC_APB2ENR_TIM8 | RCC_APB2ENR_ADC1;
    (void)RCC_APB2ENR; /* the enables take effect before the first peripheral access */

    DEMCR |= DEMCR_TRCENA;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= DWT_CTRL_CYCCNTENA;

    adc_init();
    pwm_init();
    encoder_init();
    uart_init();
    boot_id_init();
#if SL_STM32_CAN
    can_init();
#endif
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | (TICK_BASEPRI << 24); /* SysTick below the UART */
    SYST_RVR = g_clk.sysclk_hz / SL_TICK_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    __asm__ volatile("cpsie i" ::: "memory");
}

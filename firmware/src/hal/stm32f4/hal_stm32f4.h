/* STM32F405 HAL: what main_stm32f4.c needs beyond hal.h. Register code lives in
 * hal_stm32f4.c (and the startup file) only. */
#ifndef SL_HAL_STM32F4_H
#define SL_HAL_STM32F4_H

#include <stdbool.h>
#include <stdint.h>

#ifndef SL_HSE_HZ
#define SL_HSE_HZ 8000000u   /* board crystal; PLL -> 168 MHz. Without one the part runs on HSI 16 MHz */
#endif
#ifndef SL_UART_BAUD
#define SL_UART_BAUD 1000000u /* USART2: exact at PCLK1 = 42 MHz (BRR 2.625) and at 16 MHz */
#endif
#ifndef SL_CAN_BITRATE
#define SL_CAN_BITRATE 1000000u
#endif
#ifndef SL_STM32_CAN
#define SL_STM32_CAN 1 /* bxCAN1 on PB8/PB9 as a second link (0: serial only) */
#endif

#define HAL_STM32_ADC_BITS 12u

typedef struct {
    uint32_t sysclk_hz, pclk1_hz, pclk2_hz;
    bool pll_ok;     /* false: HSE or PLL did not start, running on HSI 16 MHz */
    bool can_ok;     /* bxCAN1 left initialisation mode (needs a transceiver on an idle bus) */
} hal_stm32_clocks_t;

void hal_stm32_init(void);
const hal_stm32_clocks_t *hal_stm32_clocks(void);
bool hal_stm32_take_tick(void);
/* From now on the SysTick interrupt runs fw_tick() every ms (the real-time image, after fw_init;
 * hal_stm32_take_tick then stays false). Before, SysTick only raises the flag. */
void hal_stm32_run_ticks(void);
/* Serial ring and CAN FIFO 0 -> fw_on_message(). */
void hal_stm32_poll_links(void);
uint32_t hal_stm32_overruns(void);
/* SysTick interrupts taken since boot (one per ms). */
uint32_t hal_stm32_systick_interrupts(void);
/* Work for hal_stm32_poll_links: received bytes (or CAN frames) to decode, or bytes of a
 * polled TX ring to send (the HIL image sleeps in WFI only while there is none). */
bool hal_stm32_io_pending(void);
/* SysTick input clocks since SysTick started (bench timing: QEMU has no DWT). */
uint64_t hal_stm32_systick_count(void);

/* Bench builds: fixed sensor readings instead of the ADC; messages discarded. */
void hal_stm32_bench_set_adc(uint8_t chamber, uint16_t counts);

#endif

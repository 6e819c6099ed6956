/* STM32F405 registers used by the SoftLoop HAL: written by hand from RM0090 (rev 19) and the
 * Cortex-M4 generic user guide / ARMv7-M ARM. No vendor or CMSIS headers. Private to
 * hal/stm32f4/. Addresses: RM0090 section 2.3 "Memory map"; offsets: each peripheral's
 * register map section (given with each block). */
#ifndef SL_STM32F405_REGS_H
#define SL_STM32F405_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* ---- Cortex-M4 core (ARMv7-M ARM B3) ---- */
#define SYST_CSR REG32(0xE000E010u)   /* SysTick control and status */
#define SYST_RVR REG32(0xE000E014u)   /* reload value */
#define SYST_CVR REG32(0xE000E018u)   /* current value */
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2)  /* 1: processor clock */
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_IPR8(irq) (*(volatile uint8_t *)(uintptr_t)(0xE000E400u + (irq)))
#define SCB_VTOR REG32(0xE000ED08u)
#define SCB_SHPR3 REG32(0xE000ED20u)  /* SysTick priority: bits 31:24 */
#define SCB_CPACR REG32(0xE000ED88u)  /* CP10/CP11 full access: bits 23:20 = 0xF */
#define DEMCR REG32(0xE000EDFCu)      /* debug exception and monitor control */
#define DEMCR_TRCENA (1u << 24)
#define DWT_CTRL REG32(0xE0001000u)
#define DWT_CYCCNT REG32(0xE0001004u)
#define DWT_CTRL_CYCCNTENA (1u << 0)

/* ---- IRQ numbers (RM0090 table 61) ---- */
#define IRQ_CAN1_RX0 20u
#define IRQ_USART2 38u

/* ---- RCC 0x40023800 (RM0090 7.3) ---- */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04u)
#define RCC_CFGR REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30u)
#define RCC_AHB2ENR REG32(RCC_BASE + 0x34u)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40u)
#define RCC_APB2ENR REG32(RCC_BASE + 0x44u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIOA (1u << 0)
#define RCC_AHB1ENR_GPIOB (1u << 1)
#define RCC_AHB1ENR_GPIOC (1u << 2)
#define RCC_AHB2ENR_RNGEN (1u << 6)
#define RCC_APB1ENR_TIM2 (1u << 0)
#define RCC_APB1ENR_TIM3 (1u << 1)
#define RCC_APB1ENR_TIM4 (1u << 2)
#define RCC_APB1ENR_TIM5 (1u << 3)
#define RCC_APB1ENR_USART2 (1u << 17)
#define RCC_APB1ENR_CAN1 (1u << 25)
#define RCC_APB2ENR_TIM1 (1u << 0)
#define RCC_APB2ENR_TIM8 (1u << 1)
#define RCC_APB2ENR_ADC1 (1u << 8)

/* ---- Flash interface 0x40023C00 (RM0090 3.9) ---- */
#define FLASH_ACR REG32(0x40023C00u)
#define FLASH_ACR_LATENCY_5WS 5u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* ---- GPIO A/B/C (RM0090 8.4) ---- */
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIOC_BASE 0x40020800u
#define GPIO_MODER(b) REG32((b) + 0x00u)
#define GPIO_OSPEEDR(b) REG32((b) + 0x08u)
#define GPIO_PUPDR(b) REG32((b) + 0x0Cu)
#define GPIO_AFR(b, n) REG32((b) + 0x20u + 4u * (n)) /* n = 0: AFRL (pins 0-7), 1: AFRH */
#define GPIO_MODE_AF 2u
#define GPIO_MODE_ANALOG 3u
#define GPIO_PUPD_UP 1u /* PUPDR: pull-up */

/* ---- USART2 0x40004400 (RM0090 30.6) ---- */
#define USART2_BASE 0x40004400u
#define USART_SR(b) REG32((b) + 0x00u)
#define USART_DR(b) REG32((b) + 0x04u)
#define USART_BRR(b) REG32((b) + 0x08u)
#define USART_CR1(b) REG32((b) + 0x0Cu)
#define USART_CR2(b) REG32((b) + 0x10u)
#define USART_CR3(b) REG32((b) + 0x14u)
#define USART_SR_FE (1u << 1)
#define USART_SR_NF (1u << 2)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

/* ---- ADC1 0x40012000, common 0x40012300 (RM0090 13.13) ---- */
#define ADC1_BASE 0x40012000u
#define ADC_SR(b) REG32((b) + 0x00u)
#define ADC_CR1(b) REG32((b) + 0x04u)
#define ADC_CR2(b) REG32((b) + 0x08u)
#define ADC_SMPR1(b) REG32((b) + 0x0Cu) /* channels 10..18 */
#define ADC_SMPR2(b) REG32((b) + 0x10u) /* channels 0..9 */
#define ADC_SQR1(b) REG32((b) + 0x2Cu)
#define ADC_SQR3(b) REG32((b) + 0x34u)
#define ADC_DR(b) REG32((b) + 0x4Cu)
#define ADC_CCR REG32(0x40012300u + 0x04u)
#define ADC_SR_EOC (1u << 1)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_SWSTART (1u << 30)
#define ADC_CCR_ADCPRE_DIV4 (1u << 16)

/* ---- TIM1/TIM8 (advanced, APB2), TIM2/TIM3 (general purpose, APB1) (RM0090 17.4, 18.4) ---- */
#define TIM1_BASE 0x40010000u
#define TIM8_BASE 0x40010400u
#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define TIM4_BASE 0x40000800u /* encoder interface (ACTUATOR_KIND MOTOR, channel 0) */
#define TIM5_BASE 0x40000C00u /* encoder interface, motor pin map: channel 3 (PA0/PA1) */
#define TIM_SMCR(b) REG32((b) + 0x08u)
#define TIM_SMCR_SMS_ENCODER3 3u    /* SMS = 011: count on TI1 and TI2 edges (x4) */
#define TIM_CCMR_CC1S_TI1 (1u << 0) /* IC1 mapped on TI1 */
#define TIM_CCMR_CC2S_TI2 (1u << 8) /* IC2 mapped on TI2 */
#define TIM_CR1(b) REG32((b) + 0x00u)
#define TIM_EGR(b) REG32((b) + 0x14u)
#define TIM_CCMR1(b) REG32((b) + 0x18u)
#define TIM_CCMR2(b) REG32((b) + 0x1Cu)
#define TIM_CCER(b) REG32((b) + 0x20u)
#define TIM_CNT(b) REG32((b) + 0x24u)
#define TIM_PSC(b) REG32((b) + 0x28u)
#define TIM_ARR(b) REG32((b) + 0x2Cu)
#define TIM_CCR(b, ch) REG32((b) + 0x34u + 4u * ((ch) - 1u)) /* ch = 1..4 */
#define TIM_BDTR(b) REG32((b) + 0x44u)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_EGR_UG (1u << 0)
#define TIM_CCMR_PWM1_PRELOAD 0x68u /* OCxM = 110 (PWM mode 1), OCxPE = 1: one 8-bit half */
/* OCxM = 100 / 101: OCxREF forced low / high at once, whatever CNT and CCRx (RM0090, TIMx
 * "Forced output mode"; OCxM is not preloaded, only CCRx is), OCxPE kept */
#define TIM_CCMR_FORCE_LOW 0x48u
#define TIM_CCMR_FORCE_HIGH 0x58u
#define TIM_BDTR_MOE (1u << 15)

/* ---- RNG 0x50060800 (RM0090 24.4), clocked by PLL48CLK ---- */
#define RNG_CR REG32(0x50060800u + 0x00u)
#define RNG_SR REG32(0x50060800u + 0x04u)
#define RNG_DR REG32(0x50060800u + 0x08u)
#define RNG_CR_RNGEN (1u << 2)
#define RNG_SR_DRDY (1u << 0)
#define RNG_SR_CECS (1u << 1) /* clock error: PLL48CLK missing or too slow */
#define RNG_SR_SECS (1u << 2) /* seed error: the analogue source is stuck */

/* ---- bxCAN1 0x40006400 (RM0090 32.9) ---- */
#define CAN1_BASE 0x40006400u
#define CAN_MCR REG32(CAN1_BASE + 0x000u)
#define CAN_MSR REG32(CAN1_BASE + 0x004u)
#define CAN_TSR REG32(CAN1_BASE + 0x008u)
#define CAN_RF0R REG32(CAN1_BASE + 0x00Cu)
#define CAN_BTR REG32(CAN1_BASE + 0x01Cu)
#define CAN_TIR(n) REG32(CAN1_BASE + 0x180u + 0x10u * (n))
#define CAN_TDTR(n) REG32(CAN1_BASE + 0x184u + 0x10u * (n))
#define CAN_TDLR(n) REG32(CAN1_BASE + 0x188u + 0x10u * (n))
#define CAN_TDHR(n) REG32(CAN1_BASE + 0x18Cu + 0x10u * (n))
#define CAN_RI0R REG32(CAN1_BASE + 0x1B0u)
#define CAN_RDT0R REG32(CAN1_BASE + 0x1B4u)
#define CAN_RDL0R REG32(CAN1_BASE + 0x1B8u)
#define CAN_RDH0R REG32(CAN1_BASE + 0x1BCu)
#define CAN_FMR REG32(CAN1_BASE + 0x200u)
#define CAN_FM1R REG32(CAN1_BASE + 0x204u)
#define CAN_FS1R REG32(CAN1_BASE + 0x20Cu)
#define CAN_FFA1R REG32(CAN1_BASE + 0x214u)
#define CAN_FA1R REG32(CAN1_BASE + 0x21Cu)
#define CAN_F0R1 REG32(CAN1_BASE + 0x240u)
#define CAN_F0R2 REG32(CAN1_BASE + 0x244u)
#define CAN_MCR_INRQ (1u << 0)
#define CAN_MCR_SLEEP (1u << 1)
#define CAN_MCR_ABOM (1u << 6)
#define CAN_MSR_INAK (1u << 0)
#define CAN_TSR_TME0 (1u << 26)
#define CAN_RF0R_FMP0 3u
#define CAN_RF0R_FOVR0 (1u << 4)
#define CAN_RF0R_RFOM0 (1u << 5)
#define CAN_RIR_IDE (1u << 2)
#define CAN_RIR_RTR (1u << 1)
#define CAN_TIR_TXRQ (1u << 0)
#define CAN_FMR_FINIT (1u << 0)

#endif

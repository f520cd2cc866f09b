/* STM32F405/407 registers used by the port (RM0090), written against addresses directly. */
#ifndef ECP210_STM32F4_REGS_H
#define ECP210_STM32F4_REGS_H

#include <stdint.h>

#ifndef REG /* the modelled board (firmware/harness) maps registers onto its register file */
#define REG(addr) (*(volatile uint32_t *)(addr))
#endif
#ifndef WAIT_FOR_INTERRUPT
#define WAIT_FOR_INTERRUPT() __asm volatile("wfi")
#endif

/* Cortex-M4 core */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_CPACR REG(0xE000ED88u)

/* RCC and flash */
#define RCC 0x40023800u
#define RCC_CR REG(RCC + 0x00u)
#define RCC_PLLCFGR REG(RCC + 0x04u)
#define RCC_CFGR REG(RCC + 0x08u)
#define RCC_AHB1ENR REG(RCC + 0x30u)
#define RCC_APB1ENR REG(RCC + 0x40u)
#define RCC_APB2ENR REG(RCC + 0x44u)
#define RCC_CSR REG(RCC + 0x74u) /* bit 29 IWDGRSTF, bit 24 RMVF (RM0090 7.3.21) */

/* IWDG, the independent watchdog on the 32 kHz LSI (RM0090 section 19) */
#define IWDG_KR REG(0x40003000u)
#define IWDG_PR REG(0x40003004u)
#define IWDG_RLR REG(0x40003008u)
#define IWDG_SR REG(0x4000300Cu)
#define FLASH_ACR REG(0x40023C00u)

/* GPIO ports */
#define GPIOA 0x40020000u
#define GPIOB 0x40020400u
#define GPIO_MODER(p) REG((p) + 0x00u)
#define GPIO_PUPDR(p) REG((p) + 0x0Cu)
#define GPIO_IDR(p) REG((p) + 0x10u)
#define GPIO_BSRR(p) REG((p) + 0x18u)
#define GPIO_AFRL(p) REG((p) + 0x20u)
#define GPIO_AFRH(p) REG((p) + 0x24u)

/* 32-bit general-purpose timers (encoder mode) */
#define TIM2 0x40000000u
#define TIM5 0x40000C00u
#define TIM_CR1(t) REG((t) + 0x00u)
#define TIM_SMCR(t) REG((t) + 0x08u)
#define TIM_CCMR1(t) REG((t) + 0x18u)
#define TIM_CCER(t) REG((t) + 0x20u)
#define TIM_EGR(t) REG((t) + 0x14u)
#define TIM_CNT(t) REG((t) + 0x24u)
#define TIM_PSC(t) REG((t) + 0x28u)
#define TIM_ARR(t) REG((t) + 0x2Cu)

/* SPI1 (the 16-bit DAC) */
#define SPI1 0x40013000u
#define SPI_CR1 REG(SPI1 + 0x00u)
#define SPI_SR REG(SPI1 + 0x08u)
#define SPI_DR REG(SPI1 + 0x0Cu)

/* USARTs: USART1 the serial wire; USART2 the QEMU build's CAN wire (slcan, main.c) */
#define USART1 0x40011000u
#define USART2 0x40004400u
#define USART_SR(u) REG((u) + 0x00u)
#define USART_DR(u) REG((u) + 0x04u)
#define USART_BRR(u) REG((u) + 0x08u)
#define USART_CR1(u) REG((u) + 0x0Cu)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_SR_ORE (1u << 3)
#define USART_CR1_TXEIE (1u << 7)
/* CR1 bit 7 (TXEIE) through the peripheral bit-band alias (RM0090 2.3.3): a single-bit write,
 * atomic between the main loop and the interrupt */
#define USART_TXEIE_BB(u) REG(0x42000000u + ((u) + 0x0Cu - 0x40000000u) * 32u + 7u * 4u)

/* bxCAN1 (the CAN wire) */
#define CAN1 0x40006400u
#define CAN_MCR REG(CAN1 + 0x000u)
#define CAN_MSR REG(CAN1 + 0x004u)
#define CAN_TSR REG(CAN1 + 0x008u)
#define CAN_RF0R REG(CAN1 + 0x00Cu)
#define CAN_BTR REG(CAN1 + 0x01Cu)
#define CAN_TIR(m) REG(CAN1 + 0x180u + 0x10u * (m))
#define CAN_TDTR(m) REG(CAN1 + 0x184u + 0x10u * (m))
#define CAN_TDLR(m) REG(CAN1 + 0x188u + 0x10u * (m))
#define CAN_TDHR(m) REG(CAN1 + 0x18Cu + 0x10u * (m))
#define CAN_RI0R REG(CAN1 + 0x1B0u)
#define CAN_RDT0R REG(CAN1 + 0x1B4u)
#define CAN_RDL0R REG(CAN1 + 0x1B8u)
#define CAN_RDH0R REG(CAN1 + 0x1BCu)
#define CAN_FMR REG(CAN1 + 0x200u)
#define CAN_FS1R REG(CAN1 + 0x20Cu)
#define CAN_FA1R REG(CAN1 + 0x21Cu)
#define CAN_F0R1 REG(CAN1 + 0x240u)
#define CAN_F0R2 REG(CAN1 + 0x244u)

#endif

/* i.MX RT1062 registers used by the Teensy 4.x port (i.MX RT1060 reference manual, rev. 3). */
#ifndef ECP210_IMXRT_REGS_H
#define ECP210_IMXRT_REGS_H

#include <stdint.h>

#ifndef REG /* the modelled board (firmware/harness) maps registers onto its register file */
#define REG(addr) (*(volatile uint32_t *)(addr))
#define REG16(addr) (*(volatile uint16_t *)(addr))
#endif
#ifndef IRQ_OFF
#define IRQ_OFF() __asm volatile("cpsid i" ::: "memory")
#define IRQ_ON() __asm volatile("cpsie i" ::: "memory")
#endif

#define SCB_VTOR REG(0xE000ED08u)
#define SCB_CPACR REG(0xE000ED88u)
#define NVIC_ISER(n) REG(0xE000E100u + 4u * (n))

/* CCM: clock roots and gates */
#define CCM 0x400FC000u
#define CCM_CBCMR REG(CCM + 0x18u)
#define CCM_CSCMR1 REG(CCM + 0x1Cu)
#define CCM_CSCMR2 REG(CCM + 0x20u)
#define CCM_CSCDR1 REG(CCM + 0x24u)
#define CCM_CCGR(n) REG(CCM + 0x68u + 4u * (n))

/* IOMUXC: pad mux (+0x1F0 = pad control) and daisy-chain input selects */
#define IOMUXC 0x401F8000u
#define MUX(off) REG(IOMUXC + (off))
#define PAD(off) REG(IOMUXC + (off) + 0x1F0u)
#define PAD_EMC_04 0x024u   /* pin 2: XBAR1_INOUT06 (ALT3) -> ENC1 phase A */
#define PAD_EMC_05 0x028u   /* pin 3: XBAR1_INOUT07 (ALT3) -> ENC1 phase B */
#define PAD_EMC_06 0x02Cu   /* pin 4: XBAR1_INOUT08 (ALT3) -> ENC2 phase A */
#define PAD_EMC_08 0x034u   /* pin 5: XBAR1_INOUT17 (ALT3) -> ENC2 phase B */
#define PAD_AD_B0_02 0x0C4u /* pin 1: LPUART6_TX (ALT2) */
#define PAD_AD_B0_03 0x0C8u /* pin 0: LPUART6_RX (ALT2) */
#define PAD_AD_B1_08 0x11Cu /* pin 22: FLEXCAN1_TX (ALT2) */
#define PAD_AD_B1_09 0x120u /* pin 23: FLEXCAN1_RX (ALT2) */
#define PAD_B0_00 0x13Cu    /* pin 10: LPSPI4_PCS0 (ALT3) */
#define PAD_B0_02 0x144u    /* pin 11: LPSPI4_SDO (ALT3) */
#define PAD_B0_03 0x148u    /* pin 13: LPSPI4_SCK (ALT3) */
#define PAD_B0_10 0x164u    /* pin 6: GPIO2_IO10 (ALT5) amplifier enable */
#define PAD_B1_00 0x17Cu    /* pin 8: GPIO2_IO16 (ALT5) limit switches */
#define PAD_B1_01 0x180u    /* pin 7: GPIO2_IO17 (ALT5) E-stop loop */
#define SELECT_FLEXCAN1_RX REG(IOMUXC + 0x44Cu)
#define SELECT_LPUART6_RX REG(IOMUXC + 0x550u)
#define SELECT_XBAR1_IN06 REG(IOMUXC + 0x61Cu)
#define SELECT_XBAR1_IN07 REG(IOMUXC + 0x620u)
#define SELECT_XBAR1_IN08 REG(IOMUXC + 0x624u)
#define SELECT_XBAR1_IN17 REG(IOMUXC + 0x62Cu)

/* GPIO2 */
#define GPIO2 0x401BC000u
#define GPIO2_GDIR REG(GPIO2 + 0x04u)
#define GPIO2_PSR REG(GPIO2 + 0x08u)
#define GPIO2_DR_SET REG(GPIO2 + 0x84u)
#define GPIO2_DR_CLEAR REG(GPIO2 + 0x88u)

/* GPT1: the 1 MHz clock */
#define GPT1 0x401EC000u
#define GPT1_CR REG(GPT1 + 0x00u)
#define GPT1_PR REG(GPT1 + 0x04u)
#define GPT1_CNT REG(GPT1 + 0x24u)

/* XBARA1: 16-bit select registers, two outputs each */
#define XBARA1_SEL(out) REG16(0x403BC000u + 2u * ((out) / 2u))

/* ENC1, ENC2: quadrature decoders with 32-bit position counters (16-bit registers) */
#define ENC1 0x403C8000u
#define ENC2 0x403CC000u
#define ENC_CTRL(e) REG16((e) + 0x00u)
#define ENC_FILT(e) REG16((e) + 0x02u)
#define ENC_UPOS(e) REG16((e) + 0x0Eu)
#define ENC_LPOSH(e) REG16((e) + 0x14u)

/* LPUART6 */
#define LPUART6 0x40198000u
#define LPUART_BAUD REG(LPUART6 + 0x10u)
#define LPUART_STAT REG(LPUART6 + 0x14u)
#define LPUART_CTRL REG(LPUART6 + 0x18u)
#define LPUART_DATA REG(LPUART6 + 0x1Cu)
#define LPUART_FIFO REG(LPUART6 + 0x28u)

#define LPUART6_IRQ 25u /* i.MX RT1060 RM, table 4-2 */

/* RTWDOG (WDOG3), on the 32 kHz LPO clock (i.MX RT1060 RM, chapter "RTWDOG") */
#define RTWDOG 0x400BC000u
#define RTWDOG_CS REG(RTWDOG + 0x00u)
#define RTWDOG_CNT REG(RTWDOG + 0x04u)
#define RTWDOG_TOVAL REG(RTWDOG + 0x08u)
#define RTWDOG_UNLOCK 0xD928C520u
#define RTWDOG_REFRESH 0xB480A602u
#define SRC_SRSR REG(0x400F8008u) /* bit 7 wdog3_rst_b: the RTWDOG reset the chip */

/* LPSPI4: the 16-bit DAC */
#define LPSPI4 0x403A0000u
#define LPSPI_CR REG(LPSPI4 + 0x10u)
#define LPSPI_SR REG(LPSPI4 + 0x14u)
#define LPSPI_CFGR1 REG(LPSPI4 + 0x24u)
#define LPSPI_CCR REG(LPSPI4 + 0x40u)
#define LPSPI_TCR REG(LPSPI4 + 0x60u)
#define LPSPI_TDR REG(LPSPI4 + 0x64u)

/* FlexCAN1 */
#define CAN1 0x401D0000u
#define CAN_MCR REG(CAN1 + 0x00u)
#define CAN_CTRL1 REG(CAN1 + 0x04u)
#define CAN_TIMER REG(CAN1 + 0x08u)
#define CAN_IFLAG1 REG(CAN1 + 0x30u)
#define CAN_MB_CS(n) REG(CAN1 + 0x80u + 16u * (n))
#define CAN_MB_ID(n) REG(CAN1 + 0x84u + 16u * (n))
#define CAN_MB_W0(n) REG(CAN1 + 0x88u + 16u * (n))
#define CAN_MB_W1(n) REG(CAN1 + 0x8Cu + 16u * (n))
#define CAN_RXIMR(n) REG(CAN1 + 0x880u + 4u * (n))

#endif

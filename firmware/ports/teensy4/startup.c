/* Boot image of the Teensy 4.x port: the FlexSPI NOR configuration block the i.MX RT boot ROM
 * reads at 0x60000000 (RT1060 RM, "FlexSPI NOR boot"), the image vector table at 0x60001000,
 * the vector table, and the reset code (own stack in DTCM, FPU on, .data/.bss, main).
 * Written from the reference manual's layout; the values are those the Teensy's Winbond QSPI
 * flash and the ROM require (quad I/O fast read 0xEB, 24-bit address, 6 dummy cycles). */
#include <stdint.h>

#include "regs.h"

#ifndef FLASH_SIZE
#define FLASH_SIZE 0x00200000u /* Teensy 4.0: 2 MB; Teensy 4.1: make ... FLASH_SIZE=0x00800000 */
#endif

/* LUT instruction: opcode, pads (0 = 1 line, 2 = 4 lines), operand; two per 32-bit word. */
#define LUT(op0, pad0, arg0, op1, pad1, arg1)                                              \
    ((uint32_t)((arg0) | ((pad0) << 8) | ((op0) << 10))                                   \
     | ((uint32_t)((arg1) | ((pad1) << 8) | ((op1) << 10)) << 16))
#define CMD_SDR 0x01u
#define RADDR_SDR 0x02u
#define READ_SDR 0x09u
#define DUMMY_SDR 0x0Cu

typedef struct {
    uint32_t tag, version, reserved0;
    uint8_t read_sample_clk_src, cs_hold_time, cs_setup_time, column_address_width;
    uint8_t device_mode_cfg_enable, reserved1, wait_time_cfg_commands_lo, wait_time_cfg_commands_hi;
    uint32_t device_mode_seq, device_mode_arg;
    uint8_t config_cmd_enable, reserved2[3];
    uint32_t config_cmd_seqs[3], reserved3, config_cmd_args[3], reserved4;
    uint32_t controller_misc_option;
    uint8_t device_type, sflash_pad_type, serial_clk_freq, lut_custom_seq_enable;
    uint32_t reserved5[2];
    uint32_t sflash_a1_size, sflash_a2_size, sflash_b1_size, sflash_b2_size;
    uint32_t pad_overrides[4];
    uint32_t timeout_ms, command_interval, data_valid_time, busy;
    uint32_t lut[64];
    uint32_t lut_custom_seq[12];
    uint32_t reserved6[4];
    /* serial NOR part */
    uint32_t page_size, sector_size;
    uint8_t ip_cmd_serial_clk_freq, is_uniform_block_size, reserved7[2];
    uint32_t reserved8, block_size;
    uint32_t reserved9[11];
} flexspi_nor_config_t;

_Static_assert(sizeof(flexspi_nor_config_t) == 512, "FlexSPI NOR block is 512 bytes");

__attribute__((section(".flashconfig"), used)) static const flexspi_nor_config_t flash_config = {
    .tag = 0x42464346u,     /* "FCFB" */
    .version = 0x56010000u, /* 1.0 */
    .read_sample_clk_src = 1u, /* loopback from the DQS pad */
    .cs_hold_time = 3u,
    .cs_setup_time = 3u,
    .device_type = 1u,       /* serial NOR */
    .sflash_pad_type = 4u,   /* quad */
    .serial_clk_freq = 6u,   /* 100 MHz */
    .sflash_a1_size = FLASH_SIZE,
    .lut = {
        [0] = LUT(CMD_SDR, 0u, 0xEBu, RADDR_SDR, 2u, 0x18u), /* read: 0xEB, 24-bit address */
        [1] = LUT(DUMMY_SDR, 2u, 0x06u, READ_SDR, 2u, 0x04u), /* 6 dummy cycles, read */
        [4] = LUT(CMD_SDR, 0u, 0x05u, READ_SDR, 0u, 0x04u),   /* read status */
    },
    .page_size = 256u,
    .sector_size = 4096u,
    .ip_cmd_serial_clk_freq = 1u,
    .block_size = 0x10000u,
};

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack, _flashimagelen;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void reset_c(void);

__attribute__((section(".bootdata"), used)) static const uint32_t boot_data[4] = {
    0x60000000u, (uint32_t)&_flashimagelen, 0u, 0xFFFFFFFFu, /* start, size, plugin, - */
};

__attribute__((section(".ivt"), used)) static const uint32_t image_vector_table[8] = {
    0x412000D1u,                  /* tag 0xD1, length 32, version 4.1 */
    (uint32_t)&Reset_Handler,     /* entry */
    0u, 0u,                       /* reserved, DCD */
    (uint32_t)boot_data,
    (uint32_t)image_vector_table, /* self */
    0u, 0u,                       /* CSF (no HAB signature), reserved */
};

typedef void (*vector_t)(void);
void LPUART6_IRQHandler(void);
__attribute__((section(".isr_vector"), used, aligned(1024))) static const vector_t vectors[16 + 26] = {
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = Default_Handler,
    [3] = Default_Handler,
    [4] = Default_Handler,
    [5] = Default_Handler,
    [6] = Default_Handler,
    [11] = Default_Handler,
    [12] = Default_Handler,
    [14] = Default_Handler,
    [15] = Default_Handler,
    [16 + 25] = LPUART6_IRQHandler, /* LPUART6 (IRQ 25): the serial wire's transmitter */
};

/* The ROM jumps here on its own stack (in OCRAM): move to ours before touching RAM. */
__attribute__((naked, noreturn)) void Reset_Handler(void)
{
    __asm volatile("ldr r0, =_estack\n"
                   "mov sp, r0\n"
                   "b reset_c\n");
}

void reset_c(void)
{
    SCB_CPACR |= 0xFu << 20; /* FPU */
    SCB_VTOR = (uint32_t)vectors;
    for (uint32_t *src = &_sidata, *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) {
    }
}

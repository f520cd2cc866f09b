/* The modelled board of the Teensy 4 port (ports/teensy4/main.c) for the host, as
 * stm32f4_board.c is the STM32F4's: every register access goes through sim_reg(addr), which
 * first brings that register up to date with the modelled i.MX RT1062 (RT1060 reference
 * manual, rev. 3): FlexCAN's LPMACK/SOFTRST/FRZACK handshakes, LPSPI TDF, GPT1's counter at
 * 1 MHz, GPIO2 DR_SET/DR_CLEAR onto DR and the E-stop/limit pins on PSR, the RTWDOG unlock,
 * reconfiguration and refresh, and LPUART6: DATA into a 4-word TX FIFO, TDRE while the FIFO
 * holds no more than TXWATER (0) words, 10 bit times a byte at the baud BAUD gives.
 * Time advances only in harness_run: 1 us steps, LPUART6's interrupt while TIE and TDRE, a
 * main loop pass every 10 us (the port's free-running loop takes a few), the RTWDOG counting at the LPO's
 * 32.768 kHz, resetting the board at TOVAL. */
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

static uint32_t *sim_reg(uint32_t addr);
#define REG(addr) (*(volatile uint32_t *)sim_reg(addr))
#define REG16(addr) (*(volatile uint16_t *)sim_reg(addr))
#define IRQ_OFF() ((void)0) /* the model runs interrupts between the port's statements only */
#define IRQ_ON() ((void)0)
#define main teensy_main

#include "../ports/teensy4/main.c"

#undef main
#include "regfile.h"

#define DATA_EMPTY 0xFFFFFFFFu
#define FIFO 4u
#define SHIFT_BITS 10u
#define PASS_US 10u /* slower than the port's few-us pass: the harder case */
#define LPO_HZ 32768u

static struct {
    uint8_t fifo[FIFO];
    unsigned fifo_len;
    int32_t shifting;
    uint64_t shift_end_us;
    uint8_t wdog_running;
    uint64_t wdog_end_us; /* the RTWDOG resets the chip then */
} hw;

static uint32_t reset_value(uint32_t addr)
{
    return addr == LPUART6 + 0x1Cu ? DATA_EMPTY : 0u;
}

static uint64_t bit_ns(void)
{
    uint32_t baud = *cell(LPUART6 + 0x10u); /* BAUD: 24 MHz / ((OSR + 1) x SBR) */
    uint32_t osr = ((baud >> 24) & 0x1Fu) + 1u, sbr = baud & 0x1FFFu;
    return sbr ? (uint64_t)osr * sbr * 1000u / 24u : 0u;
}

static void shift_next(void)
{
    if (hw.shifting < 0 && hw.fifo_len) {
        hw.shifting = hw.fifo[0];
        memmove(hw.fifo, hw.fifo + 1, --hw.fifo_len);
        hw.shift_end_us = board.now_us + (SHIFT_BITS * bit_ns() + 999u) / 1000u;
    }
}

static void take_data(void)
{
    uint32_t *data = cell(LPUART6 + 0x1Cu);
    if (*data != DATA_EMPTY) {
        if (hw.fifo_len < FIFO) { /* a write to a full FIFO is lost, as on the chip */
            hw.fifo[hw.fifo_len++] = (uint8_t)*data;
        }
        *data = DATA_EMPTY;
        shift_next();
    }
}

static void wdog_reload(void)
{
    hw.wdog_end_us = board.now_us + (uint64_t)*cell(RTWDOG + 0x08u) * 1000000u / LPO_HZ;
}

/* A key the port wrote to CNT: the unlock sets ULK, the refresh reloads the counter. */
static void rtwdog_keys(void)
{
    uint32_t *cnt = cell(RTWDOG + 0x04u);
    if (*cnt == RTWDOG_UNLOCK) {
        *cell(RTWDOG) = (*cell(RTWDOG) & ~(1u << 10)) | 1u << 11; /* ULK, RCS until written */
    } else if (*cnt == RTWDOG_REFRESH && hw.wdog_running) {
        wdog_reload();
    }
    *cnt = 0u;
}

static uint32_t *sim_reg(uint32_t addr)
{
    uint32_t *c = cell(addr);
    switch (addr) {
    case CAN1 + 0x00u: /* MCR: LPMACK = MDIS, soft reset done, FRZACK = FRZ and HALT */
        *c &= ~((1u << 20) | (1u << 25) | (1u << 24));
        *c |= ((*c >> 31) & 1u) << 20 | ((*c >> 28) & (*c >> 30) & 1u) << 24;
        break;
    case LPSPI4 + 0x14u: /* SR: TDF */
        *c |= 1u;
        break;
    case GPT1 + 0x24u:
        *c = (uint32_t)board.now_us;
        break;
    case GPIO2 + 0x08u: /* PSR */
        *c = (uint32_t)board.estop << 17 | (uint32_t)board.limit << 16;
        break;
    case GPIO2 + 0x84u:
    case GPIO2 + 0x88u: {
        uint32_t *dr = cell(GPIO2);
        *dr = addr == GPIO2 + 0x84u ? *dr | *c : *dr & ~*c;
        *c = 0u;
        break;
    }
    case RTWDOG + 0x04u: /* CNT: the unlock and refresh keys */
        rtwdog_keys();
        break;
    case RTWDOG + 0x00u: /* CS: a write while unlocked takes (RCS), EN starts it */
        rtwdog_keys();
        if (*c & (1u << 11) && !(*c & (1u << 10))) {
            break; /* unlocked, not yet written */
        }
        if ((*c & (1u << 7)) && ((*c >> 8) & 3u) == 1u && !hw.wdog_running) {
            hw.wdog_running = 1;
            wdog_reload();
        }
        *c = (*c & ~(1u << 11)) | (1u << 10);
        break;
    case LPUART6 + 0x14u: /* STAT: TDRE while the TX FIFO holds <= TXWATER (0) words */
        take_data();
        *c = (*c & ~(1u << 23)) | (hw.fifo_len == 0u ? 1u << 23 : 0u);
        break;
    default:
        break;
    }
    return c;
}

static void settle_writes(void)
{
    (void)sim_reg(RTWDOG + 0x04u);
    (void)sim_reg(RTWDOG + 0x00u);
    (void)sim_reg(GPIO2 + 0x84u);
    (void)sim_reg(GPIO2 + 0x88u);
    take_data();
}

static void pass(void)
{
    serial_poll();
    can_poll();
    fw_service();
    settle_writes();
}

static void power_up(bool by_watchdog)
{
    regfile_reset();
    if (by_watchdog) {
        *cell(0x400F8008u) = 1u << 7; /* SRC_SRSR wdog3_rst_b */
    }
    hw.fifo_len = 0;
    hw.shifting = -1;
    hw.wdog_running = 0;
    tx_head = tx_tail = 0;
    clocks_init();
    pins_init();
    peripherals_init();
    fw_init(&config, FW_WIRE_SERIAL | FW_WIRE_CAN);
    *cell(0x400F8008u) = 0u; /* the port wrote 1 to clear it */
    settle_writes();
}

void harness_init(void)
{
    memset(&hw, 0, sizeof hw);
    memset(&board, 0, sizeof board);
    power_up(false);
}

uint32_t harness_reg(uint32_t addr)
{
    settle_writes();
    return *cell(addr);
}

void harness_rx(const uint8_t *data, uint32_t len)
{
    fw_serial_rx(data, len); /* what serial_poll would take from the RX FIFO */
    settle_writes();
}

void harness_run(uint32_t us, uint8_t loop)
{
    for (uint32_t k = 0; k < us; k++) {
        board.now_us++;
        if (hw.shifting >= 0 && board.now_us >= hw.shift_end_us) {
            line_byte((uint8_t)hw.shifting);
            hw.shifting = -1;
            shift_next();
        }
        if ((*cell(LPUART6 + 0x18u) & TIE) && hw.fifo_len == 0u) {
            LPUART6_IRQHandler();
            settle_writes();
        }
        settle_writes();
        if (hw.wdog_running && board.now_us >= hw.wdog_end_us) {
            board.resets++;
            power_up(true);
            continue;
        }
        if (loop && board.now_us % PASS_US == 0u) {
            pass();
        }
    }
}



/* The modelled board: the STM32F4 port (ports/stm32f4/main.c, its board build) compiled for the
 * host against a simulated register file with the timing that matters, driven by
 * tests/test_firmware_harness.py through ctypes.
 *
 * Every register access of the port goes through sim_reg(addr), which first brings that
 * register up to date with the modelled hardware (RM0090 behaviour the port relies on):
 * HSERDY/PLLRDY follow HSEON/PLLON, SWS follows SW, bxCAN INAK follows INRQ, SPI TXE/RXNE are
 * set, IWDG SR is 0 and its key register reloads or starts the counter, GPIO BSRR sets/resets
 * ODR, SysTick's CVR counts down at 168 MHz, USART1 DR takes a byte into the transmit data
 * register (TXE low) and the shift register sends it in 10 bit times at the baud its BRR gives.
 * Time advances only in harness_run: 1 us steps, SysTick every 100 us, USART1's interrupt while
 * TXEIE and TXE (or a software-pended one), a main loop pass after every interrupt (its WFI
 * wake-up), the IWDG counting at LSI 32 kHz / prescaler, resetting the board at 0. */
#include <stdint.h>
#include <string.h>

static uint32_t *sim_reg(uint32_t addr);
#define REG(addr) (*(volatile uint32_t *)sim_reg(addr))
#define WAIT_FOR_INTERRUPT() ((void)0)
#define main stm32_main

#include "../ports/stm32f4/main.c"
#include "regfile.h"

#undef main

#define DR_EMPTY 0xFFFFFFFFu /* USART_DR's cell when the port has not written a byte */
#define SHIFT_BITS 10u       /* 8N1 */

static struct {
    uint32_t systick_phase_us; /* us since the last SysTick reload */
    int32_t tdr;               /* byte waiting in the transmit data register, -1 = none */
    uint64_t shift_end_us;     /* the shift register is busy until then */
    int32_t shifting;          /* byte in the shift register, -1 = none */
    uint32_t iwdg_count;       /* IWDG down-counter, in LSI counts x 1e6 / LSI (us) */
    uint8_t iwdg_running;
    uint32_t passes;
} hw;

static uint32_t reset_value(uint32_t addr)
{
    return addr == USART1 + 0x04u ? DR_EMPTY : 0u;
}

static uint32_t baud(void)
{
    uint32_t brr = *cell(USART1 + 0x08u); /* RM0090 30.3.4: APB2 84 MHz / (16 x USARTDIV) */
    return brr ? (uint32_t)(84000000ull / brr) : 0u;
}

static uint32_t bit_time_us_x1000(void) /* ns per bit */
{
    uint32_t b = baud();
    return b ? (uint32_t)(1000000000ull / b) : 0u;
}

static void shift_next(void)
{
    if (hw.shifting < 0 && hw.tdr >= 0) {
        hw.shifting = hw.tdr;
        hw.tdr = -1;
        hw.shift_end_us = board.now_us + (SHIFT_BITS * bit_time_us_x1000() + 999u) / 1000u;
    }
}

static void take_dr(void);

static uint32_t *sim_reg(uint32_t addr)
{
    uint32_t *c = cell(addr);
    switch (addr) {
    case RCC + 0x00u: /* CR: HSERDY = HSEON, PLLRDY = PLLON */
        *c = (*c & ~((1u << 17) | (1u << 25))) | ((*c >> 16) & 1u) << 17 | ((*c >> 24) & 1u) << 25;
        break;
    case RCC + 0x08u: /* CFGR: SWS = SW */
        *c = (*c & ~0xCu) | (*c & 3u) << 2;
        break;
    case RCC + 0x74u: /* CSR: IWDGRSTF after a watchdog reset, RMVF clears */
        if (*c & (1u << 24)) {
            *c = 0u;
        }
        break;
    case CAN1 + 0x004u: /* MSR: INAK = INRQ */
        *c = (*c & ~1u) | (*cell(CAN1) & 1u);
        break;
    case SPI1 + 0x08u: /* SR: TXE, RXNE */
        *c = 3u;
        break;
    case 0x40003000u: /* IWDG KR */
        if (*c == 0xCCCCu || (*c == 0xAAAAu && hw.iwdg_running)) {
            uint32_t pr = *cell(0x40003004u) & 7u, rlr = *cell(0x40003008u) & 0xFFFu;
            /* RM0090 19.3: LSI 32 kHz / (4 << PR), RLR + 1 counts to 0 */
            hw.iwdg_count = (uint32_t)((uint64_t)(rlr + 1u) * (4u << pr) * 1000000u / 32000u);
            hw.iwdg_running = 1;
        }
        *c = 0u;
        break;
    case 0x4000300Cu: /* IWDG SR: PVU, RVU done at once */
        *c = 0u;
        break;
    case 0xE000E018u: /* SysTick CVR */
        *c = (SYSCLK_HZ / SERVICE_HZ - 1u) - hw.systick_phase_us * CYCLES_PER_US;
        break;
    case USART1 + 0x00u: /* SR: TXE while the transmit data register is free */
        take_dr();
        *c = (*c & ~USART_SR_TXE) | (hw.tdr < 0 ? USART_SR_TXE : 0u);
        break;
    case USART1 + 0x04u: /* DR: a byte the port wrote goes to the transmit data register */
        break;
    default:
        if (addr == GPIOB + 0x10u) { /* IDR: E-stop PB1, limit PB2 */
            *c = (uint32_t)board.estop << 1 | (uint32_t)board.limit << 2;
        } else if (addr == GPIOA + 0x18u || addr == GPIOB + 0x18u) { /* BSRR -> ODR */
            uint32_t *odr = cell(addr - 0x18u + 0x14u);
            *odr = (*odr | (*c & 0xFFFFu)) & ~(*c >> 16);
            *c = 0u;
        }
        break;
    }
    return c;
}

/* Bytes the port wrote into DR since the last look: into the transmit data register. */
static void take_dr(void)
{
    uint32_t *dr = cell(USART1 + 0x04u);
    if (*dr != DR_EMPTY) {
        hw.tdr = (int32_t)(*dr & 0xFFu); /* a write with TXE low would overwrite: as the chip */
        *dr = DR_EMPTY;
        shift_next();
    }
}

/* Writes whose effect the hardware applies at once: the IWDG key, GPIO set/reset, USART DR. */
static void settle_writes(void)
{
    (void)sim_reg(0x40003000u);
    (void)sim_reg(GPIOA + 0x18u);
    (void)sim_reg(GPIOB + 0x18u);
    take_dr();
}

static void pass(void)
{
    serial_pump();
    can_pump();
    fw_service();
    serial_pump();
    settle_writes();
    hw.passes++;
}

static void usart_irq(void)
{
    USART1_IRQHandler();
    settle_writes();
}

static void power_up(void)
{
    board_init();
    SYST_RVR = SYSCLK_HZ / SERVICE_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 7u;
    clock_us_init();
    usart_init();
    fw_init(&config, WIRES);
    settle_writes();
}

void harness_init(void)
{
    regfile_reset();
    memset(&hw, 0, sizeof hw);
    memset(&board, 0, sizeof board);
    memset(&rx, 0, sizeof rx);
    memset(&tx, 0, sizeof tx);
    ticks = 0;
    hw.tdr = hw.shifting = -1;
    power_up();
}

uint32_t harness_reg(uint32_t addr)
{
    settle_writes();
    return *cell(addr);
}

/* Bytes arriving from the host (through the RX ring, as the RXNE interrupt would). */
void harness_rx(const uint8_t *data, uint32_t len)
{
    for (uint32_t i = 0; i < len; i++) {
        rx.buf[rx.head] = data[i];
        rx.head = (uint16_t)((rx.head + 1u) % RING);
    }
    pass(); /* the RXNE interrupt wakes the main loop */
}

/* Run the board `us` microseconds; `loop` = 0: the main loop is stopped (hung). */
void harness_run(uint32_t us, uint8_t loop)
{
    for (uint32_t k = 0; k < us; k++) {
        board.now_us++;
        hw.systick_phase_us++;
        bool wake = false;
        if (hw.systick_phase_us == 1000000u / SERVICE_HZ) {
            hw.systick_phase_us = 0;
            SysTick_Handler();
            wake = true;
        }
        if (hw.shifting >= 0 && board.now_us >= hw.shift_end_us) { /* stop bit out */
            line_byte((uint8_t)hw.shifting);
            hw.shifting = -1;
            shift_next();
        }
        uint32_t *ispr = cell(0xE000E200u + 4u * (USART1_IRQ / 32u));
        bool pended = *ispr & (1u << (USART1_IRQ % 32u));
        bool txeie = *cell(0x42000000u + (USART1 + 0x0Cu - 0x40000000u) * 32u + 7u * 4u) & 1u;
        if (pended || (txeie && hw.tdr < 0 && tx.tail != tx.head)) {
            *ispr &= ~(1u << (USART1_IRQ % 32u));
            usart_irq();
            wake = true;
        }
        settle_writes();
        if (hw.iwdg_running) {
            if (--hw.iwdg_count == 0u) { /* reset: pins float (enable pulled low), restart */
                board.resets++;
                regfile_reset();
                *cell(RCC + 0x74u) = 1u << 29; /* IWDGRSTF */
                memset(&rx, 0, sizeof rx);
                memset(&tx, 0, sizeof tx);
                ticks = 0;
                hw.iwdg_running = 0;
                hw.tdr = hw.shifting = -1;
                power_up();
                continue;
            }
        }
        if (wake && loop) {
            pass();
        }
    }
}



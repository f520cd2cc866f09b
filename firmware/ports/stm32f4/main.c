/* STM32F405/407 port of the interface box (registers directly, RM0090).
 *
 * Board (docs/hardware.md): encoder 1 on TIM2 (PA15/PB3), encoder 2 on TIM5 (PA0/PA1), both
 * 32-bit counters in x4 encoder mode; 16-bit DAC (DAC8831-class) on SPI1 (PA5 SCK, PA7 MOSI,
 * PA4 /CS); amplifier enable PB0 (high = enabled); E-stop loop PB1 and limit switches PB2
 * (normally closed to GND, pulled up: high = open / active); USART1 PA9/PA10 at 1 Mbit/s;
 * bxCAN1 PB8/PB9 at 1 Mbit/s. HSE 8 MHz -> 168 MHz.
 *
 * BOX_QEMU builds the same port for `qemu-system-arm -M netduinoplus2`, which models the core,
 * SysTick, TIM2 and the USARTs but not RCC, GPIO, encoder mode, SPI devices or CAN: there the
 * clock tree is left as reset (QEMU runs SysTick at 168 MHz regardless), the microsecond clock
 * is TIM2 (see clock_us_init), the encoders are 16-bit stand-in
 * counters, E-stop and limit inputs stand-in bits, all three set by the debug frame STIM
 * (type 0x7E) that only this build accepts, the DAC writes a variable, and the CAN wire goes
 * out on USART2 as an slcan (USB-CAN adapter) line, so the core's CAN code runs on the ARM. */
#include <string.h>

#include "board_config.h"
#include "fw.h"
#include "hal.h"
#include "regs.h"

#define SYSCLK_HZ 168000000u
#define SERVICE_HZ 10000u /* SysTick rate: the core is serviced at least this often */
#define TICK_US (1000000u / SERVICE_HZ)
#define CYCLES_PER_US (SYSCLK_HZ / 1000000u)
#define USART1_IRQ 37u
#define CAN1_RX0_IRQ 20u
#define NVIC_ISER(n) REG(0xE000E100u + 4u * (n))
#define NVIC_ISPR(n) REG(0xE000E200u + 4u * (n))

static volatile uint32_t ticks;

void SysTick_Handler(void);
void USART1_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);

void SysTick_Handler(void)
{
    ticks++;
}

#ifdef BOX_QEMU
/* QEMU's SysTick loses ticks at 10 kHz (its box clock ran 13-19 % slow, measured); its TIM2
 * model derives CNT from the virtual clock at a fixed 1 GHz, so TIM2 / 1000 is the clock. */
static void clock_us_init(void)
{
    TIM_PSC(TIM2) = 999u;
    TIM_ARR(TIM2) = 0xFFFFFFFFu;
    TIM_EGR(TIM2) = 1u;
    TIM_CR1(TIM2) = 1u;
}

uint32_t hal_now_us(void)
{
    return TIM_CNT(TIM2);
}
#else
static void clock_us_init(void) {}

/* Ticks of 100 us plus the SysTick counter. A reload whose interrupt is still pending (a
 * critical section) counts as its tick, so the clock never reads one tick back. */
uint32_t hal_now_us(void)
{
    uint32_t t, cvr, pending;
    do {
        t = ticks;
        cvr = SYST_CVR;
        pending = SCB_ICSR & (1u << 26); /* PENDSTSET */
    } while (t != ticks);
    if (pending && cvr > SYST_RVR / 2u) {
        t++;
    }
    return t * TICK_US + (SYST_RVR - cvr) / CYCLES_PER_US;
}
#endif

/* ---- serial: both ways through rings served by the USART's interrupt ----------------------
 * RX: RXNE fills `rx`, the main loop drains it. TX: the main loop queues whole frames in `tx`
 * (one producer), the TXE interrupt moves them to the UART (one consumer), so the line is kept
 * busy between the main loop's wake-ups: at 1 Mbit/s a byte leaves every 10 us, 100 kB/s, and a
 * 1 kHz TICK stream needs 23 kB/s (docs/protocol.md section 7). A frame that does not fit is
 * not queued (hal_serial_write says so; the core counts and reports it). The same rings and
 * interrupt code serve USART2, the QEMU build's CAN wire (slcan, below). */

#define RING 1024u
typedef struct {
    uint8_t buf[RING];
    volatile uint16_t head, tail;
} ring_t;

static ring_t rx, tx;

static uint16_t ring_free(const ring_t *r)
{
    return (uint16_t)((r->tail + RING - r->head - 1u) % RING);
}

/* The interrupt of `usart`: received bytes into `in`, queued bytes of `out` to the UART. */
static void uart_irq(uint32_t usart, ring_t *in, ring_t *out)
{
    while (USART_SR(usart) & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t b = (uint8_t)USART_DR(usart);
        if (ring_free(in)) { /* full: the byte is lost, the frame's CRC will tell */
            in->buf[in->head] = b;
            in->head = (uint16_t)((in->head + 1u) % RING);
        }
    }
    while ((USART_SR(usart) & USART_SR_TXE) && out->tail != out->head) {
        USART_DR(usart) = out->buf[out->tail];
        out->tail = (uint16_t)((out->tail + 1u) % RING);
    }
    if (out->tail == out->head) {
        USART_TXEIE_BB(usart) = 0u; /* nothing left: no TXE interrupts until the next frame */
    }
}

/* Queue all of `data` on `out` (USART `usart`, interrupt `irq`), or none when it does not fit. */
static bool uart_write(uint32_t usart, unsigned irq, ring_t *out, const uint8_t *data,
                       size_t len)
{
    if (len > ring_free(out)) {
        return false;
    }
    uint16_t head = out->head;
    for (size_t i = 0; i < len; i++) {
        out->buf[head] = data[i];
        head = (uint16_t)((head + 1u) % RING);
    }
    out->head = head; /* the frame is visible to the interrupt whole */
    USART_TXEIE_BB(usart) = 1u;
    NVIC_ISPR(irq / 32u) = 1u << (irq % 32u); /* start at once (QEMU too) */
    return true;
}

/* Up to `max` received bytes of `in` into `chunk`; how many. */
static size_t ring_take(ring_t *in, uint8_t *chunk, size_t max)
{
    size_t n = 0;
    while (in->tail != in->head && n < max) {
        chunk[n++] = in->buf[in->tail];
        in->tail = (uint16_t)((in->tail + 1u) % RING);
    }
    return n;
}

/* 8N1, RX interrupt on; `brr` from the USART's APB clock (RM0090 30.6.3). */
static void uart_init(uint32_t usart, unsigned irq, uint32_t brr)
{
    USART_BRR(usart) = brr;
    USART_CR1(usart) = (1u << 13) | (1u << 5) | (1u << 3) | (1u << 2); /* UE, RXNEIE, TE, RE */
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

void USART1_IRQHandler(void)
{
    uart_irq(USART1, &rx, &tx);
}

bool hal_serial_write(const uint8_t *data, size_t len)
{
    return uart_write(USART1, USART1_IRQ, &tx, data, len);
}

static void serial_pump(void)
{
    uint8_t chunk[32];
    size_t n = ring_take(&rx, chunk, sizeof chunk);
    if (n) {
        fw_serial_rx(chunk, n);
    }
}

static void usart_init(void)
{
    uart_init(USART1, USART1_IRQ, 84u); /* APB2 84 MHz / 1 Mbit/s, 16x oversampling: 0x54 */
}

#ifdef BOX_QEMU
/* ---- QEMU stand-ins ------------------------------------------------------------------- */

#define STIM 0x7Eu /* u32 enc1, u32 enc2 (raw 16-bit counters), u8 bit0 E-stop open, bit1 limit */
static uint32_t stand_in_enc[2];
static uint8_t stand_in_inputs;
static int16_t stand_in_dac;

bool port_serial_frame(uint8_t type, const uint8_t *payload, size_t len)
{
    if (type != STIM || len != 9u) {
        return false;
    }
    for (unsigned ch = 0; ch < 2; ch++) {
        uint32_t v;
        memcpy(&v, payload + 4u * ch, 4);
        stand_in_enc[ch] = v & 0xFFFFu;
    }
    stand_in_inputs = payload[8];
    return true;
}

uint32_t hal_encoder_raw(unsigned channel) { return stand_in_enc[channel & 1u]; }
void hal_dac_write(int16_t counts) { stand_in_dac = counts; }
void hal_amp_enable(bool on) { (void)on; }
bool hal_estop_open(void) { return stand_in_inputs & 1u; }
bool hal_limit_active(void) { return (stand_in_inputs & 2u) != 0; }
void CAN1_RX0_IRQHandler(void) {}
/* QEMU's netduinoplus2 models no IWDG: the watchdog is the host harness's to check */
void hal_watchdog_start(void) {}
void hal_watchdog_kick(void) {}
bool hal_watchdog_reset(void) { return false; }

/* ---- QEMU: the CAN wire as an slcan adapter on USART2 ----------------------------------------
 * QEMU models no bxCAN, so this build speaks the CAN wire's frames over a second serial line
 * (QEMU's second -serial) in the Lawicel ASCII protocol of a USB-CAN adapter, as python-can's
 * slcan interface (and drivers/box/can_emulator.py's SlcanWire) speaks it: `O` or `L` opens,
 * `C` closes, `S0`-`S8` (a bit rate) is accepted, each answered with CR; `tIIILDD..` is a
 * standard frame, given to the core (fw_can_rx, the board build's can_pump path) while open,
 * no answer; `T`, `r`, `R` (extended and remote frames: not the box's) are dropped; an empty
 * line is ignored; anything else, a malformed frame or a frame while closed is answered with
 * BEL. While open, every frame the core sends (hal_can_write) goes out as `tIIILDD..` CR,
 * whole or not at all (a full ring is a lost frame, as all three bxCAN mailboxes busy). */

#define USART2_IRQ 38u
#define SLCAN_LINE 32u /* the longest line taken: `T` + 8 + 1 + 16 digits = 26 */
static ring_t slcan_rx, slcan_tx;
static bool slcan_open;
static char slcan_line[SLCAN_LINE];
static size_t slcan_len;
static bool slcan_overlong;

void USART2_IRQHandler(void);
void USART2_IRQHandler(void)
{
    uart_irq(USART2, &slcan_rx, &slcan_tx);
}

static void slcan_reply(uint8_t c)
{
    (void)uart_write(USART2, USART2_IRQ, &slcan_tx, &c, 1u);
}

/* `n` hex digits of `s` as a number, false if one is not a hex digit. */
static bool slcan_hex(const char *s, size_t n, uint32_t *out)
{
    uint32_t v = 0;
    for (size_t i = 0; i < n; i++) {
        char c = s[i];
        uint32_t d;
        if (c >= '0' && c <= '9') {
            d = (uint32_t)(c - '0');
        } else if (c >= 'A' && c <= 'F') {
            d = (uint32_t)(c - 'A' + 10);
        } else if (c >= 'a' && c <= 'f') {
            d = (uint32_t)(c - 'a' + 10);
        } else {
            return false;
        }
        v = v << 4 | d;
    }
    *out = v;
    return true;
}

/* `tIIILDD..`: the frame to the core; false when malformed. */
static bool slcan_frame(const char *s, size_t n)
{
    uint32_t id, dlc, byte;
    uint8_t d[8];
    if (n < 5u || !slcan_hex(s + 1, 3u, &id) || id > 0x7FFu || !slcan_hex(s + 4, 1u, &dlc) ||
        dlc > 8u || n != 5u + 2u * dlc) {
        return false;
    }
    for (uint32_t i = 0; i < dlc; i++) {
        if (!slcan_hex(s + 5u + 2u * i, 2u, &byte)) {
            return false;
        }
        d[i] = (uint8_t)byte;
    }
    fw_can_rx((uint16_t)id, d, (uint8_t)dlc);
    return true;
}

static void slcan_command(const char *s, size_t n)
{
    bool ok;
    switch (n ? s[0] : '\0') {
    case '\0':
        return; /* python-can writes an empty data-bit-rate command after `Sn` */
    case 'O':
    case 'L':
        ok = n == 1u;
        slcan_open = slcan_open || ok;
        break;
    case 'C':
        ok = n == 1u;
        slcan_open = slcan_open && !ok;
        break;
    case 'S':
        ok = n == 2u && s[1] >= '0' && s[1] <= '8';
        break;
    case 't':
        if (slcan_open && slcan_frame(s, n)) {
            return;
        }
        ok = false;
        break;
    case 'T':
    case 'r':
    case 'R':
        return;
    default:
        ok = false;
        break;
    }
    slcan_reply(ok ? '\r' : '\a');
}

static void can_pump(void)
{
    uint8_t chunk[32];
    size_t n;
    while ((n = ring_take(&slcan_rx, chunk, sizeof chunk)) != 0u) {
        for (size_t i = 0; i < n; i++) {
            char c = (char)chunk[i];
            if (c == '\r') {
                if (slcan_overlong) {
                    slcan_reply('\a');
                } else {
                    slcan_command(slcan_line, slcan_len);
                }
                slcan_len = 0;
                slcan_overlong = false;
            } else if (c == '\n') {
                continue; /* a terminal's CR LF */
            } else if (slcan_len < SLCAN_LINE) {
                slcan_line[slcan_len++] = c;
            } else {
                slcan_overlong = true;
            }
        }
    }
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    static const char digits[] = "0123456789ABCDEF";
    uint8_t line[5u + 16u + 1u];
    size_t n = 0;
    if (!slcan_open || dlc > 8u) {
        return; /* no adapter open: nobody on the bus */
    }
    line[n++] = 't';
    for (unsigned shift = 12u; shift > 0u;) {
        shift -= 4u;
        line[n++] = (uint8_t)digits[(id >> shift) & 0xFu];
    }
    line[n++] = (uint8_t)digits[dlc];
    for (unsigned i = 0; i < dlc; i++) {
        line[n++] = (uint8_t)digits[data[i] >> 4];
        line[n++] = (uint8_t)digits[data[i] & 0xFu];
    }
    line[n++] = '\r';
    (void)uart_write(USART2, USART2_IRQ, &slcan_tx, line, n);
}

static void board_init(void)
{
    uart_init(USART2, USART2_IRQ, 42u); /* APB1 42 MHz / 1 Mbit/s: 0x2A (QEMU ignores it) */
}
#define ENC_BITS 16u
#define WIRES (FW_WIRE_SERIAL | FW_WIRE_CAN)
#define BOX_NAME "ecp210-qemu"
#else
/* ---- the board -------------------------------------------------------------------------- */

static void clock_init(void)
{
    RCC_CR |= 1u << 16; /* HSE on */
    while (!(RCC_CR & (1u << 17))) {
    }
    /* PLL: 8 MHz / M 8 * N 336 / P 2 = 168 MHz, / Q 7 = 48 MHz, source HSE */
    RCC_PLLCFGR = 8u | (336u << 6) | (0u << 16) | (1u << 22) | (7u << 24);
    RCC_CR |= 1u << 24;
    while (!(RCC_CR & (1u << 25))) {
    }
    FLASH_ACR = (1u << 10) | (1u << 9) | (1u << 8) | 5u; /* caches, prefetch, 5 wait states */
    RCC_CFGR = (5u << 10) | (4u << 13) | 2u;           /* APB1 /4, APB2 /2, PLL as SYSCLK */
    while ((RCC_CFGR & 0xCu) != 0x8u) {
    }
}

static void pin(uint32_t port, unsigned n, unsigned mode, unsigned af, unsigned pull)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * n))) | (mode << (2u * n));
    GPIO_PUPDR(port) = (GPIO_PUPDR(port) & ~(3u << (2u * n))) | (pull << (2u * n));
    if (n < 8u) {
        GPIO_AFRL(port) = (GPIO_AFRL(port) & ~(0xFu << (4u * n))) | (af << (4u * n));
    } else {
        GPIO_AFRH(port) = (GPIO_AFRH(port) & ~(0xFu << (4u * (n - 8u)))) | (af << (4u * (n - 8u)));
    }
}

enum { IN = 0, OUT = 1, AF = 2, NOPULL = 0, PULLUP = 1 };

static void encoder_timer_init(uint32_t tim)
{
    TIM_SMCR(tim) = 3u;                                  /* encoder mode 3: x4 */
    TIM_CCMR1(tim) = 1u | (3u << 4) | (1u << 8) | (3u << 12); /* TI1, TI2, filter N=8 */
    TIM_CCER(tim) = 0u;                                  /* both edges by mode, not inverted */
    TIM_ARR(tim) = 0xFFFFFFFFu;
    TIM_CNT(tim) = 0u;
    TIM_CR1(tim) = 1u;
}

static void board_init(void)
{
    clock_init();
    RCC_AHB1ENR |= 3u;                                 /* GPIOA, GPIOB */
    RCC_APB1ENR |= (1u << 0) | (1u << 3) | (1u << 25); /* TIM2, TIM5, CAN1 */
    RCC_APB2ENR |= (1u << 4) | (1u << 12);             /* USART1, SPI1 */
    GPIO_BSRR(GPIOB) = 1u << 16;                       /* amplifier disabled first */
    pin(GPIOB, 0, OUT, 0, NOPULL);
    pin(GPIOB, 1, IN, 0, PULLUP);
    pin(GPIOB, 2, IN, 0, PULLUP);
    pin(GPIOA, 15, AF, 1, PULLUP); /* TIM2_CH1 */
    pin(GPIOB, 3, AF, 1, PULLUP);  /* TIM2_CH2 */
    pin(GPIOA, 0, AF, 2, PULLUP);  /* TIM5_CH1 */
    pin(GPIOA, 1, AF, 2, PULLUP);  /* TIM5_CH2 */
    pin(GPIOA, 9, AF, 7, NOPULL);  /* USART1_TX */
    pin(GPIOA, 10, AF, 7, PULLUP); /* USART1_RX */
    GPIO_BSRR(GPIOA) = 1u << 4;    /* DAC /CS high */
    pin(GPIOA, 4, OUT, 0, NOPULL);
    pin(GPIOA, 5, AF, 5, NOPULL); /* SPI1_SCK */
    pin(GPIOA, 7, AF, 5, NOPULL); /* SPI1_MOSI */
    pin(GPIOB, 8, AF, 9, PULLUP); /* CAN1_RX */
    pin(GPIOB, 9, AF, 9, NOPULL); /* CAN1_TX */
    encoder_timer_init(TIM2);
    encoder_timer_init(TIM5);
    /* SPI1: master, 16-bit frames, mode 0, 84 MHz / 4 = 21 MHz, software /CS */
    SPI_CR1 = (1u << 11) | (1u << 9) | (1u << 8) | (1u << 6) | (1u << 3) | (1u << 2);
    /* bxCAN1: 42 MHz / (3 x (1 + 11 + 2)) = 1 Mbit/s, sample point 86 % */
    CAN_MCR = 1u; /* INRQ, leave sleep */
    while (!(CAN_MSR & 1u)) {
    }
    CAN_BTR = (0u << 24) | (1u << 20) | (10u << 16) | 2u;
    CAN_FMR |= 1u; /* filter 0: accept everything into FIFO 0 */
    CAN_FS1R |= 1u;
    CAN_F0R1 = 0u;
    CAN_F0R2 = 0u;
    CAN_FA1R |= 1u;
    CAN_FMR &= ~1u;
    CAN_MCR = 1u << 6; /* ABOM, leave init */
    while (CAN_MSR & 1u) {
    }
    REG(0x40006414u) = 1u << 1; /* IER: FMPIE0 wakes the main loop */
    NVIC_ISER(CAN1_RX0_IRQ / 32u) = 1u << (CAN1_RX0_IRQ % 32u);
}

uint32_t hal_encoder_raw(unsigned channel) { return channel ? TIM_CNT(TIM5) : TIM_CNT(TIM2); }

/* IWDG: LSI 32 kHz / 4 = 8 kHz, reload 39: 40 counts = 5 ms nominal (HAL_WATCHDOG_US), 3.4 to
 * 9.4 ms over the LSI's 17-47 kHz (datasheet DS8626, table 39). Once started only a reset
 * stops it; it runs on in a debugger halt unless DBGMCU says otherwise. */
void hal_watchdog_start(void)
{
    IWDG_KR = 0xCCCCu; /* start (and the LSI with it) */
    IWDG_KR = 0x5555u; /* unlock PR and RLR */
    IWDG_PR = 0u;      /* /4 */
    IWDG_RLR = 39u;
    while (IWDG_SR & 3u) { /* PVU, RVU: the values reached the LSI domain */
    }
    IWDG_KR = 0xAAAAu;
}

void hal_watchdog_kick(void) { IWDG_KR = 0xAAAAu; }

bool hal_watchdog_reset(void)
{
    bool by_watchdog = (RCC_CSR >> 29) & 1u; /* IWDGRSTF */
    RCC_CSR |= 1u << 24;                     /* RMVF: clear the reset flags */
    return by_watchdog;
}

void hal_dac_write(int16_t counts)
{
    GPIO_BSRR(GPIOA) = 1u << 20; /* /CS low */
    SPI_DR = (uint16_t)((uint16_t)counts ^ 0x8000u); /* offset binary: 0x8000 = 0 V */
    while (!(SPI_SR & 1u)) {
    }
    (void)SPI_DR;
    GPIO_BSRR(GPIOA) = 1u << 4; /* /CS high latches the code */
}

void hal_amp_enable(bool on) { GPIO_BSRR(GPIOB) = on ? 1u : 1u << 16; }
bool hal_estop_open(void) { return (GPIO_IDR(GPIOB) >> 1) & 1u; }
bool hal_limit_active(void) { return (GPIO_IDR(GPIOB) >> 2) & 1u; }

void CAN1_RX0_IRQHandler(void)
{
    REG(0x40006414u) = 0u; /* masked until the main loop drained FIFO 0 */
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    uint32_t tsr = CAN_TSR;
    unsigned m = (tsr >> 26) & 1u ? 0u : ((tsr >> 27) & 1u ? 1u : ((tsr >> 28) & 1u ? 2u : 3u));
    uint8_t d[8] = {0};
    if (m == 3u) {
        return; /* all three mailboxes busy: lost, as a lost frame on the bus */
    }
    memcpy(d, data, dlc);
    CAN_TDTR(m) = dlc;
    CAN_TDLR(m) = (uint32_t)d[0] | (uint32_t)d[1] << 8 | (uint32_t)d[2] << 16 | (uint32_t)d[3] << 24;
    CAN_TDHR(m) = (uint32_t)d[4] | (uint32_t)d[5] << 8 | (uint32_t)d[6] << 16 | (uint32_t)d[7] << 24;
    CAN_TIR(m) = ((uint32_t)id << 21) | 1u; /* standard id, TXRQ */
}

static void can_pump(void)
{
    while (CAN_RF0R & 3u) {
        uint32_t lo = CAN_RDL0R, hi = CAN_RDH0R, rir = CAN_RI0R;
        uint8_t dlc = (uint8_t)(CAN_RDT0R & 0xFu), d[8];
        for (unsigned i = 0; i < 4u; i++) {
            d[i] = (uint8_t)(lo >> (8u * i));
            d[i + 4u] = (uint8_t)(hi >> (8u * i));
        }
        CAN_RF0R = 1u << 5; /* release */
        if (!(rir & 4u) && dlc <= 8u) {
            fw_can_rx((uint16_t)(rir >> 21), d, dlc);
        }
    }
    REG(0x40006414u) = 1u << 1;
}
#define ENC_BITS 32u
#define WIRES (FW_WIRE_SERIAL | FW_WIRE_CAN)
#define BOX_NAME "ecp210-stm32f4"
#endif

static const box_config_t config = BOARD_CONFIG(ENC_BITS, BOX_NAME);

int main(void)
{
    board_init();
    SYST_RVR = SYSCLK_HZ / SERVICE_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
    clock_us_init();
    usart_init();
    fw_init(&config, WIRES);
    for (;;) {
        serial_pump();
        can_pump();
        fw_service();
        serial_pump();
        WAIT_FOR_INTERRUPT(); /* until the next SysTick (100 us), byte or CAN frame */
    }
}

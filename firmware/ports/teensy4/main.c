/* Teensy 4.0 / 4.1 port of the interface box (i.MX RT1062, registers directly).
 *
 * Board (docs/hardware.md): encoder 1 on pins 2/3 and encoder 2 on pins 4/5, routed through
 * XBAR1 to the hardware quadrature decoders ENC1/ENC2 (32-bit position counters); 16-bit DAC
 * on LPSPI4 (pin 13 SCK, 11 SDO, 10 /CS); amplifier enable pin 6 (high = enabled); E-stop
 * loop pin 7 and limit switches pin 8 (normally closed to GND, pulled up: high = open /
 * active); serial on LPUART6 (pins 0 RX / 1 TX, 1 Mbit/s, to a USB-serial bridge -- the USB
 * device port is not driven by this revision, firmware/README.md); FlexCAN1 on pins 22 TX /
 * 23 RX at 1 Mbit/s. Clocks as the boot ROM leaves them, peripheral roots from the 24 MHz
 * oscillator. */
#include <string.h>

#include "board_config.h"
#include "fw.h"
#include "hal.h"
#include "regs.h"

#define AMP_EN (1u << 10)
#define LIMIT (1u << 16)
#define ESTOP (1u << 17)
#define PULL_UP 0x1F000u /* hysteresis, 22 k pull-up, keeper/pull enabled */
#define PAD_OUT 0x10B0u  /* drive strength 6, medium speed */
#define RX_MB 8u         /* message buffers 0-7 receive, 8-15 transmit */

static void gate(unsigned reg, unsigned cg) { CCM_CCGR(reg) |= 3u << (2u * cg); }

static void clocks_init(void)
{
    CCM_CSCMR1 = (CCM_CSCMR1 & ~0x7Fu) | (1u << 6) | 23u;   /* PERCLK: 24 MHz / 24 = 1 MHz */
    CCM_CSCDR1 = (CCM_CSCDR1 & ~0x7Fu) | (1u << 6);         /* UART: 24 MHz */
    CCM_CSCMR2 = (CCM_CSCMR2 & ~0x3FCu) | (1u << 8);        /* CAN: 24 MHz */
    CCM_CBCMR = (CCM_CBCMR & ~((3u << 4) | (7u << 26))) | (2u << 4) | (7u << 26); /* LPSPI: 66 MHz */
    gate(1, 10); gate(1, 11); /* GPT1 */
    gate(3, 3);               /* LPUART6 */
    gate(0, 7); gate(0, 8);   /* FlexCAN1 */
    gate(1, 3);               /* LPSPI4 */
    gate(2, 11);              /* XBAR1 */
    gate(4, 12); gate(4, 13); /* ENC1, ENC2 */
    gate(0, 15);              /* GPIO2 */
}

static void pins_init(void)
{
    GPIO2_DR_CLEAR = AMP_EN; /* amplifier disabled first */
    GPIO2_GDIR |= AMP_EN;
    MUX(PAD_B0_10) = 5u;
    PAD(PAD_B0_10) = PAD_OUT;
    MUX(PAD_B1_00) = 5u;
    PAD(PAD_B1_00) = PULL_UP;
    MUX(PAD_B1_01) = 5u;
    PAD(PAD_B1_01) = PULL_UP;
    const uint32_t enc_pads[4] = {PAD_EMC_04, PAD_EMC_05, PAD_EMC_06, PAD_EMC_08};
    for (unsigned i = 0; i < 4u; i++) {
        MUX(enc_pads[i]) = 3u; /* XBAR1_INOUTnn, an input (IOMUXC_GPR6 reset value) */
        PAD(enc_pads[i]) = PULL_UP;
    }
    SELECT_XBAR1_IN06 = 0u;
    SELECT_XBAR1_IN07 = 0u;
    SELECT_XBAR1_IN08 = 0u;
    SELECT_XBAR1_IN17 = 0u;
    MUX(PAD_AD_B0_02) = 2u;
    PAD(PAD_AD_B0_02) = PAD_OUT;
    MUX(PAD_AD_B0_03) = 2u;
    PAD(PAD_AD_B0_03) = PULL_UP;
    SELECT_LPUART6_RX = 1u;
    MUX(PAD_AD_B1_08) = 0x12u;
    PAD(PAD_AD_B1_08) = PAD_OUT;
    MUX(PAD_AD_B1_09) = 0x12u;
    PAD(PAD_AD_B1_09) = PAD_OUT;
    SELECT_FLEXCAN1_RX = 2u;
    MUX(PAD_B0_00) = 3u;
    MUX(PAD_B0_02) = 3u;
    MUX(PAD_B0_03) = 3u;
}

static void xbar_connect(unsigned in, unsigned out)
{
    volatile uint16_t *sel = &XBARA1_SEL(out);
    unsigned shift = (out & 1u) * 8u;
    *sel = (uint16_t)((*sel & ~(0xFFu << shift)) | (in << shift));
}

static void peripherals_init(void)
{
    GPT1_CR = 0u;
    GPT1_PR = 0u;
    GPT1_CR = (1u << 9) | (1u << 6) | (1u << 1) | 1u; /* free run, peripheral clock, reset, on */

    xbar_connect(6u, 66u);  /* pin 2 -> ENC1 phase A */
    xbar_connect(7u, 67u);  /* pin 3 -> ENC1 phase B */
    xbar_connect(8u, 71u);  /* pin 4 -> ENC2 phase A */
    xbar_connect(17u, 72u); /* pin 5 -> ENC2 phase B */
    ENC_FILT(ENC1) = (uint16_t)((3u << 8) | 4u); /* 4 samples, 4 IPG clocks apart */
    ENC_FILT(ENC2) = (uint16_t)((3u << 8) | 4u);
    ENC_CTRL(ENC1) = 1u << 11; /* SWIP: load the initial position 0 */
    ENC_CTRL(ENC2) = 1u << 11;

    LPUART_BAUD = (23u << 24) | 1u;           /* 24 MHz / (24 x 1) = 1 Mbit/s */
    LPUART_FIFO |= (1u << 7) | (1u << 3);     /* TX and RX FIFOs */
    LPUART_CTRL = (1u << 19) | (1u << 18);    /* TE, RE; TIE while frames are queued */
    NVIC_ISER(LPUART6_IRQ / 32u) = 1u << (LPUART6_IRQ % 32u);

    LPSPI_CR = 0u;
    LPSPI_CFGR1 = 1u;                          /* master */
    LPSPI_CCR = 4u;                            /* SCK = 66 MHz / 6 = 11 MHz */
    LPSPI_TCR = (1u << 19) | 15u;              /* mode 0, PCS0, ignore RX, 16-bit frames */
    LPSPI_CR = 1u;

    CAN_MCR &= ~(1u << 31); /* out of disable */
    while (CAN_MCR & (1u << 20)) {
    }
    CAN_MCR |= 1u << 25; /* soft reset */
    while (CAN_MCR & (1u << 25)) {
    }
    CAN_MCR |= (1u << 30) | (1u << 28); /* freeze */
    while (!(CAN_MCR & (1u << 24))) {
    }
    /* 24 MHz / 2 = 12 time quanta per bit at 1 Mbit/s: 1 + 4 + 4 + 3, sample point 75 % */
    CAN_CTRL1 = (1u << 24) | (3u << 19) | (2u << 16) | 3u;
    CAN_MCR = (CAN_MCR & ~0x7Fu) | (1u << 16) | (1u << 17) | 15u; /* IRMQ, SRXDIS, 16 MBs */
    for (unsigned n = 0; n < 16u; n++) {
        CAN_RXIMR(n) = 0u; /* accept every id */
        CAN_MB_ID(n) = 0u;
        CAN_MB_CS(n) = (n < RX_MB ? 0x4u : 0x8u) << 24; /* EMPTY / INACTIVE */
    }
    CAN_MCR &= ~((1u << 30) | (1u << 28));
    while (CAN_MCR & (1u << 24)) {
    }
}

uint32_t hal_now_us(void) { return GPT1_CNT; }

uint32_t hal_encoder_raw(unsigned channel)
{
    uint32_t e = channel ? ENC2 : ENC1;
    uint32_t upper = ENC_UPOS(e); /* latches the lower half into LPOSH */
    return upper << 16 | ENC_LPOSH(e);
}

void hal_dac_write(int16_t counts)
{
    while (!(LPSPI_SR & 1u)) { /* TDF: room in the FIFO */
    }
    LPSPI_TDR = (uint16_t)((uint16_t)counts ^ 0x8000u); /* offset binary: 0x8000 = 0 V */
}

void hal_amp_enable(bool on)
{
    if (on) {
        GPIO2_DR_SET = AMP_EN;
    } else {
        GPIO2_DR_CLEAR = AMP_EN;
    }
}

bool hal_estop_open(void) { return (GPIO2_PSR & ESTOP) != 0; }
bool hal_limit_active(void) { return (GPIO2_PSR & LIMIT) != 0; }

/* Serial transmit: the main loop queues whole frames in a ring (one producer), the LPUART6
 * interrupt (TIE: the TX FIFO has room) moves them into the FIFO (one consumer), so the main
 * loop never waits for the line. A frame that does not fit is not queued (the core counts and
 * reports it). */
#define TX_RING 1024u
#define TIE (1u << 23)
#define TDRE (1u << 23)
static uint8_t tx_buf[TX_RING];
static volatile uint16_t tx_head, tx_tail;

void LPUART6_IRQHandler(void);
void LPUART6_IRQHandler(void)
{
    while ((LPUART_STAT & TDRE) && tx_tail != tx_head) {
        LPUART_DATA = tx_buf[tx_tail];
        tx_tail = (uint16_t)((tx_tail + 1u) % TX_RING);
    }
    if (tx_tail == tx_head) {
        LPUART_CTRL &= ~TIE; /* nothing left (the main loop sets it with interrupts off) */
    }
}

bool hal_serial_write(const uint8_t *data, size_t len)
{
    uint16_t head = tx_head;
    if (len > (uint16_t)((tx_tail + TX_RING - head - 1u) % TX_RING)) {
        return false;
    }
    for (size_t i = 0; i < len; i++) {
        tx_buf[head] = data[i];
        head = (uint16_t)((head + 1u) % TX_RING);
    }
    IRQ_OFF();
    tx_head = head; /* the frame is visible to the interrupt whole */
    LPUART_CTRL |= TIE;
    IRQ_ON();
    return true;
}

/* RTWDOG on the 32 kHz LPO: TOVAL 164 = 5.0 ms (HAL_WATCHDOG_US). Unlocked, then reconfigured
 * within its 255-bus-clock window; UPDATE stays set, so only this code configures it. */
void hal_watchdog_start(void)
{
    IRQ_OFF();
    RTWDOG_CNT = RTWDOG_UNLOCK;
    while (!(RTWDOG_CS & (1u << 11))) { /* ULK */
    }
    RTWDOG_TOVAL = 164u;
    RTWDOG_CS = (1u << 13) | (1u << 8) | (1u << 7) | (1u << 5); /* CMD32EN, LPO, EN, UPDATE */
    while (!(RTWDOG_CS & (1u << 10))) { /* RCS: the new configuration took */
    }
    IRQ_ON();
}

void hal_watchdog_kick(void) { RTWDOG_CNT = RTWDOG_REFRESH; }

bool hal_watchdog_reset(void)
{
    bool by_watchdog = (SRC_SRSR >> 7) & 1u;
    SRC_SRSR = 1u << 7; /* write 1 to clear */
    return by_watchdog;
}

static uint32_t be_word(const uint8_t *p)
{
    return (uint32_t)p[0] << 24 | (uint32_t)p[1] << 16 | (uint32_t)p[2] << 8 | p[3];
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    uint8_t d[8] = {0};
    memcpy(d, data, dlc);
    for (unsigned n = RX_MB; n < 16u; n++) {
        if (((CAN_MB_CS(n) >> 24) & 0xFu) == 0x8u) { /* INACTIVE: free */
            CAN_IFLAG1 = 1u << n;
            CAN_MB_ID(n) = (uint32_t)id << 18;
            CAN_MB_W0(n) = be_word(d);
            CAN_MB_W1(n) = be_word(d + 4);
            CAN_MB_CS(n) = (0xCu << 24) | ((uint32_t)dlc << 16); /* DATA: send */
            return;
        }
    }
    /* all transmit buffers busy: lost, as a lost frame on the bus */
}

static void serial_poll(void)
{
    uint8_t chunk[32];
    size_t n = 0;
    while (n < sizeof chunk && (LPUART_STAT & (1u << 21))) {
        chunk[n++] = (uint8_t)LPUART_DATA;
    }
    LPUART_STAT = 1u << 19; /* clear an overrun: the frame's CRC tells */
    if (n) {
        fw_serial_rx(chunk, n);
    }
}

static void can_poll(void)
{
    uint32_t flags = CAN_IFLAG1 & ((1u << RX_MB) - 1u);
    for (unsigned n = 0; n < RX_MB; n++) {
        if (!(flags & (1u << n))) {
            continue;
        }
        uint32_t cs = CAN_MB_CS(n); /* locks the buffer */
        uint32_t id = CAN_MB_ID(n), w0 = CAN_MB_W0(n), w1 = CAN_MB_W1(n);
        uint8_t d[8];
        for (unsigned i = 0; i < 4u; i++) {
            d[i] = (uint8_t)(w0 >> (24u - 8u * i));
            d[i + 4u] = (uint8_t)(w1 >> (24u - 8u * i));
        }
        (void)CAN_TIMER; /* unlocks */
        CAN_MB_CS(n) = 0x4u << 24;
        CAN_IFLAG1 = 1u << n;
        uint8_t dlc = (uint8_t)((cs >> 16) & 0xFu);
        if (!(cs & (1u << 21)) && dlc <= 8u) { /* standard ids only */
            fw_can_rx((uint16_t)((id >> 18) & 0x7FFu), d, dlc);
        }
    }
}

static const box_config_t config = BOARD_CONFIG(32u, "ecp210-teensy4");

int main(void)
{
    clocks_init();
    pins_init();
    peripherals_init();
    fw_init(&config, FW_WIRE_SERIAL | FW_WIRE_CAN);
    for (;;) { /* a pass takes a few microseconds: far above the 10 kHz the protocol asks */
        serial_poll();
        can_poll();
        fw_service();
    }
}

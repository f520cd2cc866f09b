"""Both board ports on modelled boards (``firmware/harness/<port>_board.c``): each port's own
code, compiled for the host against a simulated register file with the timing that matters --
STM32F4: SysTick at 10 kHz, USART1 shifting 10 bits a byte at the baud its BRR gives, TXE and
its interrupt, the IWDG at LSI 32 kHz, E-stop and limit on GPIOB; Teensy 4: GPT1 at 1 MHz, the
free-running main loop, LPUART6's 4-word TX FIFO, TDRE and its interrupt at the baud BAUD gives,
the RTWDOG at the 32.768 kHz LPO, E-stop and limit on GPIO2.

Checked on both: the register values the port writes against the reference manuals (RM0090
rev 19 for the STM32F405/407, the i.MX RT1060 RM rev 3), a 10 s streamed session at 1 kHz and 1
Mbit/s that loses no byte and no TICK with its SAMPLE latency, the hardware watchdog catching a
stopped main loop, a limit input tripping within one service period.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from firmware_build import FIRMWARE, build

from ecp210.drivers.protocol import (
    DELIMITER,
    Cmd,
    Fault,
    Hello,
    Poll,
    SampleFrame,
    Stream,
    Tick,
    decode,
    encode,
)

PINS = {"stm32f4": (0x40020414, 1 << 0, 0x4001300C), "teensy4": (0x401BC000, 1 << 10, 0x403A0064)}
"""Per port: the enable output's data register and bit (STM32 GPIOB ODR PB0, i.MX GPIO2 DR
bit 10 = pin 6), and the register the DAC's word goes to (SPI1 DR, LPSPI4 TDR)."""
RCC, GPIOA, GPIOB, USART1, SPI1, CAN1, TIM2, TIM5, IWDG = (
    0x40023800, 0x40020000, 0x40020400, 0x40011000, 0x40013000, 0x40006400, 0x40000000,
    0x40000C00, 0x40003000)


class Board:
    """The modelled board through ctypes: inputs, time, what left the UART and when."""

    def __init__(self, port: str) -> None:
        build("harness")
        self.lib = ctypes.CDLL(str(FIRMWARE / "build" / "harness" / f"lib{port}board.so"))
        self.pins = PINS[port]
        self.lib.harness_reg.restype = ctypes.c_uint32
        self.lib.harness_reg.argtypes = (ctypes.c_uint32,)
        self.lib.harness_now.restype = ctypes.c_uint64
        self.lib.harness_rx.argtypes = (ctypes.c_char_p, ctypes.c_uint32)
        self.lib.harness_run.argtypes = (ctypes.c_uint32, ctypes.c_uint8)
        self.lib.harness_out.restype = ctypes.c_uint32
        self.lib.harness_init()
        self.line = bytearray()
        self.ends: list[int] = []

    def reg(self, addr: int) -> int:
        return int(self.lib.harness_reg(addr))

    def send(self, frame: object) -> None:
        data = DELIMITER + encode(frame)  # type: ignore[arg-type]
        self.lib.harness_rx(data, len(data))

    def run(self, us: int, loop: bool = True) -> None:
        self.lib.harness_run(us, int(loop))
        buf = (ctypes.c_uint8 * (1 << 20))()
        ends = (ctypes.c_uint64 * (1 << 20))()
        n = self.lib.harness_out(buf, ends, 1 << 20)
        self.line += bytes(buf[:n])
        self.ends += list(ends[:n])

    @property
    def now(self) -> int:
        return int(self.lib.harness_now())

    def frames(self) -> list[tuple[object, int]]:
        """Every frame that left the line, with the time its last byte did (µs)."""
        out = []
        start = 0
        for i, b in enumerate(self.line):
            if b == 0:
                if i > start:
                    out.append((decode(bytes(self.line[start:i])), self.ends[i]))
                start = i + 1
        return out

    @property
    def enable(self) -> bool:
        """The amplifier enable output."""
        return bool(self.reg(self.pins[0]) & self.pins[1])

    @property
    def dac_word(self) -> int:
        """The last word the port wrote to its SPI transmit register (the DAC's code)."""
        return self.reg(self.pins[2]) & 0xFFFF


@pytest.fixture(params=list(PINS))
def board(request: pytest.FixtureRequest) -> Board:
    return Board(request.param)


def test_the_stm32f4_port_writes_the_reference_manuals_register_values() -> None:
    board = Board("stm32f4")
    pll = board.reg(RCC + 0x04)
    # RM0090 6.3.2 RCC_PLLCFGR: f = HSE 8 MHz / M x N / P; M = bits 5:0, N = 14:6, P = 17:16
    # (0 = /2), PLLSRC = bit 22 (HSE), Q = 27:24 (48 MHz for USB/SDIO)
    m, n, p, q = pll & 0x3F, (pll >> 6) & 0x1FF, 2 * (((pll >> 16) & 3) + 1), (pll >> 24) & 0xF
    assert (m, n, p, q, pll >> 22 & 1) == (8, 336, 2, 7, 1)
    assert 8e6 / m * n / p == 168e6 and 8e6 / m * n / q == 48e6
    # RM0090 3.5.1 table 10: 150 < HCLK <= 168 MHz at 2.7-3.6 V needs 5 wait states
    assert board.reg(0x40023C00) & 0xF == 5
    cfgr = board.reg(RCC + 0x08)  # 6.3.3: SW = PLL, PPRE1 = /4 (42 MHz), PPRE2 = /2 (84 MHz)
    assert (cfgr & 3, (cfgr >> 10) & 7, (cfgr >> 13) & 7) == (2, 0b101, 0b100)
    # 30.3.4 / 30.6.3: USARTDIV = 84 MHz / (16 x 1 Mbit/s) = 5.25: mantissa 5, fraction 4
    assert board.reg(USART1 + 0x08) == (5 << 4) | 4
    cr1 = board.reg(USART1 + 0x0C)  # 30.6.4: UE, RXNEIE, TE, RE, 8 data bits, no parity
    assert cr1 & ((1 << 13) | (1 << 5) | (1 << 3) | (1 << 2)) == (1 << 13) | (1 << 5) | 12
    assert not cr1 & ((1 << 12) | (1 << 10))
    for tim in (TIM2, TIM5):  # 18.3.12 / 18.4.3: SMS = 011, encoder mode 3 (x4)
        assert board.reg(tim + 0x08) & 7 == 3
        assert board.reg(tim + 0x18) & 0x0303 == 0x0101  # CC1S = TI1, CC2S = TI2
        assert board.reg(tim + 0x2C) == 0xFFFFFFFF and board.reg(tim) & 1  # ARR, CEN
    spi = board.reg(SPI1)  # 28.5.1: mode 0, master, fPCLK/4 = 21 MHz, SSM + SSI, 16-bit, SPE
    assert spi & 3 == 0 and spi >> 2 & 1 and (spi >> 3) & 7 == 1
    assert spi >> 6 & 1 and spi >> 8 & 3 == 3 and spi >> 11 & 1
    btr = board.reg(CAN1 + 0x1C)  # 32.7.7: 42 MHz / (BRP + 1) / (1 + TS1 + 1 + TS2 + 1)
    brp, ts1, ts2 = btr & 0x3FF, (btr >> 16) & 0xF, (btr >> 20) & 7
    assert 42e6 / (brp + 1) / (1 + ts1 + 1 + ts2 + 1) == 1e6
    assert (1 + ts1 + 1) / (1 + ts1 + 1 + ts2 + 1) == pytest.approx(0.857, abs=1e-3)
    # 19.4: IWDG prescaler /4, reload 39: 40 / (32 kHz / 4) = 5 ms nominal
    assert (board.reg(IWDG + 4), board.reg(IWDG + 8)) == (0, 39)
    moder_b = board.reg(GPIOB)  # 8.4.1: PB0 output (enable), PB1, PB2 inputs
    assert moder_b & 0x3F == 0b000001
    afrh_a = board.reg(GPIOA + 0x24)  # 8.4.10: PA9, PA10 AF7 (USART1)
    assert (afrh_a >> 4) & 0xF == 7 and (afrh_a >> 8) & 0xF == 7
    # the DAC word is offset binary: 0 N = 0x8000 (DAC8831 data sheet, table 1)
    assert board.dac_word == 0x8000 and not board.enable


def test_the_teensy4_port_writes_the_reference_manuals_register_values() -> None:
    board = Board("teensy4")
    ccm = 0x400FC000
    # RT1060 RM 14.7.7 CSCDR1: UART_CLK_SEL (bit 6) = OSC 24 MHz, UART_CLK_PODF (5:0) = /1
    assert (board.reg(ccm + 0x24) >> 6) & 1 == 1 and board.reg(ccm + 0x24) & 0x3F == 0
    # 14.7.5 CSCMR1: PERCLK_CLK_SEL (bit 6) = OSC, PERCLK_PODF (5:0) = /24: GPT1 at 1 MHz
    assert (board.reg(ccm + 0x1C) >> 6) & 1 == 1 and board.reg(ccm + 0x1C) & 0x3F == 23
    gpt = board.reg(0x401EC000)  # 52.7.1 GPT_CR: EN, ENMOD, CLKSRC = 001 (peripheral), FRR
    assert gpt & 3 == 3 and (gpt >> 6) & 7 == 1 and gpt >> 9 & 1
    baud = board.reg(0x40198010)  # 49.4.1.2 LPUART BAUD: 24 MHz / ((OSR + 1) x SBR)
    assert 24e6 / ((((baud >> 24) & 0x1F) + 1) * (baud & 0x1FFF)) == 1e6
    ctrl = board.reg(0x40198018)  # 49.4.1.4 CTRL: TE, RE; 8 data bits, no parity
    assert ctrl >> 19 & 1 and ctrl >> 18 & 1 and not ctrl & 0b10011
    assert board.reg(0x40198028) & ((1 << 7) | (1 << 3)) == (1 << 7) | (1 << 3)  # TXFE, RXFE
    ctrl1 = board.reg(0x401D0004)  # 44.6.2.2 FlexCAN CTRL1: 24 MHz / (PRESDIV + 1) per tq
    presdiv, pseg1, pseg2, propseg = ctrl1 >> 24, (ctrl1 >> 19) & 7, (ctrl1 >> 16) & 7, ctrl1 & 7
    tq = 1 + (propseg + 1) + (pseg1 + 1) + (pseg2 + 1)
    assert 24e6 / (presdiv + 1) / tq == 1e6 and (tq - pseg2 - 1) / tq == 0.75
    tcr = board.reg(0x403A0060)  # 48.5.1.14 LPSPI TCR: CPOL = CPHA = 0, FRAMESZ = 16 - 1
    assert tcr >> 30 == 0 and tcr & 0xFFF == 15
    assert board.reg(0x403A0040) & 0xFF == 4  # CCR SCKDIV: SCK = root / (SCKDIV + 2)
    cs, toval = board.reg(0x400BC000), board.reg(0x400BC008)  # 57.6.1.2 RTWDOG CS, TOVAL
    assert cs >> 7 & 1 and (cs >> 8) & 3 == 1 and cs >> 13 & 1  # EN, CLK = LPO, CMD32EN
    assert toval / 32768 == pytest.approx(5e-3, rel=2e-3)  # 5 ms on the 32.768 kHz LPO
    assert board.dac_word == 0x8000 and not board.enable  # offset binary 0 N, disabled


@pytest.mark.slow  # 10 s of board time per board
def test_a_10_s_1_khz_stream_loses_no_byte_and_no_tick(board: Board) -> None:
    """A v2 session at the default 1 Mbit/s: every byte (every frame decodes), every TICK
    (consecutive seq, t_us exactly 1 ms apart), no transmit overflow, the bytes per second, and
    the SAMPLE latency from a POLL's arrival to its answer's last byte."""
    board.send(Hello(2, 100_000))
    board.run(1000)
    board.send(Stream(1000))
    polls: dict[int, int] = {}
    for k in range(10_000):
        board.run(1000)
        board.send(Cmd(k & 0xFFFF, 100, True))
        if k % 10 == 5:
            polls[k] = board.now
            board.send(Poll(k))
    board.run(2000)
    frames = board.frames()  # every frame decodes: no byte lost or torn
    ticks = [f for f, _ in frames if isinstance(f, Tick)]
    assert len(ticks) >= 10_000
    seqs = np.array([t.seq for t in ticks])  # type: ignore[attr-defined]
    assert seqs[0] == 0 and np.all(np.diff(seqs) % 65536 == 1)
    t = np.array([t.t_us for t in ticks], dtype=np.int64)  # type: ignore[attr-defined]
    assert np.all(np.diff(t) == 1000)
    assert board.lib.harness_tx_dropped() == 0
    assert not any(isinstance(f, Fault) for f, _ in frames)
    seconds = (board.ends[-1] - board.ends[0]) / 1e6
    rate = len(board.line) / seconds
    assert 23_000 <= rate <= 40_000  # a TICK and a tenth of a SAMPLE per ms, of 100 kB/s
    latency = np.array([end - polls[f.seq] for f, end in frames  # type: ignore[attr-defined]
                        if isinstance(f, SampleFrame)])
    assert len(latency) == len(polls)
    assert np.percentile(latency, 99) < 800  # docs/protocol.md section 2: 0.1-0.8 ms


def test_the_hardware_watchdog_catches_a_stopped_main_loop(board: Board) -> None:
    board.send(Hello(1, 1_000_000))
    board.send(Cmd(1, 1000, True))
    board.run(200)
    assert board.enable and board.dac_word == 0x8000 + 1000
    stopped = board.now
    while not board.lib.harness_resets() and board.now < stopped + 20_000:
        board.run(100, loop=False)
    waited = board.now - stopped
    assert board.lib.harness_resets() == 1
    assert 5_000 <= waited <= 10_000  # docs/protocol.md section 2, rule 7: 5 ms nominal
    assert not board.enable and board.dac_word == 0x8000  # enable low, zero code
    board.run(1000)
    assert any(f == Fault(255, "watchdog reset") for f, _ in board.frames())


def test_a_limit_input_trips_within_one_service_period(board: Board) -> None:
    board.send(Hello(1, 1_000_000))
    board.send(Cmd(1, -1000, True))
    board.run(200)
    assert board.enable and board.dac_word == 0x8000 - 1000
    board.lib.harness_inputs(0, 1)
    board.run(100)  # one SysTick period: 100 us
    assert not board.enable and board.dac_word == 0x8000
    board.run(1000)
    assert any(f == Fault(4, "limit switch active") for f, _ in board.frames())

"""The STM32F4 port on a modelled board (``firmware/harness/stm32f4_board.c``): the port's own
code, compiled for the host against a simulated register file with the timing that matters
(SysTick at 10 kHz, USART1 shifting 10 bits a byte at the baud its BRR gives, TXE and its
interrupt, the IWDG counting at LSI 32 kHz, the E-stop and limit inputs on GPIOB).

Checked: the register values the port writes against RM0090 (STM32F405/407 reference manual,
rev 19), a 10 s streamed session at 1 kHz and 1 Mbit/s that loses no byte and no TICK with its
SAMPLE latency, the hardware watchdog catching a stopped main loop, a limit input tripping
within one service period. The Teensy 4 port has no modelled board yet.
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

LIB = FIRMWARE / "build" / "harness" / "libstm32f4board.so"
RCC, GPIOA, GPIOB, USART1, SPI1, CAN1, TIM2, TIM5, IWDG = (
    0x40023800, 0x40020000, 0x40020400, 0x40011000, 0x40013000, 0x40006400, 0x40000000,
    0x40000C00, 0x40003000)


class Board:
    """The modelled board through ctypes: inputs, time, what left the UART and when."""

    def __init__(self) -> None:
        build("harness")
        self.lib = ctypes.CDLL(str(LIB))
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
        """PB0, the amplifier enable (GPIOB ODR bit 0)."""
        return bool(self.reg(GPIOB + 0x14) & 1)

    @property
    def dac_word(self) -> int:
        """The last word the port wrote to SPI1 DR (the DAC's code)."""
        return self.reg(SPI1 + 0x0C)


@pytest.fixture
def board() -> Board:
    return Board()


def test_the_port_writes_the_reference_manuals_register_values(board: Board) -> None:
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


def test_a_10_s_1_khz_stream_loses_no_byte_and_no_tick(board: Board) -> None:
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

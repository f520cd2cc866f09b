/* The simulated register file of a modelled board (one 32-bit cell per address the port
 * touches, created on first use with its reset value) and what every board shares: time,
 * inputs, resets, the line's capture. Included by each harness/<port>_board.c after its port
 * (one board per shared library). */
#ifndef ECP210_HARNESS_REGFILE_H
#define ECP210_HARNESS_REGFILE_H

#include <stdint.h>
#include <string.h>

#define CELLS 4096u /* a power of two, well above the registers a port touches */

static struct {
    uint32_t addr[CELLS], value[CELLS];
    uint8_t used[CELLS];
    unsigned count;
} file;

/* The value a register has out of reset (0 unless the board says otherwise). */
static uint32_t reset_value(uint32_t addr);

/* Open addressing on the word address: O(1) for the model's every access. */
static uint32_t *cell(uint32_t addr)
{
    unsigned i = (addr >> 2) * 2654435761u % CELLS;
    while (file.used[i] && file.addr[i] != addr) {
        i = (i + 1u) % CELLS;
    }
    if (!file.used[i]) {
        if (file.count == CELLS - 1u) { /* full: a port touching more than the model holds */
            static uint32_t overflow;
            return &overflow;
        }
        file.used[i] = 1;
        file.addr[i] = addr;
        file.value[i] = reset_value(addr);
        file.count++;
    }
    return &file.value[i];
}

static void regfile_reset(void)
{
    memset(&file, 0, sizeof file);
}

/* What every modelled board shares: its time, the inputs, the resets, and the line -- each byte
 * that left the UART and when its stop bit did. */
static struct {
    uint64_t now_us;
    uint32_t resets;
    uint8_t estop, limit;
    uint8_t out[1u << 20];
    uint64_t out_end_us[1u << 20];
    uint32_t out_len;
} board;

/* A byte whose stop bit left the line now. */
static void line_byte(uint8_t b)
{
    if (board.out_len < sizeof board.out) {
        board.out_end_us[board.out_len] = board.now_us;
        board.out[board.out_len++] = b;
    }
}

void harness_inputs(uint8_t estop, uint8_t limit)
{
    board.estop = estop;
    board.limit = limit;
}

uint64_t harness_now(void) { return board.now_us; }
uint32_t harness_resets(void) { return board.resets; }

/* The line's bytes and their times since the last call (at most `max`). */
uint32_t harness_out(uint8_t *buf, uint64_t *end_us, uint32_t max)
{
    uint32_t n = board.out_len < max ? board.out_len : max;
    memcpy(buf, board.out, n);
    memcpy(end_us, board.out_end_us, n * sizeof *end_us);
    board.out_len = 0;
    return n;
}

uint32_t harness_tx_dropped(void) { return serial_link_tx_dropped(); }

#endif

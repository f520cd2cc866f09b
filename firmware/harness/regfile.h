/* The simulated register file of a modelled board: one 32-bit cell per address the port
 * touches, created on first use with its reset value. Included by each harness/<port>_board.c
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

#endif

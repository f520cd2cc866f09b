/* 32-bit position counts from a hardware quadrature counter of 16 or 32 bits. */
#ifndef ECP210_ENCODER_H
#define ECP210_ENCODER_H

#include <stdint.h>

typedef struct {
    uint32_t last_raw; /* last counter value read */
    int32_t count;     /* extended position (counts) */
    uint32_t mask;     /* counter width: 0xFFFF or 0xFFFFFFFF */
} encoder_t;

/* Start at position 0 with the counter reading `raw`; `bits` is 16 or 32. */
void encoder_init(encoder_t *e, unsigned bits, uint32_t raw);

/* Fold a new counter reading in and return the position. The counter must be read at least
 * once per half its range of motion (32768 counts for 16 bits: > 14 cm at 226,637 counts/m,
 * several seconds of the fastest cart motion; the core reads it every service call). */
int32_t encoder_update(encoder_t *e, uint32_t raw);

/* Take the position now as 0 (the counter's last reading stays its reference): positions then
 * count from here. Call right after encoder_update. */
void encoder_zero(encoder_t *e);

#endif

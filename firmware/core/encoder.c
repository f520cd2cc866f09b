#include "encoder.h"

void encoder_init(encoder_t *e, unsigned bits, uint32_t raw)
{
    e->mask = bits >= 32 ? 0xFFFFFFFFu : (uint32_t)((1ul << bits) - 1u);
    e->last_raw = raw & e->mask;
    e->count = 0;
}

int32_t encoder_update(encoder_t *e, uint32_t raw)
{
    uint32_t mask = e->mask;
    uint32_t delta = (raw - e->last_raw) & mask;
    e->last_raw = raw & mask;
    if (delta > (mask >> 1)) { /* a step backwards: sign-extend from the counter's width */
        delta |= ~mask;
    }
    e->count = (int32_t)((uint32_t)e->count + delta);
    return e->count;
}

void encoder_zero(encoder_t *e)
{
    e->count = 0;
}

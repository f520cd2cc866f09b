/* The configuration a board build reports in INFO: the ECP-210's nominal scales
 * (docs/hardware.md, section 1.4) until the rig is calibrated, then the measured ones through
 * `make ... BOX_DEFS="-DBOX_COUNTS_PER_M=... -DBOX_NEWTONS_PER_COUNT=... -DBOX_FORCE_LIMIT=..."`. */
#ifndef ECP210_BOARD_CONFIG_H
#define ECP210_BOARD_CONFIG_H

#include "box.h"

#ifndef BOX_COUNTS_PER_M
#define BOX_COUNTS_PER_M 226637.0f /* ECP 210 manual; measure (docs/hardware.md, section 3) */
#endif
#ifndef BOX_NEWTONS_PER_COUNT
#define BOX_NEWTONS_PER_COUNT 1.602e-3f /* 10 V / 32768 x 5.25 N/V; measure (section 4) */
#endif
#ifndef BOX_FORCE_LIMIT
#define BOX_FORCE_LIMIT 5.0f /* N: a first-session limit; raise after bring-up */
#endif
#define BOX_DEFAULT_WATCHDOG_US 10000u

/* The clip in DAC counts, as docs/protocol.md section 2 rule 3 defines it: min(32767,
 * floor(force_limit / newtons_per_count x (1 + 2^-20))) in binary64 of the float32 values. */
#define BOX_CLIP_RATIO \
    ((double)BOX_FORCE_LIMIT / (double)BOX_NEWTONS_PER_COUNT * (1.0 + 1.0 / 1048576.0))
#define BOX_MAX_COUNTS ((int16_t)(BOX_CLIP_RATIO > 32767.0 ? 32767.0 : BOX_CLIP_RATIO))

/* A box_config_t initialiser for a board whose encoder counters have `bits` bits. */
#define BOARD_CONFIG(bits, box_name)                                                       \
    {                                                                                       \
        .counts_per_m1 = BOX_COUNTS_PER_M, .counts_per_m2 = BOX_COUNTS_PER_M,               \
        .newtons_per_count = BOX_NEWTONS_PER_COUNT, .force_limit = BOX_FORCE_LIMIT,         \
        .max_counts = BOX_MAX_COUNTS,                                                       \
        .watchdog_us = BOX_DEFAULT_WATCHDOG_US, .enc_bits = (bits), .name = box_name,        \
    }

#endif

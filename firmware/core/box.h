/* The box's state machine (docs/protocol.md, sections 2 and 7): session and its version,
 * enable, latch, watchdog, faults, command clipping, encoder latching, the stream timer of
 * version 2. Wire-independent: serial_link.c and can_link.c turn frames into these calls. */
#ifndef ECP210_BOX_H
#define ECP210_BOX_H

#include <stdbool.h>
#include <stdint.h>

#include "encoder.h"

#define BOX_PROTOCOL_VERSION 1u /* polled (v1): every wire */
#define BOX_PROTOCOL_STREAM 2u  /* v1 + box-timed streaming (v2): every wire */
#define BOX_PROTOCOL_ZERO 3u    /* v2 + ZERO and SCALES (v3): every wire */
#define BOX_STREAM_MIN_US 100u
#define BOX_STREAM_MAX_US 1000000u
#define BOX_NAME_LEN 16u
#define BOX_WATCHDOG_MAX_US 60000000u /* a HELLO asking for more gets this (reported in INFO) */
#define BOX_WATCHDOG_MIN_US 1000u     /* ... and one asking for less (not 0) gets this */

/* Status flags (docs/protocol.md, "Status flags"). */
enum {
    ST_ENABLED = 0x01,
    ST_WATCHDOG = 0x02,
    ST_LIMIT = 0x04,
    ST_SATURATED = 0x08,
    ST_ESTOP = 0x10,
    ST_FAULT = 0x20,
};

/* FAULT codes. */
enum { FAULT_VERSION = 1, FAULT_ESTOP = 2, FAULT_AMPLIFIER = 3, FAULT_LIMIT = 4,
       FAULT_ENCODER = 5, FAULT_OTHER = 255 };

/* What a board knows about itself; reported in INFO (a scale of 0 = not calibrated). */
typedef struct {
    float counts_per_m1;     /* encoder 1 counts per metre */
    float counts_per_m2;     /* encoder 2 counts per metre */
    float newtons_per_count; /* N per DAC count */
    float force_limit;       /* N: commands are clipped to this */
    int16_t max_counts;      /* the same limit in DAC counts */
    uint32_t watchdog_us;    /* default watchdog period */
    uint8_t enc_bits;        /* width of the hardware encoder counters: 16 or 32 */
    char name[BOX_NAME_LEN]; /* UTF-8, NUL padded */
} box_config_t;

/* One latched sample: what SAMPLE (and TICK) carries. */
typedef struct {
    uint16_t cmd_seq;
    uint32_t t_us;
    int32_t enc[2];
    uint8_t status;
} box_sample_t;

typedef struct {
    box_config_t cfg;
    float scales[2];      /* the encoder scales INFO reports: cfg's, or a SCALES's (v3) */
    bool session;         /* a HELLO with a supported version was received */
    uint16_t version;     /* the session's protocol version (1 without a session) */
    bool enabled;         /* a CMD with enable = 1 was obeyed since the last disable */
    bool saturated;       /* the last obeyed command was clipped */
    bool estop_was_open;  /* E-stop input at the previous service call (edge detection) */
    bool limit_was_active; /* limit input at the previous service call (edge detection) */
    uint8_t latched;      /* ST_WATCHDOG, or ST_FAULT with ST_ESTOP and/or ST_LIMIT; 0 = not
                             latched */
    int16_t dac;          /* held command (counts) */
    uint16_t cmd_seq;     /* seq of the last valid CMD */
    uint32_t last_cmd_us; /* time of the last valid CMD (or HELLO) */
    uint32_t watchdog_us; /* period in force */
    uint32_t trips;       /* watchdog trips since power-up */
    uint32_t commands;    /* valid CMDs within a session since power-up */
    uint32_t ignored;     /* valid CMDs outside a session, STREAMs outside a v2 session */
    uint32_t samples;     /* samples latched (POLLs answered) */
    uint32_t stream_us;   /* stream period in force (v2); 0 = not streaming */
    uint32_t next_us;     /* latch instant T_n of the next TICK (rig clock) */
    uint16_t tick_seq;    /* n of the next TICK, modulo 2^16 */
    uint32_t ticks;       /* TICKs latched since power-up */
    encoder_t enc[2];
} box_t;

/* Power-up: 0 N, disabled, no session, the default watchdog, encoders at 0. */
void box_init(box_t *b, const box_config_t *cfg);

/* The bit of FAULT code `code` (FAULT_ESTOP, FAULT_LIMIT) in box_service's answer. */
#define BOX_RAISED(code) (1u << (code))

/* Read the clock, encoders, E-stop and limit inputs, run the watchdog; call at >= 10 kHz and
 * before every received frame. An E-stop loop that opens or a limit input that becomes active
 * latches FAULT | ESTOP or FAULT | LIMIT (0 N, protocol section 2, rule 6). Returns
 * BOX_RAISED(code) for each fault latched by this call, or-ed (0 = none). */
uint8_t box_service(box_t *b);

/* A HELLO on a wire that serves versions 1 to `max_version` (BOX_PROTOCOL_ZERO on both
 * wires): stop the stream, disable, adopt `watchdog_us` (0 = the default; at least BOX_WATCHDOG_MIN_US, at most BOX_WATCHDOG_MAX_US), clear the latch. Returns
 * whether `version` is supported (it opens a session of that version; otherwise the session
 * ends). */
bool box_open(box_t *b, uint16_t version, uint16_t max_version, uint32_t watchdog_us);

/* Result of a STREAM frame. */
typedef enum { BOX_STREAM_OK, BOX_STREAM_IGNORED, BOX_STREAM_BAD_PERIOD } box_stream_t;

/* A valid STREAM(period_us) (protocol section 7, rule 8): outside a version 2 session ignored;
 * 0 stops the stream; a period from BOX_STREAM_MIN_US to BOX_STREAM_MAX_US (re)starts it, the
 * first latch one period from now, n = 0; any other period changes nothing. */
box_stream_t box_stream(box_t *b, uint32_t period_us);

/* The stream timer, called in every service pass after box_service: when the latch instant
 * T_n is due, latch encoders, status and cmd_seq into `s` with t_us = T_n, set `*seq` = n,
 * move the timer one period on and return true (one TICK per pass: a loop that fell behind
 * sends the overdue ones in the next passes, none skipped). Otherwise false. */
bool box_tick(box_t *b, uint16_t *seq, box_sample_t *s);

/* Result of a ZERO frame (the ZEROED result codes, protocol section 8). */
typedef enum { BOX_ZERO_DONE = 0, BOX_ZERO_ENABLED = 1, BOX_ZERO_IGNORED } box_zero_t;

/* A valid ZERO (protocol section 8): outside a version 3 session ignored; while the amplifier
 * is enabled (ST_ENABLED) refused; otherwise both encoders' counts now become their zero in
 * this one call (no sample sees one zeroed and not the other). `before` gets the positions
 * just before (the counts taken off when done). */
box_zero_t box_zero(box_t *b, int32_t before[2]);

/* Result of a SCALES frame (protocol section 8). */
typedef enum { BOX_SCALES_DONE, BOX_SCALES_IGNORED, BOX_SCALES_REFUSED } box_scales_t;

/* A valid SCALES (protocol section 8): outside a version 3 session ignored; a value that is
 * neither 0 nor 1e3 to 1e9 counts/m (NaN, infinite, negative) refuses both; otherwise both
 * become the scales INFO reports, until power-up (cfg's again then). */
box_scales_t box_scales(box_t *b, float counts_per_m1, float counts_per_m2);

/* A valid CMD (ignored outside a session). */
void box_command(box_t *b, uint16_t seq, int16_t counts, bool enable);

/* Latch encoders, clock and status now (the answer to POLL). */
void box_sample(box_t *b, box_sample_t *s);

/* Status flags now (ST_*): what a SAMPLE, TICK or HEARTBEAT carries. */
uint8_t box_status(const box_t *b);

#endif

#include "serial_link.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"
#include "fw.h"
#include "hal.h"
#include "wire.h"

enum { T_HELLO = 0x01, T_CMD = 0x02, T_POLL = 0x03, T_STREAM = 0x04, T_ZERO = 0x05,
       T_SCALES = 0x06, T_INFO = 0x81, T_SAMPLE = 0x82, T_FAULT = 0x83, T_TICK = 0x84, T_ZEROED = 0x85 };
#define DETAIL_LEN 32u
#define BODY_MAX (1u + 38u + 2u) /* the longest frame: INFO */

static uint32_t tx_dropped;  /* frames that did not fit the transmit queue */
static uint32_t tx_reported; /* tx_dropped when the last overflow FAULT went out */

/* type | payload, then CRC, COBS, delimiters; one hal_serial_write per frame. */
static void send(uint8_t *body, size_t len)
{
    uint8_t wire[BODY_MAX + 2u + 3u];
    uint16_t crc = crc16(body, len);
    put_u16(body + len, crc);
    wire[0] = 0; /* a leading delimiter resynchronises the host at once */
    size_t n = cobs_encode(body, len + 2u, wire + 1);
    wire[1 + n] = 0;
    if (!hal_serial_write(wire, n + 2u)) {
        tx_dropped++; /* whole frames only: the host sees a lost sample, never a torn frame */
    }
}

static void send_info(const box_t *b)
{
    uint8_t f[BODY_MAX];
    f[0] = T_INFO;
    put_u16(f + 1, b->version);
    put_f32(f + 3, b->scales[0]);
    put_f32(f + 7, b->scales[1]);
    put_f32(f + 11, b->cfg.newtons_per_count);
    put_f32(f + 15, b->cfg.force_limit);
    put_u32(f + 19, b->watchdog_us);
    memcpy(f + 23, b->cfg.name, BOX_NAME_LEN);
    send(f, 39);
}

/* SAMPLE or TICK: the same layout. */
static void send_latched(uint8_t type, uint16_t seq, const box_sample_t *smp)
{
    uint8_t f[1u + 17u + 2u];
    f[0] = type;
    put_u16(f + 1, seq);
    put_u16(f + 3, smp->cmd_seq);
    put_u32(f + 5, smp->t_us);
    put_u32(f + 9, (uint32_t)smp->enc[0]);
    put_u32(f + 13, (uint32_t)smp->enc[1]);
    f[17] = smp->status;
    send(f, 18);
}

void serial_link_send_sample(uint16_t seq, const box_sample_t *smp)
{
    send_latched(T_SAMPLE, seq, smp);
}

void serial_link_send_tick(uint16_t seq, const box_sample_t *smp)
{
    send_latched(T_TICK, seq, smp);
}

/* ZEROED (v3): the ZERO's seq, the result, the positions just before. */
static void send_zeroed(uint16_t seq, box_zero_t result, const int32_t before[2])
{
    uint8_t f[1u + 11u + 2u];
    f[0] = T_ZEROED;
    put_u16(f + 1, seq);
    f[3] = (uint8_t)result;
    put_u32(f + 4, (uint32_t)before[0]);
    put_u32(f + 8, (uint32_t)before[1]);
    send(f, 12);
}

void serial_link_send_fault(uint8_t code, const char *detail)
{
    uint8_t f[2u + DETAIL_LEN + 2u];
    size_t n = strlen(detail);
    n = n > DETAIL_LEN ? DETAIL_LEN : n;
    f[0] = T_FAULT;
    f[1] = code;
    memcpy(f + 2, detail, n);
    send(f, 2u + n);
}

/* FAULT(code) with the text `head` `value` `tail` (cut at 32 bytes like every detail). */
static void send_number_fault(uint8_t code, const char *head, uint32_t value, const char *tail)
{
    char text[DETAIL_LEN + 1u];
    char digits[10];
    size_t n = 0, k = 0;
    while (*head && n < DETAIL_LEN) {
        text[n++] = *head++;
    }
    do {
        digits[k++] = (char)('0' + value % 10u);
        value /= 10u;
    } while (value);
    while (k && n < DETAIL_LEN) {
        text[n++] = digits[--k];
    }
    while (*tail && n < DETAIL_LEN) {
        text[n++] = *tail++;
    }
    text[n] = 0;
    serial_link_send_fault(code, text);
}

/* A frame with a valid CRC; returns whether its type and layout were valid for the rig. */
static bool serve(box_t *b, const uint8_t *f, size_t len)
{
    const uint8_t *p = f + 1;
    size_t n = len - 1u;
    switch (f[0]) {
    case T_HELLO:
        if (n != 6u) {
            return false;
        }
        uint16_t version = get_u16(p);
        if (!box_open(b, version, BOX_PROTOCOL_ZERO, get_u32(p + 2))) {
            send_number_fault(FAULT_VERSION, "version ", version, " refused; rig 1/2/3");
        }
        send_info(b);
        return true;
    case T_CMD:
        if (n != 5u || (p[4] & ~1u)) {
            return false;
        }
        box_command(b, get_u16(p), (int16_t)get_u16(p + 2), p[4] & 1u);
        return true;
    case T_POLL:
        if (n != 2u) {
            return false;
        }
        box_sample_t smp;
        box_sample(b, &smp);
        serial_link_send_sample(get_u16(p), &smp);
        return true;
    case T_STREAM:
        if (n != 4u) {
            return false;
        }
        uint32_t period = get_u32(p);
        if (box_stream(b, period) == BOX_STREAM_BAD_PERIOD) {
            send_number_fault(FAULT_OTHER, "stream period ", period, " us unsupported");
        }
        return true;
    case T_ZERO:
        if (n != 2u) {
            return false;
        }
        int32_t before[2];
        box_zero_t zeroed = box_zero(b, before);
        if (zeroed != BOX_ZERO_IGNORED) {
            send_zeroed(get_u16(p), zeroed, before);
        }
        return true;
    case T_SCALES:
        if (n != 8u) {
            return false;
        }
        box_scales_t scales = box_scales(b, get_f32(p), get_f32(p + 4));
        if (scales == BOX_SCALES_REFUSED) {
            serial_link_send_fault(FAULT_OTHER, "scales refused");
        }
        if (scales != BOX_SCALES_IGNORED) {
            send_info(b);
        }
        return true;
    default:
        return port_serial_frame(f[0], p, n);
    }
}

__attribute__((weak)) bool port_serial_frame(uint8_t type, const uint8_t *payload, size_t len)
{
    (void)type;
    (void)payload;
    (void)len;
    return false;
}

/* Whether a frame that decoded is one of the rig -> host types (counted, then ignored). */
static bool to_host(const uint8_t *f, size_t len)
{
    size_t n = len - 1u;
    return (f[0] == T_INFO && n == 38u) || ((f[0] == T_SAMPLE || f[0] == T_TICK) && n == 17u)
           || (f[0] == T_FAULT && n >= 1u && n <= 1u + DETAIL_LEN)
           || (f[0] == T_ZEROED && n == 11u);
}

static void frame_end(serial_link_t *s, box_t *b)
{
    uint8_t body[SERIAL_MAX_FRAME];
    size_t len = 0;
    if (s->overlong || !cobs_decode(s->buf, s->len, body, &len) || len < 3u) {
        s->bad_frames++;
    } else if (crc16(body, len - 2u) != get_u16(body + len - 2u)) {
        s->crc_errors++;
    } else if (to_host(body, len - 2u)) {
        s->frames++;
        s->bad_frames++;
    } else {
        fw_service(); /* the watchdog sees the time the frame arrived before the frame */
        if (serve(b, body, len - 2u)) {
            s->frames++;
        } else {
            s->bad_frames++;
        }
    }
    s->len = 0;
    s->overlong = false;
}

uint32_t serial_link_tx_dropped(void)
{
    return tx_dropped;
}

void serial_link_report(void)
{
    uint32_t dropped = tx_dropped;
    if (dropped != tx_reported) {
        send_number_fault(FAULT_OTHER, "tx overflow: ", dropped, " frames lost");
        if (tx_dropped == dropped) { /* it went out */
            tx_reported = dropped;
        } else { /* it did not fit: tried again at the next pass, and not a lost frame of N */
            tx_dropped = dropped;
        }
    }
}

void serial_link_init(serial_link_t *s)
{
    tx_dropped = 0;
    tx_reported = 0;
    s->len = 0;
    s->overlong = false;
    s->frames = 0;
    s->crc_errors = 0;
    s->bad_frames = 0;
}

void serial_link_rx(serial_link_t *s, box_t *b, const uint8_t *data, size_t len)
{
    for (size_t i = 0; i < len; i++) {
        uint8_t c = data[i];
        if (c == 0) {
            if (s->len || s->overlong) {
                frame_end(s, b);
            }
        } else if (s->len < SERIAL_MAX_FRAME) {
            s->buf[s->len++] = c;
        } else {
            s->overlong = true;
        }
    }
}

/* The serial wire (docs/protocol.md, sections 3 and 7): COBS + CRC-16 frames to box calls and
 * back; versions 1 to 3 (STREAM in, TICK out; ZERO in, ZEROED out; SCALES in, INFO out). */
#ifndef ECP210_SERIAL_LINK_H
#define ECP210_SERIAL_LINK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "box.h"

#define SERIAL_MAX_FRAME 64u /* longest encoded frame without its delimiter */

typedef struct {
    uint8_t buf[SERIAL_MAX_FRAME];
    size_t len;
    bool overlong; /* more than SERIAL_MAX_FRAME bytes since the last delimiter: garbage */
    uint32_t frames;     /* frames with a valid CRC and layout (any type the box knows) */
    uint32_t crc_errors; /* frames whose CRC did not match */
    uint32_t bad_frames; /* overlong, bad COBS, too short, unknown type, wrong length or flags,
                            or a rig -> host frame sent to the rig */
} serial_link_t;

void serial_link_init(serial_link_t *s);

/* Received bytes: every complete frame is served (box_service first, then the frame). */
void serial_link_rx(serial_link_t *s, box_t *b, const uint8_t *data, size_t len);

/* Send SAMPLE (seq = the POLL's). */
void serial_link_send_sample(uint16_t seq, const box_sample_t *smp);

/* Send TICK (v2; seq = the box's sample counter, smp->t_us = the latch instant T_n). */
void serial_link_send_tick(uint16_t seq, const box_sample_t *smp);

/* A valid frame of a type the protocol does not define, offered to the port (a test build's
 * debug frames, firmware/README.md); returns whether the port took it. The core's weak
 * default takes none. */
bool port_serial_frame(uint8_t type, const uint8_t *payload, size_t len);

/* Frames that did not fit the transmit queue since serial_link_init (each dropped whole). */
uint32_t serial_link_tx_dropped(void);

/* Once per service pass: frames dropped since the last report -> one FAULT(255, "tx overflow:
 * N frames lost"), N the count since power-up (it goes out once the queue has room). */
void serial_link_report(void);

/* Send FAULT(code) with up to 32 bytes of detail text. */
void serial_link_send_fault(uint8_t code, const char *detail);

#endif

/* The CAN wire (docs/protocol.md, sections 4 and 7, drivers/ecp210.dbc): frames to box calls
 * and back, protocol versions 1 to 3 (STREAM, TICK + TICK_STATUS; ZERO, ZEROED, SCALES), the
 * box's HEARTBEAT.
 * Every id is the base id plus the message's offset below (the DBC's order). */
#ifndef ECP210_CAN_LINK_H
#define ECP210_CAN_LINK_H

#include <stdbool.h>
#include <stdint.h>

#include "box.h"

/* Default base id: the DBC's BaseId, inside the range 0x101-0x180 that CANopen (CiA 301) leaves
 * unused. A build may define another (-DBOX_CAN_BASE_ID=0x300); a port may set one at run time
 * (DIP switches, flash) with can_link_set_base before it serves the bus. */
#ifndef BOX_CAN_BASE_ID
#define BOX_CAN_BASE_ID 0x110u
#endif

/* Offsets from the base id. */
enum { CAN_FAULT = 0, CAN_CMD, CAN_POLL, CAN_SAMPLE, CAN_STATUS, CAN_TICK, CAN_TICK_STATUS,
       CAN_STREAM, CAN_HEARTBEAT, CAN_HELLO, CAN_INFO, CAN_INFO_ENC, CAN_INFO_DAC,
       CAN_INFO_NAME, CAN_ZERO, CAN_ZEROED, CAN_SCALES, CAN_IDS };

/* HEARTBEAT period (µs): the DBC's GenMsgCycleTime of HEARTBEAT (100 ms). */
#define CAN_HEARTBEAT_US 100000u

/* Move every id to `base`; false (and nothing changes) unless base + CAN_IDS - 1 <= 0x7FF. */
bool can_link_set_base(uint16_t base);

/* The base id in force. */
uint16_t can_link_base(void);

/* Power-up of the wire: the HEARTBEAT timer due now, its counter at 0. */
void can_link_init(void);

/* The HEARTBEAT timer, called in every service pass: when its instant is due (wrap-safe, like
 * the stream timer), one HEARTBEAT of `b`'s state stamped with that instant; the timer moves to
 * the first instant of its grid after now (a late pass sends one, none is caught up). */
void can_link_service(const box_t *b);

/* One received frame; ids that are not ours and wrong lengths are ignored. */
void can_link_rx(box_t *b, uint16_t id, const uint8_t *data, uint8_t dlc);

/* SAMPLE then STATUS answering the POLL `seq`. */
void can_link_send_sample(uint16_t seq, const box_sample_t *smp);

/* TICK then TICK_STATUS: the stream's sample `seq` (protocol section 7, the CAN wire). */
void can_link_send_tick(uint16_t seq, const box_sample_t *smp);

/* FAULT(code, info). */
void can_link_send_fault(uint8_t code, uint32_t info);

#endif

/* The reference firmware of the ecp210 interface box: one box, served on the wires a port
 * enables. A port calls fw_init once, then fw_service at >= 10 kHz and fw_serial_rx /
 * fw_can_rx with whatever arrived. */
#ifndef ECP210_FW_H
#define ECP210_FW_H

#include <stddef.h>
#include <stdint.h>

#include "box.h"
#include "serial_link.h"

enum { FW_WIRE_SERIAL = 1, FW_WIRE_CAN = 2 };

/* Power-up: the box (0 N, enable low), a FAULT(255, "watchdog reset") on every wire when the
 * hardware watchdog caused the reset, then the hardware watchdog started. */
void fw_init(const box_config_t *cfg, unsigned wires);

/* Clock, encoders, E-stop, limit and watchdog; a fault latched here is reported on every
 * wire; then the stream timer (v2): a TICK when its latch instant is due; then, on the CAN
 * wire, the HEARTBEAT timer (every CAN_HEARTBEAT_US from fw_init); a serial transmit overflow
 * reported; last the hardware watchdog reloaded (a completed pass). */
void fw_service(void);

void fw_serial_rx(const uint8_t *data, size_t len);

void fw_can_rx(uint16_t id, const uint8_t *data, uint8_t dlc);

/* The box's state and the serial link's counters (read-only; for a port's diagnostics and the
 * host tests). */
const box_t *fw_box(void);
const serial_link_t *fw_serial(void);

/* The wires fw_init was given. */
unsigned fw_wires(void);

#endif

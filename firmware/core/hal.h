/* Hardware abstraction of the interface box: what a board port implements for the core.
 *
 * Every function is called from the core's context only (main loop), never from an interrupt.
 * Units: time in microseconds (free running, wraps at 2^32), forces in DAC counts. */
#ifndef ECP210_HAL_H
#define ECP210_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Free-running microsecond clock (wraps at 2^32). */
uint32_t hal_now_us(void);

/* Raw counter of encoder `channel` (0 = cart 1, 1 = cart 2): a hardware quadrature counter of
 * FW_CONFIG.enc_bits bits (16 or 32), counting up towards +x (docs/hardware.md, section 2). */
uint32_t hal_encoder_raw(unsigned channel);

/* Write the DAC: the amplifier's command in counts (0 = 0 N). */
void hal_dac_write(int16_t counts);

/* Amplifier enable output (false: amplifier disabled). */
void hal_amp_enable(bool on);

/* Emergency-stop loop open (true = pressed / broken). */
bool hal_estop_open(void);

/* A travel limit switch is active (false when the box has none). */
bool hal_limit_active(void);

/* Queue one whole frame's bytes on the serial line: true when all of them were queued, false
 * (and none queued) when they do not fit the transmit queue. */
bool hal_serial_write(const uint8_t *data, size_t len);

/* The independent hardware watchdog (docs/protocol.md, section 2, rule 7): start it with a
 * period of HAL_WATCHDOG_US nominal (from then on only a reset stops it). */
#define HAL_WATCHDOG_US 5000u
void hal_watchdog_start(void);

/* Reload it: once per completed service pass of the main loop. */
void hal_watchdog_kick(void);

/* Whether the last reset was the hardware watchdog's (asked once, at start-up). */
bool hal_watchdog_reset(void);

/* Queue one classical CAN frame with an 11-bit identifier. */
void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc);

#endif

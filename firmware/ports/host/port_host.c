/* Host port: the core built as a shared library for Linux. The HAL is a plain struct the
 * caller (Python through ctypes, drivers/box/cfirmware.py) fills with the plant's encoder counts,
 * the clock and the E-stop input before each call, and drains of the bytes/frames sent. */
#include <string.h>

#include "fw.h"
#include "hal.h"

#define TX_MAX 8192u
#define CAN_MAX 64u

typedef struct {
    uint8_t id_lo, id_hi, dlc, pad;
    uint8_t data[8];
} host_can_frame_t;

/* Inputs first (set by the caller), then outputs (read by the caller). */
typedef struct {
    uint32_t now_us;
    uint32_t enc_raw[2];
    uint32_t tx_room; /* bytes the serial transmit queue can take (the caller's line; each
                         frame hal_serial_write takes comes off it) */
    uint8_t estop_open;
    uint8_t limit;
    int16_t dac;
    uint8_t amp_enabled;
    uint8_t pad[3];
    uint32_t tx_len;
    uint32_t can_len;
    uint32_t overflow; /* frames lost because the caller did not drain */
    uint8_t tx[TX_MAX];
    host_can_frame_t can[CAN_MAX];
    uint32_t watchdog_resets; /* resets by the modelled hardware watchdog (host_hardware) */
} host_io_t;

host_io_t host_io;

/* A snapshot of the box for the caller. */
typedef struct {
    uint8_t session, enabled, saturated, latched;
    int16_t dac;
    uint16_t cmd_seq;
    uint32_t watchdog_us, last_cmd_us, trips, commands, ignored, samples;
    uint32_t frames, crc_errors, bad_frames;
    int32_t enc[2];
    uint16_t version, tick_seq;
    uint32_t stream_us, next_us, ticks;
    uint32_t tx_dropped;
} host_state_t;

uint32_t hal_now_us(void) { return host_io.now_us; }

uint32_t hal_encoder_raw(unsigned channel) { return host_io.enc_raw[channel & 1u]; }

void hal_dac_write(int16_t counts) { host_io.dac = counts; }

void hal_amp_enable(bool on) { host_io.amp_enabled = on; }

bool hal_estop_open(void) { return host_io.estop_open != 0; }

bool hal_limit_active(void) { return host_io.limit != 0; }

bool hal_serial_write(const uint8_t *data, size_t len)
{
    if (len > host_io.tx_room) {
        return false; /* the transmit queue is full: the core counts and reports the frame */
    }
    if (host_io.tx_len + len > TX_MAX) {
        host_io.overflow++;
        return false;
    }
    memcpy(host_io.tx + host_io.tx_len, data, len);
    host_io.tx_len += (uint32_t)len;
    host_io.tx_room -= (uint32_t)len;
    return true;
}

/* The hardware watchdog, modelled: a counter on its own clock (the caller's time steps) that
 * only hal_watchdog_kick reloads. */
static struct {
    bool running, fired;
    uint32_t kick_us;
} wdg;

void hal_watchdog_start(void)
{
    wdg.running = true;
    wdg.kick_us = host_io.now_us;
}

void hal_watchdog_kick(void) { wdg.kick_us = host_io.now_us; }

bool hal_watchdog_reset(void)
{
    bool fired = wdg.fired;
    wdg.fired = false;
    return fired;
}

/* The independent hardware at the caller's time now, whether or not the main loop runs: past
 * HAL_WATCHDOG_US since the last reload the watchdog resets the box -- the enable pin low and
 * the DAC at the zero code, then the firmware starts again (fw_init reports the reset).
 * Returns whether it fired. */
bool host_hardware(void)
{
    if (!wdg.running || (int32_t)(host_io.now_us - wdg.kick_us) <= (int32_t)HAL_WATCHDOG_US) {
        return false;
    }
    host_io.amp_enabled = 0;
    host_io.dac = 0;
    host_io.watchdog_resets++;
    wdg.running = false;
    wdg.fired = true;
    box_config_t cfg = fw_box()->cfg;
    fw_init(&cfg, fw_wires());
    return true;
}

/* Power-up of the host port: a cold start (not a watchdog reset), then fw_init. */
void host_power_up(const box_config_t *cfg, unsigned wires)
{
    wdg.running = false;
    wdg.fired = false;
    fw_init(cfg, wires);
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    if (host_io.can_len >= CAN_MAX) {
        host_io.overflow++;
        return;
    }
    host_can_frame_t *f = &host_io.can[host_io.can_len++];
    f->id_lo = (uint8_t)id;
    f->id_hi = (uint8_t)(id >> 8);
    f->dlc = dlc;
    memcpy(f->data, data, dlc);
}

void host_state(host_state_t *out)
{
    const box_t *b = fw_box();
    out->session = b->session;
    out->enabled = b->enabled;
    out->saturated = b->saturated;
    out->latched = b->latched;
    out->dac = b->dac;
    out->cmd_seq = b->cmd_seq;
    out->watchdog_us = b->watchdog_us;
    out->last_cmd_us = b->last_cmd_us;
    out->trips = b->trips;
    out->commands = b->commands;
    out->ignored = b->ignored;
    out->samples = b->samples;
    out->frames = fw_serial()->frames;
    out->crc_errors = fw_serial()->crc_errors;
    out->bad_frames = fw_serial()->bad_frames;
    out->enc[0] = b->enc[0].count;
    out->enc[1] = b->enc[1].count;
    out->version = b->version;
    out->tick_seq = b->tick_seq;
    out->stream_us = b->stream_us;
    out->next_us = b->next_us;
    out->ticks = b->ticks;
    out->tx_dropped = serial_link_tx_dropped();
}

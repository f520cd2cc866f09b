#include "can_link.h"

#include <string.h>

#include "crc16.h"
#include "fw.h"
#include "hal.h"
#include "wire.h"

static uint16_t base_id = BOX_CAN_BASE_ID;
static uint32_t heartbeat_due_us; /* instant of the next HEARTBEAT (rig clock, wraps at 2^32) */
static uint8_t heartbeat_counter; /* its Counter, +1 per HEARTBEAT, modulo 2^8 */

bool can_link_set_base(uint16_t base)
{
    if ((uint32_t)base + CAN_IDS - 1u > 0x7FFu) {
        return false;
    }
    base_id = base;
    return true;
}

uint16_t can_link_base(void)
{
    return base_id;
}

static void send(unsigned offset, const uint8_t *data, uint8_t dlc)
{
    hal_can_write((uint16_t)(base_id + offset), data, dlc);
}

/* A sample as the pair at `offset` (SAMPLE + STATUS or TICK + TICK_STATUS). */
static void send_pair(unsigned offset, uint16_t seq, const box_sample_t *smp)
{
    uint8_t both[16];
    uint8_t *sample = both, *status = both + 8;
    sample[0] = (uint8_t)seq;
    sample[1] = smp->status & 0x3Fu;
    put_u24(sample + 2, (uint32_t)smp->enc[0]);
    put_u24(sample + 5, (uint32_t)smp->enc[1]);
    put_u16(status, seq);
    put_u16(status + 2, smp->cmd_seq);
    put_u24(status + 4, smp->t_us);
    status[7] = (uint8_t)crc16(both, 15);
    send(offset, sample, 8);
    send(offset + 1u, status, 8);
}

void can_link_send_sample(uint16_t seq, const box_sample_t *smp)
{
    send_pair(CAN_SAMPLE, seq, smp);
}

void can_link_send_tick(uint16_t seq, const box_sample_t *smp)
{
    send_pair(CAN_TICK, seq, smp);
}

void can_link_send_fault(uint8_t code, uint32_t info)
{
    uint8_t f[5];
    f[0] = code;
    put_u32(f + 1, info);
    send(CAN_FAULT, f, 5);
}

void can_link_init(void)
{
    heartbeat_due_us = hal_now_us();
    heartbeat_counter = 0;
}

void can_link_service(const box_t *b)
{
    uint32_t now = hal_now_us();
    uint32_t due = heartbeat_due_us;
    /* signed: due once the clock has reached the instant (wrap-safe, as the stream timer) */
    if ((int32_t)(now - due) < 0) {
        return;
    }
    heartbeat_due_us = due + CAN_HEARTBEAT_US * ((now - due) / CAN_HEARTBEAT_US + 1u);
    uint8_t f[8];
    f[0] = b->session ? (uint8_t)b->version : 0u;
    f[1] = (uint8_t)((box_status(b) & 0x3Fu) | (b->stream_us ? 0x80u : 0u));
    put_u16(f + 2, b->cmd_seq);
    put_u24(f + 4, due);
    f[7] = heartbeat_counter++;
    send(CAN_HEARTBEAT, f, 8);
}

/* ZEROED (v3): the low byte of the ZERO's Seq, the result, the positions just before. */
static void send_zeroed(uint8_t seq8, box_zero_t result, const int32_t before[2])
{
    uint8_t f[8];
    f[0] = seq8;
    f[1] = (uint8_t)result;
    put_u24(f + 2, (uint32_t)before[0]);
    put_u24(f + 5, (uint32_t)before[1]);
    send(CAN_ZEROED, f, 8);
}

static void send_info(const box_t *b)
{
    uint8_t f[8];
    put_u16(f, b->version);
    put_u32(f + 2, b->watchdog_us);
    send(CAN_INFO, f, 6);
    put_f32(f, b->scales[0]);
    put_f32(f + 4, b->scales[1]);
    send(CAN_INFO_ENC, f, 8);
    put_f32(f, b->cfg.newtons_per_count);
    put_f32(f + 4, b->cfg.force_limit);
    send(CAN_INFO_DAC, f, 8);
    memcpy(f, b->cfg.name, 8);
    send(CAN_INFO_NAME, f, 8);
}

void can_link_rx(box_t *b, uint16_t id, const uint8_t *data, uint8_t dlc)
{
    if (id < base_id || id >= base_id + CAN_IDS) {
        return; /* not ours */
    }
    switch (id - base_id) {
    case CAN_POLL:
        if (dlc == 2u) {
            box_sample_t smp;
            fw_service();
            box_sample(b, &smp);
            can_link_send_sample(get_u16(data), &smp);
        }
        break;
    case CAN_CMD:
        /* flag bits 1-7 reserved: a CMD setting one is invalid, as on serial */
        if (dlc == 6u && data[5] == (uint8_t)crc16(data, 5) && !(data[4] & ~1u)) {
            fw_service();
            box_command(b, get_u16(data), (int16_t)get_u16(data + 2), data[4] & 1u);
        }
        break;
    case CAN_HELLO:
        if (dlc == 6u) {
            fw_service();
            if (!box_open(b, get_u16(data), BOX_PROTOCOL_ZERO, get_u32(data + 2))) {
                can_link_send_fault(FAULT_VERSION, BOX_PROTOCOL_ZERO);
            }
            send_info(b);
        }
        break;
    case CAN_STREAM:
        if (dlc == 4u) {
            uint32_t period = get_u32(data);
            fw_service();
            if (box_stream(b, period) == BOX_STREAM_BAD_PERIOD) {
                can_link_send_fault(FAULT_OTHER, period);
            }
        }
        break;
    case CAN_ZERO:
        if (dlc == 3u && data[2] == (uint8_t)crc16(data, 2)) {
            int32_t before[2];
            fw_service();
            box_zero_t zeroed = box_zero(b, before);
            if (zeroed != BOX_ZERO_IGNORED) {
                send_zeroed(data[0], zeroed, before);
            }
        }
        break;
    case CAN_SCALES:
        if (dlc == 8u) {
            fw_service();
            box_scales_t scales = box_scales(b, get_f32(data), get_f32(data + 4));
            if (scales == BOX_SCALES_REFUSED) {
                can_link_send_fault(FAULT_OTHER, 0);
            }
            if (scales != BOX_SCALES_IGNORED) {
                send_info(b);
            }
        }
        break;
    default:
        break; /* not ours, or a rig-to-host message */
    }
}

#include "fw.h"

#include "can_link.h"
#include "hal.h"
#include "serial_link.h"

static box_t box;
static serial_link_t serial;
static unsigned wires;

/* One FAULT frame of the box's own on every wire it serves (on CAN, Info = 0). */
static void send_fault(uint8_t code, const char *detail)
{
    if (wires & FW_WIRE_SERIAL) {
        serial_link_send_fault(code, detail);
    }
    if (wires & FW_WIRE_CAN) {
        can_link_send_fault(code, 0);
    }
}

void fw_init(const box_config_t *cfg, unsigned wire_mask)
{
    wires = wire_mask;
    serial_link_init(&serial);
    box_init(&box, cfg); /* 0 N and the enable low first */
    can_link_init();
    if (hal_watchdog_reset()) { /* the main loop had stopped: say why the samples did */
        send_fault(FAULT_OTHER, "watchdog reset");
    }
    hal_watchdog_start();
}

void fw_service(void)
{
    uint8_t raised = box_service(&box);
    if (raised & BOX_RAISED(FAULT_ESTOP)) {
        send_fault(FAULT_ESTOP, "emergency stop pressed");
    }
    if (raised & BOX_RAISED(FAULT_LIMIT)) {
        send_fault(FAULT_LIMIT, "limit switch active");
    }
    uint16_t seq;
    box_sample_t smp;
    if (box_tick(&box, &seq, &smp)) { /* the v2 stream timer: its TICK on every wire */
        if (wires & FW_WIRE_SERIAL) {
            serial_link_send_tick(seq, &smp);
        }
        if (wires & FW_WIRE_CAN) {
            can_link_send_tick(seq, &smp);
        }
    }
    if (wires & FW_WIRE_CAN) {
        can_link_service(&box); /* the HEARTBEAT timer */
    }
    if (wires & FW_WIRE_SERIAL) {
        serial_link_report(); /* a full transmit queue: counted, then reported */
    }
    hal_watchdog_kick(); /* a completed pass */
}

void fw_serial_rx(const uint8_t *data, size_t len)
{
    serial_link_rx(&serial, &box, data, len);
}

void fw_can_rx(uint16_t id, const uint8_t *data, uint8_t dlc)
{
    can_link_rx(&box, id, data, dlc);
}

const box_t *fw_box(void)
{
    return &box;
}

unsigned fw_wires(void)
{
    return wires;
}

const serial_link_t *fw_serial(void)
{
    return &serial;
}

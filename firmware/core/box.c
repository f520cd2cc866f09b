#include "box.h"

#include "hal.h"

static void apply(const box_t *b)
{
    bool on = b->enabled && !b->latched;
    hal_dac_write(on ? b->dac : 0);
    hal_amp_enable(on);
}

/* A fault of the rig's own (`cause` = ST_ESTOP or ST_LIMIT): 0 N, latched; it replaces a
 * WATCHDOG latch and joins another fault's. */
static void latch_fault(box_t *b, uint8_t cause)
{
    b->latched = (uint8_t)((b->latched & ~ST_WATCHDOG) | ST_FAULT | cause);
    b->dac = 0;
}

/* The causes still present latch again at once (protocol section 2, rule 6). */
static void latch_present_causes(box_t *b)
{
    if (b->estop_was_open) {
        latch_fault(b, ST_ESTOP);
    }
    if (b->limit_was_active) {
        latch_fault(b, ST_LIMIT);
    }
}

static void disable(box_t *b)
{
    b->enabled = false;
    b->latched = 0;
    b->dac = 0;
    b->saturated = false;
    latch_present_causes(b); /* re-armed only once the cause is gone (section 2, rule 6) */
}

void box_init(box_t *b, const box_config_t *cfg)
{
    b->cfg = *cfg;
    b->scales[0] = cfg->counts_per_m1;
    b->scales[1] = cfg->counts_per_m2;
    b->session = false;
    b->version = BOX_PROTOCOL_VERSION;
    b->stream_us = 0;
    b->next_us = 0;
    b->tick_seq = 0;
    b->ticks = 0;
    b->estop_was_open = false;
    b->limit_was_active = false;
    b->watchdog_us = cfg->watchdog_us;
    b->cmd_seq = 0;
    b->last_cmd_us = hal_now_us();
    b->trips = 0;
    b->commands = 0;
    b->ignored = 0;
    b->samples = 0;
    for (unsigned ch = 0; ch < 2; ch++) {
        encoder_init(&b->enc[ch], cfg->enc_bits, hal_encoder_raw(ch));
    }
    disable(b);
    apply(b);
}

uint8_t box_service(box_t *b)
{
    uint8_t raised = 0;
    uint32_t now = hal_now_us();
    bool estop = hal_estop_open();
    bool limit = hal_limit_active();
    for (unsigned ch = 0; ch < 2; ch++) {
        encoder_update(&b->enc[ch], hal_encoder_raw(ch));
    }
    if (estop && !b->estop_was_open) {
        latch_fault(b, ST_ESTOP);
        raised |= BOX_RAISED(FAULT_ESTOP);
    }
    if (limit && !b->limit_was_active) {
        latch_fault(b, ST_LIMIT);
        raised |= BOX_RAISED(FAULT_LIMIT);
    }
    b->estop_was_open = estop;
    b->limit_was_active = limit;
    /* signed: a clock read that lags the last command's stamp is not a timeout */
    if (b->enabled && !b->latched
        && (int32_t)(now - b->last_cmd_us) > (int32_t)b->watchdog_us) {
        b->latched = ST_WATCHDOG;
        b->dac = 0;
        b->trips++;
    }
    apply(b);
    return raised;
}

bool box_open(box_t *b, uint16_t version, uint16_t max_version, uint32_t watchdog_us)
{
    b->session = version >= BOX_PROTOCOL_VERSION && version <= max_version;
    b->version = b->session ? version : (uint16_t)BOX_PROTOCOL_VERSION;
    b->stream_us = 0; /* every HELLO stops the stream (section 7, rule 9) */
    if (!watchdog_us) {
        b->watchdog_us = b->cfg.watchdog_us;
    } else if (watchdog_us < BOX_WATCHDOG_MIN_US) {
        b->watchdog_us = BOX_WATCHDOG_MIN_US;
    } else {
        b->watchdog_us = watchdog_us > BOX_WATCHDOG_MAX_US ? BOX_WATCHDOG_MAX_US : watchdog_us;
    }
    b->cmd_seq = 0;
    b->last_cmd_us = hal_now_us();
    disable(b);
    apply(b);
    return b->session;
}

box_stream_t box_stream(box_t *b, uint32_t period_us)
{
    if (!b->session || b->version < BOX_PROTOCOL_STREAM) {
        b->ignored++;
        return BOX_STREAM_IGNORED;
    }
    if (period_us && (period_us < BOX_STREAM_MIN_US || period_us > BOX_STREAM_MAX_US)) {
        return BOX_STREAM_BAD_PERIOD;
    }
    b->stream_us = period_us;
    b->next_us = hal_now_us() + period_us;
    b->tick_seq = 0;
    return BOX_STREAM_OK;
}

box_zero_t box_zero(box_t *b, int32_t before[2])
{
    if (!b->session || b->version < BOX_PROTOCOL_ZERO) {
        b->ignored++;
        return BOX_ZERO_IGNORED;
    }
    for (unsigned ch = 0; ch < 2; ch++) {
        before[ch] = encoder_update(&b->enc[ch], hal_encoder_raw(ch));
    }
    if (box_status(b) & ST_ENABLED) {
        return BOX_ZERO_ENABLED; /* the carts may be under control: no jump in their feedback */
    }
    for (unsigned ch = 0; ch < 2; ch++) {
        encoder_zero(&b->enc[ch]);
    }
    return BOX_ZERO_DONE;
}

/* A scale SCALES may set: 0 (not calibrated) or 1e3 to 1e9 counts/m (false for NaN). */
static bool scale_ok(float v)
{
    return v == 0.0f || (v >= 1e3f && v <= 1e9f);
}

box_scales_t box_scales(box_t *b, float counts_per_m1, float counts_per_m2)
{
    if (!b->session || b->version < BOX_PROTOCOL_ZERO) {
        b->ignored++;
        return BOX_SCALES_IGNORED;
    }
    if (!scale_ok(counts_per_m1) || !scale_ok(counts_per_m2)) {
        return BOX_SCALES_REFUSED;
    }
    b->scales[0] = counts_per_m1;
    b->scales[1] = counts_per_m2;
    return BOX_SCALES_DONE;
}

void box_command(box_t *b, uint16_t seq, int16_t counts, bool enable)
{
    if (!b->session) {
        b->ignored++;
        return;
    }
    b->commands++;
    b->last_cmd_us = hal_now_us();
    b->cmd_seq = seq;
    if (!enable) {
        disable(b);
    } else if (!b->latched) {
        int16_t top = b->cfg.max_counts;
        b->enabled = true;
        b->saturated = counts > top || counts < -top;
        b->dac = counts > top ? top : (counts < -top ? (int16_t)-top : counts);
    }
    apply(b);
}

/* Encoders, cmd_seq and status now, into `s` (its t_us is the caller's). */
static void latch(box_t *b, box_sample_t *s)
{
    for (unsigned ch = 0; ch < 2; ch++) {
        s->enc[ch] = encoder_update(&b->enc[ch], hal_encoder_raw(ch));
    }
    s->cmd_seq = b->cmd_seq;
    s->status = box_status(b);
}

uint8_t box_status(const box_t *b)
{
    uint8_t status = b->latched;
    if (b->enabled && !b->latched) {
        status |= ST_ENABLED;
    }
    if (b->saturated) {
        status |= ST_SATURATED;
    }
    if (b->limit_was_active) {
        status |= ST_LIMIT; /* the input now (or its latched fault, above) */
    }
    return status;
}

void box_sample(box_t *b, box_sample_t *s)
{
    b->samples++;
    s->t_us = hal_now_us();
    latch(b, s);
}

bool box_tick(box_t *b, uint16_t *seq, box_sample_t *s)
{
    /* signed: due once the clock has reached T_n (wrap-safe for periods below 2^31 us) */
    if (!b->stream_us || (int32_t)(hal_now_us() - b->next_us) < 0) {
        return false;
    }
    b->ticks++;
    latch(b, s);
    s->t_us = b->next_us;
    *seq = b->tick_seq;
    b->next_us += b->stream_us;
    b->tick_seq++;
    return true;
}

/* ddmr_drive.c - see ddmr_drive.h. The CRC-16 and the counter window are the exported
 * protocol C (ddmr_e2e.c, `ddmr protocol export`); routing, version, session, plausibility
 * and the state machine are here. Frame layouts: docs/PROTOCOL.md (DBC @1, little-endian). */
#include "ddmr_drive.h"

#define ID_CMD(d, cmd) ((uint32_t)DDMR_FRAME_ID((d)->cfg.node_id, (cmd)))

static void counter_bump(uint32_t *c_p)
{
    *c_p = *c_p + 1u; /* uint32 wraps, as a board's counters do */
}

/* CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over data ID low, high, data[1..7]:
 * protocol 1's E2E check, only to tell a version-1 heartbeat from a corrupted frame. */
static uint8_t crc8_v1(uint32_t data_id, const uint8_t *data_p)
{
    uint8_t bytes[9];
    uint8_t crc = 0xffu;
    uint32_t i;
    uint32_t b;

    bytes[0] = (uint8_t)(data_id & 0xffu);
    bytes[1] = (uint8_t)((data_id >> 8) & 0xffu);
    for (i = 1u; i < 8u; i++) {
        bytes[i + 1u] = data_p[i];
    }
    for (i = 0u; i < 9u; i++) {
        crc = (uint8_t)(crc ^ bytes[i]);
        for (b = 0u; b < 8u; b++) {
            if ((crc & 0x80u) != 0u) {
                crc = (uint8_t)((uint32_t)((uint32_t)crc << 1) ^ 0x1du);
            } else {
                crc = (uint8_t)((uint32_t)crc << 1);
            }
        }
    }
    return (uint8_t)(crc ^ 0xffu);
}



static void go_bus_off(ddmr_drive_t *d, uint32_t now);

static void send_frame(ddmr_drive_t *d, uint8_t cmd, uint8_t *data_p)
{
    ddmr_frame_t f;
    int32_t rc;
    uint32_t i;

    f.id = ID_CMD(d, cmd);
    f.dlc = 8u;
    f.flags = 0u;
    ddmr_e2e_protect((uint16_t)f.id, data_p);
    for (i = 0u; i < 8u; i++) {
        f.data[i] = data_p[i];
    }
    rc = d->port.send(d->port.ctx, &f);
    if (rc < 0) {
        /* a real board drops the frame and goes on; the counters show it */
        counter_bump(&d->stats.send_errors);
        if (rc == DDMR_PORT_SEND_BUS_OFF) {
            go_bus_off(d, d->last_now);
        }
        return;
    }
    counter_bump(&d->stats.frames_sent);
}

/* (now - then) > limit by unsigned difference: wrap-safe. */
static int elapsed_gt(uint32_t now, uint32_t then, uint32_t limit)
{
    return ((uint32_t)(now - then) > limit) ? 1 : 0;
}

static void send_status(ddmr_drive_t *d, uint32_t now)
{
    uint8_t b[8];
    uint32_t age_ms = 255u;
    const ddmr_drive_rx_counters_t *c = &d->rx;
    uint32_t counter_errors = c->counter_skip + c->counter_repeat + c->counter_stale;
    uint32_t session_errors = c->wrong_version + c->wrong_session;

    if (d->started != 0u) {
        uint32_t diff = (uint32_t)(now - d->last_cmd_tick);
        /* floor(diff * 1000 / tick_hz) saturated at 255; diff is clipped first so that
         * diff * 1000 fits uint32 (tick_hz <= 1e6: at most 2.57e8) */
        uint32_t clip = (256u * d->cfg.tick_hz) / 1000u + 1u;
        if (diff > clip) {
            diff = clip;
        }
        age_ms = (diff * 1000u) / d->cfg.tick_hz;
        if (age_ms > 255u) {
            age_ms = 255u;
        }
    }
    b[2] = d->status_counter;
    d->status_counter = (uint8_t)(d->status_counter + 1u);
    b[3] = (uint8_t)DDMR_PROTOCOL_VERSION;
    b[4] = d->cfg.boot_id;
    b[5] = (uint8_t)((d->state & 0x0fu) | (uint8_t)((d->fault_flags & 0x0fu) << 4));
    b[6] = (uint8_t)((d->fault_flags >> 4) & 0xffu);
    b[7] = (uint8_t)age_ms;
    send_frame(d, (uint8_t)DDMR_CMD_DRIVE_STATUS, b);

    b[2] = d->diag_counter;
    d->diag_counter = (uint8_t)(d->diag_counter + 1u);
    b[3] = (uint8_t)(c->bad_crc & 0xffu);
    b[4] = (uint8_t)(counter_errors & 0xffu);
    b[5] = (uint8_t)(c->wrong_dlc & 0xffu);
    b[6] = (uint8_t)(d->stats.watchdog_trips & 0xffu);
    b[7] = (uint8_t)(session_errors & 0xffu);
    send_frame(d, (uint8_t)DDMR_CMD_DRIVE_DIAGNOSTICS, b);
    d->next_status_tick = now + d->cfg.status_ticks;
}

static void send_feedback(ddmr_drive_t *d)
{
    uint8_t b[8];
    uint32_t raw_r = 0u;
    uint32_t raw_l = 0u;
    uint32_t enc_r;
    uint32_t enc_l;
    uint32_t sc = d->sample_count & 0xfffu;

    d->port.read_encoders(d->port.ctx, &raw_r, &raw_l);
    enc_r = (uint32_t)(raw_r - d->enc0_r) & 0xffffu;
    enc_l = (uint32_t)(raw_l - d->enc0_l) & 0xffffu;
    if (d->started != 0u) {
        counter_bump(&d->stats.samples);
    }
    d->sent_sample = d->sample_count;
    d->sent_any = 1u;
    b[2] = (uint8_t)(sc & 0xffu);
    b[3] = (uint8_t)((sc >> 8) | (uint32_t)((uint32_t)(d->echo & 0x0fu) << 4));
    b[4] = (uint8_t)(enc_r & 0xffu);
    b[5] = (uint8_t)(enc_r >> 8);
    b[6] = (uint8_t)(enc_l & 0xffu);
    b[7] = (uint8_t)(enc_l >> 8);
    send_frame(d, (uint8_t)DDMR_CMD_ENCODER_FEEDBACK, b);
}

static void set_state(ddmr_drive_t *d, uint8_t state, uint32_t now)
{
    if (state != d->state) {
        d->state = state;
        if (state != (uint8_t)DDMR_DRIVE_RUNNING) {
            d->u_r_mv = 0; /* READY and FAULT output 0 V: brake, not coast */
            d->u_l_mv = 0;
        }
        send_status(d, now);
    }
}

static void fault(ddmr_drive_t *d, uint16_t flag, uint32_t now)
{
    d->fault_flags = (uint16_t)(d->fault_flags | flag);
    if (flag == DDMR_FAULT_WATCHDOG) {
        counter_bump(&d->stats.watchdog_trips);
    } else if (flag == DDMR_FAULT_CONTROLLER_LOST) {
        counter_bump(&d->stats.controller_lost_trips);
    }
    set_state(d, (uint8_t)DDMR_DRIVE_FAULT, now);
}

static void go_bus_off(ddmr_drive_t *d, uint32_t now)
{
    counter_bump(&d->stats.bus_off_events);
    d->bus_off = 1u;
    if ((d->state != (uint8_t)DDMR_DRIVE_FAULT) || ((d->fault_flags & DDMR_FAULT_BUS_OFF) == 0u)) {
        fault(d, (uint16_t)DDMR_FAULT_BUS_OFF, now);
    }
}

static void check_watchdog(ddmr_drive_t *d, uint32_t now)
{
    if (d->state != (uint8_t)DDMR_DRIVE_RUNNING) {
        return;
    }
    if (elapsed_gt(now, d->last_cmd_tick, d->cfg.watchdog_ticks) != 0) {
        fault(d, (uint16_t)DDMR_FAULT_WATCHDOG, now);
    } else if ((d->cfg.controller_lost_enabled != 0u)
               && (elapsed_gt(now, d->last_hb_tick, d->cfg.controller_lost_ticks) != 0)) {
        fault(d, (uint16_t)DDMR_FAULT_CONTROLLER_LOST, now);
    }
}

ddmr_drive_status_t ddmr_drive_init(ddmr_drive_t *drive_p, const ddmr_drive_config_t *cfg_p,
                                    const ddmr_drive_port_t *port_p)
{
    if ((drive_p == NULL) || (cfg_p == NULL) || (port_p == NULL) || (port_p->send == NULL)
        || (port_p->read_encoders == NULL)) {
        return DDMR_DRIVE_E_ARG;
    }
    if ((cfg_p->node_id > 0x3fu) || (cfg_p->boot_id == 0u) || (cfg_p->tick_hz == 0u)
        || (cfg_p->tick_hz > 1000000u) || (cfg_p->status_ticks == 0u)
        || (cfg_p->watchdog_ticks >= 0x80000000u) || (cfg_p->controller_lost_ticks >= 0x80000000u)
        || (cfg_p->status_ticks >= 0x80000000u)) {
        return DDMR_DRIVE_E_ARG;
    }
    drive_p->cfg = *cfg_p;
    drive_p->port = *port_p;
    ddmr_drive_reset(drive_p);
    return DDMR_DRIVE_OK;
}

void ddmr_drive_reset(ddmr_drive_t *drive_p)
{
    ddmr_drive_config_t cfg = drive_p->cfg;
    ddmr_drive_port_t port = drive_p->port;

    static const ddmr_drive_t zero_drive; /* all zero (static storage) */

    *drive_p = zero_drive;
    drive_p->cfg = cfg;
    drive_p->port = port;
    ddmr_e2e_rx_reset(&drive_p->rx_cmd);
    ddmr_e2e_rx_reset(&drive_p->rx_ctrl);
    ddmr_e2e_rx_reset(&drive_p->rx_hb);
    drive_p->state = (uint8_t)DDMR_DRIVE_INIT;
}

void ddmr_drive_boot(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    drive_p->port.read_encoders(drive_p->port.ctx, &drive_p->enc0_r, &drive_p->enc0_l);
    drive_p->state = (uint8_t)DDMR_DRIVE_INIT;
    send_status(drive_p, now);
    drive_p->state = (uint8_t)DDMR_DRIVE_READY;
    send_status(drive_p, now);
    if (drive_p->cfg.lockstep == 0u) {
        send_feedback(drive_p); /* sample 0: the periods count from here */
    }
}

void ddmr_drive_poll(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    /* due when now >= next (serial-number comparison: next - now in the upper half or 0) */
    if ((uint32_t)(now - drive_p->next_status_tick) < 0x80000000u) {
        send_status(drive_p, now);
    }
    check_watchdog(drive_p, now);
}

void ddmr_drive_period(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    drive_p->sample_count = drive_p->sample_count + 1u;
    if ((drive_p->started == 0u) && (drive_p->start_pending != 0u)) {
        drive_p->started = 1u; /* this period is t = 0: its sample is the first one */
    }
    check_watchdog(drive_p, now);
    send_feedback(drive_p);
}

uint32_t ddmr_drive_now(const ddmr_drive_t *drive_p)
{
    if (drive_p->port.now != NULL) {
        return drive_p->port.now(drive_p->port.ctx);
    }
    return drive_p->last_now;
}

void ddmr_drive_voltage(const ddmr_drive_t *drive_p, int16_t *u_r_mv_p, int16_t *u_l_mv_p)
{
    *u_r_mv_p = drive_p->u_r_mv;
    *u_l_mv_p = drive_p->u_l_mv;
}

static void on_control(ddmr_drive_t *d, uint8_t req, uint32_t now)
{
    if ((req == DDMR_REQ_ENABLE) && (d->state == (uint8_t)DDMR_DRIVE_READY)) {
        if (elapsed_gt(now, d->last_cmd_tick, d->cfg.watchdog_ticks) != 0) {
            /* the command stream was broken for longer than the watchdog allows: its
             * counter cannot be trusted to continue, sync on the next command */
            ddmr_e2e_rx_reset(&d->rx_cmd);
        }
        d->last_cmd_tick = now; /* the watchdogs start counting at the enable */
        d->last_hb_tick = now;
        set_state(d, (uint8_t)DDMR_DRIVE_RUNNING, now);
        if (d->cfg.lockstep != 0u) {
            d->started = 1u;
            /* the t = 0 feedback opens the loop (after a re-enable, only a sample not sent yet) */
            if ((d->sent_any == 0u) || (d->sent_sample != d->sample_count)) {
                send_feedback(d);
            }
        } else if (d->started == 0u) {
            d->start_pending = 1u; /* t = 0 is the next period */
        }
    } else if ((req == DDMR_REQ_DISABLE) && (d->state == (uint8_t)DDMR_DRIVE_RUNNING)) {
        set_state(d, (uint8_t)DDMR_DRIVE_READY, now);
    } else if ((req == DDMR_REQ_CLEAR_FAULT) && (d->state == (uint8_t)DDMR_DRIVE_FAULT) && (d->bus_off == 0u)) {
        d->fault_flags = 0u;
        set_state(d, (uint8_t)DDMR_DRIVE_READY, now);
    }
}

static ddmr_drive_status_t from_rx(ddmr_rx_status_t s)
{
    return (ddmr_drive_status_t)(-(int)s);
}

/* Count one counter-window result; returns nonzero when accepted. */
static int count_window(ddmr_drive_t *d, ddmr_rx_status_t s, uint16_t lost)
{
    if (s == DDMR_RX_OK) {
        counter_bump(&d->rx.ok);
        return 1;
    }
    if (s == DDMR_RX_SKIP) {
        counter_bump(&d->rx.counter_skip);
        d->rx.lost_frames += lost;
        return 1;
    }
    if (s == DDMR_RX_REPEAT) {
        counter_bump(&d->rx.counter_repeat);
    } else {
        counter_bump(&d->rx.counter_stale);
    }
    return 0;
}

static ddmr_drive_status_t on_error_frame(ddmr_drive_t *d, const ddmr_frame_t *f, uint32_t now)
{
    uint32_t a = f->id;
    int passive = ((a & DDMR_CAN_ERR_CRTL) != 0u) && (f->dlc > 1u) && ((f->data[1] & 0x30u) != 0u);

    counter_bump(&d->rx.error_frames);
    if ((a & DDMR_CAN_ERR_BUSOFF) != 0u) {
        counter_bump(&d->rx.bus_off);
    }
    if (passive) {
        counter_bump(&d->rx.error_passive);
    }
    if ((a & DDMR_CAN_ERR_RESTARTED) != 0u) {
        counter_bump(&d->rx.bus_restarted);
    }
    if (((a & DDMR_CAN_ERR_BUSOFF) != 0u) || passive) {
        go_bus_off(d, now);
    } else if ((a & DDMR_CAN_ERR_RESTARTED) != 0u) {
        d->bus_off = 0u;
    }
    return DDMR_DRIVE_E_ERROR_FRAME;
}

static void on_command(ddmr_drive_t *d, const uint8_t *b, uint32_t now)
{
    uint16_t counter = (uint16_t)(b[2] | (uint16_t)((uint16_t)(b[3] & 0x0fu) << 8));
    uint8_t enable = (uint8_t)((b[3] >> 4) & 1u);
    uint8_t mode = (uint8_t)(b[3] >> 5);
    int16_t u_r = (int16_t)(uint16_t)(b[4] | (uint16_t)((uint16_t)b[5] << 8));
    int16_t u_l = (int16_t)(uint16_t)(b[6] | (uint16_t)((uint16_t)b[7] << 8));
    int running = (d->state == (uint8_t)DDMR_DRIVE_RUNNING);

    d->last_cmd_tick = now;
    if (running) {
        if ((enable == 0u) || (mode != 0u)) {
            u_r = 0; /* enable = 0 or a reserved mode: brake, but the frame feeds the watchdog */
            u_l = 0;
        }
        d->u_r_mv = u_r;
        d->u_l_mv = u_l;
        d->echo = (uint8_t)(counter & 0x0fu);
        counter_bump(&d->stats.commands_applied);
    }
    if ((d->cfg.lockstep != 0u) && (d->started != 0u)) {
        /* lockstep emulation: every accepted command is one drive period */
        if (d->port.advance != NULL) {
            d->port.advance(d->port.ctx, d->u_r_mv, d->u_l_mv);
        }
        d->sample_count = d->sample_count + 1u;
        send_feedback(d);
    }
}

static int32_t abs16(int16_t v)
{
    return (v < 0) ? -(int32_t)v : (int32_t)v;
}

ddmr_drive_status_t ddmr_drive_rx(ddmr_drive_t *drive_p, const ddmr_frame_t *frame_p, uint32_t now)
{
    ddmr_drive_t *d = drive_p;
    const uint8_t *b;
    uint32_t cmd;
    ddmr_e2e_rx_state_t *st;
    uint8_t bits;
    ddmr_rx_status_t s;
    uint16_t lost = 0u;
    uint16_t crc;

    if ((d == NULL) || (frame_p == NULL)) {
        return DDMR_DRIVE_E_ARG;
    }
    d->last_now = now;
    counter_bump(&d->stats.frames_received);
    if ((frame_p->flags & DDMR_FRAME_FLAG_ERR) != 0u) {
        return on_error_frame(d, frame_p, now);
    }
    if ((frame_p->flags & (DDMR_FRAME_FLAG_RTR | DDMR_FRAME_FLAG_FD)) != 0u) {
        counter_bump(&d->rx.not_data);
        return DDMR_DRIVE_E_NOT_DATA;
    }
    cmd = frame_p->id & 0x1fu;
    if (((frame_p->flags & DDMR_FRAME_FLAG_EXT) != 0u) || (frame_p->id > 0x7ffu)
        || ((frame_p->id >> 5) != d->cfg.node_id)
        || ((cmd != DDMR_CMD_WHEEL_VOLTAGE_CMD) && (cmd != DDMR_CMD_DRIVE_CONTROL)
            && (cmd != DDMR_CMD_CONTROLLER_HEARTBEAT))) {
        counter_bump(&d->rx.unknown_id);
        return DDMR_DRIVE_E_UNKNOWN_ID;
    }
    if (frame_p->dlc != DDMR_FRAME_DLC) {
        counter_bump(&d->rx.wrong_dlc);
        return DDMR_DRIVE_E_WRONG_DLC;
    }
    b = frame_p->data;
    crc = ddmr_e2e_crc((uint16_t)frame_p->id, b);
    if (crc != (uint16_t)(b[0] | (uint16_t)((uint16_t)b[1] << 8))) {
        if ((cmd == DDMR_CMD_CONTROLLER_HEARTBEAT) && (crc8_v1(frame_p->id, b) == b[0])) {
            /* a protocol-1 heartbeat: a peer on another version (1 in 256 corrupted v2
             * frames look like this too; the controller side decides from many) */
            counter_bump(&d->rx.wrong_version);
            return DDMR_DRIVE_E_WRONG_VERSION;
        }
        counter_bump(&d->rx.bad_crc);
        return DDMR_DRIVE_E_BAD_CRC;
    }

    if (cmd == DDMR_CMD_CONTROLLER_HEARTBEAT) {
        int new_session = 0;

        if (b[3] != DDMR_PROTOCOL_VERSION) {
            counter_bump(&d->rx.wrong_version);
            return DDMR_DRIVE_E_WRONG_VERSION;
        }
        if ((d->controller_boot_known == 0u) || (d->controller_boot != b[4])) {
            if (d->controller_boot_known != 0u) {
                /* the controller rebooted: everything it sent before is old */
                new_session = 1;
                counter_bump(&d->rx.peer_reboots);
                ddmr_e2e_rx_reset(&d->rx_cmd);
                ddmr_e2e_rx_reset(&d->rx_ctrl);
                ddmr_e2e_rx_reset(&d->rx_hb);
            }
            d->controller_boot = b[4];
            d->controller_boot_known = 1u;
        }
        s = ddmr_e2e_check(&d->rx_hb, (uint16_t)frame_p->id, b, frame_p->dlc,
                           (uint8_t)DDMR_COUNTER_BITS_CONTROLLER_HEARTBEAT, 0u, &lost);
        if (count_window(d, s, lost) == 0) {
            return from_rx(s);
        }
        d->bus_off = 0u; /* a frame got through: the bus is back */
        if (new_session) {
            counter_bump(&d->stats.controller_reboots);
            if (d->state == (uint8_t)DDMR_DRIVE_RUNNING) {
                fault(d, (uint16_t)DDMR_FAULT_CONTROLLER_REBOOT, now);
            }
        }
        d->controller_state = (uint8_t)(b[5] & 0x0fu);
        d->last_hb_tick = now; /* it does not feed the command watchdog */
        return DDMR_DRIVE_OK;
    }

    if (cmd == DDMR_CMD_DRIVE_CONTROL) {
        if ((d->controller_boot_known == 0u) || (b[4] != d->controller_boot) || (b[5] != d->cfg.boot_id)) {
            counter_bump(&d->rx.wrong_session);
            return DDMR_DRIVE_E_WRONG_SESSION;
        }
        st = &d->rx_ctrl;
        bits = (uint8_t)DDMR_COUNTER_BITS_DRIVE_CONTROL;
    } else {
        st = &d->rx_cmd;
        bits = (uint8_t)DDMR_COUNTER_BITS_WHEEL_VOLTAGE_CMD;
        d->rx_undo = d->rx_cmd;
    }
    if (cmd == DDMR_CMD_DRIVE_CONTROL) {
        s = ddmr_e2e_check(st, (uint16_t)frame_p->id, b, frame_p->dlc, bits, 0u, &lost);
    } else {
        /* the freshness time bound counts in the drive's own periods: sample_count
         * (one per period; in lockstep emulation one per accepted command) */
        s = ddmr_e2e_check_fresh(st, (uint16_t)frame_p->id, b, frame_p->dlc, bits, d->sample_count, &lost);
    }
    if (count_window(d, s, lost) == 0) {
        return from_rx(s);
    }
    d->bus_off = 0u;
    if (cmd == DDMR_CMD_DRIVE_CONTROL) {
        on_control(d, (uint8_t)(b[3] >> 4), now);
        return DDMR_DRIVE_OK;
    }
    if (d->cfg.max_cmd_mv >= 0) {
        int16_t u_r = (int16_t)(uint16_t)(b[4] | (uint16_t)((uint16_t)b[5] << 8));
        int16_t u_l = (int16_t)(uint16_t)(b[6] | (uint16_t)((uint16_t)b[7] << 8));

        if ((abs16(u_r) > d->cfg.max_cmd_mv) || (abs16(u_l) > d->cfg.max_cmd_mv)) {
            /* passed E2E but physically impossible: as if it never arrived */
            d->rx_cmd = d->rx_undo;
            if (s == DDMR_RX_SKIP) {
                d->rx.counter_skip -= 1u;
                d->rx.lost_frames -= lost;
            } else {
                d->rx.ok -= 1u;
            }
            counter_bump(&d->rx.implausible);
            counter_bump(&d->stats.implausible_cmds);
            return DDMR_DRIVE_E_IMPLAUSIBLE;
        }
    }
    on_command(d, b, now);
    return DDMR_DRIVE_OK;
}

/* ddmr_drive.c - see ddmr_drive.h. The CRC-16 with the freshness value, the receive state
 * per stream, the candidate reconstruction of n, the session-frame rules and the old-version
 * checks are the exported protocol C (ddmr_e2e.c, `ddmr protocol export`); routing, what is
 * sent when, plausibility and the state machine are here. Frame layouts: docs/PROTOCOL.md
 * (DBC @1, little-endian). */
#include "ddmr_drive.h"

#define ID_CMD(d, cmd) ((uint32_t)DDMR_FRAME_ID((d)->cfg.node_id, (cmd)))

static void counter_bump(uint32_t *c_p)
{
    *c_p = *c_p + 1u; /* uint32 wraps, as a board's counters do */
}

static void go_bus_off(ddmr_drive_t *d, uint32_t now);

/* Send a frame whose bytes 2..7 and CRC are set (data_p[0..7]). */
static void send_raw(ddmr_drive_t *d, uint8_t cmd, const uint8_t *data_p)
{
    ddmr_frame_t f;
    int32_t rc;
    uint32_t i;

    f.id = ID_CMD(d, cmd);
    f.dlc = 8u;
    f.flags = 0u;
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

/* A data frame with count n (its low bits go into the counter field): sealed with the
 * freshness value (n, own session, the controller's). Only called with a peer known. */
static void send_data(ddmr_drive_t *d, uint8_t cmd, uint8_t *data_p, uint8_t counter_bits, uint32_t n)
{
    ddmr_e2e_seal(&d->sess, (uint16_t)ID_CMD(d, cmd), data_p, counter_bits, n);
    send_raw(d, cmd, data_p);
}

/* DriveSession: at boot, every status period and once in answer (reply). */
static void send_session(ddmr_drive_t *d, int reply)
{
    uint8_t b[8];

    ddmr_e2e_session_frame(&d->sess, (uint16_t)ID_CMD(d, DDMR_CMD_DRIVE_SESSION), d->session_counter, reply, b);
    d->session_counter = (uint8_t)(d->session_counter + 1u);
    send_raw(d, (uint8_t)DDMR_CMD_DRIVE_SESSION, b);
}

/* The pair (own session, the controller's) changed: every stream restarts at n 0. */
static void pair_changed(ddmr_drive_t *d)
{
    ddmr_e2e_rx_reset(&d->rx_cmd);
    ddmr_e2e_rx_reset(&d->rx_ctrl);
    ddmr_e2e_rx_reset(&d->rx_hb);
    d->status_n = 0u;
    d->diag_n = 0u;
    d->identity_n = 0u;
    d->constants_n = 0u;
    d->pair_base_valid = 0u;
}

/* DriveIdentity + DriveConstants (1 Hz and when the handshake completes; like every data
 * frame, not before a controller session is known). */
static void send_identity(ddmr_drive_t *d)
{
    uint8_t b[8];
    uint32_t wd_ms = 255u;
    uint32_t cpr = d->cfg.counts_per_rev;

    if (d->sess.peer == 0u) {
        return;
    }
    /* watchdog_ticks * 1000 / tick_hz rounded to the nearest ms, saturated at 255; clipped
     * first so that the product fits uint32 (tick_hz <= 1e6) */
    if (d->cfg.watchdog_ticks <= (256u * d->cfg.tick_hz) / 1000u) {
        wd_ms = ((d->cfg.watchdog_ticks * 1000u) + (d->cfg.tick_hz / 2u)) / d->cfg.tick_hz;
        if (wd_ms > 255u) {
            wd_ms = 255u;
        }
    }
    b[2] = 0u;
    b[3] = (uint8_t)DDMR_PROTOCOL_VERSION;
    b[4] = (uint8_t)(d->cfg.firmware_version & 0xffu);
    b[5] = (uint8_t)(d->cfg.firmware_version >> 8);
    b[6] = d->cfg.hardware_revision;
    b[7] = (uint8_t)wd_ms;
    send_data(d, (uint8_t)DDMR_CMD_DRIVE_IDENTITY, b, (uint8_t)DDMR_COUNTER_BITS_DRIVE_IDENTITY, d->identity_n);
    d->identity_n = d->identity_n + 1u;

    b[2] = 0u;
    b[3] = (uint8_t)(cpr & 0xffu);
    b[4] = (uint8_t)((cpr >> 8) & 0xffu);
    b[5] = (uint8_t)((cpr >> 16) & 0xffu);
    b[6] = (uint8_t)(d->cfg.supply_mv & 0xffu);
    b[7] = (uint8_t)(d->cfg.supply_mv >> 8);
    send_data(d, (uint8_t)DDMR_CMD_DRIVE_CONSTANTS, b, (uint8_t)DDMR_COUNTER_BITS_DRIVE_CONSTANTS, d->constants_n);
    d->constants_n = d->constants_n + 1u;
}

/* (now - then) > limit by unsigned difference: wrap-safe. */
static int elapsed_gt(uint32_t now, uint32_t then, uint32_t limit)
{
    return ((uint32_t)(now - then) > limit) ? 1 : 0;
}

/* DriveStatus + DriveDiagnostics (a state change; periodic != 0: the status period, with
 * the DriveSession before them). Neither goes out before a controller session is known. */
static void send_status(ddmr_drive_t *d, uint32_t now, int periodic)
{
    uint8_t b[8];
    uint32_t age_ms = 255u;
    const ddmr_drive_rx_counters_t *c = &d->rx;
    uint32_t counter_errors = c->counter_skip + c->counter_repeat + c->counter_stale;
    uint32_t session_errors = c->wrong_version + c->wrong_session;

    if (periodic != 0) {
        send_session(d, 0);
        d->next_status_tick = now + d->cfg.status_ticks;
    }
    if (d->sess.peer == 0u) {
        return;
    }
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
    b[2] = 0u;
    b[3] = (uint8_t)DDMR_PROTOCOL_VERSION;
    b[4] = (uint8_t)(d->cfg.session & 0xffu); /* informational */
    b[5] = (uint8_t)((d->state & 0x0fu) | (uint8_t)((d->fault_flags & 0x0fu) << 4));
    b[6] = (uint8_t)(((d->fault_flags >> 4) & 0x3fu) | (uint32_t)((uint32_t)(d->clear_refusal & 0x03u) << 6));
    b[7] = (uint8_t)age_ms;
    send_data(d, (uint8_t)DDMR_CMD_DRIVE_STATUS, b, (uint8_t)DDMR_COUNTER_BITS_DRIVE_STATUS, d->status_n);
    d->status_n = d->status_n + 1u;

    b[2] = 0u;
    b[3] = (uint8_t)(c->bad_crc & 0xffu);
    b[4] = (uint8_t)(counter_errors & 0xffu);
    b[5] = (uint8_t)(c->wrong_dlc & 0xffu);
    b[6] = (uint8_t)(d->stats.watchdog_trips & 0xffu);
    b[7] = (uint8_t)(session_errors & 0xffu);
    send_data(d, (uint8_t)DDMR_CMD_DRIVE_DIAGNOSTICS, b, (uint8_t)DDMR_COUNTER_BITS_DRIVE_DIAGNOSTICS, d->diag_n);
    d->diag_n = d->diag_n + 1u;
    if (periodic != 0) {
        if (d->identity_due == 0u) {
            send_identity(d);
            d->identity_due = (uint8_t)(DDMR_DRIVE_IDENTITY_EVERY - 1u);
        } else {
            d->identity_due = (uint8_t)(d->identity_due - 1u);
        }
    }
}

static void send_feedback(ddmr_drive_t *d)
{
    uint8_t b[8];
    uint32_t raw_r = 0u;
    uint32_t raw_l = 0u;
    uint32_t enc_r;
    uint32_t enc_l;
    uint32_t n;

    d->port.read_encoders(d->port.ctx, &raw_r, &raw_l);
    enc_r = (uint32_t)(raw_r - d->enc0_r) & 0xffffu;
    enc_l = (uint32_t)(raw_l - d->enc0_l) & 0xffffu;
    if (d->started != 0u) {
        counter_bump(&d->stats.samples);
    }
    d->sent_sample = d->sample_count;
    d->sent_any = 1u;
    if (d->sess.peer == 0u) {
        return; /* no controller session known: nothing it could check */
    }
    if (d->pair_base_valid == 0u) {
        d->pair_base = d->sample_count; /* the pair's first feedback carries n 0 */
        d->pair_base_valid = 1u;
    }
    n = d->sample_count - d->pair_base;
    b[2] = 0u;
    b[3] = (uint8_t)((uint32_t)(d->echo & 0x0fu) << 4);
    b[4] = (uint8_t)(enc_r & 0xffu);
    b[5] = (uint8_t)(enc_r >> 8);
    b[6] = (uint8_t)(enc_l & 0xffu);
    b[7] = (uint8_t)(enc_l >> 8);
    send_data(d, (uint8_t)DDMR_CMD_ENCODER_FEEDBACK, b, (uint8_t)DDMR_COUNTER_BITS_ENCODER_FEEDBACK, n);
}

static void set_state(ddmr_drive_t *d, uint8_t state, uint32_t now)
{
    if (state != d->state) {
        d->state = state;
        if (state != (uint8_t)DDMR_DRIVE_RUNNING) {
            d->u_r_mv = 0; /* READY and FAULT output 0 V: brake, not coast */
            d->u_l_mv = 0;
        }
        send_status(d, now, 0);
    }
}

static void fault(ddmr_drive_t *d, uint16_t flag, uint32_t now)
{
    uint16_t was = d->fault_flags;

    d->fault_flags = (uint16_t)(d->fault_flags | flag);
    if (flag == DDMR_FAULT_WATCHDOG) {
        counter_bump(&d->stats.watchdog_trips);
    } else if (flag == DDMR_FAULT_CONTROLLER_LOST) {
        counter_bump(&d->stats.controller_lost_trips);
    }
    if ((d->state == (uint8_t)DDMR_DRIVE_FAULT) && (d->fault_flags != was)) {
        send_status(d, now, 0); /* already FAULT: the new flag goes out at once all the same */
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
    if ((cfg_p->node_id > 0x3fu) || (cfg_p->session == 0u) || (cfg_p->tick_hz == 0u)
        || (cfg_p->tick_hz > 1000000u) || (cfg_p->status_ticks == 0u)
        || (cfg_p->watchdog_ticks >= 0x80000000u) || (cfg_p->controller_lost_ticks >= 0x80000000u)
        || (cfg_p->status_ticks >= 0x80000000u) || (cfg_p->self_test > 1u)
        || (cfg_p->counts_per_rev == 0u) || (cfg_p->counts_per_rev > 0xffffffu) || (cfg_p->supply_mv == 0u)) {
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
    ddmr_e2e_session_init(&drive_p->sess, cfg.session);
    pair_changed(drive_p);
    drive_p->state = (uint8_t)DDMR_DRIVE_INIT;
}

void ddmr_drive_boot(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    drive_p->port.read_encoders(drive_p->port.ctx, &drive_p->enc0_r, &drive_p->enc0_l);
    drive_p->state = (uint8_t)DDMR_DRIVE_INIT;
    send_status(drive_p, now, 1); /* the DriveSession (a hello) is the boot's first frame */
    if (drive_p->cfg.self_test != 0u) {
        drive_p->power_pending = 1u; /* INIT until the board's self-test passes */
    } else {
        drive_p->state = (uint8_t)DDMR_DRIVE_READY;
        send_status(drive_p, now, 0);
    }
    if (drive_p->cfg.lockstep == 0u) {
        send_feedback(drive_p); /* sample 0: the periods count from here */
    }
}

void ddmr_drive_power_ok(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    if ((drive_p->power_pending != 0u) && (drive_p->state == (uint8_t)DDMR_DRIVE_INIT)) {
        drive_p->power_pending = 0u;
        set_state(drive_p, (uint8_t)DDMR_DRIVE_READY, now);
    }
}

void ddmr_drive_can_status(ddmr_drive_t *drive_p, uint8_t can_state, uint8_t tec, uint8_t rec, uint32_t now)
{
    uint8_t was = drive_p->can_state;

    drive_p->last_now = now;
    drive_p->can_tec = tec;
    drive_p->can_rec = rec;
    if (can_state > (uint8_t)DDMR_CAN_BUS_OFF) {
        return; /* not a state: ignored */
    }
    drive_p->can_state = can_state;
    if (can_state == was) {
        return;
    }
    if (can_state == (uint8_t)DDMR_CAN_BUS_OFF) {
        counter_bump(&drive_p->rx.bus_off);
        go_bus_off(drive_p, now);
        return;
    }
    if (can_state == (uint8_t)DDMR_CAN_ERROR_PASSIVE) {
        counter_bump(&drive_p->rx.error_passive);
    }
    if (was == (uint8_t)DDMR_CAN_BUS_OFF) {
        counter_bump(&drive_p->rx.bus_restarted);
        drive_p->bus_off = 0u; /* back on the bus: CLEAR_FAULT is accepted again */
    }
}

void ddmr_drive_poll(ddmr_drive_t *drive_p, uint32_t now)
{
    drive_p->last_now = now;
    /* due when now >= next (serial-number comparison: next - now in the upper half or 0) */
    if ((uint32_t)(now - drive_p->next_status_tick) < 0x80000000u) {
        send_status(drive_p, now, 1);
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

static void on_set_node_id(ddmr_drive_t *d, uint32_t node_id)
{
    if ((d->state == (uint8_t)DDMR_DRIVE_READY) && (node_id <= 0x3fu) && (d->port.store_node_id != NULL)
        && (d->port.store_node_id(d->port.ctx, (uint8_t)node_id) == 0)) {
        counter_bump(&d->stats.node_id_stores);
    }
}

static void on_control(ddmr_drive_t *d, uint8_t req, uint32_t cmd_next, uint32_t now)
{
    if ((req == DDMR_REQ_ENABLE) && (d->state == (uint8_t)DDMR_DRIVE_READY)) {
        /* the command stream continues at the n the ENABLE names (after an outage its
         * counter bits alone could not say where): never backwards */
        (void)ddmr_e2e_rx_resync_to(&d->rx_cmd, cmd_next);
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
    } else if (req == DDMR_REQ_SET_NODE_ID) {
        on_set_node_id(d, cmd_next);
    } else if (((req == DDMR_REQ_CLEAR_FAULT) || (req == DDMR_REQ_OPERATOR_CLEAR))
               && (d->state == (uint8_t)DDMR_DRIVE_FAULT)) {
        uint8_t why = (uint8_t)DDMR_REFUSAL_NONE;

        if (d->bus_off != 0u) {
            why = (uint8_t)DDMR_REFUSAL_BUS_OFF;
        } else if ((d->fault_causes != 0u)
                   && ((req == DDMR_REQ_OPERATOR_CLEAR) || ((d->fault_flags & DDMR_FAULT_HARDWARE_MASK) != 0u))) {
            why = (uint8_t)DDMR_REFUSAL_CAUSE_PRESENT;
        } else if ((req == DDMR_REQ_CLEAR_FAULT) && ((d->fault_flags & DDMR_FAULT_HARDWARE_MASK) != 0u)) {
            why = (uint8_t)DDMR_REFUSAL_OPERATOR_CLEAR_REQUIRED;
        } else {
            /* nothing holds the fault */
        }
        if (why != (uint8_t)DDMR_REFUSAL_NONE) {
            d->clear_refusal = why;
            counter_bump(&d->stats.clear_refusals);
            send_status(d, now, 0); /* the refusal and its reason at once */
        } else {
            d->fault_flags = 0u;
            d->clear_refusal = (uint8_t)DDMR_REFUSAL_NONE;
            set_state(d, (uint8_t)((d->power_pending != 0u) ? DDMR_DRIVE_INIT : DDMR_DRIVE_READY), now);
        }
    }
}

ddmr_drive_status_t ddmr_drive_board_faults(ddmr_drive_t *drive_p, uint16_t causes, uint32_t now)
{
    uint16_t rising;

    if ((causes & (uint16_t)~DDMR_FAULT_HARDWARE_MASK) != 0u) {
        return DDMR_DRIVE_E_ARG;
    }
    drive_p->last_now = now;
    rising = (uint16_t)(causes & (uint16_t)~drive_p->fault_causes);
    drive_p->fault_causes = causes;
    if (rising != 0u) {
        counter_bump(&drive_p->stats.hardware_faults);
        fault(drive_p, rising, now);
    }
    return DDMR_DRIVE_OK;
}

static ddmr_drive_status_t from_rx(ddmr_rx_status_t s)
{
    return (ddmr_drive_status_t)(-(int)s);
}

/* Count one E2E result of a frame past routing and DLC; returns nonzero when accepted. */
static int count_rx(ddmr_drive_t *d, ddmr_rx_status_t s, uint16_t lost)
{
    switch (s) {
    case DDMR_RX_OK:
        counter_bump(&d->rx.ok);
        return 1;
    case DDMR_RX_SKIP:
        counter_bump(&d->rx.counter_skip);
        d->rx.lost_frames += lost;
        return 1;
    case DDMR_RX_REPEAT:
        counter_bump(&d->rx.counter_repeat);
        break;
    case DDMR_RX_STALE:
        counter_bump(&d->rx.counter_stale);
        break;
    case DDMR_RX_WRONG_VERSION:
        counter_bump(&d->rx.wrong_version);
        break;
    case DDMR_RX_WRONG_SESSION:
        counter_bump(&d->rx.wrong_session);
        break;
    case DDMR_RX_WRONG_DLC:
        counter_bump(&d->rx.wrong_dlc);
        break;
    default:
        counter_bump(&d->rx.bad_crc);
        break;
    }
    return 0;
}

/* A ControllerSession: the session rules of ddmr_e2e_session_rx(), then what they mean for
 * the drive (a new controller session while RUNNING is a controller that restarted or
 * renewed: FAULT with CONTROLLER_REBOOT) and the reply. */
static ddmr_drive_status_t on_session(ddmr_drive_t *d, const ddmr_frame_t *f, uint32_t now)
{
    uint8_t events = 0u;
    uint8_t version = 0u;
    ddmr_rx_status_t s = ddmr_e2e_session_rx(&d->sess, (uint16_t)f->id, f->data, f->dlc, &events, &version);

    if (count_rx(d, s, 0u) == 0) {
        return from_rx(s);
    }
    if ((events & DDMR_SESSION_NEW) != 0u) {
        counter_bump(&d->rx.peer_reboots);
    }
    if ((events & DDMR_SESSION_PAIR) != 0u) {
        pair_changed(d);
    }
    d->bus_off = 0u; /* a frame got through: the bus is back */
    if ((events & DDMR_SESSION_NEW) != 0u) {
        /* whatever the controller commanded before is void */
        counter_bump(&d->stats.controller_reboots);
        if (d->state == (uint8_t)DDMR_DRIVE_RUNNING) {
            fault(d, (uint16_t)DDMR_FAULT_CONTROLLER_REBOOT, now);
        }
    }
    if ((events & DDMR_SESSION_REPLY) != 0u) {
        send_session(d, 1);
    }
    if (((events & DDMR_SESSION_PAIR) != 0u) && (d->sess.peer != 0u)) {
        /* the handshake is complete: the state and what the board is at once, not at the
         * next status period (the controller checks both and enables on them) */
        send_status(d, now, 0);
        send_identity(d);
    }
    return DDMR_DRIVE_OK;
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
    /* error-passive is not bus-off: the controller still sends and receives (counted only) */
    if ((a & DDMR_CAN_ERR_BUSOFF) != 0u) {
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
    ddmr_rx_status_t s;
    ddmr_e2e_rx_info_t info;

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
            && (cmd != DDMR_CMD_CONTROLLER_HEARTBEAT) && (cmd != DDMR_CMD_CONTROLLER_SESSION))) {
        counter_bump(&d->rx.unknown_id);
        return DDMR_DRIVE_E_UNKNOWN_ID;
    }
    if (frame_p->dlc != DDMR_FRAME_DLC) {
        counter_bump(&d->rx.wrong_dlc);
        return DDMR_DRIVE_E_WRONG_DLC;
    }
    b = frame_p->data;
    if (cmd == DDMR_CMD_CONTROLLER_SESSION) {
        return on_session(d, frame_p, now);
    }

    if (cmd == DDMR_CMD_CONTROLLER_HEARTBEAT) {
        s = ddmr_e2e_check(&d->rx_hb, &d->sess, (uint16_t)frame_p->id, b, frame_p->dlc,
                           (uint8_t)DDMR_COUNTER_BITS_CONTROLLER_HEARTBEAT, 0u, DDMR_E2E_VERSIONED, &info);
        if (count_rx(d, s, info.lost) == 0) {
            return from_rx(s);
        }
        d->bus_off = 0u; /* a frame got through: the bus is back */
        d->controller_state = (uint8_t)(b[5] & 0x0fu);
        d->last_hb_tick = now; /* it does not feed the command watchdog */
        return DDMR_DRIVE_OK;
    }

    if (cmd == DDMR_CMD_DRIVE_CONTROL) {
        s = ddmr_e2e_check(&d->rx_ctrl, &d->sess, (uint16_t)frame_p->id, b, frame_p->dlc,
                           (uint8_t)DDMR_COUNTER_BITS_DRIVE_CONTROL, 0u, 0u, &info);
        if (count_rx(d, s, info.lost) == 0) {
            return from_rx(s);
        }
        d->bus_off = 0u;
        on_control(d, (uint8_t)(b[3] >> 4),
                   (uint32_t)b[4] | ((uint32_t)b[5] << 8) | ((uint32_t)b[6] << 16) | ((uint32_t)b[7] << 24), now);
        return DDMR_DRIVE_OK;
    }

    /* WheelVoltageCmd: the freshness time bound counts in the drive's own periods:
     * sample_count (one per period; in lockstep emulation one per accepted command) */
    d->rx_undo = d->rx_cmd;
    s = ddmr_e2e_check_fresh(&d->rx_cmd, &d->sess, (uint16_t)frame_p->id, b, frame_p->dlc,
                             (uint8_t)DDMR_COUNTER_BITS_WHEEL_VOLTAGE_CMD, d->sample_count, 0u, &info);
    if (count_rx(d, s, info.lost) == 0) {
        return from_rx(s);
    }
    d->bus_off = 0u;
    if (d->cfg.max_cmd_mv >= 0) {
        int16_t u_r = (int16_t)(uint16_t)(b[4] | (uint16_t)((uint16_t)b[5] << 8));
        int16_t u_l = (int16_t)(uint16_t)(b[6] | (uint16_t)((uint16_t)b[7] << 8));

        if ((abs16(u_r) > d->cfg.max_cmd_mv) || (abs16(u_l) > d->cfg.max_cmd_mv)) {
            /* passed E2E but physically impossible: as if it never arrived */
            d->rx_cmd = d->rx_undo;
            if (s == DDMR_RX_SKIP) {
                d->rx.counter_skip -= 1u;
                d->rx.lost_frames -= info.lost;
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

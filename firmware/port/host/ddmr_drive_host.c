/* Host port of the drive-side protocol kit, for the ctypes binding (firmware/c_drive.py): frames
 * the kit sends are queued here for Python to take, or handed at once to a send callback
 * (a python-can bus) whose result the kit sees; the encoder counts are either set from
 * Python or read through an optional callback, and the lockstep plant step goes to an
 * optional callback (the plant emulator's physics).
 *
 * Time: by default every call takes `now` from the caller (lockstep and the tests drive the
 * clock). With ddmr_host_drive_use_monotonic() the port's clock is CLOCK_MONOTONIC scaled to
 * cfg.tick_hz, read through port.now, and the calls ignore the `now` handed in: the kit then
 * runs on a wall clock of its own, as on a board. The host stalling the emulator must not
 * show on that clock (an MCU's timer would have stood still with the MCU): with
 * ddmr_host_drive_set_stall_hold() every read of the clock that finds more than the given
 * ticks since the read before holds the clock for the excess, so the kit's clock never
 * runs backwards and never jumps by more than that. The gap is measured between the port's own reads: a hold measured by the caller
 * around its calls could overshoot by a preemption between its timestamp and the kit's read,
 * and set the kit's clock back behind a command it had just accepted (the kit's watchdog
 * then tripped at once, its command age saturated at 255 ms). */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */

#include <stddef.h>
#include <string.h>
#include <time.h>

#include "ddmr_drive.h"

#define HOST_QUEUE 64u

typedef void (*host_read_cb_t)(uint32_t *enc_r_p, uint32_t *enc_l_p);
typedef void (*host_advance_cb_t)(int32_t u_r_mv, int32_t u_l_mv);
/* Send one frame now (id, 8 data bytes); returns a DDMR_PORT_SEND_* code. */
typedef int32_t (*host_send_cb_t)(uint32_t id, const uint8_t *data_p);

typedef struct {
    ddmr_drive_t drive;
    ddmr_frame_t queue[HOST_QUEUE];
    uint32_t n_queued;
    uint32_t dropped;   /* frames sent while the queue was full (a test failure) */
    uint32_t enc_r;
    uint32_t enc_l;
    int32_t send_rc;    /* what send() returns (0, or a negative code to inject) */
    uint32_t n_advance; /* lockstep advance calls */
    int32_t adv_u_r_mv; /* the last one's voltage */
    int32_t adv_u_l_mv;
    host_read_cb_t read_cb;
    host_advance_cb_t advance_cb;
    host_send_cb_t send_cb; /* NULL: frames are queued for ddmr_host_drive_take() */
    uint32_t monotonic; /* 1: the calls read port.now (CLOCK_MONOTONIC), not their argument */
    uint32_t held;      /* ticks taken off CLOCK_MONOTONIC: the time an emulator was stalled */
    uint32_t stall_ticks; /* 0: no automatic hold; else a gap between two reads above this is held */
    uint32_t last_raw;    /* CLOCK_MONOTONIC ticks at the last read (stall_ticks != 0) */
    uint32_t have_raw;
    uint32_t holds;       /* reads that held the clock */
    int32_t store_rc;     /* what store_node_id returns (0: stored) */
    uint32_t stored_node_id; /* the last node ID stored (0xffffffff: none) */
} ddmr_host_drive_t;

/* The port's NVM: remembers the ID (a board writes its flash, then resets). */
static int32_t host_store_node_id(void *ctx, uint8_t node_id)
{
    ddmr_host_drive_t *h = (ddmr_host_drive_t *)ctx;

    if (h->store_rc == 0) {
        h->stored_node_id = node_id;
    }
    return h->store_rc;
}

/* CLOCK_MONOTONIC in ticks of tick_hz, wrapping at 2^32 (tick_hz <= 1e6, so microseconds x
 * tick_hz fits uint64 for half a million years of uptime). */
static uint32_t monotonic_ticks(uint32_t tick_hz)
{
    struct timespec ts;
    uint64_t us;

    (void)clock_gettime(CLOCK_MONOTONIC, &ts);
    us = ((uint64_t)ts.tv_sec * 1000000u) + ((uint64_t)ts.tv_nsec / 1000u);
    return (uint32_t)(us * tick_hz / 1000000u);
}

static uint32_t host_clock(ddmr_host_drive_t *h)
{
    uint32_t raw = monotonic_ticks(h->drive.cfg.tick_hz);

    if (h->stall_ticks != 0u) {
        uint32_t gap = raw - h->last_raw;

        if ((h->have_raw != 0u) && (gap > h->stall_ticks) && (gap < 0x80000000u)) {
            h->held = h->held + (gap - h->stall_ticks);
            h->holds = h->holds + 1u;
        }
        h->last_raw = raw;
        h->have_raw = 1u;
    }
    return (uint32_t)(raw - h->held);
}

static uint32_t host_now(void *ctx)
{
    return host_clock((ddmr_host_drive_t *)ctx);
}

/* The tick a call runs at: the caller's, or the port's clock. */
static uint32_t host_tick(const ddmr_host_drive_t *h, uint32_t now)
{
    return (h->monotonic != 0u) ? ddmr_drive_now(&h->drive) : now;
}

static int32_t host_send(void *ctx, const ddmr_frame_t *frame_p)
{
    ddmr_host_drive_t *h = (ddmr_host_drive_t *)ctx;

    if (h->send_rc < 0) {
        return h->send_rc;
    }
    if (h->send_cb != NULL) {
        /* the bus's own verdict reaches the kit: it counts failures and goes bus-off itself */
        return h->send_cb(frame_p->id, frame_p->data);
    }
    if (h->n_queued < HOST_QUEUE) {
        h->queue[h->n_queued] = *frame_p;
        h->n_queued++;
    } else {
        h->dropped++;
    }
    return DDMR_PORT_SEND_OK;
}

static void host_read(void *ctx, uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    ddmr_host_drive_t *h = (ddmr_host_drive_t *)ctx;

    if (h->read_cb != NULL) {
        h->read_cb(enc_r_p, enc_l_p);
    } else {
        *enc_r_p = h->enc_r;
        *enc_l_p = h->enc_l;
    }
}

static void host_advance(void *ctx, int16_t u_r_mv, int16_t u_l_mv)
{
    ddmr_host_drive_t *h = (ddmr_host_drive_t *)ctx;

    h->n_advance++;
    h->adv_u_r_mv = u_r_mv;
    h->adv_u_l_mv = u_l_mv;
    if (h->advance_cb != NULL) {
        h->advance_cb(u_r_mv, u_l_mv);
    }
}

size_t ddmr_host_drive_size(void);
int32_t ddmr_host_drive_init(ddmr_host_drive_t *h, uint32_t node_id, uint32_t session, uint32_t lockstep,
                             uint32_t tick_hz, uint32_t watchdog_ticks, uint32_t lost_enabled, uint32_t lost_ticks,
                             uint32_t status_ticks, int32_t max_cmd_mv, host_read_cb_t read_cb,
                             host_advance_cb_t advance_cb);
void ddmr_host_drive_set_encoders(ddmr_host_drive_t *h, uint32_t enc_r, uint32_t enc_l);
void ddmr_host_drive_use_monotonic(ddmr_host_drive_t *h, uint32_t on);
void ddmr_host_drive_set_send_cb(ddmr_host_drive_t *h, host_send_cb_t send_cb);
uint32_t ddmr_host_drive_now(ddmr_host_drive_t *h);
void ddmr_host_drive_set_stall_hold(ddmr_host_drive_t *h, uint32_t ticks);
void ddmr_host_drive_holds(const ddmr_host_drive_t *h, uint32_t *holds_p, uint32_t *held_p);
void ddmr_host_drive_set_send_rc(ddmr_host_drive_t *h, int32_t rc);
uint32_t ddmr_host_drive_take(ddmr_host_drive_t *h, uint32_t *ids_p, uint8_t *data_p, uint32_t max);
int32_t ddmr_host_drive_rx(ddmr_host_drive_t *h, uint32_t id, uint32_t dlc, uint32_t flags, const uint8_t *data_p,
                           uint32_t now);
void ddmr_host_drive_boot(ddmr_host_drive_t *h, uint32_t now);
void ddmr_host_drive_set_self_test(ddmr_host_drive_t *h, uint32_t on);
int32_t ddmr_host_drive_set_identity(ddmr_host_drive_t *h, uint32_t firmware_version, uint32_t hardware_revision,
                                     uint32_t counts_per_rev, uint32_t supply_mv);
void ddmr_host_drive_power_ok(ddmr_host_drive_t *h, uint32_t now);
void ddmr_host_drive_can_status(ddmr_host_drive_t *h, uint32_t can_state, uint32_t tec, uint32_t rec, uint32_t now);
int32_t ddmr_host_drive_board_faults(ddmr_host_drive_t *h, uint32_t causes, uint32_t now);
void ddmr_host_drive_set_store_rc(ddmr_host_drive_t *h, int32_t rc);
void ddmr_host_drive_poll(ddmr_host_drive_t *h, uint32_t now);
void ddmr_host_drive_period(ddmr_host_drive_t *h, uint32_t now);
void ddmr_host_drive_words(const ddmr_host_drive_t *h, int32_t *out_p);
void ddmr_host_drive_counters(const ddmr_host_drive_t *h, uint32_t *out_p);

size_t ddmr_host_drive_size(void)
{
    return sizeof(ddmr_host_drive_t);
}

int32_t ddmr_host_drive_init(ddmr_host_drive_t *h, uint32_t node_id, uint32_t session, uint32_t lockstep,
                             uint32_t tick_hz, uint32_t watchdog_ticks, uint32_t lost_enabled, uint32_t lost_ticks,
                             uint32_t status_ticks, int32_t max_cmd_mv, host_read_cb_t read_cb,
                             host_advance_cb_t advance_cb)
{
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;

    memset(h, 0, sizeof(*h));
    h->stored_node_id = 0xffffffffu;
    if (node_id > 0xffu) {
        return DDMR_DRIVE_E_ARG;
    }
    h->read_cb = read_cb;
    h->advance_cb = advance_cb;
    cfg.node_id = (uint8_t)node_id;
    cfg.session = session;
    cfg.lockstep = (uint8_t)(lockstep != 0u);
    cfg.controller_lost_enabled = (uint8_t)(lost_enabled != 0u);
    cfg.tick_hz = tick_hz;
    cfg.watchdog_ticks = watchdog_ticks;
    cfg.controller_lost_ticks = lost_ticks;
    cfg.status_ticks = status_ticks;
    cfg.max_cmd_mv = max_cmd_mv;
    cfg.self_test = 0u; /* ddmr_host_drive_set_self_test() before the boot */
    /* ddmr_host_drive_set_identity() before the boot; these pass the kit's checks */
    cfg.firmware_version = 0x0400u;
    cfg.hardware_revision = 0u;
    cfg.counts_per_rev = 65536u;
    cfg.supply_mv = 24000u;
    port.send = host_send;
    port.read_encoders = host_read;
    port.advance = host_advance;
    port.now = host_now;
    port.store_node_id = host_store_node_id;
    port.ctx = h;
    return (int32_t)ddmr_drive_init(&h->drive, &cfg, &port);
}

void ddmr_host_drive_set_encoders(ddmr_host_drive_t *h, uint32_t enc_r, uint32_t enc_l)
{
    h->enc_r = enc_r;
    h->enc_l = enc_l;
}

void ddmr_host_drive_use_monotonic(ddmr_host_drive_t *h, uint32_t on)
{
    h->monotonic = (on != 0u) ? 1u : 0u;
}

void ddmr_host_drive_set_send_cb(ddmr_host_drive_t *h, host_send_cb_t send_cb)
{
    h->send_cb = send_cb;
}

/* The port's clock (CLOCK_MONOTONIC at tick_hz, less the held ticks), whichever clock the
 * calls use; a read like the kit's own (it may hold the clock). */
uint32_t ddmr_host_drive_now(ddmr_host_drive_t *h)
{
    return host_clock(h);
}

/* Hold the clock for every gap between two of its reads longer than `ticks` (0: off). */
void ddmr_host_drive_set_stall_hold(ddmr_host_drive_t *h, uint32_t ticks)
{
    h->stall_ticks = ticks;
    h->have_raw = 0u;
}

/* How often the clock was held, and by how many ticks in all. */
void ddmr_host_drive_holds(const ddmr_host_drive_t *h, uint32_t *holds_p, uint32_t *held_p)
{
    *holds_p = h->holds;
    *held_p = h->held;
}

void ddmr_host_drive_set_send_rc(ddmr_host_drive_t *h, int32_t rc)
{
    h->send_rc = rc;
}

uint32_t ddmr_host_drive_take(ddmr_host_drive_t *h, uint32_t *ids_p, uint8_t *data_p, uint32_t max)
{
    uint32_t n = (h->n_queued < max) ? h->n_queued : max;
    uint32_t i;

    for (i = 0u; i < n; i++) {
        ids_p[i] = h->queue[i].id;
        memcpy(&data_p[8u * i], h->queue[i].data, 8u);
    }
    h->n_queued = 0u;
    return n;
}

int32_t ddmr_host_drive_rx(ddmr_host_drive_t *h, uint32_t id, uint32_t dlc, uint32_t flags, const uint8_t *data_p,
                           uint32_t now)
{
    ddmr_frame_t f;

    memset(&f, 0, sizeof(f));
    f.id = id;
    f.dlc = (uint8_t)((dlc > 8u) ? 8u : dlc);
    f.flags = (uint8_t)flags;
    memcpy(f.data, data_p, f.dlc);
    if (dlc > 8u) {
        /* a longer payload than classic CAN carries (python-can allows it): never DLC 8 */
        f.dlc = 9u;
    }
    return (int32_t)ddmr_drive_rx(&h->drive, &f, host_tick(h, now));
}

void ddmr_host_drive_boot(ddmr_host_drive_t *h, uint32_t now)
{
    ddmr_drive_boot(&h->drive, host_tick(h, now));
}

/* DriveIdentity / DriveConstants: the config's firmware_version, hardware_revision,
 * counts_per_rev and supply_mv (checked as ddmr_drive_init checks them). */
int32_t ddmr_host_drive_set_identity(ddmr_host_drive_t *h, uint32_t firmware_version, uint32_t hardware_revision,
                                     uint32_t counts_per_rev, uint32_t supply_mv)
{
    if ((firmware_version > 0xffffu) || (hardware_revision > 0xffu) || (counts_per_rev == 0u)
        || (counts_per_rev > 0xffffffu) || (supply_mv == 0u) || (supply_mv > 0xffffu)) {
        return (int32_t)DDMR_DRIVE_E_ARG;
    }
    h->drive.cfg.firmware_version = (uint16_t)firmware_version;
    h->drive.cfg.hardware_revision = (uint8_t)hardware_revision;
    h->drive.cfg.counts_per_rev = counts_per_rev;
    h->drive.cfg.supply_mv = (uint16_t)supply_mv;
    return 0;
}

/* Boot into the self-test (cfg.self_test): INIT until ddmr_host_drive_power_ok(). */
void ddmr_host_drive_set_self_test(ddmr_host_drive_t *h, uint32_t on)
{
    h->drive.cfg.self_test = (uint8_t)(on != 0u);
}

void ddmr_host_drive_power_ok(ddmr_host_drive_t *h, uint32_t now)
{
    ddmr_drive_power_ok(&h->drive, host_tick(h, now));
}

void ddmr_host_drive_can_status(ddmr_host_drive_t *h, uint32_t can_state, uint32_t tec, uint32_t rec, uint32_t now)
{
    ddmr_drive_can_status(&h->drive, (uint8_t)(can_state & 0xffu), (uint8_t)(tec > 255u ? 255u : tec),
                          (uint8_t)(rec > 255u ? 255u : rec), host_tick(h, now));
}

void ddmr_host_drive_set_store_rc(ddmr_host_drive_t *h, int32_t rc)
{
    h->store_rc = rc;
}

int32_t ddmr_host_drive_board_faults(ddmr_host_drive_t *h, uint32_t causes, uint32_t now)
{
    if (causes > 0xffffu) {
        return (int32_t)DDMR_DRIVE_E_ARG;
    }
    return (int32_t)ddmr_drive_board_faults(&h->drive, (uint16_t)causes, host_tick(h, now));
}

void ddmr_host_drive_poll(ddmr_host_drive_t *h, uint32_t now)
{
    ddmr_drive_poll(&h->drive, host_tick(h, now));
}

void ddmr_host_drive_period(ddmr_host_drive_t *h, uint32_t now)
{
    ddmr_drive_period(&h->drive, host_tick(h, now));
}

/* state, fault_flags, u_r_mv, u_l_mv, echo, sample_count, started, bus_off, controller_state,
 * n_advance, adv_u_r_mv, adv_u_l_mv, dropped, can_state, fault_causes, clear_refusal */
void ddmr_host_drive_words(const ddmr_host_drive_t *h, int32_t *out_p)
{
    const ddmr_drive_t *d = &h->drive;

    out_p[0] = d->state;
    out_p[1] = d->fault_flags;
    out_p[2] = d->u_r_mv;
    out_p[3] = d->u_l_mv;
    out_p[4] = d->echo;
    out_p[5] = (int32_t)(d->sample_count & 0x7fffffffu);
    out_p[6] = d->started;
    out_p[7] = d->bus_off;
    out_p[8] = d->controller_state;
    out_p[9] = (int32_t)h->n_advance;
    out_p[10] = h->adv_u_r_mv;
    out_p[11] = h->adv_u_l_mv;
    out_p[12] = (int32_t)h->dropped;
    out_p[13] = d->can_state;
    out_p[14] = d->fault_causes;
    out_p[15] = d->clear_refusal;
    out_p[16] = (int32_t)h->stored_node_id;
}

/* ddmr_drive_rx_counters_t then ddmr_drive_stats_t, field by field (17 + 13 words). */
void ddmr_host_drive_counters(const ddmr_host_drive_t *h, uint32_t *out_p)
{
    memcpy(out_p, &h->drive.rx, sizeof(h->drive.rx));
    memcpy(&out_p[sizeof(h->drive.rx) / sizeof(uint32_t)], &h->drive.stats, sizeof(h->drive.stats));
}

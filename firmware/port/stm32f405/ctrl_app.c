/* ctrl_app.c - the controller board's app: the fixed-point controller (fm_controller.h) on
 * the ddmr bus, protocol v5 through the exported C (ddmr.h pack/unpack, ddmr_e2e.h sessions,
 * E2E receive state, sealing), on the hardware layer of ctrl_board.h. What it does on the
 * bus is what the SocketCAN node (../socketcan/fm_can_node.c) does in realtime mode, cut to
 * an MCU: no heap, no floating point, no C library beyond memset/memcpy, time in ticks of
 * the 1 kHz timer.
 *
 * - ctrl_app_can_rx(): the CAN receive interrupt's body. Copies the frame into a
 *   single-producer single-consumer ring (16 entries), nothing else.
 * - ctrl_app_tick(): the 1 kHz timer interrupt's body (below the CAN lines). Every protocol
 *   and controller call happens here, in this order: the CAN status register (bus-off:
 *   SAFE_STOP, the transmit queue dropped); every frame of the ring through the receive
 *   checks (a DriveSession by the session rules, answered at once when they say so; a data
 *   frame by E2E, EncoderFeedback with the freshness time bound); each accepted feedback
 *   runs fm_tick (lost periods first, from the 12-bit sample count, on interpolated counts,
 *   at most APP_MAX_CATCH_UP per frame) and sends its WheelVoltageCmd; no feedback for
 *   3 ticks: HOLD (the last command again, every tick), for 25: SAFE_STOP (0 V commands),
 *   for 1843 (0.9 x 2048 periods): the session renewed (S + 1, a ControllerSession at once);
 *   ControllerSession + ControllerHeartbeat every 100 ticks; the drive's state machine:
 *   CLEAR_FAULT for a communication fault (at most 5 in any 10 s; a hardware fault waits
 *   for an operator), ENABLE once READY and its DriveIdentity / DriveConstants agree with
 *   this robot (requests repeated every 100 ticks until the state changes), DISABLE for a
 *   drive found RUNNING before this node enabled it; last, the IWDG feed.
 * - the host link (docs/PROTOCOL.md "Host link and parameter service"; hil.controller_node's
 *   and hil.param_service's rules): a second session state, the same own session (a renewal
 *   renews both). The host opens it: nothing goes out on it until a host's HostSession hello
 *   arrives; that hello is answered at once, and from then on ControllerHostSession and
 *   ControllerStatus (state, the last refused commit's code, the active set's signature) go
 *   with every ControllerHeartbeat. Each accepted ParamRequest runs one fm_params op and its
 *   ParamResponse goes out in the same tick (value: READ / READ_STAGED / WRITE the word, the
 *   staged one after a WRITE; COMMIT OK and DISCARD the signature; CRC_MISMATCH the staged
 *   set's CRC; REFUSED the check's code; else 0). A COMMIT is taken only while the drive is
 *   neither RUNNING nor asked to by this app (else NOT_DISABLED); the set it took is bound
 *   (fm_init) at the next tick boundary, before any feedback can run the controller: the next
 *   feedback is the controller's tick 0 (no ENABLE goes out while a bind is pending). Built
 *   with APP_AWAIT_PARAMS=1, no ENABLE goes out before a commit succeeded.
 * - the reference and state streams (docs/PROTOCOL.md "Reference and state streams"; the
 *   SocketCAN node's --reference host in realtime mode, hil.controller_node's reference
 *   "host"): RefSample and VelocitySetpoint through the host link's E2E checks into an
 *   fm_refstream_t (fm_refstream.h, the C twin of firmware_model/refstream.py), each part
 *   filed against the next outer tick; each outer tick's reference is fm_ref_next for outer
 *   tick k_ref / N (never one already taken; no lockstep wait: a sample not in at its tick
 *   is missing and extrapolated, 10 in a row or 50 ticks without a setpoint the controlled
 *   stop). The enable gate: no ENABLE, and no controller step (feedback is checked and
 *   counted in fb_gated), before the host's stream began (outer tick 0's sample complete,
 *   or a setpoint): the controller's tick 0 is the first feedback after it, so the run's
 *   time starts with the host's; the gate stays open until a bind restarts the controller
 *   (then the stream restarts at the start pose). After each feedback that ran an outer
 *   tick, once a host is known: StatePose, StateHeading, StateWheels, StateEso, one counter
 *   for the four. A bound set whose outer rate the stream does not take (outside 10 ..
 *   10000 Hz): never enabled (ref_cfg_err).
 * - main(): the hardware, the session from flash, the configuration, the interrupts; then
 *   board_idle() for ever.
 *
 * The reference is the host's by default: a build option, since the board has no setup
 * file or command line to choose at run time and the parameter set (fm_params) has no word
 * for it, and since the choice decides what the drive waits for from power-up. Built with
 * APP_REFERENCE_HOST=0 it is compiled in (app_reference: the robot stands still at its
 * start pose; a planner replaces that one function), the drive enables without a host,
 * RefSample / VelocitySetpoint are checked, counted (ref_ignored) and dropped, no state
 * stream goes out, and nothing of fm_refstream is linked.
 */
#include <stddef.h>
#include <stdint.h>

#include "ctrl_app.h"
#include "ctrl_board.h"
#include "ddmr.h"
#include "ddmr_e2e.h"
#include "fm_controller.h"
#include "fm_params.h"
#include "fm_refstream.h"

extern const fm_config_t FM_CONFIG_PAPER; /* generated (firmware.cgen): the paper's robot */

#ifndef APP_AWAIT_PARAMS
#define APP_AWAIT_PARAMS 0 /* 1: no ENABLE before a host's commit succeeded */
#endif
#ifndef APP_REFERENCE_HOST
#define APP_REFERENCE_HOST 1 /* 0: the compiled-in reference (app_reference), the host's counted and dropped */
#endif

/* Protocol timing (docs/PROTOCOL.md "Timing"), in 1 kHz ticks = inner periods. */
#define APP_FB_HOLD_TICKS 3u
#define APP_SAFE_STOP_TICKS 25u
#define APP_AMBIGUOUS_TICKS 1843u /* 0.9 x 2048 periods: beyond the 12-bit sample count */
#define APP_PERIODIC_TICKS 100u   /* ControllerSession + ControllerHeartbeat */
#define APP_REQUEST_TICKS 100u    /* start-up requests repeated */
#define APP_AUTO_CLEAR_MAX 5u
#define APP_AUTO_CLEAR_WINDOW_TICKS 10000u
#define APP_MAX_CATCH_UP 16 /* fm_ticks re-run for one frame at most: 16 x ~3,000 cycles */
/* The robot this build is for (the drive's DriveConstants must agree before ENABLE). */
#define APP_COUNTS_PER_REV 65536u
#define APP_SUPPLY_MV 24000u
/* Plausibility: at most 333.8 counts per drive period elapsed (docs/PROTOCOL.md), x 10. */
#define APP_MAX_COUNTS_X10 3338
#define APP_HARDWARE_FAULTS 0x0FCu /* fault_flags bits 2-7: the operator's to clear */
#define APP_RX_RING 16u /* a power of two; a period brings 2 drive frames and at most a host sample (5) */
#define ENC_MASK 0xFFFFFFu         /* the controller's uint24 counts */
#define SAMPLE_MOD 4096            /* 2^DDMR_SAMPLE_COUNT_BITS */

static fm_state_t fm;
static ddmr_e2e_session_t sess;
static ddmr_e2e_rx_state_t rx_status, rx_fb, rx_diag, rx_ident, rx_const;
static uint32_t cmd_n, ctl_n, hb_n;
static uint8_t session_counter;
static uint8_t node_id;

/* The host link: the host's session as learnt (own: the drive link's, kept equal), the
 * ParamRequest stream, n of the next ParamResponse / ControllerStatus. */
static ddmr_e2e_session_t host_sess;
static ddmr_e2e_rx_state_t rx_param;
static uint32_t resp_n, cstat_n;
static uint8_t host_session_counter;
/* The parameter set (factory: FM_CONFIG_PAPER) and the configuration fm is bound to; a
 * commit writes its configuration into cfg_live and sets bind_pending: fm_init runs at the
 * next tick boundary (bind_committed), or before the first fm_tick if one came sooner. */
static fm_params_t params;
static fm_config_t cfg_live;
static uint8_t bind_pending;
/* The host's reference (APP_REFERENCE_HOST): the stream (fm_refstream.h), its two E2E
 * streams, the reference of the current outer tick, the next outer tick's index, n of the
 * next state tick (one counter for its four frames), an outer tick run since the last state,
 * saturation since the last state, the enable gate once open. */
static fm_refstream_t rs;
static ddmr_e2e_rx_state_t rx_ref, rx_vel;
static fm_ref_t ref_cur;
static uint32_t ref_j_next;
static uint32_t state_n;
static uint8_t outer_pending;
static uint8_t sat_since_state;
static uint8_t ref_began;

static board_frame_t rx_ring[APP_RX_RING];
static volatile uint32_t rx_head;    /* the CAN receive interrupt only */
static volatile uint32_t rx_tail;    /* the tick only */
static volatile uint32_t rx_dropped; /* the CAN receive interrupt only */

static ctrl_app_stats_t st;
static uint32_t now;
static uint32_t next_periodic;
static uint32_t next_request;
static uint8_t bus_off;
static uint8_t rebase;    /* the drive rebooted: its next feedback continues from the last counts */
static uint8_t ambiguous; /* the outage outgrew the sample count: the gap is sized by time */
static uint8_t have_ident;
static uint8_t have_const;
static uint8_t ident_ok;
static uint8_t requested_enable; /* an ENABLE went out since the drive was last READY */
static int16_t last_mv[2];
static uint32_t auto_clear_at[APP_AUTO_CLEAR_MAX];
static uint32_t auto_clear_head;
static uint32_t auto_clear_n;

typedef struct {
    uint8_t have;
    uint32_t enc_r; /* uint24 counts of the last accepted feedback */
    uint32_t enc_l;
    uint16_t raw_r; /* its 16-bit wire counts */
    uint16_t raw_l;
    uint16_t sample_count;
    uint32_t t_rx; /* the tick it was taken */
} last_fb_t;
static last_fb_t last;
static uint32_t k_ref;

/* The compiled-in reference: stand still at the start pose (0, 0, heading 0). */
static void app_reference(uint32_t k, fm_ref_t *ref_p)
{
    (void)k;
    ref_p->x_r = 0;
    ref_p->y_r = 0;
    ref_p->th_r = 0u;
    ref_p->v_r = 0;
    ref_p->w_r = 0;
}

/* ((a - b + mod/2) mod mod) - mod/2 for mod = 2^bits: the wrap-safe difference. */
static int32_t wrap_diff(uint32_t a, uint32_t b, uint32_t mask)
{
    uint32_t half = (mask >> 1) + 1u;
    return (int32_t)((a - b + half) & mask) - (int32_t)half;
}

static int32_t floor_div(int32_t a, int32_t b) /* b > 0 */
{
    int32_t q = a / b;
    return ((a % b) != 0 && a < 0) ? q - 1 : q;
}

static void send(uint8_t cmd, const uint8_t *data_p)
{
    board_frame_t f;
    uint32_t i;

    f.id = (uint16_t)DDMR_FRAME_ID(node_id, cmd);
    f.dlc = (uint8_t)DDMR_FRAME_DLC;
    f.flags = 0u;
    for (i = 0u; i < 8u; i++) {
        f.data[i] = data_p[i];
    }
    if (board_can_send(&f) != BOARD_SEND_OK) {
        st.send_errors++;
    }
}

/* The pair (own session, the drive's) changed: every stream restarts at n 0. */
static void pair_changed(void)
{
    ddmr_e2e_rx_reset(&rx_status);
    ddmr_e2e_rx_reset(&rx_fb);
    ddmr_e2e_rx_reset(&rx_diag);
    ddmr_e2e_rx_reset(&rx_ident);
    ddmr_e2e_rx_reset(&rx_const);
    cmd_n = 0u;
    ctl_n = 0u;
    hb_n = 0u;
}

static void send_session(int reply)
{
    uint8_t d[8];

    ddmr_e2e_session_frame(&sess, (uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_SESSION), session_counter,
                           reply, d);
    session_counter = (uint8_t)(session_counter + 1u);
    send(DDMR_CMD_CONTROLLER_SESSION, d);
}

/* The host link's pair changed: its streams restart at n 0. */
static void host_pair_changed(void)
{
    ddmr_e2e_rx_reset(&rx_param);
    ddmr_e2e_rx_reset(&rx_ref);
    ddmr_e2e_rx_reset(&rx_vel);
    resp_n = 0u;
    cstat_n = 0u;
    state_n = 0u;
}

/* ControllerHostSession: once in answer to a host's hello, then with every heartbeat while a
 * host is known (the host opens the link: nothing goes out on it before). */
static void send_host_session(int reply)
{
    uint8_t d[8];

    if ((reply == 0) && (host_sess.peer == 0u)) {
        return;
    }
    ddmr_e2e_session_frame(&host_sess, (uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HOST_SESSION),
                           host_session_counter, reply, d);
    host_session_counter = (uint8_t)(host_session_counter + 1u);
    send(DDMR_CMD_CONTROLLER_HOST_SESSION, d);
}

/* ControllerStatus (once a host is known): the state, the config check's code, the signature. */
static void send_controller_status(void)
{
    struct ddmr_controller_status_t m;
    uint8_t d[8];
    uint32_t n;

    if (host_sess.peer == 0u) {
        return;
    }
    n = cstat_n++;
    (void)ddmr_controller_status_init(&m);
    m.counter = (uint8_t)(n & 0xFFu);
    m.state = st.ctrl_state;
    m.cfg_err = (uint8_t)(st.param_cfg_err & 0x1Fu);
    m.param_signature = st.param_signature;
    (void)ddmr_controller_status_pack(d, &m, sizeof d);
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_STATUS), d, n, host_sess.own,
                     host_sess.peer);
    send(DDMR_CMD_CONTROLLER_STATUS, d);
}

static void send_command(int16_t mv_r, int16_t mv_l)
{
    struct ddmr_wheel_voltage_cmd_t m;
    uint8_t d[8];
    uint32_t n;

    last_mv[0] = mv_r;
    last_mv[1] = mv_l;
    if (sess.peer == 0u) {
        return; /* no drive session known: nothing it could check */
    }
    n = cmd_n++;
    (void)ddmr_wheel_voltage_cmd_init(&m);
    m.counter = (uint16_t)(n & 0xFFFu);
    m.enable = 1u;
    m.mode = (uint8_t)DDMR_WHEEL_VOLTAGE_CMD_MODE_VOLTAGE_CHOICE;
    m.u_r = mv_r;
    m.u_l = mv_l;
    (void)ddmr_wheel_voltage_cmd_pack(d, &m, sizeof d);
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_WHEEL_VOLTAGE_CMD), d, n, sess.own, sess.peer);
    send(DDMR_CMD_WHEEL_VOLTAGE_CMD, d);
    st.cmds_sent++;
}

static void send_request(uint8_t req)
{
    struct ddmr_drive_control_t m;
    uint8_t d[8];
    uint32_t n;

    if (sess.peer == 0u) {
        return;
    }
    n = ctl_n++;
    (void)ddmr_drive_control_init(&m);
    m.counter = (uint16_t)(n & 0xFFFu);
    m.request = req;
    m.cmd_next = cmd_n; /* an ENABLE resyncs the drive's command stream to it */
    (void)ddmr_drive_control_pack(d, &m, sizeof d);
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONTROL), d, n, sess.own, sess.peer);
    send(DDMR_CMD_DRIVE_CONTROL, d);
}

static void send_heartbeat(void)
{
    struct ddmr_controller_heartbeat_t m;
    uint8_t d[8];
    uint32_t n;

    send_session(0);
    if (sess.peer == 0u) {
        return;
    }
    n = hb_n++;
    (void)ddmr_controller_heartbeat_init(&m);
    m.counter = (uint8_t)(n & 0xFFu);
    m.protocol_version = (uint8_t)DDMR_PROTOCOL_VERSION;
    m.session_low = (uint8_t)(sess.own & 0xFFu);
    m.state = st.ctrl_state;
    m.fb_timeouts = (uint8_t)(st.fb_timeouts & 0xFFu);
    m.deadline_misses = (uint8_t)(board_overruns() & 0xFFu);
    (void)ddmr_controller_heartbeat_pack(d, &m, sizeof d);
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HEARTBEAT), d, n, sess.own, sess.peer);
    send(DDMR_CMD_CONTROLLER_HEARTBEAT, d);
}

/* The heartbeat's period: ControllerSession + ControllerHeartbeat, then (a host known) the
 * host link's ControllerHostSession + ControllerStatus. */
static void send_periodic(void)
{
    send_heartbeat();
    send_host_session(0);
    send_controller_status();
}

static void safe_stop(void)
{
    if (st.ctrl_state != (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_SAFE_STOP_CHOICE) {
        st.safe_stops++;
    }
    st.ctrl_state = (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_SAFE_STOP_CHOICE;
}

/* The enable gate of the host's reference (the SocketCAN node's reference_ready): open
 * once the host's stream began (outer tick 0's sample complete, or a velocity setpoint) and
 * open from then on (a re-enable after a fault), until a bind restarts the controller;
 * always open, built with the compiled-in reference; never with an outer rate the stream
 * does not take. Its opening asks for the ENABLE at once. */
static int reference_ready(void)
{
    if (APP_REFERENCE_HOST == 0) {
        return 1;
    }
    if ((ref_began == 0u) && (st.ref_cfg_err == 0u) &&
        (fm_ref_has_sample(&rs, 0u) || (rs.mode == (uint8_t)FM_REF_VELOCITY))) {
        ref_began = 1u;
        next_request = now; /* ENABLE now, not at the next repeat */
    }
    return ((st.ref_cfg_err == 0u) && (ref_began != 0u)) ? 1 : 0;
}

/* ENABLE only a drive whose identity and constants arrived and agree with this robot, with
 * no committed set waiting for its bind (and, built with APP_AWAIT_PARAMS=1, after a commit),
 * once the host's reference began (APP_REFERENCE_HOST). */
static int may_enable(void)
{
    return (have_ident != 0u) && (have_const != 0u) && (ident_ok != 0u) && (st.drive_mismatch == 0u) &&
           (bind_pending == 0u) && ((APP_AWAIT_PARAMS == 0) || (st.param_commits > 0u)) && (reference_ready() != 0);
}

/* CLEAR_FAULT for a communication fault, at most APP_AUTO_CLEAR_MAX in any window. */
static void auto_clear(void)
{
    while ((auto_clear_n > 0u) && ((uint32_t)(now - auto_clear_at[auto_clear_head]) >= APP_AUTO_CLEAR_WINDOW_TICKS)) {
        auto_clear_head = (auto_clear_head + 1u) % APP_AUTO_CLEAR_MAX;
        auto_clear_n--;
    }
    if (auto_clear_n >= APP_AUTO_CLEAR_MAX) {
        st.auto_clear_limit_hits++;
        return;
    }
    auto_clear_at[(auto_clear_head + auto_clear_n) % APP_AUTO_CLEAR_MAX] = now;
    auto_clear_n++;
    st.auto_clears++;
    send_request((uint8_t)DDMR_DRIVE_CONTROL_REQUEST_CLEAR_FAULT_CHOICE);
}

/* The drive's state machine: what to request now (every APP_REQUEST_TICKS, or at once on a
 * change of its state). */
static void request_for_state(uint16_t fault_flags)
{
    if (st.drive_state == (int8_t)DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE) {
        if ((fault_flags & APP_HARDWARE_FAULTS) == 0u) {
            auto_clear();
        }
    } else if (st.drive_state == (int8_t)DDMR_DRIVE_STATUS_STATE_READY_CHOICE) {
        if (may_enable() != 0) {
            requested_enable = 1u;
            send_request((uint8_t)DDMR_DRIVE_CONTROL_REQUEST_ENABLE_CHOICE);
        }
    } else if ((st.drive_state == (int8_t)DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE) && (requested_enable == 0u)) {
        send_request((uint8_t)DDMR_DRIVE_CONTROL_REQUEST_DISABLE_CHOICE); /* someone else's run */
    } else {
        /* INIT: wait; RUNNING after our ENABLE: nothing to ask */
    }
    next_request = now + APP_REQUEST_TICKS;
}

static uint16_t drive_fault_flags;

static void on_status(const struct ddmr_drive_status_t *s_p)
{
    int8_t prev = st.drive_state;

    st.drive_state = (int8_t)s_p->state;
    drive_fault_flags = s_p->fault_flags;
    if (st.drive_state == (int8_t)DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE) {
        if (requested_enable != 0u) {
            st.enabled = 1u;
        }
    } else if (st.drive_state == (int8_t)DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE) {
        if (prev != st.drive_state) {
            st.drive_faults++;
        }
        requested_enable = 0u;
    } else {
        requested_enable = 0u;
    }
    if (prev != st.drive_state) {
        request_for_state(drive_fault_flags);
    }
}

static void on_drive_ident(const uint8_t *data_p, uint8_t is_ident)
{
    if (is_ident != 0u) {
        struct ddmr_drive_identity_t m;

        (void)ddmr_drive_identity_unpack(&m, data_p, 8u);
        have_ident = 1u;
        if (m.protocol_version != (uint8_t)DDMR_PROTOCOL_VERSION) {
            st.drive_mismatch = 1u;
        }
    } else {
        struct ddmr_drive_constants_t m;

        (void)ddmr_drive_constants_unpack(&m, data_p, 8u);
        have_const = 1u;
        if ((m.counts_per_rev != APP_COUNTS_PER_REV) || (m.supply_mv != (uint16_t)APP_SUPPLY_MV)) {
            st.drive_mismatch = 1u;
        }
    }
    ident_ok = (st.drive_mismatch == 0u) ? 1u : 0u;
}

/* Drive periods since the last feedback used (1: none lost): the sample count difference,
 * exact below 2048 periods; after a drive reboot or an outage that outgrew it, the time. */
static uint32_t fb_gap(uint16_t sample_count)
{
    uint32_t by_time = now - last.t_rx;
    uint32_t d;

    if (by_time < 1u) {
        by_time = 1u;
    }
    if ((rebase != 0u) || (ambiguous != 0u)) {
        return by_time;
    }
    d = ((uint32_t)sample_count - (uint32_t)last.sample_count) & (uint32_t)(SAMPLE_MOD - 1);
    return (d == 0u) ? (uint32_t)SAMPLE_MOD : d;
}

volatile ctrl_cycles_t ctrl_cycles; /* ctrl_app.h: the tick writes it, a debugger reads it */

/* The host's reference for the outer tick about to run: outer tick k_ref / N (never one
 * already taken), hil.controller_node.ControllerNode._ref in realtime mode (no wait). */
static void host_reference(void)
{
    uint32_t j = k_ref / cfg_live.inner_per_outer;

    if (j < ref_j_next) {
        j = ref_j_next;
    }
    fm_ref_next(&rs, j, &ref_cur);
    ref_j_next = j + 1u;
    if (rs.extrapolated) {
        st.ref_missing++;
    } else if (rs.mode == (uint8_t)FM_REF_TRAJECTORY) {
        st.ref_samples++;
    } else {
        /* velocity mode, stopping, idle: the stream's own reference */
    }
    outer_pending = 1u;
}

#if defined(F405_QEMU)
/* qemu_sim.c: each step's counts, the outer tick's reference (NULL on an inner-only tick)
 * and the outputs, for the test's comparison with the Python twin. */
void sim_step_hook(uint32_t enc_r, uint32_t enc_l, const fm_ref_t *ref_p, uint32_t j, uint8_t mode, int32_t u_r,
                   int32_t u_l);
#endif

static void step(uint32_t enc_r, uint32_t enc_l)
{
    int outer = fm_outer_due(&fm) ? 1 : 0;
    uint32_t c0;
    uint32_t dc;

    if (outer != 0) {
        st.outer_steps++;
        if (APP_REFERENCE_HOST != 0) {
            host_reference();
        } else {
            app_reference(k_ref, &ref_cur);
        }
    }
    c0 = board_cycles();
    (void)fm_tick(&fm, enc_r, enc_l, &ref_cur);
    dc = board_cycles() - c0; /* unsigned difference: a CYCCNT wrap (25.6 s) is harmless */
    ctrl_cycles.last = dc;
    ctrl_cycles.count = ctrl_cycles.count + 1u;
    if ((outer != 0) && (dc > ctrl_cycles.outer_max)) {
        ctrl_cycles.outer_max = dc;
    } else if ((outer == 0) && (dc > ctrl_cycles.inner_max)) {
        ctrl_cycles.inner_max = dc;
    } else {
        /* not a new worst */
    }
    st.steps++;
#if defined(F405_QEMU)
    sim_step_hook(enc_r, enc_l, (outer != 0) ? &ref_cur : NULL, ref_j_next - 1u, rs.mode, fm.u_r, fm.u_l);
#endif
}

/* The reference stream on the bound set's outer rate: before any run the queued samples are
 * kept (a host may stream before its commit binds); after one (the controller restarts at
 * tick 0) the stream restarts too, at the start pose, and the gate closes again. */
static void ref_rebind(void)
{
    fm_refstream_cfg_t rc;

    if (APP_REFERENCE_HOST == 0) {
        /* the compiled-in reference: no stream */
    } else if (fm_refstream_config(&cfg_live, &rc) != 0) {
        st.ref_cfg_err = 1u; /* an outer rate outside [10, 10000] Hz: never enabled */
    } else if (ref_j_next != 0u) {
        st.ref_cfg_err = 0u;
        fm_ref_reset(&rs, &rc, 0, 0, 0u);
        ref_j_next = 0u;
        ref_began = 0u;
    } else {
        st.ref_cfg_err = 0u;
        rs.cfg = rc;
    }
}

/* A committed set (cfg_live, params.active) bound: fm_init, and the next feedback is the
 * controller's tick 0 (fm_reset on its counts: estimator and integrals restart). */
static void bind_committed(void)
{
    if (bind_pending != 0u) {
        st.cfg_err = (uint8_t)fm_init(&fm, &cfg_live);
        last.have = 0u;
        k_ref = 0u;
        bind_pending = 0u;
        ref_rebind();
    }
}

/* milli-units of a Q.frac word (round half up), saturated to int16 (firmware_model.refstream.
 * milli_sat16; frac 20 here) */
static int16_t milli16(int32_t x, uint32_t frac)
{
    int64_t m = (((int64_t)x * 1000) + ((int64_t)1 << (frac - 1u))) >> frac;

    return (int16_t)((m < -32768) ? -32768 : ((m > 32767) ? 32767 : m));
}

/* x, y of a Q11.20 pose word in mm (round half up), saturated to the int20 of StatePose */
static int32_t mm20(int32_t x_q20)
{
    int64_t m = (((int64_t)x_q20 * 1000) + ((int64_t)1 << 19)) >> 20;

    return (int32_t)((m < -524288) ? -524288 : ((m > 524287) ? 524287 : m));
}

static void send_state_frame(uint8_t cmd, uint8_t *d_p, uint32_t n)
{
    uint32_t errors = st.send_errors;

    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, cmd), d_p, n, host_sess.own, host_sess.peer);
    send(cmd, d_p);
    if (st.send_errors == errors) {
        st.state_frames++;
    }
}

/* The state stream after a feedback that ran an outer tick (once a host is known):
 * StatePose, StateHeading, StateWheels, StateEso, one counter for the four
 * (hil.controller_node.send_state; the SocketCAN node's send_state). */
static void send_state(void)
{
    struct ddmr_state_pose_t mp;
    struct ddmr_state_heading_t mh;
    struct ddmr_state_wheels_t mw;
    struct ddmr_state_eso_t me;
    uint8_t d[8];
    uint32_t n;

    outer_pending = 0u;
    if (host_sess.peer == 0u) {
        return;
    }
    n = state_n++;
    fm_update_com_pose(&fm); /* x_com, y_com, th_bam: once per state, not per step */
    (void)ddmr_state_pose_init(&mp);
    mp.counter = (uint8_t)(n & 0xFFu);
    mp.x_mm = mm20(fm.x_com);
    mp.y_mm = mm20(fm.y_com);
    (void)ddmr_state_pose_pack(d, &mp, sizeof d);
    send_state_frame((uint8_t)DDMR_CMD_STATE_POSE, d, n);
    (void)ddmr_state_heading_init(&mh);
    mh.counter = (uint8_t)(n & 0xFFu);
    mh.theta_bam16 = (uint16_t)((fm.th_bam + 0x8000u) >> 16);
    mh.outer_index = (uint16_t)((ref_j_next - 1u) & 0xFFFFu);
    mh.mode = rs.mode;
    mh.saturated = sat_since_state;
    mh.extrapolated = rs.extrapolated ? 1u : 0u;
    (void)ddmr_state_heading_pack(d, &mh, sizeof d);
    send_state_frame((uint8_t)DDMR_CMD_STATE_HEADING, d, n);
    (void)ddmr_state_wheels_init(&mw);
    mw.counter = (uint8_t)(n & 0xFFu);
    mw.enc_r = last.raw_r;
    mw.enc_l = last.raw_l;
    mw.ref_missing = (uint8_t)(rs.missing & 0xFFu);
    (void)ddmr_state_wheels_pack(d, &mw, sizeof d);
    send_state_frame((uint8_t)DDMR_CMD_STATE_WHEELS, d, n);
    (void)ddmr_state_eso_init(&me);
    me.counter = (uint8_t)(n & 0xFFu);
    me.f0hat_v_mmps2 = milli16(fm.eso_v.x2hat, 20u);
    me.f0hat_w_mradps2 = milli16(fm.eso_w.x2hat, 20u);
    me.ctrl_state = st.ctrl_state;
    me.drive_state = (st.drive_state < 0) ? 0u : (uint8_t)st.drive_state; /* INIT while none has come */
    me.drive_fault = (drive_fault_flags != 0u) ? 1u : 0u;
    (void)ddmr_state_eso_pack(d, &me, sizeof d);
    send_state_frame((uint8_t)DDMR_CMD_STATE_ESO, d, n);
    sat_since_state = 0u;
}

/* An EncoderFeedback the E2E checks accepted; 0 when the plausibility bound refuses it. */
static int on_feedback(const struct ddmr_encoder_feedback_t *fb_p)
{
    uint32_t er;
    uint32_t el;

    bind_committed(); /* a commit earlier in this tick (commits come only while disabled) */
    if (reference_ready() == 0) {
        st.fb_gated++; /* the host's reference not begun: its tick 0 is still to come */
        return 1;
    }

    if (last.have == 0u) {
        er = fb_p->enc_r;
        el = fb_p->enc_l;
        fm_reset(&fm, 0, 0, 0, 0, er, el);
        k_ref = 0u;
    } else if (rebase != 0u) {
        er = last.enc_r; /* a new boot's counts continue from the last known position */
        el = last.enc_l;
    } else {
        er = (uint32_t)((int32_t)last.enc_r + wrap_diff(fb_p->enc_r, last.raw_r, 0xFFFFu)) & ENC_MASK;
        el = (uint32_t)((int32_t)last.enc_l + wrap_diff(fb_p->enc_l, last.raw_l, 0xFFFFu)) & ENC_MASK;
    }
    if (last.have != 0u) {
        uint32_t gap = fb_gap(fb_p->sample_count);
        uint32_t periods = gap;
        uint32_t by_clock = (now - last.t_rx) + 2u; /* the drive's clock never outruns ours */
        int32_t dr = wrap_diff(er, last.enc_r, ENC_MASK);
        int32_t dl = wrap_diff(el, last.enc_l, ENC_MASK);
        int64_t bound;

        if (by_clock > periods) {
            periods = by_clock;
        }
        bound = (int64_t)APP_MAX_COUNTS_X10 * (int64_t)periods;
        if ((rebase == 0u) && (((int64_t)(dr < 0 ? -dr : dr) * 10 > bound) || ((int64_t)(dl < 0 ? -dl : dl) * 10 > bound))) {
            st.implausible_feedback++;
            return 0; /* a corruption the CRC missed: as if it never arrived */
        }
        if (gap > 1u) { /* catch-up: lost ticks on interpolated counts, outputs discarded */
            int32_t n = (gap < (uint32_t)APP_MAX_CATCH_UP) ? (int32_t)gap : APP_MAX_CATCH_UP;
            int32_t j;

            for (j = 1; j < n; j++) {
                uint32_t cr = (uint32_t)((int32_t)last.enc_r + floor_div(dr * j, n)) & ENC_MASK;
                uint32_t cl = (uint32_t)((int32_t)last.enc_l + floor_div(dl * j, n)) & ENC_MASK;

                k_ref++;
                step(cr, cl);
                st.catch_up_steps++;
            }
            k_ref += gap - (uint32_t)n + 1u;
        } else {
            k_ref++;
        }
    }
    last.have = 1u;
    last.t_rx = now;
    last.raw_r = fb_p->enc_r;
    last.raw_l = fb_p->enc_l;
    last.enc_r = er;
    last.enc_l = el;
    last.sample_count = fb_p->sample_count;
    rebase = 0u;
    ambiguous = 0u;
    st.ctrl_state = (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_RUNNING_CHOICE;
    step(er, el);
    send_command(fm_volt_q21_to_mv(fm.u_r), fm_volt_q21_to_mv(fm.u_l));
    st.fb_accepted++;
    if (APP_REFERENCE_HOST != 0) {
        if (fm.saturated) {
            sat_since_state = 1u;
        }
        if (outer_pending != 0u) {
            send_state();
        }
    }
    return 1;
}

/* A uint32 bit pattern as the wire's int32 (hil.param_service.s32), no implementation-defined
 * conversion. */
static int32_t s32_of(uint32_t u)
{
    return (u <= 0x7FFFFFFFu) ? (int32_t)u : ((int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1);
}

/* A commit is taken only while this app neither runs the drive nor asked it to (an ENABLE
 * out since the drive was last READY): hil.controller_node.params_disabled. */
static int params_disabled(void)
{
    return (requested_enable == 0u) && (st.drive_state != (int8_t)DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE);
}

/* hil.param_service.ParamService._op: one request on the store -> result, *value_p. */
static uint8_t param_op(const struct ddmr_param_request_t *q_p, int32_t *value_p)
{
    fm_param_result_t r;
    fm_cfg_err_t code = FM_CFG_OK;

    *value_p = 0;
    switch (q_p->op) {
    case DDMR_PARAM_REQUEST_OP_READ_CHOICE:
    case DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE:
        r = fm_params_read(&params, q_p->param_id, q_p->op == (uint8_t)DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE,
                           value_p);
        break;
    case DDMR_PARAM_REQUEST_OP_WRITE_CHOICE:
        r = fm_params_write(&params, q_p->param_id, q_p->value);
        if (r == FM_PARAM_OK) {
            st.param_writes++;
        }
        if (q_p->param_id < FM_PARAM_COUNT) {
            *value_p = params.staged[q_p->param_id]; /* the staged word after the op */
        }
        break;
    case DDMR_PARAM_REQUEST_OP_COMMIT_CHOICE:
        /* on OK the new configuration lands in cfg_live itself (no 168-byte copy on the
         * tick's stack); fm runs on it only after bind_committed() */
        r = fm_params_commit(&params, (uint32_t)q_p->value, params_disabled() != 0, &cfg_live, &code);
        if (r == FM_PARAM_CRC_MISMATCH) {
            *value_p = s32_of(fm_params_crc(params.staged, FM_PARAM_COUNT));
        } else if (r == FM_PARAM_REFUSED) {
            st.param_cfg_err = (uint8_t)code;
            *value_p = (int32_t)code;
        } else if (r == FM_PARAM_OK) {
            st.param_commits++;
            st.param_signature = params.active_crc;
            st.param_cfg_err = 0u;
            bind_pending = 1u; /* fm_init at the next tick boundary */
            *value_p = s32_of(params.active_crc);
        } else {
            /* NOT_DISABLED: nothing changed, value 0 */
        }
        break;
    case DDMR_PARAM_REQUEST_OP_DISCARD_CHOICE:
        fm_params_discard(&params);
        *value_p = s32_of(params.active_crc);
        r = FM_PARAM_OK;
        break;
    default:
        return (uint8_t)DDMR_PARAM_RESPONSE_RESULT_BAD_OP_CHOICE;
    }
    return (uint8_t)r;
}

/* An accepted ParamRequest: the store's answer as a ParamResponse, at once (this tick). */
static void on_param_request(const struct ddmr_param_request_t *q_p)
{
    struct ddmr_param_response_t m;
    uint8_t d[8];
    int32_t value;
    uint8_t result;
    uint32_t n;

    st.param_requests++;
    result = param_op(q_p, &value);
    if (result != (uint8_t)FM_PARAM_OK) {
        st.param_refused++;
    }
    n = resp_n++; /* the host is known: its request passed the E2E check with its session */
    (void)ddmr_param_response_init(&m);
    m.counter = (uint8_t)(n & 0xFu);
    m.op = q_p->op;
    m.result = result;
    m.param_id = q_p->param_id;
    m.value = value;
    (void)ddmr_param_response_pack(d, &m, sizeof d);
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(node_id, DDMR_CMD_PARAM_RESPONSE), d, n, host_sess.own, host_sess.peer);
    send(DDMR_CMD_PARAM_RESPONSE, d);
}

/* A RefSample / VelocitySetpoint through the host link's E2E check into the stream (its
 * outer tick filed against the next outer tick, ref_j_next); built with the compiled-in
 * reference: checked, counted and dropped (ref_ignored). */
static void on_ref_frame(const board_frame_t *f_p)
{
    uint8_t is_ref = ((f_p->id & 0x1Fu) == (uint16_t)DDMR_CMD_REF_SAMPLE) ? 1u : 0u;
    ddmr_rx_status_t res;

    res = ddmr_e2e_check((is_ref != 0u) ? &rx_ref : &rx_vel, &host_sess, f_p->id, f_p->data, f_p->dlc,
                         (is_ref != 0u) ? (uint8_t)DDMR_COUNTER_BITS_REF_SAMPLE
                                        : (uint8_t)DDMR_COUNTER_BITS_VELOCITY_SETPOINT,
                         0u, 0u, NULL);
    if (ddmr_rx_accepted(res) == 0) {
        st.rx_rejected++;
    } else if (APP_REFERENCE_HOST == 0) {
        st.ref_ignored++;
    } else if (is_ref != 0u) {
        struct ddmr_ref_sample_t q;

        (void)ddmr_ref_sample_unpack(&q, f_p->data, f_p->dlc);
        (void)fm_ref_part(&rs, q.part, q.stamp, q.value, ref_j_next);
        st.ref_parts++;
    } else {
        struct ddmr_velocity_setpoint_t q;

        (void)ddmr_velocity_setpoint_unpack(&q, f_p->data, f_p->dlc);
        fm_ref_velocity(&rs, q.v_mmps, q.w_mradps);
        st.ref_setpoints++;
    }
}

/* A host link frame of this node (hil.controller_node._on_host_frame): a HostSession by the
 * session rules (answered when they say so), a ParamRequest answered at once. */
static void on_host_frame(const board_frame_t *f_p)
{
    uint16_t id = f_p->id;
    ddmr_rx_status_t res;

    if ((id & 0x1Fu) == (uint16_t)DDMR_CMD_HOST_SESSION) {
        uint8_t events = 0u;
        uint32_t known = host_sess.peer;

        res = ddmr_e2e_session_rx(&host_sess, id, f_p->data, f_p->dlc, &events, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            st.rx_rejected++;
            return;
        }
        if ((host_sess.peer != known) && (host_sess.peer != 0u)) {
            st.host_sessions++; /* a host learnt: the first, or one with a new session */
        }
        if ((events & DDMR_SESSION_PAIR) != 0u) {
            host_pair_changed();
        }
        if ((events & DDMR_SESSION_REPLY) != 0u) {
            send_host_session(1);
        }
        st.host_session = host_sess.peer;
    } else if (((id & 0x1Fu) == (uint16_t)DDMR_CMD_REF_SAMPLE) || ((id & 0x1Fu) == (uint16_t)DDMR_CMD_VELOCITY_SETPOINT)) {
        on_ref_frame(f_p);
    } else {
        ddmr_e2e_rx_info_t info;

        res = ddmr_e2e_check(&rx_param, &host_sess, id, f_p->data, f_p->dlc,
                             (uint8_t)DDMR_COUNTER_BITS_PARAM_REQUEST, 0u, 0u, &info);
        if (ddmr_rx_accepted(res) == 0) {
            st.rx_rejected++;
        } else {
            struct ddmr_param_request_t q;

            (void)ddmr_param_request_unpack(&q, f_p->data, f_p->dlc);
            on_param_request(&q);
        }
        (void)info;
    }
}

static void on_frame(const board_frame_t *f_p)
{
    uint16_t id = f_p->id;
    uint8_t cmd = (uint8_t)(id & 0x1Fu);
    ddmr_e2e_rx_state_t *state_p = NULL;
    ddmr_e2e_rx_state_t before;
    ddmr_e2e_rx_info_t info;
    ddmr_rx_status_t res;
    uint8_t bits = 8u;

    st.rx_frames++;
    if (((f_p->flags & (BOARD_FRAME_EXT | BOARD_FRAME_RTR)) != 0u) || ((id >> 5) != (uint16_t)node_id)) {
        st.rx_rejected++; /* the filters let none through; NOT_DATA / UNKNOWN_ID */
        return;
    }
    if (f_p->dlc != (uint8_t)DDMR_FRAME_DLC) {
        st.rx_rejected++;
        return;
    }
    if (cmd == (uint8_t)DDMR_CMD_DRIVE_SESSION) {
        uint8_t events = 0u;

        res = ddmr_e2e_session_rx(&sess, id, f_p->data, f_p->dlc, &events, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            st.rx_rejected++;
            return;
        }
        if ((events & DDMR_SESSION_PAIR) != 0u) {
            pair_changed();
        }
        if ((events & DDMR_SESSION_NEW) != 0u) { /* the drive rebooted */
            st.drive_reboots++;
            rebase = 1u;
            have_ident = 0u;
            have_const = 0u;
            requested_enable = 0u;
        }
        if ((events & DDMR_SESSION_REPLY) != 0u) {
            send_session(1);
        }
        st.drive_session = sess.peer;
        return;
    }
    if ((cmd == (uint8_t)DDMR_CMD_HOST_SESSION) || (cmd == (uint8_t)DDMR_CMD_PARAM_REQUEST) ||
        (cmd == (uint8_t)DDMR_CMD_REF_SAMPLE) || (cmd == (uint8_t)DDMR_CMD_VELOCITY_SETPOINT)) {
        on_host_frame(f_p);
        return;
    }
    switch (cmd) {
    case DDMR_CMD_DRIVE_STATUS: state_p = &rx_status; break;
    case DDMR_CMD_ENCODER_FEEDBACK: state_p = &rx_fb; bits = 12u; break;
    case DDMR_CMD_DRIVE_DIAGNOSTICS: state_p = &rx_diag; break;
    case DDMR_CMD_DRIVE_IDENTITY: state_p = &rx_ident; break;
    case DDMR_CMD_DRIVE_CONSTANTS: state_p = &rx_const; break;
    default: break;
    }
    if (state_p == NULL) {
        st.rx_rejected++;
        return;
    }
    before = *state_p;
    if (cmd == (uint8_t)DDMR_CMD_ENCODER_FEEDBACK) {
        res = ddmr_e2e_check_fresh(state_p, &sess, id, f_p->data, f_p->dlc, bits, now, 0u, &info);
    } else {
        res = ddmr_e2e_check(state_p, &sess, id, f_p->data, f_p->dlc, bits, 0u,
                             (cmd == (uint8_t)DDMR_CMD_DRIVE_STATUS) ? (uint8_t)DDMR_E2E_VERSIONED : 0u, &info);
    }
    if (ddmr_rx_accepted(res) == 0) {
        st.rx_rejected++;
        return;
    }
    if (cmd == (uint8_t)DDMR_CMD_DRIVE_STATUS) {
        struct ddmr_drive_status_t m;

        (void)ddmr_drive_status_unpack(&m, f_p->data, f_p->dlc);
        on_status(&m);
    } else if (cmd == (uint8_t)DDMR_CMD_ENCODER_FEEDBACK) {
        struct ddmr_encoder_feedback_t m;

        (void)ddmr_encoder_feedback_unpack(&m, f_p->data, f_p->dlc);
        if (on_feedback(&m) == 0) {
            *state_p = before; /* taken back: the receive state as if it never arrived */
        }
    } else if ((cmd == (uint8_t)DDMR_CMD_DRIVE_IDENTITY) || (cmd == (uint8_t)DDMR_CMD_DRIVE_CONSTANTS)) {
        uint8_t known = (uint8_t)(have_ident & have_const);

        on_drive_ident(f_p->data, (cmd == (uint8_t)DDMR_CMD_DRIVE_IDENTITY) ? 1u : 0u);
        if ((known == 0u) && (have_ident != 0u) && (have_const != 0u)) {
            next_request = now; /* the identity came after the READY: ask now */
        }
    } else {
        /* DriveDiagnostics: checked and counted */
    }
    (void)info;
}

/* No feedback this tick: past the timeout HOLD, past 25 ms SAFE_STOP, past the sample
 * count's range a session renewal. Only once the drive ran (feedback before: nothing held). */
static void on_no_feedback(void)
{
    uint32_t since = now - last.t_rx;

    if ((last.have == 0u) || (since < APP_FB_HOLD_TICKS)) {
        return;
    }
    st.fb_timeouts++;
    if ((ambiguous == 0u) && (since > APP_AMBIGUOUS_TICKS)) {
        ambiguous = 1u;
        if (ddmr_e2e_session_renew(&sess) == 0) {
            (void)ddmr_e2e_session_renew(&host_sess); /* the same own session on both links */
            pair_changed();
            host_pair_changed();
            st.session_renewals++;
            st.session = sess.own;
        }
        send_session(0);
        send_host_session(0); /* a host known: it learns the new session at once */
    }
    if ((since >= APP_SAFE_STOP_TICKS) || (bus_off != 0u)) {
        safe_stop();
        send_command(0, 0);
    } else {
        st.ctrl_state = (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_HOLD_CHOICE;
        st.holds++;
        send_command(last_mv[0], last_mv[1]);
    }
}

void ctrl_app_can_rx(const board_frame_t *frame_p)
{
    uint32_t head = rx_head;

    if ((uint32_t)(head - rx_tail) >= APP_RX_RING) {
        rx_dropped = rx_dropped + 1u; /* the receive checks then see a counter skip */
        return;
    }
    rx_ring[head & (APP_RX_RING - 1u)] = *frame_p;
    BOARD_BARRIER();
    rx_head = head + 1u;
}

void ctrl_app_tick(void)
{
    uint32_t c0 = board_cycles();
    uint32_t tail = rx_tail;
    uint32_t fb_before = st.fb_accepted;
    uint8_t tec;
    uint8_t rec;

    now = board_tick();
    st.ticks++;
    bind_committed(); /* the tick boundary after a commit */
    if (board_can_status(&tec, &rec) == (uint8_t)BOARD_CAN_BUS_OFF) {
        if (bus_off == 0u) {
            st.bus_off_events++;
            board_can_flush(); /* no stale command after the recovery */
            last_mv[0] = 0;
            last_mv[1] = 0;
        }
        bus_off = 1u;
        if (st.ctrl_state != (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_INIT_CHOICE) {
            safe_stop();
        }
    } else {
        bus_off = 0u; /* ABOM rejoined the bus */
    }
    while (tail != rx_head) {
        board_frame_t f;

        BOARD_BARRIER();
        f = rx_ring[tail & (APP_RX_RING - 1u)];
        BOARD_BARRIER();
        tail = tail + 1u;
        rx_tail = tail;
        on_frame(&f);
    }
    if (st.fb_accepted == fb_before) {
        on_no_feedback();
    }
    (void)reference_ready(); /* the gate opens as the host's stream begins */
    if ((int32_t)(now - next_periodic) >= 0) {
        send_periodic();
        next_periodic = now + APP_PERIODIC_TICKS;
    }
    if ((st.drive_state >= 0) && ((int32_t)(now - next_request) >= 0)) {
        request_for_state(drive_fault_flags);
    }
    st.rx_dropped = rx_dropped;
    st.ref_late = rs.late;
    st.ref_bad_part = rs.bad_part;
    st.ref_stops = rs.stops;
    st.ref_mode = rs.mode;
    st.ref_j_next = ref_j_next;
    st.overruns = board_overruns();
    st.tick_cycles_last = board_cycles() - c0;
    if (st.tick_cycles_last > st.tick_cycles_max) {
        st.tick_cycles_max = st.tick_cycles_last;
    }
    board_watchdog_feed(); /* the tick completed: the only feed */
}

int ctrl_app_start(uint32_t session)
{
    cfg_live = FM_CONFIG_PAPER; /* the factory set */
    st.cfg_err = (uint8_t)fm_init(&fm, &cfg_live);
    if (st.cfg_err != (uint8_t)FM_CFG_OK) {
        return -1; /* a refused configuration: silent, the drive never enabled */
    }
    fm_params_init(&params, &cfg_live);
    st.param_signature = params.active_crc;
    if (APP_REFERENCE_HOST != 0) {
        fm_refstream_cfg_t rc;

        if (fm_refstream_config(&cfg_live, &rc) != 0) {
            return -1; /* the factory set's outer rate outside the stream's range */
        }
        fm_ref_reset(&rs, &rc, 0, 0, 0u); /* IDLE at the start pose */
    }
    node_id = board_node_id();
    ddmr_e2e_session_init(&sess, session);
    ddmr_e2e_session_init(&host_sess, session); /* no host until its hello */
    pair_changed();
    host_pair_changed();
    st.session = session;
    st.drive_state = -1;
    st.ctrl_state = (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_INIT_CHOICE;
    next_periodic = board_tick(); /* the first tick sends the hello */
    next_request = next_periodic;
    return 0;
}

void ctrl_app_snapshot(ctrl_app_stats_t *out_p)
{
    uint32_t saved = board_mask_tick();

    *out_p = st;
    board_unmask_tick(saved);
}

int main(void)
{
    uint32_t err = board_init();
    uint32_t session;
    int rc;

#if !defined(F405_QEMU)
    if (err != 0u) {
        return (int)err; /* no clock or no CAN: silent, the drive is never enabled */
    }
#else
    (void)err; /* QEMU models no RCC / bxCAN: the waits time out, reported by qemu_sim.c */
#endif
    session = board_session();
    if (ctrl_app_start(session) != 0) {
        return 2;
    }
    board_start();
    for (;;) {
        rc = board_idle();
        if (rc != BOARD_RUN) {
            return rc;
        }
    }
}

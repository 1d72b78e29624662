/* Linux SocketCAN controller node: the C firmware on the bus, built from the same sources
 * as every other port, speaking protocol v5 through the C that `ddmr protocol export`
 * generates (ddmr.h/.c: pack/unpack; ddmr_e2e.h/.c: the CRC-16 over the freshness value
 * (n, both sessions), the receive state per stream, the session-frame rules).
 *
 * It is the C twin of hil.controller_node.ControllerNode:
 * - sessions: --session (default: the wall clock in 100 ms units since 2026-01-01 UTC, as
 *   protocol.codec.new_session draws it); a ControllerSession with every heartbeat
 *   (the first one at start: a hello) and once in answer to a DriveSession that changed
 *   the session state; no other frame goes out before the drive's session is known; every
 *   stream counts n from 0 per pair of sessions;
 * - identity: READY -> ENABLE only once the drive's DriveIdentity and DriveConstants arrived
 *   and agree with this node (protocol version; counts per revolution and supply from the
 *   setup file): a mismatch is refused with its reason (end_reason drive_mismatch, exit 1);
 * - start-up: FAULT -> CLEAR_FAULT for a communication fault (a hardware fault, fault_flags
 *   bits 2-7, waits for the operator: OPERATOR_CLEAR with --operator-clear-at-start 1, or
 *   SIGUSR1), READY -> ENABLE (requests repeated every 0.1 s; each
 *   DriveControl names the next WheelVoltageCmd's n, cmd_next), the first RUNNING status
 *   after one seen starts the run, its first feedback is tick 0; a drive on another
 *   protocol version (its frames pass the protocol-2 CRC with another protocol_version, or a
 *   protocol-1 DriveStatus's CRC-8 matches) is refused with a one-line reason once 3 such
 *   frames came and no valid DriveStatus;
 * - receive: DLC, the session rules for DriveSession, then for data frames no drive session
 *   -> WRONG_SESSION, the candidate n and the CRC with it (a frame of another session or
 *   older than one counter range fails it), the version byte of DriveStatus, then the
 *   counter: repeated or not newer frames are rejected, nothing resyncs on its own;
 * - 16-bit wire counts unwrapped by wrap-safe difference into the controller's uint24
 *   counts; drive periods between two feedback frames from the 12-bit sample count (a
 *   realtime outage watched for longer than --ambiguous-outage is sized by the time);
 *   the plausibility bound (a rejected frame is taken back from the receive state, as
 *   if it never arrived); lost feedback caught up (interpolated counts, outputs
 *   discarded);
 * - drive reboot (a DriveSession hello with a greater session): answered at once (the
 *   handshake), counts re-based on the new pair's first feedback (no plausibility check
 *   against the old boot), reference index advanced by the wall time, explicit ENABLE;
 * - a realtime feedback outage longer than --ambiguous-outage: the session is renewed (own
 *   S + 1, a ControllerSession at once): every stream of both nodes restarts at n 0, the
 *   drive takes it as a controller reboot (FAULT, then CLEAR_FAULT + ENABLE), the gap to
 *   the new pair's first feedback is sized by the time;
 * - a drive FAULT while running: a communication fault is cleared (CLEAR_FAULT, then ENABLE
 *   on READY) at most --max-auto-clears times in any --auto-clear-window seconds (5 in
 *   10 s), then it waits for the operator as a hardware fault always does; SIGUSR1 is the
 *   operator's clear (one OPERATOR_CLEAR, which the drive refuses while the cause holds:
 *   DriveStatus.clear_refusal, counted);
 * - HOLD / SAFE_STOP on missing feedback, SAFE_STOP on bus-off (error frame or ENETDOWN)
 *   until a frame gets through again; ControllerSession + ControllerHeartbeat every
 *   0.1 s; DISABLE at the end.
 * - the host link (hil.controller_node's, the same rules): a second session state (the own
 *   session is the drive link's; a renewal renews both); the host opens it: nothing goes
 *   out on it before a host's HostSession, which is answered at once when the session rules
 *   say reply; then a ControllerHostSession with every heartbeat, a ControllerStatus (state, cfg_err, signature) with every heartbeat once a
 *   host is known; each accepted ParamRequest is answered at once with its ParamResponse
 *   from the fm_params store (values as hil.param_service: READ / READ_STAGED / WRITE the
 *   word, COMMIT OK and DISCARD the active signature, CRC_MISMATCH the staged CRC, REFUSED
 *   the check's code, else 0). A COMMIT is taken only outside the run loop with the drive
 *   not RUNNING; on OK the committed configuration is bound (fm_init) before tick 0.
 *   --await-params: no ENABLE until a commit succeeded. (The factory set a board boots on
 *   is the setup file's config words: hil.c_node.write_setup(factory_params=True) writes
 *   FM_CONFIG_PAPER's.)
 * - timing on CLOCK_MONOTONIC, under the Python node's names: `loop_period` (between the
 *   commands of two steps) and `loop_period_error` (|that - T|), `compute` (feedback
 *   received -> its command sent) and `latency` (a command sent -> the first feedback
 *   echoing its counter), each count/mean/p50/p99/max in microseconds; and
 *   `command_gap_max_us`, the longest time between any two commands sent.
 *
 * The integer configuration, start pose and one reference sample per drive period come
 * from a setup file (hil.c_node.write_setup): the node has no planner and no floats in its
 * control path. Usage:
 *   fm_can_node --channel vcan0 --setup FILE --rows FILE --stats FILE --steps N
 *               [--node-id 1] [--mode lockstep|realtime] [--feedback-timeout S]
 *               [--safe-stop-after S] [--startup-timeout S] [--ambiguous-outage S]
 *               [--session 1..4294967295] [--max-auto-clears 0..1000]
 *               [--auto-clear-window 0.1..86400] [--operator-clear-at-start 0|1]
 *               [--await-params 0|1]
 * Rows: one line per step: k enc_r enc_l (uint24) u_r_mv u_l_mv u_r u_l (Q10.21) v_p w_p
 * v_meas w_meas (Q7.24) x2hat_v x2hat_w (Q11.20) x_com y_com (Q11.20) turns th_frac saturated.
 * Exit status: 0 completed, 1 stopped early, the drive never ran or was refused, 2 bad
 * arguments/setup. */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <math.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "ddmr.h"
#include "ddmr_e2e.h"
#include "fm_controller.h"
#include "fm_params.h"
#include "fm_refstream.h"
#include "fm_replay.h"

#define MAX_CATCH_UP_TICKS 250
#define ENC_MOD 16777216L /* the controller's uint24 counts */
#define WIRE_ENC_MOD 65536L /* EncoderFeedback enc_r/enc_l: 16 bit, wrapping */
#define SAMPLE_MOD (1L << DDMR_SAMPLE_COUNT_BITS)
#define VERSION_REFUSE_FRAMES 3u /* wrong-version frames, no valid DriveStatus: refuse */

/* The same names as protocol.e2e.RxCounters (the runner's summary reads them). */
typedef struct {
    uint32_t ok, counter_skip, counter_repeat, counter_stale, bad_crc, wrong_dlc, unknown_id, not_data;
    uint32_t wrong_version, wrong_session, error_frames, lost_frames, implausible;
    uint32_t bus_off, error_passive, bus_restarted, peer_reboots;
} rx_counters_t;

typedef struct {
    uint32_t steps, frames_sent, frames_received, send_errors, fb_timeouts, holds, safe_stops, deadline_misses;
    uint32_t implausible_feedback, drive_faults, reenables, long_gaps, last_long_gap_periods, max_gap_periods;
    uint32_t drive_reboots, session_renewals, bus_off_events, bus_restarts;
    uint32_t hardware_faults, auto_clears, auto_clear_limit_hits, operator_requests, clear_refusals;
    uint32_t drive_fault_flags, drive_clear_refusal;
} node_stats_t;

enum { CTRL_INIT = 0, CTRL_RUNNING = 1, CTRL_HOLD = 2, CTRL_SAFE_STOP = 3 }; /* ControllerState */

static volatile sig_atomic_t stop_flag = 0;
static void on_signal(int sig) { (void)sig; stop_flag = 1; }
/* SIGUSR1: the operator asks for one OPERATOR_CLEAR (the node never sends one on its own) */
static volatile sig_atomic_t operator_clear_flag = 0;
static void on_operator_clear(int sig) { (void)sig; operator_clear_flag = 1; }
#define HARDWARE_FAULTS 0x0fcu /* fault_flags bits 2-7: the board's, cleared only by an operator */
#define AUTO_CLEAR_MAX 1000
static long max_auto_clears = 5;
static double auto_clear_window = 10.0;
static int operator_clear_at_start = 0;
static double auto_clear_s[AUTO_CLEAR_MAX]; /* when the recent automatic clears went out (a ring) */
static long auto_clear_head = 0, auto_clear_n = 0;

static int sock = -1;
static uint8_t node_id = 1u;
/* own session, the drive's as learnt (0: none), a pending hello */
static ddmr_e2e_session_t sess;
static int peer_version = -1;   /* a foreign protocol version the drive announced */
static uint32_t wrong_version_frames = 0u;
static node_stats_t stats;
static rx_counters_t rxc;
/* n of the next frame of each message (since the pair began), the session frame's counter */
static uint32_t cmd_n, ctl_n, hb_n;
static uint8_t session_counter;
/* WheelVoltageCmd frames taken since start: the lockstep freshness clock (the drive
 * advances one period per accepted command there; Python: ControllerNode.cmds_taken) */
static uint32_t cmds_taken;
/* The longest wall time between two WheelVoltageCmd frames sent (a step's, a HOLD's or a
 * SAFE_STOP's alike): what the drive's command watchdog saw of this node, which the step
 * period (`loop_period`) does not show when timeouts re-sent commands inside it. */
static double last_cmd_sent_s = -1.0, cmd_gap_max_s = 0.0;
static int lockstep;
static int ctrl_state = CTRL_INIT;
static int drive_state = -1;
static int bus_off = 0;
static int rebase = 0;    /* the drive rebooted: its next feedback starts new counts */
static int ambiguous = 0; /* the outage outgrew the sample count: renewed, size it by time */
static int16_t last_mv[2] = {0, 0};
static double next_hb_s = 0.0;
static ddmr_e2e_rx_state_t rx_status, rx_fb, rx_diag, rx_ident, rx_const;
/* the robot this node is configured for (the setup file), and what the drive announced */
static long long want_cpr = 0, want_supply_mv = 0;
static int have_ident = 0, have_const = 0;
static struct ddmr_drive_identity_t ident;
static struct ddmr_drive_constants_t dconst;
/* The host link: the host's session as learnt (own: sess.own, the same), its receiver's
 * counters (protocol.e2e.RxCounters, the Python node's host_rx), the ParamRequest stream,
 * n of the next ParamResponse / ControllerStatus, the host session frame's counter. */
static ddmr_e2e_session_t host_sess;
static rx_counters_t host_rxc;
static ddmr_e2e_rx_state_t rx_param;
static uint32_t resp_n, cstat_n, host_sessions;
static uint8_t host_session_counter;
/* the parameter store (fm_params.h) and the service's counts (hil.param_service.ParamStats) */
static fm_params_t params;
typedef struct {
    uint32_t requests, refused, writes, commits, signature, cfg_err;
} param_stats_t;
static param_stats_t pstats;
static int await_params = 0; /* no ENABLE until a commit succeeded */
/* the bound configuration (the setup file's, or the last committed set) and the controller */
static fm_config_t cfg;
static fm_state_t fm;
/* --reference host (hil.controller_node's reference "host"): the reference from the host's
 * RefSample / VelocitySetpoint streams (fm_refstream.h), the state stream to the host after
 * every outer tick, the drive enabled only once the host's stream began; lockstep waits up
 * to REF_WAIT_S for a sample of a stream in progress. Frames read while waiting are queued
 * for recv_until. */
#define REF_WAIT_S 2.0
#define PENDING_MAX 64u
static int ref_host = 0;
static fm_refstream_t rs;
static fm_ref_t ref_cur;
static ddmr_e2e_rx_state_t rx_ref, rx_vel;
static uint32_t ref_j_next, ref_samples, ref_missing, ref_ignored, state_n, state_frames;
static int sat_since_state = 0, outer_pending = 0;
static struct can_frame pending[PENDING_MAX];
static uint32_t pending_head = 0u, pending_n = 0u;
/* reject_implausible(): the feedback receive state before the last accepted frame */
static ddmr_e2e_rx_state_t rx_fb_undo;
static uint16_t rx_fb_undo_lost;

/* Durations [s] of one kind, kept for the stats file (capacity fixed at start-up). */
typedef struct {
    double *v;
    size_t n, cap;
} samples_t;

static samples_t period_samples, compute_samples, latency_samples;
static double cmd_sent_s[16]; /* by the low 4 bits of a command's counter (the drive echoes them); < 0: none */
static double last_step_send_s = -1.0;

static int samples_init(samples_t *sm, size_t cap)
{
    sm->v = (double *)malloc(cap * sizeof(double));
    sm->n = 0u;
    sm->cap = sm->v != NULL ? cap : 0u;
    return sm->v != NULL ? 0 : -1;
}

static void samples_add(samples_t *sm, double x)
{
    if (sm->n < sm->cap) sm->v[sm->n++] = x;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* numpy.percentile's default (linear between the closest ranks) of a sorted array */
static double percentile_sorted(const double *a, size_t n, double p)
{
    double idx = p / 100.0 * (double)(n - 1u);
    size_t lo = (size_t)floor(idx);
    size_t hi = lo + 1u < n ? lo + 1u : n - 1u;
    return a[lo] + (a[hi] - a[lo]) * (idx - (double)lo);
}

/* hil.timing.duration_stats: "name": {count, mean_us, p50_us, p99_us, max_us}; with
 * minus >= 0 the stats of |x - minus| instead (the period error). Sorts in place. */
static void write_duration_stats(FILE *f, const char *name, samples_t *sm, double minus)
{
    double sum = 0.0, mx = 0.0, p50 = 0.0, p99 = 0.0;
    size_t i;
    if (minus >= 0.0) {
        for (i = 0; i < sm->n; i++) sm->v[i] = fabs(sm->v[i] - minus);
    }
    if (sm->n > 0u) {
        qsort(sm->v, sm->n, sizeof(double), cmp_double);
        for (i = 0; i < sm->n; i++) sum += sm->v[i];
        mx = sm->v[sm->n - 1u];
        p50 = percentile_sorted(sm->v, sm->n, 50.0);
        p99 = percentile_sorted(sm->v, sm->n, 99.0);
    }
    fprintf(f, ", \"%s\": {\"count\": %zu, \"mean_us\": %.3f, \"p50_us\": %.3f, \"p99_us\": %.3f, \"max_us\": %.3f}",
            name, sm->n, sm->n > 0u ? sum / (double)sm->n * 1e6 : 0.0, p50 * 1e6, p99 * 1e6, mx * 1e6);
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void on_bus_off(void)
{
    /* off the bus: nothing sent arrives; 0 V from here on until a frame gets through (the
     * drive stops by itself: its watchdog or its own bus-off) */
    if (!bus_off) stats.bus_off_events++;
    bus_off = 1;
    if (ctrl_state == CTRL_RUNNING || ctrl_state == CTRL_HOLD) {
        stats.safe_stops++;
        ctrl_state = CTRL_SAFE_STOP;
    }
    last_mv[0] = last_mv[1] = 0;
}

static int send_frame(uint16_t id, const uint8_t *data)
{
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = DDMR_FRAME_DLC;
    memcpy(f.data, data, DDMR_FRAME_DLC);
    if (write(sock, &f, sizeof f) != (ssize_t)sizeof f) {
        stats.send_errors++;
        if (errno == ENETDOWN) on_bus_off(); /* SocketCAN: bus-off */
        return 0;
    }
    stats.frames_sent++;
    return 1;
}

/* The pair (own session, the drive's) changed: every stream restarts at n 0. */
static void pair_changed(void)
{
    ddmr_e2e_rx_reset(&rx_status);
    ddmr_e2e_rx_reset(&rx_fb);
    ddmr_e2e_rx_reset(&rx_diag);
    ddmr_e2e_rx_reset(&rx_ident);
    ddmr_e2e_rx_reset(&rx_const);
    cmd_n = ctl_n = hb_n = 0u;
}

static void send_session(int reply)
{
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_SESSION);
    ddmr_e2e_session_frame(&sess, id, session_counter, reply, d);
    session_counter = (uint8_t)(session_counter + 1u);
    (void)send_frame(id, d);
}

/* The host link's pair changed: its streams restart at n 0. */
static void host_pair_changed(void)
{
    ddmr_e2e_rx_reset(&rx_param);
    ddmr_e2e_rx_reset(&rx_ref);
    ddmr_e2e_rx_reset(&rx_vel);
    resp_n = cstat_n = state_n = 0u;
}

/* ControllerHostSession: once in answer to a host's hello, then with every heartbeat while a
 * host is known (the host opens the link: nothing goes out on it before). */
static void send_host_session(int reply)
{
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HOST_SESSION);
    if (!reply && host_sess.peer == 0u) {
        return;
    }
    ddmr_e2e_session_frame(&host_sess, id, host_session_counter, reply, d);
    host_session_counter = (uint8_t)(host_session_counter + 1u);
    (void)send_frame(id, d);
}

/* ControllerStatus (once a host is known): the state, the config check's code, the signature. */
static void send_controller_status(void)
{
    struct ddmr_controller_status_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_STATUS);
    uint32_t n;
    if (host_sess.peer == 0u) {
        return;
    }
    n = cstat_n++;
    memset(&m, 0, sizeof m);
    m.counter = (uint8_t)(n & 0xFFu);
    m.state = (uint8_t)ctrl_state;
    m.cfg_err = (uint8_t)(pstats.cfg_err & 0x1Fu);
    m.param_signature = pstats.signature;
    ddmr_controller_status_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d, n, host_sess.own, host_sess.peer);
    (void)send_frame(id, d);
}

static void send_command(int16_t mv_r, int16_t mv_l)
{
    struct ddmr_wheel_voltage_cmd_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_WHEEL_VOLTAGE_CMD);
    uint32_t n;
    cmds_taken++;
    last_mv[0] = mv_r;
    last_mv[1] = mv_l;
    if (sess.peer == 0u) {
        return; /* no drive session known (a drive rebooting): nothing it could check */
    }
    n = cmd_n++;
    memset(&m, 0, sizeof m);
    m.counter = (uint16_t)(n & 0xFFFu);
    m.enable = 1u;
    m.mode = DDMR_WHEEL_VOLTAGE_CMD_MODE_VOLTAGE_CHOICE;
    m.u_r = mv_r;
    m.u_l = mv_l;
    ddmr_wheel_voltage_cmd_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d, n, sess.own, sess.peer);
    if (send_frame(id, d)) {
        double t = now_s();
        cmd_sent_s[m.counter & 0xFu] = t; /* the drive echoes the low 4 bits */
        if (last_cmd_sent_s >= 0.0 && t - last_cmd_sent_s > cmd_gap_max_s) cmd_gap_max_s = t - last_cmd_sent_s;
        last_cmd_sent_s = t;
    }
}

static void send_request(uint8_t req)
{
    struct ddmr_drive_control_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONTROL);
    uint32_t n;
    if (sess.peer == 0u) {
        return;
    }
    n = ctl_n++;
    memset(&m, 0, sizeof m);
    m.counter = (uint16_t)(n & 0xFFFu);
    m.request = req;
    m.cmd_next = cmd_n; /* an ENABLE resyncs the drive's command stream to it */
    ddmr_drive_control_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d, n, sess.own, sess.peer);
    (void)send_frame(id, d);
}

static void send_heartbeat(double t)
{
    struct ddmr_controller_heartbeat_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HEARTBEAT);
    send_session(0);
    if (sess.peer != 0u) {
        uint32_t n = hb_n++;
        memset(&m, 0, sizeof m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.protocol_version = (uint8_t)DDMR_PROTOCOL_VERSION;
        m.session_low = (uint8_t)(sess.own & 0xFFu);
        m.state = (uint8_t)ctrl_state;
        m.fb_timeouts = (uint8_t)(stats.fb_timeouts & 0xFFu);
        m.deadline_misses = (uint8_t)(stats.deadline_misses & 0xFFu);
        ddmr_controller_heartbeat_pack(d, &m, sizeof d);
        ddmr_e2e_protect(id, d, n, sess.own, sess.peer);
        (void)send_frame(id, d);
    }
    send_host_session(0);
    send_controller_status();
    /* absolute schedule (a late send does not shift the later ones), restarted after a stall */
    next_hb_s = (t - next_hb_s < 0.1) ? next_hb_s + 0.1 : t + 0.1;
}

static void on_error_frame(const struct can_frame *f)
{
    canid_t a = f->can_id & CAN_ERR_MASK;
    int passive = (a & CAN_ERR_CRTL) && f->can_dlc > 1u && (f->data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE));
    rxc.error_frames++;
    if (a & CAN_ERR_BUSOFF) rxc.bus_off++;
    if (passive) rxc.error_passive++;
    if (a & CAN_ERR_RESTARTED) rxc.bus_restarted++;
    if (a & CAN_ERR_BUSOFF) { /* error-passive is not bus-off: counted only */
        on_bus_off();
    } else if ((a & CAN_ERR_RESTARTED) && bus_off) {
        bus_off = 0;
        stats.bus_restarts++;
    }
}

static void on_drive_reboot(void)
{
    /* a new drive session (its hello): its sample count and counts start again (the old
     * session and every stream of it are dropped already); the answer to the hello (the
     * caller sends it) completes the handshake */
    stats.drive_reboots++;
    rebase = 1;
    have_ident = have_const = 0; /* a new boot may be another board: checked again before ENABLE */
}

/* Why the drive must not be enabled (its DriveIdentity / DriveConstants disagree with this
 * node's protocol and robot) into why (empty: no mismatch known). */
static int identity_mismatch(char *why, size_t n)
{
    int k = 0;
    why[0] = '\0';
    if (have_ident && ident.protocol_version != DDMR_PROTOCOL_VERSION) {
        k += snprintf(why + k, n - (size_t)k, "protocol_version %u (this controller: %u); ",
                      (unsigned)ident.protocol_version, (unsigned)DDMR_PROTOCOL_VERSION);
    }
    if (have_const && (long long)dconst.counts_per_rev != want_cpr && k < (int)n) {
        k += snprintf(why + k, n - (size_t)k, "counts_per_rev %lu (this controller's robot: %lld); ",
                      (unsigned long)dconst.counts_per_rev, want_cpr);
    }
    if (have_const && (long long)dconst.supply_mv != want_supply_mv && k < (int)n) {
        k += snprintf(why + k, n - (size_t)k, "supply_mv %u (this controller's robot: %lld); ",
                      (unsigned)dconst.supply_mv, want_supply_mv);
    }
    if (k >= 2 && k < (int)n) why[k - 2] = '\0';
    return k > 0;
}

static int drive_mismatch = 0; /* set once a mismatch was found: the node refuses and ends */
static int in_run_loop = 0;    /* after the start-up */

/* ENABLE only a drive whose identity and constants arrived and agree. */
static int may_enable(void)
{
    char why[256];
    if (identity_mismatch(why, sizeof why)) {
        if (!drive_mismatch) fprintf(stderr, "fm_can_node: drive refused: its %s\n", why);
        drive_mismatch = 1;
        stop_flag = 1;
        return 0;
    }
    return have_ident && have_const;
}

typedef struct {
    int kind; /* 0 none (timeout), 1 DriveStatus, 2 EncoderFeedback */
    struct ddmr_drive_status_t st;
    struct ddmr_encoder_feedback_t fb;
    double t;
} rx_t;

static uint32_t period_tick(double t);

/* Count one E2E result (past routing) in c (rxc: the drive link's, host_rxc: the host
 * link's); 1 when accepted. */
static int count_rx_in(rx_counters_t *c, ddmr_rx_status_t res, uint16_t lost, uint8_t version)
{
    switch (res) {
    case DDMR_RX_OK: c->ok++; return 1;
    case DDMR_RX_SKIP: c->counter_skip++; c->lost_frames += lost; return 1;
    case DDMR_RX_REPEAT: c->counter_repeat++; break;
    case DDMR_RX_STALE: c->counter_stale++; break;
    case DDMR_RX_BAD_CRC: c->bad_crc++; break;
    case DDMR_RX_WRONG_DLC: c->wrong_dlc++; break;
    case DDMR_RX_WRONG_SESSION: c->wrong_session++; break;
    case DDMR_RX_WRONG_VERSION:
        /* (1 in 256 corrupted frames pass a protocol-1 CRC-8 too: the drive is refused
         * only when no valid DriveStatus arrives; a host on another version is only counted) */
        c->wrong_version++;
        if (c == &rxc) {
            peer_version = version;
            wrong_version_frames++;
        }
        break;
    default: c->unknown_id++; break;
    }
    return 0;
}

static int count_rx(ddmr_rx_status_t res, uint16_t lost, uint8_t version)
{
    return count_rx_in(&rxc, res, lost, version);
}

/* protocol.e2e.E2EReceiver.classify for the controller's side: 1 DriveStatus or
 * 2 EncoderFeedback accepted (unpacked into r), 0 anything else (counted; a DriveSession
 * acted on). r->t is the arrival time: EncoderFeedback's freshness time bound counts in its
 * periods. */
/* The run loop's ENABLE of a READY drive (after a fault's clear or a reboot), once its
 * identity and constants agree. */
static void reenable_if_ready(void)
{
    if (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE && may_enable()) {
        stats.reenables++;
        send_request(DDMR_DRIVE_CONTROL_REQUEST_ENABLE_CHOICE);
    }
}

/* A uint32 bit pattern as the wire's int32 (hil.param_service.s32). */
static int32_t s32_of(uint32_t u)
{
    return u <= 0x7FFFFFFFu ? (int32_t)u : (int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1;
}

/* A commit is taken only while this node does not run the drive (ParamService's disabled). */
static int params_disabled(void)
{
    return !in_run_loop && drive_state != DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE;
}

/* await_params: a host has committed a parameter set (the drive waits READY till then). */
/* --reference host: ENABLE once the host's stream began (outer tick 0's sample, or a
 * velocity setpoint): the run's time starts with the host's. */
static int reference_ready(void)
{
    return !ref_host || fm_ref_has_sample(&rs, 0u) || rs.mode == (uint8_t)FM_REF_VELOCITY;
}

static int params_ready(void)
{
    return !await_params || pstats.commits > 0u;
}

/* hil.param_service.ParamService._op: one request on the store -> (result, value). */
static uint8_t param_op(const struct ddmr_param_request_t *q, int32_t *value)
{
    fm_param_result_t r;
    *value = 0;
    switch (q->op) {
    case DDMR_PARAM_REQUEST_OP_READ_CHOICE:
    case DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE:
        r = fm_params_read(&params, q->param_id, q->op == DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE, value);
        return (uint8_t)r;
    case DDMR_PARAM_REQUEST_OP_WRITE_CHOICE:
        r = fm_params_write(&params, q->param_id, q->value);
        if (r == FM_PARAM_OK) pstats.writes++;
        if (q->param_id < FM_PARAM_COUNT) *value = params.staged[q->param_id]; /* the staged word after the op */
        return (uint8_t)r;
    case DDMR_PARAM_REQUEST_OP_COMMIT_CHOICE: {
        fm_config_t next;
        fm_cfg_err_t code = FM_CFG_OK;
        r = fm_params_commit(&params, (uint32_t)q->value, params_disabled() != 0, &next, &code);
        if (r == FM_PARAM_CRC_MISMATCH) {
            *value = s32_of(fm_params_crc(params.staged, FM_PARAM_COUNT));
        } else if (r == FM_PARAM_REFUSED) {
            pstats.cfg_err = (uint32_t)code;
            *value = (int32_t)code;
        } else if (r == FM_PARAM_OK) {
            pstats.commits++;
            pstats.signature = params.active_crc;
            pstats.cfg_err = 0u;
            /* bound before tick 0 (commits come only outside the run loop): fm_reset on the
             * first feedback starts the controller on it */
            cfg = next;
            (void)fm_init(&fm, &cfg);
            *value = s32_of(params.active_crc);
        }
        return (uint8_t)r;
    }
    case DDMR_PARAM_REQUEST_OP_DISCARD_CHOICE:
        fm_params_discard(&params);
        *value = s32_of(params.active_crc);
        return (uint8_t)FM_PARAM_OK;
    default:
        return (uint8_t)DDMR_PARAM_RESPONSE_RESULT_BAD_OP_CHOICE;
    }
}

/* An accepted ParamRequest: the store's answer as a ParamResponse, at once. */
static void on_param_request(const struct ddmr_param_request_t *q)
{
    struct ddmr_param_response_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_PARAM_RESPONSE);
    int32_t value;
    uint8_t result;
    uint32_t n;
    pstats.requests++;
    result = param_op(q, &value);
    if (result != (uint8_t)FM_PARAM_OK) pstats.refused++;
    if (host_sess.peer == 0u) {
        return;
    }
    n = resp_n++;
    memset(&m, 0, sizeof m);
    m.counter = (uint8_t)(n & 0xFu);
    m.op = q->op;
    m.result = result;
    m.param_id = q->param_id;
    m.value = value;
    ddmr_param_response_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d, n, host_sess.own, host_sess.peer);
    (void)send_frame(id, d);
}

/* A frame of the host link (HostSession, ParamRequest; hil.controller_node._on_host_frame):
 * its own receiver state and counters; a HostSession by the session rules (answered when
 * they say so), a ParamRequest answered at once. */
static void on_host_frame(const struct can_frame *f, uint16_t id)
{
    ddmr_e2e_rx_info_t info;
    ddmr_rx_status_t res;
    if (f->can_id & CAN_RTR_FLAG) {
        host_rxc.not_data++;
        return;
    }
    if (f->can_dlc != DDMR_FRAME_DLC) {
        host_rxc.wrong_dlc++;
        return;
    }
    if (id == DDMR_FRAME_ID(node_id, DDMR_CMD_HOST_SESSION)) {
        uint8_t events = 0u, version = 0u;
        uint32_t known = host_sess.peer;
        res = ddmr_e2e_session_rx(&host_sess, id, f->data, f->can_dlc, &events, &version);
        if (!count_rx_in(&host_rxc, res, 0u, version)) {
            return;
        }
        if (events & DDMR_SESSION_NEW) {
            host_rxc.peer_reboots++;
        }
        if (host_sess.peer != known && host_sess.peer != 0u) {
            host_sessions++; /* a host learnt: the first, or one with a new session */
        }
        if (events & DDMR_SESSION_PAIR) host_pair_changed();
        if (events & DDMR_SESSION_REPLY) send_host_session(1);
        return;
    }
    if (id == DDMR_FRAME_ID(node_id, DDMR_CMD_REF_SAMPLE) || id == DDMR_FRAME_ID(node_id, DDMR_CMD_VELOCITY_SETPOINT)) {
        int is_ref = id == DDMR_FRAME_ID(node_id, DDMR_CMD_REF_SAMPLE);
        res = ddmr_e2e_check(is_ref ? &rx_ref : &rx_vel, &host_sess, id, f->data, f->can_dlc,
                             is_ref ? DDMR_COUNTER_BITS_REF_SAMPLE : DDMR_COUNTER_BITS_VELOCITY_SETPOINT, 0u, 0u, &info);
        if (!count_rx_in(&host_rxc, res, info.lost, info.peer_version)) {
            return;
        }
        if (!ref_host) {
            ref_ignored++;
        } else if (is_ref) {
            struct ddmr_ref_sample_t q;
            ddmr_ref_sample_unpack(&q, f->data, f->can_dlc);
            (void)fm_ref_part(&rs, q.part, q.stamp, q.value, ref_j_next);
        } else {
            struct ddmr_velocity_setpoint_t q;
            ddmr_velocity_setpoint_unpack(&q, f->data, f->can_dlc);
            fm_ref_velocity(&rs, q.v_mmps, q.w_mradps);
        }
        return;
    }
    res = ddmr_e2e_check(&rx_param, &host_sess, id, f->data, f->can_dlc, DDMR_COUNTER_BITS_PARAM_REQUEST, 0u, 0u, &info);
    if (count_rx_in(&host_rxc, res, info.lost, info.peer_version)) {
        struct ddmr_param_request_t q;
        ddmr_param_request_unpack(&q, f->data, f->can_dlc);
        on_param_request(&q);
    }
}

/* A frame of the host link's host -> controller direction. */
static int is_host_frame(const struct can_frame *f)
{
    uint16_t id = (uint16_t)(f->can_id & CAN_SFF_MASK);
    return (f->can_id & (CAN_EFF_FLAG | CAN_ERR_FLAG)) == 0u
           && (id == DDMR_FRAME_ID(node_id, DDMR_CMD_HOST_SESSION) || id == DDMR_FRAME_ID(node_id, DDMR_CMD_PARAM_REQUEST)
               || id == DDMR_FRAME_ID(node_id, DDMR_CMD_REF_SAMPLE)
               || id == DDMR_FRAME_ID(node_id, DDMR_CMD_VELOCITY_SETPOINT));
}

static int classify(const struct can_frame *f, rx_t *r)
{
    uint16_t id_status = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_STATUS);
    uint16_t id_fb = DDMR_FRAME_ID(node_id, DDMR_CMD_ENCODER_FEEDBACK);
    uint16_t id_diag = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_DIAGNOSTICS);
    uint16_t id_session = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_SESSION);
    uint16_t id_ident = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_IDENTITY);
    uint16_t id_const = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONSTANTS);
    ddmr_e2e_rx_state_t *state, before;
    ddmr_e2e_rx_info_t info;
    uint8_t bits;
    uint16_t id;
    ddmr_rx_status_t res;
    if (f->can_id & CAN_ERR_FLAG) {
        on_error_frame(f);
        return 0;
    }
    if (is_host_frame(f)) {
        on_host_frame(f, (uint16_t)(f->can_id & CAN_SFF_MASK));
        return 0;
    }
    if (f->can_id & CAN_RTR_FLAG) {
        rxc.not_data++;
        return 0;
    }
    id = (uint16_t)(f->can_id & CAN_SFF_MASK);
    if ((f->can_id & CAN_EFF_FLAG) != 0u) {
        rxc.unknown_id++;
        return 0;
    }
    if (id == id_status) {
        state = &rx_status;
        bits = DDMR_COUNTER_BITS_DRIVE_STATUS;
    } else if (id == id_fb) {
        state = &rx_fb;
        bits = DDMR_COUNTER_BITS_ENCODER_FEEDBACK;
    } else if (id == id_diag) {
        state = &rx_diag;
        bits = DDMR_COUNTER_BITS_DRIVE_DIAGNOSTICS;
    } else if (id == id_session) {
        state = NULL;
        bits = DDMR_COUNTER_BITS_DRIVE_SESSION;
    } else if (id == id_ident) {
        state = &rx_ident;
        bits = DDMR_COUNTER_BITS_DRIVE_IDENTITY;
    } else if (id == id_const) {
        state = &rx_const;
        bits = DDMR_COUNTER_BITS_DRIVE_CONSTANTS;
    } else {
        rxc.unknown_id++;
        return 0;
    }
    if (f->can_dlc != DDMR_FRAME_DLC) {
        rxc.wrong_dlc++;
        return 0;
    }
    if (state == NULL) { /* DriveSession */
        uint8_t events = 0u, version = 0u;
        res = ddmr_e2e_session_rx(&sess, id, f->data, f->can_dlc, &events, &version);
        if (!count_rx(res, 0u, version)) {
            return 0;
        }
        if (events & DDMR_SESSION_NEW) rxc.peer_reboots++;
        if (events & DDMR_SESSION_PAIR) pair_changed();
        if (bus_off) { /* a frame got through: the bus is back */
            bus_off = 0;
            stats.bus_restarts++;
        }
        if (events & DDMR_SESSION_NEW) on_drive_reboot();
        if (events & DDMR_SESSION_REPLY) send_session(1);
        return 0;
    }
    before = *state;
    if (id == id_fb) {
        res = ddmr_e2e_check_fresh(state, &sess, id, f->data, f->can_dlc, bits, period_tick(r->t), 0u, &info);
    } else {
        res = ddmr_e2e_check(state, &sess, id, f->data, f->can_dlc, bits, 0u,
                             id == id_status ? DDMR_E2E_VERSIONED : 0u, &info);
    }
    if (!count_rx(res, info.lost, info.peer_version)) {
        return 0;
    }
    if (bus_off) { /* a frame got through: the bus is back */
        bus_off = 0;
        stats.bus_restarts++;
    }
    if (id == id_status) {
        ddmr_drive_status_unpack(&r->st, f->data, f->can_dlc);
        return 1;
    }
    if (id == id_fb) {
        rx_fb_undo = before;
        rx_fb_undo_lost = info.lost;
        ddmr_encoder_feedback_unpack(&r->fb, f->data, f->can_dlc);
        return 2;
    }
    if (id == id_ident || id == id_const) {
        int known = have_ident && have_const;
        if (id == id_ident) {
            ddmr_drive_identity_unpack(&ident, f->data, f->can_dlc);
            have_ident = 1;
        } else {
            ddmr_drive_constants_unpack(&dconst, f->data, f->can_dlc);
            have_const = 1;
        }
        if (!known && in_run_loop) {
            reenable_if_ready(); /* a rebooted drive's READY came before its identity: enable it now */
        }
    }
    return 0; /* DriveDiagnostics, DriveIdentity, DriveConstants: checked, counted, kept */
}

/* The feedback just accepted failed the plausibility check: count it implausible instead
 * of ok/counter_skip and restore the receive state from before it (E2EReceiver.
 * reject_implausible). */
static void reject_implausible_fb(void)
{
    rx_fb = rx_fb_undo;
    if (rx_fb_undo_lost != 0u) {
        rxc.counter_skip--;
        rxc.lost_frames -= rx_fb_undo_lost;
    } else {
        rxc.ok--;
    }
    rxc.implausible++;
}

/* Next accepted DriveStatus/EncoderFeedback before deadline (kind 0 on timeout); sends
 * the heartbeat when due. A frame already queued is taken even past the deadline. */
static rx_t recv_until(double deadline)
{
    rx_t r;
    memset(&r, 0, sizeof r);
    for (;;) {
        double t = now_s();
        double wait;
        struct pollfd p;
        struct can_frame f;
        int n;
        if (stop_flag) {
            r.t = t;
            return r;
        }
        if (operator_clear_flag) {
            operator_clear_flag = 0;
            send_request(DDMR_DRIVE_CONTROL_REQUEST_OPERATOR_CLEAR_CHOICE);
            stats.operator_requests++;
        }
        if (t >= next_hb_s) {
            send_heartbeat(t);
        }
        if (pending_n > 0u) { /* read while waiting for a reference sample, in order */
            f = pending[pending_head];
            pending_head = (pending_head + 1u) % PENDING_MAX;
            pending_n--;
            r.t = now_s();
            r.kind = classify(&f, &r);
            if (r.kind != 0) {
                return r;
            }
            continue;
        }
        wait = (deadline < next_hb_s ? deadline : next_hb_s) - t;
        p.fd = sock;
        p.events = POLLIN;
        n = poll(&p, 1, wait > 0.0 ? (int)ceil(wait * 1000.0) : 0);
        if (n <= 0) {
            if (now_s() >= deadline) {
                r.t = now_s();
                return r;
            }
            continue;
        }
        if (read(sock, &f, sizeof f) != (ssize_t)sizeof f) {
            continue;
        }
        r.t = now_s();
        stats.frames_received++;
        r.kind = classify(&f, &r);
        if (r.kind != 0) {
            return r;
        }
    }
}

static int open_can(const char *channel)
{
    struct ifreq ifr;
    struct sockaddr_can addr;
    struct can_filter flt[10];
    can_err_mask_t err_mask = CAN_ERR_MASK; /* every error frame: counted, bus-off acted on */
    unsigned i;
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        fprintf(stderr, "fm_can_node: socket(PF_CAN): %s\n", strerror(errno));
        return -1;
    }
    memset(&ifr, 0, sizeof ifr);
    strncpy(ifr.ifr_name, channel, IFNAMSIZ - 1);
    if (ioctl(s, SIOCGIFINDEX, &ifr) < 0) {
        fprintf(stderr, "fm_can_node: channel %s: %s\n", channel, strerror(errno));
        close(s);
        return -1;
    }
    flt[0].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_STATUS);
    flt[1].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_ENCODER_FEEDBACK);
    flt[2].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_DIAGNOSTICS);
    flt[3].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_SESSION);
    flt[4].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_IDENTITY);
    flt[5].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONSTANTS);
    flt[6].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_HOST_SESSION); /* the host link */
    flt[7].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_PARAM_REQUEST);
    flt[8].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_REF_SAMPLE); /* the reference stream */
    flt[9].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_VELOCITY_SETPOINT);
    for (i = 0u; i < 10u; i++) flt[i].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, flt, sizeof flt);
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask);
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "fm_can_node: bind %s: %s\n", channel, strerror(errno));
        close(s);
        return -1;
    }
    return s;
}

/* Setup file: FM_CONFIG_WORDS config words, x0 y0 th0_frac48 th0_turns, the plausibility
 * bound in counts per drive period (0: none), inner_dt_s, n_refs, then n_refs reference
 * samples of 5 words (x_r y_r th_r v_r w_r). */
static int32_t *refs;
static long n_refs;
static long long x0, y0v, th_frac0, turns0;
static double max_counts, dt_s;

/* This node's clock for the freshness time bound, modulo 2^32 (Python:
 * ControllerNode._freshness_ticks): realtime, whole inner periods of t; lockstep, the
 * commands sent, which a slow host cannot stretch (the drive's clock runs on them). */
static uint32_t period_tick(double t)
{
    if (lockstep) {
        return cmds_taken;
    }
    return (uint32_t)(uint64_t)floor(t / dt_s);
}

static int load_setup(const char *path)
{
    FILE *f = fopen(path, "r");
    int32_t cw[FM_CONFIG_WORDS];
    unsigned i;
    long k;
    long long v;
    fm_cfg_err_t cfg_err;
    if (f == NULL) {
        fprintf(stderr, "fm_can_node: --setup %s: %s\n", path, strerror(errno));
        return -1;
    }
    for (i = 0u; i < FM_CONFIG_WORDS; i++) {
        if (fscanf(f, "%lld", &v) != 1) {
            goto bad;
        }
        cw[i] = (int32_t)v;
    }
    if (fscanf(f, "%lld %lld %lld %lld %lf %lf %ld %lld %lld", &x0, &y0v, &th_frac0, &turns0, &max_counts, &dt_s,
               &n_refs, &want_cpr, &want_supply_mv) != 9
        || n_refs < 1 || n_refs > 100000000L || !(dt_s > 0.0) || want_cpr < 1 || want_cpr > 0xFFFFFF
        || want_supply_mv < 1 || want_supply_mv > 0xFFFF) {
        goto bad;
    }
    refs = malloc((size_t)n_refs * 5u * sizeof *refs);
    if (refs == NULL) {
        goto bad;
    }
    for (k = 0; k < n_refs * 5; k++) {
        if (fscanf(f, "%lld", &v) != 1) {
            goto bad;
        }
        refs[k] = (int32_t)v;
    }
    fclose(f);
    fm_config_from_words(&cfg, cw);
    cfg_err = fm_init(&fm, &cfg);
    if (cfg_err != FM_CFG_OK) {
        fprintf(stderr, "fm_can_node: --setup %s: configuration rejected (fm_config_check %d, docs/FIRMWARE.md)\n",
                path, (int)cfg_err);
        return -1;
    }
    return 0;
bad:
    fprintf(stderr, "fm_can_node: --setup %s: malformed (see hil.c_node.write_setup)\n", path);
    fclose(f);
    return -1;
}

/* Lockstep, host reference: hold the tick until outer tick j's sample is complete, at most
 * REF_WAIT_S (a stream in progress, or the first sample); other frames are queued. */
static void await_sample(uint32_t j)
{
    double t_end = now_s() + REF_WAIT_S;
    int waits = rs.mode == (uint8_t)FM_REF_TRAJECTORY || (j == 0u && rs.mode == (uint8_t)FM_REF_IDLE);
    if (!waits) return;
    while (!fm_ref_has_sample(&rs, j)
           && (rs.mode == (uint8_t)FM_REF_TRAJECTORY || rs.mode == (uint8_t)FM_REF_IDLE)) {
        struct pollfd p;
        struct can_frame f;
        double left = t_end - now_s();
        if (left <= 0.0 || stop_flag || pending_n >= PENDING_MAX) return;
        p.fd = sock;
        p.events = POLLIN;
        if (poll(&p, 1, (int)ceil((left < 0.05 ? left : 0.05) * 1000.0)) <= 0) continue;
        if (read(sock, &f, sizeof f) != (ssize_t)sizeof f) continue;
        if (is_host_frame(&f)) {
            stats.frames_received++;
            on_host_frame(&f, (uint16_t)(f.can_id & CAN_SFF_MASK));
        } else {
            pending[(pending_head + pending_n) % PENDING_MAX] = f;
            pending_n++;
        }
    }
}

/* The reference the step about to run reads (on outer ticks): the host's for outer tick
 * k_ref / N (hil.controller_node.ControllerNode._ref). */
static void host_ref_for_tick(long k_ref)
{
    uint32_t j = (uint32_t)(k_ref / (long)cfg.inner_per_outer);
    if (j < ref_j_next) j = ref_j_next;
    if (lockstep) await_sample(j);
    fm_ref_next(&rs, j, &ref_cur);
    ref_j_next = j + 1u;
    if (rs.extrapolated) ref_missing++;
    else if (rs.mode == (uint8_t)FM_REF_TRAJECTORY) ref_samples++;
    outer_pending = 1;
}

static void tick(uint32_t er, uint32_t el, long k_ref)
{
    fm_ref_t r;
    if (ref_host) {
        if (fm_outer_due(&fm)) host_ref_for_tick(k_ref);
        (void)fm_tick(&fm, er, el, &ref_cur);
        return;
    }
    const int32_t *w = &refs[(k_ref < n_refs ? k_ref : n_refs - 1) * 5];
    r.x_r = w[0];
    r.y_r = w[1];
    r.th_r = (uint32_t)w[2];
    r.v_r = w[3];
    r.w_r = w[4];
    (void)fm_tick(&fm, er, el, &r);
}

/* ((a - b + mod/2) mod mod) - mod/2 for a power-of-two mod: the wrap-safe difference */
static long wrap_diff(long a, long b, long mod)
{
    return ((a - b + mod / 2) & (mod - 1)) - mod / 2;
}

static long floor_div(long a, long b) /* Python's // for b > 0 */
{
    long q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

static const char *drive_state_name(int s)
{
    switch (s) {
    case DDMR_DRIVE_STATUS_STATE_INIT_CHOICE: return "INIT";
    case DDMR_DRIVE_STATUS_STATE_READY_CHOICE: return "READY";
    case DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE: return "RUNNING";
    case DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE: return "FAULT";
    default: return "UNKNOWN";
    }
}

/* The run after start-up (hil.controller_node.ControllerNode._loop). */
typedef struct {
    int have_last;
    long enc_r, enc_l; /* uint24 counts of the last accepted feedback */
    long raw_r, raw_l; /* its 16-bit wire counts: the next frame unwraps against these */
    long sample_count;
    double t_rx;
} last_fb_t;

static double fb_timeout = 0.003, safe_stop_after = 0.05, ambiguous_outage = -1.0, deadline_s;
static long k_ref;
static last_fb_t last;
static FILE *rows;

static double timeout_s(void)
{
    /* lockstep has no wall-clock rate: only a stalled drive or a lost frame times out */
    return lockstep ? (fb_timeout > 0.5 ? fb_timeout : 0.5) : fb_timeout;
}

static void on_timeout(double t)
{
    stats.fb_timeouts++;
    if (!lockstep && !ambiguous && t - last.t_rx > ambiguous_outage) {
        /* the 12-bit sample count can no longer size this outage: renew the session (both
         * nodes restart every stream at n 0) and size the gap by the time watched (never on
         * a shorter outage: a stale frame after an outage is rejected like any other) */
        ambiguous = 1;
        if (ddmr_e2e_session_renew(&sess) == 0) {
            (void)ddmr_e2e_session_renew(&host_sess); /* the same own session on both links */
            pair_changed();
            host_pair_changed();
            stats.session_renewals++;
        }
        send_session(0);
    }
    if (t - last.t_rx >= safe_stop_after) {
        if (ctrl_state != CTRL_SAFE_STOP) stats.safe_stops++;
        ctrl_state = CTRL_SAFE_STOP;
        send_command(0, 0);
    } else {
        ctrl_state = CTRL_HOLD;
        stats.holds++;
        send_command(last_mv[0], last_mv[1]);
    }
}

/* The drive's fault flags and clear refusal as it reports them (a refusal counted once per change). */
static void note_status(const struct ddmr_drive_status_t *st)
{
    if (st->clear_refusal != stats.drive_clear_refusal && st->clear_refusal != 0u) stats.clear_refusals++;
    stats.drive_clear_refusal = st->clear_refusal;
    stats.drive_fault_flags = st->fault_flags;
}

/* CLEAR_FAULT for a communication fault, at most max_auto_clears in any auto_clear_window. */
static void auto_clear(double t)
{
    while (auto_clear_n > 0 && t - auto_clear_s[auto_clear_head] >= auto_clear_window) {
        auto_clear_head = (auto_clear_head + 1) % AUTO_CLEAR_MAX;
        auto_clear_n--;
    }
    if (auto_clear_n >= max_auto_clears) {
        stats.auto_clear_limit_hits++;
        return;
    }
    auto_clear_s[(auto_clear_head + auto_clear_n) % AUTO_CLEAR_MAX] = t;
    auto_clear_n++;
    stats.auto_clears++;
    send_request(DDMR_DRIVE_CONTROL_REQUEST_CLEAR_FAULT_CHOICE);
}

static void on_status(const struct ddmr_drive_status_t *st)
{
    int prev = drive_state;
    drive_state = st->state;
    note_status(st);
    if (drive_state == DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE && prev != DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE) {
        stats.drive_faults++;
        if ((st->fault_flags & HARDWARE_FAULTS) != 0u) stats.hardware_faults++; /* the operator's to clear */
        else auto_clear(now_s());
    } else {
        reenable_if_ready();
    }
}

/* Drive periods since the last feedback used (1: none lost): the sample count difference,
 * exact below 2048 periods (the receiver accepts nothing else); after a drive reboot, or
 * after an outage that outgrew it (the session renewed: the new pair's sample count starts
 * anew), the watched time. */
static long fb_gap(const struct ddmr_encoder_feedback_t *fb, double t_rx)
{
    long d, gap;
    if (!last.have_last) return 1;
    gap = (long)nearbyint((t_rx - last.t_rx) / dt_s); /* round half to even, as Python */
    if (gap < 1) gap = 1;
    if (rebase) return gap;
    if (!ambiguous) {
        d = ((long)fb->sample_count - last.sample_count) & (SAMPLE_MOD - 1);
        return d == 0 ? SAMPLE_MOD : d;
    }
    stats.long_gaps++;
    stats.last_long_gap_periods = (uint32_t)gap;
    return gap;
}

/* milli-units of a Q.frac value, round half up, saturated to int16 */
static int16_t milli16(int32_t x, unsigned frac)
{
    int64_t m = (((int64_t)x * 1000) + ((int64_t)1 << (frac - 1u))) >> frac;
    return (int16_t)(m < -32768 ? -32768 : (m > 32767 ? 32767 : m));
}

/* The state stream after an outer tick (once a host is known): StatePose, StateHeading,
 * StateWheels, StateEso, one counter for the four (hil.controller_node.send_state). */
static void send_state_frame(uint8_t cmd, uint8_t *d, uint32_t n)
{
    uint16_t id = DDMR_FRAME_ID(node_id, cmd);
    ddmr_e2e_protect(id, d, n, host_sess.own, host_sess.peer);
    if (send_frame(id, d)) state_frames++;
}

static void send_state(void)
{
    uint8_t d[8];
    uint32_t n;
    int64_t xmm, ymm;
    outer_pending = 0;
    if (host_sess.peer == 0u) return;
    n = state_n++;
    xmm = (((int64_t)fm.x_com * 1000) + ((int64_t)1 << 19)) >> 20;
    ymm = (((int64_t)fm.y_com * 1000) + ((int64_t)1 << 19)) >> 20;
    {
        struct ddmr_state_pose_t m;
        memset(&m, 0, sizeof m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.x_mm = (int32_t)(xmm < -524288 ? -524288 : (xmm > 524287 ? 524287 : xmm));
        m.y_mm = (int32_t)(ymm < -524288 ? -524288 : (ymm > 524287 ? 524287 : ymm));
        ddmr_state_pose_pack(d, &m, sizeof d);
        send_state_frame(DDMR_CMD_STATE_POSE, d, n);
    }
    {
        struct ddmr_state_heading_t m;
        memset(&m, 0, sizeof m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.theta_bam16 = (uint16_t)((fm.th_bam + 0x8000u) >> 16);
        m.outer_index = (uint16_t)((ref_j_next - 1u) & 0xFFFFu);
        m.mode = rs.mode;
        m.saturated = (uint8_t)sat_since_state;
        m.extrapolated = rs.extrapolated ? 1u : 0u;
        ddmr_state_heading_pack(d, &m, sizeof d);
        send_state_frame(DDMR_CMD_STATE_HEADING, d, n);
    }
    {
        struct ddmr_state_wheels_t m;
        memset(&m, 0, sizeof m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.enc_r = (uint16_t)(last.raw_r & 0xFFFF);
        m.enc_l = (uint16_t)(last.raw_l & 0xFFFF);
        m.ref_missing = (uint8_t)(rs.missing & 0xFFu);
        ddmr_state_wheels_pack(d, &m, sizeof d);
        send_state_frame(DDMR_CMD_STATE_WHEELS, d, n);
    }
    {
        struct ddmr_state_eso_t m;
        memset(&m, 0, sizeof m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.f0hat_v_mmps2 = milli16(fm.eso_v.x2hat, 20u);
        m.f0hat_w_mradps2 = milli16(fm.eso_w.x2hat, 20u);
        m.ctrl_state = (uint8_t)ctrl_state;
        m.drive_state = (uint8_t)(drive_state < 0 ? 0 : drive_state); /* INIT while none has come */
        m.drive_fault = stats.drive_fault_flags != 0u ? 1u : 0u;
        ddmr_state_eso_pack(d, &m, sizeof d);
        send_state_frame(DDMR_CMD_STATE_ESO, d, n);
    }
    sat_since_state = 0;
}

static void on_feedback(const struct ddmr_encoder_feedback_t *fbw, double t_rx)
{
    long k = (long)stats.steps;
    long er, el;
    double t_send;
    {   /* the first feedback echoing a command's counter closes its latency (matched once) */
        double t_sent = cmd_sent_s[fbw->cmd_counter_echo & 0xFu];
        if (t_sent >= 0.0) {
            samples_add(&latency_samples, t_rx - t_sent);
            cmd_sent_s[fbw->cmd_counter_echo & 0xFu] = -1.0;
        }
    }
    /* 24-bit counts: the wrap-safe 16-bit difference to the last accepted frame; a new
     * boot's counts continue from the last known position */
    if (!last.have_last) {
        er = fbw->enc_r;
        el = fbw->enc_l;
    } else if (rebase) {
        er = last.enc_r;
        el = last.enc_l;
    } else {
        er = (last.enc_r + wrap_diff(fbw->enc_r, last.raw_r, WIRE_ENC_MOD)) & (ENC_MOD - 1);
        el = (last.enc_l + wrap_diff(fbw->enc_l, last.raw_l, WIRE_ENC_MOD)) & (ENC_MOD - 1);
    }
    if (k == 0) {
        fm_reset(&fm, (int32_t)x0, (int32_t)y0v, th_frac0, (int32_t)turns0, (uint32_t)er, (uint32_t)el);
    } else {
        long gap = fb_gap(fbw, t_rx);
        long periods = gap;
        long dr = wrap_diff(er, last.enc_r, ENC_MOD);
        long dl = wrap_diff(el, last.enc_l, ENC_MOD);
        if (!lockstep) {
            /* the drive's clock never runs ahead of the wall clock (+2 periods for jitter) */
            long p2 = (long)ceil((t_rx - last.t_rx) / dt_s) + 2;
            if (p2 > periods) periods = p2;
        }
        if (!rebase && max_counts > 0.0
            && (fabs((double)dr) > max_counts * (double)periods || fabs((double)dl) > max_counts * (double)periods)) {
            /* a corruption the CRC missed: as if it never arrived */
            reject_implausible_fb();
            stats.implausible_feedback++;
            if (ambiguous) stats.long_gaps--;
            return;
        }
        if ((uint32_t)gap > stats.max_gap_periods) stats.max_gap_periods = (uint32_t)gap;
        if (gap > 1) { /* catch-up: missed ticks on interpolated counts, outputs discarded */
            long n = gap < MAX_CATCH_UP_TICKS ? gap : MAX_CATCH_UP_TICKS;
            long j;
            for (j = 1; j < n; j++) {
                long cr = (last.enc_r + floor_div(dr * j, n)) & (ENC_MOD - 1);
                long cl = (last.enc_l + floor_div(dl * j, n)) & (ENC_MOD - 1);
                k_ref++;
                tick((uint32_t)cr, (uint32_t)cl, k_ref);
            }
            k_ref += gap - n + 1;
        } else {
            k_ref++;
        }
    }
    last.have_last = 1;
    last.t_rx = t_rx;
    last.raw_r = fbw->enc_r;
    last.raw_l = fbw->enc_l;
    last.enc_r = er;
    last.enc_l = el;
    last.sample_count = fbw->sample_count;
    rebase = 0;
    ambiguous = 0;
    ctrl_state = CTRL_RUNNING;
    tick((uint32_t)er, (uint32_t)el, k_ref);
    send_command(fm_volt_q21_to_mv(fm.u_r), fm_volt_q21_to_mv(fm.u_l));
    t_send = now_s();
    samples_add(&compute_samples, t_send - t_rx);
    if (last_step_send_s >= 0.0) samples_add(&period_samples, t_send - last_step_send_s);
    last_step_send_s = t_send;
    if (!lockstep && t_send - t_rx > deadline_s) stats.deadline_misses++;
    fm_update_com_pose(&fm); /* the telemetry the Python node logs, as it does */
    if (ref_host) {
        sat_since_state |= fm.saturated ? 1 : 0;
        if (outer_pending) send_state();
    }
    fprintf(rows,
            "%ld %ld %ld %d %d %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32
            " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId64 " %d\n",
            k, er, el, last_mv[0], last_mv[1], fm.u_r, fm.u_l, fm.v_p, fm.w_p, fm.v_meas, fm.w_meas, fm.eso_v.x2hat,
            fm.eso_w.x2hat, fm.x_com, fm.y_com, fm.turns, fm.th_frac, (int)fm.saturated);
    stats.steps++;
}

static int run_loop(long n_steps)
{
    double t = now_s(), fb_deadline;
    ctrl_state = CTRL_RUNNING;
    in_run_loop = 1;
    if (ref_host && fm_refstream_config(&cfg, &rs.cfg) != 0) { /* a committed set with another outer rate */
        fprintf(stderr, "fm_can_node: outer_hz %" PRId32 ": the reference stream takes %d..%d Hz\n", cfg.outer_hz,
                FM_REF_OUTER_HZ_MIN, FM_REF_OUTER_HZ_MAX);
        return 0;
    }
    last.t_rx = t;
    fb_deadline = t + (lockstep ? (fb_timeout > 0.5 ? fb_timeout : 0.5) : fb_timeout);
    while ((long)stats.steps < n_steps) {
        rx_t m;
        if (stop_flag) return 0;
        m = recv_until(fb_deadline);
        if (m.kind == 0) {
            if (stop_flag) return 0;
            on_timeout(m.t);
            fb_deadline = m.t + timeout_s();
        } else if (m.kind == 1) {
            on_status(&m.st);
        } else {
            uint32_t before = stats.steps;
            on_feedback(&m.fb, m.t);
            if (stats.steps != before) fb_deadline = m.t + timeout_s();
        }
    }
    return 1;
}

/* Bring the drive to RUNNING: 1 once it is, 0 timeout/stop, -1 refused (another version). */
static int startup(double startup_timeout)
{
    double t_end = now_s() + startup_timeout, next_req = 0.0;
    int first_seen = 1, known;
    while (!stop_flag) {
        double t = now_s();
        rx_t m;
        if (drive_state < 0 && wrong_version_frames >= VERSION_REFUSE_FRAMES) return -1;
        if (t >= t_end) {
            char why[160];
            if (drive_state < 0 && wrong_version_frames > 0u) return -1;
            snprintf(why, sizeof why, "; it waits for a host's parameter commit (await_params) and none came "
                     "(%" PRIu32 " parameter requests seen)", pstats.requests);
            fprintf(stderr, "fm_can_node: drive did not reach RUNNING within %g s (last state: %s)%s\n",
                    startup_timeout, drive_state < 0 ? "no DriveStatus" : drive_state_name(drive_state),
                    (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE && !reference_ready())
                        ? "; it waits for the host's reference stream (--reference host) and none came"
                    : (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE && !params_ready())
                        ? why
                    : (drive_state == DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE && (stats.drive_fault_flags & HARDWARE_FAULTS))
                        ? "; the drive reports a hardware fault, which only an operator's OPERATOR_CLEAR clears once "
                          "its cause is gone (--operator-clear-at-start 1 or SIGUSR1)"
                    : (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE && !(have_ident && have_const))
                        ? "; it sent no DriveIdentity / DriveConstants (a board on an older protocol?)"
                        : "");
            return 0;
        }
        if (drive_state >= 0 && t >= next_req) {
            if (drive_state == DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE) {
                if ((stats.drive_fault_flags & HARDWARE_FAULTS) == 0u) {
                    auto_clear(t); /* repeats too count against the retry limit */
                } else if (operator_clear_at_start) {
                    send_request(DDMR_DRIVE_CONTROL_REQUEST_OPERATOR_CLEAR_CHOICE);
                    stats.operator_requests++;
                }
            } else if (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE && may_enable() && params_ready()
                       && reference_ready()) {
                send_request(DDMR_DRIVE_CONTROL_REQUEST_ENABLE_CHOICE);
            }
            /* left running by someone else: restart it so that t = 0 is ours */
            else if (drive_state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE) send_request(DDMR_DRIVE_CONTROL_REQUEST_DISABLE_CHOICE);
            next_req = t + 0.1;
        }
        known = have_ident && have_const;
        m = recv_until(t_end < t + 0.02 ? t_end : t + 0.02);
        if (!known && have_ident && have_const) {
            next_req = 0.0; /* the handshake's identity came after its READY: enable now, not in 0.1 s */
        }
        if (m.kind == 1) {
            int prev = drive_state;
            drive_state = m.st.state;
            note_status(&m.st);
            if (m.st.state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE && !first_seen) {
                return 1;
            }
            first_seen = 0;
            if (prev != drive_state) {
                next_req = 0.0;
            }
        }
    }
    return 0;
}

/* A session for a node with no counter of its own: the wall clock in 100 ms units since
 * 2026-01-01 UTC (protocol.codec.new_session; a board: its NVM counter + 1). 0: the
 * clock is outside 2026..2039. */
static uint32_t draw_session(void)
{
    struct timespec ts;
    double units;
    clock_gettime(CLOCK_REALTIME, &ts);
    units = floor(((double)ts.tv_sec - 1767225600.0 + (double)ts.tv_nsec * 1e-9) * 10.0);
    if (units < 1.0) return 1u;
    if (units > 4294967295.0) return 0u;
    return (uint32_t)units;
}

static const char *refusal_name(uint32_t r)
{
    switch (r) {
    case 0u: return "NONE";
    case 1u: return "BUS_OFF";
    case 2u: return "CAUSE_PRESENT";
    case 3u: return "OPERATOR_CLEAR_REQUIRED";
    default: return "UNKNOWN";
    }
}

/* protocol.e2e.RxCounters.as_dict: ", "name": {...}" with accepted, rejected, received. */
static void write_rx_counters(FILE *sf, const char *name, const rx_counters_t *c)
{
    uint32_t accepted = c->ok + c->counter_skip;
    uint32_t rejected = c->counter_repeat + c->counter_stale + c->bad_crc + c->wrong_dlc + c->unknown_id + c->not_data
                        + c->wrong_version + c->wrong_session + c->error_frames + c->implausible;
    fprintf(sf,
            ", \"%s\": {\"ok\": %" PRIu32 ", \"counter_skip\": %" PRIu32 ", \"counter_repeat\": %" PRIu32
            ", \"counter_stale\": %" PRIu32 ", \"bad_crc\": %" PRIu32 ", \"wrong_dlc\": %" PRIu32
            ", \"unknown_id\": %" PRIu32 ", \"not_data\": %" PRIu32 ", \"wrong_version\": %" PRIu32
            ", \"wrong_session\": %" PRIu32 ", \"error_frames\": %" PRIu32 ", \"lost_frames\": %" PRIu32
            ", \"implausible\": %" PRIu32 ", \"bus_off\": %" PRIu32 ", \"error_passive\": %" PRIu32
            ", \"bus_restarted\": %" PRIu32 ", \"peer_reboots\": %" PRIu32 ", \"accepted\": %" PRIu32
            ", \"rejected\": %" PRIu32 ", \"received\": %" PRIu32 "}",
            name, c->ok, c->counter_skip, c->counter_repeat, c->counter_stale, c->bad_crc, c->wrong_dlc, c->unknown_id,
            c->not_data, c->wrong_version, c->wrong_session, c->error_frames, c->lost_frames, c->implausible,
            c->bus_off, c->error_passive, c->bus_restarted, c->peer_reboots, accepted, rejected, accepted + rejected);
}

static void write_stats(const char *path, const char *end_reason)
{
    FILE *sf = fopen(path, "w");
    char pv[16];
    if (sf == NULL) {
        fprintf(stderr, "fm_can_node: --stats %s: %s\n", path, strerror(errno));
        return;
    }
    if (peer_version < 0) snprintf(pv, sizeof pv, "null");
    else snprintf(pv, sizeof pv, "%d", peer_version);
    fprintf(sf,
            "{\"steps\": %" PRIu32 ", \"frames_sent\": %" PRIu32 ", \"frames_received\": %" PRIu32
            ", \"send_errors\": %" PRIu32 ", \"fb_timeouts\": %" PRIu32 ", \"holds\": %" PRIu32
            ", \"safe_stops\": %" PRIu32 ", \"deadline_misses\": %" PRIu32 ", \"drive_faults\": %" PRIu32
            ", \"reenables\": %" PRIu32 ", \"implausible_feedback\": %" PRIu32 ", \"long_gaps\": %" PRIu32
            ", \"last_long_gap_periods\": %" PRIu32 ", \"max_gap_periods\": %" PRIu32 ", \"drive_reboots\": %" PRIu32
            ", \"session_renewals\": %" PRIu32 ", \"bus_off_events\": %" PRIu32 ", \"bus_restarts\": %" PRIu32
            ", \"hardware_faults\": %" PRIu32 ", \"auto_clears\": %" PRIu32 ", \"auto_clear_limit_hits\": %" PRIu32
            ", \"operator_requests\": %" PRIu32 ", \"clear_refusals\": %" PRIu32 ", \"drive_fault_flags\": %" PRIu32
            ", \"drive_clear_refusal\": \"%s\", \"command_gap_max_us\": %.3f"
            ", \"session\": %" PRIu32 ", \"drive_session\": %" PRIu32
            ", \"protocol_version\": %u, \"peer_version\": %s, \"drive_state\": \"%s\", \"end_reason\": \"%s\"",
            stats.steps, stats.frames_sent, stats.frames_received, stats.send_errors, stats.fb_timeouts, stats.holds,
            stats.safe_stops, stats.deadline_misses, stats.drive_faults, stats.reenables, stats.implausible_feedback,
            stats.long_gaps, stats.last_long_gap_periods, stats.max_gap_periods, stats.drive_reboots,
            stats.session_renewals, stats.bus_off_events, stats.bus_restarts, stats.hardware_faults, stats.auto_clears,
            stats.auto_clear_limit_hits, stats.operator_requests, stats.clear_refusals, stats.drive_fault_flags,
            refusal_name(stats.drive_clear_refusal), cmd_gap_max_s * 1e6, sess.own, sess.peer,
            (unsigned)DDMR_PROTOCOL_VERSION, pv, drive_state_name(drive_state), end_reason);
    write_rx_counters(sf, "rx", &rxc);
    fprintf(sf,
            ", \"host_sessions\": %" PRIu32 ", \"param_signature\": %" PRIu32 ", \"params\": {\"requests\": %" PRIu32
            ", \"refused\": %" PRIu32 ", \"writes\": %" PRIu32 ", \"commits\": %" PRIu32 ", \"signature\": %" PRIu32
            ", \"cfg_err\": %" PRIu32 "}",
            host_sessions, pstats.signature, pstats.requests, pstats.refused, pstats.writes, pstats.commits,
            pstats.signature, pstats.cfg_err);
    write_rx_counters(sf, "host_rx", &host_rxc);
    {
        static const char *const mode_names[4] = {"IDLE", "TRAJECTORY", "VELOCITY", "STOPPING"};
        fprintf(sf,
                ", \"reference\": \"%s\", \"ref_samples\": %" PRIu32 ", \"ref_missing\": %" PRIu32
                ", \"ref_late\": %" PRIu32 ", \"ref_bad_part\": %" PRIu32 ", \"ref_ignored\": %" PRIu32
                ", \"ref_stops\": %" PRIu32 ", \"ref_mode\": \"%s\", \"state_frames\": %" PRIu32,
                ref_host ? "host" : "scenario", ref_samples, ref_missing, rs.late, rs.bad_part, ref_ignored, rs.stops,
                mode_names[rs.mode & 3u], state_frames);
    }
    /* the period stats first: the period error below overwrites their samples */
    write_duration_stats(sf, "loop_period", &period_samples, -1.0);
    write_duration_stats(sf, "loop_period_error", &period_samples, dt_s);
    write_duration_stats(sf, "compute", &compute_samples, -1.0);
    write_duration_stats(sf, "latency", &latency_samples, -1.0);
    fprintf(sf, "}\n");
    fclose(sf);
}

int main(int argc, char **argv)
{
    const char *channel = "vcan0", *setup = NULL, *rows_path = NULL, *stats_path = NULL, *mode = "lockstep";
    double startup_timeout = 5.0;
    long n_steps = 0;
    long long session_arg = 0;
    uint32_t own_session;
    int i, up;
    const char *end_reason = "stopped";
    for (i = 1; i + 1 < argc; i += 2) {
        const char *a = argv[i], *v = argv[i + 1];
        if (!strcmp(a, "--channel")) channel = v;
        else if (!strcmp(a, "--setup")) setup = v;
        else if (!strcmp(a, "--rows")) rows_path = v;
        else if (!strcmp(a, "--stats")) stats_path = v;
        else if (!strcmp(a, "--steps")) n_steps = strtol(v, NULL, 10);
        else if (!strcmp(a, "--node-id")) node_id = (uint8_t)strtoul(v, NULL, 10);
        else if (!strcmp(a, "--mode")) mode = v;
        else if (!strcmp(a, "--feedback-timeout")) fb_timeout = strtod(v, NULL);
        else if (!strcmp(a, "--safe-stop-after")) safe_stop_after = strtod(v, NULL);
        else if (!strcmp(a, "--startup-timeout")) startup_timeout = strtod(v, NULL);
        else if (!strcmp(a, "--ambiguous-outage")) ambiguous_outage = strtod(v, NULL);
        else if (!strcmp(a, "--session")) session_arg = strtoll(v, NULL, 10);
        else if (!strcmp(a, "--max-auto-clears")) max_auto_clears = strtol(v, NULL, 10);
        else if (!strcmp(a, "--auto-clear-window")) auto_clear_window = strtod(v, NULL);
        else if (!strcmp(a, "--operator-clear-at-start")) operator_clear_at_start = (int)strtol(v, NULL, 10);
        else if (!strcmp(a, "--await-params")) await_params = (int)strtol(v, NULL, 10);
        else if (!strcmp(a, "--reference")) {
            if (!strcmp(v, "host")) ref_host = 1;
            else if (strcmp(v, "scenario") != 0) {
                fprintf(stderr, "fm_can_node: --reference %s: allowed scenario|host\n", v);
                return 2;
            }
        }
        else {
            fprintf(stderr, "fm_can_node: unknown argument %s\n", a);
            return 2;
        }
    }
    if (setup == NULL || rows_path == NULL || stats_path == NULL || n_steps < 1 || node_id > 63u
        || (strcmp(mode, "lockstep") != 0 && strcmp(mode, "realtime") != 0)) {
        fprintf(stderr, "fm_can_node: need --setup, --rows, --stats, --steps >= 1, --node-id 0..63, "
                        "--mode lockstep|realtime\n");
        return 2;
    }
    if (session_arg < 0 || session_arg > 4294967295LL) {
        fprintf(stderr, "fm_can_node: --session %lld: allowed 1..4294967295\n", session_arg);
        return 2;
    }
    if (!(fb_timeout >= 1e-4 && fb_timeout <= 60.0) || !(safe_stop_after >= 1e-4 && safe_stop_after <= 3600.0)
        || !(startup_timeout >= 0.01 && startup_timeout <= 3600.0)) {
        fprintf(stderr, "fm_can_node: --feedback-timeout 1e-4..60, --safe-stop-after 1e-4..3600, "
                        "--startup-timeout 0.01..3600 s\n");
        return 2;
    }
    if (max_auto_clears < 0 || max_auto_clears > AUTO_CLEAR_MAX || !(auto_clear_window >= 0.1 && auto_clear_window <= 86400.0)
        || (operator_clear_at_start != 0 && operator_clear_at_start != 1) || (await_params != 0 && await_params != 1)) {
        fprintf(stderr, "fm_can_node: --max-auto-clears 0..%d, --auto-clear-window 0.1..86400 s, "
                        "--operator-clear-at-start 0|1, --await-params 0|1\n", AUTO_CLEAR_MAX);
        return 2;
    }
    if (load_setup(setup) != 0) {
        return 2;
    }
    fm_params_init(&params, &cfg); /* the board's boot: its set active and staged */
    {   /* the reference stream: IDLE at the start pose until the host streams */
        fm_refstream_cfg_t rc;
        if (fm_refstream_config(&cfg, &rc) != 0) {
            if (ref_host) {
                fprintf(stderr, "fm_can_node: outer_hz %" PRId32 ": the reference stream takes %d..%d Hz\n",
                        cfg.outer_hz, FM_REF_OUTER_HZ_MIN, FM_REF_OUTER_HZ_MAX);
                free(refs);
                return 2;
            }
            memset(&rc, 0, sizeof rc);
        }
        fm_ref_reset(&rs, &rc, (int32_t)x0, (int32_t)y0v, (uint32_t)((th_frac0 + 0x8000) >> 16));
    }
    pstats.signature = params.active_crc;
    lockstep = strcmp(mode, "lockstep") == 0;
    deadline_s = dt_s;
    for (i = 0; i < 16; i++) cmd_sent_s[i] = -1.0;
    /* one period and one compute sample per step; commands also go out while holding */
    if (samples_init(&period_samples, (size_t)n_steps) != 0 || samples_init(&compute_samples, (size_t)n_steps) != 0
        || samples_init(&latency_samples, 2u * (size_t)n_steps + 1000u) != 0) {
        fprintf(stderr, "fm_can_node: --steps %ld: no memory for the timing statistics\n", n_steps);
        free(refs);
        return 2;
    }
    if (ambiguous_outage <= 0.0) ambiguous_outage = 0.9 * (double)(SAMPLE_MOD / 2) * dt_s;
    own_session = session_arg != 0 ? (uint32_t)session_arg : draw_session();
    if (own_session == 0u) {
        fprintf(stderr, "fm_can_node: no --session given and the clock is outside 2026..2039\n");
        free(refs);
        return 2;
    }
    ddmr_e2e_session_init(&sess, own_session);
    ddmr_e2e_session_init(&host_sess, own_session);
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    signal(SIGUSR1, on_operator_clear);
    sock = open_can(channel);
    if (sock < 0) {
        free(refs);
        return 2;
    }
    rows = fopen(rows_path, "w");
    if (rows == NULL) {
        fprintf(stderr, "fm_can_node: --rows %s: %s\n", rows_path, strerror(errno));
        free(refs);
        return 2;
    }
    pair_changed();
    host_pair_changed();
    up = startup(startup_timeout);
    if (up < 0) {
        fprintf(stderr, "fm_can_node: drive on node %u speaks ddmr protocol version %d; this controller speaks "
                        "version %u: refused (no frame of it is used)\n",
                (unsigned)node_id, peer_version, (unsigned)DDMR_PROTOCOL_VERSION);
        end_reason = "refused_version";
    } else if (up > 0 && run_loop(n_steps)) {
        end_reason = "completed";
    }
    if (drive_mismatch) end_reason = "drive_mismatch";
    if (drive_state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE || stats.steps > 0u) {
        send_request(DDMR_DRIVE_CONTROL_REQUEST_DISABLE_CHOICE);
    }
    ctrl_state = CTRL_INIT;
    send_heartbeat(now_s());
    fclose(rows);
    write_stats(stats_path, end_reason);
    close(sock);
    free(refs);
    free(period_samples.v);
    free(compute_samples.v);
    free(latency_samples.v);
    return strcmp(end_reason, "completed") == 0 ? 0 : 1;
}

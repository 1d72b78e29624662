/* Linux SocketCAN controller node: the C firmware on the bus, built from the same sources
 * as every other port, speaking the protocol through the C that `ddmr protocol export`
 * generates (ddmr.h/.c: pack/unpack, ddmr_e2e.h/.c: CRC-8 and the counter check).
 *
 * It is the C twin of hil.controller_node.ControllerNode for the fault-free and
 * lost-frame paths: start-up (FAULT -> CLEAR_FAULT, READY -> ENABLE, requests repeated
 * every 0.1 s, the first RUNNING status after one seen is tick 0), E2E receive of
 * DriveStatus and EncoderFeedback, the feedback plausibility bound, counter-gap catch-up
 * on lost feedback (interpolated counts, outputs discarded), HOLD / SAFE_STOP on missing
 * feedback, ControllerHeartbeat every 0.1 s, DISABLE at the end. Not implemented: the
 * outage sizing by watched time (opt-in in the Python node) and latency statistics.
 *
 * The integer configuration, start pose and one reference sample per drive period come
 * from a setup file (hil.c_node.write_setup): the node has no planner and no floats in its
 * control path. Usage:
 *   fm_can_node --channel vcan0 --setup FILE --rows FILE --stats FILE --steps N
 *               [--node-id 1] [--mode lockstep|realtime] [--feedback-timeout S]
 *               [--safe-stop-after S] [--startup-timeout S]
 * Rows: one line per step: k enc_r enc_l u_r_mv u_l_mv u_r u_l (Q10.21) v_p w_p v_meas w_meas
 * (Q7.24) x2hat_v x2hat_w (Q11.20) x_com y_com (Q11.20) turns th_frac saturated.
 * Exit status: 0 completed, 1 stopped early or the drive never ran, 2 bad arguments/setup. */
#define _DEFAULT_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <linux/can.h>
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
#include "fm_replay.h"

#define MAX_CATCH_UP_TICKS 250
#define ENC_MOD 16777216

typedef struct {
    uint32_t steps, frames_sent, frames_received, send_errors, fb_timeouts, holds, safe_stops;
    uint32_t implausible_feedback, drive_faults, reenables;
    uint32_t rx_received, rx_accepted, rx_bad_crc, rx_wrong_dlc, rx_repeat, rx_skip, rx_jump, rx_lost;
} node_stats_t;

static volatile sig_atomic_t stop_flag = 0;
static void on_signal(int sig) { (void)sig; stop_flag = 1; }

static int sock = -1;
static uint8_t node_id = 1u;
static node_stats_t stats;
static uint8_t cmd_counter, ctl_counter, hb_counter;
static uint8_t ctrl_state = 0u; /* ControllerState: INIT 0, RUNNING 1, HOLD 2, SAFE_STOP 3 */
static int drive_state = -1;
static double next_hb_s = 0.0;
static ddmr_e2e_rx_state_t rx_status, rx_fb;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void send_frame(uint16_t id, const uint8_t *data)
{
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = DDMR_FRAME_DLC;
    memcpy(f.data, data, DDMR_FRAME_DLC);
    if (write(sock, &f, sizeof f) != (ssize_t)sizeof f) {
        stats.send_errors++;
        return;
    }
    stats.frames_sent++;
}

static uint8_t take(uint8_t *c)
{
    uint8_t v = *c;
    *c = (uint8_t)((v + 1u) & 0xFu);
    return v;
}

static void send_command(int16_t mv_r, int16_t mv_l)
{
    struct ddmr_wheel_voltage_cmd_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_WHEEL_VOLTAGE_CMD);
    memset(&m, 0, sizeof m);
    m.counter = take(&cmd_counter);
    m.enable = 1u;
    m.mode = 0u;
    m.u_r = mv_r;
    m.u_l = mv_l;
    ddmr_wheel_voltage_cmd_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d);
    send_frame(id, d);
}

static void send_request(uint8_t req)
{
    struct ddmr_drive_control_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONTROL);
    memset(&m, 0, sizeof m);
    m.counter = take(&ctl_counter);
    m.request = req;
    ddmr_drive_control_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d);
    send_frame(id, d);
}

static void send_heartbeat(double t)
{
    struct ddmr_controller_heartbeat_t m;
    uint8_t d[8];
    uint16_t id = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HEARTBEAT);
    memset(&m, 0, sizeof m);
    m.counter = take(&hb_counter);
    m.state = ctrl_state;
    m.fb_timeouts = (uint8_t)stats.fb_timeouts;
    m.fb_crc_errors = (uint8_t)stats.rx_bad_crc;
    m.fb_counter_errors = (uint8_t)(stats.rx_repeat + stats.rx_jump);
    m.deadline_misses = 0u;
    ddmr_controller_heartbeat_pack(d, &m, sizeof d);
    ddmr_e2e_protect(id, d);
    send_frame(id, d);
    next_hb_s = t + 0.1;
}

typedef struct {
    int kind; /* 0 none (timeout), 1 DriveStatus, 2 EncoderFeedback */
    struct ddmr_drive_status_t st;
    struct ddmr_encoder_feedback_t fb;
    double t;
} rx_t;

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
        ddmr_e2e_rx_state_t *state;
        ddmr_rx_status_t res;
        uint8_t lost = 0u;
        uint16_t id_status = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_STATUS);
        uint16_t id_fb = DDMR_FRAME_ID(node_id, DDMR_CMD_ENCODER_FEEDBACK);
        int n;
        if (stop_flag) {
            r.t = t;
            return r;
        }
        if (t >= next_hb_s) {
            send_heartbeat(t);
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
        if ((f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) != 0u) {
            continue;
        }
        if (f.can_id == id_status) {
            state = &rx_status;
        } else if (f.can_id == id_fb) {
            state = &rx_fb;
        } else {
            continue;
        }
        stats.rx_received++;
        res = ddmr_e2e_check(state, (uint16_t)f.can_id, f.data, f.can_dlc, DDMR_DEFAULT_MAX_COUNTER_DELTA, &lost);
        switch (res) {
        case DDMR_RX_BAD_CRC: stats.rx_bad_crc++; break;
        case DDMR_RX_WRONG_DLC: stats.rx_wrong_dlc++; break;
        case DDMR_RX_REPEAT: stats.rx_repeat++; break;
        case DDMR_RX_JUMP: stats.rx_jump++; break;
        case DDMR_RX_SKIP: stats.rx_skip++; stats.rx_lost += lost; break;
        default: break;
        }
        if (!ddmr_rx_accepted(res)) {
            continue;
        }
        stats.rx_accepted++;
        if (state == &rx_status) {
            ddmr_drive_status_unpack(&r.st, f.data, f.can_dlc);
            r.kind = 1;
        } else {
            ddmr_encoder_feedback_unpack(&r.fb, f.data, f.can_dlc);
            r.kind = 2;
        }
        return r;
    }
}

static int open_can(const char *channel)
{
    struct ifreq ifr;
    struct sockaddr_can addr;
    struct can_filter flt[2];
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
    flt[0].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    flt[1].can_id = DDMR_FRAME_ID(node_id, DDMR_CMD_ENCODER_FEEDBACK);
    flt[1].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, flt, sizeof flt);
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
static fm_config_t cfg;
static fm_state_t fm;
static int32_t *refs;
static long n_refs;
static long long x0, y0v, th_frac0, turns0;
static double max_counts, dt_s;

static int load_setup(const char *path)
{
    FILE *f = fopen(path, "r");
    int32_t cw[FM_CONFIG_WORDS];
    unsigned i;
    long k;
    long long v;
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
    if (fscanf(f, "%lld %lld %lld %lld %lf %lf %ld", &x0, &y0v, &th_frac0, &turns0, &max_counts, &dt_s, &n_refs) != 7
        || n_refs < 1 || n_refs > 100000000L) {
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
    fm_init(&fm, &cfg);
    return 0;
bad:
    fprintf(stderr, "fm_can_node: --setup %s: malformed (see hil.c_node.write_setup)\n", path);
    fclose(f);
    return -1;
}

static void tick(uint32_t er, uint32_t el, long k_ref)
{
    fm_ref_t r;
    const int32_t *w = &refs[(k_ref < n_refs ? k_ref : n_refs - 1) * 5];
    r.x_r = w[0];
    r.y_r = w[1];
    r.th_r = (uint32_t)w[2];
    r.v_r = w[3];
    r.w_r = w[4];
    (void)fm_tick(&fm, er, el, &r);
}

static int32_t wrap_diff(uint32_t a, uint32_t b) /* ((a - b + 2^23) mod 2^24) - 2^23 */
{
    return (int32_t)(((a - b + (ENC_MOD / 2)) & (ENC_MOD - 1))) - ENC_MOD / 2;
}

static long floor_div(long a, long b) /* Python's // for b > 0 */
{
    long q = a / b;
    return (a % b != 0 && a < 0) ? q - 1 : q;
}

int main(int argc, char **argv)
{
    const char *channel = "vcan0", *setup = NULL, *rows_path = NULL, *stats_path = NULL, *mode = "lockstep";
    double fb_timeout = 0.003, safe_stop_after = 0.05, startup_timeout = 5.0;
    long n_steps = 0;
    int i;
    FILE *rows;
    FILE *sf;
    int ok = 0;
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
    if (load_setup(setup) != 0) {
        return 2;
    }
    signal(SIGINT, on_signal);
    signal(SIGTERM, on_signal);
    sock = open_can(channel);
    if (sock < 0) {
        return 2;
    }
    rows = fopen(rows_path, "w");
    if (rows == NULL) {
        fprintf(stderr, "fm_can_node: --rows %s: %s\n", rows_path, strerror(errno));
        return 2;
    }
    ddmr_e2e_rx_reset(&rx_status);
    ddmr_e2e_rx_reset(&rx_fb);
    {
        /* start-up */
        double t_end = now_s() + startup_timeout, next_req = 0.0;
        int first_seen = 1, running = 0;
        while (!stop_flag && !running) {
            double t = now_s();
            rx_t m;
            if (t >= t_end) {
                fprintf(stderr, "fm_can_node: drive did not reach RUNNING within %g s (last state %d)\n",
                        startup_timeout, drive_state);
                break;
            }
            if (drive_state >= 0 && t >= next_req) {
                if (drive_state == DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE) send_request(DDMR_DRIVE_CONTROL_REQUEST_CLEAR_FAULT_CHOICE);
                else if (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE) send_request(DDMR_DRIVE_CONTROL_REQUEST_ENABLE_CHOICE);
                else if (drive_state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE) send_request(DDMR_DRIVE_CONTROL_REQUEST_DISABLE_CHOICE);
                next_req = t + 0.1;
            }
            m = recv_until(t_end < t + 0.02 ? t_end : t + 0.02);
            if (m.kind == 1) {
                int prev = drive_state;
                drive_state = m.st.state;
                if (m.st.state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE && !first_seen) {
                    running = 1;
                }
                first_seen = 0;
                if (prev != drive_state) {
                    next_req = 0.0;
                }
            }
        }
        if (running) {
            /* the loop (hil.controller_node.ControllerNode._loop) */
            int lockstep = strcmp(mode, "lockstep") == 0;
            double tmo = lockstep ? (fb_timeout > 0.5 ? fb_timeout : 0.5) : fb_timeout;
            double t = now_s(), last_fb_s = t, fb_deadline = t + tmo;
            long k_ref = 0;
            int have_last = 0;
            struct ddmr_encoder_feedback_t last;
            int16_t last_mv[2] = {0, 0};
            memset(&last, 0, sizeof last);
            ctrl_state = 1u;
            while ((long)stats.steps < n_steps && !stop_flag) {
                rx_t m = recv_until(fb_deadline);
                if (m.kind == 0) {
                    if (stop_flag) break;
                    stats.fb_timeouts++;
                    ddmr_e2e_rx_reset(&rx_status);
                    ddmr_e2e_rx_reset(&rx_fb);
                    if (m.t - last_fb_s >= safe_stop_after) {
                        if (ctrl_state != 3u) stats.safe_stops++;
                        ctrl_state = 3u;
                        send_command(0, 0);
                        last_mv[0] = last_mv[1] = 0;
                    } else {
                        ctrl_state = 2u;
                        stats.holds++;
                        send_command(last_mv[0], last_mv[1]);
                    }
                    fb_deadline = m.t + tmo;
                } else if (m.kind == 1) {
                    int prev = drive_state;
                    drive_state = m.st.state;
                    if (drive_state == DDMR_DRIVE_STATUS_STATE_FAULT_CHOICE && prev != drive_state) {
                        stats.drive_faults++;
                        send_request(DDMR_DRIVE_CONTROL_REQUEST_CLEAR_FAULT_CHOICE);
                    } else if (drive_state == DDMR_DRIVE_STATUS_STATE_READY_CHOICE) {
                        stats.reenables++;
                        send_request(DDMR_DRIVE_CONTROL_REQUEST_ENABLE_CHOICE);
                    }
                } else {
                    struct ddmr_encoder_feedback_t *fb = &m.fb;
                    long k = (long)stats.steps;
                    if (k == 0) {
                        fm_reset(&fm, (int32_t)x0, (int32_t)y0v, th_frac0, (int32_t)turns0, fb->enc_r, fb->enc_l);
                    } else {
                        long gap = have_last ? (long)((fb->counter - last.counter) & 0xFu) : 1;
                        long periods;
                        int32_t dr = wrap_diff(fb->enc_r, last.enc_r);
                        int32_t dl = wrap_diff(fb->enc_l, last.enc_l);
                        if (gap == 0) gap = 16;
                        periods = gap;
                        if (!lockstep) {
                            long p2 = (long)ceil((m.t - last_fb_s) / dt_s) + 2;
                            if (p2 > periods) periods = p2;
                        }
                        if (max_counts > 0.0 && (fabs((double)dr) > max_counts * (double)periods
                                                 || fabs((double)dl) > max_counts * (double)periods)) {
                            stats.implausible_feedback++;
                            continue;
                        }
                        if (gap > 1) { /* catch-up: missed ticks on interpolated counts */
                            long n = gap < MAX_CATCH_UP_TICKS ? gap : MAX_CATCH_UP_TICKS;
                            long j;
                            for (j = 1; j < n; j++) {
                                long cr = ((long)last.enc_r + floor_div((long)dr * j, n)) & (ENC_MOD - 1);
                                long cl = ((long)last.enc_l + floor_div((long)dl * j, n)) & (ENC_MOD - 1);
                                k_ref++;
                                tick((uint32_t)cr, (uint32_t)cl, k_ref);
                            }
                            k_ref += gap - n + 1;
                        } else {
                            k_ref++;
                        }
                    }
                    last_fb_s = m.t;
                    last = *fb;
                    have_last = 1;
                    ctrl_state = 1u;
                    tick(fb->enc_r, fb->enc_l, k_ref);
                    last_mv[0] = fm_volt_q21_to_mv(fm.u_r);
                    last_mv[1] = fm_volt_q21_to_mv(fm.u_l);
                    send_command(last_mv[0], last_mv[1]);
                    fm_update_com_pose(&fm); /* the telemetry the Python node logs, as it does */
                    fprintf(rows,
                            "%ld %" PRIu32 " %" PRIu32 " %d %d %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32
                            " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32 " %" PRId32
                            " %" PRId64 " %d\n",
                            k, fb->enc_r, fb->enc_l, last_mv[0], last_mv[1], fm.u_r, fm.u_l, fm.v_p, fm.w_p,
                            fm.v_meas, fm.w_meas, fm.eso_v.x2hat, fm.eso_w.x2hat, fm.x_com, fm.y_com, fm.turns,
                            fm.th_frac, (int)fm.saturated);
                    stats.steps++;
                    fb_deadline = m.t + tmo;
                }
            }
            ok = (long)stats.steps == n_steps;
        }
    }
    if (drive_state == DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE || stats.steps > 0u) {
        send_request(DDMR_DRIVE_CONTROL_REQUEST_DISABLE_CHOICE);
    }
    ctrl_state = 0u;
    send_heartbeat(now_s());
    fclose(rows);
    sf = fopen(stats_path, "w");
    if (sf != NULL) {
        fprintf(sf,
                "{\"steps\": %" PRIu32 ", \"frames_sent\": %" PRIu32 ", \"frames_received\": %" PRIu32
                ", \"send_errors\": %" PRIu32 ", \"fb_timeouts\": %" PRIu32 ", \"holds\": %" PRIu32
                ", \"safe_stops\": %" PRIu32 ", \"implausible_feedback\": %" PRIu32 ", \"drive_faults\": %" PRIu32
                ", \"reenables\": %" PRIu32 ", \"deadline_misses\": 0, \"drive_state\": %d, \"end_reason\": \"%s\""
                ", \"rx\": {\"received\": %" PRIu32 ", \"accepted\": %" PRIu32 ", \"bad_crc\": %" PRIu32
                ", \"wrong_dlc\": %" PRIu32 ", \"counter_repeat\": %" PRIu32 ", \"counter_skip\": %" PRIu32
                ", \"counter_jump\": %" PRIu32 ", \"lost_frames\": %" PRIu32 "}}\n",
                stats.steps, stats.frames_sent, stats.frames_received, stats.send_errors, stats.fb_timeouts,
                stats.holds, stats.safe_stops, stats.implausible_feedback, stats.drive_faults, stats.reenables,
                drive_state, ok ? "completed" : "stopped", stats.rx_received, stats.rx_accepted, stats.rx_bad_crc,
                stats.rx_wrong_dlc, stats.rx_repeat, stats.rx_skip, stats.rx_jump, stats.rx_lost);
        fclose(sf);
    }
    close(sock);
    free(refs);
    return ok ? 0 : 1;
}

/* board_host.c - the host hardware layer of the example drive port (ddmr_board.h) on the
 * board link of `ddmr conformance --board-cmd` (docs/FIRMWARE.md "The example drive port"),
 * so that port/stm32g431/drive_app.c, unchanged, runs as a Linux process against the
 * project's controller and plant physics. Everything stays on this host: two AF_UNIX
 * SOCK_SEQPACKET sockets whose paths the harness hands over.
 *
 * Environment: DDMR_CAN_HUB (a hil.unixbus hub: the CAN bus), DDMR_PLANT_LINK (the plant
 * link socket), DDMR_NODE_ID (0..63), DDMR_SESSION (this boot's session, 1..4294967295: the
 * harness plays the NVM counter), DDMR_PERIOD_US (the drive period, default 1000).
 *
 * What stands for what on the part:
 * - the period timer (TIM6): the main thread at every CLOCK_MONOTONIC period boundary runs
 *   drive_app_period() with the latest 'E' readings as its hardware, then sends 'P' with
 *   the voltage the bridges hold for the next period and waits for the harness's 'E'
 *   (encoder counters after the plant advanced that period, fault causes, the CAN status
 *   register, power good). The tick is that period count in microseconds (tick_hz 1e6),
 *   as the part's tick is its period interrupt count: a host that stalls the loop delays
 *   periods, it does not age commands the kit has not yet had a period to see.
 * - the CAN receive interrupt (FDCAN1_IT0): at every period boundary, before the period's
 *   body, every frame the hub delivered since the last one, with the part's acceptance
 *   filter (this node's four controller IDs, standard data frames only; no error frames:
 *   FDCAN reports its state in PSR, here the 'E' can_state), calling drive_app_can_rx() per
 *   frame: a frame that came before a boundary is in the ring when that period runs, as the
 *   interrupt, above the timer's in priority, would have put it there, whatever the host's
 *   load.
 * - bus-off (can_state 2 in the last 'E'): every frame sent returns DDMR_PORT_SEND_BUS_OFF
 *   and is dropped, every frame received is dropped, as a controller off the bus.
 * A closed hub or plant link ends the process with exit status 0; a bad environment
 * variable: a message naming it and its range, exit status 2.
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

#include "ddmr_board.h"
#include "ddmr_drive.h"
#include "ddmr_e2e.h"

#define LINK_VERSION 1u
#define HOST_TICK_HZ 1000000u
#define HOST_SUPPLY_MV 24000
#define HUB_HEADER_BYTES 15u /* 'F', float64 stamp, uint32 ID, uint8 length, uint8 flags */
#define HUB_FLAG_EXT 0x01u
#define HUB_FLAG_RTR 0x02u
#define HUB_FLAG_ERR 0x04u
#define HUB_FLAG_FD 0x08u
#define E_PACKET_BYTES 15u /* struct <cIIHBBBB */
#define LATE_PERIODS_MAX 2u /* later than this: the next boundary is taken from now */

static int hub_fd = -1;
static int plant_fd = -1;
static uint8_t node_id;
static uint32_t session;
static uint32_t period_us = 1000u;
/* the robot constants of the plant behind the link (a board has them built in) */
static uint32_t counts_per_rev = 65536u;
static uint32_t supply_mv = HOST_SUPPLY_MV;
static uint32_t accept_ids[4];

/* The last 'E' (one thread: the period loop, which also takes the received frames). */
static uint32_t enc_r;
static uint32_t enc_l;
static uint16_t fault_causes;
static volatile uint8_t can_state;
static uint8_t can_tec;
static uint8_t can_rec;
static uint8_t power_good;

static uint32_t period_index; /* periods since boot: the index of the next 'P' */
static int16_t held_r_mv;
static int16_t held_l_mv;
static volatile int link_closed;
static uint32_t late_resyncs;

static int env_u32(const char *name, uint32_t lo, uint32_t hi, int required, uint32_t *out_p)
{
    const char *s = getenv(name);
    char *end = NULL;
    unsigned long long v;

    if ((s == NULL) || (s[0] == '\0')) {
        if (!required) {
            return 0;
        }
        fprintf(stderr, "ddmr_board_host: %s is not set (an integer in [%lu, %lu])\n", name, (unsigned long)lo,
                (unsigned long)hi);
        return -1;
    }
    errno = 0;
    v = strtoull(s, &end, 10);
    if ((errno != 0) || (end == s) || (*end != '\0') || (s[0] == '-') || (v < lo) || (v > hi)) {
        fprintf(stderr, "ddmr_board_host: %s = %s: an integer in [%lu, %lu]\n", name, s, (unsigned long)lo,
                (unsigned long)hi);
        return -1;
    }
    *out_p = (uint32_t)v;
    return 0;
}

static int connect_seqpacket(const char *var)
{
    const char *path = getenv(var);
    struct sockaddr_un addr;
    int fd;

    if ((path == NULL) || (path[0] == '\0') || (strlen(path) >= sizeof(addr.sun_path))) {
        fprintf(stderr, "ddmr_board_host: %s: the path of a Unix socket (1 to %u bytes)\n", var,
                (unsigned)(sizeof(addr.sun_path) - 1u));
        return -2;
    }
    fd = socket(AF_UNIX, SOCK_SEQPACKET, 0);
    if (fd < 0) {
        perror("ddmr_board_host: socket");
        return -1;
    }
    memset(&addr, 0, sizeof(addr));
    addr.sun_family = AF_UNIX;
    memcpy(addr.sun_path, path, strlen(path));
    if (connect(fd, (const struct sockaddr *)&addr, (socklen_t)sizeof(addr)) != 0) {
        fprintf(stderr, "ddmr_board_host: %s = %s: %s\n", var, path, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

static void put_u32(uint8_t *b_p, uint32_t v)
{
    b_p[0] = (uint8_t)v;
    b_p[1] = (uint8_t)(v >> 8);
    b_p[2] = (uint8_t)(v >> 16);
    b_p[3] = (uint8_t)(v >> 24);
}

static uint32_t get_u32(const uint8_t *b_p)
{
    return (uint32_t)b_p[0] | ((uint32_t)b_p[1] << 8) | ((uint32_t)b_p[2] << 16) | ((uint32_t)b_p[3] << 24);
}

int board_init(void)
{
    uint32_t v = 0u;
    uint8_t hello[6];
    int fd;

    (void)signal(SIGPIPE, SIG_IGN);
    if (env_u32("DDMR_NODE_ID", 0u, 63u, 1, &v) != 0) {
        return 2;
    }
    node_id = (uint8_t)v;
    if (env_u32("DDMR_SESSION", 1u, 0xFFFFFFFFu, 1, &session) != 0) {
        return 2;
    }
    if (env_u32("DDMR_PERIOD_US", 100u, 100000u, 0, &period_us) != 0) {
        return 2;
    }
    if ((env_u32("DDMR_COUNTS_PER_REV", 1u, 0xFFFFFFu, 0, &counts_per_rev) != 0)
        || (env_u32("DDMR_SUPPLY_MV", 1u, 65535u, 0, &supply_mv) != 0)) {
        return 2;
    }
    accept_ids[0] = DDMR_FRAME_ID(node_id, DDMR_CMD_WHEEL_VOLTAGE_CMD);
    accept_ids[1] = DDMR_FRAME_ID(node_id, DDMR_CMD_DRIVE_CONTROL);
    accept_ids[2] = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_HEARTBEAT);
    accept_ids[3] = DDMR_FRAME_ID(node_id, DDMR_CMD_CONTROLLER_SESSION);

    /* the plant link first: the harness expects it before the board's first CAN frame */
    fd = connect_seqpacket("DDMR_PLANT_LINK");
    if (fd < 0) {
        return (fd == -2) ? 2 : 1;
    }
    plant_fd = fd;
    hello[0] = (uint8_t)'B';
    hello[1] = (uint8_t)LINK_VERSION;
    put_u32(&hello[2], period_us);
    if (send(plant_fd, hello, 6u, MSG_NOSIGNAL) != 6) {
        return 0; /* closed at once: board_idle ends the run with status 0 */
    }
    fd = connect_seqpacket("DDMR_CAN_HUB");
    if (fd < 0) {
        return (fd == -2) ? 2 : 1;
    }
    hub_fd = fd;
    hello[0] = (uint8_t)'H';
    hello[1] = 0u; /* no own frames back */
    if (send(hub_fd, hello, 2u, MSG_NOSIGNAL) != 2) {
        link_closed = 1;
    }
    return 0;
}

uint32_t board_session(void)
{
    return session;
}

uint8_t board_node_id(void)
{
    return node_id;
}

uint32_t board_tick(void)
{
    return period_index * period_us;
}

uint32_t board_tick_hz(void)
{
    return HOST_TICK_HZ;
}

int32_t board_supply_mv(void)
{
    return (int32_t)supply_mv;
}

uint32_t board_counts_per_rev(void)
{
    return counts_per_rev;
}

int32_t board_can_send(const ddmr_frame_t *frame_p)
{
    uint8_t pkt[HUB_HEADER_BYTES + 8u];
    size_t len = (frame_p->dlc > 8u) ? 8u : frame_p->dlc;
    ssize_t n;

    if (can_state == (uint8_t)DDMR_CAN_BUS_OFF) {
        return DDMR_PORT_SEND_BUS_OFF;
    }
    memset(pkt, 0, sizeof(pkt)); /* 'F', then the stamp float64 0.0: all zero bytes */
    pkt[0] = (uint8_t)'F';
    put_u32(&pkt[9], frame_p->id & 0x7FFu);
    pkt[13] = (uint8_t)len;
    pkt[14] = 0u;
    memcpy(&pkt[HUB_HEADER_BYTES], frame_p->data, len);
    n = send(hub_fd, pkt, HUB_HEADER_BYTES + len, MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n == (ssize_t)(HUB_HEADER_BYTES + len)) {
        return DDMR_PORT_SEND_OK;
    }
    if ((n < 0) && (errno != EAGAIN) && (errno != EWOULDBLOCK) && (errno != EINTR)) {
        link_closed = 1;
    }
    return DDMR_PORT_SEND_FAILED; /* a full hub buffer: a mailbox that is not free */
}

uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p)
{
    *tec_p = can_tec;
    *rec_p = can_rec;
    return can_state;
}

void board_read_encoders(uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    *enc_r_p = enc_r;
    *enc_l_p = enc_l;
}

/* The plant applies the voltage itself (its supply saturation included): the link carries
 * the kit's ddmr_drive_voltage, not a duty. */
void board_set_bridges_mv(int16_t u_r_mv, int16_t u_l_mv)
{
    held_r_mv = u_r_mv;
    held_l_mv = u_l_mv;
}

uint16_t board_fault_causes(void)
{
    return fault_causes;
}

int board_power_stage_ok(void)
{
    return (power_good == 1u) ? 1 : 0;
}

static int accepted(uint32_t id, uint8_t flags)
{
    uint32_t i;

    if ((flags & (HUB_FLAG_EXT | HUB_FLAG_RTR | HUB_FLAG_ERR | HUB_FLAG_FD)) != 0u) {
        return 0;
    }
    for (i = 0u; i < 4u; i++) {
        if (id == accept_ids[i]) {
            return 1;
        }
    }
    return 0;
}

/* The CAN receive interrupt: every hub packet pending, filtered as the part's FDCAN filters,
 * each accepted frame to the app's ring. Called at each period boundary before the period's
 * body, so that every frame that came before the boundary is in the ring when the period
 * runs, as the part's receive interrupt (above the timer's in priority) would have put it
 * there. (A reader thread of its own, which a loaded host can hold while the period loop
 * runs, would hand the ring a backlog of frames at once, which it would drop as a real ring
 * never had to.) The hub closing ends the run. */
static void take_frames(void)
{
    uint8_t pkt[HUB_HEADER_BYTES + 64u];

    for (;;) {
        ssize_t n = recv(hub_fd, pkt, sizeof(pkt), MSG_DONTWAIT);
        ddmr_frame_t frame;
        uint32_t len;

        if ((n < 0) && (errno == EINTR)) {
            continue;
        }
        if ((n < 0) && ((errno == EAGAIN) || (errno == EWOULDBLOCK))) {
            return;
        }
        if (n <= 0) {
            link_closed = 1;
            return;
        }
        if ((pkt[0] != (uint8_t)'F') || ((size_t)n < HUB_HEADER_BYTES)) {
            continue;
        }
        len = pkt[13];
        if (can_state == (uint8_t)DDMR_CAN_BUS_OFF) {
            continue;
        }
        if (!accepted(get_u32(&pkt[9]), pkt[14]) || (len > 8u) || ((size_t)n != HUB_HEADER_BYTES + len)) {
            continue;
        }
        memset(&frame, 0, sizeof(frame));
        frame.id = get_u32(&pkt[9]);
        frame.dlc = (uint8_t)len;
        frame.flags = 0u;
        memcpy(frame.data, &pkt[HUB_HEADER_BYTES], len);
        drive_app_can_rx(&frame);
    }
}

void board_start(void)
{
    /* nothing to start: the receive interrupt is take_frames() at each period boundary
     * (board_idle), not a context of its own */
}

static void add_us(struct timespec *t_p, uint32_t us)
{
    t_p->tv_nsec += (long)us * 1000L;
    while (t_p->tv_nsec >= 1000000000L) {
        t_p->tv_nsec -= 1000000000L;
        t_p->tv_sec += 1;
    }
}

static int later(const struct timespec *a_p, const struct timespec *b_p)
{
    return (a_p->tv_sec > b_p->tv_sec) || ((a_p->tv_sec == b_p->tv_sec) && (a_p->tv_nsec > b_p->tv_nsec));
}

static int closed_exit(void)
{
    fprintf(stderr, "ddmr_board_host: link closed after %lu periods (%lu late resyncs)\n",
            (unsigned long)period_index, (unsigned long)late_resyncs);
    return 0;
}

/* One period: wait for its boundary, the receive interrupts of the frames that came
 * before it, the period interrupt's body, then the plant link's 'P' / 'E' exchange. */
int board_idle(void)
{
    static struct timespec deadline;
    static int started;
    uint8_t pkt[16];
    struct timespec now;
    struct timespec limit;
    ssize_t n;

    if (!started) {
        (void)clock_gettime(CLOCK_MONOTONIC, &deadline);
        add_us(&deadline, period_us);
        started = 1;
    }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &deadline, NULL) == EINTR) {
    }
    take_frames();
    if (link_closed) {
        return closed_exit();
    }
    drive_app_period();

    pkt[0] = (uint8_t)'P';
    put_u32(&pkt[1], period_index);
    pkt[5] = (uint8_t)((uint16_t)held_r_mv);
    pkt[6] = (uint8_t)((uint16_t)held_r_mv >> 8);
    pkt[7] = (uint8_t)((uint16_t)held_l_mv);
    pkt[8] = (uint8_t)((uint16_t)held_l_mv >> 8);
    if (send(plant_fd, pkt, 9u, MSG_NOSIGNAL) != 9) {
        return closed_exit();
    }
    do {
        n = recv(plant_fd, pkt, sizeof(pkt), 0);
    } while ((n < 0) && (errno == EINTR));
    if (n <= 0) {
        return closed_exit();
    }
    if ((n != (ssize_t)E_PACKET_BYTES) || (pkt[0] != (uint8_t)'E')) {
        fprintf(stderr, "ddmr_board_host: plant link: expected an 'E' packet of %u bytes, got %ld bytes kind 0x%02x\n",
                E_PACKET_BYTES, (long)n, pkt[0]);
        return 3;
    }
    enc_r = get_u32(&pkt[1]);
    enc_l = get_u32(&pkt[5]);
    fault_causes = (uint16_t)(pkt[9] | (pkt[10] << 8));
    can_state = pkt[11];
    can_tec = pkt[12];
    can_rec = pkt[13];
    power_good = pkt[14];
    period_index = period_index + 1u;

    add_us(&deadline, period_us);
    (void)clock_gettime(CLOCK_MONOTONIC, &now);
    limit = deadline;
    add_us(&limit, LATE_PERIODS_MAX * period_us);
    if (later(&now, &limit)) {
        deadline = now; /* a stalled host: no burst of catch-up periods */
        late_resyncs = late_resyncs + 1u;
    }
    return BOARD_RUN;
}

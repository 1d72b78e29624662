/* qemu_sim.c - the CAN driver of the QEMU build (board_can.h), in place of can_bxcan.c:
 * QEMU 7.2's netduinoplus2 (the STM32F405 SoC) models the Cortex-M4, its NVIC and TIM2-5,
 * but not RCC, the flash interface, GPIO, IWDG or bxCAN (reads 0, writes ignored). So the bus
 * is simulated here and a drive is put on it: the project's drive-side kit (ddmr_drive.c),
 * ticking at 1 kHz in TIM3's interrupt (priority 0), its frames delivered through the
 * controller's own CAN1_RX0 interrupt (pended in the NVIC) and the controller's through its
 * own transmit queue and CAN1_TX interrupt. Everything above the driver (board_stm32f405.c,
 * ctrl_app.c, the controller, the exported protocol C) is the image's code, unchanged.
 *
 * The run: F405_QEMU_TICKS controller ticks, then one line on semihosting and exit 0:
 *   f405 ticks T steps S outer O catchup C fb F cmds M holds H safe_stops P fb_timeouts X
 *   overruns V feeds W drive_state D enabled E ctrl_state Q rx_rejected R rx_dropped Y
 *   init_err 0xB cycles_max Z stack K drive_faults G hook_calls N hook_inner_max I
 *   hook_outer_max U host_sessions A params_requests Rq params_refused Rf params_writes Wr
 *   params_commits Cm param_signature Sg cfg_err Ce host_status_frames Sf
 *   host_status_signature Ss host_status_cfg_err Sc host_ok Ok host_bad Bd host_timeouts To
 *   host_rx_rejected Hr host_early He host_steps Hs res_read_k1 r0 res_write_k1 r1 res_write_k2 r2
 *   res_write_oor r3 res_commit r5 commit_value Cv res_commit_running r6 fb_gated Fg
 *   ref_parts/ref_setpoints/ref_ignored/ref_samples/ref_missing/ref_late/ref_bad_part/
 *   ref_stops/ref_mode/ref_j_next/ref_cfg_err/state_frames (the app's counts) hs_pose/
 *   hs_heading/hs_wheels/hs_eso (state frames the host took) hs_ticks hs_counter_bad
 *   hs_index_jumps hs_index_back hs_gap_min hs_gap_max hs_gap_off hs_first_j hs_last_j
 *   hs_vel_j hs_stop_j hs_idle_j hs_extrap hs_missing hs_eso_running hs_eso_fault hs_mode
 *   host_samples host_setpoints
 *   host_set_last_j (what the host saw of the state stream and what it sent)
 * and before it, from ctrl_app.c's step hook, one line a step: "s er el ur ul" (an inner-only
 * step) or "o j mode x y th v w er el ur ul" (an outer one: its outer tick, the stream's
 * mode and the reference), the counts it took and its outputs (Q10.21, int32 bits).
 * (stack: the deepest use of the painted stack, bytes; cycles_max and hook_*_max: the DWT
 * figures, 0 here as QEMU models no DWT; hook_calls: fm_tick calls the hook measured, one
 * per step). The drive drops its feedback for
 * F405_QEMU_OUTAGE periods from drive tick F405_QEMU_OUTAGE_AT (HOLD, SAFE_STOP, catch-up).
 * The drive powers up at drive tick F405_QEMU_DRIVE_AT (60: silent before, as a drive
 * powered after the controller). A host sits on the bus beside it (in the same TIM3
 * interrupt: ControllerHostSession, ParamResponse and ControllerStatus go to the host, every
 * other frame to the drive): at drive tick F405_QEMU_HOST_AT (10) it says hello (HostSession
 * with no controller session folded), learns the controller's session from the answer, then
 * runs its script, one request in flight (a request unanswered for 20 periods is sent again
 * with the next counter, counted in host_timeouts): READ k1_q21 (OK, the factory word),
 * WRITE k1_q21 := 2.0 and k2_q21 := 4.0 (Q21: OK, the word staged), WRITE d_q30 := 2^30 + 1
 * (OUT_OF_RANGE, the staged word unchanged), READ_STAGED k1_q21, COMMIT with the CRC-32 of
 * the set it staged (fm_config_to_words(FM_CONFIG_PAPER) with its writes: OK, that CRC), all
 * before the drive is up; then, once a ControllerStatus says RUNNING, COMMIT again
 * (NOT_DISABLED, 0). Once its first COMMIT is answered it streams a reference: the samples
 * of outer ticks 0 .. 119 (a straight line at 0.2 m/s, from tick 60 an arc at 0.5 rad/s),
 * one sample (five RefSample frames) a period at most and at most 8 outer ticks ahead of the
 * last StateHeading it took; once a state reports tick 119, 10 VelocitySetpoints (150 mm/s,
 * 0) 50 periods apart; then silence, and the controller's velocity timeout stops it. It
 * checks every state frame (E2E, the four of a tick with one counter, each tick's the last
 * + 1, the outer index, the periods between, the mode's changes: hs_*). Each answer is
 * checked (op, param_id, result, value: host_ok / host_bad;
 * res_*: the results as received) and each ControllerStatus's signature kept
 * (host_status_signature: the last one's); host_early counts the host link frames the
 * controller put on the wire before the hello (the host opens the link: none).
 * Variants: F405_QEMU_HOST_STREAM=0 (_nostream): the host streams no reference (the
 * controller's enable gate stays shut); F405_QEMU_BUSY_AT=N keeps tick N busy past its
 * period (an overrun);
 * F405_QEMU_HANG_AT=N hangs tick N: the TIM3 observer then reports "hang tick N feeds W"
 * once 20 drive periods pass without a feed and exits 3 (an IWDG would reset the part). A
 * fault: "fault" and exit 4.
 */
#include <stddef.h>
#include <stdint.h>

#include "board_can.h"
#include "ctrl_app.h"
#include "ctrl_board.h"
#include "ddmr.h"
#include "ddmr_drive.h"
#include "fm_params.h"
#include "fm_qtrig.h"
#include "fm_refstream.h"
#include "semihost.h"
#include "stm32f405_regs.h"

#ifndef F405_QEMU_TICKS
#define F405_QEMU_TICKS 3000u
#endif
#ifndef F405_QEMU_OUTAGE_AT
#define F405_QEMU_OUTAGE_AT 1500u
#endif
#ifndef F405_QEMU_OUTAGE
#define F405_QEMU_OUTAGE 40u
#endif
#ifndef F405_QEMU_BUSY_AT
#define F405_QEMU_BUSY_AT 0u
#endif
#ifndef F405_QEMU_HANG_AT
#define F405_QEMU_HANG_AT 0u
#endif
#ifndef F405_QEMU_DRIVE_AT
#define F405_QEMU_DRIVE_AT 60u
#endif
#ifndef F405_QEMU_HOST_AT
#define F405_QEMU_HOST_AT 10u
#endif
#ifndef F405_QEMU_HOST_STREAM
#define F405_QEMU_HOST_STREAM 1u /* 0: the host streams no reference (the enable gate stays shut) */
#endif

extern const fm_config_t FM_CONFIG_PAPER; /* the factory set the host starts from */

#define SIM_DRIVE_SESSION 0x5A000101u
#define SIM_HOST_SESSION 0x00C0FFEEu
#define HOST_PERIOD 100u  /* HostSession every 100 ms */
#define HOST_RETRY 20u    /* periods without an answer: the request again, next counter */
#define CTRL_RUNNING 1u   /* ControllerStatus state */
/* The host's reference (the test's twin builds the same words): samples for outer ticks
 * 0 .. REF_J_END - 1, REF_AHEAD ahead of the outer tick the state stream reports, one sample
 * (five frames) a period at most; a straight line at REF_V (REF_STEP_Q20 a tick) along the
 * x axis to REF_ARC_J, then an arc at REF_W (REF_TH_STEP a tick); then, once the state
 * reports REF_J_END - 1, REF_SETPOINTS VelocitySetpoints (REF_SET_V, 0) every
 * REF_SET_PERIOD periods; then silence (the controller's velocity timeout: the stop). */
#define REF_J_END 120u
#define REF_ARC_J 60u
#define REF_AHEAD 8u
#define REF_V 3355443          /* 0.2 m/s, Q7.24 */
#define REF_STEP_Q20 2097      /* 0.2 m/s over 10 ms, Q11.20 m */
#define REF_W 8388608          /* 0.5 rad/s, Q7.24 */
#define REF_TH_STEP 3417875u   /* 0.5 rad/s over 10 ms, BAM32 */
#define REF_SETPOINTS 10u
#define REF_SET_PERIOD 50u
#define REF_SET_V 150          /* mm/s */
#define NO_J 0xFFFFFFFFu
#define Q 32u /* a power of two */
#define PAINT 0xDEADBEEFu

void CAN1_TX_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);
void TIM3_IRQHandler(void);

extern uint32_t _end_ram_used;
extern uint32_t _estack;

typedef struct {
    board_frame_t f[Q];
    volatile uint32_t head;
    volatile uint32_t tail;
} queue_t;

static queue_t txq;   /* the controller's transmit queue: the tick -> CAN1_TX */
static queue_t c2d;   /* on the wire to the drive: CAN1_TX -> TIM3 */
static queue_t d2c;   /* on the wire to the controller: TIM3 -> CAN1_RX0 */
static volatile uint32_t flush_req;
static ddmr_drive_t drive;
static volatile uint32_t drive_tick;
static uint32_t enc_r;
static uint32_t enc_l;
static uint32_t last_feeds;
static uint32_t last_feed_tick;
static uint8_t drive_node;
static uint8_t drive_up;

static int put(queue_t *q_p, const board_frame_t *f_p)
{
    uint32_t head = q_p->head;

    if ((uint32_t)(head - q_p->tail) >= Q) {
        return 0;
    }
    q_p->f[head & (Q - 1u)] = *f_p;
    BOARD_BARRIER();
    q_p->head = head + 1u;
    return 1;
}

static int get(queue_t *q_p, board_frame_t *f_p)
{
    uint32_t tail = q_p->tail;

    if (tail == q_p->head) {
        return 0;
    }
    BOARD_BARRIER();
    *f_p = q_p->f[tail & (Q - 1u)];
    BOARD_BARRIER();
    q_p->tail = tail + 1u;
    return 1;
}

static void pend(uint32_t irq)
{
    NVIC_ISPR(irq / 32u) = 1u << (irq % 32u);
}

/* --- the drive (the kit on the simulated bus) ------------------------------------------ */

static int32_t drive_send(void *ctx, const ddmr_frame_t *frame_p)
{
    board_frame_t f;
    uint32_t i;
    uint32_t t = drive_tick;

    (void)ctx;
    if (((frame_p->id & 0x1Fu) == DDMR_CMD_ENCODER_FEEDBACK) && (t >= F405_QEMU_OUTAGE_AT) &&
        (t < F405_QEMU_OUTAGE_AT + F405_QEMU_OUTAGE)) {
        return DDMR_PORT_SEND_OK; /* lost on the wire */
    }
    f.id = (uint16_t)frame_p->id;
    f.dlc = frame_p->dlc;
    f.flags = 0u;
    for (i = 0u; i < 8u; i++) {
        f.data[i] = frame_p->data[i];
    }
    if (put(&d2c, &f) == 0) {
        return DDMR_PORT_SEND_FAILED;
    }
    pend(IRQ_CAN1_RX0);
    return DDMR_PORT_SEND_OK;
}

static void drive_encoders(void *ctx, uint32_t *r_p, uint32_t *l_p)
{
    (void)ctx;
    *r_p = enc_r;
    *l_p = enc_l;
}

static uint32_t drive_now(void *ctx)
{
    (void)ctx;
    return drive_tick;
}

static void drive_start(uint8_t node_id)
{
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;

    cfg.node_id = node_id;
    cfg.session = SIM_DRIVE_SESSION;
    cfg.lockstep = 0u;
    cfg.controller_lost_enabled = 1u;
    cfg.tick_hz = 1000u;
    cfg.watchdog_ticks = 50u;
    cfg.controller_lost_ticks = 500u;
    cfg.status_ticks = 100u;
    cfg.max_cmd_mv = 25200;
    cfg.self_test = 0u;
    cfg.firmware_version = 0x0100u;
    cfg.hardware_revision = 1u;
    cfg.counts_per_rev = 65536u;
    cfg.supply_mv = 24000u;
    port.send = drive_send;
    port.read_encoders = drive_encoders;
    port.advance = NULL;
    port.now = drive_now;
    port.store_node_id = NULL;
    port.ctx = NULL;
    if (ddmr_drive_init(&drive, &cfg, &port) == DDMR_DRIVE_OK) {
        ddmr_drive_boot(&drive, drive_tick);
    }
}

/* --- the host (a parameter tool on the simulated bus) ----------------------------------- */

typedef struct {
    uint8_t op;
    uint8_t param_id;
    int32_t value;        /* WRITE: the word; COMMIT: computed when sent */
    uint8_t result;       /* the answer expected */
    uint8_t when_running; /* sent only once a ControllerStatus says RUNNING */
} host_step_t;

#define P_D_Q30 14u
#define P_K1_Q21 16u
#define P_K2_Q21 17u
static const host_step_t host_script[] = {
    {DDMR_PARAM_REQUEST_OP_READ_CHOICE, P_K1_Q21, 0, FM_PARAM_OK, 0u},
    {DDMR_PARAM_REQUEST_OP_WRITE_CHOICE, P_K1_Q21, 4194304, FM_PARAM_OK, 0u},             /* 2.0 in Q21 */
    {DDMR_PARAM_REQUEST_OP_WRITE_CHOICE, P_K2_Q21, 8388608, FM_PARAM_OK, 0u},             /* 4.0 in Q21 */
    {DDMR_PARAM_REQUEST_OP_WRITE_CHOICE, P_D_Q30, 1073741825, FM_PARAM_OUT_OF_RANGE, 0u}, /* 2^30 + 1 */
    {DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE, P_K1_Q21, 0, FM_PARAM_OK, 0u},
    {DDMR_PARAM_REQUEST_OP_COMMIT_CHOICE, 0u, 0, FM_PARAM_OK, 0u},
    {DDMR_PARAM_REQUEST_OP_COMMIT_CHOICE, 0u, 0, FM_PARAM_NOT_DISABLED, 1u},
};
#define HOST_STEPS (sizeof host_script / sizeof host_script[0])

static ddmr_e2e_session_t host;
static ddmr_e2e_rx_state_t host_rx_resp;
static ddmr_e2e_rx_state_t host_rx_status;
static int32_t host_words[FM_PARAM_COUNT];  /* the set as the host staged it */
static int32_t host_active[FM_PARAM_COUNT]; /* as it was last committed */
static uint32_t host_req_n;
static uint8_t host_session_counter;
static uint32_t host_step;
static uint8_t host_inflight;
static uint32_t host_sent_at;
static uint32_t host_next_session;
static uint8_t host_state = 0xFFu; /* the last ControllerStatus state (none yet) */
static uint32_t host_ok;
static uint32_t host_bad;
static uint32_t host_timeouts;
static uint32_t host_rx_rejected;
static uint32_t host_status_frames;
static uint32_t host_status_signature;
static uint32_t host_status_cfg_err;
static uint32_t host_results[HOST_STEPS]; /* 0xFF: no answer */
static uint32_t host_commit_value;
static uint32_t host_early; /* host link frames on the wire before the host's hello */
/* the reference the host streams and the state it reads */
static ddmr_e2e_rx_state_t host_rx_state[4]; /* StatePose, StateHeading, StateWheels, StateEso */
static uint32_t host_ref_n;   /* n of the next RefSample */
static uint32_t host_vel_n;   /* n of the next VelocitySetpoint */
static uint32_t ref_j;        /* the next sample to send */
static int32_t ref_x;         /* its words (the host's reference robot) */
static int32_t ref_y;
static uint32_t ref_th;
static uint32_t set_sent;     /* VelocitySetpoints sent */
static uint32_t set_at;       /* the period of the last */
static uint32_t set_last_j = NO_J; /* the state's outer tick when the last went out */
static uint32_t state_j = NO_J;    /* the last StateHeading's outer tick (unwrapped) */
static uint32_t state_at;     /* the period it came */
static uint32_t hs_frames[4];
static uint32_t hs_counter_bad; /* a state frame whose counter is not its tick's, or a tick's not the last + 1 */
static uint32_t hs_counter;     /* the counter of the current state tick (its StatePose) */
static uint32_t hs_ticks;       /* StatePose frames: state ticks */
static uint32_t hs_index_jumps; /* outer_index not the last + 1 */
static uint32_t hs_index_back;  /* outer_index not after the last */
static uint32_t hs_gap_min = NO_J; /* periods between StateHeadings */
static uint32_t hs_gap_max;
static uint32_t hs_gap_off;     /* gaps other than 10 periods */
static uint32_t hs_first_j = NO_J;
static uint32_t hs_vel_j = NO_J;   /* the first state in VELOCITY mode */
static uint32_t hs_stop_j = NO_J;  /* the first in STOPPING */
static uint32_t hs_idle_j = NO_J;  /* the first IDLE after the stop */
static uint32_t hs_extrap;      /* states flagged extrapolated */
static uint32_t hs_missing;     /* the last StateWheels ref_missing */
static uint32_t hs_eso_running; /* StateEso ticks with controller and drive RUNNING, no drive fault */
static uint32_t hs_eso_fault;   /* StateEso ticks with the drive-fault bit */
static uint32_t hs_mode = 0xFFu;

/* A uint32 bit pattern as the wire's int32 (no implementation-defined conversion). */
static int32_t host_s32(uint32_t u)
{
    return (u <= 0x7FFFFFFFu) ? (int32_t)u : ((int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1);
}

static void host_put(uint8_t cmd, const uint8_t *d_p)
{
    board_frame_t f;
    uint32_t i;

    f.id = (uint16_t)DDMR_FRAME_ID(drive_node, cmd);
    f.dlc = (uint8_t)DDMR_FRAME_DLC;
    f.flags = 0u;
    for (i = 0u; i < 8u; i++) {
        f.data[i] = d_p[i];
    }
    if (put(&d2c, &f) != 0) {
        pend(IRQ_CAN1_RX0);
    }
}

/* A data frame of the host link: its E2E seal over the frame's count n, then out. */
static void host_seal_put(uint8_t cmd, uint8_t *d_p, uint32_t n)
{
    ddmr_e2e_protect((uint16_t)DDMR_FRAME_ID(drive_node, cmd), d_p, n, host.own, host.peer);
    host_put(cmd, d_p);
}

static void host_send_session(int reply)
{
    uint8_t d[8];

    ddmr_e2e_session_frame(&host, (uint16_t)DDMR_FRAME_ID(drive_node, DDMR_CMD_HOST_SESSION), host_session_counter,
                           reply, d);
    host_session_counter = (uint8_t)(host_session_counter + 1u);
    host_put(DDMR_CMD_HOST_SESSION, d);
}

static void host_send_request(void)
{
    const host_step_t *s_p = &host_script[host_step];
    struct ddmr_param_request_t m;
    uint8_t d[8];
    uint32_t n = host_req_n++;

    (void)ddmr_param_request_init(&m);
    m.counter = (uint8_t)(n & 0xFu);
    m.op = s_p->op;
    m.param_id = s_p->param_id;
    m.value = s_p->value;
    if (s_p->op == (uint8_t)DDMR_PARAM_REQUEST_OP_COMMIT_CHOICE) {
        m.value = host_s32(fm_params_crc(host_words, FM_PARAM_COUNT)); /* the staged set's CRC-32 */
    }
    (void)ddmr_param_request_pack(d, &m, sizeof d);
    host_seal_put(DDMR_CMD_PARAM_REQUEST, d, n);
    host_inflight = 1u;
    host_sent_at = drive_tick;
}

/* The answer to the request in flight against what the host's own copy of the set predicts. */
static void host_on_response(const struct ddmr_param_response_t *r_p)
{
    const host_step_t *s_p = &host_script[host_step];
    int32_t want = 0;
    uint32_t i;

    if ((host_inflight == 0u) || (r_p->op != s_p->op) || (r_p->param_id != s_p->param_id)) {
        host_bad++;
        return;
    }
    if (s_p->op == (uint8_t)DDMR_PARAM_REQUEST_OP_READ_CHOICE) {
        want = host_active[s_p->param_id];
    } else if (s_p->op == (uint8_t)DDMR_PARAM_REQUEST_OP_READ_STAGED_CHOICE) {
        want = host_words[s_p->param_id];
    } else if (s_p->op == (uint8_t)DDMR_PARAM_REQUEST_OP_WRITE_CHOICE) {
        if (s_p->result == (uint8_t)FM_PARAM_OK) {
            host_words[s_p->param_id] = s_p->value;
        }
        want = host_words[s_p->param_id]; /* the staged word after the op */
    } else if (s_p->result == (uint8_t)FM_PARAM_OK) { /* a COMMIT taken: the signature */
        want = host_s32(fm_params_crc(host_words, FM_PARAM_COUNT));
        host_commit_value = (uint32_t)r_p->value;
        for (i = 0u; i < FM_PARAM_COUNT; i++) {
            host_active[i] = host_words[i];
        }
    } else {
        want = 0; /* NOT_DISABLED */
    }
    if ((r_p->result == s_p->result) && (r_p->value == want)) {
        host_ok++;
    } else {
        host_bad++;
    }
    host_results[host_step] = r_p->result;
    host_inflight = 0u;
    host_step++;
}

/* A state frame (k: 0 StatePose .. 3 StateEso): the four of a tick share its counter, each
 * tick's is the last + 1; StateHeading's outer tick, its mode and the gaps between them. */
static void host_on_state(uint32_t k, const board_frame_t *f_p)
{
    struct ddmr_state_pose_t mp;
    struct ddmr_state_eso_t me;
    struct ddmr_state_heading_t mh;
    struct ddmr_state_wheels_t mw;
    uint8_t counter;

    (void)ddmr_state_pose_unpack(&mp, f_p->data, f_p->dlc);
    (void)ddmr_state_heading_unpack(&mh, f_p->data, f_p->dlc);
    (void)ddmr_state_wheels_unpack(&mw, f_p->data, f_p->dlc);
    (void)ddmr_state_eso_unpack(&me, f_p->data, f_p->dlc);
    counter = (k == 0u) ? mp.counter : ((k == 1u) ? mh.counter : ((k == 2u) ? mw.counter : me.counter));

    hs_frames[k]++;
    if (k == 0u) {
        if ((hs_ticks > 0u) && (counter != (uint8_t)(hs_counter + 1u))) {
            hs_counter_bad++;
        }
        hs_counter = counter;
        hs_ticks++;
    } else if (counter != hs_counter) {
        hs_counter_bad++;
    } else {
        /* of the tick the StatePose began */
    }
    if (k == 1u) {
        const struct ddmr_state_heading_t *m_p = &mh;
        uint32_t j;

        j = (state_j == NO_J) ? (uint32_t)m_p->outer_index
                              : (state_j + (uint32_t)(uint16_t)(m_p->outer_index - (uint16_t)state_j));
        if (state_j == NO_J) {
            hs_first_j = j;
        } else {
            uint32_t gap = drive_tick - state_at;

            if (j != state_j + 1u) {
                hs_index_jumps++;
            }
            if ((int32_t)(j - state_j) <= 0) {
                hs_index_back++;
            }
            hs_gap_min = (gap < hs_gap_min) ? gap : hs_gap_min;
            hs_gap_max = (gap > hs_gap_max) ? gap : hs_gap_max;
            if (gap != 10u) {
                hs_gap_off++;
            }
        }
        if ((m_p->mode == FM_REF_VELOCITY) && (hs_vel_j == NO_J)) {
            hs_vel_j = j;
        }
        if ((m_p->mode == FM_REF_STOPPING) && (hs_stop_j == NO_J)) {
            hs_stop_j = j;
        }
        if ((m_p->mode == FM_REF_IDLE) && (hs_stop_j != NO_J) && (hs_idle_j == NO_J)) {
            hs_idle_j = j;
        }
        hs_extrap += m_p->extrapolated;
        hs_mode = m_p->mode;
        state_j = j;
        state_at = drive_tick;
    } else if (k == 2u) {
        hs_missing = mw.ref_missing;
    } else if (k == 3u) {
        if ((me.ctrl_state == (uint8_t)DDMR_CONTROLLER_HEARTBEAT_STATE_RUNNING_CHOICE)
            && (me.drive_state == (uint8_t)DDMR_DRIVE_STATUS_STATE_RUNNING_CHOICE) && (me.drive_fault == 0u)) {
            hs_eso_running++;
        }
        hs_eso_fault += me.drive_fault;
    } else {
        /* StatePose: counted */
    }
}

static void host_send_part(uint32_t j, uint8_t part, int32_t value)
{
    struct ddmr_ref_sample_t m;
    uint8_t d[8];
    uint32_t n = host_ref_n++;

    (void)ddmr_ref_sample_init(&m);
    m.counter = (uint8_t)(n & 0xFFu);
    m.part = part;
    m.stamp = (uint8_t)(j & 31u);
    m.value = value;
    (void)ddmr_ref_sample_pack(d, &m, sizeof d);
    host_seal_put(DDMR_CMD_REF_SAMPLE, d, n);
}

/* The host's reference: the next sample when the state stream lets it (REF_AHEAD), then the
 * setpoints, then nothing. */
static void host_reference(void)
{
    uint32_t t = drive_tick;
    uint32_t limit = ((state_j == NO_J) ? 0u : (state_j + 1u)) + REF_AHEAD - 1u;

    if ((ref_j < REF_J_END) && (ref_j <= limit)) {
        int32_t w = (ref_j >= REF_ARC_J) ? REF_W : 0;

        host_send_part(ref_j, 0u, ref_x);
        host_send_part(ref_j, 1u, ref_y);
        host_send_part(ref_j, 2u, host_s32(ref_th));
        host_send_part(ref_j, 3u, REF_V);
        host_send_part(ref_j, 4u, w);
        ref_x += (int32_t)(((int64_t)REF_STEP_Q20 * q30_cos(ref_th)) >> 30);
        ref_y += (int32_t)(((int64_t)REF_STEP_Q20 * q30_sin(ref_th)) >> 30);
        if (ref_j >= REF_ARC_J) {
            ref_th += REF_TH_STEP;
        }
        ref_j++;
    } else if ((ref_j == REF_J_END) && (state_j != NO_J) && (state_j >= REF_J_END - 1u) && (set_sent < REF_SETPOINTS) &&
               ((set_sent == 0u) || ((uint32_t)(t - set_at) >= REF_SET_PERIOD))) {
        struct ddmr_velocity_setpoint_t m;
        uint8_t d[8];
        uint32_t n = host_vel_n++;

        (void)ddmr_velocity_setpoint_init(&m);
        m.counter = (uint8_t)(n & 0xFFu);
        m.v_mmps = REF_SET_V;
        m.w_mradps = 0;
        (void)ddmr_velocity_setpoint_pack(d, &m, sizeof d);
        host_seal_put(DDMR_CMD_VELOCITY_SETPOINT, d, n);
        set_sent++;
        set_at = t;
        set_last_j = state_j;
    } else {
        /* ahead enough, or done: silence */
    }
}

/* A frame of the controller's side of the host link. */
static void host_rx(const board_frame_t *f_p)
{
    uint8_t cmd = (uint8_t)(f_p->id & 0x1Fu);
    ddmr_rx_status_t res;

    if (cmd == (uint8_t)DDMR_CMD_CONTROLLER_HOST_SESSION) {
        uint8_t events = 0u;

        res = ddmr_e2e_session_rx(&host, f_p->id, f_p->data, f_p->dlc, &events, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            host_rx_rejected++;
            return;
        }
        if ((events & DDMR_SESSION_PAIR) != 0u) {
            uint32_t i;

            ddmr_e2e_rx_reset(&host_rx_resp);
            ddmr_e2e_rx_reset(&host_rx_status);
            for (i = 0u; i < 4u; i++) {
                ddmr_e2e_rx_reset(&host_rx_state[i]);
            }
            host_req_n = 0u;
            host_ref_n = 0u;
            host_vel_n = 0u;
        }
        if ((events & DDMR_SESSION_REPLY) != 0u) {
            host_send_session(1);
        }
    } else if (cmd == (uint8_t)DDMR_CMD_PARAM_RESPONSE) {
        struct ddmr_param_response_t m;

        res = ddmr_e2e_check(&host_rx_resp, &host, f_p->id, f_p->data, f_p->dlc,
                             (uint8_t)DDMR_COUNTER_BITS_PARAM_RESPONSE, 0u, 0u, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            host_rx_rejected++;
            return;
        }
        (void)ddmr_param_response_unpack(&m, f_p->data, f_p->dlc);
        host_on_response(&m);
    } else if ((cmd >= (uint8_t)DDMR_CMD_STATE_POSE) && (cmd <= (uint8_t)DDMR_CMD_STATE_ESO)) {
        uint32_t k = (uint32_t)cmd - (uint32_t)DDMR_CMD_STATE_POSE;

        res = ddmr_e2e_check(&host_rx_state[k], &host, f_p->id, f_p->data, f_p->dlc, 8u, 0u, 0u, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            host_rx_rejected++;
            return;
        }
        host_on_state(k, f_p);
    } else {
        struct ddmr_controller_status_t m;

        res = ddmr_e2e_check(&host_rx_status, &host, f_p->id, f_p->data, f_p->dlc,
                             (uint8_t)DDMR_COUNTER_BITS_CONTROLLER_STATUS, 0u, 0u, NULL);
        if (ddmr_rx_accepted(res) == 0) {
            host_rx_rejected++;
            return;
        }
        (void)ddmr_controller_status_unpack(&m, f_p->data, f_p->dlc);
        host_status_frames++;
        host_status_signature = m.param_signature;
        host_status_cfg_err = m.cfg_err;
        host_state = m.state;
    }
}

/* The host's period: the hello at F405_QEMU_HOST_AT, HostSession every 100, the script. */
static void host_period(void)
{
    uint32_t t = drive_tick;
    uint32_t i;

    if (t < F405_QEMU_HOST_AT) {
        return;
    }
    if (t == F405_QEMU_HOST_AT) {
        ddmr_e2e_session_init(&host, SIM_HOST_SESSION);
        fm_config_to_words(&FM_CONFIG_PAPER, host_words);
        for (i = 0u; i < FM_PARAM_COUNT; i++) {
            host_active[i] = host_words[i];
        }
        for (i = 0u; i < HOST_STEPS; i++) {
            host_results[i] = 0xFFu;
        }
        host_next_session = t;
    }
    if ((int32_t)(t - host_next_session) >= 0) {
        host_send_session(0); /* the first: a hello (no controller session known) */
        host_next_session = t + HOST_PERIOD;
    }
    if ((F405_QEMU_HOST_STREAM != 0u) && (host.peer != 0u) && (host_step >= HOST_STEPS - 1u)) {
        host_reference(); /* the parameter set committed: the reference */
    }
    if ((host.peer == 0u) || (host_step >= HOST_STEPS)) {
        return;
    }
    if (host_inflight != 0u) {
        if ((uint32_t)(t - host_sent_at) > HOST_RETRY) {
            host_timeouts++;
            host_send_request();
        }
        return;
    }
    if ((host_script[host_step].when_running == 0u) || (host_state == CTRL_RUNNING)) {
        host_send_request();
    }
}

/* The observer of the hang variant: 20 drive periods without a feed after the start. */
static void observe(void)
{
    uint32_t feeds = board_watchdog_feeds();

    if (feeds != last_feeds) {
        last_feeds = feeds;
        last_feed_tick = drive_tick;
    } else if ((feeds > 0u) && ((uint32_t)(drive_tick - last_feed_tick) > 20u)) {
        sh_write0("hang tick ");
        sh_write_u32(board_tick());
        sh_write0(" feeds ");
        sh_write_u32(feeds);
        sh_write0("\n");
        sh_exit(3);
    } else {
        /* fed within the last periods, or not started */
    }
}

/* The drive's period, in the kit's order (ddmr_drive.h "Contexts"), then a crude plant. */
void TIM3_IRQHandler(void)
{
    board_frame_t f;
    int16_t u_r;
    int16_t u_l;

    TIM_SR(TIM3_BASE) = ~TIM_SR_UIF;
    drive_tick = drive_tick + 1u;
    if (drive_tick == F405_QEMU_DRIVE_AT) {
        drive_start(drive_node);
        drive_up = 1u;
    }
    if (drive_up != 0u) {
        ddmr_drive_can_status(&drive, DDMR_CAN_ERROR_ACTIVE, 0u, 0u, drive_tick);
        (void)ddmr_drive_board_faults(&drive, 0u, drive_tick);
    }
    while (get(&c2d, &f) != 0) {
        ddmr_frame_t df;
        uint32_t i;
        uint8_t cmd = (uint8_t)(f.id & 0x1Fu);

        if ((cmd == (uint8_t)DDMR_CMD_CONTROLLER_HOST_SESSION) || (cmd == (uint8_t)DDMR_CMD_PARAM_RESPONSE) ||
            (cmd == (uint8_t)DDMR_CMD_CONTROLLER_STATUS) ||
            ((cmd >= (uint8_t)DDMR_CMD_STATE_POSE) && (cmd <= (uint8_t)DDMR_CMD_STATE_ESO))) {
            if (drive_tick <= F405_QEMU_HOST_AT) {
                host_early++; /* the controller spoke on the host link before any hello */
            } else {
                host_rx(&f);
            }
            continue;
        }
        if (drive_up == 0u) {
            continue; /* not powered yet: the frame is lost */
        }

        df.id = f.id;
        df.dlc = f.dlc;
        df.flags = 0u;
        for (i = 0u; i < 8u; i++) {
            df.data[i] = f.data[i];
        }
        (void)ddmr_drive_rx(&drive, &df, drive_tick);
    }
    host_period();
    if (drive_up != 0u) {
        ddmr_drive_poll(&drive, drive_tick);
        ddmr_drive_period(&drive, drive_tick);
        ddmr_drive_voltage(&drive, &u_r, &u_l);
        enc_r = enc_r + (uint32_t)((int32_t)u_r / 256);
        enc_l = enc_l + (uint32_t)((int32_t)u_l / 256);
    }
    observe();
}

/* --- the controller's CAN driver on the simulated bus ---------------------------------- */

uint32_t board_can_init(uint8_t node_id)
{
    uint32_t sp;
    uint32_t *p;

    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (p = &_end_ram_used; (uintptr_t)p < (uintptr_t)(sp - 64u); p++) {
        *p = PAINT;
    }
    drive_node = node_id; /* the drive powers up at F405_QEMU_DRIVE_AT */
    RCC_APB1ENR |= RCC_APB1ENR_TIM3EN;
    TIM_PSC(TIM3_BASE) = 83u;
    TIM_ARR(TIM3_BASE) = 999u;
    TIM_CR1(TIM3_BASE) = TIM_CR1_URS;
    TIM_EGR(TIM3_BASE) = TIM_EGR_UG;
    TIM_SR(TIM3_BASE) = 0u;
    TIM_DIER(TIM3_BASE) = TIM_DIER_UIE;
    NVIC_IPR_BYTE(IRQ_TIM3) = NVIC_PRIO(0u);
    NVIC_ISER(IRQ_TIM3 / 32u) = 1u << (IRQ_TIM3 % 32u);
    TIM_CR1(TIM3_BASE) |= TIM_CR1_CEN;
    return 0u;
}

int32_t board_can_send(const board_frame_t *frame_p)
{
    if (put(&txq, frame_p) == 0) {
        return BOARD_SEND_FAILED;
    }
    pend(IRQ_CAN1_TX);
    return BOARD_SEND_OK;
}

void board_can_flush(void)
{
    flush_req = 1u;
    pend(IRQ_CAN1_TX);
}

uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p)
{
    *tec_p = 0u;
    *rec_p = 0u;
    return (uint8_t)BOARD_CAN_ERROR_ACTIVE;
}

void CAN1_TX_IRQHandler(void)
{
    board_frame_t f;

    if (flush_req != 0u) {
        flush_req = 0u;
        while (get(&txq, &f) != 0) {
        }
        return;
    }
    while (get(&txq, &f) != 0) {
        (void)put(&c2d, &f); /* a full wire queue: the frame is lost, as on a busy bus */
    }
}

void CAN1_RX0_IRQHandler(void)
{
    board_frame_t f;

    while (get(&d2c, &f) != 0) {
        ctrl_app_can_rx(&f);
    }
}

void board_can_stop(void)
{
    TIM_DIER(TIM3_BASE) = 0u;
}

/* --- the run --------------------------------------------------------------------------- */

/* One line of the step trace in buf at *at: " " and v in decimal (the bits of an int32 as
 * uint32: the test reads them back signed). */
static void put_u32(char *buf_p, uint32_t *at_p, uint32_t v)
{
    char tmp[10];
    uint32_t n = 0u;

    buf_p[(*at_p)++] = ' ';
    do {
        tmp[n++] = (char)('0' + (char)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    while (n > 0u) {
        buf_p[(*at_p)++] = tmp[--n];
    }
}

/* ctrl_app.c's step hook: "s er el ur ul" for an inner-only step, "o j mode x y th v w er el
 * ur ul" for an outer one (its reference), one semihosting write a line. */
void sim_step_hook(uint32_t er, uint32_t el, const fm_ref_t *ref_p, uint32_t j, uint8_t mode, int32_t u_r,
                   int32_t u_l)
{
    char buf[12u * 11u + 4u];
    uint32_t at = 0u;

    buf[at++] = (ref_p != NULL) ? 'o' : 's';
    if (ref_p != NULL) {
        put_u32(buf, &at, j);
        put_u32(buf, &at, mode);
        put_u32(buf, &at, (uint32_t)ref_p->x_r);
        put_u32(buf, &at, (uint32_t)ref_p->y_r);
        put_u32(buf, &at, ref_p->th_r);
        put_u32(buf, &at, (uint32_t)ref_p->v_r);
        put_u32(buf, &at, (uint32_t)ref_p->w_r);
    }
    put_u32(buf, &at, er);
    put_u32(buf, &at, el);
    put_u32(buf, &at, (uint32_t)u_r);
    put_u32(buf, &at, (uint32_t)u_l);
    buf[at++] = '\n';
    buf[at] = '\0';
    sh_write0(buf);
}

void sim_tick_hook(uint32_t tick)
{
    if ((F405_QEMU_HANG_AT != 0u) && (tick == F405_QEMU_HANG_AT)) {
        for (;;) {
            /* a stuck tick: no feed from here on */
        }
    }
    if ((F405_QEMU_BUSY_AT != 0u) && (tick == F405_QEMU_BUSY_AT)) {
        TIM_SR(TIM2_BASE) = ~TIM_SR_UIF;
        (void)board_wait(&TIM_SR(TIM2_BASE), TIM_SR_UIF, TIM_SR_UIF, 100000000u);
    }
}

static void field(const char *name, uint32_t v)
{
    sh_write0(" ");
    sh_write0(name);
    sh_write0(" ");
    sh_write_u32(v);
}

static uint32_t stack_used(void)
{
    const uint32_t *p = &_end_ram_used;

    while (((uintptr_t)p < (uintptr_t)&_estack) && (*p == PAINT)) {
        p++;
    }
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

int sim_idle(void)
{
    ctrl_app_stats_t s;
    static const char hex[] = "0123456789abcdef";
    char err[3];
    uint32_t e = board_init_status();

    ctrl_app_snapshot(&s);
    if (s.ticks < F405_QEMU_TICKS) {
        __asm__ volatile("wfi");
        return BOARD_RUN;
    }
    __asm__ volatile("cpsid i" ::: "memory");
    sh_write0("f405");
    field("ticks", s.ticks);
    field("steps", s.steps);
    field("outer", s.outer_steps);
    field("catchup", s.catch_up_steps);
    field("fb", s.fb_accepted);
    field("cmds", s.cmds_sent);
    field("holds", s.holds);
    field("safe_stops", s.safe_stops);
    field("fb_timeouts", s.fb_timeouts);
    field("overruns", s.overruns);
    field("feeds", board_watchdog_feeds());
    field("drive_state", (uint32_t)(int32_t)s.drive_state);
    field("enabled", s.enabled);
    field("ctrl_state", s.ctrl_state);
    field("rx_rejected", s.rx_rejected);
    field("rx_dropped", s.rx_dropped);
    err[0] = hex[(e >> 4) & 0xFu];
    err[1] = hex[e & 0xFu];
    err[2] = '\0';
    sh_write0(" init_err 0x");
    sh_write0(err);
    field("cycles_max", s.tick_cycles_max);
    field("stack", stack_used());
    field("drive_faults", s.drive_faults);
    field("hook_calls", ctrl_cycles.count);
    field("hook_inner_max", ctrl_cycles.inner_max);
    field("hook_outer_max", ctrl_cycles.outer_max);
    field("host_sessions", s.host_sessions);
    field("params_requests", s.param_requests);
    field("params_refused", s.param_refused);
    field("params_writes", s.param_writes);
    field("params_commits", s.param_commits);
    field("param_signature", s.param_signature);
    field("cfg_err", s.cfg_err);
    field("host_status_frames", host_status_frames);
    field("host_status_signature", host_status_signature);
    field("host_status_cfg_err", host_status_cfg_err);
    field("host_ok", host_ok);
    field("host_bad", host_bad);
    field("host_timeouts", host_timeouts);
    field("host_rx_rejected", host_rx_rejected);
    field("host_early", host_early);
    field("host_steps", host_step);
    field("res_read_k1", host_results[0]);
    field("res_write_k1", host_results[1]);
    field("res_write_k2", host_results[2]);
    field("res_write_oor", host_results[3]);
    field("res_commit", host_results[5]);
    field("commit_value", host_commit_value);
    field("res_commit_running", host_results[6]);
    field("fb_gated", s.fb_gated);
    field("ref_parts", s.ref_parts);
    field("ref_setpoints", s.ref_setpoints);
    field("ref_ignored", s.ref_ignored);
    field("ref_samples", s.ref_samples);
    field("ref_missing", s.ref_missing);
    field("ref_late", s.ref_late);
    field("ref_bad_part", s.ref_bad_part);
    field("ref_stops", s.ref_stops);
    field("ref_mode", s.ref_mode);
    field("ref_j_next", s.ref_j_next);
    field("ref_cfg_err", s.ref_cfg_err);
    field("state_frames", s.state_frames);
    field("hs_pose", hs_frames[0]);
    field("hs_heading", hs_frames[1]);
    field("hs_wheels", hs_frames[2]);
    field("hs_eso", hs_frames[3]);
    field("hs_ticks", hs_ticks);
    field("hs_counter_bad", hs_counter_bad);
    field("hs_index_jumps", hs_index_jumps);
    field("hs_index_back", hs_index_back);
    field("hs_gap_min", hs_gap_min);
    field("hs_gap_max", hs_gap_max);
    field("hs_gap_off", hs_gap_off);
    field("hs_first_j", hs_first_j);
    field("hs_last_j", state_j);
    field("hs_vel_j", hs_vel_j);
    field("hs_stop_j", hs_stop_j);
    field("hs_idle_j", hs_idle_j);
    field("hs_extrap", hs_extrap);
    field("hs_missing", hs_missing);
    field("hs_eso_running", hs_eso_running);
    field("hs_eso_fault", hs_eso_fault);
    field("hs_mode", hs_mode);
    field("host_samples", ref_j);
    field("host_setpoints", set_sent);
    field("host_set_last_j", set_last_j);
    sh_write0("\n");
    sh_exit(0);
    return 0;
}

void sim_fault(void)
{
    sh_write0("fault\n");
    sh_exit(4);
}

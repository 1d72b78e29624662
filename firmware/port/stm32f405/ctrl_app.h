/* ctrl_app.h - what the controller app (ctrl_app.c) shows its main loop: a snapshot of its
 * state and counters (copied with the tick masked: ctrl_app_snapshot). */
#ifndef CTRL_APP_H
#define CTRL_APP_H

#include <stdint.h>

typedef struct {
    uint32_t ticks;           /* ctrl_app_tick calls */
    uint32_t steps;           /* fm_tick calls on accepted feedback (catch-up ticks included) */
    uint32_t outer_steps;     /* of them, outer ticks (the kinematic law: every 10th) */
    uint32_t catch_up_steps;  /* of them, lost periods re-run on interpolated counts */
    uint32_t cmds_sent;       /* WheelVoltageCmd frames queued */
    uint32_t fb_accepted;     /* EncoderFeedback frames accepted and applied */
    uint32_t fb_timeouts;     /* ticks past the 3 ms feedback timeout */
    uint32_t holds;
    uint32_t safe_stops;
    uint32_t implausible_feedback;
    uint32_t rx_frames;       /* frames taken from the ring */
    uint32_t rx_rejected;     /* of them, refused by the E2E checks (any class) */
    uint32_t rx_dropped;      /* frames the full ring could not take */
    uint32_t send_errors;
    uint32_t drive_faults;
    uint32_t auto_clears;
    uint32_t auto_clear_limit_hits;
    uint32_t drive_reboots;
    uint32_t session_renewals;
    uint32_t bus_off_events;
    uint32_t overruns;        /* board_overruns(): ticks that outlasted their period */
    uint32_t tick_cycles_max; /* DWT cycles of the longest tick (the app's part) */
    uint32_t tick_cycles_last;
    uint32_t session;
    uint32_t drive_session;
    uint32_t host_session;    /* the host link's peer session as learnt (0: no host) */
    uint32_t host_sessions;   /* host sessions learnt (a host connected, or one with a new session) */
    uint32_t param_requests;  /* ParamRequest frames accepted and answered */
    uint32_t param_refused;   /* of them, answered with another result than OK */
    uint32_t param_writes;    /* words staged */
    uint32_t param_commits;   /* sets taken (and bound at the next tick boundary) */
    uint32_t param_signature; /* the active set's CRC-32 (ControllerStatus param_signature) */
    uint32_t fb_gated;        /* feedback accepted and not run: the host's reference had not begun */
    uint32_t ref_parts;       /* RefSample frames accepted into the stream (APP_REFERENCE_HOST) */
    uint32_t ref_setpoints;   /* VelocitySetpoint frames accepted into it */
    uint32_t ref_ignored;     /* either, accepted and dropped: built with the compiled-in reference */
    uint32_t ref_samples;     /* outer ticks that took a complete sample */
    uint32_t ref_missing;     /* outer ticks of trajectory mode whose sample was missing (extrapolated) */
    uint32_t ref_late;        /* the stream's counts (fm_refstream_t): parts for a tick already past */
    uint32_t ref_bad_part;    /* parts numbered past 4 */
    uint32_t ref_stops;       /* controlled stops begun (timeout, a (0, 0) setpoint) */
    uint32_t ref_j_next;      /* the next outer tick's index */
    uint32_t state_frames;    /* StatePose / StateHeading / StateWheels / StateEso frames queued */
    uint8_t ref_mode;         /* the stream's mode: 0 IDLE, 1 TRAJECTORY, 2 VELOCITY, 3 STOPPING */
    uint8_t ref_cfg_err;      /* 1: the bound set's outer rate is outside the stream's range: never enabled */
    uint8_t param_cfg_err;    /* the last refused commit's fm_config_check code (ControllerStatus) */
    uint8_t ctrl_state;       /* ControllerHeartbeat state: 0 INIT, 1 RUNNING, 2 HOLD, 3 SAFE_STOP */
    int8_t drive_state;       /* the drive's last DriveStatus state, -1 none yet */
    uint8_t enabled;          /* 1 once the drive was seen RUNNING after this node's ENABLE */
    uint8_t drive_mismatch;   /* 1: its DriveIdentity / DriveConstants disagree: never enabled */
    uint8_t cfg_err;          /* fm_init's verdict on the bound configuration (factory, then each commit) */
} ctrl_app_stats_t;

/* The DWT->CYCCNT measurement hook (board_cycles) around every fm_tick call, for the real
 * board: core cycles at 168 MHz, flash wait states and the ART accelerator included, and any
 * CAN interrupt that pre-empted the call (an upper bound of the controller's own cost). The
 * tick writes it; a debugger reads it by name while the part runs (GDB `print ctrl_cycles`,
 * or its address from the .map): it goes in no frame on the bus. QEMU models no DWT (reads
 * 0), so there it stays 0 and the cycle figures are the project's model (ddmr firmware
 * cycles). */
typedef struct {
    uint32_t inner_max; /* the worst fm_tick of an inner-only tick */
    uint32_t outer_max; /* the worst fm_tick that ran the outer (kinematic) law too */
    uint32_t last;      /* the latest fm_tick */
    uint32_t count;     /* fm_tick calls measured */
} ctrl_cycles_t;

extern volatile ctrl_cycles_t ctrl_cycles;

/* Once from main, before board_start: the factory configuration (FM_CONFIG_PAPER) bound and
 * loaded as the parameter set, the session on both links, a hello queued (drive link only:
 * the host link stays silent until a host's hello). */
int ctrl_app_start(uint32_t session);

/* The main loop's copy of the app's figures (the tick masked meanwhile). */
void ctrl_app_snapshot(ctrl_app_stats_t *out_p);

#endif /* CTRL_APP_H */

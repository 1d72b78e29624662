/* ddmr_drive.h - drive-side protocol kit of the ddmr CAN protocol, version 5: what the motor
 * board runs on its CAN side. Its specification is the Python plant emulator's protocol
 * behaviour (hil/plant_node.py, protocol/e2e.py); tests/firmware/test_drive_kit.py feeds
 * both the same frames and compares every accepted voltage, state, counter and sent byte.
 * The board team's guide (what to build, contexts, faults, bus status, timing): docs/BOARD.md.
 *
 * Sessions (docs/PROTOCOL.md): cfg.session is this boot's 32-bit session, strictly greater
 * than every earlier boot's (a board: an NVM counter + 1, written before the first frame).
 * The drive learns the controller's session from its ControllerSession frames and sends no
 * data frame (EncoderFeedback, DriveStatus, DriveDiagnostics) until it knows one. Every CRC
 * covers bytes 2..7, the frame's 32-bit count n (its low bits are the wire counter), the
 * sender's session and the receiver's: a frame from another session, from before a reboot
 * of either node or older than one counter range fails the CRC. n restarts at 0 for every
 * stream when the pair (own session, the controller's) changes; the feedback's sample count
 * is its n (drive periods since the pair's first feedback).
 *
 * Receive (ddmr_drive_rx), in the order the Python receiver checks: error frame (counted,
 * bus-off -> FAULT with BUS_OFF, 0 V; error-passive is counted only: the controller still
 * sends and receives), remote / FD, unknown ID, DLC != 8;
 * ControllerSession: the session rules (ddmr_e2e_session_rx: learn, hello, refresh, stale;
 * a new controller session while RUNNING is FAULT with CONTROLLER_REBOOT; a frame that
 * changed the session state is answered by one DriveSession at once); data frames: no
 * controller session known -> WRONG_SESSION, then the candidate n from the counter and the
 * CRC with it (BAD_CRC; a protocol-1/2 ControllerHeartbeat, whose old CRC matches, is
 * WRONG_VERSION, and so is a version-3 one whose byte 3 is not 3), then REPEAT / STALE / OK /
 * SKIP (window 2047 for WheelVoltageCmd / DriveControl, further capped for WheelVoltageCmd by
 * the periods since the last accepted one + 3; 127 for ControllerHeartbeat). An accepted
 * WheelVoltageCmd with |u| > max_cmd_mv is implausible: rejected, counted, its receive
 * state taken back, it does not feed the watchdog. An accepted DriveControl ENABLE resyncs
 * the WheelVoltageCmd stream to the cmd_next it carries, never backwards.
 *
 * States: INIT, READY after boot (with cfg.self_test: after ddmr_drive_power_ok), ENABLE ->
 * RUNNING, DISABLE -> READY. FAULT, from any state, on a communication fault (the command
 * watchdog: no accepted WheelVoltageCmd for more than watchdog_ticks while RUNNING; the
 * controller-lost timeout: no ControllerHeartbeat; a new controller session while RUNNING;
 * bus-off) or a hardware fault the board reports (ddmr_drive_board_faults: a cause newly
 * present). Flags are latched. CLEAR_FAULT -> READY clears communication faults only: refused
 * while bus-off (BUS_OFF) or while a hardware fault is latched (CAUSE_PRESENT while its cause
 * holds, else OPERATOR_CLEAR_REQUIRED). OPERATOR_CLEAR, an operator's explicit request that a
 * controller never sends on its own, clears every flag: refused while bus-off or while any
 * hardware cause is present. A refusal latches its reason in DriveStatus.clear_refusal and
 * sends a DriveStatus at once; an accepted clear sets it back to NONE. Every state but
 * RUNNING outputs 0 V (brake). SET_NODE_ID (READY only, the new ID 0..63 in cmd_next) hands
 * the ID to port.store_node_id; the board reboots on it.
 *
 * Transmit: DriveSession at boot (the boot's first frame), every status_ticks and once in
 * answer; DriveStatus + DriveDiagnostics every status_ticks (after the DriveSession) and at
 * every state change; DriveIdentity + DriveConstants with every DDMR_DRIVE_IDENTITY_EVERY-th
 * periodic status and once when the handshake completes (after its DriveStatus); EncoderFeedback once per drive period (ddmr_drive_period) or, in
 * lockstep emulation, once per accepted command; the data frames only with a controller
 * session known.
 *
 * Contexts (the one model; docs/FIRMWARE.md "Contexts" and port/blank/ddmr_drive_port_blank.c
 * say the same): the kit is not reentrant, so every ddmr_drive_* call of one instance runs in
 * one context, the drive's period-timer interrupt at the inner rate. The CAN receive
 * interrupt, at a higher priority, calls nothing of the kit: it copies each frame from the
 * controller's FIFO into a single-producer single-consumer ring (a frame never waits for the
 * period). Each period the timer interrupt, in this order: reads the tick once
 * (ddmr_drive_now), while INIT calls ddmr_drive_power_ok once the board's self-test passed
 * (cfg.self_test), reports the CAN controller's status register (ddmr_drive_can_status)
 * and the hardware fault causes present (ddmr_drive_board_faults), hands every frame in
 * the ring to ddmr_drive_rx, calls ddmr_drive_poll (status, watchdogs) and ddmr_drive_period (sample, watchdogs, EncoderFeedback), and writes
 * ddmr_drive_voltage to the H-bridge. The main loop calls nothing of the kit. The ring needs
 * room for one period's frames at the worst (at 1 kHz: 1 WheelVoltageCmd, a DriveControl,
 * a ControllerHeartbeat and a ControllerSession; 8 entries leave margin); a full ring drops
 * the new frame and counts it, and the receive checks see a counter skip. This is the order
 * the emulator calls the kit in (hil/c_drive_node.py) and the tests check.
 *
 * No heap, no floating point, no 64-bit arithmetic, no libc (freestanding <stdint.h>/<stddef.h>
 * only). Ticks: uint32, compared by unsigned difference only (wraparound is harmless).
 */
#ifndef DDMR_DRIVE_H
#define DDMR_DRIVE_H

#include <stdint.h>

#include "ddmr_drive_port.h"
#include "ddmr_e2e.h"

/* Return codes: 0 OK, negative the reason (the RxStatus numbers, negated). */
typedef enum {
    DDMR_DRIVE_OK = 0,                 /* accepted (counter OK or SKIP) / done */
    DDMR_DRIVE_E_ARG = -1,             /* a NULL pointer or a config value out of range */
    DDMR_DRIVE_E_REPEAT = -2,          /* counter equal to the last accepted one */
    DDMR_DRIVE_E_STALE = -3,           /* older than the last accepted one, or a stale session frame */
    DDMR_DRIVE_E_BAD_CRC = -4,         /* CRC-16 mismatch (corrupt, another session, too old) */
    DDMR_DRIVE_E_WRONG_DLC = -5,       /* dlc != 8 */
    DDMR_DRIVE_E_UNKNOWN_ID = -6,      /* extended ID, other node, or not a drive-received cmd */
    DDMR_DRIVE_E_NOT_DATA = -7,        /* remote or CAN FD frame */
    DDMR_DRIVE_E_WRONG_VERSION = -8,   /* a peer on another protocol version */
    DDMR_DRIVE_E_WRONG_SESSION = -9,   /* a data frame before any controller session is known */
    DDMR_DRIVE_E_ERROR_FRAME = -10,    /* a CAN error frame (counted, acted on) */
    DDMR_DRIVE_E_IMPLAUSIBLE = -11     /* WheelVoltageCmd beyond the supply margin */
} ddmr_drive_status_t;

typedef enum {
    DDMR_DRIVE_INIT = 0,
    DDMR_DRIVE_READY = 1,
    DDMR_DRIVE_RUNNING = 2,
    DDMR_DRIVE_FAULT = 3
} ddmr_drive_state_t;

/* DriveStatus.fault_flags (10 bits), latched. Communication faults (CLEAR_FAULT clears them): */
#define DDMR_FAULT_WATCHDOG 0x001u
#define DDMR_FAULT_CONTROLLER_LOST 0x002u
#define DDMR_FAULT_BUS_OFF 0x100u
#define DDMR_FAULT_CONTROLLER_REBOOT 0x200u
/* Hardware faults, raised by the board with their cause (ddmr_drive_board_faults); only
 * OPERATOR_CLEAR clears them, once the cause is gone: */
#define DDMR_FAULT_OVERVOLTAGE 0x004u
#define DDMR_FAULT_UNDERVOLTAGE 0x008u
#define DDMR_FAULT_OVERCURRENT 0x010u
#define DDMR_FAULT_OVERTEMP 0x020u
#define DDMR_FAULT_ENCODER 0x040u
#define DDMR_FAULT_INTERNAL 0x080u
#define DDMR_FAULT_HARDWARE_MASK 0x0fcu

/* DriveStatus.clear_refusal: why the last clear request was refused. */
#define DDMR_REFUSAL_NONE 0u
#define DDMR_REFUSAL_BUS_OFF 1u
#define DDMR_REFUSAL_CAUSE_PRESENT 2u
#define DDMR_REFUSAL_OPERATOR_CLEAR_REQUIRED 3u

/* DriveIdentity + DriveConstants go out with every this many periodic statuses (1 Hz at the
 * 10 Hz status rate) and once when the session handshake completes. */
#define DDMR_DRIVE_IDENTITY_EVERY 10u

/* DriveControl.request */
#define DDMR_REQ_ENABLE 1u
#define DDMR_REQ_DISABLE 2u
#define DDMR_REQ_CLEAR_FAULT 3u
#define DDMR_REQ_OPERATOR_CLEAR 4u
#define DDMR_REQ_SET_NODE_ID 5u /* cmd_next = the new node ID; READY only; port.store_node_id */

/* SocketCAN error classes in an error frame's id (linux/can/error.h). */
#define DDMR_CAN_ERR_CRTL 0x004u
#define DDMR_CAN_ERR_BUSOFF 0x040u
#define DDMR_CAN_ERR_RESTARTED 0x100u

typedef struct {
    uint8_t node_id;                /* 0..63 */
    uint8_t lockstep;               /* 1: emulator lockstep (feedback per accepted command) */
    uint8_t controller_lost_enabled; /* 0: no ControllerHeartbeat timeout */
    uint32_t session;               /* 1..2^32-1, strictly greater than every earlier boot's */
    uint32_t tick_hz;               /* ticks per second of `now` (1..1e6): cmd_age_ms only */
    uint32_t watchdog_ticks;        /* FAULT when now - last command > this while RUNNING */
    uint32_t controller_lost_ticks; /* FAULT when now - last heartbeat > this while RUNNING */
    uint32_t status_ticks;          /* DriveStatus / DriveDiagnostics period (>= 1) */
    int32_t max_cmd_mv;             /* largest plausible |u| [mV]; negative: no check */
    uint8_t self_test;              /* 1: boot stays INIT until ddmr_drive_power_ok() */
    /* DriveIdentity / DriveConstants: what the board is and the robot constants it works with */
    uint16_t firmware_version;      /* major << 8 | minor */
    uint8_t hardware_revision;
    uint32_t counts_per_rev;        /* encoder counts per wheel revolution, 1..2^24-1 */
    uint16_t supply_mv;             /* the H-bridge supply [mV], >= 1 */
} ddmr_drive_config_t;

/* The CAN controller's error state, as its status register reports it (FDCAN PSR.EP/BO,
 * bxCAN ESR.EPVF/BOFF): error-active, error-passive (an error counter above 127: it still
 * sends and receives) or bus-off (it has left the bus). */
typedef enum {
    DDMR_CAN_ERROR_ACTIVE = 0,
    DDMR_CAN_ERROR_PASSIVE = 1,
    DDMR_CAN_BUS_OFF = 2
} ddmr_can_state_t;

/* Receive counters, one per reason (the fields of protocol.e2e.RxCounters, in order). */
typedef struct {
    uint32_t ok;
    uint32_t counter_skip;
    uint32_t counter_repeat;
    uint32_t counter_stale;
    uint32_t bad_crc;
    uint32_t wrong_dlc;
    uint32_t unknown_id;
    uint32_t not_data;
    uint32_t wrong_version;
    uint32_t wrong_session;
    uint32_t error_frames;
    uint32_t lost_frames;
    uint32_t implausible;
    uint32_t bus_off;
    uint32_t error_passive;
    uint32_t bus_restarted;
    uint32_t peer_reboots;
} ddmr_drive_rx_counters_t;

/* What the drive counted (hil.plant_node.PlantStats' protocol fields, in order). */
typedef struct {
    uint32_t samples;          /* EncoderFeedback frames sent after the first ENABLE */
    uint32_t frames_sent;
    uint32_t frames_received;
    uint32_t send_errors;
    uint32_t commands_applied; /* WheelVoltageCmd accepted while RUNNING */
    uint32_t implausible_cmds;
    uint32_t watchdog_trips;
    uint32_t controller_lost_trips;
    uint32_t controller_reboots;
    uint32_t bus_off_events;
    uint32_t hardware_faults;  /* causes newly reported by ddmr_drive_board_faults */
    uint32_t clear_refusals;   /* CLEAR_FAULT / OPERATOR_CLEAR requests refused */
    uint32_t node_id_stores;   /* SET_NODE_ID requests the port stored */
} ddmr_drive_stats_t;

/* Caller-owned instance: ddmr_drive_init() once, ddmr_drive_boot() at every power-up. */
typedef struct {
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;
    ddmr_drive_rx_counters_t rx;
    ddmr_drive_stats_t stats;
    ddmr_e2e_session_t sess;       /* own session, the controller's as learnt, a pending hello */
    ddmr_e2e_rx_state_t rx_cmd;    /* WheelVoltageCmd receive state */
    ddmr_e2e_rx_state_t rx_ctrl;   /* DriveControl */
    ddmr_e2e_rx_state_t rx_hb;     /* ControllerHeartbeat */
    ddmr_e2e_rx_state_t rx_undo;   /* WheelVoltageCmd state before the last accepted one */
    uint32_t status_n;             /* n of the next DriveStatus (since the pair began) */
    uint32_t diag_n;               /* n of the next DriveDiagnostics */
    uint32_t identity_n;           /* n of the next DriveIdentity */
    uint32_t constants_n;          /* n of the next DriveConstants */
    uint32_t pair_base;            /* sample_count of the pair's first feedback (its n 0) ... */
    uint32_t sample_count;         /* drive periods since boot */
    uint32_t sent_sample;          /* sample_count of the last EncoderFeedback sent */
    uint32_t enc0_r;               /* counts latched at boot */
    uint32_t enc0_l;
    uint32_t last_cmd_tick;        /* last accepted WheelVoltageCmd (or ENABLE) */
    uint32_t last_hb_tick;         /* last accepted ControllerHeartbeat (or ENABLE) */
    uint32_t next_status_tick;
    uint32_t last_now;             /* tick of the call in progress (for sends that fail) */
    uint16_t fault_flags;
    uint16_t fault_causes;         /* hardware fault causes present, as last reported */
    int16_t u_r_mv;                /* the voltage held now (what the H-bridge outputs) */
    int16_t u_l_mv;
    uint8_t state;                 /* ddmr_drive_state_t */
    uint8_t echo;                  /* low 4 bits of the last applied command's counter */
    uint8_t pair_base_valid;       /* ... valid once the pair sent one */
    uint8_t session_counter;       /* DriveSession counter (8 bit, never checked) */
    uint8_t controller_state;      /* its ControllerState field */
    uint8_t started;               /* 1 after the first ENABLE (t = 0 of the run) */
    uint8_t sent_any;              /* 1 once an EncoderFeedback was sent */
    uint8_t bus_off;               /* bus-off reported and not yet restarted */
    uint8_t start_pending;         /* ENABLE seen, t = 0 is the next period (not lockstep) */
    uint8_t power_pending;         /* booted with self_test: INIT until ddmr_drive_power_ok() */
    uint8_t can_state;             /* ddmr_can_state_t, as last reported by ddmr_drive_can_status */
    uint8_t can_tec;               /* the CAN controller's error counters as last reported */
    uint8_t can_rec;
    uint8_t clear_refusal;         /* DDMR_REFUSAL_*: why the last clear request was refused */
    uint8_t identity_due;          /* periodic statuses until the next DriveIdentity + DriveConstants */
} ddmr_drive_t;

/* Check cfg, store it and the port, then ddmr_drive_reset(). */
ddmr_drive_status_t ddmr_drive_init(ddmr_drive_t *drive_p, const ddmr_drive_config_t *cfg_p,
                                    const ddmr_drive_port_t *port_p);

/* Power-on state: INIT, all counters and receive states zero, 0 V. Sends nothing. */
void ddmr_drive_reset(ddmr_drive_t *drive_p);

/* Boot at tick now: latch the encoder counts as zero, send the DriveSession (a hello: the
 * boot's first frame), INIT then READY (their DriveStatus + DriveDiagnostics go out only once
 * a controller session is known: not at a cold boot); not in lockstep, then the sample-0
 * EncoderFeedback (the periods count from here; sent only with a controller session known).
 * With cfg.self_test the drive stays INIT (it talks, the controller sees INIT, ENABLE is
 * refused) until ddmr_drive_power_ok(). */
void ddmr_drive_boot(ddmr_drive_t *drive_p, uint32_t now);

/* The board's boot self-test passed (the power stage is good: supply in range, gate driver
 * ready, no short): INIT -> READY, its DriveStatus at once. Only after a boot with
 * cfg.self_test, once; otherwise nothing. Call it from the period context. */
void ddmr_drive_power_ok(ddmr_drive_t *drive_p, uint32_t now);

/* The CAN controller's state from its status register (call it from the period context,
 * e.g. every period, with the transmit and receive error counters): bus-off -> FAULT with
 * BUS_OFF and 0 V at once, CLEAR_FAULT refused until a later call reports the controller
 * back on the bus (error-active or error-passive, counted as bus_restarted); entering
 * error-passive is counted (error_passive) and changes nothing else: the node still sends
 * and receives. Counted on changes of state, not per call. The SocketCAN error frames that
 * ddmr_drive_rx takes do the same for a Linux board. */
void ddmr_drive_can_status(ddmr_drive_t *drive_p, uint8_t can_state, uint8_t tec, uint8_t rec, uint32_t now);

/* The hardware fault causes present now (DDMR_FAULT_* hardware bits, e.g. the overcurrent
 * comparator, the temperature limit; call it from the period context, e.g. every period):
 * a cause not present at the last call latches its flag and faults the drive (0 V and a
 * DriveStatus at once, from any state); while a cause is present OPERATOR_CLEAR is refused
 * (CAUSE_PRESENT). A cause that goes away clears nothing: the flag stays latched until an
 * OPERATOR_CLEAR. Bits outside DDMR_FAULT_HARDWARE_MASK: DDMR_DRIVE_E_ARG, nothing changed. */
ddmr_drive_status_t ddmr_drive_board_faults(ddmr_drive_t *drive_p, uint16_t causes, uint32_t now);

/* Classify and act on one received frame at tick now. Returns DDMR_DRIVE_OK when the frame
 * was accepted (and used), else the rejection reason (it was counted, nothing applied). */
ddmr_drive_status_t ddmr_drive_rx(ddmr_drive_t *drive_p, const ddmr_frame_t *frame_p, uint32_t now);

/* Housekeeping at tick now (call it at least once per drive period and before rx): the
 * DriveSession + DriveStatus / DriveDiagnostics heartbeat when due, then the watchdogs. */
void ddmr_drive_poll(ddmr_drive_t *drive_p, uint32_t now);

/* One drive period ended (a board's inner-rate timer, not used in lockstep): the sample
 * count advances, the watchdogs are checked, the counts are sampled and sent. */
void ddmr_drive_period(ddmr_drive_t *drive_p, uint32_t now);

/* The board's tick read through the port (port.now), or the `now` of the last call when
 * the port has no clock. */
uint32_t ddmr_drive_now(const ddmr_drive_t *drive_p);

/* The voltage the H-bridge should output now [mV] (0 in every state but RUNNING; the board
 * clamps it to its supply). */
void ddmr_drive_voltage(const ddmr_drive_t *drive_p, int16_t *u_r_mv_p, int16_t *u_l_mv_p);

#endif /* DDMR_DRIVE_H */

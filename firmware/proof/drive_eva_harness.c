/* drive_eva_harness.c: the entry point of Frama-C Eva's proof that the drive-side protocol
 * kit (src/ddmr_drive.c with the exported ddmr_e2e.c) has no runtime error on any received
 * frame (firmware/eva.py, run_eva(target="drive"); docs/FIRMWARE.md, "Eva"). Never
 * compiled by gcc: only Frama-C reads it (__fc_builtin.h is Frama-C's own header).
 *
 * One abstract run covers:
 *   config: every field over the whole range ddmr_drive_init accepts (node_id 0..63,
 *     session 1..2^32-1, tick_hz 1..1e6, watchdog / controller-lost / status ticks below
 *     2^31 (status >= 1), self_test 0/1, counts_per_rev 1..2^24-1, supply_mv >= 1; lockstep,
 *     controller_lost_enabled, max_cmd_mv, firmware_version, hardware_revision: any value);
 *   port (the stubs below): send returns any int32 (OK, FAILED, BUS_OFF or anything else),
 *     read_encoders any two uint32, advance does nothing, now any tick (each step's now is
 *     the last one plus any uint32: ticks compare by unsigned difference, so "increasing"
 *     is every uint32), store_node_id any int32;
 *   ddmr_drive_init (first on a scratch instance with any config at all and with each
 *   pointer missing: its refusals), then ddmr_drive_boot at any tick, then the steps:
 *   DRIVE_EVA_STEPS (-D) > 0 steps unrolled, or with 0 (firmware/eva.py's default) a loop
 *   run any number of times, whose invariant Eva computes (widening), so that every
 *   sequence of steps of any length is covered. Each step, in the period
 *   order of ddmr_drive.h ("Contexts"), each call taken or not (an abstract choice):
 *     ddmr_drive_power_ok; ddmr_drive_can_status (any uint8 state, tec, rec);
 *     ddmr_drive_board_faults (any uint16 causes, also the refused bits); ddmr_drive_rx of
 *     one frame: id any uint32 (every 11-bit ID and the invalid ones), dlc any uint8
 *     (0..15 and beyond), flags any uint8 (EXT, RTR, ERR, FD and the other bits), each of
 *     the 8 data bytes any uint8; ddmr_drive_poll; ddmr_drive_period;
 *     ddmr_drive_now; ddmr_drive_voltage.
 * A step's frame reaches every receive path (error frame, not data, unknown ID, DLC, the
 * session rules, the E2E check with every CRC outcome, every counter verdict, the state
 * machine's requests) and every transmit path that path triggers. */
#include <stdint.h>

#include "__fc_builtin.h"
#include "ddmr_drive.h"

#ifndef DRIVE_EVA_STEPS
#define DRIVE_EVA_STEPS 0
#endif

static uint32_t eva_tick;

static uint8_t eva_any_u8(void)
{
    return (uint8_t)Frama_C_interval(0, 255);
}

static uint32_t eva_any_u32(void)
{
    return (uint32_t)Frama_C_unsigned_int_interval(0u, UINT32_MAX);
}

static int eva_any_bool(void)
{
    return Frama_C_interval(0, 1);
}

static int32_t eva_send(void *ctx, const ddmr_frame_t *frame_p)
{
    (void)ctx;
    (void)frame_p;
    return (int32_t)Frama_C_interval(INT32_MIN, INT32_MAX);
}

static void eva_read_encoders(void *ctx, uint32_t *enc_r_p, uint32_t *enc_l_p)
{
    (void)ctx;
    *enc_r_p = eva_any_u32();
    *enc_l_p = eva_any_u32();
}

static void eva_advance(void *ctx, int16_t u_r_mv, int16_t u_l_mv)
{
    (void)ctx;
    (void)u_r_mv;
    (void)u_l_mv;
}

static uint32_t eva_now(void *ctx)
{
    (void)ctx;
    eva_tick = eva_tick + eva_any_u32(); /* wraps: any tick after the last one */
    return eva_tick;
}

static int32_t eva_store_node_id(void *ctx, uint8_t node_id)
{
    (void)ctx;
    (void)node_id;
    return (int32_t)Frama_C_interval(INT32_MIN, INT32_MAX);
}

int main(void)
{
    static ddmr_drive_t drive;
    ddmr_drive_config_t cfg;
    ddmr_drive_port_t port;
    ddmr_frame_t f;
    int16_t u_r;
    int16_t u_l;
    int k;
    int i;
    cfg.node_id = (uint8_t)Frama_C_interval(0, 63);
    cfg.lockstep = eva_any_u8();
    cfg.controller_lost_enabled = eva_any_u8();
    cfg.session = Frama_C_unsigned_int_interval(1u, UINT32_MAX);
    cfg.tick_hz = Frama_C_unsigned_int_interval(1u, 1000000u);
    cfg.watchdog_ticks = Frama_C_unsigned_int_interval(0u, 0x7fffffffu);
    cfg.controller_lost_ticks = Frama_C_unsigned_int_interval(0u, 0x7fffffffu);
    cfg.status_ticks = Frama_C_unsigned_int_interval(1u, 0x7fffffffu);
    cfg.max_cmd_mv = (int32_t)Frama_C_interval(INT32_MIN, INT32_MAX);
    cfg.self_test = (uint8_t)Frama_C_interval(0, 1);
    cfg.firmware_version = (uint16_t)Frama_C_interval(0, 65535);
    cfg.hardware_revision = eva_any_u8();
    cfg.counts_per_rev = Frama_C_unsigned_int_interval(1u, 0xffffffu);
    cfg.supply_mv = (uint16_t)Frama_C_interval(1, 65535);
    port.send = eva_send;
    port.read_encoders = eva_read_encoders;
    port.advance = eva_advance;
    port.now = eva_now;
    port.store_node_id = eva_store_node_id;
    port.ctx = (void *)0;
    eva_tick = eva_any_u32();

    /* init's refusals: any config at all, missing pointers (a scratch instance) */
    {
        static ddmr_drive_t scratch;
        ddmr_drive_config_t bad;
        ddmr_drive_port_t no_send = port;
        bad.node_id = eva_any_u8();
        bad.lockstep = eva_any_u8();
        bad.controller_lost_enabled = eva_any_u8();
        bad.session = eva_any_u32();
        bad.tick_hz = eva_any_u32();
        bad.watchdog_ticks = eva_any_u32();
        bad.controller_lost_ticks = eva_any_u32();
        bad.status_ticks = eva_any_u32();
        bad.max_cmd_mv = (int32_t)Frama_C_interval(INT32_MIN, INT32_MAX);
        bad.self_test = eva_any_u8();
        bad.firmware_version = (uint16_t)Frama_C_interval(0, 65535);
        bad.hardware_revision = eva_any_u8();
        bad.counts_per_rev = eva_any_u32();
        bad.supply_mv = (uint16_t)Frama_C_interval(0, 65535);
        (void)ddmr_drive_init(&scratch, &bad, &port);
        (void)ddmr_drive_init((ddmr_drive_t *)0, &cfg, &port);
        (void)ddmr_drive_init(&scratch, (const ddmr_drive_config_t *)0, &port);
        (void)ddmr_drive_init(&scratch, &cfg, (const ddmr_drive_port_t *)0);
        no_send.send = (int32_t (*)(void *, const ddmr_frame_t *))0;
        (void)ddmr_drive_init(&scratch, &cfg, &no_send);
        no_send = port;
        no_send.read_encoders = (void (*)(void *, uint32_t *, uint32_t *))0;
        (void)ddmr_drive_init(&scratch, &cfg, &no_send);
    }

    if (ddmr_drive_init(&drive, &cfg, &port) != DDMR_DRIVE_OK) {
        return 1;
    }
    ddmr_drive_boot(&drive, ddmr_drive_now(&drive));
#if DRIVE_EVA_STEPS > 0
    /*@ loop unroll DRIVE_EVA_STEPS; */
    for (k = 0; k < DRIVE_EVA_STEPS; k++) {
#else
    while (eva_any_bool()) {
#endif
        uint32_t now = ddmr_drive_now(&drive);
        if (eva_any_bool()) {
            ddmr_drive_power_ok(&drive, now);
        }
        if (eva_any_bool()) {
            ddmr_drive_can_status(&drive, eva_any_u8(), eva_any_u8(), eva_any_u8(), now);
        }
        if (eva_any_bool()) {
            (void)ddmr_drive_board_faults(&drive, (uint16_t)Frama_C_interval(0, 65535), now);
        }
        if (eva_any_bool()) {
            f.id = eva_any_u32();
            f.dlc = eva_any_u8();
            f.flags = eva_any_u8();
            /*@ loop unroll 8; */
            for (i = 0; i < 8; i++) {
                f.data[i] = eva_any_u8();
            }
            (void)ddmr_drive_rx(&drive, &f, now);
        }
        if (eva_any_bool()) {
            ddmr_drive_poll(&drive, now);
        }
        if (eva_any_bool()) {
            ddmr_drive_period(&drive, now);
        }
        ddmr_drive_voltage(&drive, &u_r, &u_l);
    }
    (void)ddmr_drive_rx(&drive, (const ddmr_frame_t *)0, 0u);
    port.now = (uint32_t (*)(void *))0;
    port.store_node_id = (int32_t (*)(void *, uint8_t))0;
    if (ddmr_drive_init(&drive, &cfg, &port) == DDMR_DRIVE_OK) {
        (void)ddmr_drive_now(&drive);
        ddmr_drive_boot(&drive, eva_any_u32());
    }
    return 0;
}

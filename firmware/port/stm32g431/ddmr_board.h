/* ddmr_board.h - the hardware layer under the example drive app (drive_app.c): what the app
 * needs of a motor board, and the two entry points the board calls in the app.
 *
 * Two hardware layers implement it: board_stm32g431.c (the STM32G431 part, register level)
 * and ../conformance/board_host.c (a Linux process on the board link of
 * `ddmr conformance --board-cmd`: CAN on a Unix hub, the plant behind a socket). The same
 * drive_app.c builds against either, so the host build exercises the code that is flashed.
 *
 * Contexts (ddmr_drive.h "Contexts"): drive_app_can_rx() runs in the CAN receive interrupt
 * (higher priority), drive_app_period() in the period-timer interrupt (lower priority), and
 * every board_* call below except board_init/board_start/board_idle is made from the
 * period context only. No floating point: voltages are int16 millivolts.
 */
#ifndef DDMR_BOARD_H
#define DDMR_BOARD_H

#include <stdint.h>

#include "ddmr_drive.h"

/* What board_idle() returns while the board keeps running; anything else is the process's
 * exit status (the host build; the part never stops). */
#define BOARD_RUN (-1)

/* Publishes the ring entry the CAN receive context wrote before its index, and reads it
 * after the index (one Cortex-M core: a DMB, harmless; a host build that ran the receive
 * context on a thread of its own would need it as a full fence). */
#if defined(__GNUC__)
#define BOARD_BARRIER() __atomic_thread_fence(__ATOMIC_SEQ_CST)
#else
#error "BOARD_BARRIER: give this compiler's full memory barrier"
#endif

/* --- the board's side: called by the app --------------------------------------------- */

/* Clocks, pins, CAN (filters for the controller's IDs of node board_node_id()), PWM,
 * encoder timers, the period timer, fault inputs; no interrupt enabled yet. 0 on success,
 * else the exit status to stop with (the host build: a missing link variable). */
int board_init(void);

/* This boot's session: the NVM counter + 1, written back before the first frame
 * (1..2^32-1, strictly greater than every earlier boot's). Called once, after board_init. */
uint32_t board_session(void);

/* The node ID (0..63) the board answers to. */
uint8_t board_node_id(void);

/* The drive period's tick: a free-running count at board_tick_hz() that advances once per
 * period interrupt (the kit's `now`; wraps at 2^32). */
uint32_t board_tick(void);
uint32_t board_tick_hz(void);

/* The supply the H-bridges are fed from [mV] (the duty's full scale). */
int32_t board_supply_mv(void);

/* Encoder counts per wheel revolution (quadrature edges: 4 x the encoder's lines x the
 * gear ratio), reported in DriveConstants. */
uint32_t board_counts_per_rev(void);

/* Queue one classic frame for transmission; never blocks. DDMR_PORT_SEND_OK,
 * DDMR_PORT_SEND_FAILED (no room) or DDMR_PORT_SEND_BUS_OFF. */
int32_t board_can_send(const ddmr_frame_t *frame_p);

/* The CAN controller's state from its status register (ddmr_can_state_t) and its transmit
 * and receive error counters. */
uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p);

/* Latch both wheels' raw quadrature counters (wrapping, any width). */
void board_read_encoders(uint32_t *enc_r_p, uint32_t *enc_l_p);

/* Hold u_r_mv / u_l_mv on the two H-bridges until the next call (0: brake), as a PWM duty
 * of the supply, clamped to it. */
void board_set_bridges_mv(int16_t u_r_mv, int16_t u_l_mv);

/* The hardware fault causes present now, as ddmr_drive.h's DDMR_FAULT_* hardware bits
 * (DDMR_FAULT_HARDWARE_MASK): here DDMR_FAULT_OVERCURRENT (the current comparator tripped
 * since the last call or still trips) and DDMR_FAULT_OVERTEMP. */
uint16_t board_fault_causes(void);

/* The power stage's self-test: supply in range, gate driver ready. 1 good, 0 not (yet). */
int board_power_stage_ok(void);

/* Enable the CAN receive and period interrupts (after drive_app_start). */
void board_start(void);

/* The main loop's body: sleeps until an interrupt (the part) or runs the next period (the
 * host). BOARD_RUN to go on, else the exit status. */
int board_idle(void);

/* --- the app's side: called by the board --------------------------------------------- */

/* The CAN receive interrupt's body, once per frame taken from the controller's FIFO. */
void drive_app_can_rx(const ddmr_frame_t *frame_p);

/* The period-timer interrupt's body, once per drive period. */
void drive_app_period(void);

#endif /* DDMR_BOARD_H */

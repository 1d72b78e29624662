/* ctrl_board.h - the hardware layer under the controller app (ctrl_app.c): what the app needs
 * of a controller board, and the entry points the board calls in the app.
 *
 * Implemented by board_stm32f405.c (clocks, TIM2, IWDG, DWT, faults, the session counter in
 * flash) with can_bxcan.c (bxCAN1) on the part, or with qemu_sim.c instead of can_bxcan.c in
 * the QEMU build (a simulated drive on a software bus: QEMU models no bxCAN).
 *
 * Interrupt priorities (4 bits, all pre-emption; 0 is the most urgent) and contexts:
 *   HardFault / NMI / MemManage / BusFault / UsageFault  fixed or escalated: board_fault_stop
 *   1  CAN1_RX0 (IRQ 20)  every FIFO 0 message to ctrl_app_can_rx() (the ring's only producer)
 *   1  CAN1_TX  (IRQ 19)  the transmit queue into free mailboxes (the queue's only consumer)
 *   2  TIM2     (IRQ 28)  the 1 kHz tick: ctrl_app_tick() (every protocol and controller call)
 *   thread               main: init, then board_idle(); it calls nothing of the app but
 *                        ctrl_app_snapshot(), which masks the tick (BASEPRI) around its copy
 * The CAN lines share one priority, so neither pre-empts the other; both pre-empt the tick.
 * No frame is lost while the tick runs (the RX ISR drains FIFO 0 into the ring), and the tick
 * is never re-entered (one priority, one source). No floating point.
 */
#ifndef CTRL_BOARD_H
#define CTRL_BOARD_H

#include <stdint.h>

#define BOARD_RUN (-1) /* board_idle(): keep running; else the exit status (QEMU build) */

/* Publishes a ring entry before its index and reads it after the index (one Cortex-M core:
 * a DMB; it also keeps the compiler from moving the accesses). */
#if defined(__GNUC__)
#define BOARD_BARRIER() __atomic_thread_fence(__ATOMIC_SEQ_CST)
#else
#error "BOARD_BARRIER: give this compiler's full memory barrier"
#endif

/* A classic CAN frame as the board hands it over (flags: BOARD_FRAME_*). */
typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t flags;
    uint8_t data[8];
} board_frame_t;

#define BOARD_FRAME_EXT 0x01u /* an extended (29-bit) identifier */
#define BOARD_FRAME_RTR 0x02u /* a remote frame */

#define BOARD_SEND_OK 0
#define BOARD_SEND_FAILED (-1)  /* no room in the transmit queue */
#define BOARD_SEND_BUS_OFF (-2) /* the controller is off the bus */

#define BOARD_CAN_ERROR_ACTIVE 0u
#define BOARD_CAN_ERROR_PASSIVE 1u
#define BOARD_CAN_BUS_OFF 2u

/* board_init()'s result: 0, or the bits of the steps whose bounded wait timed out. The
 * part then stays silent on the bus (no CAN, no tick; the drive is never enabled); the QEMU
 * build, whose RCC, flash interface and bxCAN are unmodelled (reads 0), goes on and reports
 * the bits. */
#define BOARD_E_HSE 0x01u     /* HSERDY never came: no crystal */
#define BOARD_E_PLL 0x02u     /* PLLRDY never came */
#define BOARD_E_SWS 0x04u     /* the switch to the PLL was not confirmed */
#define BOARD_E_FLASH 0x08u   /* the flash latency did not read back */
#define BOARD_E_CAN 0x10u     /* bxCAN did not enter or leave initialisation mode */
#define BOARD_E_IWDG 0x20u    /* the IWDG prescaler/reload update did not complete */

/* --- the board's side: called by the app --------------------------------------------- */

/* Clocks (HSE 8 MHz -> PLL 168 MHz, APB1 42 MHz, APB2 84 MHz), DWT, pins, bxCAN1 (bit timing,
 * filters for node board_node_id()'s drive and host link frames), TIM2; no interrupt enabled yet. */
uint32_t board_init(void);
uint32_t board_init_status(void); /* board_init's result, | BOARD_E_IWDG from board_start */

/* This boot's session: a flash counter + 1, written back before the first frame
 * (1..2^32-1, strictly greater than every earlier boot's). Once, after board_init. */
uint32_t board_session(void);

uint8_t board_node_id(void);

/* The tick count (TIM2 update interrupts at 1 kHz, incremented before ctrl_app_tick). */
uint32_t board_tick(void);

/* Ticks whose work outlasted the period (TIM2's update flag set again by the time the tick
 * returned): deadline misses, counted by the board. */
uint32_t board_overruns(void);

/* DWT->CYCCNT: the core's cycle count (168 MHz, wraps). The measurement hook. */
uint32_t board_cycles(void);

/* Queue a frame; never blocks. BOARD_SEND_OK / _FAILED / _BUS_OFF. Tick context only. */
int32_t board_can_send(const board_frame_t *frame_p);

/* Drop every queued and pending transmission (on bus-off: no stale command after recovery). */
void board_can_flush(void);

/* The CAN controller's state (BOARD_CAN_*) and error counters (bxCAN ESR). */
uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p);

/* Reload the IWDG. The app's tick calls it once, as its last statement: only a completed
 * tick feeds the watchdog. */
void board_watchdog_feed(void);
uint32_t board_watchdog_feeds(void); /* feeds so far (the QEMU run reports it) */

/* Enable the interrupts and start TIM2 and the IWDG (after the app's start). */
void board_start(void);

/* Mask / unmask the tick (BASEPRI at TIM2's priority: the CAN lines still run); for the
 * main loop's reads of the app's state. Returns / takes the previous BASEPRI. */
uint32_t board_mask_tick(void);
void board_unmask_tick(uint32_t saved);

/* The main loop's body: wfi (the part), or the QEMU build's end of run. */
int board_idle(void);

/* Every fault and unused vector: the CAN controller off the bus (pending transmissions
 * aborted), the drive-enable output low, the cause kept for the next boot, then wait for
 * the IWDG reset (no feed). Never returns. */
void board_fault_stop(void);

/* --- the app's side: called by the board --------------------------------------------- */

void ctrl_app_can_rx(const board_frame_t *frame_p); /* CAN RX interrupt, once per frame */
void ctrl_app_tick(void);                           /* TIM2 interrupt, every period */

#endif /* CTRL_BOARD_H */

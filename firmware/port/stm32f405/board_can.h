/* board_can.h - the CAN driver under board_stm32f405.c: bxCAN1 on the part (can_bxcan.c), or
 * the QEMU build's simulated bus with a drive on it (qemu_sim.c). Besides these, the driver
 * defines the vector table's CAN1_TX_IRQHandler and CAN1_RX0_IRQHandler, and
 * board_can_send / board_can_flush / board_can_status of ctrl_board.h. */
#ifndef BOARD_CAN_H
#define BOARD_CAN_H

#include <stdint.h>

/* Pins, clock, bit timing, filters for node_id's eight received frames (the drive link's six,
 * the host link's HostSession and ParamRequest), interrupts enabled in the
 * controller (not yet in the NVIC). 0, or BOARD_E_CAN. */
uint32_t board_can_init(uint8_t node_id);

/* Off the bus at once from any context, a fault included: pending mailboxes aborted, the
 * controller held in initialisation mode (it sends nothing, acknowledges nothing). */
void board_can_stop(void);

/* Bounded wait: 1 once (reg & mask) == want, 0 after `limit` polls. */
int board_wait(volatile uint32_t *reg_p, uint32_t mask, uint32_t want, uint32_t limit);

#define BOARD_WAIT_POLLS 200000u /* >= 5 ms at 168 MHz; the ready flags take microseconds */

#endif /* BOARD_CAN_H */

/* can_bxcan.c - bxCAN1 of the STM32F405 (RM0090 "Controller area network (bxCAN)") for the
 * controller port: board_can.h and the CAN half of ctrl_board.h.
 *
 *   pins     PB8 CAN1_RX, PB9 CAN1_TX (AF9)
 *   timing   BTR = DDMR_BXCAN_42MHZ_BTR of the bundle's ddmr_bit_timing.h (APB1 42 MHz;
 *            exported with --bitrate 500000: another rate is a build error)
 *   mode     normal, automatic retransmission, automatic bus-off recovery (ABOM), transmit
 *            in request order (TXFP: the three mailboxes keep the queue's order), FIFO 0
 *            not locked
 *   filters  banks 0, 1 and 2 in 16-bit identifier-list mode, standard data frames only
 *            (RTR and IDE 0 in the list entries): the ten IDs of node_id the controller
 *            receives (the drive link's DriveStatus, DriveDiagnostics, DriveSession,
 *            DriveIdentity, DriveConstants, EncoderFeedback; the host link's HostSession,
 *            ParamRequest, RefSample, VelocitySetpoint: bank 2's last two entries repeat its
 *            first two), into FIFO 0; every other frame is dropped in hardware
 *   RX       CAN1_RX0 (IRQ 20, priority 1): every pending FIFO 0 message to ctrl_app_can_rx,
 *            released (RFOM0) as it is taken; an overrun (FOVR0) is counted and cleared
 *   TX       a 16-entry queue; board_can_send (the tick) is its only producer and pends
 *            CAN1_TX (IRQ 19, priority 1), its only consumer, which fills every empty mailbox
 *            and runs again on each mailbox-empty interrupt (TMEIE)
 */
#include <stdint.h>

#include "board_can.h"
#include "ctrl_board.h"
#include "ddmr_bit_timing.h"
#include "ddmr_e2e.h"
#include "stm32f405_regs.h"

#if DDMR_BITRATE_BPS != 500000u
#error "the controller port runs at 500 kbit/s: export the bundle with --bitrate 500000"
#endif

#define CAN_RX_PIN 8u
#define CAN_TX_PIN 9u
#define TXQ 16u /* a power of two; a tick sends at most 12 frames (command, 4 state, 4 periodic, ...) */

void CAN1_TX_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);

static board_frame_t txq[TXQ];
static volatile uint32_t txq_head;     /* the tick only */
static volatile uint32_t txq_tail;     /* CAN1_TX only */
static volatile uint32_t txq_flush;    /* the tick asks CAN1_TX to drop the queue */
static volatile uint32_t rx_overruns;  /* FIFO 0 overruns (frames lost in hardware) */

static uint16_t list_entry(uint8_t node_id, uint8_t cmd)
{
    return (uint16_t)(DDMR_FRAME_ID(node_id, cmd) << 5); /* STID[10:0] RTR 0 IDE 0 */
}

uint32_t board_can_init(uint8_t node_id)
{
    uint32_t err = 0u;
    uint32_t pin;
    uint32_t ref_ids;

    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOBEN;
    RCC_APB1ENR |= RCC_APB1ENR_CAN1EN;
    for (pin = CAN_RX_PIN; pin <= CAN_TX_PIN; pin++) {
        GPIO_AFRH(GPIOB_BASE) = (GPIO_AFRH(GPIOB_BASE) & ~(0xFu << (4u * (pin - 8u)))) |
                                (GPIO_AF9_CAN1 << (4u * (pin - 8u)));
        GPIO_MODER(GPIOB_BASE) = (GPIO_MODER(GPIOB_BASE) & ~(3u << (2u * pin))) | (GPIO_MODE_AF << (2u * pin));
        GPIO_OSPEEDR(GPIOB_BASE) |= 2u << (2u * pin);
    }
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~(3u << (2u * CAN_RX_PIN))) | (1u << (2u * CAN_RX_PIN));

    CAN_MCR = CAN_MCR_INRQ; /* out of sleep, into initialisation */
    if (board_wait(&CAN_MSR, CAN_MSR_INAK, CAN_MSR_INAK, BOARD_WAIT_POLLS) == 0) {
        err |= BOARD_E_CAN;
    }
    CAN_MCR = CAN_MCR_INRQ | CAN_MCR_ABOM | CAN_MCR_TXFP;
    CAN_BTR = DDMR_BXCAN_42MHZ_BTR;

    CAN_FMR |= CAN_FMR_FINIT;
    CAN_FA1R &= ~7u;
    CAN_FS1R &= ~7u; /* banks 0, 1, 2: 16-bit scale */
    CAN_FM1R |= 7u;  /* identifier list */
    CAN_FFA1R &= ~7u; /* FIFO 0 */
    CAN_FR1(0u) = (uint32_t)list_entry(node_id, DDMR_CMD_DRIVE_STATUS) |
                  ((uint32_t)list_entry(node_id, DDMR_CMD_DRIVE_DIAGNOSTICS) << 16);
    CAN_FR2(0u) = (uint32_t)list_entry(node_id, DDMR_CMD_DRIVE_SESSION) |
                  ((uint32_t)list_entry(node_id, DDMR_CMD_DRIVE_IDENTITY) << 16);
    CAN_FR1(1u) = (uint32_t)list_entry(node_id, DDMR_CMD_DRIVE_CONSTANTS) |
                  ((uint32_t)list_entry(node_id, DDMR_CMD_ENCODER_FEEDBACK) << 16);
    CAN_FR2(1u) = (uint32_t)list_entry(node_id, DDMR_CMD_HOST_SESSION) |
                  ((uint32_t)list_entry(node_id, DDMR_CMD_PARAM_REQUEST) << 16); /* the host link */
    ref_ids = (uint32_t)list_entry(node_id, DDMR_CMD_REF_SAMPLE) |
              ((uint32_t)list_entry(node_id, DDMR_CMD_VELOCITY_SETPOINT) << 16); /* its reference stream */
    CAN_FR1(2u) = ref_ids;
    CAN_FR2(2u) = ref_ids; /* a list bank has four entries: the two again */
    CAN_FA1R |= 7u;
    CAN_FMR &= ~CAN_FMR_FINIT;

    CAN_IER = CAN_IER_FMPIE0 | CAN_IER_TMEIE;
    CAN_MCR &= ~CAN_MCR_INRQ; /* joins the bus after 11 recessive bits */
    if (board_wait(&CAN_MSR, CAN_MSR_INAK, 0u, BOARD_WAIT_POLLS) == 0) {
        err |= BOARD_E_CAN;
    }
    return err;
}

int32_t board_can_send(const board_frame_t *frame_p)
{
    uint32_t head = txq_head;

    if ((CAN_ESR & CAN_ESR_BOFF) != 0u) {
        return BOARD_SEND_BUS_OFF;
    }
    if ((uint32_t)(head - txq_tail) >= TXQ) {
        return BOARD_SEND_FAILED;
    }
    txq[head & (TXQ - 1u)] = *frame_p;
    BOARD_BARRIER();
    txq_head = head + 1u;
    NVIC_ISPR(IRQ_CAN1_TX / 32u) = 1u << (IRQ_CAN1_TX % 32u);
    return BOARD_SEND_OK;
}

void board_can_flush(void)
{
    txq_flush = 1u;
    NVIC_ISPR(IRQ_CAN1_TX / 32u) = 1u << (IRQ_CAN1_TX % 32u);
}

uint8_t board_can_status(uint8_t *tec_p, uint8_t *rec_p)
{
    uint32_t esr = CAN_ESR;

    *tec_p = (uint8_t)(esr >> CAN_ESR_TEC_SHIFT);
    *rec_p = (uint8_t)(esr >> CAN_ESR_REC_SHIFT);
    if ((esr & CAN_ESR_BOFF) != 0u) {
        return (uint8_t)BOARD_CAN_BUS_OFF;
    }
    return (esr & CAN_ESR_EPVF) != 0u ? (uint8_t)BOARD_CAN_ERROR_PASSIVE : (uint8_t)BOARD_CAN_ERROR_ACTIVE;
}

static uint32_t le32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void put_le32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

void CAN1_TX_IRQHandler(void)
{
    uint32_t tail = txq_tail;

    CAN_TSR = CAN_TSR_RQCP_ALL; /* acknowledge completed requests (rc_w1) */
    if (txq_flush != 0u) {
        txq_flush = 0u;
        CAN_TSR = CAN_TSR_ABRQ_ALL;
        tail = txq_head;
        txq_tail = tail;
        return;
    }
    while (tail != txq_head) {
        uint32_t tsr = CAN_TSR;
        uint32_t mb;
        const board_frame_t *f_p;

        if ((tsr & (7u << CAN_TSR_TME_SHIFT)) == 0u) {
            break; /* no mailbox empty: TMEIE brings us back */
        }
        mb = (tsr >> CAN_TSR_CODE_SHIFT) & 3u;
        BOARD_BARRIER();
        f_p = &txq[tail & (TXQ - 1u)];
        CAN_TDTR(mb) = f_p->dlc;
        CAN_TDLR(mb) = le32(&f_p->data[0]);
        CAN_TDHR(mb) = le32(&f_p->data[4]);
        CAN_TIR(mb) = ((uint32_t)f_p->id << CAN_ID_STD_SHIFT) | CAN_TIR_TXRQ;
        BOARD_BARRIER();
        tail = tail + 1u;
        txq_tail = tail;
    }
}

void CAN1_RX0_IRQHandler(void)
{
    while ((CAN_RF0R & CAN_RF0R_FMP0_MASK) != 0u) {
        board_frame_t f;
        uint32_t rir = CAN_RI0R;

        f.flags = 0u;
        if ((rir & CAN_RIR_IDE) != 0u) {
            f.flags |= BOARD_FRAME_EXT;
        }
        if ((rir & CAN_RIR_RTR) != 0u) {
            f.flags |= BOARD_FRAME_RTR;
        }
        f.id = (uint16_t)((rir >> CAN_ID_STD_SHIFT) & 0x7FFu);
        f.dlc = (uint8_t)(CAN_RDT0R & 0xFu);
        put_le32(&f.data[0], CAN_RDL0R);
        put_le32(&f.data[4], CAN_RDH0R);
        CAN_RF0R = CAN_RF0R_RFOM0;
        ctrl_app_can_rx(&f);
    }
    if ((CAN_RF0R & CAN_RF0R_FOVR0) != 0u) {
        rx_overruns = rx_overruns + 1u;
        CAN_RF0R = CAN_RF0R_FOVR0;
    }
}

void board_can_stop(void)
{
    CAN_IER = 0u;
    CAN_TSR = CAN_TSR_ABRQ_ALL;
    CAN_MCR |= CAN_MCR_INRQ;
}

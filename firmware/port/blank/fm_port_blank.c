/* Blank port of the controller firmware: the integrator's starting point. It compiles as
 * is; fill in the three board functions and call fm_port_tick() from the inner-rate timer
 * interrupt (1 kHz with the paper's rates). Replace FM_CONFIG_PAPER by the configuration
 * generated for the robot (firmware.cgen.render_config_c). */
#include "fm_controller.h"

/* Board: latch both encoder counters (uint24, as the CAN EncoderFeedback carries them). */
static void board_read_counts(uint32_t *enc_r, uint32_t *enc_l)
{
    *enc_r = 0u;
    *enc_l = 0u;
}

/* Board: the planner's reference sample at this tick (read on outer ticks only). */
static void board_reference(fm_ref_t *ref)
{
    ref->x_r = 0;
    ref->y_r = 0;
    ref->th_r = 0u;
    ref->v_r = 0;
    ref->w_r = 0;
}

/* Board: apply the wheel voltages (Q10.21 [V], already within +/- supply) to the bridge
 * (or send them as a DriveCommand in millivolts: fm_volt_q21_to_mv). */
static void board_apply(int32_t u_r_q21, int32_t u_l_q21, fm_status_t status)
{
    (void)u_r_q21;
    (void)u_l_q21;
    (void)status;
}

static fm_state_t fm_port_state;

/* Once at start-up, with the robot's configuration and start pose. Returns
 * fm_config_check's verdict: anything but FM_CFG_OK means the controller will only put
 * out 0 V (FM_BAD_CONFIG) until a valid configuration is bound; report the code. */
fm_cfg_err_t fm_port_start(const fm_config_t *cfg, int32_t x0_q20, int32_t y0_q20, int64_t th0_frac48,
                           int32_t th0_turns);
fm_cfg_err_t fm_port_start(const fm_config_t *cfg, int32_t x0_q20, int32_t y0_q20, int64_t th0_frac48,
                           int32_t th0_turns)
{
    uint32_t er;
    uint32_t el;
    fm_cfg_err_t err = fm_init(&fm_port_state, cfg);
    board_read_counts(&er, &el);
    fm_reset(&fm_port_state, x0_q20, y0_q20, th0_frac48, th0_turns, er, el);
    return err;
}

/* Every inner tick (timer interrupt). */
void fm_port_tick(void);
void fm_port_tick(void)
{
    uint32_t er;
    uint32_t el;
    fm_ref_t ref;
    fm_status_t status;
    board_read_counts(&er, &el);
    board_reference(&ref);
    status = fm_tick(&fm_port_state, er, el, &ref);
    board_apply(fm_port_state.u_r, fm_port_state.u_l, status);
}

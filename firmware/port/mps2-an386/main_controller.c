/* The controller image for mps2-an386: what a board runs, with the board's I/O replaced by
 * memory words (fm_hw_*), so its size is the firmware's. Runs 1000 ticks and exits (under
 * QEMU); a board loops forever on its tick interrupt. The configuration is the generated
 * fm_config_paper.c (the paper's parameters). */
#include "fm_controller.h"
#include "semihost.h"

extern const fm_config_t FM_CONFIG_PAPER;

volatile uint32_t fm_hw_enc[2];    /* encoder counts, as a capture peripheral would hold them */
volatile int32_t fm_hw_ref[5];     /* reference sample: x_r, y_r, th_r, v_r, w_r */
volatile int32_t fm_hw_u[2];       /* wheel voltages to the PWM stage, Q10.21 [V] */
volatile uint32_t fm_hw_status;

static fm_state_t st;

int main(void)
{
    uint32_t k;
    fm_init(&st, &FM_CONFIG_PAPER);
    fm_reset(&st, 0, 0, 0, 0, fm_hw_enc[0], fm_hw_enc[1]);
    for (k = 0u; k < 1000u; k++) {
        fm_ref_t ref;
        ref.x_r = fm_hw_ref[0];
        ref.y_r = fm_hw_ref[1];
        ref.th_r = (uint32_t)fm_hw_ref[2];
        ref.v_r = fm_hw_ref[3];
        ref.w_r = fm_hw_ref[4];
        fm_hw_status = (uint32_t)fm_tick(&st, fm_hw_enc[0], fm_hw_enc[1], &ref);
        fm_hw_u[0] = st.u_r;
        fm_hw_u[1] = st.u_l;
    }
    sh_write0("ok\n");
    return 0;
}

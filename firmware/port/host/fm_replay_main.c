/* Host trace runner: the controller driven by a text trace on stdin, one line per tick on
 * stdout. Built plain and with -fsanitize=undefined,address (the tests run both against
 * firmware_model). Input (whitespace-separated integers):
 *   FM_CONFIG_WORDS config words
 *   x0 y0 th0_frac48 th0_turns enc_r0 enc_l0
 *   n, then n ticks of: enc_r enc_l x_r y_r th_r v_r w_r
 * Output per tick: "u_r u_l status digest" (digest: FNV-1a 64 of the state words, hex). */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>

#include "fm_replay.h"

static int64_t read_i64(void)
{
    long long v;
    if (scanf("%lld", &v) != 1) {
        fprintf(stderr, "fm_replay: truncated input\n");
        exit(2);
    }
    return (int64_t)v;
}

int main(void)
{
    static fm_config_t cfg;
    static fm_state_t st;
    static int64_t words[FM_STATE_WORDS];
    int32_t cw[FM_CONFIG_WORDS];
    int64_t x0, y0, frac, turns, er0, el0, n, k;
    fm_cfg_err_t cfg_err;
    unsigned i;
    for (i = 0u; i < FM_CONFIG_WORDS; i++) {
        cw[i] = (int32_t)read_i64();
    }
    fm_config_from_words(&cfg, cw);
    cfg_err = fm_init(&st, &cfg);
    if (cfg_err != FM_CFG_OK) { /* replayed as the model does it: every tick FM_BAD_CONFIG, 0 V */
        fprintf(stderr, "fm_replay: configuration rejected (fm_config_check %d)\n", (int)cfg_err);
    }
    x0 = read_i64();
    y0 = read_i64();
    frac = read_i64();
    turns = read_i64();
    er0 = read_i64();
    el0 = read_i64();
    fm_reset(&st, (int32_t)x0, (int32_t)y0, frac, (int32_t)turns, (uint32_t)er0, (uint32_t)el0);
    n = read_i64();
    for (k = 0; k < n; k++) {
        fm_ref_t ref;
        uint32_t er = (uint32_t)read_i64();
        uint32_t el = (uint32_t)read_i64();
        fm_status_t status;
        ref.x_r = (int32_t)read_i64();
        ref.y_r = (int32_t)read_i64();
        ref.th_r = (uint32_t)read_i64();
        ref.v_r = (int32_t)read_i64();
        ref.w_r = (int32_t)read_i64();
        status = fm_tick(&st, er, el, &ref);
        fm_state_words(&st, words);
        printf("%" PRId32 " %" PRId32 " %d %016" PRIx64 "\n", st.u_r, st.u_l, (int)status,
               fm_words_digest(words, FM_STATE_WORDS));
    }
    return 0;
}

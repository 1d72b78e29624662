/* The recorded trace the replay harness runs (generated into the build directory by
 * firmware.cgen.render_trace_c: configuration, reset, per-tick counts, one
 * reference per outer tick, and the model's per-tick outputs and state digests). */
#ifndef FM_TRACE_H
#define FM_TRACE_H

#include <stdint.h>

#include "fm_replay.h"

extern const int32_t fm_trace_config[FM_CONFIG_WORDS];
extern const int32_t fm_trace_reset[5];   /* x0, y0, th0_turns, enc_r0, enc_l0 */
extern const int64_t fm_trace_th0_frac48;
extern const uint32_t fm_trace_n_ticks;
extern const uint32_t fm_trace_enc[][2];
extern const int32_t fm_trace_refs[][5];  /* x_r, y_r, th_r (as int32), v_r, w_r */
extern const int32_t fm_trace_expect_u[][2];
extern const uint8_t fm_trace_expect_status[];
extern const uint64_t fm_trace_expect_digest[];

#endif /* FM_TRACE_H */

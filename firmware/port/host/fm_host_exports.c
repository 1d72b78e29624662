/* Host-only exports of the static inline primitives of fm_qmath.h, so the tests can
 * differential-test each one against firmware_model.qmath through ctypes. Not part of the
 * firmware images (the MCU inlines them). */
#include "fm_controller.h"
#include "fm_qmath.h"

int32_t fmx_q32_sat(fm_diag_t *d, uint8_t sig, int64_t x);
int32_t fmx_q32_clamp(int64_t x, int32_t lim);
int64_t fmx_q_rshift_rnd(int64_t x, unsigned n);
int64_t fmx_q_mul_rnd(int32_t a, int32_t b, unsigned n);
int32_t fmx_q32_sat_add(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b);
int32_t fmx_q32_sat_sub(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b);
int32_t fmx_q32_sat_neg(int32_t x);
int32_t fmx_q32_sat_abs(int32_t x);
int32_t fmx_q_sgn(int32_t x);
int64_t fmx_q_scale_apply(int32_t x, int32_t mant, uint8_t lsh, uint8_t rsh);
int32_t fmx_s32_from_u32(uint32_t x);
int16_t fmx_volt_q21_to_mv(int32_t u_q21);

int32_t fmx_q32_sat(fm_diag_t *d, uint8_t sig, int64_t x) { return q32_sat(d, sig, x); }
int32_t fmx_q32_clamp(int64_t x, int32_t lim) { return q32_clamp(x, lim); }
int64_t fmx_q_rshift_rnd(int64_t x, unsigned n) { return q_rshift_rnd(x, n); }
int64_t fmx_q_mul_rnd(int32_t a, int32_t b, unsigned n) { return q_mul_rnd(a, b, n); }
int32_t fmx_q32_sat_add(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b) { return q32_sat_add(d, sig, a, b); }
int32_t fmx_q32_sat_sub(fm_diag_t *d, uint8_t sig, int32_t a, int32_t b) { return q32_sat_sub(d, sig, a, b); }
int32_t fmx_q32_sat_neg(int32_t x) { return q32_sat_neg(x); }
int32_t fmx_q32_sat_abs(int32_t x) { return q32_sat_abs(x); }
int32_t fmx_q_sgn(int32_t x) { return q_sgn(x); }
int32_t fmx_s32_from_u32(uint32_t x) { return s32_from_u32(x); }

int64_t fmx_q_scale_apply(int32_t x, int32_t mant, uint8_t lsh, uint8_t rsh)
{
    fm_scale_t k;
    k.mant = mant;
    k.lsh = lsh;
    k.rsh = rsh;
    return q_scale_apply(x, k);
}

int16_t fmx_volt_q21_to_mv(int32_t u_q21)
{
    return fm_volt_q21_to_mv(u_q21);
}

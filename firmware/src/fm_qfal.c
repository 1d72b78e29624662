/* fal(e, 0.25, delta) (see fm_qfal.h). */
#include "fm_qfal.h"

#include "fm_qsqrt.h"

int32_t q29_fal_q24(int32_t e, int32_t delta, fm_scale_t dinv)
{
    int32_t m = q32_sat_abs(e);
    int32_t r;
    if (m <= delta) {
        return (int32_t)q_rshift_rnd((int64_t)e * dinv.mant, dinv.rsh);
    }
    r = (int32_t)q29_root4_q24((uint32_t)m);
    return e < 0 ? -r : r;
}

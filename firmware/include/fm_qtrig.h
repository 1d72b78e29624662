/* fm_qtrig.h: sin/cos of a binary angle in Q1.30 (C twin of firmware_model/qtrig.py).
 *
 * Angles are uint32 binary angles (BAM32, 2^32 = one turn), so wrapping is unsigned
 * overflow (defined in C); a signed int32 BAM converted to uint32 is the same angle.
 * Between the 1025 nodes of the quarter-wave table FM_SIN_Q30 (fm_sin_table.c) the value is
 * a second-order Taylor step from the nearest node, intermediates in Q.40 (int64). */
#ifndef FM_QTRIG_H
#define FM_QTRIG_H

#include <stdint.h>

#define FM_BAM_QUARTER 0x40000000u /* pi/2 */
#define FM_PI_Q29 1686629713       /* round(pi 2^29) */
#define FM_SIN_NODES 1024          /* intervals per quarter wave */

/* round(sin(i (pi/2) / 1024) 2^30), i = 0..1024 (generated; fm_sin_table.c). */
extern const int32_t FM_SIN_Q30[FM_SIN_NODES + 1];

/* sin(a) in Q1.30, [-2^30, 2^30]; max error ~1 LSB; rounding half up; no saturation
 * needed (only values in [0, 2^30] are negated). */
int32_t q30_sin(uint32_t a);

/* cos(a) = sin(a + pi/2) in Q1.30 (the sum wraps as uint32). */
int32_t q30_cos(uint32_t a);

#endif /* FM_QTRIG_H */

/* string.h - the two <string.h> functions the exported protocol C (ddmr.c: memset) and GCC's
 * struct copies need, for a toolchain without a C library (Debian's gcc-arm-none-eabi
 * without newlib). Defined by ../../mps2-an386/mini_libc.c; a board with a C library drops
 * this directory from the include path. */
#ifndef F405_MINI_STRING_H
#define F405_MINI_STRING_H

#include <stddef.h>

void *memset(void *dst, int c, size_t n);
void *memcpy(void *dst, const void *src, size_t n);

#endif /* F405_MINI_STRING_H */

/* The two <string.h> functions GCC may emit calls to in a freestanding build (struct
 * initialisation and copies), for a toolchain without a C library (Debian's
 * gcc-arm-none-eabi without newlib). The firmware itself calls neither. A board's own C
 * library replaces this file. */
#include <stddef.h>

void *memset(void *dst, int c, size_t n);
void *memcpy(void *dst, const void *src, size_t n);

void *memset(void *dst, int c, size_t n)
{
    unsigned char *d = dst;
    while (n-- != 0u) {
        *d++ = (unsigned char)c;
    }
    return dst;
}

void *memcpy(void *dst, const void *src, size_t n)
{
    unsigned char *d = dst;
    const unsigned char *s = src;
    while (n-- != 0u) {
        *d++ = *s++;
    }
    return dst;
}

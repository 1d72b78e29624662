/* Arm semihosting calls (see semihost.h). */
#include "semihost.h"

#define SYS_WRITE0 0x04u
#define SYS_EXIT_EXTENDED 0x20u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

static uint32_t sh_call(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void sh_write0(const char *s)
{
    (void)sh_call(SYS_WRITE0, s);
}

void sh_write_u32(uint32_t v)
{
    char buf[11];
    unsigned i = sizeof buf - 1u;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + (char)(v % 10u));
        v /= 10u;
    } while (v != 0u && i > 0u);
    sh_write0(&buf[i]);
}

void sh_write_hex64(uint64_t v)
{
    static const char digits[] = "0123456789abcdef";
    char buf[17];
    unsigned i;
    for (i = 0u; i < 16u; i++) {
        buf[15u - i] = digits[(v >> (4u * i)) & 0xFu];
    }
    buf[16] = '\0';
    sh_write0(buf);
}

void sh_exit(int status)
{
    uint32_t block[2];
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)status;
    (void)sh_call(SYS_EXIT_EXTENDED, block);
    for (;;) {
    }
}

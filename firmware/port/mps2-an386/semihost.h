/* Arm semihosting (the debugger/QEMU services a BKPT 0xAB): print and exit. Test harness
 * only; the controller firmware itself never calls it. */
#ifndef FM_SEMIHOST_H
#define FM_SEMIHOST_H

#include <stdint.h>

void sh_write0(const char *s);            /* SYS_WRITE0: a NUL-terminated string */
void sh_write_u32(uint32_t v);             /* decimal */
void sh_write_hex64(uint64_t v);           /* 16 hex digits */
__attribute__((noreturn)) void sh_exit(int status); /* SYS_EXIT_EXTENDED */

#endif /* FM_SEMIHOST_H */

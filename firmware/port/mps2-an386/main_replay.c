/* Replay harness for QEMU mps2-an386: runs the controller over a recorded trace and
 * compares every tick's outputs, status and state digest with the model's (compiled into
 * the image). Prints "ticks N mismatches M" through semihosting; exit status 0 when
 * bit-exact; "stack N" is the deepest stack use below main's frame (painted region).
 * fm_bench_begin/end bracket each tick so an instruction trace of QEMU
 * (-d exec) can count the instructions of one tick. */
#include <stdint.h>

#include "fm_trace.h"
#include "semihost.h"

void fm_bench_begin(void);
void fm_bench_end(void);

__attribute__((noinline)) void fm_bench_begin(void)
{
    __asm__ volatile("nop");
}

__attribute__((noinline)) void fm_bench_end(void)
{
    __asm__ volatile("nop\n\tnop");
}

static fm_config_t cfg;
static fm_state_t st;
static int64_t words[FM_STATE_WORDS];

#define STACK_PAINT_BYTES 4096u
#define STACK_PAINT 0xA5A5A5A5u

/* The stack pointer of the caller's frame (an address, read with MOV). */
static inline uintptr_t stack_pointer(void)
{
    uintptr_t sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

/* Paint STACK_PAINT_BYTES of unused stack below sp (the 64 bytes under it are left to
 * this call), so that the deepest stack use of the ticks can be read back afterwards. */
__attribute__((noinline)) static void stack_paint(uintptr_t sp)
{
    uintptr_t a;
    for (a = sp - STACK_PAINT_BYTES; a < sp - 64u; a += 4u) {
        *(volatile uint32_t *)a = STACK_PAINT;
    }
}

/* Bytes below sp that were written since stack_paint(sp). */
static uint32_t stack_used(uintptr_t sp)
{
    uintptr_t a = sp - STACK_PAINT_BYTES;
    while (a < sp - 64u && *(const volatile uint32_t *)a == STACK_PAINT) {
        a += 4u;
    }
    return (uint32_t)(sp - a);
}

int main(void)
{
    uint32_t k;
    uint32_t j = 0u;
    uint32_t mismatches = 0u;
    uint32_t first = 0u;
    uintptr_t sp0 = stack_pointer();
    stack_paint(sp0);
    fm_config_from_words(&cfg, fm_trace_config);
    fm_init(&st, &cfg);
    fm_reset(&st, fm_trace_reset[0], fm_trace_reset[1], fm_trace_th0_frac48, fm_trace_reset[2],
             (uint32_t)fm_trace_reset[3], (uint32_t)fm_trace_reset[4]);
    fm_bench_begin(); /* calibration: an empty measured region */
    fm_bench_end();
    for (k = 0u; k < fm_trace_n_ticks; k++) {
        fm_ref_t ref;
        bool due = fm_outer_due(&st);
        fm_status_t status;
        ref.x_r = fm_trace_refs[j][0];
        ref.y_r = fm_trace_refs[j][1];
        ref.th_r = (uint32_t)fm_trace_refs[j][2];
        ref.v_r = fm_trace_refs[j][3];
        ref.w_r = fm_trace_refs[j][4];
        fm_bench_begin();
        status = fm_tick(&st, fm_trace_enc[k][0], fm_trace_enc[k][1], &ref);
        fm_bench_end();
        if (due) {
            j++;
        }
        fm_state_words(&st, words);
        if (st.u_r != fm_trace_expect_u[k][0] || st.u_l != fm_trace_expect_u[k][1]
            || (uint8_t)status != fm_trace_expect_status[k]
            || fm_words_digest(words, FM_STATE_WORDS) != fm_trace_expect_digest[k]) {
            if (mismatches == 0u) {
                first = k;
            }
            mismatches++;
        }
    }
    sh_write0("ticks ");
    sh_write_u32(fm_trace_n_ticks);
    sh_write0(" mismatches ");
    sh_write_u32(mismatches);
    if (mismatches != 0u) {
        sh_write0(" first ");
        sh_write_u32(first);
    }
    sh_write0(" stack ");
    sh_write_u32(stack_used(sp0));
    sh_write0(" digest ");
    sh_write_hex64(fm_words_digest(words, FM_STATE_WORDS));
    sh_write0("\n");
    return mismatches == 0u ? 0 : 1;
}

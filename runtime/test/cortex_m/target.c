/*
 * target.c - platform.h for QEMU's mps2-an386 board (Cortex-M4F): output and exit over Arm
 * semihosting (BKPT 0xAB; QEMU: -semihosting-config enable=on,target=native), the instruction
 * count of one rd_step from SysTick under QEMU's -icount, and its stack use by painting.
 *
 * Instruction count. QEMU is not cycle-accurate: it does not model pipeline, wait states or
 * multi-cycle instructions. With -icount shift=N its virtual clock advances exactly 2^N ns per
 * guest instruction, and SysTick (processor clock, 25 MHz on the MPS2: one count per 40 ns)
 * counts that virtual time. At N = 7 one instruction is 128 ns = 3.2 counts, so the count
 * difference of two reads, times 40/128, is within 0.32 of the number of instructions executed
 * between them: rounded, it is exact. FW_ICOUNT_SHIFT must match the -icount of the QEMU
 * command line (tests/test_cortex_m_qemu.py passes both). The two reads' own cost (calibrated
 * once, back to back) is subtracted; what remains is the number of instructions rd_step
 * executes, from its first to its return, as QEMU's own per-instruction trace counts them
 * (the test checks it). Shift 6 is too coarse (1.6 counts per instruction: the rounding errs
 * by one at times); shifts 7, 8 and 10 give the same figures.
 *
 * Stack. Before each step the 1 KB below the stack pointer is painted with a pattern; after it,
 * the lowest word that no longer holds the pattern gives the bytes the call wrote below the
 * caller's SP (the registers rd_step saves, its locals, and what its callees write; no
 * interrupt is enabled, so nothing else writes there).
 *
 * DWT. A Cortex-M4 has the DWT cycle counter (DWT_CYCCNT); QEMU 7.2 does not model the DWT
 * (its registers read as zero), so plat_init reports "dwt 0" and the figures come from SysTick.
 */
#include "platform.h"

#ifndef FW_ICOUNT_SHIFT
#define FW_ICOUNT_SHIFT 7
#endif
#define FW_NS_PER_INSN (1u << FW_ICOUNT_SHIFT)
#define FW_NS_PER_TICK 40u /* SysTick on the processor clock: MPS2 SYSCLK 25 MHz */

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define DEMCR (*(volatile uint32_t *)0xE000EDFCu)
#define DWT_CTRL (*(volatile uint32_t *)0xE0001000u)
#define DWT_CYCCNT (*(volatile uint32_t *)0xE0001004u)

#define PAINT_WORDS 256u /* 1 KB below the stack pointer */
#define PAINT 0xC5AC5AC5u

#define SYS_WRITE0 0x04u
#define SYS_EXIT_EXTENDED 0x20u
#define ADP_STOPPED_APPLICATION_EXIT 0x20026u

static uint32_t read_overhead_insns; /* two SysTick reads back to back */

static uint32_t semihost(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void plat_write(const char *s) { (void)semihost(SYS_WRITE0, s); }

void plat_exit(int status)
{
    /* SYS_EXIT_EXTENDED (semihosting v2): {reason, subcode}; QEMU exits with the subcode. */
    uint32_t block[2];
    block[0] = ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)status;
    (void)semihost(SYS_EXIT_EXTENDED, block);
    for (;;) {
    }
}

int plat_measures(void) { return 1; }

static uint32_t elapsed_ticks(uint32_t t0, uint32_t t1) { return (t0 - t1) & 0xFFFFFFu; } /* counts down */

static uint32_t ticks_to_insns(uint32_t ticks)
{
    return (ticks * FW_NS_PER_TICK + FW_NS_PER_INSN / 2u) / FW_NS_PER_INSN;
}

static void put_u32(char *p, uint32_t v)
{
    static const char hex[] = "0123456789abcdef";
    unsigned int i;
    for (i = 0u; i < 8u; ++i) {
        p[i] = hex[(v >> (28u - 4u * i)) & 0xFu];
    }
}

void plat_init(void)
{
    char line[] = "dwt 0 cyccnt 00000000 00000000\n";
    uint32_t c0, c1, t0, t1;
    /* SysTick free-running on the processor clock, 24 bits, no interrupt. */
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* ENABLE | CLKSOURCE */
    t0 = SYST_CVR;
    t1 = SYST_CVR;
    read_overhead_insns = ticks_to_insns(elapsed_ticks(t0, t1));
    /* Probe the DWT cycle counter: TRCENA, CYCCNTENA, then does it count? */
    DEMCR |= 1u << 24;
    DWT_CYCCNT = 0u;
    DWT_CTRL |= 1u;
    c0 = DWT_CYCCNT;
    __asm__ volatile("nop\n\tnop\n\tnop\n\tnop" ::: "memory");
    c1 = DWT_CYCCNT;
    line[4] = c1 != c0 ? '1' : '0';
    put_u32(line + 13, c0);
    put_u32(line + 22, c1);
    plat_write(line);
}

rd_status plat_step(rd_state *st, rd_real_t a_y, rd_real_t phi, rd_output *out, plat_measure *m)
{
    volatile uint32_t *sp;
    volatile uint32_t *p;
    uint32_t t0, t1, insns;
    rd_status s;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (p = sp - PAINT_WORDS; p < sp; ++p) {
        *p = PAINT;
    }
    t0 = SYST_CVR;
    s = rd_step(st, a_y, phi, out);
    t1 = SYST_CVR;
    insns = ticks_to_insns(elapsed_ticks(t0, t1));
    for (p = sp - PAINT_WORDS; p < sp && *p == PAINT; ++p) {
    }
    m->insns = insns > read_overhead_insns ? insns - read_overhead_insns : 0u;
    m->stack_bytes = (uint32_t)(sp - p) * 4u; /* PAINT_WORDS * 4: the painted kilobyte was all used */
    return s;
}

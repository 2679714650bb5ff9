/*
 * platform.h - what main.c needs from the machine it runs on: text output, exit with a status,
 * and one measured rd_step. target.c implements it for QEMU's mps2-an386 (Cortex-M4F,
 * semihosting, SysTick, stack painting); host.c for the host (stdio, no measurement).
 */
#ifndef CORTEX_M_PLATFORM_H
#define CORTEX_M_PLATFORM_H

#include <stdint.h>

#include "rolldesign_runtime.h"

/* What one measured step cost (0 where the platform does not measure). */
typedef struct plat_measure {
    uint32_t insns;       /* instructions rd_step executed, its first to its return */
    uint32_t stack_bytes; /* stack below the caller's stack pointer that the call wrote */
} plat_measure;

void plat_init(void);
void plat_write(const char *s); /* a NUL-terminated string to the test's stdout */
#if defined(__GNUC__)
__attribute__((noreturn))
#endif
void plat_exit(int status);
int plat_measures(void); /* 1 when plat_step fills plat_measure */
rd_status plat_step(rd_state *st, rd_real_t a_y, rd_real_t phi, rd_output *out, plat_measure *m);

#endif /* CORTEX_M_PLATFORM_H */

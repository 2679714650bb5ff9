/*
 * host.c - platform.h on the host: stdout, exit, and rd_step without measurement. Built with
 * main.c and the same runtime sources, it gives the reference output the emulated Cortex-M4F
 * must reproduce line for line.
 */
#include <stdio.h>
#include <stdlib.h>

#include "platform.h"

void plat_init(void) {}

void plat_write(const char *s) { (void)fputs(s, stdout); }

void plat_exit(int status)
{
    (void)fflush(stdout);
    exit(status);
}

int plat_measures(void) { return 0; }

rd_status plat_step(rd_state *st, rd_real_t a_y, rd_real_t phi, rd_output *out, plat_measure *m)
{
    m->insns = 0u;
    m->stack_bytes = 0u;
    return rd_step(st, a_y, phi, out);
}

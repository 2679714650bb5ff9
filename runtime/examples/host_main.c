/*
 * host_main.c - runs the example controller on the host: reads "a_y phi" pairs (m/s^2, rad),
 * one sample per line, from stdin and prints "selected cg_height_m brake_force_n faults" per
 * sample (%.9g: exact for float; faults: the ticks that faulted so far). The tests feed it a
 * simulated elk test (with spikes) and compare with Python.
 */
/* A host program: stdio is its interface (MISRA C:2012 rule 21.6, deviation RD-D6). */
/* cppcheck-suppress misra-c2012-21.6 ; deviation RD-D6 (docs/misra.md): host test program */
#include <stdio.h>

#include "rollover_controller.h"

int main(void)
{
    double ay = 0.0;
    double phi = 0.0;
    int status = 0;
    if (rollover_init() != 0) {
        (void)fprintf(stderr, "rollover_init failed\n");
        status = 1;
    } else {
        while (scanf("%lf %lf", &ay, &phi) == 2) {
            unsigned int sel = 0u;
            rd_real_t h = (rd_real_t)0;
            rd_real_t u = rollover_tick((rd_real_t)ay, (rd_real_t)phi, &sel, &h);
            (void)printf("%u %.9g %.9g %lu\n", sel, (double)h, (double)u, rollover_faults());
        }
    }
    return status;
}

/*
 * two_vehicles.c - two generated headers (different prefixes) and the runtime linked once in
 * one image: a firmware that serves two vehicle variants, or a tractor and a trailer. Each
 * vehicle has its own const config (flash) and its own state (RAM); the runtime has none.
 *
 * Reads "a_y_1 phi_1 a_y_2 phi_2" per line from stdin, prints "sel_1 u_1 sel_2 u_2" (%.9g).
 * A sample rd_step rejects (not finite, or outside the header's plausible range) gives that
 * vehicle's safe output, u = 0, which is printed as it is; any other error stops the program.
 * Build: cc -I<runtime> -I<gen>/mmst_table2 -I<gen>/lmi_bus two_vehicles.c rolldesign_runtime.c \
 *            <gen>/mmst_table2/mmst_table2.c <gen>/lmi_bus/lmi_bus.c    (the tables: split layout)
 */
/* A host program: stdio is its interface (MISRA C:2012 rule 21.6, deviation RD-D6). */
/* cppcheck-suppress misra-c2012-21.6 ; deviation RD-D6 (docs/misra.md): host test program */
#include <stdio.h>

#include "lmi_bus.h"
#include "mmst_table2.h"
#include "rolldesign_runtime.h"

/* cppcheck-suppress misra-c2012-2.5 ; deviation RD-D5 (docs/misra.md): used by rolldesign_check.h */
#define RD_CHECK_PREFIX MMST_TABLE2
#include "rolldesign_check.h"
#define RD_CHECK_PREFIX LMI_BUS
#include "rolldesign_check.h"

/* RD_OK, or a rejected sensor sample (its output is the safe one: u = 0). */
static int sample_ok(rd_status s)
{
    return (s == RD_OK) || (s == RD_ERR_INPUT) || (s == RD_ERR_IMPLAUSIBLE);
}

int main(void)
{
    /* The configs (flash) and states (RAM) of the two vehicles, at block scope: only main uses
     * them (MISRA C:2012 rule 8.9). */
#if MMST_TABLE2_HAS_GAINS
    static const rd_config car = RD_CONFIG(mmst_table2, MMST_TABLE2);
#else
    static const rd_config car = RD_CONFIG_NO_GAINS(mmst_table2, MMST_TABLE2);
#endif
#if LMI_BUS_HAS_GAINS
    static const rd_config bus = RD_CONFIG(lmi_bus, LMI_BUS);
#else
    static const rd_config bus = RD_CONFIG_NO_GAINS(lmi_bus, LMI_BUS);
#endif
    static rd_state car_state;
    static rd_state bus_state;
    double a1 = 0.0;
    double p1 = 0.0;
    double a2 = 0.0;
    double p2 = 0.0;
    int status = 0;
    if ((rd_init(&car_state, &car) != RD_OK) || (rd_init(&bus_state, &bus) != RD_OK)) {
        (void)fprintf(stderr, "rd_init failed\n");
        status = 1;
    }
    while ((status == 0) && (scanf("%lf %lf %lf %lf", &a1, &p1, &a2, &p2) == 4)) {
        rd_output o1;
        rd_output o2;
        rd_status s1 = rd_step(&car_state, (rd_real_t)a1, (rd_real_t)p1, &o1);
        rd_status s2 = rd_step(&bus_state, (rd_real_t)a2, (rd_real_t)p2, &o2);
        if (!sample_ok(s1) || !sample_ok(s2)) {
            (void)fprintf(stderr, "rd_step failed\n");
            status = 1;
        } else {
            (void)printf("%u %.9g %u %.9g\n", o1.selected, (double)o1.brake_force_n, o2.selected,
                         (double)o2.brake_force_n);
        }
    }
    return status;
}

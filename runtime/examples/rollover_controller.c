/*
 * rollover_controller.c - integrating a generated header with the rolldesign runtime.
 *
 * This unit builds the const config (flash) and owns the state (RAM). The tables are defined
 * once, in the generated mmst_table2.c (output.c_layout: split, the default): link it too. (With
 * c_layout: header_only they are `static const` in the header: include it in this unit only.)
 */
#include "rollover_controller.h"

#include "mmst_table2.h" /* generated: rolldesign synth specs/mmst_table2.yaml */

/* Stop the build with a readable message if the header does not fit this runtime. */
/* cppcheck-suppress misra-c2012-2.5 ; deviation RD-D5 (docs/misra.md): used by rolldesign_check.h */
#define RD_CHECK_PREFIX MMST_TABLE2
#include "rolldesign_check.h"

#if !MMST_TABLE2_HAS_GAINS
#error "this example needs the proportional gains: the spec must have a design: section"
#endif

static const rd_config car_config = RD_CONFIG(mmst_table2, MMST_TABLE2);
static rd_state car_state;      /* the mutable data: owned here, not by the runtime */
static unsigned long car_faults; /* ticks whose rd_step did not return RD_OK */

int rollover_init(void)
{
    car_faults = 0UL;
    return (int)rd_init(&car_state, &car_config);
}

rd_real_t rollover_tick(rd_real_t a_y_mps2, rd_real_t roll_rad, unsigned int *selected,
                        rd_real_t *cg_height_m)
{
    rd_output out;
    rd_real_t u = (rd_real_t)0;
    rd_status s = rd_step(&car_state, a_y_mps2, roll_rad, &out);
    if (s == RD_OK) {
        u = out.brake_force_n;
    } else {
        /* RD_ERR_INPUT / RD_ERR_IMPLAUSIBLE: a sensor value that is not finite or out of its
         * plausible range; the estimator skipped it (car_state.rejected counts them).
         * RD_ERR_STATE / RD_ERR_NULL: rollover_init did not succeed. Either way: no braking
         * (rd_step wrote a safe output too). A real integration raises a diagnostic here and
         * decides, from the fault count, when to switch the function off. */
        ++car_faults;
    }
    if (selected != NULL) {
        *selected = out.selected;
    }
    if (cg_height_m != NULL) {
        *cg_height_m = out.cg_height_m;
    }
    return u;
}

unsigned long rollover_faults(void)
{
    return car_faults;
}

rd_real_t rollover_sample_time_s(void)
{
    return car_config.sample_time_s; /* MMST_TABLE2_SAMPLE_TIME_S */
}

/*
 * rollover_controller.c - integrating a generated header with the rolldesign runtime.
 *
 * The generated header holds `static const` tables: include it in exactly one translation unit
 * (this one), which builds the const config (flash) and owns the state (RAM).
 */
#include "rollover_controller.h"

#include "mmst_table2.h" /* generated: rolldesign synth specs/mmst_table2.yaml */

/* Stop the build with a readable message if the header does not fit this runtime. */
#define RD_CHECK_PREFIX MMST_TABLE2
#include "rolldesign_check.h"

#if !MMST_TABLE2_HAS_GAINS
#error "this example needs the proportional gains: the spec must have a design: section"
#endif

static const rd_config car_config = RD_CONFIG(mmst_table2, MMST_TABLE2);
static rd_state car_state; /* the only mutable data: owned here, not by the runtime */

int rollover_init(void)
{
    return (int)rd_init(&car_state, &car_config);
}

rd_real_t rollover_tick(rd_real_t a_y_mps2, rd_real_t roll_rad, unsigned int *selected,
                        rd_real_t *cg_height_m)
{
    rd_output out;
    if (rd_step(&car_state, a_y_mps2, roll_rad, &out) != RD_OK) {
        /* A non-finite sensor value: the state was not touched and out.brake_force_n is 0.
         * A real integration would also count the fault and raise a diagnostic here. */
    }
    if (selected != NULL) {
        *selected = out.selected;
    }
    if (cg_height_m != NULL) {
        *cg_height_m = out.cg_height_m;
    }
    return out.brake_force_n;
}

rd_real_t rollover_sample_time_s(void)
{
    return MMST_TABLE2_SAMPLE_TIME_S;
}

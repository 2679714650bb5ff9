/*
 * rollover_controller.h - the firmware-side module of the minimal example: one vehicle
 * (the generated mmst_table2.h), the rolldesign runtime, and a 1 kHz tick.
 */
#ifndef ROLLOVER_CONTROLLER_H
#define ROLLOVER_CONTROLLER_H

#include "rolldesign_runtime.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Reset the estimator to straight driving. 0 on success, else the rd_status of rd_init. */
int rollover_init(void);

/* One control period (MMST_TABLE2_SAMPLE_TIME_S): sensors in, brake force out (N, > 0 brakes
 * the right wheels; 0 on every fault: a non-finite or implausible sensor value, or no
 * successful rollover_init). *selected receives the bank model in force, *cg_height_m its CG
 * height. */
rd_real_t rollover_tick(rd_real_t a_y_mps2, rd_real_t roll_rad, unsigned int *selected,
                        rd_real_t *cg_height_m);

/* Ticks that faulted since rollover_init (for a diagnostic). */
unsigned long rollover_faults(void);

/* The sample time the tick must be called at, s. */
rd_real_t rollover_sample_time_s(void);

#ifdef __cplusplus
}
#endif

#endif /* ROLLOVER_CONTROLLER_H */

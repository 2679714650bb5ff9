/*
 * firmware_main.c - a bare-metal main for a Cortex-M4, to show the footprint of a complete
 * image (runtime + one vehicle + this loop), linked with newlib's nosys stubs in the tests.
 * The "sensors" and the "actuator" are volatile words standing in for the ADC/CAN drivers;
 * a real firmware runs rollover_tick from a 1 kHz timer interrupt instead of polling.
 */
#include "rollover_controller.h"

/* The driver stand-ins: what the ADC/CAN drivers write and the brake pressure controller reads
 * (volatile: the hardware, not this loop, is the other side). */
typedef struct firmware_io {
    float sensor_a_y_mps2;
    float sensor_roll_rad;
    unsigned int sensor_tick;       /* incremented by the 1 kHz timer */
    float actuator_brake_force_n;   /* > 0: brake the right wheels */
    unsigned int estimator_model;
} firmware_io;

int main(void)
{
    static volatile firmware_io io; /* at block scope: only main uses it (MISRA C:2012 rule 8.9) */
    unsigned int last = 0u;
    if (rollover_init() != 0) {
        for (;;) {
        }
    }
    for (;;) {
        if (io.sensor_tick != last) {
            unsigned int sel = 0u;
            last = io.sensor_tick;
            io.actuator_brake_force_n =
                (float)rollover_tick((rd_real_t)io.sensor_a_y_mps2, (rd_real_t)io.sensor_roll_rad, &sel, NULL);
            io.estimator_model = sel;
        }
    }
}

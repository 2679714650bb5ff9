/*
 * firmware_main.c - a bare-metal main for a Cortex-M4, to show the footprint of a complete
 * image (runtime + one vehicle + this loop), linked with newlib's nosys stubs in the tests.
 * The "sensors" and the "actuator" are volatile words standing in for the ADC/CAN drivers;
 * a real firmware runs rollover_tick from a 1 kHz timer interrupt instead of polling.
 */
#include "rollover_controller.h"

volatile float sensor_a_y_mps2;
volatile float sensor_roll_rad;
volatile unsigned int sensor_tick;       /* incremented by the 1 kHz timer */
volatile float actuator_brake_force_n;   /* > 0: brake the right wheels */
volatile unsigned int estimator_model;

int main(void)
{
    unsigned int last = 0u;
    if (rollover_init() != 0) {
        for (;;) {
        }
    }
    for (;;) {
        if (sensor_tick != last) {
            unsigned int sel = 0u;
            last = sensor_tick;
            actuator_brake_force_n =
                (float)rollover_tick((rd_real_t)sensor_a_y_mps2, (rd_real_t)sensor_roll_rad, &sel, NULL);
            estimator_model = sel;
        }
    }
}

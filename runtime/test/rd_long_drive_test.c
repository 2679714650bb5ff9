/*
 * rd_long_drive_test.c - the runtime over a whole day at the header's sample time (24 h at 1 kHz
 * is 86.4 million rd_step calls), in one process, to show that the accumulated costs stay finite
 * and bounded and keep resolving their increments, and that the selection still follows the car
 * when its true model changes late in the drive. Run by tests/test_runtime_safety.py, once with
 * a float build and once with a double build of the same drive; the test compares the two.
 *
 * The drive (seeded, the same for every build): the plant is a bank model in double precision
 * (DRIVE_PLANT_HEADER: plant_ad[2][4], plant_bd[2][2], the design's Ad and Bd of two grid
 * points), model A until DRIVE_CHANGE_S, model B after it (the car was loaded). The car drives
 * straight with sensor noise (uniform, 0.05 m/s^2 and 0.2 deg standard deviation) and steers a
 * sine maneuver (DRIVE_MANEUVER_MPS2, 0.5 Hz, two periods) every DRIVE_EVERY_1_S before the change
 * and every DRIVE_EVERY_2_S after it; every DRIVE_SPIKE_EVERY_S one sensor sample is absurd (the
 * issue's a_y of 3.2e3 m/s^2, a roll of 1e4 rad, 1e25, NaN, inf in turn), which the gate rejects.
 *
 * Build (the generated header of the spec, -lm for the maneuver's sine):
 *   cc -O2 -DRD_TEST_HEADER='"drive.h"' -DRD_TEST_P=drive -DRD_TEST_PU=DRIVE
 *      -DDRIVE_PLANT_HEADER='"drive_plant.h"' -I<runtime> -I<gen> rd_long_drive_test.c
 *      rolldesign_runtime.c -lm
 * Prints one "maneuver <t_s> <selected>" line per maneuver (the selection 0.5 s after its end)
 * and a summary of "key value" lines; exits 0 unless rd_init failed. MISRA C:2012
 * (docs/misra.md): clean but for stdio, which a host test reports through (rule 21.6, RD-D6).
 */
#include <math.h>
#include <stdint.h>
/* cppcheck-suppress misra-c2012-21.6 ; deviation RD-D6 (docs/misra.md): host test program */
#include <stdio.h>

#include RD_TEST_HEADER
#include "rolldesign_runtime.h"
#include DRIVE_PLANT_HEADER

#ifndef DRIVE_HOURS
#define DRIVE_HOURS 24.0
#endif
#ifndef DRIVE_CHANGE_S
#define DRIVE_CHANGE_S (23.0 * 3600.0)
#endif
#ifndef DRIVE_EVERY_1_S
#define DRIVE_EVERY_1_S 3600.0
#endif
#ifndef DRIVE_EVERY_2_S
#define DRIVE_EVERY_2_S 15.0
#endif
#ifndef DRIVE_MANEUVER_MPS2
#define DRIVE_MANEUVER_MPS2 6.0
#endif
#ifndef DRIVE_SPIKE_EVERY_S
#define DRIVE_SPIKE_EVERY_S 600.0
#endif
#define DRIVE_MANEUVER_S 4.0
#define DRIVE_CHECK_EVERY 1000u /* samples between two checks of every cost */

static const rd_config cfg = RD_CONFIG(RD_TEST_P, RD_TEST_PU);

/* The costs seen at the checks: their maxima, and the checks that failed. */
typedef struct drive_costs {
    uint64_t checks;
    uint64_t bad_checks;
    double max_cost_i;
    double max_cost_j;
    double max_cost_min;
} drive_costs;

/* xorshift64*: a uniform double in [-1, 1). */
static double uniform(void)
{
    static uint64_t rng_state = 0x9E3779B97F4A7C15u;
    uint64_t x = rng_state;
    uint64_t top;
    x ^= x >> 12;
    x ^= x << 25;
    x ^= x >> 27;
    rng_state = x;
    top = (x * 0x2545F4914F6CDD1Du) >> 11;
    return ((double)top * (2.0 / 9007199254740992.0)) - 1.0;
}

/* a_y of the maneuver at time s into it (0 outside). */
static double maneuver(double s)
{
    const double pi = 3.14159265358979323846;
    return ((s >= 0.0) && (s < DRIVE_MANEUVER_S)) ? (DRIVE_MANEUVER_MPS2 * sin(2.0 * pi * 0.5 * s)) : 0.0;
}

/* One check of every cost of st: finite (NaN fails the comparisons) and not negative, and
 * cost_min the smallest I. */
static void check_costs(const rd_state *st, drive_costs *c)
{
    unsigned int i;
    double lo = (double)st->cost_i[0];
    ++c->checks;
    for (i = 0u; i < cfg.n_models; ++i) {
        double ci = (double)st->cost_i[i];
        double cj = (double)st->cost_j[i];
        if (!((ci >= 0.0) && (ci <= 1e300)) || !((cj >= 0.0) && (cj <= 1e300))) {
            ++c->bad_checks;
        }
        c->max_cost_i = (ci > c->max_cost_i) ? ci : c->max_cost_i;
        c->max_cost_j = (cj > c->max_cost_j) ? cj : c->max_cost_j;
        lo = (ci < lo) ? ci : lo;
    }
    if (!(lo <= (double)st->cost_min) || !(lo >= (double)st->cost_min)) { /* lo != cost_min */
        ++c->bad_checks;
    }
    c->max_cost_min = (lo > c->max_cost_min) ? lo : c->max_cost_min;
}

/* The number of samples in t_s seconds at rate_hz, rounded. */
static uint64_t samples(double t_s, double rate_hz)
{
    double n = (t_s * rate_hz) + 0.5;
    return (uint64_t)n;
}

int main(void)
{
    static rd_state st;
    /* the nominal rate (the float header's 0.001f is 1.00000005e-3 s) */
    const double rate_hz = floor((1.0 / (double)cfg.sample_time_s) + 0.5);
    const double ts = 1.0 / rate_hz;
    const uint64_t n = samples(DRIVE_HOURS * 3600.0, rate_hz);
    const uint64_t n_change = samples(DRIVE_CHANGE_S, rate_hz);
    const uint64_t spike_every = samples(DRIVE_SPIKE_EVERY_S, rate_hz);
    const double sd_ay = 0.05 * 1.7320508075688772;       /* uniform: std = half-width / sqrt 3 */
    const double sd_phi = 0.2 * 0.017453292519943295 * 1.7320508075688772;
    volatile double zero = 0.0;
    double x[2] = {0.0, 0.0};
    double t_next = DRIVE_EVERY_1_S;
    double t_start = -1.0e9;
    uint64_t k;
    uint64_t spikes = 0u;
    uint64_t not_ok = 0u;
    uint64_t switches = 0u;
    drive_costs costs = {0u, 0u, 0.0, 0.0, 0.0};
    int recorded = 1;
    int status = 0;
    rd_output o;

    if (rd_init(&st, &cfg) != RD_OK) {
        (void)printf("rd_init failed\n");
        status = 1;
    }
    for (k = 0u; (status == 0) && (k < n); ++k) {
        const double t = (double)k * ts;
        const double *ad = plant_ad[0];
        const double *bd = plant_bd[0];
        double ay;
        double ay_m;
        double phi_m;
        double x0;
        rd_status s;
        if (k >= n_change) { /* the car was loaded */
            ad = plant_ad[1];
            bd = plant_bd[1];
        }
        if (t >= t_next) { /* the next maneuver starts */
            t_start = t_next;
            recorded = 0;
            if (t_start < DRIVE_CHANGE_S) {
                t_next = t_start + DRIVE_EVERY_1_S;
                if (t_next >= DRIVE_CHANGE_S) {
                    t_next = DRIVE_CHANGE_S + DRIVE_EVERY_2_S;
                }
            } else {
                t_next = t_start + DRIVE_EVERY_2_S;
            }
        }
        ay = maneuver(t - t_start);
        ay_m = ay + (sd_ay * uniform());
        phi_m = x[0] + (sd_phi * uniform());
        if ((k > 0u) && ((k % spike_every) == 0u)) {
            switch ((k / spike_every) % 5u) {
            case 0u: ay_m = 3.2e3; break;
            case 1u: phi_m = 1e4; break;
            case 2u: ay_m = -1e25; break;
            case 3u: ay_m = zero / zero; break;
            default: phi_m = -1.0 / zero; break;
            }
            ++spikes;
        }
        s = rd_step(&st, (rd_real_t)ay_m, (rd_real_t)phi_m, &o);
        not_ok += (s != RD_OK) ? 1u : 0u;
        switches += (o.switched != 0u) ? 1u : 0u;
        /* the plant (double), driven by the true a_y */
        x0 = x[0];
        x[0] = (ad[0] * x0) + (ad[1] * x[1]) + (bd[0] * ay);
        x[1] = (ad[2] * x0) + (ad[3] * x[1]) + (bd[1] * ay);
        if ((recorded == 0) && (t >= (t_start + DRIVE_MANEUVER_S + 0.5))) {
            (void)printf("maneuver %.3f %u\n", t_start, o.selected);
            recorded = 1;
        }
        if ((k % DRIVE_CHECK_EVERY) == 0u) {
            check_costs(&st, &costs);
        }
    }
    if (status == 0) {
        (void)printf("steps %llu\n", (unsigned long long)n);
        (void)printf("change_step %llu\n", (unsigned long long)n_change);
        (void)printf("spikes %llu\n", (unsigned long long)spikes);
        (void)printf("not_ok %llu\n", (unsigned long long)not_ok);
        (void)printf("rejected %lu\n", (unsigned long)st.rejected);
        (void)printf("checks %llu\n", (unsigned long long)costs.checks);
        (void)printf("bad_checks %llu\n", (unsigned long long)costs.bad_checks);
        (void)printf("max_cost_i %.9g\n", costs.max_cost_i);
        (void)printf("max_cost_j %.9g\n", costs.max_cost_j);
        (void)printf("max_cost_min %.9g\n", costs.max_cost_min);
        (void)printf("switches %llu\n", (unsigned long long)switches);
        (void)printf("final_selected %u\n", o.selected);
    }
    return status;
}

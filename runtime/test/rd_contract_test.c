/*
 * rd_contract_test.c - host test of the runtime's API contract (argument and config checks,
 * non-finite and implausible inputs, the init stamp, the safe output of every error path, the
 * brake limit, the cost renormalisation, the strict activation threshold, saturation of the
 * dwell and rejection counters, reset).
 * The numerical equivalence with rolldesign/estimator.py is tested from Python
 * (tests/test_runtime.py); this program covers what the Python reference has no notion of.
 *
 * Build against any generated header with gains:
 *   cc -DRD_TEST_HEADER='"mmst_table2.h"' -DRD_TEST_P=mmst_table2 -DRD_TEST_PU=MMST_TABLE2 \
 *      -I<runtime> -I<gen>/mmst_table2 rd_contract_test.c rolldesign_runtime.c
 * Prints one line per failed check (its line number) and a summary; exits 0 only if every check
 * passed. MISRA C:2012 (docs/misra.md): clean but for stdio, which a host test reports through
 * (rule 21.6, deviation RD-D6).
 */
/* cppcheck-suppress misra-c2012-21.6 ; deviation RD-D6 (docs/misra.md): host test program */
#include <stdio.h>
#include <string.h>

#include RD_TEST_HEADER
#include "rolldesign_runtime.h"

static const rd_config cfg = RD_CONFIG(RD_TEST_P, RD_TEST_PU);
static const rd_config cfg_no_gains = RD_CONFIG_NO_GAINS(RD_TEST_P, RD_TEST_PU);

static int checks;
static int failures;

static rd_real_t nan_(void) { volatile rd_real_t zero = (rd_real_t)0; return zero / zero; }
static rd_real_t inf_(void) { volatile rd_real_t zero = (rd_real_t)0; return (rd_real_t)1 / zero; }

/* One check: counted, and its line printed when it fails. */
static void check_(int ok, int line)
{
    ++checks;
    if (ok == 0) {
        ++failures;
        (void)printf("FAIL line %d\n", line);
    }
}
#define CHECK(cond) check_((cond) ? 1 : 0, __LINE__)

static rd_status init_with(rd_config c, rd_state *st) { return rd_init(st, &c); }

/* The two states are the same byte for byte (padding included: the test fills a state with a
 * pattern first, and copies it whole). */
static int same_state(const rd_state *a, const rd_state *b)
{
    return memcmp((const unsigned char *)a, (const unsigned char *)b, sizeof *a) == 0;
}

static void test_init_checks(void)
{
    rd_state st;
    rd_state before;
    rd_config c;
    (void)memset(&st, 0x5a, sizeof st);
    before = st;
    CHECK(rd_init(NULL, &cfg) == RD_ERR_NULL);
    CHECK(rd_init(&st, NULL) == RD_ERR_NULL);
    c = cfg; c.ad = NULL;                   CHECK(init_with(c, &st) == RD_ERR_NULL);
    c = cfg; c.cg_height_m = NULL;          CHECK(init_with(c, &st) == RD_ERR_NULL);
    c = cfg; c.schema_version = (unsigned int)RD_SCHEMA_VERSION + 1u; CHECK(init_with(c, &st) == RD_ERR_SCHEMA);
    c = cfg; c.n_models = 0u;               CHECK(init_with(c, &st) == RD_ERR_CAPACITY);
    c = cfg; c.n_models = (unsigned int)RD_MAX_MODELS + 1u; CHECK(init_with(c, &st) == RD_ERR_CAPACITY);
    c = cfg; c.initial_model = cfg.n_models; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.error_power = 3u;            CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.sample_time_s = (rd_real_t)0; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.alpha = (rd_real_t)-1;       CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.decay = (rd_real_t)1.5;      CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.hysteresis = (rd_real_t)-1;  CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.gain_sign = (rd_real_t)2;    CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.gain_sign = nan_();          CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.activation_threshold_mps2 = (rd_real_t)-1; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.plausible_max_abs_ay_mps2 = (rd_real_t)0; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.plausible_max_abs_ay_mps2 = (rd_real_t)-30; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.plausible_max_abs_roll_rad = nan_(); CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.plausible_max_abs_roll_rad = inf_(); CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.max_brake_force_n = (rd_real_t)0; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.max_brake_force_n = inf_();  CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.max_brake_force_n = nan_();  CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    /* A failed init does not touch the state. */
    CHECK(same_state(&st, &before));

    CHECK(rd_init(&st, &cfg) == RD_OK);
    CHECK((st.selected == cfg.initial_model) && (st.held == 0u) && (st.cfg == &cfg) && (st.rejected == 0u));
    CHECK((st.x[0][0] == (rd_real_t)0) && (st.cost_i[cfg.n_models - 1u] == (rd_real_t)0));
    c = cfg; c.gain_sign = -cfg.gain_sign;  CHECK(init_with(c, &st) == RD_OK); /* the paper's sign */
    CHECK(rd_init(&st, &cfg_no_gains) == RD_OK);
}

/* The output every error path writes: no braking, law off. */
static int is_safe(const rd_output *o)
{
    return (o->brake_force_n == (rd_real_t)0) && (o->active == 0u) && (o->switched == 0u) &&
           (o->ltr_estimate == (rd_real_t)0);
}

static void poison(rd_output *o) { (void)memset(o, 0x7f, sizeof *o); }

static void test_uninitialised_state_is_refused(void)
{
    rd_state st;
    rd_state before;
    rd_output o;
    /* Stack garbage, zeroed storage (a static state never passed to rd_init), a state whose cfg
     * was overwritten, and one whose selection was: RD_ERR_STATE, the state untouched, and the
     * safe output with model 0, CG height 0 and "not protected". */
    (void)memset(&st, 0x5a, sizeof st);
    before = st;
    poison(&o);
    CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_STATE);
    CHECK(is_safe(&o) && (o.selected == 0u) && (o.cg_height_m == (rd_real_t)0) && (o.gain_feasible == 0u));
    CHECK(same_state(&st, &before));
    CHECK((rd_reset(&st) == RD_ERR_STATE) && same_state(&st, &before));
    (void)memset(&st, 0, sizeof st);
    poison(&o);
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_STATE) && is_safe(&o));
    CHECK(rd_init(&st, &cfg) == RD_OK);
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_OK) && (o.brake_force_n != (rd_real_t)0));
    st.cfg = &cfg_no_gains; /* another config than rd_init stamped the state for */
    poison(&o);
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_STATE) && is_safe(&o));
    st.cfg = &cfg;
    st.stamp ^= 1u;
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_STATE) && is_safe(&o));
    st.stamp ^= 1u;
    st.selected = cfg.n_models; /* the selected index is range-checked */
    poison(&o);
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_STATE) && is_safe(&o) && (o.selected == 0u));
    st.selected = 0u;
    CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_OK);
    /* NULL arguments: RD_ERR_NULL, and the safe output when there is an output to write. */
    poison(&o);
    CHECK((rd_step(NULL, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_NULL) && is_safe(&o) &&
          (o.gain_feasible == 0u));
    CHECK(rd_reset(NULL) == RD_ERR_NULL);
}

static void test_non_finite_and_implausible_inputs(void)
{
    rd_state st;
    rd_state before;
    rd_output o;
    rd_real_t nan = nan_();
    rd_real_t inf = inf_();
    rd_real_t ay_max = cfg.plausible_max_abs_ay_mps2;
    rd_real_t phi_max = cfg.plausible_max_abs_roll_rad;
    int k;
    CHECK(rd_init(&st, &cfg) == RD_OK);
    for (k = 0; k < 200; ++k) {
        CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_OK);
    }
    before = st;
    poison(&o);
    CHECK(rd_step(&st, nan, (rd_real_t)0.02, &o) == RD_ERR_INPUT);
    CHECK(is_safe(&o) && (o.selected == before.selected) &&
          (o.cg_height_m == cfg.cg_height_m[before.selected]) &&
          (o.gain_feasible == cfg.gain_feasible[before.selected]));
    CHECK((rd_step(&st, (rd_real_t)6, inf, &o) == RD_ERR_INPUT) && is_safe(&o));
    CHECK((rd_step(&st, -inf, (rd_real_t)0, &o) == RD_ERR_INPUT) && is_safe(&o));
    /* Finite but implausible: the spikes, just above each bound, and both at once. */
    CHECK((rd_step(&st, (rd_real_t)3.2e3, (rd_real_t)0.02, &o) == RD_ERR_IMPLAUSIBLE) && is_safe(&o));
    CHECK((rd_step(&st, (rd_real_t)6, (rd_real_t)1e4, &o) == RD_ERR_IMPLAUSIBLE) && is_safe(&o));
    CHECK((rd_step(&st, (rd_real_t)1e25, (rd_real_t)-1e25, &o) == RD_ERR_IMPLAUSIBLE) && is_safe(&o));
    CHECK(rd_step(&st, -ay_max * (rd_real_t)1.000001, (rd_real_t)0, &o) == RD_ERR_IMPLAUSIBLE);
    CHECK(rd_step(&st, (rd_real_t)0, phi_max * (rd_real_t)1.000001, &o) == RD_ERR_IMPLAUSIBLE);
    CHECK(rd_step(&st, nan, (rd_real_t)1e4, &o) == RD_ERR_INPUT); /* non-finite wins */
    CHECK(st.rejected == 9u);
    before.rejected = 9u; /* the count is the only change */
    CHECK(same_state(&st, &before));
    /* A NULL output: nothing written anywhere. */
    CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, NULL) == RD_ERR_NULL);
    CHECK(same_state(&st, &before));
    /* The bounds themselves are plausible (|v| <= bound). */
    CHECK((rd_step(&st, ay_max, -phi_max, &o) == RD_OK) && (st.rejected == 9u));
    /* The counter saturates. */
    st.rejected = UINT32_MAX;
    CHECK((rd_step(&st, nan, (rd_real_t)0, &o) == RD_ERR_INPUT) && (st.rejected == UINT32_MAX));
    CHECK((rd_reset(&st) == RD_OK) && (st.rejected == 0u));
}

static void test_costs_are_renormalised(void)
{
    rd_state st;
    rd_output o;
    int k;
    unsigned int i;
    CHECK((rd_init(&st, &cfg) == RD_OK) && (st.cost_min == (rd_real_t)0));
    for (k = 0; k < 3000; ++k) {
        int r = k % 37;
        rd_real_t ay = (((k / 500) % 2) == 0) ? (rd_real_t)7 : (rd_real_t)-5;
        rd_real_t lo = st.cost_i[0];
        CHECK(rd_step(&st, ay, (rd_real_t)0.001 * (rd_real_t)r, &o) == RD_OK);
        for (i = 0u; i < cfg.n_models; ++i) {
            CHECK(st.cost_i[i] >= (rd_real_t)0);
            lo = ((i == 0u) || (st.cost_i[i] < lo)) ? st.cost_i[i] : lo;
        }
        CHECK(st.cost_min == lo); /* the next sample subtracts it */
    }
}

static void test_brake_limit_and_overflow(void)
{
    rd_state st;
    rd_output o;
    rd_config c = cfg;
    unsigned char on = 0u;
    unsigned int m = cfg.n_models - 1u;
    rd_real_t a = cfg.activation_threshold_mps2 + (rd_real_t)1; /* active */
    rd_real_t u = (cfg.gain_sign * cfg.gain[m]) * a;           /* the unlimited command */
    rd_real_t lim = ((u < (rd_real_t)0) ? -u : u) / (rd_real_t)2;
    /* A limit below the command: |u| is clipped to it, with the sign of the command. */
    c.max_brake_force_n = lim;
    CHECK((rd_proportional_command(&c, m, a, &on) == ((u > (rd_real_t)0) ? lim : -lim)) && (on == 1u));
    CHECK((rd_proportional_command(&c, m, -a, &on) == ((u > (rd_real_t)0) ? -lim : lim)) && (on == 1u));
    /* Above the command: unchanged. */
    c.max_brake_force_n = (rd_real_t)4 * lim;
    CHECK((rd_proportional_command(&c, m, a, &on) == u) && (on == 1u));
    c.max_brake_force_n = lim;
    CHECK(rd_init(&st, &c) == RD_OK);
    CHECK((rd_step(&st, (rd_real_t)25, (rd_real_t)0.01, &o) == RD_OK) && (o.active == 1u) &&
          ((o.brake_force_n == lim) || (o.brake_force_n == -lim)));
    CHECK((rd_step(&st, (rd_real_t)-25, (rd_real_t)-0.01, &o) == RD_OK) &&
          ((o.brake_force_n == lim) || (o.brake_force_n == -lim)));
    /* Without a limit (the largest finite value) and with the gate opened to the type's range, a
     * finite but huge a_y overflows gain * a_y to inf: the command stays finite. */
    c = cfg;
    c.plausible_max_abs_ay_mps2 = cfg.max_brake_force_n; /* FLT_MAX for a header without a limit */
    CHECK(rd_init(&st, &c) == RD_OK);
    CHECK(rd_step(&st, (rd_real_t)3e38, (rd_real_t)0, &o) == RD_OK);
    CHECK(((o.brake_force_n == c.max_brake_force_n) || (o.brake_force_n == -c.max_brake_force_n)) &&
          ((o.brake_force_n - o.brake_force_n) == (rd_real_t)0));
}

static void test_threshold_is_strict(void)
{
    unsigned char on = 7u;
    rd_real_t thr = cfg.activation_threshold_mps2;
    rd_real_t above = thr * (rd_real_t)1.001;
    unsigned int m = cfg.n_models - 1u;
    CHECK((rd_proportional_command(&cfg, m, thr, &on) == (rd_real_t)0) && (on == 0u));
    CHECK((rd_proportional_command(&cfg, m, -thr, &on) == (rd_real_t)0) && (on == 0u));
    CHECK((rd_proportional_command(&cfg, m, above, &on) == ((cfg.gain_sign * cfg.gain[m]) * above)) && (on == 1u));
    CHECK((rd_proportional_command(&cfg, m, -above, &on) == ((cfg.gain_sign * cfg.gain[m]) * -above)) && (on == 1u));
    CHECK((rd_proportional_command(&cfg, cfg.n_models, above, &on) == (rd_real_t)0) && (on == 0u));
    CHECK((rd_proportional_command(&cfg_no_gains, m, above, &on) == (rd_real_t)0) && (on == 0u));
    CHECK(rd_proportional_command(NULL, m, above, NULL) == (rd_real_t)0);
}

static void test_no_gains_and_feasibility(void)
{
    rd_state st;
    rd_output o;
    CHECK(rd_init(&st, &cfg_no_gains) == RD_OK);
    CHECK(rd_step(&st, (rd_real_t)9, (rd_real_t)0.01, &o) == RD_OK);
    CHECK((o.brake_force_n == (rd_real_t)0) && (o.active == 0u) && (o.gain_feasible == 1u));
    CHECK(o.cg_height_m == cfg.cg_height_m[o.selected]);
    CHECK(rd_init(&st, &cfg) == RD_OK);
    CHECK(rd_step(&st, (rd_real_t)9, (rd_real_t)0.01, &o) == RD_OK);
    CHECK((o.gain_feasible == cfg.gain_feasible[o.selected]) && (o.active == 1u));
}

static void test_dwell_counter_saturates_and_reset(void)
{
    rd_state st;
    rd_output o;
    CHECK(rd_init(&st, &cfg) == RD_OK);
    /* No excitation: every cost is 0, the candidate (index 0) does not beat the current model
     * (0 < 0 - hysteresis is false), so the selection holds and the counter runs. */
    st.held = UINT32_MAX - 1u;
    CHECK((rd_step(&st, (rd_real_t)0, (rd_real_t)0, &o) == RD_OK) && (st.held == UINT32_MAX));
    CHECK((rd_step(&st, (rd_real_t)0, (rd_real_t)0, &o) == RD_OK) && (st.held == UINT32_MAX));
    CHECK((o.selected == cfg.initial_model) && (o.switched == 0u));
    CHECK(rd_step(&st, (rd_real_t)8, (rd_real_t)0.05, &o) == RD_OK);
    CHECK(rd_reset(&st) == RD_OK);
    CHECK((st.held == 0u) && (st.selected == cfg.initial_model) && (st.x[0][1] == (rd_real_t)0) &&
          (st.cost_j[0] == (rd_real_t)0));
    CHECK(rd_reset(NULL) == RD_ERR_NULL); /* nothing written */
}

int main(void)
{
    test_init_checks();
    test_uninitialised_state_is_refused();
    test_non_finite_and_implausible_inputs();
    test_costs_are_renormalised();
    test_brake_limit_and_overflow();
    test_threshold_is_strict();
    test_no_gains_and_feasibility();
    test_dwell_counter_saturates_and_reset();
    (void)printf("rd_contract_test: %d checks, %d failed\n", checks, failures);
    return (failures == 0) ? 0 : 1;
}

/*
 * rd_contract_test.c - host test of the runtime's API contract (argument and config checks,
 * non-finite inputs, the strict activation threshold, saturation of the dwell counter, reset).
 * The numerical equivalence with rolldesign/estimator.py is tested from Python
 * (tests/test_runtime.py); this program covers what the Python reference has no notion of.
 *
 * Build against any generated header with gains:
 *   cc -DRD_TEST_HEADER='"mmst_table2.h"' -DRD_TEST_P=mmst_table2 -DRD_TEST_PU=MMST_TABLE2 \
 *      -I<runtime> -I<gen>/mmst_table2 rd_contract_test.c rolldesign_runtime.c
 * Prints one line per failed check and a summary; exits 0 only if every check passed.
 */
#include <stdio.h>
#include <string.h>

#include RD_TEST_HEADER
#include "rolldesign_runtime.h"

static const rd_config cfg = RD_CONFIG(RD_TEST_P, RD_TEST_PU);
static const rd_config cfg_no_gains = RD_CONFIG_NO_GAINS(RD_TEST_P, RD_TEST_PU);

static int checks, failures;

#define CHECK(cond)                                                                          \
    do {                                                                                     \
        ++checks;                                                                            \
        if (!(cond)) {                                                                       \
            ++failures;                                                                      \
            printf("FAIL line %d: %s\n", __LINE__, #cond);                                   \
        }                                                                                    \
    } while (0)

static rd_status init_with(rd_config c, rd_state *st) { return rd_init(st, &c); }

static void test_init_checks(void)
{
    rd_state st, before;
    rd_config c;
    memset(&st, 0x5a, sizeof st);
    before = st;
    CHECK(rd_init(NULL, &cfg) == RD_ERR_NULL);
    CHECK(rd_init(&st, NULL) == RD_ERR_NULL);
    c = cfg; c.ad = NULL;                   CHECK(init_with(c, &st) == RD_ERR_NULL);
    c = cfg; c.cg_height_m = NULL;          CHECK(init_with(c, &st) == RD_ERR_NULL);
    c = cfg; c.schema_version = RD_SCHEMA_VERSION + 1u; CHECK(init_with(c, &st) == RD_ERR_SCHEMA);
    c = cfg; c.n_models = 0u;               CHECK(init_with(c, &st) == RD_ERR_CAPACITY);
    c = cfg; c.n_models = RD_MAX_MODELS + 1u; CHECK(init_with(c, &st) == RD_ERR_CAPACITY);
    c = cfg; c.initial_model = cfg.n_models; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.error_power = 3u;            CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.sample_time_s = (rd_real_t)0; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.alpha = (rd_real_t)-1;       CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.decay = (rd_real_t)1.5;      CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.hysteresis = (rd_real_t)-1;  CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.gain_sign = (rd_real_t)2;    CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    c = cfg; c.activation_threshold_mps2 = (rd_real_t)-1; CHECK(init_with(c, &st) == RD_ERR_CONFIG);
    /* A failed init does not touch the state. */
    CHECK(memcmp(&st, &before, sizeof st) == 0);

    CHECK(rd_init(&st, &cfg) == RD_OK);
    CHECK(st.selected == cfg.initial_model && st.held == 0u && st.cfg == &cfg);
    CHECK(st.x[0][0] == (rd_real_t)0 && st.cost_i[cfg.n_models - 1u] == (rd_real_t)0);
    CHECK(rd_init(&st, &cfg_no_gains) == RD_OK);
}

static void test_non_finite_inputs(void)
{
    rd_state st, before;
    rd_output o;
    volatile rd_real_t zero = (rd_real_t)0;
    rd_real_t nan = zero / zero, inf = (rd_real_t)1 / zero;
    int k;
    CHECK(rd_init(&st, &cfg) == RD_OK);
    for (k = 0; k < 200; ++k) {
        CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_OK);
    }
    before = st;
    CHECK(rd_step(&st, nan, (rd_real_t)0.02, &o) == RD_ERR_INPUT);
    CHECK(o.brake_force_n == (rd_real_t)0 && o.active == 0u && o.selected == before.selected);
    CHECK(rd_step(&st, (rd_real_t)6, inf, &o) == RD_ERR_INPUT);
    CHECK(rd_step(&st, -inf, (rd_real_t)0, &o) == RD_ERR_INPUT);
    CHECK(memcmp(&st, &before, sizeof st) == 0);
    CHECK(rd_step(&st, (rd_real_t)6, (rd_real_t)0.02, NULL) == RD_ERR_NULL);
    CHECK(rd_step(NULL, (rd_real_t)6, (rd_real_t)0.02, &o) == RD_ERR_NULL);
    CHECK(memcmp(&st, &before, sizeof st) == 0);
}

static void test_threshold_is_strict(void)
{
    unsigned char on = 7u;
    rd_real_t thr = cfg.activation_threshold_mps2;
    rd_real_t above = thr * (rd_real_t)1.001;
    unsigned int m = cfg.n_models - 1u;
    CHECK(rd_proportional_command(&cfg, m, thr, &on) == (rd_real_t)0 && on == 0u);
    CHECK(rd_proportional_command(&cfg, m, -thr, &on) == (rd_real_t)0 && on == 0u);
    CHECK(rd_proportional_command(&cfg, m, above, &on) == (cfg.gain_sign * cfg.gain[m]) * above && on == 1u);
    CHECK(rd_proportional_command(&cfg, m, -above, &on) == (cfg.gain_sign * cfg.gain[m]) * -above && on == 1u);
    CHECK(rd_proportional_command(&cfg, cfg.n_models, above, &on) == (rd_real_t)0 && on == 0u);
    CHECK(rd_proportional_command(&cfg_no_gains, m, above, &on) == (rd_real_t)0 && on == 0u);
    CHECK(rd_proportional_command(NULL, m, above, NULL) == (rd_real_t)0);
}

static void test_no_gains_and_feasibility(void)
{
    rd_state st;
    rd_output o;
    CHECK(rd_init(&st, &cfg_no_gains) == RD_OK);
    CHECK(rd_step(&st, (rd_real_t)9, (rd_real_t)0.01, &o) == RD_OK);
    CHECK(o.brake_force_n == (rd_real_t)0 && o.active == 0u && o.gain_feasible == 1u);
    CHECK(o.cg_height_m == cfg.cg_height_m[o.selected]);
    CHECK(rd_init(&st, &cfg) == RD_OK);
    CHECK(rd_step(&st, (rd_real_t)9, (rd_real_t)0.01, &o) == RD_OK);
    CHECK(o.gain_feasible == cfg.gain_feasible[o.selected] && o.active == 1u);
}

static void test_dwell_counter_saturates_and_reset(void)
{
    rd_state st;
    rd_output o;
    CHECK(rd_init(&st, &cfg) == RD_OK);
    /* No excitation: every cost is 0, the candidate (index 0) does not beat the current model
     * (0 < 0 - hysteresis is false), so the selection holds and the counter runs. */
    st.held = UINT32_MAX - 1u;
    CHECK(rd_step(&st, (rd_real_t)0, (rd_real_t)0, &o) == RD_OK && st.held == UINT32_MAX);
    CHECK(rd_step(&st, (rd_real_t)0, (rd_real_t)0, &o) == RD_OK && st.held == UINT32_MAX);
    CHECK(o.selected == cfg.initial_model && o.switched == 0u);
    CHECK(rd_step(&st, (rd_real_t)8, (rd_real_t)0.05, &o) == RD_OK);
    rd_reset(&st);
    CHECK(st.held == 0u && st.selected == cfg.initial_model && st.x[0][1] == (rd_real_t)0 &&
          st.cost_j[0] == (rd_real_t)0);
    rd_reset(NULL); /* no-op */
}

int main(void)
{
    test_init_checks();
    test_non_finite_inputs();
    test_threshold_is_strict();
    test_no_gains_and_feasibility();
    test_dwell_counter_saturates_and_reset();
    printf("rd_contract_test: %d checks, %d failed\n", checks, failures);
    return failures == 0 ? 0 : 1;
}

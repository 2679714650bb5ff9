/*
 * rolldesign_runtime.c - the MMST estimator bank, the switching rule and the control laws of a
 * rolldesign header, as rolldesign/estimator.py computes them (see rolldesign_runtime.h).
 *
 * Every floating-point operation below is written in the order of the Python reference
 * (estimator.run_bank with dtype=np.float32, estimator.switch_decision), one rounding per
 * operation, so that a float build on an IEEE-754 target reproduces the reference bit for bit.
 * That needs: no contraction of a*b + c into a fused multiply-add (turned off here for GCC and
 * clang; a Cortex-M4 has VFMA, and GCC contracts by default in GNU modes), no -ffast-math, and
 * FLT_EVAL_METHOD 0 (SSE on x86-64, any single-precision FPU; not x87).
 *
 * No libm: |x|, sat() and the brake limit are comparisons. No recursion, no heap, no static
 * mutable data.
 *
 * Safety (docs/firmware.md, "Faults"): rd_step gates every sample against the plausible range
 * before it touches the state, refuses a state rd_init did not stamp, writes a safe output (brake
 * force 0) on every error, renormalises the accumulated costs against their minimum (no decision
 * changes: estimator.py's module docstring has the proof) and clips the command to the brake
 * limit as the design's simulation saturates it (rolldesign/sim/kernel.py).
 */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

#include "rolldesign_runtime.h"

#define RD_ZERO ((rd_real_t)0)
#define RD_ONE ((rd_real_t)1)

static rd_real_t rd_abs(rd_real_t v) { return v < RD_ZERO ? -v : v; }

/* NaN fails the first comparison; +-inf gives inf - inf = NaN. (Relies on IEEE semantics:
 * -ffast-math would fold it to 1.) */
static int rd_finite(rd_real_t v) { return (v - v) == (v - v); }

/* x > 0 and finite (NaN fails the first comparison). */
static int rd_positive_finite(rd_real_t v) { return v > RD_ZERO && rd_finite(v); }

/* The stamp rd_init writes: the magic mixed with the config pointer's low 32 bits, so that a
 * state whose cfg member was overwritten does not pass for initialised. (No dereference: it is
 * checked before cfg is trusted.) */
static uint32_t rd_stamp_(const rd_config *cfg) { return RD_STATE_MAGIC ^ (uint32_t)(uintptr_t)cfg; }

/* rd_init ran on st (for the config st points at). */
static int rd_stamped_(const rd_state *st) { return st->cfg != NULL && st->stamp == rd_stamp_(st->cfg); }

/* Stamped, and the selection is a model of the config: what rd_step needs before it indexes. */
static int rd_state_ok_(const rd_state *st)
{
    return rd_stamped_(st) && st->cfg->n_models >= 1u && st->cfg->n_models <= (unsigned int)RD_MAX_MODELS &&
           st->selected < st->cfg->n_models;
}

/* The output of every error path: no braking, law off. With a usable state (st not NULL), the
 * model in force and its CG height and feasibility; without one, model 0, CG height 0 and
 * gain_feasible 0 ("not protected"). */
static void rd_safe_output_(rd_output *out, const rd_state *st)
{
    unsigned int sel = 0u;
    rd_real_t h = RD_ZERO;
    unsigned char feasible = 0u;
    if (st != NULL) {
        sel = st->selected;
        h = st->cfg->cg_height_m[sel];
        feasible = st->cfg->gain_feasible != NULL ? st->cfg->gain_feasible[sel] : 1u;
    }
    out->selected = sel;
    out->cg_height_m = h;
    out->brake_force_n = RD_ZERO;
    out->active = 0u;
    out->switched = 0u;
    out->gain_feasible = feasible;
    out->ltr_estimate = RD_ZERO;
}

/* The actuator limit as the design's simulation applies it (kernel.py: u > umax -> umax,
 * u < -umax -> -umax); also bounds an infinite product (umax is finite). */
static inline rd_real_t rd_clip_(rd_real_t u, rd_real_t limit)
{
    return u > limit ? limit : (u < -limit ? -limit : u);
}

/* u = clip(GAIN_SIGN * gain[model] * a_y) (the header's law); sign * gain is exact. */
static inline rd_real_t rd_command_(const rd_config *cfg, unsigned int model, rd_real_t a_y_mps2)
{
    return rd_clip_((cfg->gain_sign * cfg->gain[model]) * a_y_mps2, cfg->max_brake_force_n);
}

rd_status rd_init(rd_state *st, const rd_config *cfg)
{
    if (st == NULL || cfg == NULL || cfg->ad == NULL || cfg->bd == NULL ||
        cfg->cg_height_m == NULL) {
        return RD_ERR_NULL;
    }
    if (cfg->schema_version != RD_SCHEMA_VERSION) {
        return RD_ERR_SCHEMA;
    }
    if (cfg->n_models == 0u || cfg->n_models > (unsigned int)RD_MAX_MODELS) {
        return RD_ERR_CAPACITY;
    }
    if (cfg->initial_model >= cfg->n_models ||
        (cfg->error_power != 1u && cfg->error_power != 2u) ||
        !(cfg->sample_time_s > RD_ZERO) || !(cfg->alpha >= RD_ZERO) || !(cfg->beta >= RD_ZERO) ||
        !(cfg->decay >= RD_ZERO && cfg->decay <= RD_ONE) || !(cfg->tie_tolerance >= RD_ZERO) ||
        !(cfg->hysteresis >= RD_ZERO) || !rd_finite(cfg->sample_time_s) ||
        !rd_finite(cfg->alpha) || !rd_finite(cfg->beta) || !rd_finite(cfg->tie_tolerance) ||
        !rd_finite(cfg->hysteresis) || !rd_positive_finite(cfg->plausible_max_abs_ay_mps2) ||
        !rd_positive_finite(cfg->plausible_max_abs_roll_rad) ||
        !rd_positive_finite(cfg->max_brake_force_n)) {
        return RD_ERR_CONFIG;
    }
    if (cfg->gain != NULL &&
        (!(cfg->gain_sign == RD_ONE || cfg->gain_sign == -RD_ONE) ||
         !(cfg->activation_threshold_mps2 >= RD_ZERO) ||
         !rd_finite(cfg->activation_threshold_mps2) ||
         (cfg->activation_law != RD_ACTIVATION_ACCEL_THRESHOLD &&
          cfg->activation_law != RD_ACTIVATION_ROLL_LTR))) {
        return RD_ERR_CONFIG;
    }
    if (cfg->gain != NULL && cfg->activation_law == RD_ACTIVATION_ROLL_LTR) {
        if (cfg->roll_stiffness == NULL || cfg->roll_damping == NULL) {
            return RD_ERR_NULL;
        }
        if (!rd_finite(cfg->ltr_on_level) || !rd_finite(cfg->ltr_off_level) ||
            !rd_finite(cfg->ltr_mgt_n) || !(cfg->ltr_off_level >= RD_ZERO) ||
            !(cfg->ltr_off_level <= cfg->ltr_on_level) || !(cfg->ltr_mgt_n > RD_ZERO)) {
            return RD_ERR_CONFIG;
        }
    }
    st->cfg = cfg;
    st->stamp = rd_stamp_(cfg);
    return rd_reset(st);
}

rd_status rd_reset(rd_state *st)
{
    unsigned int i;
    if (st == NULL) {
        return RD_ERR_NULL;
    }
    if (!rd_stamped_(st)) {
        return RD_ERR_STATE;
    }
    for (i = 0u; i < (unsigned int)RD_MAX_MODELS; ++i) {
        st->x[i][0] = RD_ZERO;
        st->x[i][1] = RD_ZERO;
        st->cost_i[i] = RD_ZERO;
        st->cost_j[i] = RD_ZERO;
    }
    st->cost_min = RD_ZERO;
    st->selected = st->cfg->initial_model;
    st->held = 0u;
    st->on_held = 0u;
    st->rejected = 0u;
    st->law_on = 0u;
    return RD_OK;
}

/* (6) LTR = -2 (c phi_dot + k phi) / (m g T); -2 * () is exact. Inlined into rd_step (its hot
 * path makes no call: docs/firmware.md's cycle estimate), checked once by the public function. */
static inline rd_real_t ltr_estimate_(const rd_config *cfg, unsigned int model, rd_real_t phi_rad,
                                      rd_real_t phi_dot_radps)
{
    return (-((rd_real_t)2 * (cfg->roll_damping[model] * phi_dot_radps +
                              cfg->roll_stiffness[model] * phi_rad))) /
           cfg->ltr_mgt_n;
}

rd_real_t rd_ltr_estimate(const rd_config *cfg, unsigned int model, rd_real_t phi_rad,
                          rd_real_t phi_dot_radps)
{
    if (cfg == NULL || cfg->roll_stiffness == NULL || cfg->roll_damping == NULL ||
        model >= cfg->n_models) {
        return RD_ZERO;
    }
    return ltr_estimate_(cfg, model, phi_rad, phi_dot_radps);
}

rd_real_t rd_proportional_command(const rd_config *cfg, unsigned int model, rd_real_t a_y_mps2,
                                  unsigned char *active)
{
    rd_real_t u = RD_ZERO;
    unsigned char on = 0u;
    if (cfg != NULL && cfg->gain != NULL && model < cfg->n_models &&
        rd_abs(a_y_mps2) > cfg->activation_threshold_mps2) {
        u = rd_command_(cfg, model, a_y_mps2);
        on = 1u;
    }
    if (active != NULL) {
        *active = on;
    }
    return u;
}

/* estimator.switch_decision: candidate = lowest index with J <= min J + tie tolerance; switch
 * only if it differs, the current model was held >= MIN_DWELL samples, and J_cand < J_cur -
 * hysteresis. Costs that compare false (NaN) keep the current model (Python would raise).
 * jmin = min J (computed by the caller's cost loop). */
static unsigned int rd_switch(const rd_config *cfg, const rd_real_t *j, rd_real_t jmin,
                              unsigned int current, uint32_t held)
{
    unsigned int i;
    unsigned int cand = cfg->n_models;
    rd_real_t thr;
    thr = jmin + cfg->tie_tolerance;
    for (i = 0u; i < cfg->n_models; ++i) {
        if (j[i] <= thr) {
            cand = i;
            break;
        }
    }
    if (cand >= cfg->n_models || cand == current) {
        return current;
    }
    if (held < (uint32_t)cfg->min_dwell_samples) {
        return current;
    }
    if (!(j[cand] < j[current] - cfg->hysteresis)) {
        return current;
    }
    return cand;
}

rd_status rd_step(rd_state *st, rd_real_t a_y_mps2, rd_real_t phi_rad, rd_output *out)
{
    const rd_config *cfg;
    unsigned int i;
    unsigned int next;
    rd_real_t decay, ts, alpha, beta;
    rd_real_t shift, imin = RD_ZERO, jmin = RD_ZERO;
    unsigned char on = 0u;
    rd_real_t phi_dot_prior[RD_MAX_MODELS]; /* x_i[1] before the advance (roll_ltr's estimate) */

    if (out == NULL) {
        return RD_ERR_NULL;
    }
    if (st == NULL) {
        rd_safe_output_(out, NULL);
        return RD_ERR_NULL;
    }
    if (!rd_state_ok_(st)) {
        rd_safe_output_(out, NULL);
        return RD_ERR_STATE;
    }
    cfg = st->cfg;
    /* The plausibility gate, before anything is computed: |v| <= bound is false for NaN too, and
     * for +-inf. A rejected sample is counted and changes nothing else. */
    if (!(rd_abs(a_y_mps2) <= cfg->plausible_max_abs_ay_mps2) ||
        !(rd_abs(phi_rad) <= cfg->plausible_max_abs_roll_rad)) {
        if (st->rejected != UINT32_MAX) {
            ++st->rejected;
        }
        rd_safe_output_(out, st);
        return rd_finite(a_y_mps2) && rd_finite(phi_rad) ? RD_ERR_IMPLAUSIBLE : RD_ERR_INPUT;
    }
    decay = cfg->decay;
    ts = cfg->sample_time_s;
    alpha = cfg->alpha;
    beta = cfg->beta;
    shift = st->cost_min; /* min_j I_j after the previous accepted sample */
    for (i = 0u; i < cfg->n_models; ++i) {
        const rd_real_t *a = cfg->ad[i];
        const rd_real_t *b = cfg->bd[i];
        rd_real_t x0 = st->x[i][0];
        rd_real_t x1 = st->x[i][1];
        phi_dot_prior[i] = x1;
        /* (8) e = phi_measured - phi_model, the model predicted from samples < n. */
        rd_real_t e = phi_rad - x0;
        rd_real_t ep = cfg->error_power == 1u ? rd_abs(e) : e * e;
        /* (9) I = decay (I - shift) + Ts |e|^p;  J = alpha |e|^p + beta I. Subtracting the
         * previous minimum from every I is a common shift: no decision of (10) changes, and the
         * costs stay near 0, where the increments are resolved, for a drive of any length. */
        rd_real_t ci = decay * (st->cost_i[i] - shift) + ts * ep;
        rd_real_t cj = alpha * ep + beta * ci;
        st->cost_i[i] = ci;
        st->cost_j[i] = cj;
        if (i == 0u || ci < imin) {
            imin = ci;
        }
        if (i == 0u || cj < jmin) {
            jmin = cj;
        }
        /* (7) x <- Ad x + Bd a_y (the decision below does not read x). */
        st->x[i][0] = a[0] * x0 + a[1] * x1 + b[0] * a_y_mps2;
        st->x[i][1] = a[2] * x0 + a[3] * x1 + b[1] * a_y_mps2;
    }
    st->cost_min = imin;
    /* (10) */
    next = rd_switch(cfg, st->cost_j, jmin, st->selected, st->held);
    out->switched = next != st->selected ? 1u : 0u;
    if (next != st->selected) {
        st->held = 0u;
    } else if (st->held != UINT32_MAX) {
        ++st->held;
    }
    st->selected = next;

    out->selected = next;
    out->cg_height_m = cfg->cg_height_m[next];
    out->ltr_estimate = RD_ZERO;
    if (cfg->gain != NULL && cfg->activation_law == RD_ACTIVATION_ROLL_LTR) {
        /* The roll_ltr law: hysteresis on |ltr| and the minimum on-time (rd_config). */
        /* (rd_init checked the roll tables; next < n_models) */
        rd_real_t ltr = ltr_estimate_(cfg, next, phi_rad, phi_dot_prior[next]);
        rd_real_t al = rd_abs(ltr);
        if (st->law_on == 0u) {
            if (al >= cfg->ltr_on_level) {
                st->law_on = 1u;
                st->on_held = 0u;
            }
        } else if (al < cfg->ltr_off_level && st->on_held >= (uint32_t)cfg->min_on_samples) {
            st->law_on = 0u;
        }
        if (st->law_on != 0u && st->on_held != UINT32_MAX) {
            ++st->on_held;
        }
        out->ltr_estimate = ltr;
        on = st->law_on;
        /* u = clip(GAIN_SIGN * gain[sel] * a_y) while on. */
        out->brake_force_n = on != 0u ? rd_command_(cfg, next, a_y_mps2) : RD_ZERO;
    } else if (cfg->gain != NULL && rd_abs(a_y_mps2) > cfg->activation_threshold_mps2) {
        /* The threshold law (13), as rd_proportional_command (written out: no call on the hot
         * path; next < n_models). */
        on = 1u;
        out->brake_force_n = rd_command_(cfg, next, a_y_mps2);
    } else {
        out->brake_force_n = RD_ZERO;
    }
    out->active = on;
    out->gain_feasible = cfg->gain_feasible != NULL ? cfg->gain_feasible[next] : 1u;
    return RD_OK;
}

/* ---- Sliding mode -------------------------------------------------------------------------- */
rd_status rd_sliding_check(const rd_sliding_config *sc)
{
    unsigned int i, n;
    if (sc == NULL || sc->speed_mps == NULL || sc->surface == NULL || sc->equivalent == NULL) {
        return RD_ERR_NULL;
    }
    if (sc->schema_version != RD_SCHEMA_VERSION) {
        return RD_ERR_SCHEMA;
    }
    if (sc->n_models == 0u || sc->n_speeds == 0u) {
        return RD_ERR_CAPACITY;
    }
    if (!rd_finite(sc->brake_force_per_input) || !(sc->boundary_layer > RD_ZERO) ||
        !rd_finite(sc->boundary_layer) || sc->surface_is_common > 1u ||
        (sc->interpolation != RD_SM_LINEAR_IN_SPEED &&
         sc->interpolation != RD_SM_LINEAR_IN_INVERSE_SPEED)) {
        return RD_ERR_CONFIG;
    }
    for (i = 0u; i < sc->n_speeds; ++i) {
        if (!rd_finite(sc->speed_mps[i]) || !(sc->speed_mps[i] > RD_ZERO) ||
            (i > 0u && !(sc->speed_mps[i] > sc->speed_mps[i - 1u]))) {
            return RD_ERR_CONFIG;
        }
        if (sc->inverse_speed != NULL &&
            (!rd_finite(sc->inverse_speed[i]) || !(sc->inverse_speed[i] > RD_ZERO) ||
             (i > 0u && !(sc->inverse_speed[i] < sc->inverse_speed[i - 1u])))) {
            return RD_ERR_CONFIG;
        }
    }
    if (sc->switching_gain == NULL) {
        if (!(sc->switching_gain_common >= RD_ZERO) || !rd_finite(sc->switching_gain_common)) {
            return RD_ERR_CONFIG;
        }
    } else {
        n = sc->n_models * sc->n_speeds;
        for (i = 0u; i < n; ++i) {
            if (!(sc->switching_gain[i] >= RD_ZERO) || !rd_finite(sc->switching_gain[i])) {
                return RD_ERR_CONFIG;
            }
        }
    }
    return RD_OK;
}

rd_status rd_sliding_command(const rd_sliding_config *sc, unsigned int model, rd_real_t speed_mps,
                             const rd_real_t x[4], rd_real_t *brake_force_n)
{
    unsigned int lo, hi, k;
    rd_real_t th = RD_ZERO, w;
    rd_real_t s = RD_ZERO, ueq = RD_ZERO, g_lo, g_hi, g, z, sat;
    const rd_real_t *sp, *s_lo, *s_hi, *e_lo, *e_hi;

    if (brake_force_n == NULL) {
        return RD_ERR_NULL;
    }
    *brake_force_n = RD_ZERO;
    if (sc == NULL || x == NULL || sc->speed_mps == NULL || sc->surface == NULL ||
        sc->equivalent == NULL) {
        return RD_ERR_NULL;
    }
    if (sc->n_speeds == 0u) {
        return RD_ERR_CAPACITY;
    }
    if (model >= sc->n_models) {
        return RD_ERR_INDEX;
    }
    if (!rd_finite(speed_mps) || !(speed_mps > RD_ZERO) || !rd_finite(x[0]) || !rd_finite(x[1]) ||
        !rd_finite(x[2]) || !rd_finite(x[3])) {
        return RD_ERR_INPUT;
    }
    /* The segment [lo, hi] of the speed grid and th in it, as slidingmode.surface_at. */
    sp = sc->speed_mps;
    if (sc->n_speeds == 1u || speed_mps <= sp[0]) {
        lo = hi = 0u;
    } else if (speed_mps >= sp[sc->n_speeds - 1u]) {
        lo = hi = sc->n_speeds - 1u;
    } else {
        lo = 0u;
        while (speed_mps >= sp[lo + 1u]) { /* stops before the last point: v < sp[n-1] */
            ++lo;
        }
        hi = lo + 1u;
        if (sc->interpolation == RD_SM_LINEAR_IN_INVERSE_SPEED) {
            /* (1/v - 1/v_lo) / (1/v_hi - 1/v_lo), with the header's tabulated inverses if any. */
            const rd_real_t *iv = sc->inverse_speed;
            rd_real_t i_lo = iv != NULL ? iv[lo] : RD_ONE / sp[lo];
            rd_real_t i_hi = iv != NULL ? iv[hi] : RD_ONE / sp[hi];
            th = (RD_ONE / speed_mps - i_lo) / (i_hi - i_lo);
        } else {
            th = (speed_mps - sp[lo]) / (sp[hi] - sp[lo]);
        }
    }
    w = RD_ONE - th;
    lo += model * sc->n_speeds; /* entry indices [model][speed] */
    hi += model * sc->n_speeds;
    if (sc->surface_is_common != 0u) {
        s_lo = s_hi = sc->surface;
    } else {
        s_lo = sc->surface + 4u * lo;
        s_hi = sc->surface + 4u * hi;
    }
    e_lo = sc->equivalent + 4u * lo;
    e_hi = sc->equivalent + 4u * hi;
    /* c = (1 - th) c_lo + th c_hi for every entry (c_lo exactly at th = 0), then the law. */
    for (k = 0u; k < 4u; ++k) {
        s = s + (w * s_lo[k] + th * s_hi[k]) * x[k];
        ueq = ueq + (w * e_lo[k] + th * e_hi[k]) * x[k];
    }
    g_lo = sc->switching_gain != NULL ? sc->switching_gain[lo] : sc->switching_gain_common;
    g_hi = sc->switching_gain != NULL ? sc->switching_gain[hi] : sc->switching_gain_common;
    g = w * g_lo + th * g_hi;
    z = s / sc->boundary_layer;
    sat = z > RD_ONE ? RD_ONE : (z < -RD_ONE ? -RD_ONE : z);
    *brake_force_n = sc->brake_force_per_input * (ueq - g * sat);
    return RD_OK;
}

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
 *
 * MISRA C:2012 (docs/misra.md): every function has one exit, every if ... else if chain ends in
 * an else, and every operand of a binary operator that is itself a binary expression is in
 * parentheses. The parentheses only make explicit the grouping C gives the expression anyway, so
 * the operations and their order are those of the Python reference. The remaining deviations are
 * marked at their site (an inline cppcheck suppression naming the deviation record RD-Dn) and
 * recorded in docs/misra.md.
 */
/* Contraction of a*b + c into a fused multiply-add would change the last bit of the costs (and
 * with it the switching instant at near-ties): off for GCC and clang here. Any other compiler
 * must be told to contract nothing (its option or pragma), and the build must say so with
 * -DRD_FP_CONTRACT_OFF_CONFIRMED (docs/firmware.md, "No fused multiply-add"). */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#elif !defined(RD_FP_CONTRACT_OFF_CONFIRMED)
#error "rolldesign_runtime.c: turn floating-point contraction (FMA) off for this file with your compiler's option or pragma, then define RD_FP_CONTRACT_OFF_CONFIRMED (docs/firmware.md)"
#endif

#include "rolldesign_runtime.h"

#define RD_ZERO ((rd_real_t)0)
#define RD_ONE ((rd_real_t)1)

static rd_real_t rd_abs(rd_real_t v) { return (v < RD_ZERO) ? -v : v; }

/* v - v is +0 for a finite v and NaN for NaN and +-inf, and NaN fails the comparison (no ==
 * on floats). (Relies on IEEE semantics: -ffast-math would fold it to 1.) */
static int rd_finite(rd_real_t v) { return (v - v) >= RD_ZERO; }

/* x > 0 and finite (NaN fails the first comparison). */
static int rd_positive_finite(rd_real_t v) { return (v > RD_ZERO) && rd_finite(v); }

/* |v| == 1, written as two comparisons (NaN fails them). */
static int rd_is_unit(rd_real_t v) { return (rd_abs(v) >= RD_ONE) && (rd_abs(v) <= RD_ONE); }

/* The stamp rd_init writes: the magic mixed with the config pointer's low 32 bits, so that a
 * state whose cfg member was overwritten does not pass for initialised. (No dereference: it is
 * checked before cfg is trusted.) */
static uint32_t rd_stamp_(const rd_config *cfg)
{
    /* cppcheck-suppress misra-c2012-11.4 ; deviation RD-D2 (docs/misra.md): the address is only hashed */
    return RD_STATE_MAGIC ^ (uint32_t)(uintptr_t)cfg;
}

/* rd_init ran on st (for the config st points at). */
static int rd_stamped_(const rd_state *st)
{
    return (st->cfg != NULL) && (st->stamp == rd_stamp_(st->cfg));
}

/* Stamped, and the selection is a model of the config: what rd_step needs before it indexes. */
static int rd_state_ok_(const rd_state *st)
{
    return rd_stamped_(st) && (st->cfg->n_models >= 1u) &&
           (st->cfg->n_models <= (unsigned int)RD_MAX_MODELS) && (st->selected < st->cfg->n_models);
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
        feasible = (st->cfg->gain_feasible != NULL) ? st->cfg->gain_feasible[sel] : 1u;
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
    return (u > limit) ? limit : ((u < -limit) ? -limit : u);
}

/* u = clip(GAIN_SIGN * gain[model] * a_y) (the header's law); sign * gain is exact. */
static inline rd_real_t rd_command_(const rd_config *cfg, unsigned int model, rd_real_t a_y_mps2)
{
    return rd_clip_((cfg->gain_sign * cfg->gain[model]) * a_y_mps2, cfg->max_brake_force_n);
}

/* The bank's constants: initial_model < n_models, p 1 or 2, Ts > 0, alpha, beta, tie tolerance,
 * hysteresis >= 0, 0 <= decay <= 1, the plausible bounds and the brake limit > 0, all finite. */
static int rd_bank_config_ok_(const rd_config *cfg)
{
    return (cfg->initial_model < cfg->n_models) &&
           ((cfg->error_power == 1u) || (cfg->error_power == 2u)) && (cfg->sample_time_s > RD_ZERO) &&
           (cfg->alpha >= RD_ZERO) && (cfg->beta >= RD_ZERO) && (cfg->decay >= RD_ZERO) &&
           (cfg->decay <= RD_ONE) && (cfg->tie_tolerance >= RD_ZERO) && (cfg->hysteresis >= RD_ZERO) &&
           rd_finite(cfg->sample_time_s) && rd_finite(cfg->alpha) && rd_finite(cfg->beta) &&
           rd_finite(cfg->tie_tolerance) && rd_finite(cfg->hysteresis) &&
           rd_positive_finite(cfg->plausible_max_abs_ay_mps2) &&
           rd_positive_finite(cfg->plausible_max_abs_roll_rad) &&
           rd_positive_finite(cfg->max_brake_force_n);
}

/* The proportional law's constants (a config with gains): gain_sign +-1, threshold >= 0 and
 * finite, a known activation law. */
static int rd_gain_config_ok_(const rd_config *cfg)
{
    return rd_is_unit(cfg->gain_sign) && (cfg->activation_threshold_mps2 >= RD_ZERO) &&
           rd_finite(cfg->activation_threshold_mps2) &&
           ((cfg->activation_law == RD_ACTIVATION_ACCEL_THRESHOLD) ||
            (cfg->activation_law == RD_ACTIVATION_ROLL_LTR));
}

/* The roll_ltr law's tables and constants: RD_ERR_NULL without the roll tables, RD_ERR_CONFIG
 * unless the levels and m g T are finite, 0 <= off level <= on level and m g T > 0. */
static rd_status rd_roll_ltr_config_(const rd_config *cfg)
{
    rd_status s = RD_OK;
    if ((cfg->roll_stiffness == NULL) || (cfg->roll_damping == NULL)) {
        s = RD_ERR_NULL;
    } else if (!rd_finite(cfg->ltr_on_level) || !rd_finite(cfg->ltr_off_level) ||
               !rd_finite(cfg->ltr_mgt_n) || !(cfg->ltr_off_level >= RD_ZERO) ||
               !(cfg->ltr_off_level <= cfg->ltr_on_level) || !(cfg->ltr_mgt_n > RD_ZERO)) {
        s = RD_ERR_CONFIG;
    } else {
        s = RD_OK;
    }
    return s;
}

/* ---- Table integrity: CRC-32 (IEEE 802.3) ---------------------------------------------------
 * Reflected polynomial 0xEDB88320, initial value 0xFFFFFFFF, final XOR 0xFFFFFFFF (zlib's
 * crc32), bit by bit: no lookup table (a few hundred table bytes to check at start-up). Each
 * element of a table is fed least significant byte first, whatever the target's byte order, so
 * that every target computes the CRC rolldesign computes over the little-endian IEEE-754 bytes
 * (the float's byte order is taken to be the integers', as on every current target). */
#define RD_CRC32_INIT 0xFFFFFFFFu
#define RD_CRC32_POLY 0xEDB88320u

/* 1 on a little-endian target: the first byte of the integer 1 is 1. */
static int rd_little_endian_(void)
{
    const uint32_t one = 1u;
    const unsigned char *b = (const unsigned char *)&one;
    return (b[0] == 1u) ? 1 : 0;
}

/* The CRC register after one more byte. */
static uint32_t rd_crc32_byte_(uint32_t crc, unsigned char byte)
{
    uint32_t c = crc ^ (uint32_t)byte;
    unsigned int k;
    for (k = 0u; k < 8u; ++k) {
        if ((c & 1u) != 0u) {
            c = (c >> 1u) ^ RD_CRC32_POLY;
        } else {
            c = c >> 1u;
        }
    }
    return c;
}

/* The CRC register after `count` elements of `width` bytes each (1, 4 or 8: a power of two),
 * the bytes of the table object at `bytes` (NULL: nothing), each element least significant byte
 * first: on a big-endian target byte k of an element is at k ^ (width - 1). */
static uint32_t rd_crc32_table_(uint32_t crc, const unsigned char *bytes, size_t count, size_t width)
{
    uint32_t c = crc;
    size_t j;
    if (bytes != NULL) {
        const size_t swap = (rd_little_endian_() != 0) ? 0u : (width - 1u);
        for (j = 0u; j < (count * width); ++j) {
            c = rd_crc32_byte_(c, bytes[j ^ swap]);
        }
    }
    return c;
}

/* The CRC-32 of `n` tables, in order: table t is count[t] elements of width[t] bytes at bytes[t]
 * (NULL: nothing). One loop over a list, so that the byte loop is in the code once. */
static uint32_t rd_crc32_tables_(const unsigned char *const bytes[], const size_t count[],
                                 const size_t width[], size_t n)
{
    uint32_t c = RD_CRC32_INIT;
    size_t t;
    for (t = 0u; t < n; ++t) {
        c = rd_crc32_table_(c, bytes[t], count[t], width[t]);
    }
    return c ^ RD_CRC32_INIT;
}

/* The CRC-32 of the tables cfg points at (PREFIX_TABLE_CRC32 or PREFIX_BANK_CRC32; n_models
 * already checked): ad, bd, cg_height_m, roll_stiffness, roll_damping, gain, gain_feasible. */
static uint32_t rd_config_crc32_(const rd_config *cfg)
{
    const size_t n = (size_t)cfg->n_models;
    const size_t w = sizeof(rd_real_t);
    const unsigned char *const bytes[7] = {
        (const unsigned char *)cfg->ad, (const unsigned char *)cfg->bd,
        (const unsigned char *)cfg->cg_height_m, (const unsigned char *)cfg->roll_stiffness,
        (const unsigned char *)cfg->roll_damping, (const unsigned char *)cfg->gain, cfg->gain_feasible};
    const size_t count[7] = {4u * n, 2u * n, n, n, n, n, n};
    const size_t width[7] = {w, w, w, w, w, w, 1u};
    return rd_crc32_tables_(bytes, count, width, 7u);
}

/* What rd_reset does to a stamped state (rd_init calls it after stamping). */
static void rd_reset_state_(rd_state *st)
{
    unsigned int i;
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
}

rd_status rd_init(rd_state *st, const rd_config *cfg)
{
    rd_status s;
    if ((st == NULL) || (cfg == NULL) || (cfg->ad == NULL) || (cfg->bd == NULL) ||
        (cfg->cg_height_m == NULL)) {
        s = RD_ERR_NULL;
    } else if (cfg->schema_version != (unsigned int)RD_SCHEMA_VERSION) {
        s = RD_ERR_SCHEMA;
    } else if ((cfg->n_models == 0u) || (cfg->n_models > (unsigned int)RD_MAX_MODELS)) {
        s = RD_ERR_CAPACITY;
    } else if (!rd_bank_config_ok_(cfg)) {
        s = RD_ERR_CONFIG;
    } else if ((cfg->gain != NULL) && !rd_gain_config_ok_(cfg)) {
        s = RD_ERR_CONFIG;
    } else if ((cfg->gain != NULL) && (cfg->activation_law == RD_ACTIVATION_ROLL_LTR)) {
        s = rd_roll_ltr_config_(cfg);
    } else {
        s = RD_OK;
    }
    if ((s == RD_OK) && (rd_config_crc32_(cfg) != cfg->table_crc32)) {
        s = RD_ERR_CRC; /* the tables are not the ones the header was generated with */
    }
    if (s == RD_OK) {
        st->cfg = cfg;
        st->stamp = rd_stamp_(cfg);
        rd_reset_state_(st);
    }
    return s;
}

rd_status rd_reset(rd_state *st)
{
    rd_status s;
    if (st == NULL) {
        s = RD_ERR_NULL;
    } else if (!rd_stamped_(st)) {
        s = RD_ERR_STATE;
    } else {
        rd_reset_state_(st);
        s = RD_OK;
    }
    return s;
}

/* (6) LTR = -2 (c phi_dot + k phi) / (m g T); -2 * () is exact. Inlined into rd_step (its hot
 * path makes no call: docs/firmware.md's cycle estimate), checked once by the public function. */
static inline rd_real_t ltr_estimate_(const rd_config *cfg, unsigned int model, rd_real_t phi_rad,
                                      rd_real_t phi_dot_radps)
{
    return (-((rd_real_t)2 * ((cfg->roll_damping[model] * phi_dot_radps) +
                              (cfg->roll_stiffness[model] * phi_rad)))) /
           cfg->ltr_mgt_n;
}

rd_real_t rd_ltr_estimate(const rd_config *cfg, unsigned int model, rd_real_t phi_rad,
                          rd_real_t phi_dot_radps)
{
    rd_real_t ltr = RD_ZERO;
    if ((cfg != NULL) && (cfg->roll_stiffness != NULL) && (cfg->roll_damping != NULL) &&
        (model < cfg->n_models)) {
        ltr = ltr_estimate_(cfg, model, phi_rad, phi_dot_radps);
    }
    return ltr;
}

rd_real_t rd_proportional_command(const rd_config *cfg, unsigned int model, rd_real_t a_y_mps2,
                                  unsigned char *active)
{
    rd_real_t u = RD_ZERO;
    unsigned char on = 0u;
    if ((cfg != NULL) && (cfg->gain != NULL) && (model < cfg->n_models) &&
        (rd_abs(a_y_mps2) > cfg->activation_threshold_mps2)) {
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
    unsigned int next = current;
    rd_real_t thr;
    thr = jmin + cfg->tie_tolerance;
    for (i = 0u; i < cfg->n_models; ++i) {
        if (j[i] <= thr) {
            cand = i;
            break;
        }
    }
    if ((cand < cfg->n_models) && (cand != current) && (held >= (uint32_t)cfg->min_dwell_samples) &&
        (j[cand] < (j[current] - cfg->hysteresis))) {
        next = cand;
    }
    return next;
}

/* An accepted sample (rd_step after its checks and the gate): the bank (8)-(10), then the
 * activation law and the command. Inlined: rd_step's hot path makes no call. */
static inline void rd_accept_(rd_state *st, rd_real_t a_y_mps2, rd_real_t phi_rad, rd_output *out)
{
    const rd_config *cfg = st->cfg;
    unsigned int i;
    unsigned int next;
    rd_real_t decay = cfg->decay;
    rd_real_t ts = cfg->sample_time_s;
    rd_real_t alpha = cfg->alpha;
    rd_real_t beta = cfg->beta;
    rd_real_t shift = st->cost_min; /* min_j I_j after the previous accepted sample */
    rd_real_t imin = RD_ZERO;
    rd_real_t jmin = RD_ZERO;
    unsigned char on = 0u;
    rd_real_t phi_dot_prior[RD_MAX_MODELS]; /* x_i[1] before the advance (roll_ltr's estimate) */

    for (i = 0u; i < cfg->n_models; ++i) {
        const rd_real_t *a = cfg->ad[i];
        const rd_real_t *b = cfg->bd[i];
        rd_real_t x0 = st->x[i][0];
        rd_real_t x1 = st->x[i][1];
        phi_dot_prior[i] = x1;
        /* (8) e = phi_measured - phi_model, the model predicted from samples < n. */
        rd_real_t e = phi_rad - x0;
        rd_real_t ep = (cfg->error_power == 1u) ? rd_abs(e) : (e * e);
        /* (9) I = decay (I - shift) + Ts |e|^p;  J = alpha |e|^p + beta I. Subtracting the
         * previous minimum from every I is a common shift: no decision of (10) changes, and the
         * costs stay near 0, where the increments are resolved, for a drive of any length. */
        rd_real_t ci = (decay * (st->cost_i[i] - shift)) + (ts * ep);
        rd_real_t cj = (alpha * ep) + (beta * ci);
        st->cost_i[i] = ci;
        st->cost_j[i] = cj;
        if ((i == 0u) || (ci < imin)) {
            imin = ci;
        }
        if ((i == 0u) || (cj < jmin)) {
            jmin = cj;
        }
        /* (7) x <- Ad x + Bd a_y (the decision below does not read x). */
        st->x[i][0] = (a[0] * x0) + (a[1] * x1) + (b[0] * a_y_mps2);
        st->x[i][1] = (a[2] * x0) + (a[3] * x1) + (b[1] * a_y_mps2);
    }
    st->cost_min = imin;
    /* (10) */
    next = rd_switch(cfg, st->cost_j, jmin, st->selected, st->held);
    out->switched = (next != st->selected) ? 1u : 0u;
    if (next != st->selected) {
        st->held = 0u;
    } else if (st->held != UINT32_MAX) {
        ++st->held;
    } else {
        /* held saturates at UINT32_MAX (only held < MIN_DWELL_SAMPLES is ever tested) */
    }
    st->selected = next;

    out->selected = next;
    out->cg_height_m = cfg->cg_height_m[next];
    out->ltr_estimate = RD_ZERO;
    if ((cfg->gain != NULL) && (cfg->activation_law == RD_ACTIVATION_ROLL_LTR)) {
        /* The roll_ltr law: hysteresis on |ltr| and the minimum on-time (rd_config). */
        /* (rd_init checked the roll tables; next < n_models) */
        rd_real_t ltr = ltr_estimate_(cfg, next, phi_rad, phi_dot_prior[next]);
        rd_real_t al = rd_abs(ltr);
        if (st->law_on == 0u) {
            if (al >= cfg->ltr_on_level) {
                st->law_on = 1u;
                st->on_held = 0u;
            }
        } else if ((al < cfg->ltr_off_level) && (st->on_held >= (uint32_t)cfg->min_on_samples)) {
            st->law_on = 0u;
        } else {
            /* on, and it stays on */
        }
        if ((st->law_on != 0u) && (st->on_held != UINT32_MAX)) {
            ++st->on_held;
        }
        out->ltr_estimate = ltr;
        on = st->law_on;
        /* u = clip(GAIN_SIGN * gain[sel] * a_y) while on. */
        out->brake_force_n = (on != 0u) ? rd_command_(cfg, next, a_y_mps2) : RD_ZERO;
    } else if ((cfg->gain != NULL) && (rd_abs(a_y_mps2) > cfg->activation_threshold_mps2)) {
        /* The threshold law (13), as rd_proportional_command (written out: no call on the hot
         * path; next < n_models). */
        on = 1u;
        out->brake_force_n = rd_command_(cfg, next, a_y_mps2);
    } else {
        out->brake_force_n = RD_ZERO;
    }
    out->active = on;
    out->gain_feasible = (cfg->gain_feasible != NULL) ? cfg->gain_feasible[next] : 1u;
}

rd_status rd_step(rd_state *st, rd_real_t a_y_mps2, rd_real_t phi_rad, rd_output *out)
{
    rd_status s;
    if (out == NULL) {
        s = RD_ERR_NULL;
    } else if (st == NULL) {
        rd_safe_output_(out, NULL);
        s = RD_ERR_NULL;
    } else if (!rd_state_ok_(st)) {
        rd_safe_output_(out, NULL);
        s = RD_ERR_STATE;
    } else if (!(rd_abs(a_y_mps2) <= st->cfg->plausible_max_abs_ay_mps2) ||
               !(rd_abs(phi_rad) <= st->cfg->plausible_max_abs_roll_rad)) {
        /* The plausibility gate, before anything is computed: |v| <= bound is false for NaN too,
         * and for +-inf. A rejected sample is counted and changes nothing else. */
        if (st->rejected != UINT32_MAX) {
            ++st->rejected;
        }
        rd_safe_output_(out, st);
        s = (rd_finite(a_y_mps2) && rd_finite(phi_rad)) ? RD_ERR_IMPLAUSIBLE : RD_ERR_INPUT;
    } else {
        rd_accept_(st, a_y_mps2, phi_rad, out);
        s = RD_OK;
    }
    return s;
}

/* ---- Sliding mode -------------------------------------------------------------------------- */
/* The speed grid: finite, > 0, strictly increasing; the tabulated inverses (if any) finite, > 0,
 * strictly decreasing. */
static int rd_speeds_ok_(const rd_sliding_config *sc)
{
    unsigned int i;
    int ok = 1;
    const rd_real_t *sp = sc->speed_mps;
    const rd_real_t *iv = sc->inverse_speed;
    for (i = 0u; i < sc->n_speeds; ++i) {
        if (!rd_finite(sp[i]) || !(sp[i] > RD_ZERO) || ((i > 0u) && !(sp[i] > sp[i - 1u])) ||
            ((iv != NULL) &&
             (!rd_finite(iv[i]) || !(iv[i] > RD_ZERO) || ((i > 0u) && !(iv[i] < iv[i - 1u]))))) {
            ok = 0;
            break;
        }
    }
    return ok;
}

/* The switching gains: G >= 0 and finite (the common one, or every entry of the table). */
static int rd_switching_gains_ok_(const rd_sliding_config *sc)
{
    unsigned int i;
    unsigned int n;
    int ok = 1;
    if (sc->switching_gain == NULL) {
        if (!(sc->switching_gain_common >= RD_ZERO) || !rd_finite(sc->switching_gain_common)) {
            ok = 0;
        }
    } else {
        n = sc->n_models * sc->n_speeds;
        for (i = 0u; i < n; ++i) {
            if (!(sc->switching_gain[i] >= RD_ZERO) || !rd_finite(sc->switching_gain[i])) {
                ok = 0;
                break;
            }
        }
    }
    return ok;
}

/* The CRC-32 of the tables sc points at (PREFIX_SM_CRC32 or PREFIX_SM_ROBUST_CRC32; the
 * dimensions already checked): speeds, inverse speeds, S, E, G in that order. */
static uint32_t rd_sliding_crc32_(const rd_sliding_config *sc)
{
    const size_t ns = (size_t)sc->n_speeds;
    const size_t rows = (size_t)sc->n_models * ns;
    const size_t w = sizeof(rd_real_t);
    const unsigned char *const bytes[5] = {
        (const unsigned char *)sc->speed_mps, (const unsigned char *)sc->inverse_speed,
        (const unsigned char *)sc->surface, (const unsigned char *)sc->equivalent,
        (const unsigned char *)sc->switching_gain};
    const size_t count[5] = {ns, ns, (sc->surface_is_common != 0u) ? 4u : (4u * rows), 4u * rows, rows};
    const size_t width[5] = {w, w, w, w, w};
    return rd_crc32_tables_(bytes, count, width, 5u);
}

rd_status rd_sliding_check(const rd_sliding_config *sc)
{
    rd_status s;
    if ((sc == NULL) || (sc->speed_mps == NULL) || (sc->surface == NULL) || (sc->equivalent == NULL)) {
        s = RD_ERR_NULL;
    } else if (sc->schema_version != (unsigned int)RD_SCHEMA_VERSION) {
        s = RD_ERR_SCHEMA;
    } else if ((sc->n_models == 0u) || (sc->n_speeds == 0u)) {
        s = RD_ERR_CAPACITY;
    } else if (!rd_finite(sc->brake_force_per_input) || !(sc->boundary_layer > RD_ZERO) ||
               !rd_finite(sc->boundary_layer) || (sc->surface_is_common > 1u) ||
               ((sc->interpolation != RD_SM_LINEAR_IN_SPEED) &&
                (sc->interpolation != RD_SM_LINEAR_IN_INVERSE_SPEED))) {
        s = RD_ERR_CONFIG;
    } else if (!rd_speeds_ok_(sc) || !rd_switching_gains_ok_(sc)) {
        s = RD_ERR_CONFIG;
    } else if (rd_sliding_crc32_(sc) != sc->table_crc32) {
        s = RD_ERR_CRC; /* the tables are not the ones the header was generated with */
    } else {
        s = RD_OK;
    }
    return s;
}

/* The sliding-mode law for checked arguments (rd_sliding_command). */
static rd_real_t rd_sliding_law_(const rd_sliding_config *sc, unsigned int model, rd_real_t speed_mps,
                                 const rd_real_t x[4])
{
    unsigned int lo;
    unsigned int hi;
    unsigned int k;
    rd_real_t th = RD_ZERO;
    rd_real_t w;
    rd_real_t s = RD_ZERO;
    rd_real_t ueq = RD_ZERO;
    rd_real_t g_lo;
    rd_real_t g_hi;
    rd_real_t g;
    rd_real_t z;
    rd_real_t sat;
    const rd_real_t *sp = sc->speed_mps;
    const rd_real_t *s_lo;
    const rd_real_t *s_hi;
    const rd_real_t *e_lo;
    const rd_real_t *e_hi;

    /* The segment [lo, hi] of the speed grid and th in it, as slidingmode.surface_at. */
    if ((sc->n_speeds == 1u) || (speed_mps <= sp[0])) {
        lo = 0u;
        hi = 0u;
    } else if (speed_mps >= sp[sc->n_speeds - 1u]) {
        lo = sc->n_speeds - 1u;
        hi = lo;
    } else {
        lo = 0u;
        while (speed_mps >= sp[lo + 1u]) { /* stops before the last point: v < sp[n-1] */
            ++lo;
        }
        hi = lo + 1u;
        if (sc->interpolation == RD_SM_LINEAR_IN_INVERSE_SPEED) {
            /* (1/v - 1/v_lo) / (1/v_hi - 1/v_lo), with the header's tabulated inverses if any. */
            const rd_real_t *iv = sc->inverse_speed;
            rd_real_t i_lo = (iv != NULL) ? iv[lo] : (RD_ONE / sp[lo]);
            rd_real_t i_hi = (iv != NULL) ? iv[hi] : (RD_ONE / sp[hi]);
            th = ((RD_ONE / speed_mps) - i_lo) / (i_hi - i_lo);
        } else {
            th = (speed_mps - sp[lo]) / (sp[hi] - sp[lo]);
        }
    }
    w = RD_ONE - th;
    lo += model * sc->n_speeds; /* entry indices [model][speed] */
    hi += model * sc->n_speeds;
    if (sc->surface_is_common != 0u) {
        s_lo = sc->surface;
        s_hi = sc->surface;
    } else {
        s_lo = &sc->surface[4u * lo];
        s_hi = &sc->surface[4u * hi];
    }
    e_lo = &sc->equivalent[4u * lo];
    e_hi = &sc->equivalent[4u * hi];
    /* c = (1 - th) c_lo + th c_hi for every entry (c_lo exactly at th = 0), then the law. */
    for (k = 0u; k < 4u; ++k) {
        s = s + (((w * s_lo[k]) + (th * s_hi[k])) * x[k]);
        ueq = ueq + (((w * e_lo[k]) + (th * e_hi[k])) * x[k]);
    }
    g_lo = (sc->switching_gain != NULL) ? sc->switching_gain[lo] : sc->switching_gain_common;
    g_hi = (sc->switching_gain != NULL) ? sc->switching_gain[hi] : sc->switching_gain_common;
    g = (w * g_lo) + (th * g_hi);
    z = s / sc->boundary_layer;
    sat = (z > RD_ONE) ? RD_ONE : ((z < -RD_ONE) ? -RD_ONE : z);
    return sc->brake_force_per_input * (ueq - (g * sat));
}

rd_status rd_sliding_command(const rd_sliding_config *sc, unsigned int model, rd_real_t speed_mps,
                             const rd_real_t x[4], rd_real_t *brake_force_n)
{
    rd_status s;
    if (brake_force_n == NULL) {
        s = RD_ERR_NULL;
    } else {
        *brake_force_n = RD_ZERO;
        if ((sc == NULL) || (x == NULL) || (sc->speed_mps == NULL) || (sc->surface == NULL) ||
            (sc->equivalent == NULL)) {
            s = RD_ERR_NULL;
        } else if (sc->n_speeds == 0u) {
            s = RD_ERR_CAPACITY;
        } else if (model >= sc->n_models) {
            s = RD_ERR_INDEX;
        } else if (!rd_finite(speed_mps) || !(speed_mps > RD_ZERO) || !rd_finite(x[0]) ||
                   !rd_finite(x[1]) || !rd_finite(x[2]) || !rd_finite(x[3])) {
            s = RD_ERR_INPUT;
        } else {
            /* Finite but huge states can overflow the law (s or u_eq to +-inf, then inf - inf):
               such a command is refused like a non-finite input, the output stays 0. */
            rd_real_t u = rd_sliding_law_(sc, model, speed_mps, x);
            if (!rd_finite(u)) {
                s = RD_ERR_INPUT;
            } else {
                *brake_force_n = u;
                s = RD_OK;
            }
        }
    }
    return s;
}

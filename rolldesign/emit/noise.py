"""The noise model of the artifacts (used by ``rolldesign check`` and ``synth``, after the emitters):
for every number the emitters write, how far it may move between two machines that run the same
spec with the same code, and why.

The same design computed on another CPU differs in the last bits: OpenBLAS picks its kernels by
CPU (and numpy's and Clarabel's linear algebra go through it), so sums are taken in other orders.
The amount depends on how each quantity is computed, so each has its own allowance, derived from
the computation (docs/golden.md has the table with the measurements behind it):

``exact``
    Copied from the spec or chosen from a finite set (spec values, grid values, design speeds,
    the binding scenario's fraction and speed, indices): no arithmetic that BLAS touches. 0.
``closed_form``
    A few elementary operations, or a dense factorisation of a matrix of order <= 5 (the models'
    A and B, the ZOH ``expm`` of the 3x3 augmented matrix, the cost decay, the sliding mode's
    input column): ``CLOSED_FORM_ULPS`` units in the last place of the largest element of the
    array (backward-stable algorithms of order n err by a small multiple of n eps relative to the
    matrix norm; measured: at most 1 eps over eight OpenBLAS kernels).
``linear_algebra``
    A solve whose forward error is the condition number times eps: pole placement (K of
    ``gain_method: pole_placement``). ``LINEAR_ALGEBRA_RTOL`` relative to the array's largest
    element: condition numbers up to about 1e4 (the design rejects placements worse than 1e-6).
``simulation``
    A peak |LTR_d| (or a peak brake force |u|) of an RK4 run of N steps: rounding accumulates at
    most linearly in the steps of a stable recursion, so N eps relative (measured: at most 10 eps
    at N = 10 000).
``certified``
    The L1 bound of ``gains.l1_norm``, accurate to its ``rel_tol`` (1e-9) by construction: a
    change of the sampled horizon (a decision on a noisy tail estimate) may move it by that.
``bisection``
    A gain: the top of the final bisection bracket, a dyadic fraction of ``gain_max``, exact in
    binary as long as every decision falls the same way; ``CLOSED_FORM_ULPS`` ulps of the gain.
    A decision that flips (a peak within 1e-12 of the limit at a midpoint) moves the gain by a
    whole bisection step and is reported: that is a change of meaning, however it came about.
``time``
    The time of a sampled peak: one ``design.time_step_s`` (two samples within noise of each
    other may swap as the argmax).
``lmi``
    Everything computed from an LMI solution (P, S = B^T P, the equivalent control row, the
    switching gain, the sliding poles, the reaching ratio, the margins and certificates): the
    interior-point method stops where its residuals are below ``sliding_mode.solver``'s
    tolerances, along a path that depends on the BLAS kernels. The solution then moves by the
    residual times the condition number of the KKT system at the solution; the balanced LMIs of
    rolldesign keep that below 1e3, so ``LMI_FACTOR * max(tol_gap_abs, tol_gap_rel, tol_feas)``
    relative to the array's largest element (measured: 3.4e-7 at most, against 1e-5 with the
    default tolerances 1e-8).

A float32 literal of the header may in addition differ by one float32 ulp: a value within its
allowance of a float32 rounding boundary rounds to either neighbour.

The A2L (``N/N.a2l``) holds no table values, only each object's limits and its axis's limits:
spec values (the grid's ends, the bisection's ``gain_max`` rounded up to the table type), the
ranges the runtime accepts, or the table type's range. They are ``exact``: the file is the same
on every machine, and a limit that moves is a change of the spec.

Strings, integers, booleans, keys, list lengths and all text of the header other than numbers
are structure and must be identical (the spec's SHA-256 among them: any spec change is a change).
Numbers inside comments and messages are printed rounded, so they may differ by one unit of
their last printed digit.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

CLOSED_FORM_ULPS = 16.0
LINEAR_ALGEBRA_RTOL = 1e-11
LMI_FACTOR = 1e3
EPS = 2.0**-52


@dataclass(frozen=True)
class Allowance:
    """How far one number may move as floating-point noise.

    ``rel`` is relative to the largest magnitude of the array holding the number (a scalar is its
    own array); ``abs_`` is added (e.g. one time step). ``kind`` names the class (module docstring).
    """

    kind: str
    rel: float
    abs_: float = 0.0

    def limit(self, scale: float) -> float:
        return self.rel * scale + self.abs_


@dataclass(frozen=True)
class NoiseModel:
    """Allowances of one design's artifacts: JSON paths and header symbols -> ``Allowance``.

    ``json_rules``: (regex on the JSON path with list indices written ``[]``, class name),
    first match wins. ``header_rules``: (regex on the C symbol without the vehicle prefix,
    lower-cased, class name). ``a2l_rules``: (regex on ``kind.symbol`` of the A2L object holding
    the number, kind and symbol lower-cased, the symbol without the prefix, ``.axis_descr``
    appended inside its axis: ``characteristic.gain.axis_descr``, class name).
    ``classes``: class name -> Allowance.
    """

    classes: dict[str, Allowance]
    json_rules: tuple[tuple[re.Pattern, str], ...]
    header_rules: tuple[tuple[re.Pattern, str], ...]
    a2l_rules: tuple[tuple[re.Pattern, str], ...] = ()

    def for_json(self, path: str) -> Allowance | None:
        """The allowance of the number at ``path`` (indices as ``[]``), None if unclassified."""
        for rx, kind in self.json_rules:
            if rx.fullmatch(path):
                return self.classes[kind]
        return None

    def for_symbol(self, symbol: str) -> Allowance | None:
        for rx, kind in self.header_rules:
            if rx.fullmatch(symbol):
                return self.classes[kind]
        return None

    def for_a2l(self, key: str) -> Allowance | None:
        """The allowance of a number of the A2L object ``key`` (``characteristic.gain``), None if
        unclassified."""
        for rx, kind in self.a2l_rules:
            if rx.fullmatch(key):
                return self.classes[kind]
        return None


def _rules(pairs) -> tuple[tuple[re.Pattern, str], ...]:
    return tuple((re.compile(rx), kind) for rx, kind in pairs)


# JSON paths (indices as []) -> class. Every float path of the bundled specs' JSON is listed
# (tests/test_golden.py checks that none is unclassified, so a new quantity must be placed here).
_JSON_RULES = _rules([
    (r"vehicle\..*|grid\..*", "exact"),
    (r"estimator\.(alpha|beta|sample_time_s|forgetting_factor_per_s)", "exact"),
    (r"estimator\.plausible\.(max_abs_ay_mps2|max_abs_roll_rad)", "exact"),
    (r"estimator\.models\[\]\.(cg_height_m|roll_stiffness_nm_per_rad|roll_damping_nms_per_rad)", "exact"),
    (r"estimator\.(decay_per_sample|tie_tolerance|hysteresis)", "closed_form"),
    (r"estimator\.models\[\]\.(a_continuous|b_continuous|ad|bd)(\[\])*", "closed_form"),
    (r"gains\.(activation_threshold_mps2|ltr_limit|ltr_margin|max_brake_force_n)", "exact"),
    (r"gains\.activation\.(on_level|off_level|min_on_time_s)", "exact"),
    (r"gains\.activation\.ltr_mgt_n", "closed_form"),
    (r"gains\.brake_capacity_n", "closed_form"),  # mu m g / 2
    (r"gains\.entries\[\]\.(cg_height_m|roll_stiffness_nm_per_rad|roll_damping_nms_per_rad)", "exact"),
    (r"gains\.entries\[\]\.(gain|gain_physical)", "bisection"),
    (r"gains\.entries\[\]\.(peak_ltr_simulation|peak_ltr_uncontrolled|peak_brake_force_n)", "simulation"),
    (r"gains\.entries\[\]\.peak_ltr_certified", "certified"),
    (r"gains\.entries\[\]\.peak_ltr_certified_speed_mps", "exact"),
    (r"gains\.entries\[\]\.binding_scenario\.(steering_fraction|speed_mps)", "exact"),
    (r"gains\.entries\[\]\.binding_scenario\.t_peak_s", "time"),
    # (copied from the spec's verification record, which is text: the same on every machine)
    (r"gains\.entries\[\]\.verification\..*", "exact"),
    (r"sliding_mode\.(boundary_layer|decay_rate_per_s|eps0|f_bar|lmi_margin|speeds_mps(\[\])?)", "exact"),
    (r"sliding_mode\.(b\[\]|brake_force_per_input)", "closed_form"),
    (r"sliding_mode\.scaling\.(state_scale\[\]|input_scale)", "closed_form"),
    (r"sliding_mode\.(scheduled|robust)\.vertex_inverse_speed\[\]\[\]", "closed_form"),
    (r"sliding_mode\.(scheduled|robust)\.points\[\]\.speed_mps", "exact"),
    (r"sliding_mode\.(scheduled|robust)\.points\[\]\.k\[\]", "gain_k"),
    (r"sliding_mode\.(scheduled|robust)\.points\[\]\.(p\[\]\[\]|s_row\[\]|eq_row\[\]|switching_gain|"
     r"verified_min_eig_p|verified_max_eig_lyapunov|sliding_poles\[\]\[\]|reaching_ratio|"
     r"certificate_balanced\.\w+)", "lmi"),
    (r"sliding_mode\.(scheduled|robust)\.certificate_common_p\.\w+", "lmi"),
])

# Header symbols (prefix removed, lower-cased) -> class.
_HEADER_RULES = _rules([
    (r"ltr_limit|max_brake_force_n|sample_time_s|mmst_(alpha|beta|lambda_per_s)", "exact"),
    (r"plausible_max_abs_(ay_mps2|roll_rad)", "exact"),
    (r"mmst_(decay|tie_tolerance|hysteresis)", "closed_form"),
    (r"bank_(ad|bd)", "closed_form"),
    (r"bank_(cg_height_m|roll_stiffness|roll_damping)", "exact"),
    (r"activation_threshold_mps2", "exact"),
    (r"ltr_(on|off)_level", "exact"),
    (r"ltr_mgt_n", "closed_form"),
    (r"gain", "bisection"),
    (r"gain_peak_ltr", "simulation"),
    (r"sm_(speed_mps|boundary_layer)", "exact"),
    (r"sm_(inverse_speed|brake_force_per_input)", "closed_form"),
    (r"sm_k", "gain_k"),
    (r"sm_(robust_)?(s_row|eq_row|switching_gain)|sm_switching_gain_table", "lmi"),
])


# A2L objects (kind.symbol, prefix removed, lower-cased) -> class. Their numbers are limits
# (rolldesign.emit.a2l): copies of spec values or constants, never a computed table value.
# tests/test_golden.py checks that every float of the bundled specs' A2L has a class.
_A2L_RULES = _rules([
    # the CG-height axis and the per-model curves over it: the grid's ends; the gain's upper
    # limit: design.bisection.gain_max rounded up to the table type
    (r"axis_pts\.bank_cg_height_m", "exact"),
    (r"characteristic\.(gain|gain_peak_ltr|gain_feasible)(\.axis_descr)?", "exact"),
    # the bank's tables: the grid's ends, or the table type's range
    (r"characteristic\.bank_(ad|bd|cg_height_m|roll_stiffness|roll_damping)", "exact"),
    # #define constants: the ranges rd_init accepts (0 .. 1 for the decay and the LTR levels)
    (r"characteristic\.(sample_time_s|mmst_\w+|initial_model|ltr_limit|max_brake_force_n)", "exact"),
    (r"characteristic\.plausible_max_abs_(ay_mps2|roll_rad)", "exact"),
    (r"characteristic\.(activation_threshold_mps2|ltr_(on|off)_level|min_on_samples|ltr_mgt_n)", "exact"),
    # sliding mode: the design speeds' ends, or the table type's range
    (r"characteristic\.sm_\w+", "exact"),
])


def noise_model(design) -> NoiseModel:
    """The allowances of ``design``'s artifacts (module docstring), from its spec's settings."""
    spec = design.spec
    classes = {
        "exact": Allowance("exact", 0.0),
        "closed_form": Allowance("closed_form", CLOSED_FORM_ULPS * EPS),
        "linear_algebra": Allowance("linear_algebra", LINEAR_ALGEBRA_RTOL),
        "bisection": Allowance("bisection", CLOSED_FORM_ULPS * EPS),
        "certified": Allowance("certified", 1e-9),
    }
    d = spec.design
    if d is not None:
        n_steps = max(1, math.ceil(d.duration_s / d.time_step_s))
        classes["simulation"] = Allowance("simulation", n_steps * EPS)
        classes["time"] = Allowance("time", CLOSED_FORM_ULPS * EPS, d.time_step_s)
    else:  # no gains section: these classes label nothing
        classes["simulation"] = Allowance("simulation", 0.0)
        classes["time"] = Allowance("time", 0.0)
    sol = spec.sliding_mode.solver
    classes["lmi"] = Allowance("lmi", LMI_FACTOR * max(sol.tol_gap_abs, sol.tol_gap_rel, sol.tol_feas))
    # K is placed (a linear solve) or comes out of the synthesis LMI (15).
    k_kind = "linear_algebra" if spec.sliding_mode.gain_method == "pole_placement" else "lmi"
    classes["gain_k"] = classes[k_kind]
    return NoiseModel(classes=classes, json_rules=_JSON_RULES, header_rules=_HEADER_RULES, a2l_rules=_A2L_RULES)

"""Adversarial verification (a stage after the design, behind `rolldesign verify`): for every grid
point, speed and designed controller, a global search on the batched simulator
(``rolldesign.analysis.adversary``) and an optimal control problem refining its best starts search the
steering input within the angle and rate limits that maximises peak |LTR_d|, and every input is
re-simulated with the exact switched closed loop of ``rolldesign.sim.kernel``; that exact peak is the
result. For each breaking controlled gain law, ``adversary.levers`` names what would hold its
worst input.

Starts (``verify.starts``): ``design_worst``, ``l1`` and ``global`` (one per run of the global
search, ``global1`` ...); ``verify.refine`` chooses which of them IPOPT refines: ``all``, ``best``
(the highest exact peak) or ``none`` (no OCP is built: casadi is not even imported). The global
search covers the gain laws only (the batched simulator has no sliding-mode law).

casadi is imported here only, inside the functions that need it (``rolldesign --help`` stays fast);
matplotlib only inside ``verify_files``. docs/verify.md explains every choice; in short:

Plant and law (the design's own reading, ``rolldesign.sim.kernel``; MMST paper eq. (3), (6), (11), (13))::

    x' = A(v) x + B_delta(v) delta + B_u u,   a_y = C_ay(v) x + D_ay(v) delta,   LTR_d = C_ltr x
    u  = sat(K a_y) while |a_y| > a_thr, else 0
    m v' = -|u| (design.speed_dynamics "braking"), v' = 0 ("constant")

The ``sliding`` controller (a spec with ``sliding_mode.enabled``) is instead the full-state law of
``slidingmode`` with the scheduled tables of the attacked grid point (``design.sliding.scheduled``,
the estimator's selection assumed right)::

    u = b_in (EQ(v) . x - G(v) sat(S(v) . x / Delta)),   b_in = brake_force_per_input

with EQ, S, G linear in 1/v (or v) between the design speeds and clamped outside (``surface_at``);
in the OCP sat(z) is the smooth clip (sqrt((z + 1)^2 + e^2) - sqrt((z - 1)^2 + e^2)) / 2, e = 0.01,
and the speed interpolation CasADi piecewise expressions (fmin/fmax clamp, one if_else per
segment); its exact re-evaluation is ``closedloop.simulate`` + ``sliding_mode_controller`` (exact
sat, the law sampled and held over design.time_step_s).

The OCP (direct multiple shooting, CasADi + IPOPT with MUMPS). States ``[beta, psi_dot, phi_dot,
phi, v, delta]``, the road-wheel angle a state with bounds ``|delta| <= delta_max``; the control is
the steering rate r, piecewise constant on ``verify.intervals`` intervals of the horizon T with
``|r| <= r_max`` (so delta is piecewise linear and within both limits everywhere, not only at the
nodes); each interval integrated by ``verify.substeps`` RK4 steps; start from straight driving
(x = 0, delta = 0, v = the case's speed). Objective: maximise ``s LTR_d(T)``, s = +-1.

Why |LTR_d| at the final time and not the peak over the horizon: from straight driving the loop is
time-invariant (nothing brakes while a_y = 0, so v stays put), so an input whose peak is at
t* < T, delayed by T - t* (straight driving first), peaks at T: the largest peak over [0, T]
equals the largest LTR_d(T). The terminal objective is smooth, needs no max over the nodes (a
nonsmooth, combinatorial objective) and no slack with N constraints. The car is mirror-symmetric
(the law is odd in a_y, the speed law even in u), so LTR_d and -LTR_d have the same maximum; each
start is solved for the sign its own LTR_d(T) has.

The threshold (13) is a jump: the optimizer sees ``u = K a_y act``, ``act = 1/2 (1 + tanh((|a_y|_s
- a_thr) / w))`` with ``|a_y|_s = sqrt(a_y^2 + (w/100)^2)``, solved for the widths
``verify.smoothing_mps2`` in turn (continuation, each warm-started from the last). The actuator
limit is a smooth clip and ``|u|`` of the speed law ``sqrt(u^2 + e^2) - e``, e = m x 0.1 m/s^2.
The smoothed loop is not the loop that ships, so every input (each start and each solve's result,
projected onto the limits) is re-simulated by ``sim.simulate_batch`` (design.time_step_s, exact
switching, no early exit) over max(design.duration_s, T), holding the last angle after T; the
worst exact peak wins.
The OCP is a local method: its result is a lower bound of the true worst case (a real input that
reaches it), never a certificate. For the uncontrolled car (a linear system) the bound it
approaches is known: delta_max x the L1 norm of the impulse response (``gains.certified_peak_ltr``).
"""

from __future__ import annotations

import json
import dataclasses
import functools
import math
import os
import shlex
import sys
import threading
from pathlib import Path
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign import __version__
from rolldesign.analysis import adversary
from rolldesign.design.compose import Design, seed_base
from rolldesign.errors import Problem, RolldesignError, SpecError
from rolldesign.design.gains import Scenario, certified_peak_ltr, closed_loop, design_scenarios, l1_norm
from rolldesign.spec.grid import GridPoint, worst_case_index
from rolldesign.model.vehicle import VehicleParams, single_track
from rolldesign.sim.kernel import (_PACKED, MIN_SPEED_MPS, Batch, LoopSettings, PlantTable, SteeringInputs, horizon_steps, plant_table,
                  simulate_batch, trace_reference)
from rolldesign.spec.schema import Verify, recorded_csv_text

__all__ = ["VerifyWork", "work_estimate", "Attempt", "StartSpread", "ExactTrace", "VerifyCase", "VerifyResult", "CaseDone", "run_verify",
           "verify_json", "verify_files", "case_keys", "merge_results", "run_cases", "worst_input_files", "worst_input_name", "summary_table", "lever_text",
           "CONTROLLED", "SAME_OPTIMUM"]

# Controllers whose violation makes `verify` fail (the uncontrolled car is the reference).
CONTROLLED = ("proportional", "robust", "sliding")
# IPOPT outcomes that count as converged (anything else is recorded; its input is still re-simulated).
_CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# Smoothing constants (see the module docstring). |u| of the speed law is sqrt(u^2 + e^2) - e with
# e = m x this (m/s^2): the smoothed deceleration is at most this much below m^-1 |u|. Much sharper
# (e = 1 N against brake forces of kN) and IPOPT stalls wherever u crosses 0 (the always-active
# law at every swing). The clip of the actuator limit: e as a fraction of the limit.
_ABS_U_EPS_MPS2 = 0.1
_SAT_EPS_FRACTION = 1e-3
# sat(z), z = s / Delta, of the sliding law in the OCP: (sqrt((z + 1)^2 + e^2) - sqrt((z - 1)^2 + e^2)) / 2
# with this e (at most e/2 below |sat| = 1 at the corners, exact slope 1/sqrt(1 + e^2) at 0).
_SLIDING_SAT_EPS = 1e-2
# The traces (and plots) cover the worst input's run up to max(T, t_peak) + this, s.
_TRACE_TAIL_S = 1.0
# `run_verify(nlp='auto')` compiles the NLP from this many OCP intervals x IPOPT solves (break-even
# about 2,000 on an idle 2-core machine).
_COMPILE_WORK = 4000
_JIT_LOCK = threading.Lock()  # one NLP compile at a time (it changes the working directory)
# One IPOPT solve at a time per process: a solver's iterate recorder (``_iterate_recorder``) is
# shared by every case that uses the solver (casadi holds the GIL through a solve anyway, so
# threads of one dask worker gain nothing by solving at the same time).
_SOLVE_LOCK = threading.Lock()
# Two starts ended at the same local optimum when their exact peaks differ by at most this
# fraction of the case's best (IPOPT's tolerance and the resampling move a peak by ~1e-4).
SAME_OPTIMUM = 1e-3


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Attempt:
    """One candidate input of a case: a start, or one IPOPT solve from it.

    Attributes
    ----------
    start : str
        ``design_worst``, ``l1`` or ``global1``, ``global2``, ... (the runs of the global search),
        ``verify.starts``.
    smoothing_mps2 : float or None
        Width w of the smoothed threshold of this solve; None for a start, for a solve of a law
        with nothing to smooth (K = 0 or threshold 0), and for ``sliding`` (one solve per start,
        its sat smoothed with the fixed e of ``_SLIDING_SAT_EPS``).
    status : str
        IPOPT's return status; ``start`` for the start itself; ``error: ...`` if CasADi raised;
        ``polish`` for the exact polish of the case's best input (``verify.polish``; recorded only
        when it found more; ``iterations`` is then its generations).
    iterations : int
    smoothed_peak_ltr : float
        s LTR_d(T) of this input in the OCP's smoothed model (at the first width for a start);
        NaN (null in the JSON) with ``verify.refine: none``, which builds no OCP.
    peak_ltr : float
        Exact re-simulated peak |LTR_d| (``math.inf`` if the exact loop diverged).
    iterate : int or None
        The IPOPT iteration whose steering input this attempt is: of a solve of a gain law, the
        iterate with the highest exact peak among all of the solve's iterates (``iterations``
        when it is IPOPT's final point); None for a start, a sliding-mode solve (its final point)
        and an error. (The smoothed model is not the exact loop: an iterate IPOPT passes on its
        way, or one of a solve stopped at ``max_iter``, is often worse for the smoothed
        objective and better for the exact peak.)
    """

    start: str
    smoothing_mps2: float | None
    status: str
    iterations: int
    smoothed_peak_ltr: float
    peak_ltr: float
    iterate: int | None = None


@dataclass(frozen=True)
class StartSpread:
    """Where the starts of one case ended: each start's result is the largest exact peak of its
    attempts (the start itself and the IPOPT solves from it).

    Attributes
    ----------
    peaks : tuple of (str, float)
        (start, its result) in ``verify.starts`` order (``global`` expanded to its runs).
    best, median, worst : float
        Of those results.
    distinct_optima : int
        How many different results: sorted, a result more than ``SAME_OPTIMUM`` (relative to
        the best) above the previous one starts a new optimum. 1 = every start ended at the
        same value (as far as the exact peak tells).
    """

    peaks: tuple[tuple[str, float], ...]
    best: float
    median: float
    worst: float
    distinct_optima: int


@dataclass(frozen=True)
class ExactTrace:
    """The exact closed loop under the worst input, sampled at ``t_s`` (design.time_step_s), 1-D
    arrays of one length, up to max(T, t_peak) + 1 s.

    Attributes
    ----------
    t_s : s;  delta_rad : road-wheel angle, rad;  ltr : LTR_d (signed, eq. (6));
    ay_mps2 : a_y, m/s^2;  u_n : brake force, N;  speed_mps : m/s
    """

    t_s: np.ndarray
    delta_rad: np.ndarray
    ltr: np.ndarray
    ay_mps2: np.ndarray
    u_n: np.ndarray
    speed_mps: np.ndarray


@dataclass(frozen=True)
class VerifyCase:
    """The worst steering input found against one controller at one grid point and speed.

    Attributes
    ----------
    point : GridPoint
        The true plant.
    speed_mps : float
        Initial speed, m/s.
    controller : str
        ``proportional`` (the point's gain), ``robust`` (the worst-case point's gain), ``none``, or
        ``sliding`` (the scheduled sliding-mode law of the point, full state).
    gain : float
        K of u = K a_y, physical sign (>= 0 stabilises), N per m/s^2; 0 for ``none`` and ``sliding``
        (a state-feedback law with no scalar gain).
    peak_ltr : float
        Exact peak |LTR_d| of the worst input (``math.inf`` if the loop diverged).
    t_peak_s : float
        Time of that peak, s.
    breaks_limit : bool
        ``peak_ltr > limits.ltr_limit``.
    smoothed_peak_ltr : float
        The same input's s LTR_d(T) in the smoothed OCP model (at its solve's width).
    found_by : str
        Which attempt gave the worst input: ``"design_worst start"``, ``"global1 start"``,
        ``"l1 + IPOPT"`` or ``"l1 + IPOPT w=0.3"`` (the smoothing width, m/s^2).
    design_peak_ltr : float
        The design set's worst peak |LTR_d| for this controller, point and speed (rolldesign.sim.kernel;
        for ``sliding`` closedloop.simulate with the exact sliding law).
    design_scenario : Scenario
        The design maneuver and fraction giving it (entered at ``speed_mps``).
    design_t_peak_s : float
    design_max_rate_degps : float
        Largest steering-wheel rate of that maneuver, deg/s: above the rate limit, the search
        space does not contain it.
    l1_bound : float
        delta_max x the L1 norm of the always-active linear loop at this gain and speed (frozen),
        ``gains.certified_peak_ltr``: an upper bound of every peak when the law is linear (``none``,
        or threshold 0 without saturation at constant speed); only a reference otherwise. For
        ``sliding``: delta_max x the L1 norm of its loop inside the boundary layer (sat(z) = z) at
        the frozen speed, a reference (exact while the law stays linear at constant speed).
    attempts : tuple of Attempt
    spread : StartSpread
    search : adversary.SearchResult or None
        The global search of this case (None without the `global` start, and for ``sliding``:
        the batched simulator has no sliding-mode law).
    lever : adversary.Lever or None
        For a controlled gain law (``proportional``, ``robust``) above the limit: the gain that
        would hold the worst input, or what binds (threshold, brake limit); else None.
    near_threshold_s : float
        Time up to the peak during which the worst input keeps (1 - 10 %) a_thr <= |a_y| <= a_thr,
        just under the activation threshold with the controller off (0 without a threshold and
        for ``sliding``).
    t_s : (N + 1,) ndarray, s
        The OCP's nodes.
    delta_rad : (N + 1,) ndarray, rad
        Road-wheel angle of the worst input at the nodes, linear in between and held after T.
    trace : ExactTrace
    """

    point: GridPoint
    speed_mps: float
    controller: str
    gain: float
    peak_ltr: float
    t_peak_s: float
    breaks_limit: bool
    smoothed_peak_ltr: float
    found_by: str
    design_peak_ltr: float
    design_scenario: Scenario
    design_t_peak_s: float
    design_max_rate_degps: float
    l1_bound: float
    attempts: tuple[Attempt, ...]
    spread: StartSpread
    search: adversary.SearchResult | None
    lever: adversary.Lever | None
    near_threshold_s: float
    t_s: np.ndarray
    delta_rad: np.ndarray
    trace: ExactTrace


@dataclass(frozen=True)
class CaseDone:
    """What ``run_verify``'s ``on_case`` callback learns of a finished case (its ``VerifyCase``, with
    the trace and the lever, comes in the result): the case's key and its exact worst peak."""

    point: GridPoint
    speed_mps: float
    controller: str
    gain: float
    peak_ltr: float
    breaks_limit: bool


@dataclass(frozen=True)
class VerifyResult:
    """Every case of a ``run_verify`` call, in grid order, then speed, then ``verify.controllers``.

    Attributes
    ----------
    spec_name, source_file, spec_sha256 : str
    ltr_limit : float
    max_steering_wheel_angle_deg, max_steering_wheel_rate_degps, steering_ratio : float
        The limits searched within (at the steering wheel; road wheel = wheel / ratio).
    speeds_mps : tuple of float
    settings : spec.Verify
        The ``verify`` section searched with.
    speed_dynamics : str
        ``design.speed_dynamics`` (``braking``: m v' = -|u|; ``constant``).
    activation_threshold_mps2 : float
    max_brake_force_n : float
        ``math.inf`` for no actuator limit.
    evaluation_time_step_s, evaluation_duration_s : float
        The exact re-simulation (design.time_step_s, max(design.duration_s, T)).
    cases : tuple of VerifyCase
    warnings : tuple of str
    """

    spec_name: str
    source_file: str
    spec_sha256: str
    ltr_limit: float
    max_steering_wheel_angle_deg: float
    max_steering_wheel_rate_degps: float
    steering_ratio: float
    speeds_mps: tuple[float, ...]
    settings: Verify
    speed_dynamics: str
    activation_threshold_mps2: float
    max_brake_force_n: float
    evaluation_time_step_s: float
    evaluation_duration_s: float
    cases: tuple[VerifyCase, ...]
    warnings: tuple[str, ...]

    @property
    def breaks_limit(self) -> bool:
        """A controlled case (``CONTROLLED``) breaks the LTR limit: `verify` exits 1."""
        return any(c.breaks_limit for c in self.cases if c.controller in CONTROLLED)


# --------------------------------------------------------------------------- the OCP
@dataclass(frozen=True)
class _SlidingLaw:
    """The scheduled sliding-mode tables of one grid point (``design.sliding.scheduled``), as
    ``slidingmode.surface_at`` reads them: rows at the design speeds, linear in q = 1/v
    (``linear_in_inverse_speed``) or q = v between them, clamped at the ends."""

    q: np.ndarray  # (n,) increasing knots: 1/v_j or v_j
    inverse: bool
    s_rows: np.ndarray  # (n, 4)
    eq_rows: np.ndarray  # (n, 4), input unit per state unit
    gains: np.ndarray  # (n,) input unit
    boundary_layer: float
    brake_force_per_input: float

    @classmethod
    def of(cls, sliding, grid_index: int) -> _SlidingLaw:
        tab = sliding.scheduled
        pts = [tab.point(grid_index, j) for j in range(tab.n_speeds)]
        inverse = sliding.speed_interpolation == "linear_in_inverse_speed"
        q = np.array([1.0 / float(v) if inverse else float(v) for v in sliding.speeds_mps])
        order = np.argsort(q)
        return cls(q=q[order], inverse=inverse, s_rows=np.array([pts[j].s_row for j in order]),
                   eq_rows=np.array([pts[j].eq_row for j in order]),
                   gains=np.array([pts[j].switching_gain for j in order]),
                   boundary_layer=float(sliding.boundary_layer),
                   brake_force_per_input=float(sliding.brake_force_per_input))

    def at(self, ca, v):
        """(S (4,), EQ (4,), G) at the speed expression ``v``: piecewise-linear CasADi expressions,
        the argument clamped to the knots (fmin/fmax), one if_else per segment."""
        n = len(self.q)
        if n == 1:
            return ca.DM(self.s_rows[0]), ca.DM(self.eq_rows[0]), float(self.gains[0])
        q = ca.fmin(ca.fmax(1.0 / v if self.inverse else v, self.q[0]), self.q[-1])
        out = []
        for tab in (self.s_rows, self.eq_rows, self.gains[:, None]):
            val = ca.DM(tab[-1])
            for j in range(n - 2, -1, -1):  # segment j: q_j <= q < q_j+1 (the last closed)
                th = (q - self.q[j]) / (self.q[j + 1] - self.q[j])
                val = ca.if_else(q < self.q[j + 1], ca.DM(tab[j]) * (1.0 - th) + ca.DM(tab[j + 1]) * th, val)
            out.append(val)
        return out[0], out[1], out[2]

    def linear_loop(self, veh: VehicleParams, params, v: float, sliding, grid_index: int):
        """(A, B, C) of the law inside the boundary layer (sat(z) = z) at the frozen speed v."""
        from rolldesign.model.vehicle import single_track
        from rolldesign.design.slidingmode import surface_at

        c = surface_at(sliding, sliding.scheduled, grid_index, v)
        m = single_track(veh, params, v)
        row = self.brake_force_per_input * (c.eq_row - c.switching_gain / self.boundary_layer * c.s_row)
        return m.a + np.outer(m.b_u, row), m.b_delta.copy(), m.c_ltr.copy()


# The OCP's smoothing width for the roll_ltr law, in LTR per (m/s^2) of verify.smoothing_mps2: the
# default widths 1, 0.3, 0.1 m/s^2 become 0.1, 0.03, 0.01 in LTR (|a_y| of 10 m/s^2 ~ LTR 1).
_LTR_WIDTH_PER_MPS2 = 0.1


_Q_SCALARS = ("mass_kg", "threshold", "ltr_on_level", "umax")


def _q_values(plants: PlantTable, row: int, *, mass_kg: float, threshold: float, ltr_on_level: float | None,
              umax: float) -> np.ndarray:
    """The numbers behind the symbols of `_coefficients(symbolic=True)`: the structurally nonzero
    coefficients of the plant ``row`` (``PlantTable.packed``, kernel ``_PACKED`` order) and the
    law's scalars (``_Q_SCALARS``)."""
    scalars = [mass_kg, threshold, 0.0 if ltr_on_level is None else ltr_on_level,
               umax if math.isfinite(umax) else 0.0]
    return np.concatenate([np.asarray(plants.packed[row], dtype=float), np.array(scalars, dtype=float)])


def _coefficients(ca, plants: PlantTable | None, row: int, *, mass_kg: float, threshold: float,
                  ltr_on_level: float | None, umax: float, symbolic: bool):
    """The plant's coefficients and the law's scalars as casadi expressions, and the symbol vector q.

    ``symbolic=False``: constants of the plant ``row`` (q is empty; the NLP is this grid point's
    alone). ``symbolic=True``: the structurally nonzero coefficients (``_PACKED``) and the scalars
    are entries of one symbol vector q (``_q_values`` gives its numbers), the rest constant zeros,
    so that one NLP, compiled once, serves every grid point with the same law. Both build the
    same expression graph (casadi folds the zeros away in both); they differ only where a
    structurally nonzero coefficient is exactly 0 or 1, where q x = 0 or x exactly: the same numbers."""
    if not symbolic:
        return dict(a=[ca.DM(plants.a[row, j]) for j in range(3)],
                    bd=[ca.DM(plants.b_delta[row, j]) for j in range(3)],
                    cay=[ca.DM(plants.c_ay[row, j]) for j in range(4)],
                    day=[float(plants.d_ay[row, j]) for j in range(4)], bu=ca.DM(plants.b_u[row]),
                    c_ltr=ca.DM(np.array(plants.c_ltr[row], dtype=float)), mass_kg=mass_kg, threshold=threshold,
                    ltr_on_level=ltr_on_level, umax=umax), ca.SX(0, 1)
    q = ca.SX.sym("q", len(_PACKED) + len(_Q_SCALARS))
    a = [ca.SX.zeros(4, 4) for _ in range(3)]
    bd = [ca.SX.zeros(4, 1) for _ in range(3)]
    cay = [ca.SX.zeros(4, 1) for _ in range(4)]
    day = [ca.SX(0.0) for _ in range(4)]
    bu, c_ltr = ca.SX.zeros(4, 1), ca.SX.zeros(4, 1)
    for k, (name, idx) in enumerate(_PACKED):
        if name == "a":
            a[idx[0]][idx[1], idx[2]] = q[k]
        elif name == "b_delta":
            bd[idx[0]][idx[1]] = q[k]
        elif name == "c_ay":
            cay[idx[0]][idx[1]] = q[k]
        elif name == "d_ay":
            day[idx[0]] = q[k]
        elif name == "b_u":
            bu[idx[0]] = q[k]
        else:  # c_ltr
            c_ltr[idx[0]] = q[k]
    m, thr, on, um = (q[len(_PACKED) + j] for j in range(len(_Q_SCALARS)))
    return dict(a=a, bd=bd, cay=cay, day=day, bu=bu, c_ltr=c_ltr, mass_kg=m, threshold=thr,
                ltr_on_level=None if ltr_on_level is None else on, umax=um if math.isfinite(umax) else umax), q


def _jit_cache_dir() -> str:
    """Where jitcc.py keeps compiled NLP objects: ``$XDG_CACHE_HOME/rolldesign/jit`` (default
    ``~/.cache``), like numba's cache of the simulator kernel; safe to delete at any time."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "rolldesign", "jit")


def c_compiler() -> str | None:
    """The C compiler `verify` compiles its NLP with (``cc``, else ``gcc``), or None."""
    import shutil

    return shutil.which("cc") or shutil.which("gcc")


def _iterate_recorder(ca, nx: int, ng: int, n_p: int, first_rate: int):
    """An IPOPT ``iteration_callback`` that keeps the steering rates (``x[first_rate:]``) of every
    iterate of the solve in progress (``.rates``; the caller clears it before a solve).

    Why: IPOPT maximises the smoothed model's LTR_d(T), and the exact switched loop is not that
    model; at the narrow widths the solve often stops at ``max_iter`` wherever it is, and which
    iterate it stops at decides the answer (h = 0.85 m of the paper's spec: 1.42 .. 1.44 exact,
    1.04 smoothed, from the same width-0.3 optimum). Every iterate is an admissible input once
    projected on the limits, and re-simulating it exactly costs ~0.2 ms against IPOPT's ~7 ms per
    iteration, so the best of them is kept: a lower bound of the worst case can only rise."""

    class _Iterates(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.rates: list[np.ndarray] = []
            self.construct("rolldesign_verify_iterates", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            # x only: casadi passes no other output to an empty input (copying the constraints
            # and multipliers at every iteration cost a third of a millisecond)
            return ca.Sparsity.dense(nx, 1) if ca.nlpsol_out(i) == "x" else ca.Sparsity(0, 0)

        def eval(self, arg):
            self.rates.append(np.array(arg[0], dtype=float).ravel()[first_rate:].copy())
            return [0]  # 0: go on

    return _Iterates()


def _nlp(ca, co: dict, q, *, threshold: float, umax: float, braking: bool, n: int, dt: float, substeps: int,
         max_iter: int, tol: float, sliding: _SlidingLaw | None, compiler: str | None):
    """(rollout, cold solver, warm solver, iterate recorder) of the multiple-shooting NLP over the
    coefficients ``co`` (parameters: K, w, s, then q). ``compiler``: a C compiler to JIT-compile
    the NLP's functions with (``-O1 -ffp-contract=off``: the compiled code evaluates what
    casadi's virtual machine evaluates, bit for bit, some 3 x faster), or None for the virtual
    machine. Both solvers report their iterates to the recorder (``_iterate_recorder``)."""
    a, bd, cay, day, bu = co["a"], co["bd"], co["cay"], co["day"], co["bu"]
    c_ltr, mass_kg, ltr_on_level = co["c_ltr"], co["mass_kg"], co["ltr_on_level"]
    x = ca.SX.sym("x", 6)
    r = ca.SX.sym("r")
    p = ca.SX.sym("p", 2)  # K, w

    def rhs(xx, rr):
        st, v, de = xx[:4], xx[4], xx[5]
        vv = ca.fmax(v, MIN_SPEED_MPS)  # A(v) is singular at v = 0: the simulator's floor
        iv = 1.0 / vv
        amat = a[0] + a[1] * iv + a[2] * iv * iv
        bdv = bd[0] + bd[1] * iv + bd[2] * iv * iv
        ay = ca.dot(cay[0] * vv + cay[1] + cay[2] * iv + cay[3] * iv * iv, st) + \
            (day[0] * vv + day[1] + day[2] * iv + day[3] * iv * iv) * de
        if sliding is not None:  # u = b_in (EQ(v) . x - G(v) sat(S(v) . x / Delta)), always on
            s_row, eq_row, g = sliding.at(ca, vv)
            z = ca.dot(s_row, st) / sliding.boundary_layer
            e = _SLIDING_SAT_EPS
            sat = 0.5 * (ca.sqrt((z + 1.0) ** 2 + e * e) - ca.sqrt((z - 1.0) ** 2 + e * e))
            u = sliding.brake_force_per_input * (ca.dot(eq_row, st) - g * sat)
        elif ltr_on_level is not None:
            # roll_ltr: on while |LTR| >= on_level, smoothed like the threshold law, the width
            # read in LTR units (verify.smoothing_mps2 / 10). The smooth model has no hysteresis
            # or on-time (the law brakes at least as long): it proposes inputs, and every one is
            # re-simulated with the exact law.
            ltr = ca.dot(c_ltr, st)
            wl = _LTR_WIDTH_PER_MPS2 * p[1]
            act = 0.5 * (1.0 + ca.tanh((ca.sqrt(ltr * ltr + (0.01 * wl) ** 2) - ltr_on_level) / wl))
            u = p[0] * ay * act
        elif threshold > 0.0:
            act = 0.5 * (1.0 + ca.tanh((ca.sqrt(ay * ay + (0.01 * p[1]) ** 2) - co["threshold"]) / p[1]))
            u = p[0] * ay * act
        else:
            u = p[0] * ay  # threshold 0: the law is always on, nothing to smooth
        if math.isfinite(umax):
            um = co["umax"]
            e = _SAT_EPS_FRACTION * um
            u = 0.5 * (ca.sqrt((u + um) ** 2 + e * e) - ca.sqrt((u - um) ** 2 + e * e))
        e_u = _ABS_U_EPS_MPS2 * mass_kg
        # As the simulator: a car at the speed floor brakes no further.
        dv = ca.if_else(v > MIN_SPEED_MPS, -(ca.sqrt(u * u + e_u * e_u) - e_u) / mass_kg, 0.0) if braking \
            else 0.0 * v
        return ca.vertcat(ca.mtimes(amat, st) + bdv * de + bu * u, dv, rr)

    h = dt / substeps
    xe = x
    for _ in range(int(substeps)):
        k1 = rhs(xe, r)
        k2 = rhs(xe + 0.5 * h * k1, r)
        k3 = rhs(xe + 0.5 * h * k2, r)
        k4 = rhs(xe + h * k3, r)
        xe = xe + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    nq = int(q.shape[0])
    step = ca.Function("step", [x, r, p, q], [xe])
    rollout = step.mapaccum("rollout", n)

    xs = ca.MX.sym("X", 6, n + 1)
    us = ca.MX.sym("U", 1, n)
    ps = ca.MX.sym("P", 3 + nq)  # K, w, s, q
    qs = ps[3:]
    nxt = step.map("steps", "serial", n, [2, 3], [])(xs[:, :n], us, ps[:2], qs) if nq else \
        step.map(n)(xs[:, :n], us, ca.repmat(ps[:2], 1, n), ca.repmat(qs, 1, n))
    c_obj = ca.Function("c_ltr", [q], [c_ltr])(qs) if nq else c_ltr  # the constant row as it was
    nlp = {"x": ca.vertcat(ca.vec(xs), ca.vec(us)), "p": ps,
           "f": -ps[2] * ca.dot(c_obj, xs[:4, n]), "g": ca.vec(nxt - xs[:, 1:])}
    recorder = _iterate_recorder(ca, int(nlp["x"].shape[0]), int(nlp["g"].shape[0]), int(ps.shape[0]), 6 * (n + 1))
    base = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.linear_solver": "mumps",
            "ipopt.max_iter": int(max_iter), "ipopt.tol": float(tol), "iteration_callback": recorder}
    warm_opts = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-4,
                 "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6}
    if compiler is None:
        cold = ca.nlpsol("verify_cold", "ipopt", nlp, base)
        # Warm start from the previous width's primal-dual solution: a small barrier parameter and
        # bound pushes, or IPOPT would first push the solution back into the interior.
        warm = ca.nlpsol("verify_warm", "ipopt", nlp, {**base, **warm_opts})
        return rollout, cold, warm, recorder
    import shutil
    import tempfile

    # casadi writes the generated C (named by jit_name, which must be an identifier, not a path)
    # and the shared library into the current directory: they are made in a private temporary
    # one, entered for the two builds only (under a lock; the working directory is the process's)
    # and removed once both are loaded (a loaded library needs no file).
    with _JIT_LOCK:
        here = os.getcwd()
        tmp = tempfile.mkdtemp(prefix="rolldesign-verify-")
        try:
            os.chdir(tmp)
            # One source name for both solvers (their generated C is then the same text), compiled
            # through the object cache of jitcc.py: once per machine, not twice per process.
            front = " ".join(shlex.quote(a) for a in (sys.executable, str(Path(__file__).with_name("jitcc.py")),
                                                     _jit_cache_dir(), compiler))
            jit = {"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_name": "rolldesign_verify_nlp",
                   "jit_temp_suffix": False,
                   "jit_options": {"compiler": front, "linker": shlex.quote(compiler),
                                   "flags": ["-O1", "-ffp-contract=off"], "cleanup": False, "verbose": False}}
            cold = ca.nlpsol("verify_cold", "ipopt", nlp, {**base, **jit})
            warm = ca.nlpsol("verify_warm", "ipopt", nlp, {**base, **warm_opts, **jit})
        finally:
            os.chdir(here)
            shutil.rmtree(tmp, ignore_errors=True)
    return rollout, cold, warm, recorder


@functools.lru_cache(maxsize=8)
def _shared_nlp(*, threshold_law: bool, roll_ltr: bool, finite_umax: bool, braking: bool, n: int, dt: float,
                substeps: int, max_iter: int, tol: float, compiler: str | None):
    """The NLP of one law's structure for every grid point (the plant is a parameter), compiled
    with ``compiler`` (or None: casadi's virtual machine evaluates the same graph, to the same
    bits): built once per process (the compile some 3 s per solver at -O1)."""
    import casadi as ca

    co, q = _coefficients(ca, None, 0, mass_kg=1.0, threshold=1.0 if threshold_law else 0.0,
                          ltr_on_level=0.5 if roll_ltr else None, umax=1.0 if finite_umax else math.inf,
                          symbolic=True)
    return _nlp(ca, co, q, threshold=1.0 if threshold_law else 0.0, umax=1.0 if finite_umax else math.inf,
                braking=braking, n=n, dt=dt, substeps=substeps, max_iter=max_iter, tol=tol, sliding=None,
                compiler=compiler)


class _Ocp:
    """The multiple-shooting NLP of one grid point (parameters: gain K, width w, sign s), built
    once and solved for every speed, controller, start and width.

    ``shared``: the NLP of the law's structure shared by every grid point (`_shared_nlp`), fed
    this point's plant as parameters, JIT-compiled with ``compiler`` if one is given; else (and
    always for the sliding law, whose speed-scheduled tables stay constants) this point's own NLP
    with its plant as constants, in casadi's virtual machine (verify's evaluation before the
    shared form; it rounds differently in the derivatives, so IPOPT's path differs in the last
    digits)."""

    def __init__(self, plants: PlantTable, row: int, *, mass_kg: float, threshold: float, umax: float,
                 ltr_on_level: float | None = None,
                 braking: bool, horizon_s: float, intervals: int, substeps: int, delta_max: float,
                 rate_max: float, max_iter: int, tol: float, sliding: _SlidingLaw | None = None,
                 shared: bool = True, compiler: str | None = None):
        import casadi as ca

        self.n = n = int(intervals)
        self.dt = float(horizon_s) / n
        self.delta_max, self.rate_max = float(delta_max), float(rate_max)
        self.c_ltr = np.array(plants.c_ltr[row], dtype=float)
        self.shared = shared and sliding is None
        if self.shared:
            self._q = _q_values(plants, row, mass_kg=mass_kg, threshold=threshold, ltr_on_level=ltr_on_level,
                                umax=umax)
            self._rollout, self.cold, self.warm, self._iterates = _shared_nlp(
                threshold_law=threshold > 0.0, roll_ltr=ltr_on_level is not None, finite_umax=math.isfinite(umax),
                braking=bool(braking), n=n, dt=self.dt, substeps=int(substeps), max_iter=int(max_iter),
                tol=float(tol), compiler=compiler)
        else:
            self._q = np.zeros(0)
            co, q = _coefficients(ca, plants, row, mass_kg=mass_kg, threshold=threshold, ltr_on_level=ltr_on_level,
                                  umax=umax, symbolic=False)
            self._rollout, self.cold, self.warm, self._iterates = _nlp(
                ca, co, q, threshold=threshold, umax=umax, braking=braking, n=n, dt=self.dt, substeps=substeps,
                max_iter=max_iter, tol=tol, sliding=sliding, compiler=None)

    def bounds(self, v0: float) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        lo = np.full((6, n + 1), -np.inf)
        hi = np.full((6, n + 1), np.inf)
        lo[5], hi[5] = -self.delta_max, self.delta_max
        lo[:, 0] = hi[:, 0] = [0.0, 0.0, 0.0, 0.0, v0, 0.0]  # straight driving at v0
        lbx = np.concatenate([lo.ravel(order="F"), np.full(n, -self.rate_max)])
        ubx = np.concatenate([hi.ravel(order="F"), np.full(n, self.rate_max)])
        return lbx, ubx

    def rollout(self, rate: np.ndarray, v0: float, gain: float, width: float) -> np.ndarray:
        """States (6, N + 1) of the smoothed model under the rates (N,)."""
        x0 = np.array([0.0, 0.0, 0.0, 0.0, v0, 0.0])
        xs = np.array(self._rollout(x0, rate[None, :], np.tile([[gain], [width]], (1, self.n)),
                                    np.tile(self._q[:, None], (1, self.n))))
        return np.concatenate([x0[:, None], xs], axis=1)

    def solve(self, z0, v0: float, gain: float, width: float, sign: float, warm):
        """One IPOPT solve from ``z0`` (warm: the previous solve's duals, or None). Returns (rates (N,),
        status, iterations, smoothed objective s LTR_d(T), duals, the primal solution z, the
        rates of every iterate (list of (N,), in iteration order))."""
        lbx, ubx = self.bounds(v0)
        kw = dict(x0=z0, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0, p=np.concatenate([[gain, width, sign], self._q]))
        solver = self.cold
        if warm is not None:
            kw.update(lam_x0=warm[0], lam_g0=warm[1])
            solver = self.warm
        with _SOLVE_LOCK:
            self._iterates.rates = []
            try:
                sol = solver(**kw)
            finally:
                its, self._iterates.rates = self._iterates.rates, []
            st = solver.stats()
        z = np.array(sol["x"], dtype=float).ravel()
        return (z[6 * (self.n + 1):], str(st["return_status"]), int(st["iter_count"]), -float(sol["f"]),
                (sol["lam_x"], sol["lam_g"]), z, its)

    def smoothed(self, angles: np.ndarray, v0: float, gain: float, width: float, sign: float) -> float:
        """s LTR_d(T) of the smoothed model under the input through ``angles`` (N + 1,) at the nodes."""
        xs = self.rollout(np.diff(angles) / self.dt, v0, gain, width)
        return float(sign * (self.c_ltr @ xs[:4, -1]))


def _project(rate: np.ndarray, dt: float, rate_max: float, delta_max: float) -> np.ndarray:
    """Road-wheel angles (N + 1,) from rates: rates clipped to +-rate_max, integrated from 0, angles
    clipped to +-delta_max (clipping keeps the rate bound). IPOPT may violate bounds by its
    relaxation (1e-8 relative); the input re-simulated and reported is exactly within the limits."""
    d = np.concatenate([[0.0], np.cumsum(np.clip(rate, -rate_max, rate_max) * dt)])
    return np.clip(d, -delta_max, delta_max)


def _rate_limited(target: np.ndarray, dt: float, rate_max: float, delta_max: float) -> np.ndarray:
    """Follow ``target`` (N + 1,) from 0 as closely as the limits allow; returns the rates (N,)."""
    d = np.zeros(len(target))
    step = rate_max * dt
    for k in range(len(target) - 1):
        d[k + 1] = min(max(target[k + 1], d[k] - step, -delta_max), d[k] + step, delta_max)
    return np.diff(d) / dt


def _impulse_signs(a: np.ndarray, b: np.ndarray, c: np.ndarray, dt: float, n: int) -> np.ndarray:
    """sign(h(j dt)), j = 0..n, of h(t) = c e^{a t} b."""
    import scipy.linalg

    phi = scipy.linalg.expm(a * dt)
    x = b.copy()
    h = np.empty(n + 1)
    for j in range(n + 1):
        h[j] = c @ x
        x = phi @ x
    return np.sign(h)


# --------------------------------------------------------------------------- exact evaluation
def _steering_rows(knots: list[np.ndarray], t_nodes: np.ndarray, dt: float, n_steps: int) -> SteeringInputs:
    """Piecewise-linear inputs through ``knots`` at ``t_nodes``, held after the last node, sampled at
    the half steps RK4 uses (exact for piecewise-linear inputs): ``adversary.steering_rows``."""
    return adversary.steering_rows(np.array(knots, dtype=float).reshape(len(knots), len(t_nodes)), t_nodes, dt,
                                   n_steps)


def _exact_peaks(plants, inputs: SteeringInputs, plant: int, speed: float, gain: float, settings: LoopSettings):
    s = inputs.size
    res = simulate_batch(plants, inputs, Batch(plant=np.full(s, plant), steering=np.arange(s),
                                               speed_mps=np.full(s, speed), gain=np.full(s, gain)),
                         settings=settings, stop_at_violation=False)
    return res.peak_ltr, res.t_peak_s


def _sliding_run(design: Design, i: int, speed: float, steering, su: _Setup, n_steps: int):
    """The exact sliding-mode loop (``closedloop.simulate`` + ``slidingmode.sliding_mode_controller``,
    the scheduled table of grid point ``i``, sampled law held over design.time_step_s) under
    ``steering`` (t -> road-wheel angle) for ``n_steps`` steps. Returns the ClosedLoopResult, or
    the error message if the loop diverged or braked below the model's speed floor."""
    from rolldesign.sim.closedloop import simulate
    from rolldesign.errors import DesignError
    from rolldesign.design.slidingmode import sliding_mode_controller

    sm = design.sliding
    try:
        return simulate(design.vehicle, design.points[i].params, speed_mps=speed, steering=steering,
                        controller=sliding_mode_controller(sm, sm.scheduled, i), duration_s=n_steps * su.dt,
                        time_step_s=su.dt, speed_dynamics=su.exact.speed_dynamics,
                        max_brake_force_n=None if math.isinf(su.exact.max_brake_force_n)
                        else su.exact.max_brake_force_n, min_speed_mps=MIN_SPEED_MPS)
    except (DesignError, ValueError) as exc:  # ValueError: an RK4 stage braked through v = 0
        return str(exc)


def _sliding_peak(run) -> tuple[float, float]:
    """(peak |LTR_d|, its time) of a ``_sliding_run``; (inf, 0) for a diverged loop."""
    if isinstance(run, str):
        return math.inf, 0.0
    k = int(np.argmax(np.abs(run.ltr)))
    return float(abs(run.ltr[k])), float(run.t[k])


def _knot_steering(t_nodes: np.ndarray, knots: np.ndarray):
    """t -> road-wheel angle, linear between the nodes and held after the last (as ``_steering_rows``)."""
    t_nodes, knots = np.asarray(t_nodes, dtype=float), np.asarray(knots, dtype=float)
    return lambda t: float(np.interp(t, t_nodes, knots))


# --------------------------------------------------------------------------- the search
def _speeds(spec) -> tuple[float, ...]:
    vs = spec.verify.speeds_mps
    key = "verify.speeds_mps" if vs else "design.speeds_mps"
    speeds = tuple(float(v) for v in (vs or spec.design.speeds_mps))
    problems = []
    for i, v in enumerate(speeds):
        if not v > MIN_SPEED_MPS:
            problems.append(Problem(f"must exceed {MIN_SPEED_MPS:g} m/s (the single-track model (3) is singular at "
                                    f"standstill), got {v:g}", path=f"{key}[{i}]"))
        elif v > spec.limits.max_speed_mps:
            problems.append(Problem(f"must be <= limits.max_speed_mps = {spec.limits.max_speed_mps:g}, got {v:g}",
                                    path=f"{key}[{i}]"))
    if problems:
        raise SpecError(problems)
    return speeds


def _gain_of(design: Design, controller: str, i: int) -> float:
    entries = design.gains.entries
    if controller == "proportional":
        return float(entries[i].gain)
    if controller == "robust":
        return float(entries[worst_case_index(design.spec)].gain)
    return 0.0


@dataclass(frozen=True)
class _Setup:
    """The resolved constants of a run (SI units, road-wheel angles)."""

    delta_max: float  # rad
    rate_max: float  # rad/s
    horizon: float  # s
    n: int  # OCP intervals
    t_nodes: np.ndarray  # (n + 1,) s
    dt: float  # exact re-simulation step, s
    n_eval: int  # its steps
    exact: LoopSettings
    smooth_widths: tuple[float, ...]  # m/s^2

    @property
    def dt_ocp(self) -> float:
        return self.horizon / self.n


@dataclass(frozen=True)
class _DesignWorst:
    """The design set's worst maneuver for one case."""

    peak: float
    t_peak: float
    row: int  # row of the design set's SteeringInputs


def _design_set_worst(plants, inputs: SteeringInputs, keys, gains, settings: LoopSettings) -> list[_DesignWorst]:
    """Every design maneuver at every case's speed and gain (one batched call): the worst per case."""
    n_rows = inputs.size
    batch = Batch(plant=np.repeat([k[0] for k in keys], n_rows), steering=np.tile(np.arange(n_rows), len(keys)),
                  speed_mps=np.repeat([k[1] for k in keys], n_rows), gain=np.repeat(gains, n_rows))
    res = simulate_batch(plants, inputs, batch, settings=settings, stop_at_violation=False)
    peak = res.peak_ltr.reshape(len(keys), n_rows)
    tpk = res.t_peak_s.reshape(len(keys), n_rows)
    rows = np.argmax(peak, axis=1)
    return [_DesignWorst(float(peak[j, r]), float(tpk[j, r]), int(r)) for j, r in enumerate(rows)]


def _starts(kinds, su: _Setup, worst: _DesignWorst, inputs: SteeringInputs, loop,
            found: tuple[adversary.Candidate, ...]) -> list[tuple[str, np.ndarray]]:
    """Initial rates (N,) of each start kind, each following its target angle as the limits allow;
    ``global`` gives one start per run of the global search (``found``), ``global1`` first."""
    out = []
    for kind in kinds:
        if kind == "design_worst":  # the worst design maneuver, delayed (or advanced) to peak at T
            th = np.arange(inputs.road_wheel_rad.shape[1]) * (0.5 * inputs.time_step_s)
            target = np.interp(su.t_nodes + worst.t_peak - su.horizon, th, inputs.road_wheel_rad[worst.row], left=0.0)
            out.append((kind, _rate_limited(target, su.dt_ocp, su.rate_max, su.delta_max)))
        elif kind == "l1":  # delta_max sign(h(T - t)) of the always-active linear loop
            target = su.delta_max * _impulse_signs(*loop, su.dt_ocp, su.n)[::-1]
            out.append((kind, _rate_limited(target, su.dt_ocp, su.rate_max, su.delta_max)))
        else:  # "global": each run's best input, delayed by whole intervals so that its peak is at T
            for r, c in enumerate(found, 1):
                # Delaying an input from straight driving delays its run (the loop is time-invariant
                # until it turns): the peak moves to T, and the held angle after it can only add.
                # Whole nodes, so the input is the same polyline; a peak after T stays where it is.
                delay = max(0, int(round((su.horizon - c.t_peak_s) / su.dt_ocp)))
                target = np.concatenate([np.zeros(delay), c.delta_rad])[:su.n + 1]
                out.append((f"global{r}", _rate_limited(target, su.dt_ocp, su.rate_max, su.delta_max)))
    return out


def _start_candidates(ocp: _Ocp | None, su: _Setup, starts, v: float, gain: float, width: float):
    """The starts as candidates: (start, None, "start", 0, smoothed s LTR_d(T) or NaN, angles (N + 1,), sign)."""
    cands = []
    for kind, rate0 in starts:
        ltr_t, sign = math.nan, 1.0
        if ocp is not None:
            xs = ocp.rollout(rate0, v, gain, width)
            ltr_t = float(ocp.c_ltr @ xs[:4, -1])  # LTR_d(T) of the smoothed model
            sign = 1.0 if ltr_t >= 0.0 else -1.0  # maximise the sign the start already has
        cands.append((kind, None, "start", 0, sign * ltr_t, _project(rate0, su.dt_ocp, su.rate_max, su.delta_max),
                      sign))
    return cands


def _refine(ocp: _Ocp, su: _Setup, kind: str, rate0: np.ndarray, v: float, gain: float, sign: float,
            smooth_law: bool):
    """One IPOPT solve per width from the start ``rate0`` (continuation).

    Returns a list of (start, width or None, status, iterations, smoothed objective, angles (N + 1,),
    the angles of every iterate of the solve (list of (N + 1,), in iteration order))."""
    # A law with nothing to smooth is solved once (the width does not enter its model).
    widths = su.smooth_widths if smooth_law else su.smooth_widths[-1:]
    xs = ocp.rollout(rate0, v, gain, widths[0])
    z = np.concatenate([xs.ravel(order="F"), rate0])
    warm = None
    cands = []
    last = _project(rate0, su.dt_ocp, su.rate_max, su.delta_max)
    for w in widths:
        label = w if smooth_law else None
        try:
            rate, status, iters, obj, warm, z, its = ocp.solve(z, v, gain, w, sign, warm)
        except RuntimeError as exc:  # CasADi raised (not an IPOPT status): keep what we have
            cands.append((kind, label, f"error: {exc}".splitlines()[0][:200], 0, math.nan, last, []))
            break
        last = _project(rate, su.dt_ocp, su.rate_max, su.delta_max)
        cands.append((kind, label, status, iters, obj, last,
                      [_project(r, su.dt_ocp, su.rate_max, su.delta_max) for r in its]))
    return cands


def _spread(attempts) -> StartSpread:
    """Each start's best exact peak, and how many different optima they reached (``SAME_OPTIMUM``)."""
    best_of: dict[str, float] = {}
    for a in attempts:
        best_of[a.start] = max(best_of.get(a.start, -math.inf), a.peak_ltr)
    vals = np.array(list(best_of.values()))
    top = float(np.max(vals))
    scale = top if math.isfinite(top) and top > 0 else 1.0
    srt = np.sort(vals)
    optima = 1 + int(np.count_nonzero(np.diff(srt) > SAME_OPTIMUM * scale)) if np.all(np.isfinite(srt)) else \
        len(set(srt.tolist()))
    return StartSpread(peaks=tuple((k, float(p)) for k, p in best_of.items()), best=top,
                       median=float(np.median(vals)), worst=float(np.min(vals)), distinct_optima=optima)


@dataclass(frozen=True)
class _Run:
    """What every case of a run shares, resolved once (``_prepare``): the settings, the exact
    loop, the plants, the design set, every case's key and gain, and the warnings about the
    design set (which come first in a result's warnings, before the per-case ones)."""

    vs: Verify
    speeds: tuple[float, ...]
    ratio: float
    roll_ltr: bool
    ltr_on: float | None
    thr: float
    umax: float
    duration: float
    su: _Setup
    plants: PlantTable
    inputs: SteeringInputs
    rows_meta: list
    rate_degps: np.ndarray
    keys: list  # (grid position, speed m/s, controller) in grid, speed, controller order
    gains: list
    warnings: tuple[str, ...]


def _prepare(design: Design, nlp: str) -> _Run:
    spec = design.spec
    if design.gains is None or spec.design is None:
        raise SpecError("verify: the spec has no `design` section, so there are no gains to attack; add one "
                        "(docs/spec.md) or use `rolldesign validate`")
    if nlp not in ("auto", "compiled", "interpreted"):
        raise ValueError(f"nlp must be 'auto', 'compiled' or 'interpreted', not {nlp!r}")
    vs, d, veh, lim = spec.verify, spec.design, design.vehicle, spec.limits
    if "controllers" not in vs.model_fields_set and design.sliding is not None and "sliding" not in vs.controllers:
        # Not set in the spec and the spec has a sliding-mode design: attack it too (one more NLP per
        # grid point, about 2 s at the defaults on specs/lmi_bus.yaml). The schema default is unchanged.
        vs = vs.model_copy(update={"controllers": tuple(vs.controllers) + ("sliding",)})
    speeds = _speeds(spec)
    ratio = float(spec.vehicle.steering_ratio)
    # The law's threshold as the OCP smooths it: |a_y| (m/s^2) for the papers' law; for roll_ltr
    # the OCP smooths the LTR on-level instead (ltr_on) and no a_y threshold exists.
    roll_ltr = spec.controller.activation.law == "roll_ltr"
    ltr_on = float(spec.controller.activation.on_level) if roll_ltr else None
    thr = 0.0 if roll_ltr else float(spec.controller.activation_threshold_mps2)
    umax = math.inf if spec.controller.max_brake_force_n is None else float(spec.controller.max_brake_force_n)
    duration = max(float(d.duration_s), float(vs.horizon_s))
    su = _Setup(
        delta_max=math.radians(lim.max_steering_wheel_angle_deg) / ratio,
        rate_max=math.radians(lim.max_steering_wheel_rate_degps) / ratio,
        horizon=float(vs.horizon_s), n=int(vs.intervals),
        t_nodes=np.arange(vs.intervals + 1) * (float(vs.horizon_s) / vs.intervals),
        dt=float(d.time_step_s), n_eval=horizon_steps(duration, d.time_step_s),
        # The design's loop, its activation law included; no early exit: full peaks.
        exact=dataclasses.replace(LoopSettings.from_spec(spec), settle_tolerance=None),
        smooth_widths=tuple(float(w) for w in vs.smoothing_mps2))
    points = design.points
    plants = plant_table(veh, [p.params for p in points])
    warnings: list[str] = []

    # The design set (every maneuver and fraction) entered at every verify speed, per controller.
    _, inputs, _ = design_scenarios(spec)
    rows_meta = [(name, float(f)) for name in d.maneuvers for f in d.steering_fractions]
    rate_degps = np.degrees(np.max(np.abs(np.diff(inputs.road_wheel_rad, axis=1)), axis=1)
                            / (0.5 * inputs.time_step_s)) * ratio
    for (name, frac), r in zip(rows_meta, rate_degps):
        if r > lim.max_steering_wheel_rate_degps * (1 + 1e-9):
            warnings.append(f"design maneuver '{name}' x{frac:g} turns the steering wheel at {r:.0f} deg/s, above "
                            f"limits.max_steering_wheel_rate_degps = {lim.max_steering_wheel_rate_degps:g}: the "
                            "search space does not contain it")
    if "sliding" in vs.controllers and design.sliding is None:
        raise SpecError((Problem("`sliding` needs the sliding-mode design: set sliding_mode.enabled: true "
                                 "(docs/sliding_mode.md)", path="verify.controllers"),))
    keys = [(i, float(v), c) for i in range(len(points)) for v in speeds for c in vs.controllers]
    gains = [_gain_of(design, c, i) for i, _, c in keys]
    if "global" in vs.starts and "sliding" in vs.controllers:
        warnings.append("the global search does not cover `sliding` (the batched simulator has no sliding-mode law): "
                        "its starts are " + (", ".join(k for k in vs.starts if k != "global") or "l1"))
    return _Run(vs=vs, speeds=speeds, ratio=ratio, roll_ltr=roll_ltr, ltr_on=ltr_on, thr=thr, umax=umax,
                duration=duration, su=su, plants=plants, inputs=inputs, rows_meta=rows_meta, rate_degps=rate_degps,
                keys=keys, gains=gains, warnings=tuple(warnings))


def case_keys(design: Design) -> tuple[tuple[int, float, str], ...]:
    """The cases of ``run_verify(design)`` in its order: ``(grid index, speed m/s, controller)``
    (grid order, then ``verify.speeds_mps``, then ``verify.controllers``, ``sliding`` added as
    ``run_verify`` adds it); ``only=`` takes positions in this tuple."""
    pr = _prepare(design, "interpreted")
    return tuple((design.points[i].index, v, c) for i, v, c in pr.keys)


def _linear_exact(pr: _Run, speed_dynamics: str, ctrl: str, gain: float) -> bool:
    """The case's loop is linear and time-invariant and the global search's linear program
    (`linear_optimum`) is its worst input over the OCP's node grid, up to the re-simulation's
    discretisation: the uncontrolled car (K = 0: no brake, constant speed), or an always-on law
    (threshold 0, |a_y| law) without a brake limit at constant speed. Neither CMA-ES nor, with
    ``refine: best``, IPOPT can find more there (the paper's spec: IPOPT's best was the LP's, or
    up to 3e-4 below it, at all 8 heights), so neither runs."""
    vs = pr.vs
    if ctrl == "sliding" or "linear_optimum" not in vs.search.families or "global" not in vs.starts:
        return False
    if gain == 0.0:
        return True
    return pr.thr == 0.0 and not pr.roll_ltr and not math.isfinite(pr.umax) and speed_dynamics != "braking"


# Typical IPOPT iterations per solve (one width of one start): 37 .. 200 measured on the paper's
# spec (docs/verify.md), about 100 on average.
_ITERATIONS_PER_SOLVE = 100
# Exact re-simulations per searched case besides the CMA-ES samples: the structured families and
# the runs' best inputs (docs/verify.md, "Cost").
_EXACT_PER_CASE = 300


@dataclass(frozen=True)
class VerifyWork:
    """What ``run_verify(design)`` will compute, in machine-independent units, for an estimate of
    its time before it starts (`work_estimate`; the CLI times this machine's simulator).

    Attributes
    ----------
    cases : int
    scenario_steps : float
        RK4 steps of the batched simulator: the global search's samples and re-simulations, each
        of ``design.duration_s`` (or T) at ``design.time_step_s`` (an upper bound: settled runs stop
        early).
    interval_iterations : float
        IPOPT iterations x OCP intervals (``_ITERATIONS_PER_SOLVE`` per solve: typical, not exact).
    compiled : bool
        Whether ``nlp="auto"`` compiles the NLP (the refinement is long enough; a compiler permitting).
    """

    cases: int
    scenario_steps: float
    interval_iterations: float
    compiled: bool


def work_estimate(design: Design) -> VerifyWork:
    """The work of ``run_verify(design)`` (VerifyWork): counts from the spec's verify settings,
    nothing simulated."""
    pr = _prepare(design, "interpreted")
    vs, su = pr.vs, pr.su
    gain_cases = [(c, g) for (_, _, c), g in zip(pr.keys, pr.gains) if c != "sliding"]
    sd = design.spec.design.speed_dynamics
    lin = [_linear_exact(pr, sd, c, g) for c, g in gain_cases]
    cma_samples = vs.search.runs * vs.search.population * vs.search.generations
    steps = su.n_eval * sum(_EXACT_PER_CASE + (0 if f else cma_samples) for f in lin) if "global" in vs.starts else 0.0
    if vs.refine != "none":
        steps += su.n_eval * vs.polish.population * vs.polish.generations * sum(not f for f in lin)
    per_case = len(vs.starts) if vs.refine == "all" else (1 if vs.refine == "best" else 0)
    solves = sum((0 if f and vs.refine == "best" else per_case)
                 * (len(su.smooth_widths) if c != "none" and g != 0.0 and (pr.thr > 0.0 or pr.roll_ltr) else 1)
                 for (c, g), f in zip(gain_cases, lin))
    solves += per_case * (len(pr.keys) - len(gain_cases))  # the sliding law: one width
    return VerifyWork(cases=len(pr.keys), scenario_steps=float(steps),
                      interval_iterations=float(solves * su.n * _ITERATIONS_PER_SOLVE),
                      compiled=solves * su.n >= _COMPILE_WORK and c_compiler() is not None)


def run_verify(design: Design, *, progress: Callable[[int, int, str], None] | None = None,
               on_case: Callable[[int, int, CaseDone | None], None] | None = None,
               nlp: str = "auto", only: Sequence[int] | None = None, iterates: bool = True) -> VerifyResult:
    """Search the worst steering input against every controller of ``spec.verify.controllers``, at
    every grid point and speed (``verify.speeds_mps``, default the design speeds).

    Parameters
    ----------
    design : Design
        A design with gains (a spec with a ``design`` section). Settings: ``design.spec.verify``.
    progress : callable ``(done, total, what)`` or None
        Called after the global search and after each case (for a progress bar); the core never
        prints.
    on_case : callable ``(done, cases, case)`` or None
        Called once before any search with ``(0, cases, None)`` (``cases``: how many cases the run
        has), then after each case with ``(n, cases, CaseDone)``, n = 1 .. cases (for a log line
        per case).
    nlp : {"auto", "compiled", "interpreted"}
        How the IPOPT refinement builds and evaluates its NLP. ``auto`` (the default) and
        ``compiled``: one NLP per law for every grid point (the plant a parameter), JIT-compiled
        with the C compiler (`c_compiler`; a few seconds per law and process, then some 3 x
        faster per IPOPT iteration); without a compiler (or when compiling fails) ``auto`` lets
        casadi's virtual machine evaluate that same NLP, to the same bits, more slowly, and
        ``compiled`` is an error. ``interpreted``: each grid point's own NLP with its plant as
        constants, in the virtual machine (verify as it was before the shared form: the
        benchmark's baseline; its derivatives round differently, so its peaks differ in the last
        digits, or where IPOPT's path forks, in its local optimum).
    only : sequence of int or None
        Run only these cases: positions in the full case order (`case_keys`: grid point, then
        speed, then controller). Every case's result is the one the full run gives it (its seed
        derives from the design fingerprint and the case, `adversary.case_seed`, and no other
        case enters its search), so results of disjoint subsets merge (`merge_results`) into
        the full run's result. None (the default): every case.
    iterates : bool
        True (the default): each IPOPT solve of a gain law yields the best of all its iterates by
        the exact peak (``_iterate_recorder``). False: IPOPT's final point only, as verify was
        before (the benchmark's baseline of "today").

    Returns
    -------
    VerifyResult
        Of the cases run, in case order.

    Raises
    ------
    SpecError
        The spec has no ``design`` section (no gains to attack), or a verify speed is out of range.
    """
    return _finish(design, *_search(design, progress=progress, on_case=on_case, nlp=nlp, only=only,
                                    iterates=iterates))


def run_cases(design: Design, only: Sequence[int], *, nlp: str = "auto") -> VerifyResult:
    """The cases ``only`` of ``design`` as ``run_verify(design, only=only)`` finds them, without what a
    run computes over all of its cases together: no lever (None), an empty trace, 0 s near the
    threshold. For the workers of a distributed run (``rolldesign.analysis.fleet``): `merge_results`
    computes those over every case, so a worker does not trace and bisect what the merge traces
    and bisects again (the numpy trace alone is some 1.8 s per call, whatever its batch size).
    Not a result to report on its own."""
    pr, sel, found, _, warnings = _search(design, progress=None, on_case=None, nlp=nlp, only=only)
    return _finish(design, pr, sel, found, {}, warnings, whole=False)


def _search(design: Design, *, progress, on_case, nlp: str, only: Sequence[int] | None, iterates: bool = True):
    """The cases of ``run_verify`` (its body up to `_finish`): ``(run, case positions, found, sliding
    runs, warnings)``."""
    pr = _prepare(design, nlp)
    compiler = None if nlp == "interpreted" else c_compiler()
    if nlp == "compiled" and compiler is None:
        raise RolldesignError("verify: no C compiler (cc or gcc) on PATH to compile the NLP with; install one "
                              "or let verify interpret it")
    spec = design.spec
    vs, d, veh = pr.vs, spec.design, design.vehicle
    su, plants, inputs, keys, gains = pr.su, pr.plants, pr.inputs, pr.keys, pr.gains
    thr, ltr_on, umax, roll_ltr, duration = pr.thr, pr.ltr_on, pr.umax, pr.roll_ltr, pr.duration
    rows_meta, rate_degps = pr.rows_meta, pr.rate_degps
    points = design.points
    warnings = list(pr.warnings)
    if only is None:
        sel = list(range(len(keys)))
    else:
        sel = sorted({int(j) for j in only})
        if len(sel) != len(only) or (sel and not 0 <= sel[0] <= sel[-1] < len(keys)):
            raise ValueError(f"only: distinct case positions in 0 .. {len(keys) - 1}, not {list(only)!r}")
    if on_case is not None:
        on_case(0, len(sel), None)
    worst: dict[int, _DesignWorst] = {}
    gain_keys = [j for j in sel if keys[j][2] != "sliding"]

    def linear_exact(ctrl: str, gain: float) -> bool:
        return _linear_exact(pr, d.speed_dynamics, ctrl, gain)
    if gain_keys:
        for j, w in zip(gain_keys, _design_set_worst(plants, inputs, [keys[j] for j in gain_keys],
                                                     [gains[j] for j in gain_keys], su.exact)):
            worst[j] = w
    th_design = np.arange(inputs.road_wheel_rad.shape[1]) * (0.5 * inputs.time_step_s)
    for j in sel:
        i, v, ctrl = keys[j]
        if ctrl == "sliding":  # the design set under the exact sliding law (closedloop), the worst of it
            runs = [_sliding_peak(_sliding_run(design, i, v, _knot_steering(th_design, row), su, su.n_eval))
                    for row in inputs.road_wheel_rad]
            r = int(np.argmax([pk for pk, _ in runs]))
            worst[j] = _DesignWorst(runs[r][0], runs[r][1], r)

    laws: dict[int, _SlidingLaw] = {}
    loops = {}
    for j in sel:
        (i, v, ctrl), gain = keys[j], gains[j]
        if ctrl == "sliding":
            if i not in laws:
                laws[i] = _SlidingLaw.of(design.sliding, i)
            loops[j] = laws[i].linear_loop(veh, points[i].params, v, design.sliding, i)
        else:
            loops[j] = closed_loop(veh, points[i].params, v, gain)

    # The global search (rolldesign.analysis.adversary) of every gain-law case at once; the design set's
    # worst and the l1 input are among its candidates whatever verify.starts says.
    space = adversary.SearchSpace(t_nodes=su.t_nodes, delta_max=su.delta_max, rate_max=su.rate_max,
                                  time_step_s=su.dt, n_steps=su.n_eval, loop=su.exact)
    searched: dict[int, adversary.SearchResult] = {}
    total = len(sel) + (1 if "global" in vs.starts and gain_keys else 0)
    base = seed_base(design)  # (the design fingerprint: every case's seed derives from it)
    if "global" in vs.starts and gain_keys:
        sc = vs.search
        cases_in = []
        for j in gain_keys:
            i, v, ctrl = keys[j]
            known = tuple((kind, _project(rate, su.dt_ocp, su.rate_max, su.delta_max))
                          for kind, rate in _starts(("design_worst", "l1"), su, worst[j], inputs, loops[j], ()))
            cases_in.append(adversary.SearchCase(
                plant=i, speed_mps=v, gain=gains[j], model=single_track(veh, points[i].params, v),
                seed=adversary.case_seed(base, points[i].index, v, ctrl, sc.seed), known=known))
        # A linear loop's worst input is the `linear_optimum` family's linear program: CMA-ES runs
        # only on the others (``linear_exact``). Two batches; a case's result does not depend on
        # the batch it is in (it is seeded from the case).
        lin = [linear_exact(keys[j][2], gains[j]) for j in gain_keys]
        res = [None] * len(gain_keys)
        for is_lin, gens in ((False, sc.generations), (True, 0)):
            part = [r for r, f in enumerate(lin) if f == is_lin]
            if part:
                got = adversary.global_search(plants, [cases_in[r] for r in part], space=space,
                                              population=sc.population, generations=gens, runs=sc.runs,
                                              knots=sc.knots, families=sc.families)
                for r, g in zip(part, got):
                    res[r] = g
        searched = dict(zip(gain_keys, res))
        if progress is not None:
            progress(1, total, "global search")

    ocps: dict[tuple[int, bool], _Ocp] = {}
    if nlp == "auto" and compiler is not None:
        # Compiling pays for a long refinement only (some 10 s per law and process against ~7 ms
        # per interval and solve saved): a short one runs the same shared NLP in the virtual
        # machine, to the same bits. (Decided on every case of the design, not on ``only``: a
        # subset compiles as the full run does.)
        per_case = len(vs.starts) if vs.refine == "all" else (1 if vs.refine == "best" else 0)
        solves = sum((0 if vs.refine == "best" and linear_exact(c, g) else per_case)
                     * (len(su.smooth_widths) if c != "none" and g != 0.0 and (thr > 0.0 or roll_ltr) else 1)
                     for (_, _, c), g in zip(keys, gains) if c != "sliding")
        if solves * su.n < _COMPILE_WORK:
            compiler = None
    found = []
    sliding_runs: dict[int, object] = {}
    for pos, j in enumerate(sel):
        (i, v, ctrl), gain = keys[j], gains[j]
        pt = points[i]
        where = f"{pt.label}, {v:g} m/s, {ctrl}"
        is_sm = ctrl == "sliding"
        loop = loops[j]
        smooth_law = not is_sm and gain != 0.0 and (thr > 0.0 or roll_ltr)
        ocp = None
        if vs.refine != "none":
            if (i, is_sm) not in ocps:  # one NLP per grid point (and law), for every speed, start and width
                def build(cc):
                    return _Ocp(plants, i, mass_kg=veh.m, threshold=thr, ltr_on_level=ltr_on, umax=umax,
                                braking=d.speed_dynamics == "braking", horizon_s=su.horizon, intervals=su.n,
                                substeps=vs.substeps, delta_max=su.delta_max, rate_max=su.rate_max,
                                max_iter=vs.ipopt.max_iter, tol=vs.ipopt.tol, sliding=laws[i] if is_sm else None,
                                shared=nlp != "interpreted", compiler=cc)
                try:
                    ocps[(i, is_sm)] = build(compiler)
                except RuntimeError as exc:  # casadi: the compiler failed; the virtual machine computes the same
                    if nlp != "auto" or compiler is None:
                        raise
                    warnings.append(f"{_COMPILE_FAILED} {compiler} failed "
                                    f"({str(exc).splitlines()[0][:160]}); casadi's virtual machine evaluates it "
                                    "(the same numbers, some 3 x slower)")
                    compiler = None
                    ocps[(i, is_sm)] = build(None)
            ocp = ocps[(i, is_sm)]
            lam_h = float(np.max(np.abs(np.linalg.eigvals(loop[0])))) * su.dt_ocp / vs.substeps
            if lam_h > 1.0:
                warnings.append(f"{where}: the OCP's RK4 substep is coarse (|lambda| h = {lam_h:.2f} > 1); raise "
                                "verify.intervals or verify.substeps")
        kinds = [k for k in vs.starts if not (is_sm and k == "global")] or ["l1"]
        starts = _starts(kinds, su, worst[j], inputs, loop, searched[j].runs if j in searched else ())

        def exact(angles):  # exact peaks (and the sliding law's runs) of the inputs at the nodes
            if is_sm:  # closedloop.simulate with sliding_mode_controller
                runs = [_sliding_run(design, i, v, _knot_steering(su.t_nodes, a), su, su.n_eval) for a in angles]
                pk = [_sliding_peak(r) for r in runs]
                return np.array([a for a, _ in pk]), np.array([b for _, b in pk]), runs
            ins = _steering_rows(list(angles), su.t_nodes, su.dt, su.n_eval)
            pk, tp = _exact_peaks(plants, ins, i, v, gain, su.exact)
            return pk, tp, [None] * len(angles)

        width0 = su.smooth_widths[0] if smooth_law else su.smooth_widths[-1]
        firsts = _start_candidates(ocp, su, starts, v, gain, width0)
        p0, t0, r0 = exact([c[5] for c in firsts])
        p0 = np.where(np.isfinite(p0), p0, np.inf)
        if vs.refine == "all":
            chosen = set(range(len(starts)))
        elif vs.refine == "best":
            chosen = set() if linear_exact(ctrl, gain) else {int(np.argmax(p0))}
        else:
            chosen = set()
        cands, peaks, tpks, runs = [], [], [], []
        for k, ((kind, rate0), first) in enumerate(zip(starts, firsts)):
            cands.append(first[:6] + (None,))
            peaks.append(p0[k])
            tpks.append(t0[k])
            runs.append(r0[k])
            if k in chosen:
                for c in _refine(ocp, su, kind, rate0, v, gain, first[6], smooth_law):
                    # A gain law's solve is its best iterate by the exact peak (``_iterate_recorder``),
                    # IPOPT's final point first (it wins a tie); the sliding law's exact loop is
                    # closedloop.simulate, some 50 ms a run: its final point only.
                    alts = [c[5]] + ([] if is_sm or not iterates else c[6])
                    pk, tp, rr = exact(alts)
                    b = int(np.argmax(np.where(np.isfinite(pk), pk, np.inf)))
                    if b == 0:
                        cands.append(c[:6] + (None if is_sm or c[2].startswith("error") else c[3],))
                    else:  # iterate b - 1 (IPOPT counts the starting point as iteration 0)
                        cands.append(c[:4] + (ocp.smoothed(alts[b], v, gain, su.smooth_widths[-1] if c[1] is None
                                                           else c[1], first[6]), alts[b], b - 1))
                    peaks.append(pk[b])
                    tpks.append(tp[b])
                    runs.append(rr[b])
        peaks = np.where(np.isfinite(peaks), peaks, np.inf)
        tpks = np.array(tpks)
        if is_sm:
            for r in runs:
                if isinstance(r, str):
                    warnings.append(f"{where}: the exact sliding-mode loop failed under a candidate ({r}); "
                                    "its peak counts as infinite")
                    break
        best = int(np.argmax(peaks))
        pol = vs.polish
        found_by = _found_by(cands[best])
        if not is_sm and vs.refine != "none" and pol.generations > 0 and math.isfinite(peaks[best]) \
                and not linear_exact(ctrl, gain):
            # The exact polish (VerifyPolish): a local CMA-ES on the exact loop around the best
            # input, seeded from the case like the global search (its own stream).
            got = adversary.global_search(
                plants, [adversary.SearchCase(plant=i, speed_mps=v, gain=gain, model=single_track(veh, pt.params, v),
                                              seed=adversary.case_seed(base, pt.index, v, f"{ctrl} polish",
                                                                       vs.search.seed),
                                              known=((cands[best][0], cands[best][5]),))],
                space=space, population=pol.population, generations=pol.generations, runs=1, knots=vs.search.knots,
                families=(), sigma0=pol.sigma)[0].runs[0]
            if got.peak_ltr > peaks[best]:
                sm = math.nan if ocp is None else abs(ocp.smoothed(got.delta_rad, v, gain, su.smooth_widths[-1], 1.0))
                cands.append((cands[best][0], None, "polish", int(pol.generations), sm, got.delta_rad.copy(), None))
                peaks = np.append(peaks, got.peak_ltr)
                tpks = np.append(tpks, got.t_peak_s)
                runs.append(None)
                best = len(cands) - 1
                found_by += " + exact polish"
        if is_sm:
            sliding_runs[pos] = runs[best]
        attempts = tuple(Attempt(start=c[0], smoothing_mps2=c[1], status=c[2], iterations=c[3],
                                 smoothed_peak_ltr=float(c[4]), peak_ltr=float(p), iterate=c[6])
                         for c, p in zip(cands, peaks))
        solves = [a for a in attempts if a.status not in ("start", "polish")]
        if solves and not any(a.status in _CONVERGED for a in solves):
            warnings.append(f"{where}: no IPOPT solve converged (statuses "
                            f"{sorted({a.status for a in solves})}); the worst input is "
                            "the best of the starts and iterates; raise verify.ipopt.max_iter")
        if tpks[best] >= duration - 10 * su.dt and math.isfinite(peaks[best]):
            warnings.append(f"{where}: the worst peak is at the end of the re-simulated run ({tpks[best]:.3f} s); "
                            "raise design.duration_s")
        bc = cands[best]
        w = worst[j]
        if is_sm:
            l1 = su.delta_max * l1_norm(*loop)
        else:
            l1 = float(certified_peak_ltr(veh, pt.params, gain, [v], su.delta_max)[0])
        found.append(dict(
            point=pt, speed_mps=v, controller=ctrl, gain=gain, peak_ltr=float(peaks[best]),
            t_peak_s=float(tpks[best]), breaks_limit=bool(peaks[best] > su.exact.ltr_limit),
            smoothed_peak_ltr=float(bc[4]), found_by=found_by,
            design_peak_ltr=w.peak, design_scenario=Scenario(rows_meta[w.row][0], rows_meta[w.row][1], v),
            design_t_peak_s=w.t_peak, design_max_rate_degps=float(rate_degps[w.row]),
            l1_bound=float(l1), attempts=attempts, spread=_spread(attempts), search=searched.get(j),
            t_s=su.t_nodes.copy(), delta_rad=bc[5].copy()))
        if progress is not None:
            progress(pos + 1 + total - len(sel), total, where)
        if on_case is not None:
            on_case(pos + 1, len(sel), CaseDone(point=pt, speed_mps=v, controller=ctrl, gain=gain,
                                                peak_ltr=float(peaks[best]),
                                                breaks_limit=bool(peaks[best] > su.exact.ltr_limit)))
    return pr, sel, found, sliding_runs, warnings


def _found_by(c) -> str:
    """How a candidate (start, width, status, iterations, smoothed, angles, iterate) was found."""
    if c[2] == "start":
        return f"{c[0]} start"
    return (f"{c[0]} + IPOPT" + ("" if c[1] is None else f" w={c[1]:g}")
            + ("" if c[6] is None or c[6] == c[3] else f" (iterate {c[6]} of {c[3]})"))


# The start of the warning a failed NLP compile gives (once per run; `merge_results` keeps one).
_COMPILE_FAILED = "verify: compiling the NLP with"


def _finish(design: Design, pr: _Run, sel: list[int], found: list[dict], sliding_runs: dict, warnings: list[str],
            *, whole: bool = True) -> VerifyResult:
    """The parts of a run over all of its cases together: the levers of the breaking controlled
    gain laws (bisected in one batch), the exact traces of every worst input (one batched run, up
    to the latest peak of the run + 1 s), the time near the threshold, the result. ``found[r]``
    is the case ``pr.keys[sel[r]]``; ``sliding_runs[r]`` the exact run of a sliding case's worst
    input. ``whole=False`` (`run_cases`): none of these (no lever, empty traces)."""
    spec, d, veh, lim = design.spec, design.spec.design, design.vehicle, design.spec.limits
    su, plants, keys, gains, thr, duration = pr.su, pr.plants, pr.keys, pr.gains, pr.thr, pr.duration
    points = design.points
    space = adversary.SearchSpace(t_nodes=su.t_nodes, delta_max=su.delta_max, rate_max=su.rate_max,
                                  time_step_s=su.dt, n_steps=su.n_eval, loop=su.exact)
    # The lever of every breaking controlled gain law: bisect its gain on its worst input.
    lever_rs = [r for r, f in enumerate(found) if f["breaks_limit"] and f["controller"] in ("proportional", "robust")
                and whole]
    lever_of: dict[int, adversary.Lever] = {}
    if lever_rs:
        lv = adversary.levers(
            plants, [adversary.SearchCase(plant=keys[sel[r]][0], speed_mps=keys[sel[r]][1], gain=gains[sel[r]],
                                          model=single_track(veh, points[keys[sel[r]][0]].params, keys[sel[r]][1]),
                                          seed=0)
                     for r in lever_rs],
            [found[r]["delta_rad"] for r in lever_rs], space=space, gain_max=float(d.bisection.gain_max),
            tolerance=float(d.bisection.tolerance))
        lever_of = dict(zip(lever_rs, lv))

    # Exact traces of every worst input: one batched numpy run (the same RK4 as the peaks) for the
    # gain laws; the sliding law's run of its worst input (closedloop), cut to the same length.
    finite_t = [f["t_peak_s"] for f in found if math.isfinite(f["t_peak_s"])]
    t_end = min(duration, max(max(finite_t, default=0.0), su.horizon) + _TRACE_TAIL_S)
    n_tr = horizon_steps(t_end, su.dt)
    traces: dict[int, ExactTrace] = {}
    gain_rs = [r for r, f in enumerate(found) if f["controller"] != "sliding"]
    if not whole:
        e = np.zeros(0)
        traces = {r: ExactTrace(t_s=e, delta_rad=e, ltr=e, ay_mps2=e, u_n=e, speed_mps=e) for r in range(len(found))}
        gain_rs = []
    if gain_rs:
        ins = _steering_rows([found[r]["delta_rad"] for r in gain_rs], su.t_nodes, su.dt, n_tr)
        tr = trace_reference(plants, ins, Batch(plant=np.array([keys[sel[r]][0] for r in gain_rs]),
                                                steering=np.arange(len(gain_rs)),
                                                speed_mps=np.array([keys[sel[r]][1] for r in gain_rs]),
                                                gain=np.array([gains[sel[r]] for r in gain_rs])), settings=su.exact)
        for k, r in enumerate(gain_rs):
            traces[r] = ExactTrace(t_s=tr.t_s.copy(), delta_rad=tr.delta_rad[k].copy(), ltr=tr.ltr[k].copy(),
                                   ay_mps2=tr.ay_mps2[k].copy(), u_n=tr.u_n[k].copy(), speed_mps=tr.speed_mps[k].copy())
    for r, run in sliding_runs.items():
        if isinstance(run, str):  # the worst input's exact loop failed: an empty trace
            e = np.zeros(0)
            traces[r] = ExactTrace(t_s=e, delta_rad=e, ltr=e, ay_mps2=e, u_n=e, speed_mps=e)
        else:
            k = min(n_tr + 1, len(run.t))
            traces[r] = ExactTrace(t_s=run.t[:k].copy(), delta_rad=run.delta[:k].copy(), ltr=run.ltr[:k].copy(),
                                   ay_mps2=run.a_y[:k].copy(), u_n=run.u[:k].copy(), speed_mps=run.v[:k].copy())
    cases = tuple(VerifyCase(**f, trace=traces[r], lever=lever_of.get(r), near_threshold_s=(
        0.0 if f["controller"] == "sliding" else
        adversary.near_threshold_time(traces[r].ay_mps2, traces[r].t_s, f["t_peak_s"], thr)))
        for r, f in enumerate(found))
    return VerifyResult(
        spec_name=spec.name, source_file=design.source_file, spec_sha256=design.spec_sha256,
        ltr_limit=float(lim.ltr_limit), max_steering_wheel_angle_deg=float(lim.max_steering_wheel_angle_deg),
        max_steering_wheel_rate_degps=float(lim.max_steering_wheel_rate_degps), steering_ratio=pr.ratio,
        speeds_mps=pr.speeds, settings=pr.vs, speed_dynamics=d.speed_dynamics, activation_threshold_mps2=thr,
        max_brake_force_n=pr.umax, evaluation_time_step_s=su.dt, evaluation_duration_s=float(su.n_eval * su.dt),
        cases=cases, warnings=tuple(warnings))


_FOUND_FIELDS = tuple(f.name for f in dataclasses.fields(VerifyCase) if f.name not in ("trace", "lever",
                                                                                          "near_threshold_s"))


def merge_results(design: Design, parts: Sequence[VerifyResult]) -> VerifyResult:
    """The result of ``run_verify(design)`` from results of disjoint subsets of its cases
    (``run_verify(design, only=...)``, in any order) that together cover every case.

    Each case is taken as its subset's run found it (a case's search does not depend on the
    other cases); what a run computes over all of its cases together is computed again here,
    over all of them, exactly as the full run does (`_finish`): the levers (one batched
    bisection), the traces (one batched run, up to the latest peak of all cases + 1 s) and the
    time near the threshold. Warnings: those about the design set once, then each case's in
    case order (a failed NLP compile once, first). ``verify_json`` of the result is byte for byte
    that of the full run.

    Raises
    ------
    ValueError
        A part of another design, a case twice, or a case missing.
    """
    pr = _prepare(design, "interpreted")
    keys = pr.keys
    pos_of = {(design.points[i].index, v, c): j for j, (i, v, c) in enumerate(keys)}
    where_of = {f"{design.points[i].label}, {v:g} m/s, {c}": j for j, (i, v, c) in enumerate(keys)}
    found: dict[int, dict] = {}
    tagged: list[tuple[int, int, str]] = []  # (case position, order within its part, text)
    g = len(pr.warnings)
    for part in parts:
        if (part.spec_sha256, part.spec_name) != (design.spec_sha256, design.spec.name) or \
                tuple(part.warnings[:g]) != pr.warnings:
            raise ValueError(f"merge_results: a part is not of the design of {design.spec.name}")
        for c in part.cases:
            j = pos_of.get((c.point.index, c.speed_mps, c.controller))
            if j is None or j in found:
                raise ValueError(f"merge_results: case {c.point.label}, {c.speed_mps:g} m/s, {c.controller} "
                                 + ("twice" if j is not None else "is not a case of the design"))
            found[j] = {name: getattr(c, name) for name in _FOUND_FIELDS}
        for n, w in enumerate(part.warnings[g:]):
            j = where_of.get(w.split(": ", 1)[0], -1)
            tagged.append((j, n, w))
    missing = [j for j in range(len(keys)) if j not in found]
    if missing:
        raise ValueError(f"merge_results: {len(missing)} case(s) missing, the first at position {missing[0]}")
    sel = list(range(len(keys)))
    su = pr.su
    sliding_runs = {j: _sliding_run(design, keys[j][0], keys[j][1], _knot_steering(su.t_nodes, found[j]["delta_rad"]),
                                    su, su.n_eval)
                    for j in sel if keys[j][2] == "sliding"}
    warnings = list(pr.warnings)
    seen_front: set[str] = set()
    # A case's warnings in its part's order; unattributed ones (a failed compile) once, first.
    # (The sort is stable: within a case, the order its run gave.)
    for j, _, w in sorted(tagged, key=lambda t: t[0]):
        if j < 0:
            if w in seen_front:
                continue
            seen_front.add(w)
        warnings.append(w)
    return _finish(design, pr, sel, [found[j] for j in sel], sliding_runs, warnings)


# --------------------------------------------------------------------------- output
def _num(x: float) -> float | None:
    """JSON number; None (null) for a diverged loop's infinite peak."""
    x = float(x)
    return x if math.isfinite(x) else None


def plot_name(case: VerifyCase) -> str:
    """File name of the plot of ``case``'s grid point and speed (all controllers in one figure)."""
    return f"verify_p{case.point.index}_v{case.speed_mps:g}.png"


def verify_json(result: VerifyResult) -> str:
    """The JSON report (sorted keys, 2-space indent, shortest round-trip floats, no NaN; an
    infinite peak of a diverged loop is null)."""
    cases = []
    for c in result.cases:
        p = c.point.params
        cases.append({
            "grid_index": c.point.index, "label": c.point.label, "cg_height_m": p.h, "roll_stiffness_nm_per_rad": p.k,
            "roll_damping_nms_per_rad": p.c, "speed_mps": c.speed_mps, "controller": c.controller, "gain": c.gain,
            "peak_ltr": _num(c.peak_ltr), "t_peak_s": c.t_peak_s, "breaks_limit": c.breaks_limit,
            "smoothed_peak_ltr": _num(c.smoothed_peak_ltr), "found_by": c.found_by,
            "worse_than_design_set": bool(c.peak_ltr > c.design_peak_ltr),
            "design_set": {"peak_ltr": _num(c.design_peak_ltr), "maneuver": c.design_scenario.maneuver,
                           "steering_fraction": c.design_scenario.fraction, "t_peak_s": c.design_t_peak_s,
                           "max_steering_wheel_rate_degps": c.design_max_rate_degps},
            "always_active_l1_bound": _num(c.l1_bound),
            "attempts": [{"start": a.start, "smoothing_mps2": a.smoothing_mps2, "status": a.status,
                          "iterations": a.iterations, "smoothed_peak_ltr": _num(a.smoothed_peak_ltr),
                          "peak_ltr": _num(a.peak_ltr), "iterate": a.iterate} for a in c.attempts],
            "starts": {"per_start": [{"start": k, "peak_ltr": _num(v)} for k, v in c.spread.peaks],
                       "best": _num(c.spread.best), "median": _num(c.spread.median), "worst": _num(c.spread.worst),
                       "distinct_optima": c.spread.distinct_optima},
            "global_search": None if c.search is None else {
                "evaluations": c.search.evaluations,
                "family_best": {"source": c.search.family_best.source, "peak_ltr": _num(c.search.family_best.peak_ltr)},
                "runs": [{"source": r.source, "peak_ltr": _num(r.peak_ltr), "t_peak_s": r.t_peak_s}
                         for r in c.search.runs]},
            "lever": None if c.lever is None else {
                "binds": c.lever.binds, "hold_gain": c.lever.hold_gain, "peak_at_hold_gain": c.lever.peak_at_hold_gain,
                "gain_max": c.lever.gain_max, "peak_at_gain_max": _num(c.lever.peak_at_gain_max),
                "hold_threshold_mps2": c.lever.hold_threshold_mps2},
            "near_threshold_s": c.near_threshold_s,
            "input": {"t_s": [float(t) for t in c.t_s],
                      "steering_wheel_deg": [float(x) for x in np.degrees(c.delta_rad) * result.steering_ratio],
                      "between_nodes": "linear", "after_last_node": "held"},
            "plot": plot_name(c),
        })
    doc = {
        "format": "rolldesign verify report, version 1",
        "tool": {"name": "rolldesign", "version": __version__},
        "spec": {"name": result.spec_name, "file": result.source_file, "sha256": result.spec_sha256},
        "ltr_limit": result.ltr_limit,
        "limits": {"max_steering_wheel_angle_deg": result.max_steering_wheel_angle_deg,
                   "max_steering_wheel_rate_degps": result.max_steering_wheel_rate_degps,
                   "steering_ratio": result.steering_ratio},
        "settings": {**result.settings.model_dump(mode="json"), "speeds_mps": list(result.speeds_mps),
                     "solver": "casadi nlpsol ipopt (linear solver mumps), direct multiple shooting",
                     "global_search": "rolldesign.analysis.adversary: structured families and CMA-ES (package cma) on "
                                      "rolldesign.sim.kernel, exact peaks",
                     "objective": "max s LTR_d(T), s = +-1 (the peak over [0, T] equals it, see docs/verify.md)",
                     "evaluation": {"simulator": "rolldesign.sim.kernel, exact switched law (13), no early exit",
                                    "time_step_s": result.evaluation_time_step_s,
                                    "duration_s": result.evaluation_duration_s,
                                    "speed_dynamics": result.speed_dynamics,
                                    "activation_threshold_mps2": result.activation_threshold_mps2,
                                    "max_brake_force_n": _num(result.max_brake_force_n)}},
        "units": {"gain": "N per m/s^2, physical sign (u = K a_y, K >= 0 stabilises)", "speed": "m/s",
                  "time": "s", "steering": "deg at the steering wheel (road wheel = wheel / steering_ratio)"},
        "breaks_limit": result.breaks_limit,
        "warnings": list(result.warnings),
        "cases": cases,
    }
    return json.dumps(doc, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=True) + "\n"


def _plot(cases: list[VerifyCase], result: VerifyResult) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 8.0), dpi=100)
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    colors = {"proportional": "tab:blue", "robust": "tab:green", "none": "tab:red", "sliding": "tab:purple"}
    for c in cases:
        tr = c.trace
        col = colors.get(c.controller, "k")
        ax1.plot(tr.t_s, np.degrees(tr.delta_rad) * result.steering_ratio, color=col,
                 label=f"{c.controller} (K = {c.gain:.1f})")
        ax2.plot(tr.t_s, np.abs(tr.ltr), color=col,
                 label=f"{c.controller}: {c.peak_ltr:.3f} (design set {c.design_peak_ltr:.3f})")
        ax2.axhline(c.design_peak_ltr, color=col, linestyle=":", linewidth=0.8)
        ax3.plot(tr.t_s, tr.ay_mps2, color=col)
    thr = result.activation_threshold_mps2
    if thr > 0:
        ax3.axhline(thr, color="0.3", linestyle="--", linewidth=0.6)
        ax3.axhline(-thr, color="0.3", linestyle="--", linewidth=0.6)
    ax3.set_ylabel("a_y [m/s^2]")
    t_h = cases[0].t_s[-1]
    for ax in (ax1, ax2, ax3):
        ax.axvline(t_h, color="0.5", linestyle="--", linewidth=0.8)
        ax.grid(True, linewidth=0.3)
    a = result.max_steering_wheel_angle_deg
    ax1.axhline(a, color="0.3", linewidth=0.6)
    ax1.axhline(-a, color="0.3", linewidth=0.6)
    ax1.set_ylabel("steering wheel [deg]")
    ax1.legend(loc="lower left", fontsize=7)
    ax2.axhline(result.ltr_limit, color="k", linewidth=1.0)
    ax2.set_ylabel("|LTR_d| (exact loop)")
    ax2.legend(loc="upper left", fontsize=7)
    ax3.set_xlabel("t [s]")
    fig.text(0.5, 0.01, f"vertical dashes: the OCP horizon (the angle is held after it); dotted: the design "
             f"set's worst peak; dashed: the +-{thr:g} m/s^2 activation threshold", ha="center", fontsize=7)
    c0 = cases[0]
    fig.suptitle(f"verify {result.spec_name}: {c0.point.label}, {c0.speed_mps:g} m/s; worst input within "
                 f"{a:g} deg, {result.max_steering_wheel_rate_degps:g} deg/s", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    return buf.getvalue()


def verify_files(result: VerifyResult) -> dict[str, str | bytes]:
    """``{N/verify.json: text, N/verify_p<i>_v<speed>.png: bytes}`` for ``write_artifacts``."""
    files: dict[str, str | bytes] = {f"{result.spec_name}/verify.json": verify_json(result)}
    groups: dict[str, list[VerifyCase]] = {}
    for c in result.cases:
        groups.setdefault(plot_name(c), []).append(c)
    for name, cs in groups.items():
        files[f"{result.spec_name}/{name}"] = _plot(cs, result)
    return files


def _f4(x: float) -> str:
    return "inf" if not math.isfinite(x) else f"{x:.4f}"


def lever_text(case: VerifyCase, threshold_mps2: float) -> str:
    """One line naming what would hold ``case``'s worst input (its lever) and how long the input
    rides just under the activation threshold; empty without a lever."""
    lv = case.lever
    if lv is None:
        return ""
    head = f"{case.point.label}, {case.speed_mps:g} m/s, {case.controller} (K = {case.gain:.1f}): "
    if lv.binds == "gain":
        what = f"K = {lv.hold_gain:.1f} would hold this input (peak {lv.peak_at_hold_gain:.4f})"
    else:
        what = f"no K <= {lv.gain_max:g} holds it (peak {_f4(lv.peak_at_gain_max)} at {lv.gain_max:g}): "
        if lv.binds == "brake_limit":
            what += "the brake limit controller.max_brake_force_n binds (without it the cap would hold it)"
        elif lv.binds == "threshold":
            what += f"the {threshold_mps2:g} m/s^2 activation threshold binds"
            what += ("" if lv.hold_threshold_mps2 is None else
                     f" (at {lv.hold_threshold_mps2:.2f} m/s^2, K = {lv.gain_max:g} holds it)")
        else:
            what += "raise design.bisection.gain_max"
    ride = ""
    if threshold_mps2 > 0:
        ride = (f"; {case.near_threshold_s:.2f} s of it before the peak with |a_y| within "
                f"{adversary.NEAR_THRESHOLD_BAND:.0%} below the threshold, the controller off")
    return head + what + ride


def summary_table(result: VerifyResult) -> str:
    """A fixed-width table of every case, for the terminal, then the lever of every breaking
    controlled case (``lever_text``)."""
    head = (f"verify {result.spec_name}: worst steering input within {result.max_steering_wheel_angle_deg:g} deg and "
            f"{result.max_steering_wheel_rate_degps:g} deg/s at the steering wheel; LTR limit {result.ltr_limit:g}")
    cols = ("grid point", "v m/s", "controller", "K", "design set", "maneuver", "verify", "t s", "found by",
            "starts best/median/worst (optima)", "")
    rows = []
    for c in result.cases:
        sp = c.spread
        rows.append((c.point.label, f"{c.speed_mps:g}", c.controller, f"{c.gain:.1f}", f"{c.design_peak_ltr:.4f}",
                     f"{c.design_scenario.maneuver} x{c.design_scenario.fraction:g}", _f4(c.peak_ltr),
                     f"{c.t_peak_s:.3f}", c.found_by,
                     f"{_f4(sp.best)}/{_f4(sp.median)}/{_f4(sp.worst)} ({sp.distinct_optima})",
                     ("BREAKS" if c.controller in CONTROLLED else "(exceeds)") if c.breaks_limit else "ok"))
    widths = [max(len(r[k]) for r in rows + [cols]) for k in range(len(cols))]
    fmt = lambda r: "  ".join(s.ljust(w) for s, w in zip(r, widths)).rstrip()  # noqa: E731
    lines = [head, fmt(cols), fmt(tuple("-" * w for w in widths))] + [fmt(r) for r in rows]
    levers = [lever_text(c, result.activation_threshold_mps2) for c in result.cases if c.lever is not None]
    if levers:
        lines += ["", "what would hold the breaking inputs:"] + [f"  {t}" for t in levers]
    return "\n".join(lines)


def worst_input_name(result: VerifyResult, case: VerifyCase) -> str:
    """``<spec>_p<grid index>_v<speed>_<controller>.csv``: one file per case, from the case alone."""
    return f"{result.spec_name}_p{case.point.index}_v{case.speed_mps:g}_{case.controller}.csv"


def worst_input_files(result: VerifyResult) -> dict[str, str]:
    """``{name: text}`` of every worst input above the limit (``breaks_limit``, every controller), in
    the format of the ``recorded`` maneuver (``spec.recorded_csv_text``): the header
    ``t_s,steering_wheel_deg``, then the steering-wheel angle at the OCP's nodes from t = 0 (0 deg),
    linear in between, the last value held; for ``write_artifacts`` (``verify --save-worst``)."""
    return {worst_input_name(result, c): recorded_csv_text(
                c.t_s, np.degrees(c.delta_rad) * result.steering_ratio)
            for c in result.cases if c.breaks_limit}

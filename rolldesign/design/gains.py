"""Minimal proportional gains per grid point (the stage after the estimator bank): bisection on
|K| of the law u = K a_y (MMST paper eq. (11), active only while |a_y| > threshold, eq. (13))
until the worst peak |LTR_d| over the design set is at the limit (paper (12), section 3.2).

Two criteria, both reported for every gain (``design.criterion`` picks the one bisected):

``simulation``
    The worst peak |LTR_d| over the design set simulated by ``rolldesign.sim.kernel`` (threshold,
    saturation and speed law included): every maneuver of ``design.maneuvers`` at every fraction
    of the steering limit, entered at every design speed. This is the paper's reading.
``certified``
    For the always-active linear loop frozen at a design speed v,
    ``x' = (A + B_u K C_ay) x + (B_delta + B_u K D_ay) delta``, ``LTR_d = C_ltr x``, the largest
    peak |LTR_d| over all inputs with |delta(t)| <= delta_max is exactly
    ``delta_max * integral_0^inf |h(t)| dt`` (h the impulse response to LTR_d; the bound is
    reached by delta = delta_max sign(h(T - t)) as T -> inf). Worst over the design speeds;
    delta_max is the steering limit at the road wheel. It ignores the threshold (13) and the
    speed law, so it certifies a different (always-active) loop; docs/reproduction.md compares.
    It is the same for every activation law (``controller.activation``): the always-active loop
    is what any law runs while it is on.

The simulation criterion runs the spec's activation law: the threshold (13) or ``roll_ltr``
(``sim.LoopSettings.from_spec``; the on/off state and on-timer per scenario in the kernel).

Beside the gain, every grid point records the peak brake force |u| of its binding scenario at
the shipped gain (``GainEntry.peak_brake_force_n``), to be compared with what the tyres can give,
``brake_capacity_n`` = mu m g / 2 (docs/spec.md, "The brake limit in the design"); it never
changes a gain. A point where no gain up to ``gain_max`` holds gets ranked remedies
(``Remedy``, ``_remedies``): a handful of candidate changes of the spec, each simulated on that
point's design set, and the smallest gain that holds for those that hold.

Sign: u > 0 brakes the right wheels and B_u = [0, -T/(2 Jzz), 0, 0] (eq. (3)), so with
u = K a_y the stabilising gains are K >= 0 ("physical"). The paper's table (14) prints -K.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rolldesign.errors import DesignError, SpecError
from rolldesign.spec.grid import GridPoint
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track
from rolldesign.spec.schema import MAX_BISECTION_STEPS
from rolldesign.sim.kernel import (MIN_SPEED_MPS, Batch, LoopSettings, PlantTable, SteeringInputs, plant_table, simulate_batch,
                  simulate_reference, steering_inputs, trace_reference)

__all__ = [
    "Scenario",
    "GainEntry",
    "GainSchedule",
    "Remedy",
    "brake_capacity_n",
    "tune_gains",
    "tune_gains_reference",
    "design_scenarios",
    "closed_loop",
    "l1_norm",
    "L1HorizonError",
    "certified_peak_ltr",
]

# l1_norm's work bound: samples of h per chunk (memory: a (chunk, n) array) and in all (time).
# The bundled specs need at most 6562 per chunk and 64408 in all; a roll mode at the load-time
# limit (c / (k - m g h) = 100 s) with a fast yaw mode needs some 10^7.
_L1_CHUNK = 1 << 16
_L1_MAX_SAMPLES = 1 << 24


# Scenarios per trace_reference call of ``_peak_brake_forces`` (memory: some 0.8 MB per scenario
# of 10,000 steps).
_TRACE_CHUNK = 64


# --------------------------------------------------------------------------- result types
@dataclass(frozen=True)
class Remedy:
    """One change of the spec that might let an infeasible grid point hold, and what the
    simulation (or the certified bound) says it reaches there.

    Attributes
    ----------
    change : str
        The change, in spec keys: ``lower controller.activation_threshold_mps2 to 2 (now 4 m/s^2)``.
    gain : float
        The gain it was evaluated at (the top of its bracket: ``gain_max``, or the raised one), N
        per m/s^2.
    peak_ltr : float
        Worst peak |LTR_d| over the point's design set, so changed, at ``gain`` (``math.inf``: the
        always-active loop is unstable, or the run is not finite).
    holds : bool
        ``peak_ltr`` is within the design limit.
    hold_gain : float
        The smallest gain that holds with the change (bisection to ``design.bisection.tolerance``
        on the point's design set); ``math.nan`` if it does not hold or was not bisected.
    verdict : str
        ``holds``; ``helps, not enough`` (cuts the excess over the limit by a quarter or more);
        ``does not help``; ``worse``.
    """

    change: str
    gain: float
    peak_ltr: float
    holds: bool
    hold_gain: float
    verdict: str


@dataclass(frozen=True)
class Scenario:
    """One scenario of the design set: a maneuver (its name in ``spec.maneuvers``) at a fraction
    of the steering limit, entered at a speed (m/s)."""

    maneuver: str
    fraction: float
    speed_mps: float


@dataclass(frozen=True)
class GainEntry:
    """The gain of one grid point and what it achieves.

    Attributes
    ----------
    point : GridPoint
    gain : float
        Physical sign, N per (m/s^2). For an infeasible point: ``design.bisection.gain_max``.
    feasible : bool
        The criterion holds at ``gain`` (re-simulated / recomputed after the bisection).
    peak_ltr : float
        Simulation criterion: worst peak |LTR_d| over the design set at ``gain``.
    binding : Scenario
        The scenario giving ``peak_ltr``.
    t_peak_s : float
        Time of that peak in the binding scenario, s.
    peak_ltr_uncontrolled : float
        Worst simulated peak |LTR_d| with K = 0.
    certified_peak_ltr : float
        Certified criterion at ``gain`` (worst over the design speeds); ``math.inf`` if the
        always-active loop is unstable at a design speed.
    certified_binding_speed_mps : float
        The design speed giving ``certified_peak_ltr``.
    bisection_steps : int
        Halvings of the bracket for this point (0 when K = 0 holds or the point is infeasible).
    peak_brake_force_n : float
        Peak |u| of the binding scenario at ``gain``, N: the largest |u| at the step ends of its
        numpy reference run (``sim.trace_reference``), saturation included. ``math.nan`` for an
        entry built without it.
    remedies : tuple of Remedy
        An infeasible point's remedies, ranked (best first); empty for a feasible point.
    diagnosis : tuple of str
        An infeasible point's message, one line per item (continuation lines indented): the
        ``[gains]`` error, or the warning under ``design.on_infeasible: emit``.
    """

    point: GridPoint
    gain: float
    feasible: bool
    peak_ltr: float
    binding: Scenario
    t_peak_s: float
    peak_ltr_uncontrolled: float
    certified_peak_ltr: float
    bisection_steps: int
    certified_binding_speed_mps: float = math.nan
    peak_brake_force_n: float = math.nan
    remedies: tuple[Remedy, ...] = ()
    diagnosis: tuple[str, ...] = ()


@dataclass(frozen=True)
class GainSchedule:
    """Gains of every grid point (in grid order) and how they were obtained."""

    entries: tuple[GainEntry, ...]
    criterion: str
    activation_threshold_mps2: float
    warnings: tuple[str, ...]


# --------------------------------------------------------------------------- design set
def design_scenarios(spec) -> tuple[tuple[Scenario, ...], SteeringInputs, np.ndarray]:
    """The design set of ``spec`` in a fixed order (maneuver, then fraction, then speed).

    Returns
    -------
    scenarios : tuple of Scenario, length M * F * V
    inputs : SteeringInputs
        One row per (maneuver, fraction): amplitude = fraction x
        ``limits.max_steering_wheel_angle_deg`` at the steering wheel, divided by
        ``vehicle.steering_ratio`` for the road wheel.
    input_of : (M * F * V,) int ndarray
        Row of ``inputs`` of each scenario.
    """
    d = spec.design
    for i, v in enumerate(d.speeds_mps):
        if not v > MIN_SPEED_MPS:
            raise SpecError(f"design.speeds_mps[{i}]: must exceed {MIN_SPEED_MPS:g} m/s (the single-track "
                            f"model (3) is singular at standstill), got {v:g}")
    profiles, scenarios, input_of = [], [], []
    for i_m, name in enumerate(d.maneuvers):
        if name not in spec.maneuvers:
            raise SpecError(f"design.maneuvers[{i_m}]: unknown maneuver {name!r}")
        for frac in d.steering_fractions:
            profiles.append((spec.maneuvers[name], frac * spec.limits.max_steering_wheel_angle_deg))
            for v in d.speeds_mps:
                scenarios.append(Scenario(name, float(frac), float(v)))
                input_of.append(len(profiles) - 1)
    inputs = steering_inputs(profiles, steering_ratio=spec.vehicle.steering_ratio,
                             time_step_s=d.time_step_s, duration_s=d.duration_s)
    return tuple(scenarios), inputs, np.array(input_of, dtype=np.int64)


@dataclass(frozen=True)
class _Evaluation:
    """Worst case over the design set of one candidate gain per point, (N,) arrays."""

    holds: np.ndarray
    worst: np.ndarray  # worst peak |LTR_d| (a lower bound where a run stopped at a violation)
    binding: np.ndarray  # scenario index of the worst
    t_peak: np.ndarray
    complete: np.ndarray  # every scenario ran to its end: ``worst`` is the full peak


class _Evaluator:
    """Runs the design set for one candidate gain per grid point, all points in one kernel call."""

    def __init__(self, spec, veh: VehicleParams, points: Sequence[GridPoint], simulate):
        self.simulate = simulate  # sim.simulate_batch, or sim.simulate_reference for the reference path
        self.scenarios, self.inputs, self.input_of = design_scenarios(spec)
        self.plants: PlantTable = plant_table(veh, [p.params for p in points])
        self.labels = [p.label for p in points]  # by position in `points`, as `idx`
        # The design target: the limit less the design margin (design_limit); verify and
        # simulate keep the limit itself.
        self.settings = dataclasses.replace(LoopSettings.from_spec(spec), ltr_limit=design_limit(spec))
        self.speeds = np.array([s.speed_mps for s in self.scenarios])
        self.calls = 0
        self.scenarios_run = 0

    def __call__(self, idx: np.ndarray, gains: np.ndarray, *, stop: bool,
                 first: np.ndarray | None = None) -> _Evaluation:
        """Worst case of point ``idx[j]`` at gain ``gains[j]``. ``first[j]`` is a scenario to run
        first within the point's group (the likely binding one, so a failure aborts early)."""
        return self.run(idx, gains, stop=stop, first=first)

    def run(self, idx: np.ndarray, gains: np.ndarray, *, stop: bool, first: np.ndarray | None = None,
            settings: LoopSettings | None = None, scenarios: np.ndarray | None = None, speed_scale: float = 1.0,
            finite: bool = True) -> _Evaluation:
        """``__call__`` with the design set changed, for the remedies of an infeasible point:
        ``settings`` instead of the spec's loop settings, only the ``scenarios`` (indices of
        ``self.scenarios``, the same for every point; default all), every entry speed times
        ``speed_scale``. ``finite=False``: a non-finite peak (a changed loop the RK4 step cannot
        integrate) counts as an infinite peak that fails, instead of raising."""
        sub = (np.arange(len(self.scenarios), dtype=np.int64) if scenarios is None
               else np.asarray(scenarios, dtype=np.int64))
        n_s = len(sub)
        order = np.tile(sub, (len(idx), 1))
        if first is not None:
            for j, f in enumerate(first):
                order[j] = np.concatenate(([f], sub[sub != f]))
        scen = order.ravel()
        grp = np.repeat(np.arange(len(idx)), n_s)
        speeds = self.speeds[scen] if speed_scale == 1.0 else self.speeds[scen] * speed_scale
        batch = Batch(plant=np.repeat(idx, n_s), steering=self.input_of[scen], speed_mps=speeds,
                      gain=np.repeat(gains, n_s), group=grp)
        res = self.simulate(self.plants, self.inputs, batch, settings=settings or self.settings,
                            stop_at_violation=stop)
        self.calls += 1
        self.scenarios_run += batch.size
        peak = res.peak_ltr.reshape(len(idx), n_s)
        bad = ~np.isfinite(peak)
        if bad.any() and finite:
            # NaN > limit is False: without this a NaN peak would count as holding.
            j, s = map(int, np.argwhere(bad)[0])
            raise DesignError("gains", f"grid point {self.labels[idx[j]]}: the simulation of "
                                       f"{_scenario_text(self.scenarios[order[j, s]])} at K = {gains[j]:g} "
                                       f"gives a non-finite peak |LTR_d| ({peak[j, s]!r}): a numerical fault; "
                                       "check design.time_step_s and the vehicle parameters")
        peak = np.where(bad, np.inf, peak)
        worst_j = np.argmax(peak, axis=1)
        rows = np.arange(len(idx))
        return _Evaluation(
            holds=~(res.violated.reshape(len(idx), n_s) | bad).any(axis=1),
            worst=peak[rows, worst_j],
            binding=order[rows, worst_j],
            t_peak=res.t_peak_s.reshape(len(idx), n_s)[rows, worst_j],
            complete=~(res.violated | res.aborted).reshape(len(idx), n_s).any(axis=1) | (not stop),
        )


# --------------------------------------------------------------------------- certified criterion
class L1HorizonError(DesignError):
    """``l1_norm`` would need more than ``_L1_MAX_SAMPLES`` samples: the loop's slowest mode is too
    slow for its fastest (a nearly marginal loop). ``certified_peak_ltr`` adds the speed, its
    callers the grid point."""

    def __init__(self, message: str):
        self.detail = message
        super().__init__("gains", message)


def closed_loop(veh: VehicleParams, p: RollParams, v: float, gain: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The always-active linear loop u = K a_y at the frozen speed v (eq. (3), (11), (6)).

    Returns
    -------
    a : (4, 4) ndarray, 1/s
        A + B_u K C_ay.
    b : (4,) ndarray
        B_delta + B_u K D_ay, per rad of road-wheel angle.
    c : (4,) ndarray
        C_ltr (LTR_d has no feedthrough from delta).
    """
    m = single_track(veh, p, v)
    return (m.a + gain * np.outer(m.b_u, m.c_ay), m.b_delta + gain * m.d_ay * m.b_u, m.c_ltr.copy())


def l1_norm(a: np.ndarray, b: np.ndarray, c: np.ndarray, *, rel_tol: float = 1e-9) -> float:
    """L1 norm ``integral_0^inf |c e^{a t} b| dt`` of a SISO impulse response (no feedthrough).

    Exact up to ``rel_tol``: h is sampled with exp(a tau) (tau a small fraction of the fastest
    time constant), its zero crossings are located by Newton steps on h(t) = c e^{a t} b, and
    between consecutive zeros the integral is exact, ``c a^-1 (x(t1) - x(t0))`` with
    x(t) = e^{a t} b. The tail after the horizon T is bounded with P (a'P + P a = -I):
    ``|h(t)| <= sqrt(c P^-1 c') sqrt(x'Px)`` and x'Px decays at least as exp(-t / lambda_max(P)),
    so the tail is at most ``2 lambda_max(P) sqrt(c P^-1 c') sqrt(x_T' P x_T)``; T grows until
    that is below ``rel_tol`` of the integral, and the bound is added (the result is an upper
    bound of the norm, too high by at most ``rel_tol``).

    Parameters
    ----------
    a : (n, n) ndarray, 1/s
    b, c : (n,) ndarray

    Returns
    -------
    float
        In units of c b s; ``math.inf`` if ``a`` is not Hurwitz.

    Raises
    ------
    L1HorizonError
        The tail is still above ``rel_tol`` after ``_L1_MAX_SAMPLES`` samples (a nearly marginal
        loop: its slowest mode decays some 10^6 times slower than its fastest). Memory is bounded
        by ``_L1_CHUNK`` samples at a time whatever the loop.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c = np.asarray(c, dtype=float)
    lam = np.linalg.eigvals(a)
    if not np.all(lam.real < 0.0):
        return math.inf
    if not np.any(b) or not np.any(c):
        return 0.0
    p = scipy.linalg.solve_continuous_lyapunov(a.T, -np.eye(len(a)))
    p = 0.5 * (p + p.T)
    gamma = math.sqrt(max(float(c @ np.linalg.solve(p, c)), 0.0))
    decay = 2.0 * float(np.max(np.linalg.eigvalsh(p)))  # sqrt(V) decays at least as exp(-t/decay)
    ainv_c = np.linalg.solve(a.T, c)  # c a^-1 as a vector: integral of h from t0 to t1 = ainv_c . (x1 - x0)
    # 40 samples per fastest time constant / oscillation: no two zeros of h fall between samples.
    tau = 0.025 / float(np.max(np.abs(lam)))
    phi = scipy.linalg.expm(a * tau)
    horizon = 8.0 / float(np.min(-lam.real))  # first guess; extended below until the tail is small
    total = 0.0
    x0 = b.copy()  # x(t) at the start of the current chunk
    t_chunk = 0.0
    seg_start_x = b.copy()  # x at the last zero crossing (start of the current sign segment)
    used = 0
    while True:
        if used >= _L1_MAX_SAMPLES:
            slow = 1.0 / float(np.min(-lam.real))
            raise L1HorizonError(
                f"the L1 norm of the always-active loop did not converge within {_L1_MAX_SAMPLES} samples "
                f"({t_chunk:.3g} s): its slowest mode has the time constant {slow:.3g} s against {tau / 0.025:.3g} s "
                f"for its fastest (ratio {slow * 0.025 / tau:.3g}); the loop is nearly marginal. Raise the roll "
                "stiffness margin k - m g h, change design.bisection.gain_max, or use design.criterion: simulation")
        # Bounded chunks (memory); the first chunks of a well-damped loop are below the bound,
        # so its result does not depend on it.
        n = min(_L1_CHUNK, max(16, int(math.ceil((horizon - t_chunk) / tau))))
        used += n
        xs = _powers_apply(phi, x0, n)  # (n + 1, 4): x at t_chunk + k tau
        h = xs @ c
        s = np.sign(h)
        cross = np.nonzero(s[:-1] * s[1:] < 0)[0]
        for k in cross:
            xz = _zero_crossing(a, c, xs[k], h[k], h[k + 1], tau)
            total += abs(float(ainv_c @ (xz - seg_start_x)))
            seg_start_x = xz
        x_end = xs[-1]
        t_chunk += n * tau
        running = total + abs(float(ainv_c @ (x_end - seg_start_x)))
        tail = decay * gamma * math.sqrt(max(float(x_end @ p @ x_end), 0.0))
        if tail <= rel_tol * running or t_chunk > 1e4 * horizon:
            return running + tail
        x0 = x_end
        horizon = 2.0 * t_chunk


def _powers_apply(phi: np.ndarray, x0: np.ndarray, n: int) -> np.ndarray:
    """Rows phi^k x0 for k = 0 .. n, by doubling (log2 n matrix products instead of n)."""
    out = [x0[None, :]]
    m = 1
    pw = phi.copy()  # phi^m
    while m <= n:
        block = np.concatenate(out, axis=0)
        out.append(block @ pw.T)
        m *= 2
        pw = pw @ pw
    return np.concatenate(out, axis=0)[: n + 1]


def _zero_crossing(a, c, xk, hk, hk1, tau) -> np.ndarray:
    """x at the zero of h between t_k and t_k + tau (h(t_k) = hk, h(t_k + tau) = hk1), found from
    the linear-interpolation guess by Newton steps on h(s) = c e^{a s} x_k (h'(s) = c a e^{a s} x_k)."""
    s = tau * hk / (hk - hk1)
    x = _expm_times(a, s, xk)
    for _ in range(4):
        hs = float(c @ x)
        dh = float(c @ (a @ x))
        if dh == 0.0:
            break
        s_new = min(max(s - hs / dh, 0.0), tau)
        done = abs(s_new - s) <= 1e-14 * tau
        s = s_new
        x = _expm_times(a, s, xk)
        if done:
            break
    return x


def _expm_times(a: np.ndarray, s: float, x: np.ndarray) -> np.ndarray:
    """e^{a s} x by its Taylor series, for the short steps s <= tau of ``l1_norm`` (|a s| is a few
    hundredths there, so 20 terms are far past double precision; scipy's expm is slow for such
    tiny arguments)."""
    term = x.copy()
    out = x.copy()
    for j in range(1, 30):
        term = (a @ term) * (s / j)
        out += term
        if not (np.abs(term) > 1e-17 * np.abs(out)).any():  # the method: np.any costs 3 x the test
            break
    return out


def certified_peak_ltr(veh: VehicleParams, p: RollParams, gain: float, speeds_mps: Sequence[float],
                       delta_max_rad: float) -> tuple[float, float]:
    """Certified criterion: max over ``speeds_mps`` of delta_max x L1 norm of the always-active
    loop at that frozen speed. Returns (peak |LTR_d| bound, the binding speed in m/s);
    (inf, speed) if the loop is unstable at some speed."""
    best, best_v = -1.0, float(speeds_mps[0])
    for v in speeds_mps:
        try:
            val = delta_max_rad * l1_norm(*closed_loop(veh, p, v, gain))
        except L1HorizonError as exc:
            raise L1HorizonError(f"at K = {gain:g}, v = {v:g} m/s: {exc.detail}") from None
        if val > best:
            best, best_v = val, float(v)
        if math.isinf(val):
            break
    return best, best_v


def _certified(veh: VehicleParams, pt: GridPoint, gain: float, speeds_mps, delta_max_rad: float) -> tuple[float, float]:
    """``certified_peak_ltr`` at grid point ``pt``; a loop too slow to integrate names the point."""
    try:
        return certified_peak_ltr(veh, pt.params, gain, speeds_mps, delta_max_rad)
    except L1HorizonError as exc:
        raise DesignError("gains", f"grid point {pt.label}: {exc.detail}") from None


# --------------------------------------------------------------------------- bisection
def tune_gains(spec, veh: VehicleParams, points: tuple[GridPoint, ...], *,
               progress: Callable[[str, int, int], None] | None = None) -> GainSchedule:
    """The minimal gain of every grid point (MMST paper section 3.2, table (14)).

    Per point: K = 0 if the uncontrolled car holds; otherwise bisection on [0, gain_max] to
    ``design.bisection.tolerance``, all points' bisections advancing together (one simulator call
    per halving). The result is re-simulated (and the certified bound recomputed) at the
    returned gain. Where peak |LTR_d| is seen to rise with |K| between sampled gains, a warning
    is recorded (bisection assumes it does not).

    Raises
    ------
    DesignError
        ``[gains]``: no gain up to gain_max holds at some grid point (unless
        ``design.on_infeasible == "emit"``, which returns the point with ``feasible=False``),
        or the returned gain failed its re-check. An infeasible point's message (one problem
        per point, at most ``_MAX_REPORTED`` and a count) ranks the remedies ``_remedies``
        simulated; under ``emit`` it is the point's ``diagnosis`` and a warning.

    ``progress(stage, done, total)``, if given, is told each step: the bracket, each halving
    (``total`` is the most halvings the tolerance allows), the final re-simulation, and the
    certified bounds point by point (in steps of about 5 %): a large grid is seen advancing.
    """
    return _tune(spec, veh, points, simulate=simulate_batch, progress=progress)


def tune_gains_reference(spec, veh: VehicleParams, points: tuple[GridPoint, ...]) -> GainSchedule:
    """``tune_gains`` on the plain path: every simulation by ``sim.simulate_reference`` (batched
    numpy RK4, no compiled kernel, no settle exit). The same bisection, so the same gains; slow
    (some 100 x): the reference of tests/test_fastpath.py and a baseline of benchmarks/run.py."""
    return _tune(spec, veh, points, simulate=simulate_reference)


def design_limit(spec) -> float:
    """The peak |LTR_d| the gains must keep on the design set: ``limits.ltr_limit x (1 -
    design.ltr_margin)``."""
    return float(spec.limits.ltr_limit) * (1.0 - float(spec.design.ltr_margin))


def _tune(spec, veh: VehicleParams, points: tuple[GridPoint, ...], *, simulate,
          progress: Callable[[str, int, int], None] | None = None) -> GainSchedule:
    def report(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    d = spec.design
    if d is None:
        raise ValueError("spec has no design section")
    limit = design_limit(spec)
    gmax = float(d.bisection.gain_max)
    tol = float(d.bisection.tolerance)
    n_pts = len(points)
    ev = _Evaluator(spec, veh, points, simulate)
    delta_max = math.radians(spec.limits.max_steering_wheel_angle_deg) / spec.vehicle.steering_ratio
    speeds = tuple(float(v) for v in d.speeds_mps)
    mono_tol = float(d.settle_tolerance) + 1e-9  # simulated peaks are upper bounds within settle_tolerance
    idx_all = np.arange(n_pts)
    warnings: list[str] = _step_size_check(spec, veh, points, speeds)

    # K = 0 and K = gain_max for every point, full runs: the uncontrolled peaks, the top of the
    # bracket, and the best peak reached if it is infeasible.
    report("gains: K = 0 and K = gain_max", 0, 1)
    both = ev(np.concatenate([idx_all, idx_all]), np.concatenate([np.zeros(n_pts), np.full(n_pts, gmax)]),
              stop=False)
    report("gains: K = 0 and K = gain_max", 1, 1)
    # (the halvings the tolerance needs: every bracket starts as [0, gain_max])
    halvings = min(MAX_BISECTION_STEPS, max(1, math.ceil(math.log2(gmax / tol)))) if tol > 0 else MAX_BISECTION_STEPS
    unc = _take(both, slice(0, n_pts))
    top = _take(both, slice(n_pts, 2 * n_pts))
    samples: list[list[tuple[float, float, bool, bool]]] = [  # (K, worst, holds, complete)
        [(0.0, float(unc.worst[i]), bool(unc.holds[i]), True), (gmax, float(top.worst[i]), bool(top.holds[i]), True)]
        for i in range(n_pts)
    ]

    if d.criterion == "simulation":
        ok0, oktop = unc.holds, top.holds
        measure = None
    else:
        cert = lambda i, k: _certified(veh, points[i], k, speeds, delta_max)[0]  # noqa: E731
        c0 = np.array([cert(i, 0.0) for i in range(n_pts)])
        ctop = np.array([cert(i, gmax) for i in range(n_pts)])
        ok0, oktop = c0 <= limit, ctop <= limit
        measure = cert
        csamples = [[(0.0, c0[i]), (gmax, ctop[i])] for i in range(n_pts)]

    lo = np.zeros(n_pts)
    hi = np.where(ok0, 0.0, gmax)
    steps = np.zeros(n_pts, dtype=int)
    bisect = ~ok0 & oktop
    first = unc.binding.copy()  # the scenario likely to fail first: run it first in its group
    while True:
        # The load-time bound tolerance >= gain_max / 2^MAX_BISECTION_STEPS ends the loop within
        # that many halvings; the step cap (and stopping where the midpoint is no longer strictly
        # inside the bracket, below the float spacing) keeps a spec built in code from looping.
        act = np.nonzero(bisect & (hi - lo > tol) & (steps < MAX_BISECTION_STEPS)
                         & (0.5 * (lo + hi) > lo) & (0.5 * (lo + hi) < hi))[0]
        if act.size == 0:
            break
        mid = 0.5 * (lo[act] + hi[act])
        if measure is None:
            e = ev(act, mid, stop=True, first=first[act])
            holds = e.holds
            for j, i in enumerate(act):
                samples[i].append((float(mid[j]), float(e.worst[j]), bool(e.holds[j]), bool(e.complete[j])))
                if not e.holds[j]:
                    first[i] = e.binding[j]
        else:
            vals = np.array([measure(i, k) for i, k in zip(act, mid)])
            holds = vals <= limit
            for j, i in enumerate(act):
                csamples[i].append((float(mid[j]), float(vals[j])))
        hi[act] = np.where(holds, mid, hi[act])
        lo[act] = np.where(holds, lo[act], mid)
        steps[act] += 1
        report("gains: bisection", int(steps.max()), halvings)

    feasible = ok0 | oktop
    gains = shipped_gains(np.where(feasible, hi, gmax), spec.output.c_scalar)
    # Re-simulate every point at its gain, full runs: verification and the reported numbers.
    report("gains: re-simulation at the gains", 0, 1)
    fin = ev(idx_all, gains, stop=False)
    report("gains: re-simulation at the gains", 1, 1)
    every = max(1, n_pts // 20)
    certs = []
    for i in range(n_pts):
        if i % every == 0:
            report("gains: certified L1 bounds", i, n_pts)
        certs.append(_certified(veh, points[i], float(gains[i]), speeds, delta_max))
    report("gains: certified L1 bounds", n_pts, n_pts)

    for i in range(n_pts):
        samples[i].append((float(gains[i]), float(fin.worst[i]), bool(fin.holds[i]), True))
        warnings += _monotonicity_warnings(points[i], samples[i], "simulated", mono_tol)
        if measure is not None:
            csamples[i].append((float(gains[i]), certs[i][0]))
            warnings += _monotonicity_warnings(points[i], [(k, v, v <= limit, True) for k, v in csamples[i]],
                                               "certified", 1e-9)

    # The brake force the gains ask for (never a design input: brake_capacity_n is for warnings).
    report("gains: peak brake force of the binding scenarios", 0, 1)
    peak_u = _peak_brake_forces(ev, idx_all, gains, fin.binding)
    report("gains: peak brake force of the binding scenarios", 1, 1)

    entries, infeasible = [], []
    for i, pt in enumerate(points):
        sc = ev.scenarios[int(fin.binding[i])]
        holds = bool(fin.holds[i]) if measure is None else bool(certs[i][0] <= limit)
        if feasible[i] and not holds:
            raise DesignError("gains", f"the gain {gains[i]:g} N/(m/s^2) found for {pt.label} does not hold "
                              f"when re-checked (peak |LTR_d| {_peak_text(fin.worst[i], certs[i][0], measure)}); "
                              "lower design.bisection.tolerance or design.time_step_s")
        if feasible[i] and measure is not None and not fin.holds[i]:
            warnings.append(f"{pt.label}: the certified gain {gains[i]:g} keeps the always-active loop within "
                            f"the limit, but the simulated loop (threshold, speed law) peaks at "
                            f"{fin.worst[i]:.4f} in {_scenario_text(sc)}")
        if feasible[i] and fin.t_peak[i] >= d.duration_s - 10 * d.time_step_s and fin.worst[i] > 0:
            warnings.append(f"{pt.label}: the binding peak is at the end of the simulated horizon "
                            f"({fin.t_peak[i]:.3f} s); raise design.duration_s")
        if not feasible[i]:
            infeasible.append(i)
        entries.append(GainEntry(
            point=pt, gain=float(gains[i]), feasible=bool(feasible[i] and holds), peak_ltr=float(fin.worst[i]),
            binding=sc, t_peak_s=float(fin.t_peak[i]), peak_ltr_uncontrolled=float(unc.worst[i]),
            certified_peak_ltr=float(certs[i][0]), bisection_steps=int(steps[i]),
            certified_binding_speed_mps=float(certs[i][1]), peak_brake_force_n=float(peak_u[i]),
        ))
    if infeasible:
        report("gains: remedies of the infeasible points", 0, 1)
        remedies, notes = _remedies(spec, veh, points, ev, infeasible, top, certs, peak_u, measure)
        report("gains: remedies of the infeasible points", 1, 1)
        texts = []
        for i in infeasible:
            lines = _infeasible_lines(spec, points[i], samples[i], ev, top, i, certs[i], measure, peak_u[i],
                                      remedies[i], notes)
            entries[i] = dataclasses.replace(entries[i], remedies=remedies[i], diagnosis=tuple(lines))
            texts.append("\n".join(lines))
        if d.on_infeasible == "error":
            # One problem per point, each printed with its own `error: FILE:` prefix; after
            # _MAX_REPORTED points, a count (every point's text is in the JSON under `emit`).
            shown = texts[:_MAX_REPORTED]
            if len(texts) > _MAX_REPORTED:
                shown.append(f"... and {len(texts) - _MAX_REPORTED} more grid point(s) where no gain up to "
                             f"design.bisection.gain_max = {gmax:g} holds (design.on_infeasible: emit writes "
                             "them all, with their remedies, into the JSON's gains.warnings)")
            raise DesignError("gains", shown)
        warnings += texts
    return GainSchedule(entries=tuple(entries), criterion=d.criterion,
                        activation_threshold_mps2=float(spec.controller.activation_threshold_mps2),
                        warnings=tuple(warnings))


def shipped_gains(gains: np.ndarray, scalar: str) -> np.ndarray:
    """The gains as the header holds them: with ``float`` tables, each rounded *up* to a float32
    (more braking, never less), so that the re-simulation after the bisection verifies exactly
    the value that firmware runs. Dyadic bisection results of a float32-exact ``gain_max`` (the
    bundled specs) are already float32-exact and do not move."""
    if scalar != "float":
        return gains
    g32 = np.asarray(gains, dtype=np.float32)
    low = g32.astype(np.float64) < gains
    g32[low] = np.nextafter(g32[low], np.float32(np.inf))
    return g32.astype(np.float64)


# RK4's stability region reaches |lambda dt| ~ 2.8 on the real and the imaginary axis; beyond
# ~2.5 a stiff closed loop would blow up numerically and read as "fails". Well inside it (< 0.5)
# RK4 is accurate to far better than the bisection tolerance.
_RK4_STABLE = 2.5
_RK4_ACCURATE = 0.5


def _step_size_check(spec, veh: VehicleParams, points, speeds) -> list[str]:
    """Fail if the RK4 step cannot integrate the always-active loop at gain_max (the stiffest
    loop a candidate makes) at a design speed; warn if it is only marginally accurate there, or
    unstable at the braking floor MIN_SPEED_MPS (reached only when braking nearly stops the car)."""
    d = spec.design
    dt, gmax = d.time_step_s, d.bisection.gain_max
    out = []

    def worst_at(vs):
        worst, where = 0.0, ""
        for pt in points:
            for v in vs:
                for k in (0.0, gmax):
                    lam = float(np.max(np.abs(np.linalg.eigvals(closed_loop(veh, pt.params, v, k)[0])))) * dt
                    if lam > worst:
                        worst, where = lam, f"K = {k:g} at {pt.label}, {v:g} m/s"
        return worst, where

    worst, where = worst_at(speeds)
    if worst > _RK4_STABLE:
        raise DesignError("gains", f"design.time_step_s = {dt:g} s is too large for {where}: |lambda| dt = "
                          f"{worst:.2f} > {_RK4_STABLE} leaves RK4's stability region; lower design.time_step_s "
                          "or design.bisection.gain_max")
    if worst > _RK4_ACCURATE:
        out.append(f"design.time_step_s = {dt:g} s is coarse for {where} (|lambda| dt = {worst:.2f} > "
                   f"{_RK4_ACCURATE}); check the gains with half the step")
    if d.speed_dynamics == "braking":
        worst, where = worst_at((MIN_SPEED_MPS,))
        if worst > _RK4_STABLE:
            out.append(f"design.time_step_s = {dt:g} s is unstable for {where} (|lambda| dt = {worst:.2f}), "
                       "a speed reached only if braking nearly stops the car; lower design.time_step_s")
    return out


def _take(e: _Evaluation, sl: slice) -> _Evaluation:
    return _Evaluation(e.holds[sl], e.worst[sl], e.binding[sl], e.t_peak[sl], e.complete[sl])


def _monotonicity_warnings(pt: GridPoint, samples, what: str, tol: float) -> list[str]:
    """At most one warning per point where the sampled worst peak rises with |K|.

    ``samples`` are (K, worst peak, holds, complete). Complete samples are compared by value;
    an incomplete one (a run stopped at its first violation) is only known to exceed the limit,
    so it contradicts monotonicity only where a smaller gain held.
    """
    full = sorted({(k, v) for k, v, _, c in samples if c})
    rises = [(k1, v1, k2, v2) for (k1, v1), (k2, v2) in zip(full, full[1:]) if k2 > k1 and v2 > v1 + tol]
    held = [k for k, _, h, _ in samples if h]
    broken = [k for k, _, h, _ in samples if not h and held and min(held) < k]
    out = []
    if rises:
        k1, v1, k2, v2 = max(rises, key=lambda r: r[3] - r[1])
        out.append(f"{pt.label}: {what} peak |LTR_d| rises with |K| between {len(rises)} pair(s) of sampled "
                   f"gains (most from {v1:.6f} at K={k1:g} to {v2:.6f} at K={k2:g}); the bisection assumes it "
                   "does not, so the gain there may not be the smallest that holds")
    if broken:
        out.append(f"{pt.label}: K={min(held):g} holds but the larger K={min(broken):g} does not ({what} peak "
                   "|LTR_d| rises with |K|); the bisection assumes it does not")
    return out


def _scenario_text(sc: Scenario) -> str:
    return f"'{sc.maneuver}' x{sc.fraction:g} at {sc.speed_mps:g} m/s"


def _peak_text(sim_peak: float, cert_peak: float, measure) -> str:
    return f"certified {cert_peak:.4f}" if measure is not None else f"simulated {sim_peak:.4f}"


# --------------------------------------------------------------------------- brakes and remedies
# Infeasible grid points a design error spells out one by one; the rest are counted.
_MAX_REPORTED = 10
# A remedy "helps" when it cuts the excess of the peak over the limit by at least this fraction.
_HELPS = 0.25
# Ratios of the remedies: a larger bracket (the first the RK4 step can integrate), slower speeds.
_GAIN_FACTORS = (4.0, 2.0)
_SPEED_FACTOR = 0.9


def brake_capacity_n(spec) -> float:
    """The differential brake force the tyres can give, N: ``F_max = mu m g / 2``
    (``vehicle.tyre_road_friction``, ``vehicle.mass_kg``, ``vehicle.gravity_mps2``).

    u brakes the wheels of one side; at rest they carry half the weight, and a tyre's force is at
    most mu times its load. In the turn the law brakes the outer wheels (u = K a_y > 0 brakes the
    right wheels in a left turn), which the lateral load transfer loads more, up to (1 + |LTR|) / 2
    of the weight; but they also carry most of the cornering force, and the friction ellipse
    leaves them ``mu F_z sqrt(1 - (a_y / (mu g))^2)`` for braking (with the lateral force shared
    in proportion to load): 0.45 .. 0.6 m g at a_y = 0.8 g, |LTR| = 0.5 .. 1, mu = 1. So mu m g / 2
    is the round figure of the braked side's capacity in a hard turn, within some 20 % either
    way, not a strict bound (docs/spec.md). Used for warnings only, never in the design.
    """
    v = spec.vehicle
    return float(v.tyre_road_friction) * float(v.mass_kg) * float(v.gravity_mps2) / 2.0


def _peak_brake_forces(ev: _Evaluator, idx: np.ndarray, gains: np.ndarray, binding: np.ndarray) -> np.ndarray:
    """Peak |u| (N) of scenario ``binding[j]`` of point ``idx[j]`` at gain ``gains[j]``: the largest
    |u| at the step ends of its numpy reference run (``sim.trace_reference``, the same RK4,
    switching law and saturation as the kernel, which reports no brake force). A zero gain brakes
    with 0 and is not run. Some 0.3 ms per step for a chunk of up to _TRACE_CHUNK scenarios."""
    out = np.zeros(len(idx))
    run = np.nonzero(np.asarray(gains) != 0.0)[0]
    for a in range(0, len(run), _TRACE_CHUNK):
        js = run[a:a + _TRACE_CHUNK]
        b = np.asarray(binding)[js]
        batch = Batch(plant=np.asarray(idx)[js], steering=ev.input_of[b], speed_mps=ev.speeds[b],
                      gain=np.asarray(gains, dtype=float)[js])
        tr = trace_reference(ev.plants, ev.inputs, batch, settings=ev.settings)
        out[js] = np.max(np.abs(tr.u_n), axis=1)
    return out


def _rk4_worst(veh: VehicleParams, points, speeds, gain: float, dt: float) -> float:
    """The largest |lambda| dt of the always-active loop at ``gain`` over ``points`` x ``speeds``."""
    return max(float(np.max(np.abs(np.linalg.eigvals(closed_loop(veh, pt.params, v, gain)[0])))) * dt
               for pt in points for v in speeds)


@dataclass(frozen=True)
class _Candidate:
    """One remedy to simulate: at grid positions ``points``, the design set with ``settings``, only
    ``scenarios`` (None: all), speeds times ``speed_scale``, at ``gain_top``; ``gain_lo`` is a gain
    known to fail (0: none known)."""

    change: str
    points: np.ndarray
    settings: LoopSettings
    scenarios: np.ndarray | None
    speed_scale: float
    gain_lo: float
    gain_top: float

    def run(self, ev: _Evaluator, idx: np.ndarray, gains: np.ndarray, *, stop: bool) -> _Evaluation:
        return ev.run(idx, gains, stop=stop, settings=self.settings, scenarios=self.scenarios,
                      speed_scale=self.speed_scale, finite=False)


def _verdict(peak: float, holds: bool, before: float, limit: float) -> str:
    if holds:
        return "holds"
    if peak > before + 1e-4:
        return "worse"
    return "helps, not enough" if before - peak >= _HELPS * (before - limit) else "does not help"


def _ranked(remedies: list[Remedy]) -> tuple[Remedy, ...]:
    """Best first: by the peak reached, to the 4 decimals printed (a tie keeps the candidates'
    order, so that noise in the last bits cannot reorder the message)."""
    return tuple(sorted(remedies, key=lambda r: round(r.peak_ltr, 4)))


def _remedies(spec, veh: VehicleParams, points, ev: _Evaluator, infeasible: list[int], top: _Evaluation, certs,
              peak_u: np.ndarray, measure) -> tuple[dict[int, tuple[Remedy, ...]], tuple[str, ...]]:
    """Ranked remedies of every infeasible point (by position), and notes on the remedies that
    could not be evaluated.

    Simulation criterion: each candidate change is simulated once on the design set of every
    infeasible point it applies to, at the top of its bracket (one batched kernel call of those
    points' scenarios), and where it holds the smallest gain that holds is bisected as in
    ``_tune`` (at most log2(bracket / tolerance) calls of those points). The candidates: a 4 x
    larger ``gain_max`` (2 x, if the RK4 step cannot integrate 4 x); the activation law on
    earlier (the threshold halved, and 0; for ``roll_ltr`` the on level halved, and the minimum
    on-time doubled, at least 0.5 s); the brake limit raised to ``brake_capacity_n`` (removed,
    if it is already above) at points where it binds at ``gain_max``; the design speeds 10 %
    lower; the design set without the binding maneuver (with more than one maneuver). About a
    dozen calls of a few points' scenarios in all, whatever the grid: seconds at most.

    Certified criterion: the bound at 4 x ``gain_max``, the steering limit that brings the bound
    to the limit (it is proportional to it) and the simulated criterion's peak at ``gain_max``.
    """
    d = spec.design
    gmax = float(d.bisection.gain_max)
    limit = design_limit(spec)
    bad = np.array(infeasible, dtype=np.int64)
    speeds = tuple(float(v) for v in d.speeds_mps)
    if measure is not None:
        return _certified_remedies(spec, veh, points, bad, top, certs, speeds, limit), ()
    base = ev.settings
    pts = [points[i] for i in bad]
    dt = float(d.time_step_s)
    cands: list[_Candidate] = []
    notes: list[str] = []
    for f in _GAIN_FACTORS:
        if _rk4_worst(veh, pts, speeds, f * gmax, dt) <= _RK4_STABLE:
            cands.append(_Candidate(f"raise design.bisection.gain_max to {f * gmax:g}", bad, base, None, 1.0,
                                    gmax, f * gmax))
            break
    else:
        notes.append(f"raising design.bisection.gain_max to {_GAIN_FACTORS[-1] * gmax:g} needs a smaller "
                     f"design.time_step_s (|lambda| dt > {_RK4_STABLE} there: RK4 would not integrate it)")
    act = spec.controller.activation
    if act.law == "accel_threshold":
        thr = base.activation_threshold_mps2
        if thr > 0:
            for new, what in ((0.5 * thr, ""), (0.0, ": always active")):
                cands.append(_Candidate(f"lower controller.activation_threshold_mps2 to {new:g} (now {thr:g} "
                                        f"m/s^2{what})", bad,
                                        dataclasses.replace(base, activation_threshold_mps2=new), None, 1.0, 0.0,
                                        gmax))
    else:
        on, off = base.ltr_on_level, base.ltr_off_level
        new_on = 0.5 * on
        new_off = min(off, new_on)
        also = f", off_level to {new_off:g} (now {off:g})" if new_off != off else ""
        cands.append(_Candidate(f"lower controller.activation.on_level to {new_on:g} (now {on:g}){also}", bad,
                                dataclasses.replace(base, ltr_on_level=new_on, ltr_off_level=new_off), None, 1.0,
                                0.0, gmax))
        mot = base.min_on_time_s
        new_mot = max(2.0 * mot, 0.5)
        cands.append(_Candidate(f"raise controller.activation.min_on_time_s to {new_mot:g} s (now {mot:g} s)", bad,
                                dataclasses.replace(base, min_on_time_s=new_mot), None, 1.0, 0.0, gmax))
    lim = spec.controller.max_brake_force_n
    if lim is not None:
        binds = bad[peak_u[bad] >= float(lim) * (1.0 - 1e-9)]
        cap = brake_capacity_n(spec)
        if binds.size and lim < math.floor(cap):
            cands.append(_Candidate(f"raise controller.max_brake_force_n to {math.floor(cap):g} N, F_max = mu m g / 2 "
                                    f"(now {lim:g} N)", binds,
                                    dataclasses.replace(base, max_brake_force_n=float(math.floor(cap))), None, 1.0,
                                    0.0, gmax))
        elif binds.size:
            cands.append(_Candidate(f"remove controller.max_brake_force_n (now {lim:g} N, at or above F_max = "
                                    f"mu m g / 2 = {cap:.0f} N: more than the tyres can give)", binds,
                                    dataclasses.replace(base, max_brake_force_n=math.inf), None, 1.0, 0.0, gmax))
    slow = [_SPEED_FACTOR * v for v in speeds]
    if all(v > MIN_SPEED_MPS for v in slow) and _rk4_worst(veh, pts, slow, gmax, dt) <= _RK4_STABLE:
        cands.append(_Candidate(
            f"lower design.speeds_mps (and limits.max_speed_mps) by {100 * (1 - _SPEED_FACTOR):.0f} % "
            f"({', '.join(f'{v:g}' for v in speeds)} -> {', '.join(f'{v:.4g}' for v in slow)} m/s)",
            bad, base, None, _SPEED_FACTOR, 0.0, gmax))
    names = list(dict.fromkeys(d.maneuvers))
    if len(names) > 1:
        for name in names:
            at = bad[np.array([ev.scenarios[int(top.binding[i])].maneuver == name for i in bad])]
            if at.size:
                keep = np.array([j for j, sc in enumerate(ev.scenarios) if sc.maneuver != name], dtype=np.int64)
                cands.append(_Candidate(f"drop '{name}' from design.maneuvers", at, base, keep, 1.0, 0.0, gmax))

    found: dict[int, list[Remedy]] = {int(i): [] for i in bad}
    for c in cands:
        e = c.run(ev, c.points, np.full(len(c.points), c.gain_top), stop=False)
        hold_gain = np.full(len(c.points), math.nan)
        ok = np.nonzero(e.holds)[0]
        if ok.size:
            hold_gain[ok] = _smallest_holding_gain(ev, c, c.points[ok], float(d.bisection.tolerance))
        for j, i in enumerate(c.points):
            peak, holds = float(e.worst[j]), bool(e.holds[j])
            found[int(i)].append(Remedy(c.change, c.gain_top, peak, holds, float(hold_gain[j]),
                                        _verdict(peak, holds, float(top.worst[i]), limit)))
    return {i: _ranked(r) for i, r in found.items()}, tuple(notes)


def _smallest_holding_gain(ev: _Evaluator, c: _Candidate, idx: np.ndarray, tol: float) -> np.ndarray:
    """The bisection of ``_tune`` for candidate ``c`` at points ``idx``, which hold at
    ``c.gain_top``: the smallest gain in [``c.gain_lo``, ``c.gain_top``] that holds, to ``tol``
    (K = 0 first when nothing is known to fail), all points together."""
    n = len(idx)
    lo = np.full(n, c.gain_lo)
    hi = np.full(n, c.gain_top)
    if c.gain_lo == 0.0:
        hi = np.where(c.run(ev, idx, np.zeros(n), stop=True).holds, 0.0, hi)
    for _ in range(MAX_BISECTION_STEPS):
        act = np.nonzero((hi - lo > tol) & (0.5 * (lo + hi) > lo) & (0.5 * (lo + hi) < hi))[0]
        if act.size == 0:
            break
        mid = 0.5 * (lo[act] + hi[act])
        holds = c.run(ev, idx[act], mid, stop=True).holds
        hi[act] = np.where(holds, mid, hi[act])
        lo[act] = np.where(holds, lo[act], mid)
    return hi


def _certified_remedies(spec, veh: VehicleParams, points, bad: np.ndarray, top: _Evaluation, certs, speeds,
                        limit: float) -> dict[int, tuple[Remedy, ...]]:
    """The certified criterion's remedies (``_remedies``): closed forms, a few L1 norms per point."""
    gmax = float(spec.design.bisection.gain_max)
    deg = float(spec.limits.max_steering_wheel_angle_deg)
    delta_max = math.radians(deg) / spec.vehicle.steering_ratio
    out = {}
    for i in bad:
        before = float(certs[i][0])
        rems = []

        def add(change: str, gain: float, peak: float) -> None:
            holds = peak <= limit
            rems.append(Remedy(change, gain, peak, holds, gain if holds else math.nan,
                               _verdict(peak, holds, before, limit)))

        big = _GAIN_FACTORS[0] * gmax
        try:
            add(f"raise design.bisection.gain_max to {big:g}", big,
                certified_peak_ltr(veh, points[i].params, big, speeds, delta_max)[0])
        except L1HorizonError:
            pass  # the loop at the larger gain is too slow to integrate: no number to give
        if math.isfinite(before) and before > 0:
            new = math.floor(10.0 * deg * limit / before) / 10.0  # 0.1 deg steps, at or below the limit
            if new > 0:
                add(f"lower limits.max_steering_wheel_angle_deg to {new:g} deg (now {deg:g}; the bound is "
                    "proportional to it)", gmax, before * new / deg)
        add("design.criterion: simulation (the design set simulated, threshold and speed law included, instead "
            "of the always-active bound)", gmax, float(top.worst[i]))
        out[int(i)] = _ranked(rems)
    return out


def _infeasible_lines(spec, pt: GridPoint, samples, ev: _Evaluator, top: _Evaluation, i: int, cert, measure,
                      peak_u: float, remedies: tuple[Remedy, ...], notes: tuple[str, ...]) -> list[str]:
    """The message of an infeasible point, one line per item: what fails, where it binds, the
    remedies ranked (``_remedies``), what was not simulated."""
    d = spec.design
    gmax = d.bisection.gain_max
    limit = design_limit(spec)
    full = [(v, k) for k, v, _, c in samples if c]
    best, k_best = min(full)
    sc = ev.scenarios[int(top.binding[i])]
    if measure is None:
        lines = [f"no gain up to design.bisection.gain_max = {gmax:g} N/(m/s^2) keeps the simulated peak |LTR_d| "
                 f"<= {limit:g} at {pt.label}:",
                 f"  the best peak reached is {best:.4f} (at K = {k_best:g}); at K = {gmax:g} the binding scenario "
                 f"is {_scenario_text(sc)}, peak {top.worst[i]:.4f} at t = {top.t_peak[i]:.3f} s"]
        lim = spec.controller.max_brake_force_n
        if lim is not None and peak_u >= float(lim) * (1.0 - 1e-9):
            lines.append(f"  the brake limit binds there: |u| reaches controller.max_brake_force_n = {lim:g} N, "
                         "so a larger gain brakes no harder")
        how = "simulated on this point's design set"
    else:
        lines = [f"no gain up to design.bisection.gain_max = {gmax:g} N/(m/s^2) keeps the certified peak |LTR_d| "
                 f"<= {limit:g} at {pt.label}:",
                 f"  at K = {gmax:g} the always-active loop reaches {cert[0]:.4f} at {cert[1]:g} m/s"]
        how = "the certified bound"
    if remedies:
        lines.append(f"  remedies, ranked by the peak |LTR_d| they reach ({how}):")
        for n, r in enumerate(remedies, 1):
            peak = f"{r.peak_ltr:.4f}" if math.isfinite(r.peak_ltr) else "inf"
            tail = (f"; holds from K = {r.hold_gain:.1f}" if r.holds and math.isfinite(r.hold_gain)
                    and measure is None else f" ({r.verdict})")
            lines.append(f"    {n}. {r.change}: peak {peak} at K = {r.gain:g}{tail}")
        if not any(r.holds for r in remedies):
            lines.append("  none of them holds alone: combine them, or relax the design set")
    lines += [f"  {note}" for note in notes]
    if measure is None:
        lines.append("  not simulated: lower limits.max_steering_wheel_angle_deg or design.steering_fractions")
    return lines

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

Sign: u > 0 brakes the right wheels and B_u = [0, -T/(2 Jzz), 0, 0] (eq. (3)), so with
u = K a_y the stabilising gains are K >= 0 ("physical"). The paper's table (14) prints -K.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rolldesign.errors import DesignError, SpecError
from rolldesign.spec.grid import GridPoint
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track
from rolldesign.spec.schema import MAX_BISECTION_STEPS
from rolldesign.sim.kernel import (MIN_SPEED_MPS, Batch, LoopSettings, PlantTable, SteeringInputs, plant_table, simulate_batch,
                  simulate_reference, steering_inputs)

__all__ = [
    "Scenario",
    "GainEntry",
    "GainSchedule",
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


# --------------------------------------------------------------------------- result types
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
        n_s = len(self.scenarios)
        order = np.tile(np.arange(n_s), (len(idx), 1))
        if first is not None:
            for j, f in enumerate(first):
                order[j] = np.concatenate(([f], np.delete(np.arange(n_s), f)))
        scen = order.ravel()
        grp = np.repeat(np.arange(len(idx)), n_s)
        batch = Batch(plant=np.repeat(idx, n_s), steering=self.input_of[scen], speed_mps=self.speeds[scen],
                      gain=np.repeat(gains, n_s), group=grp)
        res = self.simulate(self.plants, self.inputs, batch, settings=self.settings, stop_at_violation=stop)
        self.calls += 1
        self.scenarios_run += batch.size
        peak = res.peak_ltr.reshape(len(idx), n_s)
        bad = ~np.isfinite(peak)
        if bad.any():
            # NaN > limit is False: without this a NaN peak would count as holding.
            j, s = map(int, np.argwhere(bad)[0])
            raise DesignError("gains", f"grid point {self.labels[idx[j]]}: the simulation of "
                                       f"{_scenario_text(self.scenarios[order[j, s]])} at K = {gains[j]:g} "
                                       f"gives a non-finite peak |LTR_d| ({peak[j, s]!r}): a numerical fault; "
                                       "check design.time_step_s and the vehicle parameters")
        worst_j = np.argmax(peak, axis=1)
        rows = np.arange(len(idx))
        return _Evaluation(
            holds=~res.violated.reshape(len(idx), n_s).any(axis=1),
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
def tune_gains(spec, veh: VehicleParams, points: tuple[GridPoint, ...]) -> GainSchedule:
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
        or the returned gain failed its re-check.
    """
    return _tune(spec, veh, points, simulate=simulate_batch)


def tune_gains_reference(spec, veh: VehicleParams, points: tuple[GridPoint, ...]) -> GainSchedule:
    """``tune_gains`` on the plain path: every simulation by ``sim.simulate_reference`` (batched
    numpy RK4, no compiled kernel, no settle exit). The same bisection, so the same gains; slow
    (some 100 x): the reference of tests/test_fastpath.py and a baseline of benchmarks/run.py."""
    return _tune(spec, veh, points, simulate=simulate_reference)


def design_limit(spec) -> float:
    """The peak |LTR_d| the gains must keep on the design set: ``limits.ltr_limit x (1 -
    design.ltr_margin)``."""
    return float(spec.limits.ltr_limit) * (1.0 - float(spec.design.ltr_margin))


def _tune(spec, veh: VehicleParams, points: tuple[GridPoint, ...], *, simulate) -> GainSchedule:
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
    both = ev(np.concatenate([idx_all, idx_all]), np.concatenate([np.zeros(n_pts), np.full(n_pts, gmax)]),
              stop=False)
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

    feasible = ok0 | oktop
    gains = shipped_gains(np.where(feasible, hi, gmax), spec.output.c_scalar)
    # Re-simulate every point at its gain, full runs: verification and the reported numbers.
    fin = ev(idx_all, gains, stop=False)
    certs = [_certified(veh, points[i], float(gains[i]), speeds, delta_max) for i in range(n_pts)]

    for i in range(n_pts):
        samples[i].append((float(gains[i]), float(fin.worst[i]), bool(fin.holds[i]), True))
        warnings += _monotonicity_warnings(points[i], samples[i], "simulated", mono_tol)
        if measure is not None:
            csamples[i].append((float(gains[i]), certs[i][0]))
            warnings += _monotonicity_warnings(points[i], [(k, v, v <= limit, True) for k, v in csamples[i]],
                                               "certified", 1e-9)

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
            certified_binding_speed_mps=float(certs[i][1]),
        ))
    if infeasible:
        msgs = [_infeasible_text(spec, points[i], samples[i], ev, top, i, certs[i], measure) for i in infeasible]
        if d.on_infeasible == "error":
            raise DesignError("gains", "\n".join(msgs))
        warnings += msgs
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


def _infeasible_text(spec, pt: GridPoint, samples, ev: _Evaluator, top: _Evaluation, i: int, cert, measure) -> str:
    d = spec.design
    gmax = d.bisection.gain_max
    limit = design_limit(spec)
    full = [(v, k) for k, v, _, c in samples if c]
    best, k_best = min(full)
    sc = ev.scenarios[int(top.binding[i])]
    thr = spec.controller.activation_threshold_mps2
    if measure is None:
        head = (f"no gain up to design.bisection.gain_max = {gmax:g} N/(m/s^2) keeps the simulated peak |LTR_d| "
                f"<= {limit:g} at {pt.label}: the best peak reached is {best:.4f} (at K = {k_best:g}); at "
                f"K = {gmax:g} the binding scenario is {_scenario_text(sc)}, peak {top.worst[i]:.4f} at "
                f"t = {top.t_peak[i]:.3f} s.")
    else:
        head = (f"no gain up to design.bisection.gain_max = {gmax:g} N/(m/s^2) keeps the certified peak |LTR_d| "
                f"<= {limit:g} at {pt.label}: at K = {gmax:g} the always-active loop reaches {cert[0]:.4f} at "
                f"{cert[1]:g} m/s.")
    act = spec.controller.activation
    lever = (f"lower controller.activation_threshold_mps2 (now {thr:g} m/s^2: the controller is off while |a_y| "
             f"is below it, e.g. mid-reversal)" if act.law == "accel_threshold" else
             f"lower controller.activation.on_level (now {act.on_level:g}: the controller is off until the "
             f"estimated |LTR| reaches it) or raise controller.activation.min_on_time_s")
    return (head + f" To change: raise design.bisection.gain_max; {lever}; lower "
            f"limits.max_speed_mps / design.speeds_mps or limits.max_steering_wheel_angle_deg / "
            f"design.steering_fractions; or drop '{sc.maneuver}' from design.maneuvers.")

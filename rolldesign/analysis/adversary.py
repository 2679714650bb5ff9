"""Global adversarial steering search on the batched simulator, the first stage of `rolldesign
verify` (before the IPOPT refinement of ``rolldesign.analysis.verify``): for many (grid point, speed, gain)
cases at once, structured families of admissible steering inputs and CMA-ES over a perturbation
of the best of them, every input scored by its exact peak |LTR_d| from ``sim.simulate_batch``;
and the lever of an input that breaks the limit (the gain that would hold it, or what binds).

The search space is that of the OCP of ``rolldesign.analysis.verify``: road-wheel angles delta at the nodes
``t_k = k T / N`` (``verify.horizon_s``, ``verify.intervals``), linear in between and held after
T, from straight driving (delta_0 = 0), with ``|delta| <= delta_max`` and
``|delta_k+1 - delta_k| <= r_max (t_k+1 - t_k)`` (the steering-wheel limits divided by the
steering ratio). Every input is made admissible by ``project``: the closest follower of a target
profile that the limits allow (each node moves toward the target by at most one rate step, then
is clipped to the angle limit), so any target, however wild, yields an admissible input, and an
admissible target is returned unchanged.

Scoring: ``simulate_batch`` with the exact switched law, saturation and speed law of the design
(whatever ``SearchSpace.loop`` holds, the activation law included), RK4 at ``design.time_step_s``
over ``max(design.duration_s, T)``, with the settle exit at tolerance 0 (it stops a run only once
a Lyapunov bound proves no later sample exceeds the peak so far, and then reports that peak:
exact). Many cases and candidates share each call (the simulator runs some 5,000 ten-second
scenarios per second on two cores when given hundreds at once).

Candidates, per case (``verify.search``):

- structured families, evaluated exhaustively in one batch (``families``):
  ``bang_bang``: rate-limited square waves of amplitude delta_max with 1 .. 8 half periods ending
  at T; ``resonant``: sines of amplitude delta_max, 1/2 .. 3 periods ending at T; both at the
  periods 2 pi / |Im lambda| of the oscillatory modes (roll, yaw-roll) of the uncontrolled and
  the always-active closed loop (``models.single_track`` at the case's speed) times 0.8, 1, 1.25,
  and on a fixed grid of 0.3 .. 3 s; ``threshold_riding``: a sine or square wave at a mode period
  of the uncontrolled car whose amplitude is scaled so that the linear |a_y| peaks at 0.9 ..
  0.999 of ``controller.activation_threshold_mps2`` (the controller never switches on), followed
  by 0, 1 or 2 half periods at full amplitude (the strike); ``linear_optimum``: linear programs
  (HiGHS) over the node angles: the exact worst input of the linear loop at a frozen speed
  (always active, or uncontrolled: the global optimum over the search space when that is the
  true loop), and the worst input of the piecewise-linear loop that rides below the threshold
  (|a_y| <= 0.995 a_thr at the nodes, controller off) until T - w and then strikes with the
  controller on, for strike windows w = 0.2, 0.4, 0.7 s. The threshold families need a gain and
  the |a_y| threshold law (``accel_threshold``) with a threshold > 0;
- ``known`` inputs of the caller (verify's ``design_worst`` and ``l1`` starts);
- ``runs`` CMA-ES runs (package ``cma``), each from one of the best distinct family inputs
  (``distinct``; straight driving if there are fewer): the
  genome z (``knots`` + 1 numbers) gives the target ``(1 + z_0 / 2) base + delta_max p(t)``, p
  piecewise linear through 0 at t = 0 and z_1 .. z_knots at ``j T / knots``, projected as above;
  ``population`` samples per generation, ``generations`` generations. The mean starts at z = 0
  (the base itself), sigma 0.15 (of delta_max).

Every random choice comes from ``numpy.random.default_rng(case.seed)``, the seed derived from
the spec's SHA-256, the grid point, the speed, the controller and ``verify.search.seed``
(``case_seed``), never from the clock or the global numpy state (cma is given its own
generator), so a run is reproducible bit for bit. The result is a lower bound of the worst case
over the search space (real inputs that reach it), not a certificate.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign.model.vehicle import SingleTrack
from rolldesign.sim.kernel import Batch, LoopSettings, PlantTable, SteeringInputs, interp_rows, simulate_batch

__all__ = ["SearchSpace", "SearchCase", "Candidate", "SearchResult", "Lever", "case_seed", "project",
           "steering_rows", "exact_peaks", "global_search", "levers", "near_threshold_time", "distinct",
           "FAMILIES", "NEAR_THRESHOLD_BAND"]

FAMILIES = ("bang_bang", "resonant", "threshold_riding", "linear_optimum")
# "Just under the threshold": (1 - this) a_thr <= |a_y| <= a_thr, where the controller is off.
NEAR_THRESHOLD_BAND = 0.10
# Scenarios per simulate_batch call: a (S, 2 n + 1) float64 input block of 20,001 samples per
# row (10 s at 1 ms) is 160 kB a row; 256 rows keep it near 40 MB and still fill both workers.
_CHUNK = 256
# Two inputs count as the same when they differ by at most this fraction of delta_max at every
# node, up to a mirror image (the car is mirror-symmetric: -delta reaches the same peak).
_SAME_INPUT = 0.1
# CMA-ES: initial step (fraction of delta_max per knot, and of the base's scale via z_0 / 2).
_SIGMA0 = 0.15
# Fixed period grid of the structured families, s (besides the mode periods).
_PERIOD_GRID_S = (0.3, 0.45, 0.6, 0.8, 1.0, 1.3, 1.7, 2.2, 3.0)
_MODE_FACTORS = (0.8, 1.0, 1.25)
_HALF_PERIODS = (1, 2, 3, 4, 6, 8)
_QUARTER_PERIODS = (2, 3, 4, 6, 8, 12)
_RIDE_FACTORS = (0.9, 1.0, 1.1)
_RIDE_FRACTIONS = (0.9, 0.95, 0.99, 0.999)
_RIDE_STRIKES = (0, 1, 2)
_LP_FRACTIONS = (0.995,)
_LP_WINDOWS_S = (0.2, 0.4, 0.7)


# --------------------------------------------------------------------------- values
@dataclass(frozen=True)
class SearchSpace:
    """The admissible inputs and their exact evaluation, shared by every case of a call.

    Attributes
    ----------
    t_nodes : (N + 1,) ndarray, s
        Increasing nodes from 0 (the horizon T is the last); delta is linear between them and
        held after T.
    delta_max : float
        Road-wheel angle limit, rad.
    rate_max : float
        Road-wheel rate limit, rad/s.
    time_step_s : float
        RK4 step of the exact evaluation (design.time_step_s).
    n_steps : int
        Its steps (the run covers max(design.duration_s, T)).
    loop : LoopSettings
        Threshold, brake limit, speed law and LTR limit of the design. Its settle tolerance is
        ignored: the search always uses 0 (exact).
    """

    t_nodes: np.ndarray
    delta_max: float
    rate_max: float
    time_step_s: float
    n_steps: int
    loop: LoopSettings


@dataclass(frozen=True)
class SearchCase:
    """One attacked loop.

    Attributes
    ----------
    plant : int
        Row of the PlantTable (the grid point).
    speed_mps : float
        Entry speed, m/s.
    gain : float
        K of u = K a_y, physical sign, N per m/s^2 (0: the uncontrolled car).
    model : models.SingleTrack
        Eq. (3) of the plant at ``speed_mps`` (mode frequencies and the linear programs).
    seed : int
        ``case_seed(...)``: every random choice of the case comes from it.
    known : tuple of (str, (N + 1,) ndarray)
        Named inputs at the nodes (rad) to evaluate and to start from like the families.
    """

    plant: int
    speed_mps: float
    gain: float
    model: SingleTrack
    seed: int
    known: tuple[tuple[str, np.ndarray], ...] = ()


@dataclass(frozen=True)
class Candidate:
    """An admissible input and its exact peak.

    Attributes
    ----------
    source : str
        How it was made, e.g. ``bang_bang P=1.27 s x3``, ``cma run 1 from linear_optimum ride f=0.995 w=0.3``.
    delta_rad : (N + 1,) ndarray
        Road-wheel angle at the nodes, rad.
    peak_ltr : float
        Exact peak |LTR_d| (``math.inf`` if the loop diverged).
    t_peak_s : float
    """

    source: str
    delta_rad: np.ndarray
    peak_ltr: float
    t_peak_s: float


@dataclass(frozen=True)
class SearchResult:
    """The search of one case.

    Attributes
    ----------
    runs : tuple of Candidate
        The best input of each CMA-ES run (at least its base), in run order; with
        ``generations: 0`` the bases themselves. These are verify's ``global`` starts.
    family_best : Candidate
        The best structured-family (or known) input.
    evaluations : int
        Inputs simulated for this case.
    """

    runs: tuple[Candidate, ...]
    family_best: Candidate
    evaluations: int

    @property
    def best(self) -> Candidate:
        return max(self.runs + (self.family_best,), key=lambda c: c.peak_ltr)


@dataclass(frozen=True)
class Lever:
    """What would hold a breaking input (``levers``).

    Attributes
    ----------
    binds : str
        ``gain``: a gain up to the cap holds it (``hold_gain``); ``threshold``: no gain up to
        ``gain_max`` does, and without the brake limit it would not either: the activation
        threshold binds; ``brake_limit``: no gain up to the cap does, but without
        ``max_brake_force_n`` the cap would; ``gain_cap``: no gain up to the cap holds it, with
        no threshold and no brake limit to blame (raise ``design.bisection.gain_max``).
    hold_gain : float or None
        The least gain (bisection on [K, gain_max] to the design's tolerance) whose re-simulated
        peak is within the limit, N per m/s^2; None unless ``binds == "gain"``.
    peak_at_hold_gain : float or None
        That peak.
    gain_max : float
        The cap searched to (``design.bisection.gain_max``), N per m/s^2.
    peak_at_gain_max : float
        The input's exact peak at ``gain_max``.
    hold_threshold_mps2 : float or None
        ``binds == "threshold"``: the largest activation threshold (bisection on [0, a_thr] to
        1 % of a_thr) at which ``gain_max`` holds the input; None if even threshold 0 does not,
        or if the threshold does not bind.
    """

    binds: str
    hold_gain: float | None
    peak_at_hold_gain: float | None
    gain_max: float
    peak_at_gain_max: float
    hold_threshold_mps2: float | None


def case_seed(base: str, point_index: int, speed_mps: float, controller: str, seed: int) -> int:
    """The seed of one case: SHA-256 of ``base`` (``design.compose.seed_base``: the design
    fingerprint), grid index, speed (repr), controller and ``verify.search.seed``, as a 64-bit
    integer (independent of the run order and of workers)."""
    text = f"{base}|{int(point_index)}|{float(speed_mps)!r}|{controller}|{int(seed)}"
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:8], "little")


# --------------------------------------------------------------------------- inputs
def project(target: np.ndarray, t_nodes: np.ndarray, rate_max: float, delta_max: float) -> np.ndarray:
    """The admissible inputs closest to ``target`` node by node (the rate-limited follower).

    Parameters
    ----------
    target : (M, N + 1) ndarray, rad
    t_nodes : (N + 1,) ndarray, s
    rate_max, delta_max : float
        rad/s, rad.

    Returns
    -------
    (M, N + 1) ndarray
        delta_0 = 0; delta_k+1 = clip(target_k+1, delta_k -+ r_max dt_k) clipped to +-delta_max
        (clipping the angle keeps the rate bound: the previous node is within it).
    """
    target = np.asarray(target, dtype=float)
    out = np.empty_like(target)
    out[:, 0] = 0.0
    steps = np.diff(t_nodes) * rate_max
    for k in range(target.shape[1] - 1):
        d = np.minimum(np.maximum(target[:, k + 1], out[:, k] - steps[k]), out[:, k] + steps[k])
        out[:, k + 1] = np.minimum(np.maximum(d, -delta_max), delta_max)
    return out


def steering_rows(delta: np.ndarray, t_nodes: np.ndarray, time_step_s: float, n_steps: int, *,
                  out: np.ndarray | None = None) -> SteeringInputs:
    """``SteeringInputs`` of inputs given at the nodes: linear between them, held after the last,
    sampled at the half steps RK4 uses (exactly ``numpy.interp``'s arithmetic, so the same
    numbers as a per-row ``np.interp``).

    Parameters
    ----------
    delta : (M, N + 1) ndarray, rad
    t_nodes : (N + 1,) ndarray, s
    time_step_s : float
    n_steps : int
    out : (>= M, 2 n_steps + 1) ndarray or None
        A buffer to write the samples into (its first M rows; reused by ``exact_peaks`` across
        chunks: a fresh 40 MB block costs more in page faults than the simulator spends on it).
    """
    delta = np.ascontiguousarray(delta, dtype=float)
    th = np.arange(2 * n_steps + 1) * (0.5 * time_step_s)
    n = len(t_nodes) - 1
    head = int(np.searchsorted(th, t_nodes[-1], side="left"))  # samples before T; from T on: held
    j = np.clip(np.searchsorted(t_nodes, th[:head], side="right") - 1, 0, n - 1)
    x0 = t_nodes[j]
    slopes = np.diff(delta, axis=1) / np.diff(t_nodes)  # np.interp: slope (y1 - y0) / (x1 - x0) ...
    rows = np.empty((delta.shape[0], len(th))) if out is None else out[:delta.shape[0]]
    # ... times (x - x0), plus y0 (on a node: slope x 0 + y0 = y0, np.interp's node value, as
    # the slopes of admissible inputs are finite); the held value from T on. One numba pass
    # (kernel.interp_rows), the same IEEE operations as numpy's two.
    interp_rows(delta, np.ascontiguousarray(slopes), j.astype(np.int64), th[:head] - x0, head, rows)
    # The last sample that may differ from the held value: the end of the segment after the last
    # node that differs from it (a sample inside that segment could round to the held value;
    # then the input is declared constant a little late, which only delays a settle exit).
    # Step k uses samples 2k, 2k + 1, 2k + 2: constant from k > j / 2 for the last differing j.
    node_differs = delta[:, :-1] != delta[:, -1:]
    k_last = np.where(node_differs.any(axis=1), n - 1 - np.argmax(node_differs[:, ::-1], axis=1), -1)
    seg_end = np.searchsorted(th, t_nodes[1:], side="left") - 1  # last sample before node k + 1
    last = np.where(k_last < 0, -1, seg_end[np.maximum(k_last, 0)])
    const = np.where(last < 0, 0, last // 2 + 1).astype(np.int64)
    return SteeringInputs(road_wheel_rad=np.ascontiguousarray(rows), constant_from_step=const,
                          time_step_s=float(time_step_s), n_steps=int(n_steps))


def exact_peaks(plants: PlantTable, delta: np.ndarray, plant: np.ndarray, speed_mps: np.ndarray,
                gain: np.ndarray, space: SearchSpace) -> tuple[np.ndarray, np.ndarray]:
    """Exact peak |LTR_d| and its time of every input (row of ``delta`` (M, N + 1)) against its
    loop (``plant``, ``speed_mps``, ``gain``, (M,) arrays): ``simulate_batch``, no violation
    stop, settle exit at tolerance 0, in chunks of ``_CHUNK`` scenarios. Rows with gain 0 are
    run as a threshold law at +inf: u = 0 either way (bit for bit), and the uncontrolled loop
    can then settle. Diverged loops give ``inf``.

    Returns
    -------
    (peak (M,), t_peak_s (M,)) ndarrays
    """
    m = delta.shape[0]
    peak, tpk = np.zeros(m), np.zeros(m)
    plant = np.asarray(plant, dtype=np.int64)
    speed_mps = np.asarray(speed_mps, dtype=float)
    gain = np.asarray(gain, dtype=float)
    lp = space.loop
    on = dataclasses.replace(lp, settle_tolerance=0.0)
    # K = 0: u = 0 whatever the law; as a threshold law at +inf it is "off" for good, so it settles.
    off = dataclasses.replace(on, activation_law="accel_threshold", activation_threshold_mps2=math.inf)
    buf = np.empty((min(m, _CHUNK), 2 * space.n_steps + 1))
    for settings, rows in ((off, np.nonzero(gain == 0.0)[0]), (on, np.nonzero(gain != 0.0)[0])):
        for a in range(0, len(rows), _CHUNK):
            sel = rows[a:a + _CHUNK]
            ins = steering_rows(delta[sel], space.t_nodes, space.time_step_s, space.n_steps, out=buf)
            res = simulate_batch(plants, ins, Batch(plant=plant[sel], steering=np.arange(len(sel)),
                                                    speed_mps=speed_mps[sel], gain=gain[sel]),
                                 settings=settings, stop_at_violation=False)
            peak[sel] = np.where(np.isfinite(res.peak_ltr), res.peak_ltr, np.inf)
            tpk[sel] = res.t_peak_s
    return peak, tpk


def distinct(cands: Sequence[Candidate], delta_max: float, limit: int) -> list[Candidate]:
    """Up to ``limit`` candidates, best first, no two the same input (within ``_SAME_INPUT``
    delta_max at every node, up to the mirror image)."""
    out: list[Candidate] = []
    for c in sorted(cands, key=lambda c: -c.peak_ltr):
        if len(out) >= limit:
            break
        tol = _SAME_INPUT * delta_max
        if all(min(np.max(np.abs(c.delta_rad - o.delta_rad)), np.max(np.abs(c.delta_rad + o.delta_rad))) > tol
               for o in out):
            out.append(c)
    return out


# --------------------------------------------------------------------------- linear models
@dataclass(frozen=True)
class _Linear:
    """The loop at the case's frozen speed, off (uncontrolled) and always on (u = K a_y)."""

    a_off: np.ndarray
    b_off: np.ndarray
    a_on: np.ndarray
    b_on: np.ndarray
    c_ay: np.ndarray
    d_ay: float
    c_ltr: np.ndarray


def _linear(m: SingleTrack, gain: float) -> _Linear:
    return _Linear(a_off=m.a, b_off=m.b_delta, a_on=m.a + gain * np.outer(m.b_u, m.c_ay),
                   b_on=m.b_delta + gain * m.d_ay * m.b_u, c_ay=m.c_ay, d_ay=float(m.d_ay), c_ltr=m.c_ltr)


def _periods(a: np.ndarray) -> list[float]:
    """Periods 2 pi / |Im lambda| of the oscillatory modes of ``a``, s, longest first."""
    lam = np.linalg.eigvals(a)
    return sorted({round(2.0 * math.pi / abs(x.imag), 9) for x in lam if abs(x.imag) > 1e-9}, reverse=True)


def _foh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation for an input linear between nodes: x_k+1 = Phi x_k + G0 d_k + G1 d_k+1."""
    import scipy.linalg

    n = a.shape[0]
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = a * dt
    m[:n, n] = b * dt
    m[n, n + 1] = 1.0  # d/ds u = omega = d_k+1 - d_k over the scaled interval s = t / dt
    e = scipy.linalg.expm(m)
    return e[:n, :n], e[:n, n] - e[:n, n + 1], e[:n, n + 1]


def _lp_worst(lin: _Linear, t_nodes: np.ndarray, on_from: int, ay_max: float | None, rate_max: float,
              delta_max: float) -> np.ndarray | None:
    """The node angles that maximise LTR_d(T) of the loop off (uncontrolled) before node ``on_from``
    and on (u = K a_y) from it, within the angle and rate limits and, if ``ay_max`` is given,
    with |a_y_k| <= ay_max at the nodes k = 1 .. on_from (the ride): a linear program (HiGHS)
    in the scaled angles y = delta / delta_max and the states at the nodes (sparse: the dynamics
    x_k+1 = Phi x_k + G0 d_k + G1 d_k+1 as equalities). None if HiGHS reports no optimum."""
    import scipy.optimize
    import scipy.sparse as sp

    n = len(t_nodes) - 1
    dts = np.diff(t_nodes)
    ny, nx = n + 1, 4 * (n + 1)
    cache: dict[tuple[bool, float], tuple] = {}
    rows, cols, vals = [np.arange(4)], [ny + np.arange(4)], [np.ones(4)]  # x_0 = 0
    for k in range(n):
        on = k >= on_from
        key = (on, float(dts[k]))
        if key not in cache:
            cache[key] = _foh(lin.a_on if on else lin.a_off, lin.b_on if on else lin.b_off, key[1])
        phi, g0, g1 = cache[key]
        r = 4 * (k + 1) + np.arange(4)
        rows += [r, np.repeat(r, 4), r, r]
        cols += [ny + 4 * (k + 1) + np.arange(4), ny + 4 * k + np.tile(np.arange(4), 4), np.full(4, k),
                 np.full(4, k + 1)]
        vals += [np.ones(4), -phi.ravel(), -g0 * delta_max, -g1 * delta_max]
    a_eq = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nx, ny + nx))
    k = np.arange(n)
    diff = sp.csr_matrix((np.concatenate([-np.ones(n), np.ones(n)]), (np.concatenate([k, k]), np.concatenate([k, k + 1]))),
                         shape=(n, ny + nx))
    blocks, rhs = [diff, -diff], [dts * rate_max / delta_max] * 2
    ride = min(on_from, n)
    if ay_max is not None and ride >= 1:
        kk = np.arange(1, ride + 1)
        r = np.repeat(np.arange(ride), 5)
        c = np.concatenate([ny + 4 * kk[:, None] + np.arange(4)[None, :], kk[:, None]], axis=1).ravel()
        v = np.tile(np.concatenate([lin.c_ay, [lin.d_ay * delta_max]]), ride)
        ay = sp.csr_matrix((v, (r, c)), shape=(ride, ny + nx))
        blocks += [ay, -ay]
        rhs += [np.full(ride, ay_max)] * 2
    cost = np.zeros(ny + nx)
    cost[ny + 4 * n: ny + 4 * n + 4] = -lin.c_ltr
    bounds = [(0.0, 0.0)] + [(-1.0, 1.0)] * n + [(None, None)] * nx
    res = scipy.optimize.linprog(cost, A_ub=sp.vstack(blocks, format="csr"), b_ub=np.concatenate(rhs), A_eq=a_eq,
                                 b_eq=np.zeros(nx), bounds=bounds, method="highs")
    if res.status != 0:
        return None
    return np.asarray(res.x[:ny], dtype=float) * delta_max


def _ay_response(lin: _Linear, t_nodes: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """a_y at the nodes (M, N + 1) of the uncontrolled loop under the inputs ``delta`` (M, N + 1)."""
    n = len(t_nodes) - 1
    dts = np.diff(t_nodes)
    cache: dict[float, tuple] = {}
    x = np.zeros((delta.shape[0], 4))
    out = np.empty_like(delta)
    out[:, 0] = lin.d_ay * delta[:, 0]
    for k in range(n):
        key = float(dts[k])
        if key not in cache:
            cache[key] = _foh(lin.a_off, lin.b_off, key)
        phi, g0, g1 = cache[key]
        x = x @ phi.T + np.outer(delta[:, k], g0) + np.outer(delta[:, k + 1], g1)
        out[:, k + 1] = x @ lin.c_ay + lin.d_ay * delta[:, k + 1]
    return out


# --------------------------------------------------------------------------- families
def _square(t: np.ndarray, start: float, half: float) -> np.ndarray:
    k = np.floor((t - start) / half + 1e-9)
    return np.where(t < start - 1e-12, 0.0, np.where(k % 2 == 0, 1.0, -1.0))


def _sine(t: np.ndarray, start: float, period: float) -> np.ndarray:
    return np.where(t < start, 0.0, np.sin(2.0 * math.pi * (t - start) / period))


def _families(case: SearchCase, space: SearchSpace, kinds: Sequence[str]) -> list[tuple[str, np.ndarray]]:
    """Named target profiles (N + 1,) of the structured families of one case (projected later)."""
    t = space.t_nodes
    horizon = float(t[-1])
    dmax = space.delta_max
    thr = space.loop.activation_threshold_mps2
    lin = _linear(case.model, case.gain)
    modes = _periods(lin.a_off) + (_periods(lin.a_on) if case.gain != 0.0 else [])
    periods = sorted({round(p * f, 6) for p in modes for f in _MODE_FACTORS} | set(_PERIOD_GRID_S))
    out: list[tuple[str, np.ndarray]] = []
    if "bang_bang" in kinds:
        for p in periods:
            for nh in _HALF_PERIODS:
                if nh > 1 and nh * p / 2 > horizon + 1e-9:
                    continue
                out.append((f"bang_bang P={p:.3g} s x{nh}", dmax * _square(t, horizon - nh * p / 2, p / 2)))
    if "resonant" in kinds:
        for p in periods:
            for q in _QUARTER_PERIODS:
                if q > 2 and q * p / 4 > horizon + 1e-9:
                    continue
                out.append((f"resonant P={p:.3g} s x{q}/4", dmax * _sine(t, horizon - q * p / 4, p)))
    riding = thr > 0.0 and case.gain != 0.0 and space.loop.activation_law == "accel_threshold"
    if riding and "threshold_riding" in kinds:
        rides = []  # (name, wave, ride part, t_s): scaled below so the ride's linear |a_y| peaks at f a_thr
        for p in sorted({round(p * f, 6) for p in _periods(lin.a_off) for f in _RIDE_FACTORS}):
            for shape, wave in (("sine", _sine(t, 0.0, p)), ("square", _square(t, 0.0, p / 2))):
                unit = project(dmax * wave[None, :], t, space.rate_max, dmax)[0]
                for strike in _RIDE_STRIKES:
                    t_s = horizon - strike * p / 2
                    if t_s > t[1]:
                        rides.append((f"{shape} P={p:.3g} s", dmax * wave, np.where(t < t_s, unit, 0.0), t_s, strike))
        if rides:
            ay = _ay_response(lin, t, np.array([r[2] for r in rides]))
            for (name, wave, ride, t_s, strike), a in zip(rides, ay):
                ay_peak = float(np.max(np.abs(a[t < t_s])))
                if not ay_peak > 0.0:
                    continue
                for f in _RIDE_FRACTIONS:
                    s = min(1.0, f * thr / ay_peak)
                    out.append((f"threshold_riding {name} a_y<={f:g} a_thr strike {strike}/2",
                                np.where(t < t_s, s * ride, wave)))
    if "linear_optimum" in kinds:
        n = len(t) - 1
        # The linear loop itself at the frozen speed: always on (the true loop for threshold 0 at
        # constant speed), and the uncontrolled car (the true loop for K = 0).
        for name, on_from in (("on", 0), ("off", n)) if case.gain != 0.0 else (("off", n),):
            d = _lp_worst(lin, t, on_from, None, space.rate_max, dmax)
            if d is not None:
                out.append((f"linear_optimum {name}", d))
        if riding:  # ride below the threshold (controller off) until T - w, then strike (on)
            for w in _LP_WINDOWS_S:
                k_on = int(np.searchsorted(t, horizon - w - 1e-12, side="left"))
                for f in _LP_FRACTIONS:
                    d = _lp_worst(lin, t, k_on, f * thr, space.rate_max, dmax)
                    if d is not None:
                        out.append((f"linear_optimum ride a_y<={f:g} a_thr strike {w:g} s", d))
    return out


# --------------------------------------------------------------------------- the search
def _genome_basis(t_nodes: np.ndarray, knots: int) -> np.ndarray:
    """(knots, N + 1): node values of the hat functions through 0 at t = 0 and the knots j T / knots."""
    tk = np.linspace(0.0, float(t_nodes[-1]), knots + 1)
    eye = np.eye(knots + 1)
    return np.array([np.interp(t_nodes, tk, eye[j]) for j in range(1, knots + 1)])


def global_search(plants: PlantTable, cases: Sequence[SearchCase], *, space: SearchSpace, population: int,
                  generations: int, runs: int, knots: int, families: Sequence[str],
                  sigma0: float = _SIGMA0) -> tuple[SearchResult, ...]:
    """Search the worst admissible input of every case (module docstring), all cases batched.

    Parameters
    ----------
    plants : PlantTable
    cases : sequence of SearchCase
    space : SearchSpace
    population, generations, runs, knots : int
        CMA-ES samples per generation, generations, runs per case, genome knots.
    families : sequence of str
        Names from ``FAMILIES``.
    sigma0 : float
        CMA-ES's initial step in the genome (the scale's 0.5 and the knots' delta_max units);
        verify's exact polish of a refined input uses a small one (a local search).

    Returns
    -------
    tuple of SearchResult, one per case.
    """
    import cma

    t = space.t_nodes
    dmax, rmax = space.delta_max, space.rate_max
    # 1. Families and known inputs of every case, one batch.
    named: list[list[tuple[str, np.ndarray]]] = []
    for c in cases:
        fam = _families(c, space, families) + [(nm, np.asarray(d, dtype=float)) for nm, d in c.known]
        proj = project(np.array([d for _, d in fam]).reshape(len(fam), len(t)), t, rmax, dmax)
        named.append([(nm, proj[r]) for r, (nm, _) in enumerate(fam)])
    owner = np.concatenate([np.full(len(f), j) for j, f in enumerate(named)]).astype(int) if named else np.zeros(0, int)
    rows = np.array([d for f in named for _, d in f]).reshape(len(owner), len(t))
    peaks, tpks = _evaluate(plants, cases, rows, owner, space)
    evals = np.bincount(owner, minlength=len(cases)).astype(int)
    fam_cands: list[list[Candidate]] = [[] for _ in cases]
    for r, (j, (nm, d)) in enumerate(zip(owner, [x for f in named for x in f])):
        fam_cands[j].append(Candidate(nm, d, float(peaks[r]), float(tpks[r])))

    # 2. CMA-ES runs from the best distinct family inputs, every run of every case in one batch
    # per generation.
    basis = _genome_basis(t, knots)
    runs_state = []  # (case, run index, base Candidate, es or None, best Candidate)
    for j, c in enumerate(cases):
        bases = distinct(fam_cands[j], dmax, runs) if fam_cands[j] else []
        while len(bases) < runs:  # fewer distinct inputs than runs: start from straight driving
            bases.append(Candidate("straight driving", np.zeros(len(t)), 0.0, 0.0))
        rng = np.random.default_rng(c.seed)
        for r, b in enumerate(bases):
            es = None
            if generations > 0:
                seed_r = rng.integers(0, 2**63 - 1)
                gen = np.random.default_rng(seed_r)
                es = cma.CMAEvolutionStrategy(np.zeros(knots + 1), float(sigma0), {
                    "popsize": int(population), "seed": float("nan"), "randn": _randn(gen), "verbose": -9,
                    "verb_log": 0, "verb_disp": 0, "maxiter": int(generations)})
            runs_state.append([j, r, b, es, b])
    for _ in range(generations):
        live = [s for s in runs_state if s[3] is not None and not s[3].stop()]
        if not live:
            break
        asks = [np.array(s[3].ask()) for s in live]
        targets, owners = [], []
        for s, z in zip(live, asks):
            base = s[2].delta_rad
            targets.append((1.0 + 0.5 * z[:, :1]) * base[None, :] + dmax * (z[:, 1:] @ basis))
            owners.append(np.full(len(z), s[0]))
        cand = project(np.concatenate(targets), t, rmax, dmax)
        own = np.concatenate(owners)
        pk, tp = _evaluate(plants, cases, cand, own, space)
        evals += np.bincount(own, minlength=len(cases))
        at = 0
        for s, z in zip(live, asks):
            sl = slice(at, at + len(z))
            at += len(z)
            f = pk[sl]
            s[3].tell(list(z), [-float(min(v, 1e300)) for v in f])
            i = int(np.argmax(f))
            if f[i] > s[4].peak_ltr:
                src = f"cma run {s[1] + 1} from {s[2].source}"
                s[4] = Candidate(src, cand[sl][i].copy(), float(f[i]), float(tp[sl][i]))
    out = []
    for j in range(len(cases)):
        mine = [s for s in runs_state if s[0] == j]
        fb = max(fam_cands[j], key=lambda c: c.peak_ltr) if fam_cands[j] else mine[0][4]
        out.append(SearchResult(runs=tuple(s[4] for s in mine), family_best=fb, evaluations=int(evals[j])))
    return tuple(out)


def _randn(gen: np.random.Generator):
    """cma's ``randn(*shape)`` from a generator of our own (cma's default is the global numpy state)."""
    return lambda *shape: gen.standard_normal(shape)


def _evaluate(plants, cases, rows, owner, space):
    if len(owner) == 0:
        return np.zeros(0), np.zeros(0)
    return exact_peaks(plants, rows, np.array([cases[j].plant for j in owner]),
                       np.array([cases[j].speed_mps for j in owner]), np.array([cases[j].gain for j in owner]), space)


# --------------------------------------------------------------------------- the lever
def law_threshold(loop: LoopSettings) -> float:
    """The activation law's threshold: |a_y| (m/s^2) of the papers' law, the LTR on-level of
    ``roll_ltr`` (0: always on)."""
    return loop.ltr_on_level if loop.activation_law == "roll_ltr" else loop.activation_threshold_mps2


def _with_threshold(loop: LoopSettings, value: float) -> LoopSettings:
    if loop.activation_law == "roll_ltr":  # (the off level follows, keeping the hysteresis closed)
        return dataclasses.replace(loop, ltr_on_level=value, ltr_off_level=min(loop.ltr_off_level, value))
    return dataclasses.replace(loop, activation_threshold_mps2=value)


def _peak_with(plants, delta, case: SearchCase, space: SearchSpace, gain: float, *, threshold=None,
               umax=None) -> float:
    lp = space.loop if threshold is None else _with_threshold(space.loop, threshold)
    sp = dataclasses.replace(space, loop=dataclasses.replace(
        lp, max_brake_force_n=lp.max_brake_force_n if umax is None else umax))
    pk, _ = exact_peaks(plants, delta[None, :], np.array([case.plant]), np.array([case.speed_mps]),
                        np.array([gain]), sp)
    return float(pk[0])


def levers(plants: PlantTable, cases: Sequence[SearchCase], inputs: Sequence[np.ndarray], *, space: SearchSpace,
           gain_max: float, tolerance: float) -> tuple[Lever, ...]:
    """The lever of each breaking input ``inputs[j]`` (N + 1,) against ``cases[j]`` (module docstring).

    The gain is bisected on [K, gain_max] (all cases together, one simulate_batch call per
    halving) as ``gains.tune_gains`` does: the top of the final bracket, re-simulated, holds.
    When ``gain_max`` does not hold, the same input is simulated at ``gain_max`` without the
    brake limit (if there is one) to tell the brake limit from the threshold; for a binding
    threshold the largest threshold at which ``gain_max`` holds is bisected."""
    lp = space.loop
    limit = lp.ltr_limit
    gmax = float(gain_max)
    n = len(cases)
    delta = np.array([np.asarray(d, dtype=float) for d in inputs]).reshape(n, len(space.t_nodes))
    plant = np.array([c.plant for c in cases], dtype=np.int64)
    speed = np.array([c.speed_mps for c in cases])
    pk_top, _ = exact_peaks(plants, delta, plant, speed, np.full(n, float(gain_max)), space)
    lo = np.array([c.gain for c in cases], dtype=float)
    hi = np.full(n, float(gain_max))
    act = pk_top <= limit
    hi_peak = pk_top.copy()
    while True:
        sel = np.nonzero(act & (hi - lo > tolerance))[0]
        if sel.size == 0:
            break
        mid = 0.5 * (lo[sel] + hi[sel])
        pk, _ = exact_peaks(plants, delta[sel], plant[sel], speed[sel], mid, space)
        holds = pk <= limit
        hi[sel] = np.where(holds, mid, hi[sel])
        hi_peak[sel] = np.where(holds, pk, hi_peak[sel])
        lo[sel] = np.where(holds, lo[sel], mid)
    out = []
    for j, c in enumerate(cases):
        if act[j]:
            out.append(Lever("gain", float(hi[j]), float(hi_peak[j]), gmax, float(pk_top[j]), None))
            continue
        if math.isfinite(lp.max_brake_force_n) and \
                _peak_with(plants, delta[j], c, space, gain_max, umax=math.inf) <= limit:
            out.append(Lever("brake_limit", None, None, gmax, float(pk_top[j]), None))
            continue
        thr = law_threshold(lp)
        if not thr > 0.0:
            out.append(Lever("gain_cap", None, None, gmax, float(pk_top[j]), None))
            continue
        hold_thr = None
        if _peak_with(plants, delta[j], c, space, gain_max, threshold=0.0) <= limit:
            a, b = 0.0, thr  # a holds, b does not
            while b - a > 0.01 * thr:
                m = 0.5 * (a + b)
                if _peak_with(plants, delta[j], c, space, gain_max, threshold=m) <= limit:
                    a = m
                else:
                    b = m
            hold_thr = a
        out.append(Lever("threshold", None, None, gmax, float(pk_top[j]), hold_thr))
    return tuple(out)


def near_threshold_time(ay_mps2: np.ndarray, t_s: np.ndarray, t_until_s: float, threshold_mps2: float) -> float:
    """Time (s) up to ``t_until_s`` during which (1 - NEAR_THRESHOLD_BAND) a_thr <= |a_y| <= a_thr,
    the controller off, just under its threshold (samples of a trace at a fixed step); 0 without
    a threshold."""
    if not threshold_mps2 > 0.0 or len(t_s) < 2:
        return 0.0
    a = np.abs(np.asarray(ay_mps2, dtype=float))
    near = (a >= (1.0 - NEAR_THRESHOLD_BAND) * threshold_mps2) & (a <= threshold_mps2) & (np.asarray(t_s) <= t_until_s)
    return float(np.count_nonzero(near) * (t_s[1] - t_s[0]))

"""Batched closed-loop simulator of the single-track model with roll and speed, the hot path of
``rolldesign.design.gains.tune_gains``: many scenarios (grid points x maneuvers x steering fractions x
speeds x candidate gains) at once, returning per scenario the peak |LTR_d|, its time, and whether
it broke the LTR limit.

The loop (MMST paper eq. (3), (6), (11), (13); speed law reconstructed, see below)::

    x' = A(v) x + B_delta(v) delta(t) + B_u u              x = [beta, psi_dot, phi_dot, phi]
    a_y = C_ay(v) x + D_ay(v) delta(t)
    u = sat(K a_y)  if |a_y| > a_thr,  else 0              (13), sat = clip to +-max_brake_force_n
    m v' = -|u|     (speed_dynamics "braking"),  v' = 0 ("constant")
    LTR_d = C_ltr x                                        (6)

With ``activation_law="roll_ltr"`` (``controller.activation``) the law is instead on while a
per-scenario on/off state is on: decided at every step end t_k from the true LTR_d(t_k) (eq. (6),
the grid point's k and c), on at |LTR_d| >= on level, off at |LTR_d| < off level once on for
ceil(min_on_time_s / dt) steps, and held over the RK4 step (u = sat(K a_y) in every stage while
on). The settle exit below proves "off for good" against the on level and "on for good" against
the off level instead of the a_y threshold. The default law's arithmetic is unchanged (bit for
bit: its threshold is now read per lane, ``_R_THR``).

Paper eq. (4) (the speed equation) is lost in the OCR; the text says the engine balances rolling
resistance and drag, so only the brake force decelerates the car: ``m dv/dt = -|u|``. A(v) is
singular at v = 0, so braking stops at ``MIN_SPEED_MPS`` (a stopped car does not brake on).

Integration: classical RK4 on (x, v) with the fixed step ``dt = design.time_step_s``; the
switching law (13) and the saturation are evaluated inside every RK4 stage with that stage's
state and steering angle (a continuous-time controller, not a sampled one). delta is taken from
the maneuver at t_k, t_k + dt/2 and t_k + dt (precomputed at half steps), so the steering profile
is resolved exactly where RK4 samples it. A step in which the controller switches is integrated
to low order only (the right-hand side jumps inside it), but the jump is bounded (|K a_thr|), so
its error is O(dt^2) per switching step; the binding peak of a design run follows a handful of
switchings (the chattering along |a_y| = a_thr during a held steer comes after it). Measured:
halving or doubling dt = 1 ms moves the gains of the paper's spec by <= 0.3 N/(m/s^2), < 0.05 %
(tests/test_gains.py pins < 0.5 %). RK4 needs |lambda dt| < 2.8; ``gains`` checks the stiffest
loop of the bracket before it starts. A sampled-data alternative (ZOH over the step, exact
discretization) would need exp(A(v) dt) at every braked step, i.e. per scenario and per step,
and would describe a different, discrete controller. Peaks are taken at the step ends t_k = k dt.

The kernel multiplies only the 23 entries of eq. (3) that can be nonzero (``_PACKED``;
``plant_table`` checks the rest vanish) and integrates up to 32 scenarios side by side in one
SIMD-vectorised loop (``_LANES``): about 16 ns per scenario-step on one core of this 2-core
Xeon, against 47 ns for one scenario at a time (the earlier kernel) and some 2,000 ns for the
batched-numpy reference; each scenario's arithmetic is the same sequence of IEEE operations in
either form, so the results are bit for bit those of the one-at-a-time loop. Batches of 64
scenarios or more run on two threads (``prange`` over workers). docs/performance.md has the
measurements.

Early exits (the fast path, ``simulate_batch``):

- ``stop_at_violation``: a scenario stops at the first step with |LTR_d| > limit (bisection
  needs only "holds / fails"); its peak is then the first value above the limit, a lower bound
  of the full peak. Scenarios of the same ``group`` (one grid point's candidate gain) stop as
  soon as any of them has failed (``aborted``).
- settling: once the steering input is constant for the rest of the run and the loop is in one
  linear mode for good (controller off, or on and unsaturated at constant speed), the rest of
  the trajectory is that of a stable LTI system x' = F x + g toward x_eq. With P > 0 solving
  F' P + P F = -I, V = e' P e (e = x - x_eq) never grows, so for every later t
  ``|LTR_d(t)| <= |C_ltr x_eq| + sqrt(C_ltr P^-1 C_ltr') sqrt(V)`` and likewise for a_y (which
  proves the controller never switches). The scenario stops when that bound is within
  ``settle_tolerance`` of the peak so far, and reports ``max(peak, bound)``: the reported peak is
  never below the full-horizon one and exceeds it by at most ``settle_tolerance``.

``simulate_reference`` is a plain batched-numpy implementation of the same RK4 (same stages, same
switching, same violation stop) without the settle exit: the fast path and it agree to
``settle_tolerance`` (tests/test_sim.py). numba is imported only here, on the first call of the
fast path, so importing rolldesign stays fast.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign.sim.maneuvers import steering_wheel_deg
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track

__all__ = [
    "MIN_SPEED_MPS",
    "PlantTable",
    "plant_table",
    "SteeringInputs",
    "steering_inputs",
    "LoopSettings",
    "Batch",
    "SimResult",
    "Trace",
    "simulate_batch",
    "simulate_reference",
    "trace_reference",
    "roll_ltr_decision",
]

# Braking stops at this speed: A(v) has 1/v and 1/v^2 entries (eq. (3)). At 1 m/s a_y is below
# 0.02 m/s^2 per degree of road-wheel angle, so no activation threshold is crossed there.
from rolldesign.spec.schema import MIN_SPEED_MPS  # noqa: E402  (defined with the schema: validation checks it)
# The settle test costs a few hundred flops; checking it every 10 ms of simulated time keeps its
# cost below 1 % of the integration and delays an exit by at most 10 ms.
_SETTLE_CHECK_INTERVAL_S = 0.01
# Speeds (m/s) at which eq. (3) is evaluated to find its polynomial form in v, and at which the
# form is verified; relative tolerance of that verification.
_FIT_SPEEDS = (2.0, 5.0, 13.0, 34.0)
_CHECK_SPEEDS = (3.0, 71.0)
_FIT_RTOL = 1e-9


# --------------------------------------------------------------------------- plant table
# The entries of eq. (3) that depend on the grid point and may be nonzero, in the kernel's order:
# (array, index) into the PlantTable's dense coefficients (basis index first). Every other
# coefficient must vanish; ``plant_table`` checks it, so the kernel, which multiplies only these,
# integrates exactly ``models.single_track``. Row 0 of A is beta', 1 psi_dd, 2 phi_dd, 3 phi'.
_PACKED = (
    ("a", (0, 0, 1)), ("a", (1, 0, 0)), ("a", (1, 0, 2)), ("a", (1, 0, 3)), ("a", (2, 0, 1)),
    ("b_delta", (1, 0)),  # beta' = A0_01 psi_dot + w (A1_00 beta + A1_02 phi_dot + A1_03 phi + B1_0 delta) + w^2 A2_01 psi_dot
    ("a", (0, 1, 0)), ("a", (1, 1, 1)), ("b_delta", (0, 1)), ("b_u", (1,)),
    # psi_dd = A0_10 beta + w A1_11 psi_dot + B0_1 delta + Bu_1 u
    ("a", (0, 2, 0)), ("a", (0, 2, 2)), ("a", (0, 2, 3)), ("a", (1, 2, 1)), ("b_delta", (0, 2)),
    # phi_dd = A0_20 beta + A0_22 phi_dot + A0_23 phi + w A1_21 psi_dot + B0_2 delta
    ("a", (0, 3, 2)),  # phi' = A0_32 phi_dot
    ("c_ay", (1, 0)), ("c_ay", (1, 2)), ("c_ay", (1, 3)), ("c_ay", (2, 1)), ("d_ay", (1,)),
    # a_y = C1_0 beta + C1_2 phi_dot + C1_3 phi + w C2_1 psi_dot + D1 delta
    ("c_ltr", (2,)), ("c_ltr", (3,)),  # LTR_d = L_2 phi_dot + L_3 phi, eq. (6)
)


@dataclass(frozen=True)
class PlantTable:
    """Eq. (3) of a set of grid points as polynomials in the speed, for the simulators.

    With w = 1/v: ``A(v) = A_0 + A_1 w + A_2 w^2`` and ``B_delta(v)`` alike; ``B_u`` and
    ``C_ltr`` do not depend on v; ``C_ay(v) = C_v v + C_0 + C_1 w + C_2 w^2`` and ``D_ay`` alike.

    Attributes
    ----------
    a : (P, 3, 4, 4) ndarray
        A_0 (1/s), A_1 (m/s^2), A_2 (m^2/s^3) per plant.
    b_delta : (P, 3, 4) ndarray
        B_delta coefficients on (1, w, w^2), per rad of road-wheel angle.
    b_u : (P, 4) ndarray
        Per N of differential brake force.
    c_ay : (P, 4, 4) ndarray
        C_ay coefficients on (v, 1, w, w^2); a_y in m/s^2.
    d_ay : (P, 4) ndarray
        D_ay coefficients on (v, 1, w, w^2), m/s^2 per rad.
    c_ltr : (P, 4) ndarray
        LTR_d row (6), dimensionless per state unit.
    packed : (P, 23) ndarray
        The structurally nonzero coefficients (``_PACKED``), for the numba kernel.
    mass_kg : float
    """

    a: np.ndarray
    b_delta: np.ndarray
    b_u: np.ndarray
    c_ay: np.ndarray
    d_ay: np.ndarray
    c_ltr: np.ndarray
    packed: np.ndarray
    mass_kg: float

    @property
    def size(self) -> int:
        return int(self.a.shape[0])


def _basis(v: float) -> np.ndarray:
    return np.array([v, 1.0, 1.0 / v, 1.0 / (v * v)])


def plant_table(veh: VehicleParams, params: Sequence[RollParams]) -> PlantTable:
    """Tabulate ``models.single_track`` for the grid points ``params``.

    The polynomial form is found by evaluating eq. (3) at four speeds and verified at two more;
    coefficients below ``1e-9`` of their array's scale are rounding and set to 0. A model not of
    that form, or with a nonzero entry outside ``_PACKED``, raises ``ValueError`` (the kernel
    would integrate another plant).
    """
    basis = np.array([_basis(v) for v in _FIT_SPEEDS])  # (4, 4): rows speeds, columns (v,1,w,w^2)
    inv = np.linalg.inv(basis)
    keep = {"a": slice(1, 4), "b_delta": slice(1, 4), "b_u": slice(1, 2), "c_ay": slice(0, 4),
            "d_ay": slice(0, 4), "c_ltr": slice(1, 2)}
    dense: dict[str, list[np.ndarray]] = {k: [] for k in keep}
    packed = []
    for p in params:
        models = [single_track(veh, p, v) for v in _FIT_SPEEDS]
        checks = [single_track(veh, p, v) for v in _CHECK_SPEEDS]
        coefs = {}
        for what, sl in keep.items():
            values = np.array([np.asarray(getattr(m, what), dtype=float) for m in models])
            scale = max(float(np.max(np.abs(values))), 1e-300)
            coef = np.tensordot(inv, values, axes=(1, 0))  # (4 basis, ...)
            coef[np.abs(coef) < _FIT_RTOL * scale] = 0.0
            for v, m in zip(_CHECK_SPEEDS, checks):
                true = np.asarray(getattr(m, what), dtype=float)
                approx = np.tensordot(_basis(v), coef, axes=(0, 0))
                if not np.allclose(approx, true, rtol=0.0, atol=1e3 * _FIT_RTOL * max(scale, float(np.max(np.abs(true))))):
                    raise ValueError(f"single_track().{what} is not polynomial in (v, 1, 1/v, 1/v^2)")
            dropped = np.delete(coef, np.arange(4)[sl], axis=0)
            if np.any(dropped != 0.0):
                raise ValueError(f"single_track().{what} has a speed dependence the simulator does not model")
            coefs[what] = coef[sl] if what not in ("b_u", "c_ltr") else coef[sl][0]
        rest = {k: v.copy() for k, v in coefs.items()}
        row = []
        for what, ix in _PACKED:
            row.append(float(coefs[what][ix]))
            rest[what][ix] = 0.0
        for what, arr in rest.items():
            if np.any(arr != 0.0):
                raise ValueError(f"single_track().{what} has a nonzero entry outside the simulator's structure")
        packed.append(row)
        for what in keep:
            dense[what].append(coefs[what])
    n = len(params)
    f = lambda xs, shape: np.ascontiguousarray(np.array(xs, dtype=float).reshape(shape))  # noqa: E731
    return PlantTable(
        a=f(dense["a"], (n, 3, 4, 4)),
        b_delta=f(dense["b_delta"], (n, 3, 4)),
        b_u=f(dense["b_u"], (n, 4)),
        c_ay=f(dense["c_ay"], (n, 4, 4)),
        d_ay=f(dense["d_ay"], (n, 4)),
        c_ltr=f(dense["c_ltr"], (n, 4)),
        packed=f(packed, (n, len(_PACKED))),
        mass_kg=float(veh.m),
    )


# --------------------------------------------------------------------------- steering inputs
@dataclass(frozen=True)
class SteeringInputs:
    """Road-wheel angle samples of the steering profiles, at the points RK4 evaluates them.

    Attributes
    ----------
    road_wheel_rad : (I, 2 n_steps + 1) ndarray, rad
        delta of profile i at t = j dt / 2, j = 0 .. 2 n_steps.
    constant_from_step : (I,) int ndarray
        First step k from which every sample the run still uses equals the last one (the
        input is constant); n_steps if it never is.
    time_step_s : float
    n_steps : int
        The horizon is ``n_steps * time_step_s`` (>= design.duration_s).
    """

    road_wheel_rad: np.ndarray
    constant_from_step: np.ndarray
    time_step_s: float
    n_steps: int

    @property
    def size(self) -> int:
        return int(self.road_wheel_rad.shape[0])


def horizon_steps(duration_s: float, time_step_s: float) -> int:
    """Number of steps covering ``duration_s`` (the last step may end past it by < dt)."""
    return max(1, int(math.ceil(duration_s / time_step_s - 1e-9)))


def steering_inputs(profiles: Sequence[tuple[object, float]], *, steering_ratio: float,
                    time_step_s: float, duration_s: float) -> SteeringInputs:
    """Sample steering-wheel profiles and convert them to road-wheel angles.

    Parameters
    ----------
    profiles : sequence of (maneuver, amplitude_deg)
        A ``spec`` maneuver and its steering-wheel amplitude (deg).
    steering_ratio : float
        Steering-wheel angle / road-wheel angle (``vehicle.steering_ratio``).
    time_step_s, duration_s : float
        RK4 step and horizon, s.
    """
    n = horizon_steps(duration_s, time_step_s)
    t = np.arange(2 * n + 1) * (0.5 * time_step_s)
    rows, const = [], []
    for maneuver, amp in profiles:
        d = np.deg2rad(steering_wheel_deg(maneuver, t, amp)) / steering_ratio
        rows.append(d)
        differs = np.nonzero(d != d[-1])[0]
        # Step k uses samples 2k, 2k+1, 2k+2: constant from k > j/2 for the last differing j.
        const.append(0 if differs.size == 0 else int(differs[-1]) // 2 + 1)
    return SteeringInputs(
        road_wheel_rad=np.ascontiguousarray(np.array(rows, dtype=float).reshape(len(rows), 2 * n + 1)),
        constant_from_step=np.array(const, dtype=np.int64),
        time_step_s=float(time_step_s),
        n_steps=n,
    )


# --------------------------------------------------------------------------- settings, batch, result
@dataclass(frozen=True)
class LoopSettings:
    """Closed-loop settings shared by every scenario of a call.

    Attributes
    ----------
    activation_threshold_mps2 : float
        a_thr of (13); 0 makes the controller always active.
    max_brake_force_n : float
        |u| limit, N; ``math.inf`` for none (the paper).
    speed_dynamics : "braking" | "constant"
    ltr_limit : float
        A scenario breaks the limit when |LTR_d| > ltr_limit.
    settle_tolerance : float | None
        LTR units; the settle exit's slack (see the module docstring). None disables it.
    activation_law : "accel_threshold" | "roll_ltr"
        When u = K a_y acts: while |a_y| > activation_threshold_mps2 (eq. (13), evaluated in
        every RK4 stage), or the roll-LTR law with hysteresis and minimum on-time (module
        docstring; ``activation_threshold_mps2`` is then not used).
    ltr_on_level, ltr_off_level : float
        ``roll_ltr``: on when |LTR_d| >= on level; off when |LTR_d| < off level after
        ``min_on_time_s``.
    min_on_time_s : float
        ``roll_ltr``: s; the law stays on for ``ceil(min_on_time_s / dt)`` steps at least.
    """

    activation_threshold_mps2: float
    max_brake_force_n: float
    speed_dynamics: str
    ltr_limit: float
    settle_tolerance: float | None = 1e-4
    activation_law: str = "accel_threshold"
    ltr_on_level: float = 0.0
    ltr_off_level: float = 0.0
    min_on_time_s: float = 0.0

    @classmethod
    def from_spec(cls, spec) -> "LoopSettings":
        c, d = spec.controller, spec.design
        act = c.activation
        roll = act.law == "roll_ltr"
        return cls(
            activation_threshold_mps2=float(c.activation_threshold_mps2),
            max_brake_force_n=math.inf if c.max_brake_force_n is None else float(c.max_brake_force_n),
            speed_dynamics=d.speed_dynamics,
            ltr_limit=float(spec.limits.ltr_limit),
            settle_tolerance=float(d.settle_tolerance),
            activation_law=act.law,
            ltr_on_level=float(act.on_level) if roll else 0.0,
            ltr_off_level=float(act.off_level) if roll else 0.0,
            min_on_time_s=float(act.min_on_time_s) if roll else 0.0,
        )

    def min_on_steps(self, time_step_s: float) -> int:
        """``min_on_time_s`` in steps of ``time_step_s``, rounded up (as
        ``spec.RollLtrActivation.min_on_samples``)."""
        return max(0, math.ceil(self.min_on_time_s / time_step_s - 1e-9))


@dataclass(frozen=True)
class Batch:
    """The scenarios of one call, all (S,) arrays.

    Attributes
    ----------
    plant : int ndarray
        Row of the ``PlantTable``.
    steering : int ndarray
        Row of the ``SteeringInputs``.
    speed_mps : float ndarray
        Initial speed, m/s (> MIN_SPEED_MPS).
    gain : float ndarray
        K of u = K a_y, physical sign (>= 0 stabilises), N per m/s^2.
    group : int ndarray or None
        With ``stop_at_violation``, scenarios of a group stop once one of them has failed.
        None: every scenario is its own group.
    """

    plant: np.ndarray
    steering: np.ndarray
    speed_mps: np.ndarray
    gain: np.ndarray
    group: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(np.asarray(self.plant).shape[0])


@dataclass(frozen=True)
class SimResult:
    """Per scenario, all (S,) arrays.

    Attributes
    ----------
    peak_ltr : float ndarray
        Peak |LTR_d| over the step ends simulated (see ``simulate_batch`` for early exits); after
        a settle exit, the larger of the sampled peak and the bound on the rest of the run.
    t_peak_s : float ndarray
        Time of the largest sampled |LTR_d|, s.
    violated : bool ndarray
        peak_ltr > ltr_limit.
    aborted : bool ndarray
        Stopped because another scenario of its group failed (peak is partial).
    t_stop_s : float ndarray
        Time the scenario stopped (the horizon unless it exited early), s.
    speed_end_mps : float ndarray
        Speed at t_stop_s, m/s.
    ltr_end : float ndarray
        Signed LTR_d at t_stop_s.
    """

    peak_ltr: np.ndarray
    t_peak_s: np.ndarray
    violated: np.ndarray
    aborted: np.ndarray
    t_stop_s: np.ndarray
    speed_end_mps: np.ndarray
    ltr_end: np.ndarray


# Activation laws, by the code the kernel takes.
_LAWS = {"accel_threshold": 0, "roll_ltr": 1}


def _check(plants: PlantTable, inputs: SteeringInputs, batch: Batch, settings: LoopSettings):
    s = batch.size
    plant = np.ascontiguousarray(batch.plant, dtype=np.int64)
    steer = np.ascontiguousarray(batch.steering, dtype=np.int64)
    v0 = np.ascontiguousarray(batch.speed_mps, dtype=float)
    gain = np.ascontiguousarray(batch.gain, dtype=float)
    group = (np.arange(s, dtype=np.int64) if batch.group is None
             else np.ascontiguousarray(batch.group, dtype=np.int64))
    for name, arr in (("plant", plant), ("steering", steer), ("speed_mps", v0), ("gain", gain), ("group", group)):
        if arr.shape != (s,):
            raise ValueError(f"batch.{name} must have shape ({s},), got {arr.shape}")
    if s and (plant.min() < 0 or plant.max() >= plants.size):
        raise ValueError("batch.plant out of range")
    if s and (steer.min() < 0 or steer.max() >= inputs.size):
        raise ValueError("batch.steering out of range")
    if s and (group.min() < 0):
        raise ValueError("batch.group must be >= 0")
    if s and not np.all(v0 > MIN_SPEED_MPS):
        raise ValueError(f"initial speeds must exceed {MIN_SPEED_MPS} m/s")
    if not np.all(np.isfinite(gain)):
        raise ValueError("gains must be finite")
    if settings.speed_dynamics not in ("braking", "constant"):
        raise ValueError(f"unknown speed_dynamics {settings.speed_dynamics!r}")
    if settings.activation_law not in _LAWS:
        raise ValueError(f"unknown activation_law {settings.activation_law!r}")
    if settings.activation_law == "roll_ltr" and not (0.0 <= settings.ltr_off_level <= settings.ltr_on_level
                                                      and settings.min_on_time_s >= 0.0):
        raise ValueError("roll_ltr needs 0 <= ltr_off_level <= ltr_on_level and min_on_time_s >= 0")
    return plant, steer, v0, gain, group


# --------------------------------------------------------------------------- fast path
def simulate_batch(plants: PlantTable, inputs: SteeringInputs, batch: Batch, *,
                   settings: LoopSettings, stop_at_violation: bool) -> SimResult:
    """Simulate every scenario of ``batch`` (numba kernel, parallel over scenarios).

    Parameters
    ----------
    plants : PlantTable
    inputs : SteeringInputs
    batch : Batch
    settings : LoopSettings
    stop_at_violation : bool
        Stop a scenario (and the rest of its group) at its first |LTR_d| > limit: the peak of a
        violating scenario is then only a lower bound; a scenario that holds is unaffected.

    Returns
    -------
    SimResult
        Peaks of scenarios that hold are full-horizon peaks (up to ``settle_tolerance`` above).
    """
    plant, steer, v0, gain, group = _check(plants, inputs, batch, settings)
    s = batch.size
    out_f = np.zeros((5, s))
    out_i = np.zeros((2, s), dtype=np.uint8)
    if s == 0:
        return _result(out_f, out_i)
    dt = inputs.time_step_s
    tol = -1.0 if settings.settle_tolerance is None else float(settings.settle_tolerance)
    check_every = max(1, int(round(_SETTLE_CHECK_INTERVAL_S / dt)))
    group_failed = np.zeros(int(group.max()) + 1, dtype=np.uint8)
    kernel = _kernel()
    n_workers = _workers(s)
    args = (
        plants.packed, plants.a, plants.b_delta, plants.b_u, plants.c_ay, plants.d_ay, plants.c_ltr,
        inputs.road_wheel_rad, inputs.constant_from_step,
        plant, steer, v0, gain, group, group_failed,
        dt, inputs.n_steps, float(settings.activation_threshold_mps2), float(settings.max_brake_force_n),
        settings.speed_dynamics == "braking", 1.0 / plants.mass_kg, MIN_SPEED_MPS,
        float(settings.ltr_limit), bool(stop_at_violation), tol, check_every, n_workers,
        np.int64(_LAWS[settings.activation_law]), float(settings.ltr_on_level), float(settings.ltr_off_level),
        np.int64(settings.min_on_steps(dt)),
        out_f, out_i,
    )
    if n_workers == 1:
        # No parallel region: its closing barrier waits for every numba thread, and on a busy
        # machine an idle thread may get the CPU only a scheduler time slice (ms) later.
        _worker(0, *args)
    else:
        kernel(*args)
    return _result(out_f, out_i)


def _result(out_f: np.ndarray, out_i: np.ndarray) -> SimResult:
    return SimResult(
        peak_ltr=out_f[0].copy(),
        t_peak_s=out_f[1].copy(),
        violated=out_i[0].astype(bool),
        aborted=out_i[1].astype(bool),
        t_stop_s=out_f[2].copy(),
        speed_end_mps=out_f[3].copy(),
        ltr_end=out_f[4].copy(),
    )


# The kernel and its helpers are plain Python functions here; ``_kernel()`` jit-compiles them on
# first use (numba caches the machine code next to this file). The helpers are looked up as
# globals when the kernel compiles, so they are replaced by their jitted versions first.
prange = range

# Lanes: each worker integrates up to _LANES scenarios together, one RK4 step of all of them per
# pass of a loop that LLVM vectorises (4 doubles per AVX2 instruction; measured 3.2 x the
# one-scenario-at-a-time loop, which was bound by the scalar add/multiply throughput, ~2 flops
# per cycle). A finished scenario's lane takes the worker's next scenario; when none is left,
# the last live lane moves into the gap, so the loop covers lanes 0 .. n_act - 1 only. The loop
# vectorises only if every access has a stride known at compile time (rows of the 1-D block
# ``w`` at multiples of _LANES) and nothing can raise inside it (``error_model="numpy"``: 1/v
# with v >= MIN_SPEED_MPS never divides by zero). Per scenario the arithmetic is the same
# sequence of IEEE operations as a scalar loop (no fast-math, no FMA contraction), so the
# results do not depend on which lane or worker ran a scenario.
_LANES = 32
# Rows of the lane block w (row r at w[r * _LANES : (r + 1) * _LANES]): the 23 packed
# coefficients (``_PACKED`` order), the state, the speed, the gain, delta at t_k,
# t_k + dt/2, t_k + dt, and the lane's activation threshold of this step: a_thr for the
# accel_threshold law; for roll_ltr -inf while the law is on (|a_y| > -inf: every finite a_y) and
# +inf while it is off, so the stage computes both laws with the same comparison.
_R_XB, _R_XR, _R_XP, _R_XF, _R_V, _R_KG, _R_D0, _R_DH, _R_D1, _R_THR = range(23, 33)
_W_ROWS = 33
# Rows of the step output o: the new state (4), the new speed, LTR_d and the mode code (the
# mode of all four stages if they agree, else 3).
_O_LTR, _O_MODE = 5, 6
_O_ROWS = 7
# The vector width LLVM picks for the lane loop here (AVX2, 4 doubles). The loop runs over the
# live lanes rounded up to a multiple of it: a partial vector would run the scalar remainder
# (4.5 x slower per lane); the few idle lanes compute on stale values nobody reads.
_VECTOR_WIDTH = 4
# A second worker (thread) is used only if both get a full set of lanes: a small batch costs a
# few ms, less than what the parallel region can lose waiting for a thread on a busy machine.
_MIN_SCENARIOS_PER_WORKER = _LANES


def _lane_stage_py(w, l, b, r, pd, f, v, d, kg, thr, umax, braking, inv_m, vmin):
    """One evaluation of the loop's right-hand side for lane l at state (beta, psi_dot,
    phi_dot, phi, v) and road-wheel angle d, with the lane's packed coefficients in w.
    Returns (beta', psi_dd, phi_dd, phi', v', mode); mode 0: controller off, 1: on, 2:
    saturated. Written with selects, not branches, so that the lane loop vectorises."""
    vv = v if v > vmin else vmin
    wi = 1.0 / vv
    ay = (w[16 * _LANES + l] * b + w[17 * _LANES + l] * pd + w[18 * _LANES + l] * f
          + wi * w[19 * _LANES + l] * r + w[20 * _LANES + l] * d)
    on = abs(ay) > thr  # eq. (13): active only while |a_y| exceeds the threshold
    uk = kg * ay
    above = uk > umax
    below = uk < -umax
    u = (umax if above else (-umax if below else uk)) if on else 0.0
    mode = (2.0 if (above | below) else 1.0) if on else 0.0
    db = (w[0 * _LANES + l] * r
          + wi * (w[1 * _LANES + l] * b + w[2 * _LANES + l] * pd + w[3 * _LANES + l] * f + w[5 * _LANES + l] * d)
          + wi * wi * w[4 * _LANES + l] * r)
    dr = w[6 * _LANES + l] * b + wi * w[7 * _LANES + l] * r + w[8 * _LANES + l] * d + w[9 * _LANES + l] * u
    dpd = (w[10 * _LANES + l] * b + w[11 * _LANES + l] * pd + w[12 * _LANES + l] * f
           + wi * w[13 * _LANES + l] * r + w[14 * _LANES + l] * d)
    df = w[15 * _LANES + l] * pd
    dv = -abs(u) * inv_m if (braking & (v > vmin)) else 0.0
    return db, dr, dpd, df, dv, mode


def _lanes_step_py(w, o, n_act, dt, umax, braking, inv_m, vmin):
    """One classical RK4 step of lanes 0 .. n_act - 1 (the switching law and the saturation in
    every stage, the lane's threshold from row _R_THR); the new state, speed, LTR_d and mode
    code go to o."""
    h2 = 0.5 * dt
    h6 = dt / 6.0
    for l in range(n_act):
        thr = w[_R_THR * _LANES + l]
        xb = w[_R_XB * _LANES + l]
        xr = w[_R_XR * _LANES + l]
        xp = w[_R_XP * _LANES + l]
        xf = w[_R_XF * _LANES + l]
        v = w[_R_V * _LANES + l]
        kg = w[_R_KG * _LANES + l]
        dh = w[_R_DH * _LANES + l]
        b1, r1, p1, f1, v1, m1 = _lane_stage(w, l, xb, xr, xp, xf, v, w[_R_D0 * _LANES + l], kg, thr, umax,
                                             braking, inv_m, vmin)
        b2, r2, p2, f2, v2, m2 = _lane_stage(w, l, xb + h2 * b1, xr + h2 * r1, xp + h2 * p1, xf + h2 * f1,
                                             v + h2 * v1, dh, kg, thr, umax, braking, inv_m, vmin)
        b3, r3, p3, f3, v3, m3 = _lane_stage(w, l, xb + h2 * b2, xr + h2 * r2, xp + h2 * p2, xf + h2 * f2,
                                             v + h2 * v2, dh, kg, thr, umax, braking, inv_m, vmin)
        b4, r4, p4, f4, v4, m4 = _lane_stage(w, l, xb + dt * b3, xr + dt * r3, xp + dt * p3, xf + dt * f3,
                                             v + dt * v3, w[_R_D1 * _LANES + l], kg, thr, umax, braking, inv_m,
                                             vmin)
        np_ = xp + h6 * (p1 + 2.0 * p2 + 2.0 * p3 + p4)
        nf = xf + h6 * (f1 + 2.0 * f2 + 2.0 * f3 + f4)
        nv = v + h6 * (v1 + 2.0 * v2 + 2.0 * v3 + v4)
        o[0 * _LANES + l] = xb + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        o[1 * _LANES + l] = xr + h6 * (r1 + 2.0 * r2 + 2.0 * r3 + r4)
        o[2 * _LANES + l] = np_
        o[3 * _LANES + l] = nf
        o[4 * _LANES + l] = vmin if nv < vmin else nv
        o[_O_LTR * _LANES + l] = w[21 * _LANES + l] * np_ + w[22 * _LANES + l] * nf  # LTR_d, eq. (6)
        o[_O_MODE * _LANES + l] = m1 if ((m1 == m2) & (m2 == m3) & (m3 == m4)) else 3.0


def _solve_py(m, b, n):
    """Gaussian elimination with partial pivoting, in place: m (n, n), b (n,) -> b = m^-1 b.
    Returns False when m is singular to working precision."""
    scale = 0.0
    for i in range(n):
        for j in range(n):
            if abs(m[i, j]) > scale:
                scale = abs(m[i, j])
    if scale == 0.0:
        return False
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(m[r, c]) > abs(m[p, c]):
                p = r
        if abs(m[p, c]) <= 1e-13 * scale:
            return False
        if p != c:
            for j in range(n):
                t = m[c, j]
                m[c, j] = m[p, j]
                m[p, j] = t
            t = b[c]
            b[c] = b[p]
            b[p] = t
        for r in range(c + 1, n):
            f = m[r, c] / m[c, c]
            if f != 0.0:
                for j in range(c, n):
                    m[r, j] -= f * m[c, j]
                b[r] -= f * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for j in range(c + 1, n):
            acc -= m[c, j] * b[j]
        b[c] = acc / m[c, c]
    return True


def _settle_data_py(f, g, c_ltr, c_ay, d_ay_v, dfin, lyap, rhs, chol, xeq, tmp, mode, kg, thr, umax, law, on_lv, off_lv):
    """For the LTI loop x' = f x + g dfin (controller mode 0 off, 1 on with gain kg): x_eq, and
    the Cholesky factor of P (f'P + Pf = -I) in chol, gamma_ltr = sqrt(c_ltr P^-1 c_ltr') and
    gamma_ay likewise. Returns (ok, ltr_eq, ay_eq, gamma_ltr, gamma_ay); ok is False if f is not
    Hurwitz (P not positive definite), or if the equilibrium itself breaks the mode (then no
    state can pass the settle test at this speed, see below)."""
    for i in range(4):
        xeq[i] = -g[i] * dfin
        for j in range(4):
            tmp[i, j] = f[i, j]
    if not _solve(tmp, xeq, 4):
        return False, 0.0, 0.0, 0.0, 0.0
    ltr_eq = 0.0
    ay_eq = d_ay_v * dfin
    for i in range(4):
        ltr_eq += c_ltr[i] * xeq[i]
        ay_eq += c_ay[i] * xeq[i]
    # The settle test's bounds are never tighter than the equilibrium: ay_hi = |ay_eq| + g_a r >=
    # |ay_eq| >= |ay_eq| - g_a r = ay_lo, in floating point too (adding or subtracting g_a r >= 0
    # rounds monotonically). A mode whose equilibrium is across the threshold (or the saturation)
    # therefore fails the test for every state at this speed: skip the 16 x 16 Lyapunov solve,
    # which would otherwise run at every check while the controller chatters along |a_y| =
    # threshold during a held steer (the speed changes in every "on" interval). Same decisions,
    # same results; the settle exit of a step steer's hold cost 3 .. 5 x its integration before.
    # For roll_ltr the same holds with the LTR bounds against the on and off levels.
    if law == 0:
        if mode == 0 and not (abs(ay_eq) < thr):
            return False, 0.0, 0.0, 0.0, 0.0
        if mode == 1 and not (abs(ay_eq) > thr and abs(kg) * abs(ay_eq) < umax):
            return False, 0.0, 0.0, 0.0, 0.0
    else:
        if mode == 0 and not (abs(ltr_eq) < on_lv):
            return False, 0.0, 0.0, 0.0, 0.0
        if mode == 1 and not (abs(ltr_eq) >= off_lv and abs(kg) * abs(ay_eq) < umax):
            return False, 0.0, 0.0, 0.0, 0.0
    # Lyapunov equation f'P + P f = -I as 16 linear equations in P (row-major index 4i + j):
    # (f'P)_ij = sum_k f_ki P_kj, (P f)_ij = sum_k P_ik f_kj.
    for r in range(16):
        rhs[r] = 0.0
        for cc in range(16):
            lyap[r, cc] = 0.0
    for i in range(4):
        for j in range(4):
            r = 4 * i + j
            rhs[r] = -1.0 if i == j else 0.0
            for k in range(4):
                lyap[r, 4 * k + j] += f[k, i]
                lyap[r, 4 * i + k] += f[k, j]
    if not _solve(lyap, rhs, 16):
        return False, 0.0, 0.0, 0.0, 0.0
    # Cholesky of the symmetrised P; a non-positive pivot means f is not Hurwitz.
    for i in range(4):
        for j in range(i + 1):
            acc = 0.5 * (rhs[4 * i + j] + rhs[4 * j + i])
            for k in range(j):
                acc -= chol[i, k] * chol[j, k]
            if i == j:
                if acc <= 0.0:
                    return False, 0.0, 0.0, 0.0, 0.0
                chol[i, i] = math.sqrt(acc)
            else:
                chol[i, j] = acc / chol[j, j]
    # c P^-1 c' = |L^-1 c'|^2 (P = L L').
    gl = 0.0
    ga = 0.0
    for which in range(2):
        acc2 = 0.0
        for i in range(4):
            acc = c_ltr[i] if which == 0 else c_ay[i]
            for k in range(i):
                acc -= chol[i, k] * tmp[0, k]
            tmp[0, i] = acc / chol[i, i]
            acc2 += tmp[0, i] * tmp[0, i]
        if which == 0:
            gl = math.sqrt(acc2)
        else:
            ga = math.sqrt(acc2)
    return True, ltr_eq, ay_eq, gl, ga


# Per-lane bookkeeping, column = lane: integers (li) and floats (lf).
# _I_ON / _I_HELD: the roll_ltr law's state (on, and steps it has been on since it switched on);
# _F_LTR: signed LTR_d at the lane's current step end (what the roll_ltr decision reads).
_I_SID, _I_K, _I_ROW, _I_GROUP, _I_PLANT, _I_NEXT, _I_CONST, _I_VIOL, _I_SDMODE, _I_ON, _I_HELD = range(11)
_I_ROWS = 11
_F_PEAK, _F_TPEAK, _F_DFIN, _F_SDV, _F_SDOK, _F_LTREQ, _F_AYEQ, _F_GAML, _F_GAMA, _F_LTR = range(10)
_F_ROWS = 10


def _load_py(l, nxt, step, w, li, lf, packed, delta, k_const, plant, steer, v0, gain, group, group_failed,
             n, stop, check_every, thr, law, out_f, out_i):
    """Put the worker's next scenario (nxt, nxt + step, ...) that still has to run into lane l.
    A scenario whose group has already failed is finished on the spot (aborted, nothing
    simulated). Returns (the next scenario index, whether lane l got one)."""
    n_s = plant.shape[0]
    while nxt < n_s:
        s = nxt
        nxt += step
        grp = group[s]
        if stop and group_failed[grp] != 0:
            out_f[0, s] = 0.0
            out_f[1, s] = 0.0
            out_f[2, s] = 0.0
            out_f[3, s] = v0[s]
            out_f[4, s] = 0.0
            out_i[0, s] = 0
            out_i[1, s] = 1
            continue
        p = plant[s]
        r = steer[s]
        for j in range(23):
            w[j * _LANES + l] = packed[p, j]
        w[_R_XB * _LANES + l] = 0.0
        w[_R_XR * _LANES + l] = 0.0
        w[_R_XP * _LANES + l] = 0.0
        w[_R_XF * _LANES + l] = 0.0
        w[_R_V * _LANES + l] = v0[s]
        w[_R_KG * _LANES + l] = gain[s]
        w[_R_THR * _LANES + l] = thr if law == 0 else math.inf  # roll_ltr starts off
        li[_I_ON, l] = 0
        li[_I_HELD, l] = 0
        lf[_F_LTR, l] = 0.0
        li[_I_SID, l] = s
        li[_I_K, l] = 0
        li[_I_ROW, l] = r
        li[_I_GROUP, l] = grp
        li[_I_PLANT, l] = p
        li[_I_NEXT, l] = check_every  # step count of the next group / settle check (no modulo per step)
        li[_I_CONST, l] = k_const[r]
        li[_I_VIOL, l] = 0
        li[_I_SDMODE, l] = -1  # the settle data cache is valid for the (mode, speed) it was computed at
        lf[_F_PEAK, l] = 0.0
        lf[_F_TPEAK, l] = 0.0
        lf[_F_DFIN, l] = delta[r, 2 * n]
        lf[_F_SDV, l] = -1.0
        lf[_F_SDOK, l] = 0.0
        return nxt, True
    return nxt, False


def _finish_py(l, k_stop, aborted, dt, w, o, li, lf, out_f, out_i):
    """Write the result of lane l's scenario, stopped after k_stop steps."""
    s = li[_I_SID, l]
    out_f[0, s] = lf[_F_PEAK, l]
    out_f[1, s] = lf[_F_TPEAK, l]
    out_f[2, s] = k_stop * dt
    out_f[3, s] = w[_R_V * _LANES + l]
    out_f[4, s] = o[_O_LTR * _LANES + l]
    out_i[0, s] = li[_I_VIOL, l]
    out_i[1, s] = 1 if aborted else 0


def _move_py(src, dst, w, li, lf, chol, xeq):
    """Move lane src (coefficients, state, bookkeeping, settle data) to lane dst."""
    for j in range(_W_ROWS):
        w[j * _LANES + dst] = w[j * _LANES + src]
    for j in range(_I_ROWS):
        li[j, dst] = li[j, src]
    for j in range(_F_ROWS):
        lf[j, dst] = lf[j, src]
    for i in range(4):
        xeq[dst, i] = xeq[src, i]
        for j in range(4):
            chol[dst, i, j] = chol[src, i, j]


def _settle_py(l, w, o, li, lf, chol, xeq, a3, bd3, bu2, cay3, day2, cltr2, thr, umax, braking, vmin, limit, tol,
               f, g, cay_v, lyap, rhs, tmp, law, on_lv, off_lv):
    """The settle test of lane l after its step (module docstring). Returns True if the
    scenario may stop now; lf[_F_PEAK, l] then holds the peak to report (the larger of the
    sampled peak and the bound on the rest of the run)."""
    md = o[_O_MODE * _LANES + l]
    # One linear mode through the whole step, and (proved below) for good.
    if md == 3.0 or md == 2.0:
        return False
    m1 = 1 if md == 1.0 else 0
    if m1 == 1 and braking:
        return False  # braking: v keeps changing, the loop is not LTI
    v = w[_R_V * _LANES + l]
    kg = w[_R_KG * _LANES + l]
    if m1 != li[_I_SDMODE, l] or v != lf[_F_SDV, l]:
        p = li[_I_PLANT, l]
        a = a3[p]
        bd = bd3[p]
        bu = bu2[p]
        cay = cay3[p]
        day = day2[p]
        vv = v if v > vmin else vmin
        wi = 1.0 / vv
        w2 = wi * wi
        day_v = day[0] * vv + day[1] + day[2] * wi + day[3] * w2
        for j in range(4):
            cay_v[j] = cay[0, j] * vv + cay[1, j] + cay[2, j] * wi + cay[3, j] * w2
        kk = kg if m1 == 1 else 0.0
        for i in range(4):
            g[i] = bd[0, i] + bd[1, i] * wi + bd[2, i] * w2 + bu[i] * kk * day_v
            for j in range(4):
                f[i, j] = a[0, i, j] + a[1, i, j] * wi + a[2, i, j] * w2 + bu[i] * kk * cay_v[j]
        ok, ltr_eq, ay_eq, gam_l, gam_a = _settle_data(f, g, cltr2[p], cay_v, day_v, lf[_F_DFIN, l], lyap, rhs,
                                                       chol[l], xeq[l], tmp, m1, kg, thr, umax, law, on_lv,
                                                       off_lv)
        lf[_F_SDOK, l] = 1.0 if ok else 0.0
        lf[_F_LTREQ, l] = ltr_eq
        lf[_F_AYEQ, l] = ay_eq
        lf[_F_GAML, l] = gam_l
        lf[_F_GAMA, l] = gam_a
        li[_I_SDMODE, l] = m1
        lf[_F_SDV, l] = v
    if lf[_F_SDOK, l] == 0.0:
        return False
    # sqrt(V) = |L' e| with e = x - x_eq (P = L L').
    c = chol[l]
    e0 = w[_R_XB * _LANES + l] - xeq[l, 0]
    e1 = w[_R_XR * _LANES + l] - xeq[l, 1]
    e2 = w[_R_XP * _LANES + l] - xeq[l, 2]
    e3 = w[_R_XF * _LANES + l] - xeq[l, 3]
    q0 = c[0, 0] * e0 + c[1, 0] * e1 + c[2, 0] * e2 + c[3, 0] * e3
    q1 = c[1, 1] * e1 + c[2, 1] * e2 + c[3, 1] * e3
    q2 = c[2, 2] * e2 + c[3, 2] * e3
    q3 = c[3, 3] * e3
    rv = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    ay_eq = lf[_F_AYEQ, l]
    gam_a = lf[_F_GAMA, l]
    ay_hi = abs(ay_eq) + gam_a * rv
    ay_lo = abs(ay_eq) - gam_a * rv
    bound = abs(lf[_F_LTREQ, l]) + lf[_F_GAML, l] * rv
    if law == 0:
        if m1 == 0 and not (ay_hi < thr):
            return False  # could switch on later
        if m1 == 1 and not (ay_lo > thr and abs(kg) * ay_hi < umax):
            return False  # could switch off or saturate later
    else:
        # roll_ltr switches on only at |LTR_d| >= on level and off only at |LTR_d| < off level
        # (whatever its on-timer): |LTR_d(t)| <= bound < on level keeps it off for good, and
        # |LTR_d(t)| >= |LTR_eq| - gamma_ltr sqrt(V) >= off level keeps it on for good.
        if m1 == 0 and not (bound < on_lv):
            return False  # could switch on later
        if m1 == 1 and not (abs(lf[_F_LTREQ, l]) - lf[_F_GAML, l] * rv >= off_lv and abs(kg) * ay_hi < umax):
            return False  # could switch off or saturate later
    peak = lf[_F_PEAK, l]
    if bound > peak + tol:
        return False
    if bound > limit and not (peak > limit):
        return False  # keep simulating rather than report a failure the slack may invent
    if bound > peak:
        lf[_F_PEAK, l] = bound
    return True


def _kernel_py(packed, a3, bd3, bu2, cay3, day2, cltr2, delta, k_const, plant, steer, v0, gain, group,
               group_failed, dt, n, thr, umax, braking, inv_m, vmin, limit, stop, tol,
               check_every, n_workers, law, on_lv, off_lv, min_on, out_f, out_i):
    # Worker c takes scenarios c, c + n_workers, ... (interleaved: neighbouring scenarios of a
    # design set cost alike, so the workers' loads balance).
    for c in prange(n_workers):
        _worker(np.int64(c), packed, a3, bd3, bu2, cay3, day2, cltr2, delta, k_const, plant, steer, v0, gain, group,
                group_failed, dt, n, thr, umax, braking, inv_m, vmin, limit, stop, tol, check_every, n_workers,
                law, on_lv, off_lv, min_on, out_f, out_i)


def _worker_py(first, packed, a3, bd3, bu2, cay3, day2, cltr2, delta, k_const, plant, steer, v0, gain, group,
               group_failed, dt, n, thr, umax, braking, inv_m, vmin, limit, stop, tol, check_every, n_workers,
               law, on_lv, off_lv, min_on, out_f, out_i):
    """Simulate scenarios first, first + n_workers, ... in lanes (see ``_LANES``)."""
    if True:
        w = np.zeros(_W_ROWS * _LANES)
        o = np.zeros(_O_ROWS * _LANES)
        li = np.zeros((_I_ROWS, _LANES), dtype=np.int64)
        lf = np.zeros((_F_ROWS, _LANES))
        fin = np.zeros(_LANES, dtype=np.uint8)
        chol = np.zeros((_LANES, 4, 4))
        xeq = np.zeros((_LANES, 4))
        # Settle-test scratch (dense model at the current speed).
        f = np.zeros((4, 4))
        g = np.zeros(4)
        cay_v = np.zeros(4)
        lyap = np.zeros((16, 16))
        rhs = np.zeros(16)
        tmp = np.zeros((4, 4))
        nxt = first
        n_act = 0
        while n_act < _LANES:
            nxt, ok = _load(n_act, nxt, n_workers, w, li, lf, packed, delta, k_const, plant, steer, v0, gain, group,
                            group_failed, n, stop, check_every, thr, law, out_f, out_i)
            if not ok:
                break
            n_act += 1
        while n_act > 0:
            for l in range(n_act):
                r = li[_I_ROW, l]
                j = 2 * li[_I_K, l]
                w[_R_D0 * _LANES + l] = delta[r, j]
                w[_R_DH * _LANES + l] = delta[r, j + 1]
                w[_R_D1 * _LANES + l] = delta[r, j + 2]
                if law == 1:
                    # roll_ltr at t_k from LTR_d(t_k), held over the step: on at |LTR_d| >= on
                    # level; off at |LTR_d| < off level once on for >= min_on steps.
                    al = abs(lf[_F_LTR, l])
                    if li[_I_ON, l] == 0:
                        if al >= on_lv:
                            li[_I_ON, l] = 1
                            li[_I_HELD, l] = 0
                    elif al < off_lv and li[_I_HELD, l] >= min_on:
                        li[_I_ON, l] = 0
                    w[_R_THR * _LANES + l] = -math.inf if li[_I_ON, l] == 1 else math.inf
            _lanes_step(w, o, min(_LANES, (n_act + _VECTOR_WIDTH - 1) // _VECTOR_WIDTH * _VECTOR_WIDTH), dt,
                        umax, braking, inv_m, vmin)
            for l in range(n_act):
                w[_R_XB * _LANES + l] = o[0 * _LANES + l]
                w[_R_XR * _LANES + l] = o[1 * _LANES + l]
                w[_R_XP * _LANES + l] = o[2 * _LANES + l]
                w[_R_XF * _LANES + l] = o[3 * _LANES + l]
                w[_R_V * _LANES + l] = o[4 * _LANES + l]
            # Bookkeeping of every lane after its step k -> k + 1 (peak, limit, group, settle, horizon).
            for l in range(n_act):
                k = li[_I_K, l] + 1
                li[_I_K, l] = k
                fin[l] = 1
                lf[_F_LTR, l] = o[_O_LTR * _LANES + l]
                if li[_I_ON, l] == 1:
                    li[_I_HELD, l] += 1
                al = abs(o[_O_LTR * _LANES + l])
                if not (al < math.inf):  # inf or nan: the loop diverged
                    lf[_F_PEAK, l] = math.inf
                    lf[_F_TPEAK, l] = k * dt
                    li[_I_VIOL, l] = 1
                    _finish(l, k, False, dt, w, o, li, lf, out_f, out_i)
                    continue
                if al > lf[_F_PEAK, l]:
                    lf[_F_PEAK, l] = al
                    lf[_F_TPEAK, l] = k * dt
                    if al > limit:
                        li[_I_VIOL, l] = 1
                        if stop:
                            group_failed[li[_I_GROUP, l]] = 1
                            _finish(l, k, False, dt, w, o, li, lf, out_f, out_i)
                            continue
                if k >= li[_I_NEXT, l]:
                    li[_I_NEXT, l] += check_every
                    if stop and group_failed[li[_I_GROUP, l]] != 0:
                        _finish(l, k, True, dt, w, o, li, lf, out_f, out_i)
                        continue
                    if tol >= 0.0 and k >= li[_I_CONST, l]:
                        if _settle(l, w, o, li, lf, chol, xeq, a3, bd3, bu2, cay3, day2, cltr2, thr, umax, braking,
                                   vmin, limit, tol, f, g, cay_v, lyap, rhs, tmp, law, on_lv, off_lv):
                            _finish(l, k, False, dt, w, o, li, lf, out_f, out_i)
                            continue
                if k == n:
                    _finish(l, k, False, dt, w, o, li, lf, out_f, out_i)
                    continue
                fin[l] = 0
            # Refill the lanes whose scenario finished; with no scenario left, the last live lane
            # moves into the gap.
            l = 0
            while l < n_act:
                if fin[l] == 0:
                    l += 1
                    continue
                nxt, ok = _load(l, nxt, n_workers, w, li, lf, packed, delta, k_const, plant, steer, v0, gain, group,
                                group_failed, n, stop, check_every, thr, law, out_f, out_i)
                if ok:
                    fin[l] = 0
                    l += 1
                    continue
                n_act -= 1
                if l < n_act:
                    _move(n_act, l, w, li, lf, chol, xeq)
                    fin[l] = fin[n_act]


_lane_stage = _lane_stage_py
_lanes_step = _lanes_step_py
_solve = _solve_py
_settle_data = _settle_data_py
_load = _load_py
_finish = _finish_py
_move = _move_py
_settle = _settle_py
_worker = _worker_py
_KERNEL = None


def _interp_rows_py(delta, slopes, j, dx, head, rows):
    """rows[r, i] = slopes[r, j[i]] * dx[i] + delta[r, j[i]] for i < head, delta[r, -1] after:
    numpy.interp's arithmetic (``adversary.steering_rows``) in one pass, without the two
    (M, head) temporaries that numpy's fancy indexing makes."""
    last = delta.shape[1] - 1
    for r in range(delta.shape[0]):
        for i in range(head):
            rows[r, i] = slopes[r, j[i]] * dx[i] + delta[r, j[i]]
        held = delta[r, last]
        for i in range(head, rows.shape[1]):
            rows[r, i] = held


_interp_rows = None


def interp_rows(delta: np.ndarray, slopes: np.ndarray, j: np.ndarray, dx: np.ndarray, head: int,
                rows: np.ndarray) -> None:
    """Fill ``rows`` (M, S) from knots ``delta`` (M, N + 1) and their ``slopes`` (M, N): segment
    ``j`` (head,) int64 and offset ``dx`` (head,) of each of the first ``head`` samples, the last
    knot held after (compiled by numba on first use, cached on disk like the kernel)."""
    global _interp_rows
    if _interp_rows is None:
        import numba

        _interp_rows = numba.njit(cache=True, nogil=True)(_interp_rows_py)
    _interp_rows(delta, slopes, j, dx, int(head), rows)


def _kernel():
    """Compile (or load from numba's cache) the kernel on first use."""
    global _KERNEL, _lane_stage, _lanes_step, _solve, _settle_data, _load, _finish, _move, _settle, _worker, prange
    if _KERNEL is None:
        import numba

        prange = numba.prange
        jit = numba.njit(cache=True, nogil=True)
        _lane_stage = numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")(_lane_stage_py)
        _lanes_step = numba.njit(cache=True, nogil=True, error_model="numpy")(_lanes_step_py)
        _solve = jit(_solve_py)
        _settle_data = jit(_settle_data_py)
        _load = jit(_load_py)
        _finish = jit(_finish_py)
        _move = jit(_move_py)
        _settle = jit(_settle_py)
        _worker = jit(_worker_py)
        _KERNEL = numba.njit(cache=True, parallel=True, nogil=True)(_kernel_py)
    return _KERNEL


def _workers(n_scenarios: int) -> int:
    """Workers for a batch: one per numba thread, but each with enough scenarios to fill lanes."""
    import numba

    return max(1, min(numba.get_num_threads(), n_scenarios // _MIN_SCENARIOS_PER_WORKER))


# --------------------------------------------------------------------------- reference
@dataclass(frozen=True)
class Trace:
    """Time histories of one ``trace_reference`` call, (S, n_steps + 1) arrays at t_k = k dt.

    Attributes
    ----------
    t_s : (n_steps + 1,) ndarray
    x : (S, n_steps + 1, 4) ndarray
        [beta (rad), psi_dot (rad/s), phi_dot (rad/s), phi (rad)].
    speed_mps, ay_mps2, u_n, ltr, delta_rad : (S, n_steps + 1) ndarrays
        a_y, u and delta at t_k (u as the law (13) gives it from the state at t_k; for roll_ltr
        with the on/off state decided at t_k, the one in force over the step that starts there).
    """

    t_s: np.ndarray
    x: np.ndarray
    speed_mps: np.ndarray
    ay_mps2: np.ndarray
    u_n: np.ndarray
    ltr: np.ndarray
    delta_rad: np.ndarray


class _NumpyLoop:
    """The right-hand side of the loop, batched over scenarios with numpy."""

    def __init__(self, plants: PlantTable, plant, gain, settings: LoopSettings):
        self.a = plants.a[plant]  # (S, 3, 4, 4)
        self.bd = plants.b_delta[plant]
        self.bu = plants.b_u[plant]
        self.cay = plants.c_ay[plant]
        self.day = plants.d_ay[plant]
        self.cl = plants.c_ltr[plant]
        self.k = gain
        self.thr = settings.activation_threshold_mps2
        self.umax = settings.max_brake_force_n
        self.braking = settings.speed_dynamics == "braking"
        self.inv_m = 1.0 / plants.mass_kg
        # roll_ltr: the law's on/off state of the current step, (S,) bool; None for accel_threshold.
        self.gate = None if settings.activation_law == "accel_threshold" else np.zeros(len(gain), dtype=bool)

    def ay_u(self, x, v, d, gate=None):
        vv = np.maximum(v, MIN_SPEED_MPS)
        phi = np.stack([vv, np.ones_like(vv), 1.0 / vv, 1.0 / vv**2], axis=1)  # (S, 4)
        c = np.einsum("sb,sbj->sj", phi, self.cay)
        ay = np.einsum("sj,sj->s", c, x) + np.einsum("sb,sb->s", phi, self.day) * d
        if self.gate is None:
            on = np.abs(ay) > self.thr
        else:
            on = self.gate if gate is None else gate
        u = np.where(on, self.k * ay, 0.0)
        return ay, np.clip(u, -self.umax, self.umax)

    def __call__(self, x, v, d):
        vv = np.maximum(v, MIN_SPEED_MPS)
        phi = np.stack([np.ones_like(vv), 1.0 / vv, 1.0 / vv**2], axis=1)  # (S, 3)
        a = np.einsum("sb,sbij->sij", phi, self.a)
        bd = np.einsum("sb,sbi->si", phi, self.bd)
        _, u = self.ay_u(x, v, d)
        dx = np.einsum("sij,sj->si", a, x) + bd * d[:, None] + self.bu * u[:, None]
        dv = np.where(self.braking & (v > MIN_SPEED_MPS), -np.abs(u) * self.inv_m, 0.0)
        return dx, dv


def roll_ltr_decision(on: np.ndarray, held: np.ndarray, ltr: np.ndarray, *, on_level: float, off_level: float,
                      min_on: int) -> tuple[np.ndarray, np.ndarray]:
    """One decision of the roll_ltr activation law, batched: (on, held) before the sample and the
    sample's LTR estimate -> (on, held) in force for the sample. Off -> on when |LTR| >= on_level
    (held restarts at 0); on -> off when |LTR| < off_level and held >= min_on. ``held`` counts the
    samples the law has been on before this one; the caller adds 1 after every sample it is on."""
    al = np.abs(ltr)
    turn_on = ~on & (al >= on_level)
    turn_off = on & (al < off_level) & (held >= min_on)
    return (on | turn_on) & ~turn_off, np.where(turn_on, 0, held)


def _reference_run(plants, inputs, batch, settings, stop_at_violation, record):
    plant, steer, v0, gain, group = _check(plants, inputs, batch, settings)
    s, n, dt = batch.size, inputs.n_steps, inputs.time_step_s
    f = _NumpyLoop(plants, plant, gain, settings)
    held = np.zeros(s, dtype=np.int64)
    min_on = settings.min_on_steps(dt)
    ltr_now = np.zeros(s)
    gates = [] if record and f.gate is not None else None
    delta = inputs.road_wheel_rad[steer]  # (S, 2n + 1)
    x = np.zeros((s, 4))
    v = v0.copy()
    peak = np.zeros(s)
    t_peak = np.zeros(s)
    violated = np.zeros(s, dtype=bool)
    aborted = np.zeros(s, dtype=bool)
    running = np.ones(s, dtype=bool)
    k_stop = np.full(s, n)
    ltr_end = np.zeros(s)
    check_every = max(1, int(round(_SETTLE_CHECK_INTERVAL_S / dt)))
    hist = [] if record else None
    if record:
        hist.append((x.copy(), v.copy()))
    for k in range(n):
        d0, dh, d1 = delta[:, 2 * k], delta[:, 2 * k + 1], delta[:, 2 * k + 2]
        if f.gate is not None:
            f.gate, held = roll_ltr_decision(f.gate, held, ltr_now, on_level=settings.ltr_on_level,
                                             off_level=settings.ltr_off_level, min_on=min_on)
            if record:
                gates.append(f.gate.copy())
        k1x, k1v = f(x, v, d0)
        k2x, k2v = f(x + 0.5 * dt * k1x, v + 0.5 * dt * k1v, dh)
        k3x, k3v = f(x + 0.5 * dt * k2x, v + 0.5 * dt * k2v, dh)
        k4x, k4v = f(x + dt * k3x, v + dt * k3v, d1)
        xn = x + dt / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
        vn = np.maximum(v + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v), MIN_SPEED_MPS)
        x = np.where(running[:, None], xn, x)
        v = np.where(running, vn, v)
        ltr = np.einsum("sj,sj->s", f.cl, x)
        if f.gate is not None:
            held = np.where(running & f.gate, held + 1, held)
            ltr_now = np.where(running, ltr, ltr_now)
        al = np.where(np.isfinite(ltr), np.abs(ltr), np.inf)
        higher = running & (al > peak)
        peak = np.where(higher, al, peak)
        t_peak = np.where(higher, (k + 1) * dt, t_peak)
        ltr_end = np.where(running, ltr, ltr_end)
        newly = running & (peak > settings.ltr_limit)
        violated |= newly
        diverged = running & ~np.isfinite(ltr)
        stop_now = diverged | (newly if stop_at_violation else False)
        if stop_at_violation:
            failed_groups = np.unique(group[violated])
            if (k + 1) % check_every == 0:
                others = running & ~stop_now & np.isin(group, failed_groups)
                aborted |= others
                stop_now = stop_now | others
        k_stop = np.where(stop_now, k + 1, k_stop)
        running &= ~stop_now
        if record:
            hist.append((x.copy(), v.copy()))
        if not running.any():
            break
    res = SimResult(peak_ltr=peak, t_peak_s=t_peak, violated=violated, aborted=aborted,
                    t_stop_s=k_stop * dt, speed_end_mps=v, ltr_end=ltr_end)
    if record and f.gate is not None:
        # The decision at the last recorded instant (no step follows it), for its u.
        gates.append(roll_ltr_decision(f.gate, held, ltr_now, on_level=settings.ltr_on_level,
                                       off_level=settings.ltr_off_level, min_on=min_on)[0])
    return res, (f, delta, hist, gates)


def simulate_reference(plants: PlantTable, inputs: SteeringInputs, batch: Batch, *,
                       settings: LoopSettings, stop_at_violation: bool) -> SimResult:
    """Plain numpy version of ``simulate_batch``: the same RK4 steps, stages, switching,
    saturation, speed law and violation stop, batched over scenarios, without the settle exit
    (every scenario that holds runs to the horizon). Slow: for tests and benchmarks."""
    return _reference_run(plants, inputs, batch, settings, stop_at_violation, record=False)[0]


def trace_reference(plants: PlantTable, inputs: SteeringInputs, batch: Batch, *,
                    settings: LoopSettings) -> Trace:
    """Full-horizon time histories of the scenarios of ``batch`` (numpy RK4 as
    ``simulate_reference``, never stopping early): for plots and tests."""
    _, (f, delta, hist, gates) = _reference_run(plants, inputs, batch, settings, False, record=True)
    n_rec = len(hist)
    x = np.stack([h[0] for h in hist], axis=1)  # (S, n_rec, 4)
    v = np.stack([h[1] for h in hist], axis=1)
    d = delta[:, 0 : 2 * n_rec : 2]
    ay = np.empty_like(v)
    u = np.empty_like(v)
    for k in range(n_rec):
        ay[:, k], u[:, k] = f.ay_u(x[:, k], v[:, k], d[:, k], None if gates is None else gates[k])
    ltr = np.einsum("sj,skj->sk", f.cl, x)
    return Trace(t_s=np.arange(n_rec) * inputs.time_step_s, x=x, speed_mps=v, ay_mps2=ay, u_n=u, ltr=ltr,
                 delta_rad=d)

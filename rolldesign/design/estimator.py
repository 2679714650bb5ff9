"""The MMST estimator bank (stage 3): one discretized roll-plane model per grid point, the
multiple-model switching cost (9) and the switching rule (10), as firmware runs them.

Discretization (documented in the header): each roll-plane model (paper eq. (7)) is
zero-order-hold discretized at the firmware sample time Ts,

    x_{n+1} = Ad x_n + Bd a_y[n],   [Ad Bd; 0 1] = expm([A B; 0 0] Ts),   phi_model[n] = x_n[0],

which is exact when a_y is held over each sample (it is: the sensor is sampled).

Cost (9) in discrete time, per model i, with e = phi_measured - phi_model (8):

    I_i[n] = exp(-lambda Ts) I_i[n-1] + Ts |e_i[n]|^p        (rectangle rule for the integral)
    J_i[n] = alpha |e_i[n]|^p + beta I_i[n]

p (``estimator.error_norm_power``) is 1 or 2: the OCR of (9) does not show whether the norm is
squared. Switching (10): sigma[n] = argmin_i J_i[n], refined by three spec keys the paper leaves
open: costs within ``tie_tolerance`` of the minimum tie and the lowest index wins; the candidate
replaces the current model only if J_cand < J_current - ``hysteresis`` and the current model has
been held at least ``min_dwell_time_s``.

Two additions make the firmware's loop safe for an unbounded drive (issue 13); the runtime
(runtime/rolldesign_runtime.c, ``rd_step``) does the same, operation for operation:

Plausibility gate. A sample with |a_y| > ``max_abs_ay_mps2`` or |phi| > ``max_abs_roll_rad``
(``estimator.plausible``), or not finite, is rejected before anything is computed: the model
states, costs, selection and dwell counter stay as they were, the sample is counted
(``BankRunner.rejected``) and its status is ``SampleStatus.IMPLAUSIBLE`` (finite, out of range)
or ``SampleStatus.NON_FINITE``. The comparisons are ``|v| <= bound`` in the run's precision, so
NaN fails them too.

Renormalisation. Every accepted sample first subtracts from each accumulated cost the smallest
one of the previous sample (``m``, 0 at the start), then updates it::

    I_i <- DECAY (I_i - m) + Ts |e_i|^p,   J_i = ALPHA |e_i|^p + BETA I_i,   m <- min_j I_j

so the costs stay near the best model's (every I_i >= 0, the best one about one increment).
In exact arithmetic this changes no decision. Let I~ be the costs of (9) without the shift. By
induction I_i[n] = I~_i[n] - C[n] for every i with one common C[n]: C[0] = 0, and
DECAY (I~_i[n-1] - C[n-1] - m[n-1]) + Ts E_i[n] = I~_i[n] - DECAY (C[n-1] + m[n-1]), so
C[n] = DECAY (C[n-1] + m[n-1]), the same for every model. Hence J_i[n] = J~_i[n] - BETA C[n] with
a common offset, and switching (10) only compares costs with each other: ``J_i <= min_j J_j +
tie_tolerance`` and ``J_cand < J_cur - hysteresis`` compare differences J_a - J_b with constants,
and a common shift changes no difference (nor the argmin). The selected sequence is therefore
the one of the paper's cost (9); tests/test_runtime_safety.py checks it in exact rational
arithmetic. In floating point the renormalised costs are the better ones: the costs that decide
(those near the minimum) stay near 0, where the increments Ts |e|^p are resolved at every step,
instead of growing with the drive until an increment is below half an ulp of the cost (float32
at 1 kHz with 0.2 deg of roll noise and lambda = 0: after 5-7 h).

Bounds: with forgetting (DECAY < 1) every I_i <= Ts E_max / (1 - DECAY); with DECAY = 1 (the
paper's lambda = 0) I_i is the evidence accumulated against model i relative to the best one,
which grows by at most Ts E_max per sample. E_max is finite because the gate bounds the inputs
and the models are stable: costs stay finite (float32 at 1 kHz would need more than 1e29 years to
overflow them with the bundled specs' banks), and the decisions keep resolving increments.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from rolldesign.errors import DesignError
from rolldesign.spec.grid import GridPoint, worst_case_index
from rolldesign.model.vehicle import VehicleParams, roll_plane
from rolldesign.spec.schema import Spec, plausible_roll_rad


@dataclass(frozen=True)
class BankModel:
    """One identification model. a_c (2, 2) 1/s, b_c (2, 1); ad (2, 2), bd (2, 1) per sample."""

    point: GridPoint
    a_c: np.ndarray
    b_c: np.ndarray
    ad: np.ndarray
    bd: np.ndarray


@dataclass(frozen=True)
class EstimatorBank:
    """The bank and the constants firmware needs to run (9) and (10)."""

    models: tuple[BankModel, ...]
    sample_time_s: float
    alpha: float
    beta: float
    forgetting_factor_per_s: float
    decay_per_sample: float  # exp(-lambda Ts)
    error_norm_power: int
    initial_index: int
    tie_tolerance: float
    hysteresis: float
    min_dwell_samples: int
    # The plausibility gate (estimator.plausible): bounds of |a_y| (m/s^2) and |phi| (rad). A bank
    # built by hand without them gates only non-finite samples.
    max_abs_ay_mps2: float = math.inf
    max_abs_roll_rad: float = math.inf


def zoh(a: np.ndarray, b: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization via the block matrix exponential.

    a : (n, n), b : (n, m), ts in s. Returns ad (n, n), bd (n, m).
    """
    n, m = b.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = a
    blk[:n, n:] = b
    e = scipy.linalg.expm(blk * ts)
    return e[:n, :n].copy(), e[:n, n:].copy()


def synthesize_bank(spec: Spec, veh: VehicleParams, points: tuple[GridPoint, ...]) -> EstimatorBank:
    """Build the estimator bank for every grid point (paper eq. (7)), discretized at
    ``estimator.sample_time_s``. Raises DesignError if a discrete model is unstable (cannot
    happen for k > m g h and c > 0, which validation guarantees; checked, not trusted)."""
    est = spec.estimator
    ts = est.sample_time_s
    models = []
    for pt in points:
        a, b = roll_plane(veh, pt.params)
        ad, bd = zoh(a, b, ts)
        if not (np.all(np.isfinite(ad)) and np.all(np.isfinite(bd))):
            raise DesignError("estimator", f"grid point {pt.label}: non-finite discretized model")
        rho = float(np.max(np.abs(np.linalg.eigvals(ad))))
        if rho > 1.0 + 1e-12:
            raise DesignError(
                "estimator",
                f"grid point {pt.label}: discretized roll-plane model is unstable "
                f"(spectral radius {rho:.6g} > 1); check roll stiffness and damping",
            )
        models.append(BankModel(point=pt, a_c=a, b_c=b, ad=ad, bd=bd))
    if est.initial_model.policy == "worst_case":
        init = worst_case_index(spec)
    else:
        init = int(est.initial_model.index)  # validated: < bank size
    return EstimatorBank(
        models=tuple(models),
        sample_time_s=ts,
        alpha=est.alpha,
        beta=est.beta,
        forgetting_factor_per_s=est.forgetting_factor_per_s,
        decay_per_sample=math.exp(-est.forgetting_factor_per_s * ts),
        error_norm_power=est.error_norm_power,
        initial_index=init,
        tie_tolerance=est.tie_tolerance,
        hysteresis=est.hysteresis,
        # A dwell of 0 s means "may switch every sample"; 1e-9 absorbs Ts-rounding (0.3/0.1).
        min_dwell_samples=max(0, math.ceil(est.min_dwell_time_s / ts - 1e-9)),
        max_abs_ay_mps2=est.plausible.max_abs_ay_mps2,
        max_abs_roll_rad=plausible_roll_rad(spec),
    )


# --------------------------------------------------------------------------- running the bank
@dataclass(frozen=True)
class EstimatorTrace:
    """The bank run over a record. Shapes: n samples, M models.

    selected (n,) int: the model in force at sample n (after the switching decision of sample n);
    phi_model (n, M), cost_j (n, M), cost_i (n, M) (renormalised, module docstring); status (n,)
    int: ``SampleStatus`` of each sample (a rejected sample repeats the state before it).
    """

    selected: np.ndarray
    phi_model: np.ndarray
    cost_j: np.ndarray
    cost_i: np.ndarray
    status: np.ndarray


class SampleStatus(enum.IntEnum):
    """What the plausibility gate made of a sample; the values are the runtime's ``rd_status``
    codes (``RD_OK``, ``RD_ERR_INPUT``, ``RD_ERR_IMPLAUSIBLE``)."""

    OK = 0
    NON_FINITE = 5  # a_y or phi is NaN or infinite
    IMPLAUSIBLE = 7  # finite, but |a_y| or |phi| is above its plausible bound


def plausibility(bank: EstimatorBank, a_y, phi, *, dtype=np.float64) -> SampleStatus:
    """The gate of ``rd_step`` on one sample, in ``dtype`` (the firmware compares the sample as it
    reads it, ``|v| <= bound`` with the bound rounded to the header's type, so NaN fails)."""
    ay, ph = dtype(a_y), dtype(phi)
    if abs(ay) <= dtype(bank.max_abs_ay_mps2) and abs(ph) <= dtype(bank.max_abs_roll_rad):
        return SampleStatus.OK
    if np.isfinite(ay) and np.isfinite(ph):
        return SampleStatus.IMPLAUSIBLE
    return SampleStatus.NON_FINITE


def switch_decision(j: np.ndarray, current: int, held_samples: int, bank: EstimatorBank) -> int:
    """Switching rule (10) with tie tolerance, hysteresis and minimum dwell. ``j`` (M,) costs."""
    # Thresholds in the costs' own precision: firmware adds the header's (rounded) float tie
    # tolerance to a float minimum; a float64 sum rounded afterwards could differ in the last bit.
    real = j.dtype.type
    jmin = real(np.min(j))
    # Lowest index among the costs tied with the minimum.
    cand = int(np.flatnonzero(j <= jmin + real(bank.tie_tolerance))[0])
    if cand == current:
        return current
    if held_samples < bank.min_dwell_samples:
        return current
    if not (j[cand] < j[current] - real(bank.hysteresis)):
        return current
    return cand


class BankRunner:
    """The bank stepped one sample at a time: what firmware does, and what a closed-loop
    simulation with the estimator in the loop needs. (Mutable by design: it *is* the firmware's
    state; ``run_bank`` wraps it for whole records.)

    ``dtype=np.float32`` emulates a float firmware build (same operation order as the C runtime).
    ``status`` is the ``SampleStatus`` of the last sample, ``rejected`` the number of samples the
    plausibility gate rejected (the runtime's ``rd_state.rejected``).
    """

    def __init__(self, bank: EstimatorBank, *, dtype=np.float64):
        self.bank = bank
        self.dtype = dtype
        self._ad = np.array([bm.ad for bm in bank.models], dtype=dtype)  # (M, 2, 2)
        self._bd = np.array([bm.bd[:, 0] for bm in bank.models], dtype=dtype)  # (M, 2)
        self._decay, self._ts = dtype(bank.decay_per_sample), dtype(bank.sample_time_s)
        self._alpha, self._beta = dtype(bank.alpha), dtype(bank.beta)
        m = len(bank.models)
        self.x = np.zeros((m, 2), dtype=dtype)
        self.cost_i = np.zeros(m, dtype=dtype)
        self.cost_j = np.zeros(m, dtype=dtype)
        self.cost_min = dtype(0.0)  # min of cost_i: the next sample's shift (rd_state.cost_min)
        self.selected = bank.initial_index
        self.held = 0
        self.status = SampleStatus.OK
        self.rejected = 0

    def step(self, a_y: float, phi_measured: float) -> int:
        """One sample: the plausibility gate, error (8) against the predicted model outputs, costs
        (9) with the previous minimum subtracted, switching (10), then advance every model with
        this sample's a_y. Returns the selected model index (a rejected sample changes nothing but
        ``status`` and ``rejected``)."""
        dt = self.dtype
        with np.errstate(over="ignore", invalid="ignore"):  # a sample beyond the type's range reads as inf
            self.status = plausibility(self.bank, a_y, phi_measured, dtype=dt)
        if self.status != SampleStatus.OK:
            self.rejected += 1
            return self.selected
        e = dt(phi_measured) - self.x[:, 0]
        ep = np.abs(e) if self.bank.error_norm_power == 1 else e * e
        # renormalised: the previous minimum is subtracted first (the decisions compare costs only)
        self.cost_i = self._decay * (self.cost_i - self.cost_min) + self._ts * ep
        self.cost_j = self._alpha * ep + self._beta * self.cost_i
        self.cost_min = self.cost_i.min()
        new = switch_decision(self.cost_j, self.selected, self.held, self.bank)
        self.held = 0 if new != self.selected else self.held + 1
        self.selected = new
        ad, x = self._ad, self.x
        ay = dt(a_y)
        # Written out (not einsum) so float32 rounding follows the C runtime's order.
        x0 = ad[:, 0, 0] * x[:, 0] + ad[:, 0, 1] * x[:, 1] + self._bd[:, 0] * ay
        x1 = ad[:, 1, 0] * x[:, 0] + ad[:, 1, 1] * x[:, 1] + self._bd[:, 1] * ay
        self.x = np.stack([x0, x1], axis=1)
        return new


def run_bank(bank: EstimatorBank, a_y: np.ndarray, phi_measured: np.ndarray, *, dtype=np.float64) -> EstimatorTrace:
    """Run the bank on sampled measurements (reference implementation of what firmware runs).

    a_y (n,) m/s^2 and phi_measured (n,) rad sampled at ``bank.sample_time_s``. At sample n the
    error uses the model state predicted from samples < n (zero initial state, paper: straight
    driving), then the costs and the switch are updated, then the models advance with a_y[n]. A
    sample the plausibility gate rejects leaves everything as it was (``status`` says why).
    """
    a_y = np.asarray(a_y, dtype=np.float64)
    phi_measured = np.asarray(phi_measured, dtype=np.float64)
    n, m = a_y.shape[0], len(bank.models)
    runner = BankRunner(bank, dtype=dtype)
    sel = np.empty(n, dtype=np.int64)
    out_phi = np.empty((n, m), dtype=dtype)
    out_j = np.empty((n, m), dtype=dtype)
    out_i = np.empty((n, m), dtype=dtype)
    status = np.empty(n, dtype=np.int64)
    for s in range(n):
        out_phi[s] = runner.x[:, 0]
        sel[s] = runner.step(a_y[s], phi_measured[s])
        out_j[s], out_i[s] = runner.cost_j, runner.cost_i
        status[s] = runner.status
    return EstimatorTrace(selected=sel, phi_model=out_phi, cost_j=out_j, cost_i=out_i, status=status)

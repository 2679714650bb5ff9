"""Controller kinds for ``closedloop.simulate`` (the stage behind ``rolldesign simulate``): none,
the fixed robust gain, the adaptive MMST controller with the estimator bank in the loop, and the
sliding-mode law, each sampled as firmware samples it.

Every controller here is a *sampled* controller: at the estimator's sample instants
``t_n = n Ts`` (``estimator.sample_time_s``) it reads the sensors, steps the estimator bank
(``estimator.BankRunner``, exactly the firmware's order: error (8), costs (9), switching (10),
then the models advance with this sample's a_y), computes the brake force, and holds it until
the next sample. ``closedloop.simulate`` calls the controller once per integration step; the
step must divide Ts (``simulate.integration_step`` chooses it), so the controller acts on every
``Ts / dt``-th call and repeats its held output in between.

Sensors (firmware's inputs): the lateral acceleration a_y and the roll angle phi, each
``true + bias + std * N(0, 1)``, the noise drawn from ``numpy.random.default_rng(seed)`` once per
sample (a_y first, then phi): the same seed gives the same noise for every controller, so runs
are comparable and reproducible. Speed and, for the sliding-mode law, the state are taken
noise-free (an ideal speed sensor and state observer: the law of the LMI paper is full-state
feedback, and the paper's estimator inputs are a_y and phi only).

The laws, with a_m the measured a_y and sigma the estimator's selected model:

- ``none``: u = 0 (the estimator still runs, as an observer: its estimate is logged).
- ``robust``: u = K_max a_m while |a_m| > a_thr, else 0: K_max the largest gain of the table
  (the worst-case grid point's, MMST paper section 4: "the fixed gain K_h=0.85 assuming the
  worst case CG height"). The estimator runs as an observer.
- ``adaptive``: u = K_sigma a_m while |a_m| > a_thr (MMST paper eq. (11), (13), Fig. 3).

Faults, as firmware handles them (``rd_step``): a sample the estimator's plausibility gate rejects
(``estimator.plausible``: |a_y| or |phi| out of range, or not finite) leaves the bank and the
roll_ltr law as they were and commands u = 0 for that sample, whatever the controller. The
proportional laws' command is clipped to ``controller.max_brake_force_n`` as the runtime clips it
(``closedloop.simulate`` saturates the actuator again, which then changes nothing).

With ``controller.activation.law: roll_ltr`` the robust and adaptive laws are on while the
``RollLtrActivation`` state is on instead of while |a_m| > a_thr (docs/firmware.md). Its input is
the LTR estimated from the roll state, eq. (6) with the model's k and c:
``LTR_hat = -2 (c_j phi_dot_j + k_j phi_m) / (m g T)``, phi_m the measured roll angle and
phi_dot_j the roll rate of bank model j predicted from the samples before this one (its state
``x_j[1]`` before this sample's advance, the estimate at the same instant as phi_m); j = sigma
for ``adaptive``, the worst-case grid point of the fixed gain for ``robust``. No sensor beyond a_y
and phi is needed.
- ``sliding``: the sliding-mode law (``slidingmode.surface_at`` / ``sliding_mode_command``) of
  the scheduled or robust table at the measured speed, for the estimator's selected model or a
  fixed model (the worst case); always active (the LMI paper's law has no threshold).

Gains carry the physical sign (u > 0 brakes the right wheels, K >= 0; ``docs/architecture.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rolldesign.errors import SpecError
from rolldesign.design.estimator import BankRunner, SampleStatus
from rolldesign.spec.grid import GridPoint, grid_axes, worst_case_index
from rolldesign.model.vehicle import RollParams

KINDS = ("none", "robust", "adaptive", "sliding")
ControllerKind = Literal["none", "robust", "adaptive", "sliding"]


@dataclass(frozen=True)
class Sensors:
    """Measurement model of the estimator's inputs (seeded, reproducible).

    Attributes
    ----------
    noise_std_ay_mps2 : float
        Standard deviation of white noise on a_y per sample, m/s^2.
    noise_std_phi_rad : float
        Standard deviation of white noise on the roll angle per sample, rad.
    bias_ay_mps2, bias_phi_rad : float
        Constant sensor offsets, m/s^2 and rad.
    seed : int
        Seed of ``numpy.random.default_rng``.
    """

    noise_std_ay_mps2: float = 0.0
    noise_std_phi_rad: float = 0.0
    bias_ay_mps2: float = 0.0
    bias_phi_rad: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for name in ("noise_std_ay_mps2", "noise_std_phi_rad", "bias_ay_mps2", "bias_phi_rad"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise SpecError(f"sensor {name} must be finite, got {v}")
        if self.noise_std_ay_mps2 < 0 or self.noise_std_phi_rad < 0:
            raise SpecError("sensor noise standard deviations must be >= 0")

    @property
    def noisy(self) -> bool:
        return self.noise_std_ay_mps2 > 0 or self.noise_std_phi_rad > 0


@dataclass(frozen=True)
class ControllerChoice:
    """Which controller to run, and for ``sliding`` which table and which model.

    Attributes
    ----------
    kind : ``"none" | "robust" | "adaptive" | "sliding"``
    sliding_table : ``"scheduled" | "robust"``
        ``sliding`` only: the table of ``SlidingModeDesign`` (one P per model and speed, or one
        common P).
    sliding_model : ``"estimated" | "worst_case"``
        ``sliding`` only: the estimator's selected model, or the worst-case grid point fixed.
    """

    kind: ControllerKind
    sliding_table: Literal["scheduled", "robust"] = "scheduled"
    sliding_model: Literal["estimated", "worst_case"] = "estimated"

    def __post_init__(self):
        if self.kind not in KINDS:
            raise SpecError(f"unknown controller {self.kind!r}; choose from {', '.join(KINDS)}")
        if self.sliding_table not in ("scheduled", "robust"):
            raise SpecError(f"unknown sliding-mode table {self.sliding_table!r}; choose scheduled or robust")
        if self.sliding_model not in ("estimated", "worst_case"):
            raise SpecError(f"unknown sliding-mode model {self.sliding_model!r}; choose estimated or worst_case")

    @property
    def label(self) -> str:
        """Name used in tables, the CSV and plot legends (``sliding`` variants spelled out)."""
        if self.kind != "sliding" or (self.sliding_table, self.sliding_model) == ("scheduled", "estimated"):
            return self.kind
        parts = ["sliding"]
        if self.sliding_table != "scheduled":
            parts.append("robust-P")
        if self.sliding_model != "estimated":
            parts.append("fixed")
        return "-".join(parts)

    @property
    def uses_estimate(self) -> bool:
        """The estimator's choice changes u (not only logged)."""
        return self.kind == "adaptive" or (self.kind == "sliding" and self.sliding_model == "estimated")


def robust_gain(gains) -> tuple[float, int]:
    """The fixed robust gain: the largest gain of the table (physical sign, N per m/s^2) and its
    grid index. For a table increasing in h this is the worst-case (highest CG) point's gain."""
    gs = [e.gain for e in gains.entries]
    i = int(np.argmax(gs))
    return float(gs[i]), int(gains.entries[i].point.index)


def nearest_grid_index(spec, truth: RollParams) -> int:
    """The grid point nearest to ``truth`` on every axis (h, k, c separately; a tie goes to the
    lower value): the "right" model for a true vehicle on or off the grid."""
    hs, ks, cs = grid_axes(spec)

    def near(axis, v):
        return int(np.argmin([abs(a - v) for a in axis]))  # argmin returns the first of a tie

    return (near(hs, truth.h) * len(ks) + near(ks, truth.k)) * len(cs) + near(cs, truth.c)


def clip_brake_force(u, limit):
    """The actuator limit as the runtime and the design's simulation apply it (``rd_step``,
    ``kernel.py``): ``limit`` if u > limit, ``-limit`` if u < -limit, else u (no arithmetic: the
    result is one of the three, in their type)."""
    return limit if u > limit else (-limit if u < -limit else u)


def ltr_weight_n(veh) -> float:
    """m g T (N m), the denominator of eq. (6), as the header's ``LTR_MGT_N`` holds it (float64
    product in this order, rounded once to the header's scalar)."""
    return float(veh.m * veh.g * veh.t)


class RollLtrActivation:
    """The roll_ltr activation law sampled as firmware samples it (mutable: the firmware state).

    Per sample, in this order (the C runtime's ``rd_step``, one rounding per operation in
    ``dtype``)::

        ltr = (-2 (c[j] phi_dot + k[j] phi)) / MGT                       eq. (6)
        off and |ltr| >= on_level                        -> on, held = 0
        on and |ltr| < off_level and held >= min_on       -> off
        if on: held += 1

    so the law stays on for at least ``min_on`` samples. ``step`` returns (on, ltr).

    Parameters
    ----------
    k, c : (M,) arrays
        Roll stiffness (N m/rad) and damping (N m s/rad) of every bank model.
    mgt : float
        m g T, N m.
    on_level, off_level : float
    min_on : int
        Samples (``RollLtrActivation.min_on_samples`` of the spec at ``estimator.sample_time_s``).
    dtype : numpy float type
        ``np.float32`` emulates a float firmware build.
    """

    def __init__(self, *, k, c, mgt: float, on_level: float, off_level: float, min_on: int, dtype=np.float64):
        self.dtype = dtype
        self._k = np.asarray(k, dtype=dtype)
        self._c = np.asarray(c, dtype=dtype)
        self._mgt = dtype(mgt)
        self._on, self._off = dtype(on_level), dtype(off_level)
        self._two = dtype(2.0)
        self.min_on = int(min_on)
        self.on = False
        self.held = 0

    def estimate(self, model: int, phi: float, phi_dot: float):
        """LTR_hat of eq. (6) for bank model ``model`` (dimensionless, in ``dtype``)."""
        d = self.dtype
        return (-(self._two * (self._c[model] * d(phi_dot) + self._k[model] * d(phi)))) / self._mgt

    def step(self, model: int, phi: float, phi_dot: float):
        ltr = self.estimate(model, phi, phi_dot)
        al = abs(ltr)
        if not self.on:
            if al >= self._on:
                self.on, self.held = True, 0
        elif al < self._off and self.held >= self.min_on:
            self.on = False
        if self.on:
            self.held += 1
        return self.on, ltr


class SampledController:
    """One controller of ``ControllerChoice`` with its sensors and estimator, as a
    ``closedloop.Controller``; it logs what it saw and chose at every call (mutable by design,
    like ``BankRunner``: it is the firmware's state).

    Parameters
    ----------
    choice : ControllerChoice
    design : design.Design
        Its ``bank``, ``gains`` (for ``robust``/``adaptive``) and ``sliding`` (for ``sliding``).
    sensors : Sensors
    steps_per_sample : int
        ``Ts / dt``: the controller samples on every this-many-th call (the first call samples).

    Logs (one entry per call, aligned with ``ClosedLoopResult.t``): ``ay_measured`` m/s^2,
    ``phi_measured`` rad (of the sample in force), ``selected`` model index, ``cost_j`` (M,).
    """

    def __init__(self, choice: ControllerChoice, design, sensors: Sensors, *, steps_per_sample: int):
        if steps_per_sample < 1:
            raise ValueError(f"steps_per_sample must be >= 1, got {steps_per_sample}")
        spec = design.spec
        self.choice = choice
        self.sensors = sensors
        self.steps_per_sample = int(steps_per_sample)
        self.threshold = float(spec.controller.activation_threshold_mps2)
        self.runner = BankRunner(design.bank)
        act = spec.controller.activation
        self.activation = None  # the roll_ltr law's state; None: the threshold law (13)
        if act.law == "roll_ltr":
            pts = [m.point.params for m in design.bank.models]
            self.activation = RollLtrActivation(
                k=[p.k for p in pts], c=[p.c for p in pts], mgt=ltr_weight_n(design.vehicle),
                on_level=act.on_level, off_level=act.off_level,
                min_on=act.min_on_samples(design.bank.sample_time_s))
        self.ltr_estimate: list[float] = []  # roll_ltr: LTR_hat of the sample in force (else nan)
        self._ltr_hat = math.nan
        self.rng = np.random.default_rng(sensors.seed)
        if choice.kind in ("robust", "adaptive") and design.gains is None:
            raise SpecError(f"the {choice.kind} controller needs the gain table: the spec has no `design` section")
        if choice.kind == "sliding":
            if design.sliding is None:
                raise SpecError("the sliding controller needs the sliding-mode design: set sliding_mode.enabled: true")
            if choice.sliding_table == "robust" and design.sliding.robust is None:
                raise SpecError("the robust sliding-mode table is not designed: set sliding_mode.robust: true")
        self._gains = np.array([e.gain for e in design.gains.entries]) if design.gains is not None else None
        self._robust_gain = robust_gain(design.gains)[0] if design.gains is not None else 0.0
        self._sliding = design.sliding
        self._table = None
        if choice.kind == "sliding":
            self._table = design.sliding.scheduled if choice.sliding_table == "scheduled" else design.sliding.robust
        lim = spec.controller.max_brake_force_n
        self._limit = math.inf if lim is None else float(lim)  # controller.max_brake_force_n, as the runtime clips
        self._fixed_index = worst_case_index(spec)
        self._robust_index = robust_gain(design.gains)[1] if design.gains is not None else self._fixed_index
        self._calls = 0
        self._u = 0.0
        self._ay_m = 0.0
        self._phi_m = 0.0
        self.ay_measured: list[float] = []
        self.phi_measured: list[float] = []
        self.selected: list[int] = []
        self.cost_j: list[np.ndarray] = []

    def _measure(self, a_y: float, phi: float) -> tuple[float, float]:
        s = self.sensors
        n_ay, n_phi = (self.rng.standard_normal(2) if s.noisy else (0.0, 0.0))
        return (a_y + s.bias_ay_mps2 + s.noise_std_ay_mps2 * float(n_ay),
                phi + s.bias_phi_rad + s.noise_std_phi_rad * float(n_phi))

    def _law(self, x: np.ndarray, v: float, a_m: float, sel: int, phi_dot_prior: np.ndarray) -> float:
        kind = self.choice.kind
        if self.activation is not None and kind in ("robust", "adaptive", "none"):
            # roll_ltr runs for `none` too (as an observer: its estimate is logged).
            j = sel if kind != "robust" else self._robust_index
            on, self._ltr_hat = self.activation.step(j, self._phi_m, float(phi_dot_prior[j]))
            if kind == "none" or not on:
                return 0.0
            k = self._robust_gain if kind == "robust" else float(self._gains[sel])
            return clip_brake_force(k * a_m, self._limit)
        if kind == "none":
            return 0.0
        if kind in ("robust", "adaptive"):
            if not abs(a_m) > self.threshold:  # eq. (13): off while |a_y| <= threshold
                return 0.0
            k = self._robust_gain if kind == "robust" else float(self._gains[sel])
            return clip_brake_force(k * a_m, self._limit)
        from rolldesign.design.slidingmode import sliding_mode_command, surface_at

        idx = sel if self.choice.sliding_model == "estimated" else self._fixed_index
        c = surface_at(self._sliding, self._table, idx, v)
        return self._sliding.brake_force_per_input * sliding_mode_command(self._sliding, c, x)

    def __call__(self, t: float, x: np.ndarray, v: float, a_y: float) -> float:
        if self._calls % self.steps_per_sample == 0:
            self._ay_m, self._phi_m = self._measure(a_y, float(x[3]))
            phi_dot_prior = self.runner.x[:, 1].copy()  # x_j[1] predicted from the samples before this one
            sel = self.runner.step(self._ay_m, self._phi_m)
            if self.runner.status == SampleStatus.OK:
                self._u = self._law(x, v, self._ay_m, sel, phi_dot_prior)
            else:  # rejected by the plausibility gate: no update, no braking (rd_step)
                self._u, self._ltr_hat = 0.0, math.nan
        self._calls += 1
        self.ay_measured.append(self._ay_m)
        self.phi_measured.append(self._phi_m)
        self.selected.append(self.runner.selected)
        self.ltr_estimate.append(float(self._ltr_hat))
        self.cost_j.append(np.array(self.runner.cost_j, dtype=np.float64))
        return self._u


@dataclass(frozen=True)
class FirmwareOutput:
    """What ``rd_step`` returns and writes for one sample (``FirmwareController.step``).

    status : SampleStatus (the ``rd_status``: 0 RD_OK, 5 RD_ERR_INPUT, 7 RD_ERR_IMPLAUSIBLE)
    selected : int, the model in force; brake_force_n : N (0 on a rejected sample);
    active, switched : bool; ltr_estimate : roll_ltr's eq. (6) estimate (0 for the threshold law
    and on a rejected sample). Numbers in the controller's ``dtype``.
    """

    status: SampleStatus
    selected: int
    brake_force_n: float
    active: bool
    switched: bool
    ltr_estimate: float


class FirmwareController:
    """``rd_step`` of runtime/rolldesign_runtime.c in numpy, one sample at a time: the reference
    the C runtime is tested against bit for bit (``dtype=np.float32`` with the header's float
    tables), and the firmware's loop on the design's own numbers (``np.float64``). Mutable: it is
    the firmware's state.

    Per sample: the plausibility gate and the bank (``BankRunner``: errors (8), costs (9)
    renormalised, switching (10), the models' advance), then the activation law of the spec
    (threshold, eq. (13), or ``RollLtrActivation`` on the selected model's roll rate before the
    advance), then u = clip(GAIN_SIGN * gain[sel] * a_y, MAX_BRAKE_FORCE_N). A rejected sample
    changes nothing but ``runner.rejected`` and commands 0.

    Parameters
    ----------
    design : design.Design
        With gains (``design.gains``); the header's numbers are these rounded to ``dtype``.
    dtype : numpy float type
    """

    def __init__(self, design, *, dtype=np.float64):
        if design.gains is None:
            raise SpecError("the firmware controller needs the gain table: the spec has no `design` section")
        spec = design.spec
        self.dtype = dtype
        self.runner = BankRunner(design.bank, dtype=dtype)
        sgn = 1.0 if spec.controller.gain_sign == "physical" else -1.0
        # the header's gain column in the artifacts' sign, times GAIN_SIGN (exact)
        self._gain = (np.array([sgn * e.gain for e in design.gains.entries], dtype=np.float64).astype(dtype)
                      * dtype(sgn))
        self._threshold = dtype(design.gains.activation_threshold_mps2)
        lim = spec.controller.max_brake_force_n
        self._limit = np.finfo(dtype).max if lim is None else dtype(lim)  # the header's MAX_BRAKE_FORCE_N
        act = spec.controller.activation
        self.activation = None
        if act.law == "roll_ltr":
            pts = [m.point.params for m in design.bank.models]
            self.activation = RollLtrActivation(
                k=[p.k for p in pts], c=[p.c for p in pts], mgt=ltr_weight_n(design.vehicle),
                on_level=act.on_level, off_level=act.off_level,
                min_on=act.min_on_samples(design.bank.sample_time_s), dtype=dtype)

    def step(self, a_y: float, phi: float) -> FirmwareOutput:
        d = self.dtype
        zero = d(0.0)
        before = self.runner.selected
        phi_dot_prior = self.runner.x[:, 1].copy()
        sel = self.runner.step(a_y, phi)
        status = self.runner.status
        if status != SampleStatus.OK:
            return FirmwareOutput(status, sel, zero, False, False, zero)
        ay, ph = d(a_y), d(phi)
        ltr = zero
        if self.activation is not None:
            on, ltr = self.activation.step(sel, ph, phi_dot_prior[sel])
        else:
            on = bool(abs(ay) > self._threshold)  # eq. (13), strict
        u = clip_brake_force(self._gain[sel] * ay, self._limit) if on else zero
        return FirmwareOutput(status, sel, u, bool(on), sel != before, ltr)


def grid_heights(points: tuple[GridPoint, ...]) -> np.ndarray:
    """CG height (m) of every grid point, in grid order: the "CG estimate" of a selected index."""
    return np.array([p.params.h for p in points])


__all__ = ["KINDS", "Sensors", "ControllerChoice", "SampledController", "RollLtrActivation", "FirmwareController",
           "FirmwareOutput", "clip_brake_force", "ltr_weight_n", "robust_gain", "nearest_grid_index", "grid_heights"]

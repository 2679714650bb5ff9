"""The spec schema: frozen, strict pydantic models, the first stage of the pipeline.

``load_spec`` (in ``rolldesign.spec.loader``) reads YAML safely, validates it against these models,
runs the physical checks of ``rolldesign.spec.checks`` and returns a ``LoadedSpec`` holding the
``Spec``; the core trusts it.

Conventions: units are in the key names (``mass_kg``); every model forbids unknown keys; numbers
are strict (``"1300"`` is not a number, ``true`` is not a number) and must be finite.
"""

from __future__ import annotations

import hashlib
import json
import math
from functools import cached_property
from typing import TYPE_CHECKING, Annotated, Literal, Union

from pydantic import (BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag, ValidationInfo, computed_field,
                      field_validator, model_validator)
from pydantic_core import PydanticCustomError

if TYPE_CHECKING:
    import numpy as np

SCHEMA_VERSION = 1

# Cap on the estimator bank (p x q x d models). Checked before anything is allocated; the
# generated header stores one 2x2 model per point, so this also bounds firmware RAM.
MAX_BANK_SIZE = 4096
# Cap on the number of values in one grid axis (a `{from, to, step}` range is expanded).
MAX_AXIS_VALUES = 1000
# The simulators' speed floor (m/s): A(v) of eq. (3) has 1/v and 1/v^2 entries, so braking stops
# here and design speeds must exceed it (checked at load time, checks.py).
MIN_SPEED_MPS = 1.0
# Caps that bound the work of a valid spec (checked at load time, checks.py; issue 16).
# RK4 steps per simulated run, design.duration_s / design.time_step_s (the bundled specs: 1e4).
MAX_SIM_STEPS = 1_000_000
# Halvings of the bisection bracket: design.bisection.tolerance >= gain_max / 2^40.
MAX_BISECTION_STEPS = 40
# The slowest roll recovery a grid point may have, c / (k - m g h) (the bundled specs: 0.2 s).
MAX_ROLL_TIME_CONSTANT_S = 100.0
# The fastest estimator: below 1 us, Bd ~ Ts^2 of the bank underflows a float table.
MIN_SAMPLE_TIME_S = 1e-6
# Integer macros of the header (sample counts) must fit a 32-bit int (the runtime casts them to
# unsigned int).
MAX_C_COUNT = 2**31 - 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction01 = Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)]


def _exact_int(v: object) -> object:
    # pydantic matches Literal[1, 2] by equality even in strict mode, so `true` and `2.0` would
    # pass as 1 and 2; an integer choice must be written as an integer.
    if type(v) is not int:
        raise PydanticCustomError("int_type", "Input should be a valid integer")
    return v


ExactInt = BeforeValidator(_exact_int)


# --------------------------------------------------------------------------- vehicle
class Vehicle(_Model):
    """Vehicle parameters (MMST paper Table 1/Table 2 notation in comments)."""

    mass_kg: Annotated[float, Field(gt=0, le=100_000)]  # m
    roll_inertia_kgm2: Annotated[float, Field(gt=0, le=1e6)]  # Jxx, about the CG
    yaw_inertia_kgm2: Annotated[float, Field(gt=0, le=1e7)]  # Jzz
    cg_to_front_axle_m: Annotated[float, Field(gt=0, le=20)]  # lv
    cg_to_rear_axle_m: Annotated[float, Field(gt=0, le=20)]  # lh
    track_width_m: Annotated[float, Field(gt=0, le=5)]  # T
    cornering_stiffness_front_n_per_rad: Annotated[float, Field(gt=0, le=1e7)]  # Cv (axle)
    cornering_stiffness_rear_n_per_rad: Annotated[float, Field(gt=0, le=1e7)]  # Ch (axle)
    gravity_mps2: Annotated[float, Field(gt=0, le=30)] = 9.81  # g
    steering_ratio: Annotated[float, Field(gt=0, le=100)]  # steering-wheel angle / road-wheel angle
    # mu, peak tyre-road friction coefficient (1.0: dry asphalt; 0.05 glare ice .. 2 racing slicks).
    # Gives the differential brake force the tyres can give, F_max = mu m g / 2
    # (design.gains.brake_capacity_n), which synth and simulate warn about; it never enters the
    # design (controller.max_brake_force_n does).
    tyre_road_friction: Annotated[float, Field(ge=0.05, le=2.0)] = 1.0


# --------------------------------------------------------------------------- uncertainty grid
class AxisRange(_Model):
    """An evenly spaced axis ``from, from+step, ..., to`` (``to`` must be reached exactly)."""

    from_: Annotated[float, Field(alias="from")]
    to: float
    step: PosFloat

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False,
                              populate_by_name=True)


def _axis_tag(v: object) -> str:
    return "range" if isinstance(v, dict) or isinstance(v, AxisRange) else "list"


Axis = Annotated[
    Union[
        Annotated[tuple[float, ...], Tag("list")],
        Annotated[AxisRange, Tag("range")],
    ],
    Discriminator(_axis_tag),
]


def axis_values(axis: tuple[float, ...] | AxisRange) -> tuple[float, ...]:
    """Expand an axis to its values. Range points are rounded to 12 significant digits so that
    ``0.5 + 7*0.05`` is ``0.85`` exactly as the user wrote it (deterministic artifacts)."""
    if isinstance(axis, AxisRange):
        n = round((axis.to - axis.from_) / axis.step)
        return tuple(float(f"{axis.from_ + i * axis.step:.12g}") for i in range(n + 1))
    return tuple(float(x) for x in axis)


def axis_range_is_exact(axis: AxisRange) -> bool:
    n = (axis.to - axis.from_) / axis.step
    return n >= 0 and math.isclose(n, round(n), rel_tol=0, abs_tol=1e-9 * max(1.0, abs(n)))


class Uncertainty(_Model):
    """The uncertainty grid (MMST paper section 3.1); the estimator bank is the cross product
    h x k x c in the order index = (i_h * q + i_k) * d + i_c (h slowest, c fastest). Each axis is a
    list of strictly increasing values or an exact ``{from, to, step}`` range (rolldesign.spec.checks)."""

    cg_height_m: Axis  # h, CG height above the roll axis (ground level)
    roll_stiffness_nm_per_rad: Axis  # k
    roll_damping_nms_per_rad: Axis  # c


# --------------------------------------------------------------------------- limits
class Limits(_Model):
    max_speed_mps: Annotated[float, Field(gt=0, le=100)]
    max_steering_wheel_angle_deg: Annotated[float, Field(gt=0, le=1080)]
    # Steering-wheel rate limit used by `verify`'s adversarial search (issue 5).
    max_steering_wheel_rate_degps: Annotated[float, Field(gt=0, le=5000)] = 1000.0
    ltr_limit: Annotated[float, Field(gt=0, le=1)] = 1.0


# --------------------------------------------------------------------------- controller
class AccelThresholdActivation(_Model):
    """The papers' activation (MMST paper eq. (13)): the law acts while |a_y| >
    ``controller.activation_threshold_mps2``, evaluated continuously (no state)."""

    law: Literal["accel_threshold"]


class RollLtrActivation(_Model):
    """Activation on the LTR estimated from the roll state (MMST paper eq. (6) with the selected
    model's k and c): LTR_hat = -2 (c phi_dot + k phi) / (m g T). Off -> on when |LTR_hat| >=
    ``on_level``; on -> off when |LTR_hat| < ``off_level`` and the law has been on for at least
    ``min_on_time_s`` (hysteresis and a minimum on-time). It fires on the very quantity the
    design limits, so no steering input can keep |LTR| above ``on_level`` with the law off
    (docs/robust_design.md). ``controller.activation_threshold_mps2`` is not used."""

    law: Literal["roll_ltr"]
    on_level: Annotated[float, Field(gt=0, le=1)] = 0.6
    off_level: Annotated[float, Field(ge=0, le=1)] = 0.4
    min_on_time_s: Annotated[float, Field(ge=0, le=10)] = 0.2

    @field_validator("off_level")
    @classmethod
    def _off_not_above_on(cls, v: float, info: ValidationInfo) -> float:
        on = info.data.get("on_level")
        if on is not None and not v <= on:
            raise PydanticCustomError("off_above_on", "must be <= on_level ({on}) for the hysteresis to close",
                                      {"on": repr(on)})
        return v

    def min_on_samples(self, sample_time_s: float) -> int:
        """``min_on_time_s`` in samples (steps) of ``sample_time_s``, rounded up (as the
        estimator's ``min_dwell_samples``): the law stays on for at least this many samples."""
        return max(0, math.ceil(self.min_on_time_s / sample_time_s - 1e-9))


Activation = Annotated[Union[AccelThresholdActivation, RollLtrActivation], Field(discriminator="law")]


class Controller(_Model):
    """Switched proportional law (MMST paper eq. (11)): u = K a_y while the activation law is on:
    by default while |a_y| > threshold (eq. (13)), or on the roll-state LTR estimate
    (``activation.law: roll_ltr``)."""

    activation_threshold_mps2: NonNegFloat = 4.0
    # When the law acts: `accel_threshold` (the papers', uses activation_threshold_mps2) or
    # `roll_ltr` (hysteresis on the estimated LTR, eq. (6)).
    activation: Activation = AccelThresholdActivation(law="accel_threshold")
    # How gains are signed in the artifacts. `physical`: u = K a_y with u > 0 braking the right
    # wheels and B_u = [0, -T/(2 Jzz), 0, 0] (paper eq. (3)); stabilising gains are then >= 0.
    # `paper`: the sign printed in the paper's table (14), K_paper = -K_physical.
    gain_sign: Literal["physical", "paper"] = "physical"
    # Actuator saturation |u| <= max_brake_force_n; null = unlimited (as in the paper).
    max_brake_force_n: Annotated[float, Field(gt=0)] | None = None


# --------------------------------------------------------------------------- estimator
class InitialModel(_Model):
    """Model selected before any excitation: the worst case (highest CG, the paper's choice),
    or an explicit grid point by index into the bank."""

    policy: Literal["worst_case", "index"] = "worst_case"
    index: Annotated[int, Field(ge=0)] | None = None


class Plausible(_Model):
    """The plausible range of each input of the firmware's estimator step (``rd_step``): a sample
    with |a_y| or |phi| above its bound, or not finite, is rejected (the state is left unchanged,
    the sample counted, the brake force 0), so that one absurd sample cannot bias the bank's
    accumulated costs for the rest of the drive. The defaults are physical bounds, well beyond
    what a car's sensors read while it is on its wheels (docs/spec.md)."""

    # Tyres limit a passenger car's lateral acceleration to about 1.2 g (12 m/s^2); 30 m/s^2
    # (3 g) leaves room for vibration and kerb strikes. Must exceed the activation threshold.
    max_abs_ay_mps2: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] = 30.0
    # Body roll in handling stays below 0.15 rad (8.6 deg); the suspension's bump stops end it
    # near 0.25 rad. Unset (null): plausible_roll_rad, 0.6 rad (34 deg, beyond any suspension
    # roll) or twice the roll angle at which eq. (6) reaches the LTR limit at rest on the softest
    # grid point, whichever is larger, so that no valid vehicle needs the key; a value given must
    # exceed that angle (checks.py).
    max_abs_roll_rad: Annotated[float, Field(gt=0, le=1.5707963267948966, allow_inf_nan=False)] | None = None


class Estimator(_Model):
    """MMST estimator bank (paper eq. (7)-(10)), run by firmware at ``sample_time_s``."""

    sample_time_s: Annotated[float, Field(gt=0, le=1)]
    alpha: NonNegFloat = 0.2  # weight of the instantaneous error in J (9)
    beta: NonNegFloat = 0.8  # weight of the accumulated error in J (9)
    forgetting_factor_per_s: NonNegFloat = 0.0  # lambda in (9)
    # (9) in the OCR does not show whether ||e|| is squared: J = alpha |e|^p + beta int e^{-l(t-s)} |e|^p
    error_norm_power: Annotated[Literal[1, 2], ExactInt] = 2
    initial_model: InitialModel = InitialModel()
    # Switching (10) refinements the paper leaves open (issue 5): a candidate replaces the current
    # model only if J_candidate < J_current - hysteresis (absolute, cost units) and the current one
    # has been held for min_dwell_time_s; costs within tie_tolerance of the minimum tie and the
    # lowest index wins.
    tie_tolerance: NonNegFloat = 0.0
    hysteresis: NonNegFloat = 0.0
    min_dwell_time_s: NonNegFloat = 0.0
    # The plausibility gate of the firmware's step (issue 13): samples outside it are rejected.
    plausible: Plausible = Plausible()


# --------------------------------------------------------------------------- maneuvers (issue 3)
# Steering-wheel angle profiles of the design set, evaluated by ``rolldesign.sim.maneuvers``. The
# amplitude A is not a maneuver parameter: it is ``fraction x limits.max_steering_wheel_angle_deg``
# for each fraction of ``design.steering_fractions`` (the paper's delta_max, section 3.2). Every
# profile starts at 0 deg, steers left (> 0) first, and is 0 before ``start_time_s``; the car is
# symmetric, so the right-first mirror gives the same |LTR_d|. Sources and plots: docs/maneuvers.md.
class _Maneuver(_Model):
    start_time_s: NonNegFloat = 0.5  # s, straight driving before the first steering motion


class StepSteer(_Maneuver):
    """Step steer (ISO 7401 step input): a linear ramp from 0 to A over ``ramp_time_s``, then
    hold. ``ramp_time_s = 0`` is an ideal step. The paper's gain table (14) is reproduced with a
    0.3 s ramp from t = 0 (specs/mmst_table2.yaml, docs/reproduction.md)."""

    type: Literal["step_steer"]
    ramp_time_s: NonNegFloat = 0.3  # s


class Sine(_Maneuver):
    """Sinusoidal steering (ISO 7401 sinusoidal input): A sin(2 pi f (t - start)) for
    ``periods`` periods, then 0."""

    type: Literal["sine"]
    frequency_hz: Annotated[float, Field(gt=0, le=10)] = 0.5
    periods: Annotated[float, Field(gt=0, le=100)] = 1.0


class Elk(_Maneuver):
    """The paper's obstacle-avoidance (elk) profile (MMST paper section 4, Fig. 4: peak 90 deg
    at the wheel). Fig. 4 is lost in the OCR; the reconstruction is a left-right-return
    evasive steer: rise to +A, hold, swing to -A, hold (the same ``hold_time_s``), return to 0,
    each transition a half-cosine (zero steering rate at its ends, peak rate pi/2 x mean rate),
    the shape of an ISO 3888-2 (moose test) run driven by a person. See docs/maneuvers.md."""

    type: Literal["elk"]
    rise_time_s: PosFloat = 0.5  # s, 0 -> +A
    hold_time_s: NonNegFloat = 0.5  # s, at +A and again at -A
    swing_time_s: PosFloat = 1.0  # s, +A -> -A
    return_time_s: PosFloat = 0.5  # s, -A -> 0


class DoubleLaneChange(_Maneuver):
    """ISO 3888-2-style double lane change steering: one full sine period at ``frequency_hz``
    (left, then right: the first lane change), straight for ``gap_time_s`` in the other lane,
    then the mirrored period (right, then left: back). ISO 3888-1/-2 define a cone track, not a
    steering input; this open-loop steering is the usual stand-in for it in simulation."""

    type: Literal["double_lane_change"]
    frequency_hz: Annotated[float, Field(gt=0, le=5)] = 0.5
    gap_time_s: NonNegFloat = 1.0  # s


class Fishhook(_Maneuver):
    """NHTSA fishhook (NCAP dynamic rollover test, "Fishhook 1a", 2003): ramp to +A at
    ``rate_degps`` (720 deg/s), dwell ``dwell_time_s`` (250 ms), counter-steer to -A at the
    same rate, hold ``hold_time_s`` (3 s), then return to 0 at the rate. NHTSA scales A as
    6.5 x the angle giving 0.3 g in a slowly increasing steer; here A comes from the steering limit."""

    type: Literal["fishhook"]
    rate_degps: Annotated[float, Field(gt=0, le=5000)] = 720.0
    dwell_time_s: NonNegFloat = 0.25  # s, at +A
    hold_time_s: NonNegFloat = 3.0  # s, at -A


class SineWithDwell(_Maneuver):
    """FMVSS 126 (49 CFR 571.126, S7.9) sine with dwell: A sin(2 pi f (t - start)) at 0.7 Hz,
    held for ``dwell_time_s`` (500 ms) at the second (negative) peak, then the last quarter
    period back to 0. FMVSS 126 scales A from the 0.3 g angle (up to 6.5 x it or 270 deg)."""

    type: Literal["sine_with_dwell"]
    frequency_hz: Annotated[float, Field(gt=0, le=5)] = 0.7
    dwell_time_s: NonNegFloat = 0.5  # s


class JTurn(_Maneuver):
    """J-turn (NHTSA rollover research maneuver): ramp to A at ``rate_degps`` (1000 deg/s), then
    hold to the end of the run."""

    type: Literal["j_turn"]
    rate_degps: Annotated[float, Field(gt=0, le=5000)] = 1000.0


# Marks a field that ``rolldesign.spec.loader`` fills in from a file the spec names; a spec never
# writes it (the loader rejects it in the YAML and leaves it out of "allowed keys" hints).
LOADER_FILLED = "loader_filled"
_FILLED = {LOADER_FILLED: True}

# The exact header line of a recorded steering CSV file, and the keys of its JSON form.
RECORDED_COLUMNS = ("t_s", "steering_wheel_deg")


def recorded_csv_text(t_s, steering_wheel_deg) -> str:
    """The canonical text of a recorded steering file: the header line ``t_s,steering_wheel_deg``,
    then one ``t,angle`` row per sample in shortest round-trip form (``repr``), LF line ends.

    This is the format `rolldesign verify --save-worst` writes, and what ``Recorded.samples_sha256``
    hashes: a file in this form hashes to its own SHA-256.
    """
    rows = "".join(f"{float(t)!r},{float(a)!r}\n" for t, a in zip(t_s, steering_wheel_deg, strict=True))
    return ",".join(RECORDED_COLUMNS) + "\n" + rows


class Recorded(_Model):
    """A recorded steering-wheel angle against time, read from ``file`` (a ``.csv`` or ``.json``
    path relative to the spec's directory) by ``rolldesign.spec.loader``, which validates it (docs/spec.md)
    and fills in the samples. Linear between samples, the first angle (which must be 0) before the
    first sample, the last angle held after the last. A steering fraction f of the design set plays
    the record at f times its angles: the amplitude A the callers pass is f x
    ``limits.max_steering_wheel_angle_deg`` (= ``full_scale_deg``), so the profile is
    ``(A / full_scale_deg) x angle(t)``.

    Only the samples enter the spec hash (through ``samples_sha256``), not the file's name: the
    hash follows meaning, as it ignores the YAML's comments and key order.
    """

    type: Literal["recorded"]
    file: Annotated[str, Field(min_length=1, exclude=True)]
    # Sample times (s since the start of the run, >= 0, strictly increasing) and steering-wheel
    # angles (deg, > 0 steers left), one per sample; filled in by the loader from `file`.
    t_s: Annotated[tuple[float, ...], Field(exclude=True, json_schema_extra=_FILLED)]
    steering_wheel_deg: Annotated[tuple[float, ...], Field(exclude=True, json_schema_extra=_FILLED)]
    # limits.max_steering_wheel_angle_deg, the amplitude at which the record plays as recorded
    # (steering fraction 1.0); filled in by the loader. Not hashed: the limit itself is.
    full_scale_deg: Annotated[PosFloat, Field(exclude=True, json_schema_extra=_FILLED)]

    @model_validator(mode="after")
    def _samples_are_a_profile(self) -> "Recorded":
        # The loader checks all of this first, with file and line; this guards records built in
        # code, because np.interp silently returns garbage for unsorted sample times.
        t, a = self.t_s, self.steering_wheel_deg
        if len(t) != len(a) or len(t) < 2:
            raise ValueError(f"t_s and steering_wheel_deg need the same number (>= 2) of samples, got "
                             f"{len(t)} and {len(a)}")
        if not (t[0] >= 0 and all(t1 > t0 for t0, t1 in zip(t, t[1:]))):
            raise ValueError("t_s must start at >= 0 and be strictly increasing")
        if a[0] != 0:
            raise ValueError(f"the first steering_wheel_deg must be 0, got {a[0]!r}")
        return self

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def samples_sha256(self) -> str:
        """SHA-256 of ``recorded_csv_text`` of the samples: in the spec hash, so a change of the
        samples changes the artifacts, while the file's name, its line ends or how its numbers are
        spelled (``0.50`` vs ``0.5``, CSV vs JSON) do not."""
        return hashlib.sha256(recorded_csv_text(self.t_s, self.steering_wheel_deg).encode("ascii")).hexdigest()

    @cached_property
    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples as read-only float64 arrays ``(t_s, steering_wheel_deg)``, both (n,)
        (converted once: the simulators evaluate the profile per step)."""
        import numpy as np  # not at import time: loading and validating a spec needs no numpy

        out = []
        for v in (self.t_s, self.steering_wheel_deg):
            arr = np.array(v, dtype=np.float64)
            arr.flags.writeable = False
            out.append(arr)
        return out[0], out[1]

    @property
    def start_time_s(self) -> float:
        """The last sample of the leading run of zero angles (s): the wheel leaves center after it,
        as it does after ``start_time_s`` of the other maneuvers. An all-zero record: its last sample."""
        a = self.steering_wheel_deg
        k = next((i for i, x in enumerate(a) if x != 0), len(a))
        return float(self.t_s[k - 1])


Maneuver = Annotated[
    Union[StepSteer, Sine, Elk, DoubleLaneChange, Fishhook, SineWithDwell, JTurn, Recorded],
    Field(discriminator="type"),
]


# --------------------------------------------------------------------------- gain design (issue 3)
class Bisection(_Model):
    """Bisection on |K| per grid point (rolldesign.design.gains): K = 0 if the uncontrolled car holds,
    else the bracket [0, gain_max] is halved until it is narrower than ``tolerance``; the top of
    the final bracket (a gain that holds) is returned."""

    gain_max: Annotated[float, Field(gt=0, le=1e7)] = 5000.0  # top of the bracket, N per m/s^2
    tolerance: Annotated[float, Field(gt=0)] = 0.5  # N per m/s^2, absolute


class Design(_Model):
    """The design set for the minimal proportional gains (MMST paper section 3.2, (12)): every
    maneuver of ``maneuvers`` at every fraction of ``limits.max_steering_wheel_angle_deg`` in
    ``steering_fractions``, entered at every speed of ``speeds_mps``, must keep peak |LTR_d| <=
    ``limits.ltr_limit``. Simulated by rolldesign.sim.kernel (RK4, fixed ``time_step_s``)."""

    maneuvers: Annotated[tuple[str, ...], Field(min_length=1)]  # names from `maneuvers`
    steering_fractions: Annotated[tuple[Fraction01, ...], Field(min_length=1)] = (1.0,)
    speeds_mps: Annotated[tuple[PosFloat, ...], Field(min_length=1)]  # each <= limits.max_speed_mps
    duration_s: Annotated[float, Field(gt=0, le=120)] = 10.0
    time_step_s: Annotated[float, Field(gt=0, le=0.1)] = 0.001
    # Paper eq. (4) is lost in the OCR; `braking`: m dv/dt = -|u| (engine balances drag and rolling
    # resistance, the paper's stated assumption); `constant`: v frozen.
    speed_dynamics: Literal["braking", "constant"] = "braking"
    # `simulation`: the worst simulated peak over the design set (the paper's reading);
    # `certified`: the always-active linear loop at each design speed frozen, whose peak over
    # every |delta| <= delta_max is delta_max x the L1 norm of its impulse response to LTR_d.
    # Both are reported for every gain.
    criterion: Literal["simulation", "certified"] = "simulation"
    bisection: Bisection = Bisection()
    on_infeasible: Literal["error", "emit"] = "error"
    # Fraction of limits.ltr_limit kept free on the design set: the gains hold peak |LTR_d| <=
    # ltr_limit x (1 - ltr_margin) on it, headroom for inputs outside it (a finite corpus of worst
    # inputs cannot contain every input; `rolldesign harden --margin` sets it). 0: the papers'.
    ltr_margin: Annotated[float, Field(ge=0, le=0.2)] = 0.0
    # A simulation may stop once the input is constant and a Lyapunov bound proves the rest of
    # the run cannot raise the peak |LTR_d| by more than this (LTR units); the reported peak is
    # then at most this much above the full-horizon one, never below. 0 = exact (still exits).
    settle_tolerance: Annotated[float, Field(ge=0, le=0.01)] = 1e-4


# --------------------------------------------------------------------------- sliding mode (issue 4)
class LmiSolver(_Model):
    """Clarabel settings for every LMI of the sliding-mode design (rolldesign.design.lmi), and the
    acceptance rule of the numpy re-check that follows each solve."""

    # Clarabel's own defaults are 1e-8; they are spelled out so that a solver upgrade cannot
    # change the artifacts silently. Relative to the balanced problem, whose data is O(1..1e3).
    tol_gap_abs: PosFloat = 1e-8
    tol_gap_rel: PosFloat = 1e-8
    tol_feas: PosFloat = 1e-8
    max_iter: Annotated[int, Field(ge=1, le=10_000)] = 200
    # A verified margin must reach this fraction of the design margin (lmi_margin, and the
    # normalisation P >= I): the solver may miss a constraint by its feasibility tolerance, the
    # certificate must still be strict with a stated margin.
    verify_fraction: Fraction01 = 0.5


class SlidingMode(_Model):
    """LMI-based sliding-mode design (LMI paper eq. (7)-(16)); docs/sliding_mode.md.

    Surface s = B^T P x; u = u_eq + u_n, u_eq = -(B^T P B)^-1 B^T P A x (9),
    u_n = -(B^T P B)^-1 (||B^T P|| f_bar + eps0) sat(s / Delta); P > 0 with
    P (A - B K) + (A - B K)^T P < 0 (14), or X = P^-1, Y = K X in (15).
    """

    enabled: bool = False
    # `pole_placement`: K places `poles` (the paper), then P from (14) with K fixed.
    # `lmi`: X, Y jointly from (15) with the decay rate and, if given, the gain bound.
    gain_method: Literal["pole_placement", "lmi"] = "pole_placement"
    # Closed-loop poles of A - B K as [re, im] pairs (complex pairs listed both ways), 1/s.
    # The paper's choice, "after repeated testing".
    # The set must be closed under conjugation (checked by the design: A - B K is real).
    poles: Annotated[tuple[tuple[Annotated[float, Field(lt=0)], float], ...], Field(min_length=4, max_length=4)] = (
        (-16.0, 2.0), (-16.0, -2.0), (-600.0, 2.0), (-600.0, -2.0))
    # alpha in P A_cl + A_cl^T P + 2 alpha P <= -lmi_margin I: V = x^T P x decays at least as
    # e^{-2 alpha t} in the sliding motion (both gain methods; 0 = the paper's bare (14)).
    decay_rate_per_s: NonNegFloat = 1.0
    # `lmi` only: ||K||_2 <= max_gain_norm in the input's units per state unit (N m/rad or
    # N/rad); enforced by the sufficient condition X >= nu I, ||Y|| <= max_gain_norm nu.
    max_gain_norm: PosFloat | None = None
    # The strict inequalities as ">= margin": with P normalised to lambda_min(P) >= 1 in the
    # balanced coordinates (the LMI is homogeneous in P), (14) is imposed as <= -lmi_margin I.
    lmi_margin: PosFloat = 1e-3
    # Which P among the feasible: the one of least condition number in the balanced coordinates
    # (the paper gives none; docs/sliding_mode.md).
    p_objective: Literal["min_condition_number"] = "min_condition_number"
    # The scale of P, which sets the units of s and so the meaning of eps0 and Delta.
    # `unit_surface`: ||B^T P|| = 1 (s is a unit-norm combination of the states; eps0 in 1/s
    # times state units, Delta in state units; the law is the same for either `input`).
    # `unit_btpb`: B^T P B = 1 (s' = u + ..., so eps0 is in input units, Delta in input units x s).
    surface_normalization: Literal["unit_surface", "unit_btpb"] = "unit_surface"
    # Control input the law is written for: the paper's yaw moment M (N m, B_M = [0, 1/Jzz, 0, 0]),
    # or the brake force u (N, B_u = -(T/2) B_M). The simulator always applies u = -2 M / T.
    input: Literal["yaw_moment", "brake_force"] = "yaw_moment"
    # Disturbance bound ||f|| <= f_bar in x' = A x + B u + f (state-derivative units).
    f_bar: NonNegFloat = 0.1
    # Reaching margin: s s' <= -eps0 |s| outside the boundary layer (units of s per second).
    eps0: PosFloat = 0.2
    boundary_layer: PosFloat = 0.05  # Delta, units of s: sign(s) is replaced by sat(s / Delta)
    # Design speeds, m/s; empty = design.speeds_mps (or limits.max_speed_mps without a design
    # section). The robust design covers [min, max] of these.
    speeds_mps: tuple[PosFloat, ...] = ()
    # Firmware interpolation of the tables between design speeds (clamped at the ends).
    speed_interpolation: Literal["linear_in_speed", "linear_in_inverse_speed"] = "linear_in_inverse_speed"
    # Also design one P common to every grid point and the whole speed range (polytopic LMI).
    robust: bool = True
    solver: LmiSolver = LmiSolver()


# --------------------------------------------------------------------------- verify (issue 5)
class VerifyIpopt(_Model):
    """IPOPT settings of every solve of `verify` (rolldesign.analysis.verify); the solver is CasADi's."""

    max_iter: Annotated[int, Field(ge=1, le=10_000)] = 200  # per solve (one smoothing width)
    tol: Annotated[float, Field(gt=0, le=1e-2)] = 1e-6  # IPOPT's `tol` (scaled NLP error)


class VerifySearch(_Model):
    """The global search of `verify` (rolldesign.analysis.adversary, docs/verify.md): structured families
    and CMA-ES on the batched exact simulator, per grid point, speed and gain law; its best inputs
    are the `global` starts. Cost: about ``runs x population x generations`` exact simulations
    per case, all cases batched."""

    population: Annotated[int, Field(ge=4, le=1000)] = 16  # CMA-ES samples per generation
    generations: Annotated[int, Field(ge=0, le=10_000)] = 40  # per run; 0 = the families only
    runs: Annotated[int, Field(ge=1, le=20)] = 2  # CMA-ES runs per case = `global` starts, from distinct bases
    knots: Annotated[int, Field(ge=2, le=1000)] = 30  # CMA-ES genome: angle knots over horizon_s (+ 1 scale)
    # Structured families evaluated exhaustively (the bases of the runs); docs/verify.md.
    families: tuple[Literal["bang_bang", "resonant", "threshold_riding", "linear_optimum"], ...] = (
        "bang_bang", "resonant", "threshold_riding", "linear_optimum")
    # Mixed with the design's fingerprint (design.compose.seed_base), the grid point, the speed and
    # the controller into each case's seed: the same design and seed give the same inputs, bit for bit.
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0


class VerifyPolish(_Model):
    """The exact polish of `verify` (docs/verify.md): a local CMA-ES on the batched exact simulator
    around each gain-law case's best input after the IPOPT refinement (the smoothed model IPOPT
    maximises is not the switched loop; a small step around its optimum finds 0.02 .. 0.5 % more
    on the paper's spec). Cost: ``population x generations`` exact simulations per case."""

    population: Annotated[int, Field(ge=4, le=1000)] = 16  # CMA-ES samples per generation
    generations: Annotated[int, Field(ge=0, le=10_000)] = 30  # 0 = no polish
    # CMA-ES's initial step: the input's scale in units of 0.5 and the genome's knots (the search's
    # `knots`) in units of the road-wheel angle limit; small: a local search.
    sigma: Annotated[float, Field(gt=0, le=1)] = 0.005


class Verify(_Model):
    """Adversarial steering search of `rolldesign verify` (docs/verify.md): per grid point, speed
    and controller, an optimal control problem over the steering profile within
    ``limits.max_steering_wheel_angle_deg`` and ``limits.max_steering_wheel_rate_degps``,
    maximising |LTR_d| at the end of ``horizon_s``; every input found is re-simulated with the
    exact switched loop of rolldesign.sim.kernel (``design.time_step_s``, ``design.duration_s``)."""

    # `proportional`: each grid point with its own gain (the adaptive controller once the
    # estimator has the right model); `robust`: the worst-case grid point's gain at every point;
    # `none`: the uncontrolled car (reference; never makes `verify` fail).
    controllers: Annotated[tuple[Literal["proportional", "robust", "none", "sliding"], ...], Field(min_length=1)] = (
        "proportional", "none")
    speeds_mps: tuple[PosFloat, ...] = ()  # empty = design.speeds_mps
    horizon_s: Annotated[float, Field(gt=0, le=60)] = 3.0  # OCP horizon: |LTR_d| is maximised at its end
    intervals: Annotated[int, Field(ge=4, le=5000)] = 300  # piecewise-constant steering-rate intervals (10 ms at 3 s)
    substeps: Annotated[int, Field(ge=1, le=50)] = 1  # RK4 steps per interval in the OCP model
    # Widths of the smoothed activation threshold 1/2 (1 + tanh((|a_y| - a_thr) / w)), m/s^2, solved in
    # this order, each warm-started from the last (continuation). Narrower than the change of a_y
    # over one RK4 substep, the sigmoid is not resolved by the OCP's discretisation.
    smoothing_mps2: Annotated[tuple[PosFloat, ...], Field(min_length=1)] = (1.0, 0.3, 0.1)
    # Initial guesses: `design_worst`, the design set's worst maneuver for the case (shifted so its
    # peak is at the horizon's end); `l1`, delta_max sign(h(T - t)) with h the LTR_d impulse response of
    # the always-active linear loop (the worst input of that loop without a rate limit); `global`,
    # the best input of each run of the global search (`search`; not for `sliding`).
    starts: Annotated[tuple[Literal["design_worst", "l1", "global"], ...], Field(min_length=1)] = (
        "design_worst", "l1", "global")
    # Which starts IPOPT refines: `all`, `best` (the start with the highest exact peak), `none`
    # (the starts as they are: no OCP is built or solved).
    refine: Literal["all", "best", "none"] = "best"
    search: VerifySearch = VerifySearch()
    polish: VerifyPolish = VerifyPolish()
    ipopt: VerifyIpopt = VerifyIpopt()


# --------------------------------------------------------------------------- output
class Output(_Model):
    # Scalar type of the C tables. `float` (default): tables in flash at half the size, and what
    # a Cortex-M4 FPU computes with; `double` for hosts or FPUs with double precision.
    c_scalar: Literal["float", "double"] = "float"
    # Layout of the C artifacts (docs/header.md, "How to include it"). `split` (default): N.h
    # declares the tables `extern const` beside the macros and N.c defines them, once in the
    # image, each with the section hook N_CALIB_SECTION (calibration flash) and with external
    # symbols the A2L's address update finds; `header_only`: the tables are `static const` in
    # N.h, no .c to add to the build (one including unit per image).
    c_layout: Literal["split", "header_only"] = "split"


# --------------------------------------------------------------------------- top level
Sha256Hex = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class VerifiedCase(_Model):
    """One case of the verify run that verified a hardened design (``rolldesign harden``): the
    worst input verify found against one controller at one grid point and speed."""

    controller: Literal["proportional", "robust", "sliding"]
    speed_mps: PosFloat
    peak_ltr: NonNegFloat  # exact peak |LTR_d| of the worst input found (a lower bound of the worst case)
    found_by: Annotated[str, Field(min_length=1, max_length=200)]
    # The search: the starts refined or evaluated (verify.starts, `global` expanded to its runs),
    # the global search's exact simulations, and the case seed (adversary.case_seed).
    starts: tuple[Annotated[str, Field(min_length=1, max_length=40)], ...]
    evaluations: Annotated[int, ExactInt, Field(ge=0)]
    seed: Annotated[int, ExactInt, Field(ge=0, le=2**64 - 1)]


class VerifiedPoint(_Model):
    grid_index: Annotated[int, ExactInt, Field(ge=0)]
    cases: Annotated[tuple[VerifiedCase, ...], Field(min_length=1)]


class Verification(_Model):
    """What verified this design: written by ``rolldesign harden`` when verify found no input above
    ``limits.ltr_limit`` (docs/harden.md). It is a record about the design, not an input of it:
    it does not enter the spec hash. It applies only to the loop it verified: the design refuses a
    record whose ``design_fingerprint`` is not its own (the vehicle, limits, law or gains changed
    after it was verified), while keys verify does not depend on (the estimator, the output, the
    verify settings, a new key with a default elsewhere) leave it valid."""

    # What the peaks are of (design.compose.design_fingerprint): the vehicle, the grid, the limits,
    # the controller, the loop's time step, duration, speeds and speed law, and the shipped gains.
    # The design refuses a record whose fingerprint is not its own (exit 2).
    design_fingerprint: Sha256Hex
    # The spec hash when it was verified (the case seeds derive from the fingerprint, so
    # `rolldesign verify` reproduces the record bit for bit while the fingerprint holds).
    spec_sha256: Sha256Hex
    # SHA-256 of the design set's recorded inputs: "name samples_sha256" lines, sorted by name.
    corpus_sha256: Sha256Hex
    ltr_limit: PosFloat
    points: Annotated[tuple[VerifiedPoint, ...], Field(min_length=1)]


# The longest vehicle name: with the longest generated suffix (_PLAUSIBLE_MAX_ABS_ROLL_RAD, 27
# characters with its '_') every C identifier of the header has at most 63 characters, the
# significant length C99 guarantees for macros and internal identifiers (5.2.4.1; MISRA C:2012
# rules 5.2, 5.4): identifiers that differ are distinct for every conforming compiler.
# tests/test_c_names.py holds the emitters to it.
MAX_NAME_LENGTH = 36


class Spec(_Model):
    schema_version: Annotated[Literal[1], ExactInt]
    # The vehicle's C prefix. Checked in rolldesign.spec.checks (with a message per rule); the
    # pattern is for editors (`rolldesign schema`): lower case, a letter first, single '_'.
    name: Annotated[str, Field(min_length=1, max_length=MAX_NAME_LENGTH, json_schema_extra={
        "pattern": "^[a-z][a-z0-9]*(_[a-z0-9]+)*$",
        "description": "The vehicle's C prefix (docs/spec.md#name): a lower-case C identifier, letters, digits and "
                       "single '_', starting with a letter; not a C keyword, not the runtime's rd_ or rolldesign_."})]
    description: Annotated[str, Field(max_length=2000)] = ""
    vehicle: Vehicle
    uncertainty: Uncertainty
    limits: Limits
    controller: Controller = Controller()
    estimator: Estimator
    maneuvers: dict[str, Maneuver] = Field(default_factory=dict)
    design: Design | None = None
    sliding_mode: SlidingMode = SlidingMode()
    verify: Verify = Verify()
    output: Output = Output()
    verification: Verification | None = None  # written by `rolldesign harden`; not in the spec hash


def canonical_spec_json(spec: Spec) -> str:
    """The spec as canonical JSON: what identifies a design. The ``verification`` record is left
    out: it is about the design (and written after it), not an input of it."""
    return json.dumps(spec.model_dump(mode="json", by_alias=True, exclude={"verification"}), sort_keys=True,
                      separators=(",", ":"), allow_nan=False)


def spec_sha256(spec: Spec) -> str:
    """SHA-256 of ``canonical_spec_json``: the spec hash the artifacts carry and verify seeds from."""
    return hashlib.sha256(canonical_spec_json(spec).encode("utf-8")).hexdigest()


def corpus_sha256(spec: Spec) -> str:
    """SHA-256 of the design set's recorded inputs ("name samples_sha256" lines sorted by name;
    of no lines when the design set records none)."""
    names = spec.design.maneuvers if spec.design is not None else ()
    lines = sorted(f"{n} {spec.maneuvers[n].samples_sha256}\n" for n in names
                   if n in spec.maneuvers and isinstance(spec.maneuvers[n], Recorded))
    return hashlib.sha256("".join(lines).encode("ascii")).hexdigest()


def roll_at_ltr_limit_rad(spec: Spec) -> float:
    """The roll angle at which eq. (6) at rest (phi_dot = 0, |LTR| = 2 k |phi| / (m g T)) reaches
    ``limits.ltr_limit`` on the softest grid point: ltr_limit m g T / (2 k_min), rad."""
    veh = spec.vehicle
    k_min = min(axis_values(spec.uncertainty.roll_stiffness_nm_per_rad))
    return spec.limits.ltr_limit * veh.mass_kg * veh.gravity_mps2 * veh.track_width_m / (2.0 * k_min)


# Default bound of the plausibility gate's |phi|, rad (Plausible.max_abs_roll_rad).
DEFAULT_PLAUSIBLE_ROLL_RAD = 0.6


def plausible_roll_rad(spec: Spec) -> float:
    """The gate's |phi| bound: ``estimator.plausible.max_abs_roll_rad``, or unset, the larger of
    0.6 rad and twice ``roll_at_ltr_limit_rad`` (capped at pi/2)."""
    given = spec.estimator.plausible.max_abs_roll_rad
    if given is not None:
        return float(given)
    return min(math.pi / 2, max(DEFAULT_PLAUSIBLE_ROLL_RAD, 2.0 * roll_at_ltr_limit_rad(spec)))


def spec_json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a spec file: pydantic's schema of ``spec.schema.Spec`` with
    the YAML keys (aliases), without the keys the loader fills in (a recorded maneuver's samples),
    without the titles pydantic makes from field names; the ``verification`` record kept (a
    hardened spec carries it) and described. The loader stays the authority: what a schema cannot
    say (k > m g h, exact ranges, integers written as 2.0) it checks."""
    schema = Spec.model_json_schema(by_alias=True, mode="validation")

    def clean(node):
        if isinstance(node, dict):
            props = node.get("properties")
            if isinstance(props, dict):
                filled = [k for k, v in props.items() if isinstance(v, dict) and v.get(LOADER_FILLED)]
                for k in filled:
                    del props[k]
                if "required" in node:
                    node["required"] = [k for k in node["required"] if k not in filled]
                for v in props.values():
                    if isinstance(v, dict):
                        v.pop("title", None)
            for v in node.values():
                clean(v)
        elif isinstance(node, list):
            for v in node:
                clean(v)

    clean(schema)
    schema["properties"]["verification"]["description"] = (
        "Written by `rolldesign harden`: the record of the verify that verified this design. Not an input "
        "of the design; do not write it by hand (docs/spec.md#verification).")
    schema.update({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"rolldesign spec (schema_version {SCHEMA_VERSION})",
        "description": ("A rolldesign vehicle spec (docs/spec.md). Generated by `rolldesign schema`; "
                        "`rolldesign validate` checks what a JSON Schema cannot (k > m g h, exact ranges)."),
    })
    return schema

"""What the braking costs (an analysis after the design, beside ``simulate`` and ``report``): peak
|LTR_d|, peak brake force, brake impulse and speed lost of the adaptive, robust and no controller
on the standard maneuvers, and the time spent braking in an ordinary drive, at given true CG heights.

The loop is the design's own (``rolldesign.sim.kernel.trace_reference`` with
``LoopSettings.from_spec``): the true plant's state and a_y, the spec's activation law
(``controller.activation``: the |a_y| threshold of MMST eq. (13) or ``roll_ltr``), its brake limit
(``controller.max_brake_force_n``) and speed law (``design.speed_dynamics``), RK4 at
``design.time_step_s``. No estimator and no sensor noise: this compares the gain laws, not the
estimator (``rolldesign simulate`` runs the estimator in the loop).

Controllers (the names of ``rolldesign verify``):

- ``proportional``: each true grid point with its own gain, the adaptive controller once the
  estimator has selected the right model (shown as "adaptive");
- ``robust``: the worst-case grid point's gain (``spec.grid.worst_case_index``: highest CG,
  softest, least damped) at every point;
- ``none``: the uncontrolled car, for reference.

Maneuvers: ``STANDARD_MANEUVERS``, the library profiles with their defaults
(``rolldesign.spec.schema``, docs/maneuvers.md): the elk (MMST paper Fig. 4, reconstructed), NHTSA's
fishhook, FMVSS 126's sine with dwell and the ISO 3888-2-style double lane change, each at the
spec's speed limit ``limits.max_speed_mps``. Amplitude: the amplitude A of
``sim.maneuvers.steering_wheel_deg``, the peak steering-wheel angle of the profile (fishhook +A
then -A reached at its 720 deg/s rate; sine with dwell and lane change the sine's peak; elk the
held +A and -A), set to the spec's steering limit ``limits.max_steering_wheel_angle_deg`` as in
the design set (steering fraction 1), not the test procedures' 6.5 x the 0.3 g angle, which would
leave the inputs the design is stated for.

Ordinary drive (``OrdinaryDrive``, docs/robust_design.md): a 0.2 Hz sine of 20 deg at the wheel
for 20 s at ``limits.max_speed_mps``. Its peak |a_y| is reported beside the braking time so the
reader sees whether it stays below 3 m/s^2 on the vehicle at hand (``drive_is_ordinary``; on the
Table 2 car it peaks at 2.97 m/s^2, on specs/lmi_bus.yaml's at 40 m/s at 4.04); the goal is no
braking at all.

Figures per run, from the trace at the step ends t_k = k dt (u_k is the law's force from the
state at t_k, the force of the step's first RK4 stage): peak |LTR_d| over the t_k; peak |u_k|;
braking time dt x the number of steps with u_k != 0 (s; the last sample starts no step); speed
lost v(0) - v(end) (m/s). The impulse, integral of |u| dt (N s), is that of the loop RK4
integrates, sum over the steps of dt (|u_1| + 2 |u_2| + 2 |u_3| + |u_4|) / 6 over its stages.
Under the braking speed law ``m dv/dt = -|u|`` this is exactly m x the speed lost, and it is taken
so. Under the constant law the trace has no record of it and the impulse is sum |u_k| dt over the
step-end samples: close to it where |u| is smooth over the steps (within 0.6 % under the
hardened roll_ltr spec, whose on/off state is held over each step), but not where the |a_y|
threshold law chatters along |a_y| = a_thr and switches inside a step: there the step-end sample
is on more often than the stages, by up to 23 % of the impulse on the certified design of
specs/mmst_table2.yaml (measured under its braking law, where both are known; the same at 1, 0.5
and 0.25 ms steps, so the bias is the sampling's, not the step's). The braking time counts the
same step-end samples: exact under ``roll_ltr`` and wherever the threshold law does not chatter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign.errors import SpecError
from rolldesign.sim.kernel import (MIN_SPEED_MPS, Batch, LoopSettings, Trace, plant_table, steering_inputs,
                                   trace_reference)
from rolldesign.sim.maneuvers import maneuver_end_time
from rolldesign.spec.grid import GridPoint, worst_case_index
from rolldesign.spec.schema import DoubleLaneChange, Elk, Fishhook, Sine, SineWithDwell

__all__ = [
    "STANDARD_MANEUVERS",
    "CONTROLLERS",
    "OrdinaryDrive",
    "ORDINARY_AY_LIMIT_MPS2",
    "ManeuverCost",
    "DriveCost",
    "BrakingCost",
    "braking_cost",
    "point_at_height",
    "MANEUVER_COLUMNS",
    "maneuver_rows",
    "DRIVE_COLUMNS",
    "drive_rows",
]

# The standard maneuvers, by name, at their library defaults (docs/maneuvers.md).
STANDARD_MANEUVERS: tuple[tuple[str, object], ...] = (
    ("elk", Elk(type="elk")),
    ("fishhook", Fishhook(type="fishhook")),
    ("sine_with_dwell", SineWithDwell(type="sine_with_dwell")),
    ("double_lane_change", DoubleLaneChange(type="double_lane_change")),
)
CONTROLLERS = ("none", "proportional", "robust")
# The maneuver runs last at least design.duration_s and until this long after the wheel is back
# at center, so the speed lost is final (the roll mode of the bundled cars settles in < 1 s).
_AFTER_END_S = 2.0
# An ordinary drive keeps |a_y| below this (m/s^2); the drive's peak is checked against it and
# reported (``BrakingCost.drive_is_ordinary``), not enforced: the fixed drive may exceed it on
# another vehicle.
ORDINARY_AY_LIMIT_MPS2 = 3.0
# CG heights match a grid value within this (m): the grid's range values are rounded to 12
# significant digits (spec.schema.axis_values), so a height written as 0.85 matches 0.5 + 7 x 0.05.
_HEIGHT_ATOL_M = 1e-9


@dataclass(frozen=True)
class OrdinaryDrive:
    """An ordinary drive: a sine at the steering wheel, from t = 0, for a whole number of periods.

    Attributes
    ----------
    frequency_hz : float
        Hz.
    amplitude_deg : float
        Peak steering-wheel angle, deg.
    duration_s : float
        Run length, s; the sine lasts ``duration_s x frequency_hz`` periods.
    """

    frequency_hz: float = 0.2
    amplitude_deg: float = 20.0
    duration_s: float = 20.0

    @property
    def maneuver(self) -> Sine:
        return Sine(type="sine", frequency_hz=self.frequency_hz, periods=self.duration_s * self.frequency_hz,
                    start_time_s=0.0)


@dataclass(frozen=True)
class ManeuverCost:
    """One controller on one standard maneuver at one true CG height.

    Attributes
    ----------
    cg_height_m : float
        The true grid point's CG height, m.
    maneuver : str
        Name in ``STANDARD_MANEUVERS``.
    controller : str
        ``none``, ``proportional`` (adaptive) or ``robust``.
    gain : float
        K of u = K a_y, physical sign, N per m/s^2 (0 for ``none``).
    peak_abs_ltr : float
        Peak |LTR_d| (6).
    peak_brake_force_n : float
        Peak |u|, N.
    brake_impulse_ns : float
        Integral of |u| dt, N s (m x ``speed_lost_mps`` under the braking speed law; module docstring).
    braking_time_s : float
        Time with u != 0 at the step ends, s.
    speed_lost_mps : float
        Entry speed minus the speed at the end of the run, m/s.
    """

    cg_height_m: float
    maneuver: str
    controller: str
    gain: float
    peak_abs_ltr: float
    peak_brake_force_n: float
    brake_impulse_ns: float
    braking_time_s: float
    speed_lost_mps: float


@dataclass(frozen=True)
class DriveCost:
    """One controller in the ordinary drive at one true CG height.

    Attributes
    ----------
    cg_height_m : float
        m.
    controller : str
    gain : float
        N per m/s^2.
    braking_time_s : float
        Time with u != 0, s (the goal is 0).
    peak_abs_ay_mps2 : float
        Peak |a_y| of the run, m/s^2.
    peak_abs_ltr : float
        Peak |LTR_d|.
    speed_lost_mps : float
        m/s.
    """

    cg_height_m: float
    controller: str
    gain: float
    braking_time_s: float
    peak_abs_ay_mps2: float
    peak_abs_ltr: float
    speed_lost_mps: float


@dataclass(frozen=True)
class BrakingCost:
    """The comparison of one design.

    Attributes
    ----------
    spec_name : str
    heights_m : tuple of float
        The true CG heights, m, in the order asked.
    speed_mps : float
        Entry speed of every run (``limits.max_speed_mps``), m/s.
    amplitude_deg : float
        Steering-wheel amplitude of the maneuvers (``limits.max_steering_wheel_angle_deg``), deg.
    activation : str
        The activation law in words.
    speed_dynamics : str
        ``braking`` or ``constant`` (``design.speed_dynamics``).
    max_brake_force_n : float
        |u| limit, N (``math.inf``: none).
    time_step_s, maneuver_duration_s : float
        RK4 step and the maneuvers' run length, s.
    drive : OrdinaryDrive
    maneuvers : tuple of ManeuverCost
        Height-major, then maneuver (``STANDARD_MANEUVERS`` order), then controller (``CONTROLLERS``).
    drives : tuple of DriveCost
        Height-major, then controller.
    """

    spec_name: str
    heights_m: tuple[float, ...]
    speed_mps: float
    amplitude_deg: float
    activation: str
    speed_dynamics: str
    max_brake_force_n: float
    time_step_s: float
    maneuver_duration_s: float
    drive: OrdinaryDrive
    maneuvers: tuple[ManeuverCost, ...]
    drives: tuple[DriveCost, ...]

    @property
    def drive_peak_abs_ay_mps2(self) -> float:
        """The largest peak |a_y| of the ordinary drive over every height and controller, m/s^2."""
        return max(m.peak_abs_ay_mps2 for m in self.drives)

    @property
    def drive_is_ordinary(self) -> bool:
        """The drive's |a_y| stays below ``ORDINARY_AY_LIMIT_MPS2`` in every run."""
        return self.drive_peak_abs_ay_mps2 < ORDINARY_AY_LIMIT_MPS2

    def maneuver_cost(self, cg_height_m: float, maneuver: str, controller: str) -> ManeuverCost:
        for m in self.maneuvers:
            if (math.isclose(m.cg_height_m, cg_height_m, rel_tol=0.0, abs_tol=_HEIGHT_ATOL_M)
                    and m.maneuver == maneuver and m.controller == controller):
                return m
        raise KeyError((cg_height_m, maneuver, controller))

    def drive_cost(self, cg_height_m: float, controller: str) -> DriveCost:
        for m in self.drives:
            if math.isclose(m.cg_height_m, cg_height_m, rel_tol=0.0, abs_tol=_HEIGHT_ATOL_M) and m.controller == controller:
                return m
        raise KeyError((cg_height_m, controller))


# --------------------------------------------------------------------------- computing
def point_at_height(design, cg_height_m: float) -> GridPoint:
    """The grid point with CG height ``cg_height_m`` (m); with several roll stiffnesses or
    dampings on the grid, the softest, least damped one (i_k = i_c = 0, the worst case at that
    height, as ``worst_case_index`` reads the grid). SpecError naming the grid's heights if none has it."""
    for p in design.points:  # grid order: i_k = i_c = 0 comes first for each height
        if math.isclose(p.params.h, cg_height_m, rel_tol=0.0, abs_tol=_HEIGHT_ATOL_M):
            return p
    heights = sorted({p.params.h for p in design.points})
    raise SpecError(f"no grid point of {design.spec.name} has CG height {cg_height_m:g} m; the grid's heights are "
                    f"{', '.join(f'{h:g}' for h in heights)} m")


def _activation_text(spec) -> str:
    act = spec.controller.activation
    if act.law == "roll_ltr":
        return (f"roll_ltr (on at |LTR_hat| >= {act.on_level:g}, off below {act.off_level:g} after "
                f"{act.min_on_time_s:g} s)")
    return f"|a_y| > {spec.controller.activation_threshold_mps2:g} m/s^2 (eq. (13))"


def _run(design, points, profiles, *, duration_s: float, settings: LoopSettings) -> tuple[Trace, list[tuple]]:
    """Trace every (point, profile, controller) in one batch; the rows' (point, profile, controller, gain)."""
    spec = design.spec
    entries = design.gains.entries
    k_robust = float(entries[worst_case_index(spec)].gain)
    inputs = steering_inputs(profiles, steering_ratio=spec.vehicle.steering_ratio, time_step_s=spec.design.time_step_s,
                             duration_s=duration_s)
    rows = []
    for i, p in enumerate(points):
        for j in range(len(profiles)):
            for c in CONTROLLERS:
                k = {"none": 0.0, "proportional": float(entries[p.index].gain), "robust": k_robust}[c]
                rows.append((i, j, c, k))
    batch = Batch(plant=np.array([r[0] for r in rows], dtype=np.int64),
                  steering=np.array([r[1] for r in rows], dtype=np.int64),
                  speed_mps=np.full(len(rows), float(spec.limits.max_speed_mps)),
                  gain=np.array([r[3] for r in rows], dtype=np.float64))
    plants = plant_table(design.vehicle, [p.params for p in points])
    return trace_reference(plants, inputs, batch, settings=settings), rows


def braking_cost(design, cg_heights_m: Sequence[float], *, drive: OrdinaryDrive = OrdinaryDrive()) -> BrakingCost:
    """The braking cost of ``design`` on the standard maneuvers and in the ordinary drive.

    Parameters
    ----------
    design : rolldesign.design.compose.Design
        With a gain table (a spec with a ``design`` section).
    cg_heights_m : sequence of float
        True CG heights, m; each must be a height of the grid (the true vehicle is that grid point).
    drive : OrdinaryDrive
        The ordinary drive (default: 0.2 Hz, 20 deg, 20 s).

    Returns
    -------
    BrakingCost

    Raises
    ------
    SpecError
        No gain table, no height given, or a height not on the grid.
    """
    spec = design.spec
    if design.gains is None or spec.design is None:
        raise SpecError(f"{spec.name} has no `design` section: no gains whose braking to compare")
    heights = tuple(float(h) for h in cg_heights_m)
    if not heights:
        raise SpecError("no CG height to compare at")
    points = [point_at_height(design, h) for h in heights]
    settings = LoopSettings.from_spec(spec)
    dt = float(spec.design.time_step_s)
    amp = float(spec.limits.max_steering_wheel_angle_deg)
    horizon = max(float(spec.design.duration_s),
                  max(maneuver_end_time(m, amp) for _, m in STANDARD_MANEUVERS) + _AFTER_END_S)

    tr, rows = _run(design, points, [(m, amp) for _, m in STANDARD_MANEUVERS], duration_s=horizon, settings=settings)
    u = np.abs(tr.u_n[:, :-1])  # u_k starts step k; the last sample starts none
    lost = tr.speed_mps[:, 0] - tr.speed_mps[:, -1]
    impulse = np.sum(u, axis=1) * dt
    if settings.speed_dynamics == "braking":
        # m dv/dt = -|u| integrated by the RK4 stages: m x the speed lost is the impulse of the loop
        # (module docstring), while the speed stays off the floor where the kernel stops braking
        # the car (v is non-increasing, so its last value is its least).
        exact = tr.speed_mps[:, -1] > 2.0 * MIN_SPEED_MPS
        impulse = np.where(exact, design.vehicle.m * lost, impulse)
    man = tuple(
        ManeuverCost(cg_height_m=points[i].params.h, maneuver=STANDARD_MANEUVERS[j][0], controller=c, gain=k,
                     peak_abs_ltr=float(np.max(np.abs(tr.ltr[s]))), peak_brake_force_n=float(np.max(u[s])),
                     brake_impulse_ns=float(impulse[s]), braking_time_s=float(np.count_nonzero(u[s]) * dt),
                     speed_lost_mps=float(lost[s]))
        for s, (i, j, c, k) in enumerate(rows))

    tr, rows = _run(design, points, [(drive.maneuver, drive.amplitude_deg)], duration_s=drive.duration_s,
                    settings=settings)
    u = np.abs(tr.u_n[:, :-1])
    drives = tuple(
        DriveCost(cg_height_m=points[i].params.h, controller=c, gain=k,
                  braking_time_s=float(np.count_nonzero(u[s]) * dt),
                  peak_abs_ay_mps2=float(np.max(np.abs(tr.ay_mps2[s]))), peak_abs_ltr=float(np.max(np.abs(tr.ltr[s]))),
                  speed_lost_mps=float(tr.speed_mps[s, 0] - tr.speed_mps[s, -1]))
        for s, (i, _, c, k) in enumerate(rows))

    return BrakingCost(spec_name=spec.name, heights_m=tuple(p.params.h for p in points),
                       speed_mps=float(spec.limits.max_speed_mps), amplitude_deg=amp,
                       activation=_activation_text(spec), speed_dynamics=settings.speed_dynamics,
                       max_brake_force_n=settings.max_brake_force_n, time_step_s=dt, maneuver_duration_s=horizon,
                       drive=drive, maneuvers=man, drives=drives)


# --------------------------------------------------------------------------- tables
MANEUVER_COLUMNS = ("h [m]", "maneuver", "peak |LTR| none", "peak |LTR| adaptive", "peak |LTR| robust",
                    "peak brake adaptive [N]", "peak brake robust [N]", "impulse adaptive [N s]",
                    "impulse robust [N s]", "speed lost adaptive [m/s]", "speed lost robust [m/s]")
DRIVE_COLUMNS = ("h [m]", "peak |a_y| [m/s^2]", "peak |LTR| none", "braking adaptive [s]", "braking robust [s]",
                 "K adaptive [N/(m/s^2)]", "K robust [N/(m/s^2)]")


def maneuver_rows(cost: BrakingCost) -> list[list[str]]:
    """The maneuver table as text cells (``MANEUVER_COLUMNS``), one row per (height, maneuver)."""
    out = []
    for h in cost.heights_m:
        for name, _ in STANDARD_MANEUVERS:
            n, a, r = (cost.maneuver_cost(h, name, c) for c in CONTROLLERS)
            out.append([f"{h:.2f}", name, f"{n.peak_abs_ltr:.4f}", f"{a.peak_abs_ltr:.4f}", f"{r.peak_abs_ltr:.4f}",
                        f"{a.peak_brake_force_n:.0f}", f"{r.peak_brake_force_n:.0f}", f"{a.brake_impulse_ns:.0f}",
                        f"{r.brake_impulse_ns:.0f}", f"{a.speed_lost_mps:.2f}", f"{r.speed_lost_mps:.2f}"])
    return out


def drive_rows(cost: BrakingCost) -> list[list[str]]:
    """The ordinary-drive table as text cells (``DRIVE_COLUMNS``), one row per height; peak |a_y|
    is the largest of the three runs."""
    out = []
    for h in cost.heights_m:
        n, a, r = (cost.drive_cost(h, c) for c in CONTROLLERS)
        ay = max(n.peak_abs_ay_mps2, a.peak_abs_ay_mps2, r.peak_abs_ay_mps2)
        out.append([f"{h:.2f}", f"{ay:.2f}", f"{n.peak_abs_ltr:.4f}", f"{a.braking_time_s:.3f}",
                    f"{r.braking_time_s:.3f}", f"{a.gain:.1f}", f"{r.gain:.1f}"])
    return out

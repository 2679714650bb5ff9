"""Closed-loop simulations of one maneuver for several controllers (the stage behind
``rolldesign simulate`` and the report): the true vehicle, the sampled controllers of
``rolldesign.sim.controllers`` in ``closedloop.simulate``, every signal, and the metrics.

One ``Case`` is one scenario: a maneuver of the spec (or of the library, ``LIBRARY_MANEUVERS``:
every profile of docs/maneuvers.md with its defaults) at an amplitude (a fraction of
``limits.max_steering_wheel_angle_deg``), entered at a speed, driven by a true vehicle
(``RollParams``: on the grid or not; ``rolldesign simulate`` defaults to ``worst_case_truth``). Each controller of the list runs it with the same sensors
(same seed, so the same noise). Integration: ``closedloop.simulate`` (RK4, the brake force held
over each step) with the largest step <= ``design.time_step_s`` that divides the estimator's
sample time, so the controllers sample exactly at ``n Ts``; speed law ``design.speed_dynamics``
and actuator limit ``controller.max_brake_force_n`` as in the design.

Metrics (``Metrics``): peak |LTR_d| and its time; RMS over the whole run of the roll angle, roll
rate, LTR_d, yaw rate and sideslip (the LMI paper's Table 1 statistics); peak and RMS brake force
and the brake impulse (integral of |u| dt); speed lost; and the estimator: the right model (the
grid point nearest the true vehicle on every axis, ``controllers.nearest_grid_index``), the time
from the maneuver start until the estimator selects it for the rest of the run ("time to the right
model"; None if it is not selected at the end), and the fraction of the time after the start in
which the right model was selected.

``monte_carlo`` repeats the adaptive run with seeds ``seed, seed + 1, ...`` and counts how often
the estimator ends on the right model. ``summary_table`` and ``summary_lines`` give the terminal's
summary (a row per metric, a column per controller, values over a limit flagged ``!``);
``summary_rows`` the report's (a row per controller).
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign.sim.closedloop import ClosedLoopResult, rms, simulate
from rolldesign.sim.controllers import ControllerChoice, SampledController, Sensors, grid_heights, nearest_grid_index
from rolldesign.errors import SpecError
from rolldesign.sim.maneuvers import steering_wheel_deg
from rolldesign.model.vehicle import RollParams
from rolldesign.spec.schema import DoubleLaneChange, Elk, Fishhook, JTurn, Sine, SineWithDwell, StepSteer

# (steps done, steps in all) after every chunk of simulated steps; for a progress bar.
Progress = Callable[[int, int], None]
_PROGRESS_EVERY = 250  # steps between progress reports


@dataclass(frozen=True)
class Case:
    """One scenario.

    Attributes
    ----------
    maneuver : str
        Key of ``spec.maneuvers``.
    amplitude_deg : float
        Peak steering-wheel angle, deg.
    speed_mps : float
        Entry speed, m/s.
    truth : RollParams
        The true vehicle's CG height (m), roll stiffness (N m/rad), roll damping (N m s/rad).
    duration_s : float
        Run length, s.
    time_step_s : float
        Integration step, s (divides the estimator's sample time; ``integration_step``).
    profile : a maneuver of ``spec.schema`` (``StepSteer`` ... ``Recorded``) or None
        The steering profile; None: ``spec.maneuvers[maneuver]``. ``make_case`` sets it (the
        spec's maneuver of that name, else the library's, ``LIBRARY_MANEUVERS``).
    library : bool
        The profile is a library maneuver with its defaults, not one of the spec's.
    """

    maneuver: str
    amplitude_deg: float
    speed_mps: float
    truth: RollParams
    duration_s: float
    time_step_s: float
    profile: object = None
    library: bool = False


@dataclass(frozen=True)
class Metrics:
    """Summary of one run (units in the names; RMS over every sample of the run)."""

    peak_abs_ltr: float
    t_peak_ltr_s: float
    rms_roll_angle_rad: float
    rms_roll_rate_radps: float
    rms_ltr: float
    rms_yaw_rate_radps: float
    rms_sideslip_rad: float
    peak_brake_force_n: float
    rms_brake_force_n: float
    brake_impulse_ns: float
    speed_lost_mps: float
    final_speed_mps: float
    right_model: int
    final_model: int
    time_to_right_model_s: float | None  # since the maneuver start; None: not selected at the end
    first_right_model_s: float | None  # first selection of the right model, since the start
    fraction_right_after_start: float


@dataclass(frozen=True)
class Run:
    """One controller on one case: every signal (``n + 1`` samples, aligned with ``result.t``).

    Attributes
    ----------
    controller : ControllerChoice
    result : closedloop.ClosedLoopResult
    steering_wheel_deg : (n + 1,) ndarray, deg
    ay_measured : (n + 1,) ndarray, m/s^2
        The sensor value of the sample in force (bias and noise included).
    phi_measured : (n + 1,) ndarray, rad
    selected : (n + 1,) int ndarray
        The estimator's selected model after the sample in force.
    cost_j : (n + 1, M) ndarray
        Costs (9) of every model after the sample in force.
    metrics : Metrics
    """

    controller: ControllerChoice
    result: ClosedLoopResult
    steering_wheel_deg: np.ndarray
    ay_measured: np.ndarray
    phi_measured: np.ndarray
    selected: np.ndarray
    cost_j: np.ndarray
    metrics: Metrics

    @property
    def label(self) -> str:
        return self.controller.label


@dataclass(frozen=True)
class Simulation:
    """Every controller on one case.

    Attributes
    ----------
    case : Case
    sensors : Sensors
    runs : tuple of Run
    grid_h : (M,) ndarray, m
        CG height of every model (the CG estimate of a selected index).
    right_model : int
    maneuver_start_s : float
    """

    case: Case
    sensors: Sensors
    runs: tuple[Run, ...]
    grid_h: np.ndarray
    right_model: int
    maneuver_start_s: float

    def run(self, label: str) -> Run:
        for r in self.runs:
            if r.label == label:
                return r
        raise KeyError(label)


@dataclass(frozen=True)
class MonteCarlo:
    """Seeded repetitions of one controller with noisy sensors.

    Attributes
    ----------
    controller : str
    seeds : (n,) int ndarray
    final_model : (n,) int ndarray
    right_model : int
    time_to_right_model_s : (n,) ndarray, s (NaN where the run did not end on the right model)
    fraction_right_after_start : (n,) ndarray
    peak_abs_ltr : (n,) ndarray
    """

    controller: str
    seeds: np.ndarray
    final_model: np.ndarray
    right_model: int
    time_to_right_model_s: np.ndarray
    fraction_right_after_start: np.ndarray
    peak_abs_ltr: np.ndarray

    @property
    def n_right(self) -> int:
        return int(np.sum(self.final_model == self.right_model))


# --------------------------------------------------------------------------- set-up
def integration_step(design_step_s: float, sample_time_s: float) -> float:
    """The largest step <= ``design_step_s`` that divides ``sample_time_s`` (s)."""
    n = max(1, math.ceil(sample_time_s / design_step_s - 1e-9))
    return sample_time_s / n


def default_truth(spec) -> RollParams:
    """The true vehicle of ``make_case`` when none is given: grid point 0 (lowest CG, first
    stiffness and damping). For specs/mmst_table2.yaml this is the paper's Table 2 car
    (h = 0.5 m), the car of its elk test (section 4, Fig. 4-7). ``rolldesign simulate`` defaults
    to ``worst_case_truth`` instead."""
    from rolldesign.spec.grid import grid_axes

    hs, ks, cs = grid_axes(spec)
    return RollParams(h=hs[0], k=ks[0], c=cs[0])


def worst_case_truth(spec) -> RollParams:
    """The worst case of the grid (``spec.grid.worst_case_index``: highest CG, softest and least
    damped suspension; the robust gain's design point and the estimator's initial model): the
    true vehicle of ``rolldesign simulate`` when no ``--cg-height`` etc. is given."""
    from rolldesign.spec.grid import grid_points, worst_case_index

    return grid_points(spec)[worst_case_index(spec)].params


# The maneuver library: every parametric profile of docs/maneuvers.md with its defaults, usable by
# its type name (``--maneuver fishhook``) without a `maneuvers:` entry in the spec. A spec's own
# maneuver of the same name takes precedence. (``recorded`` needs a file, so it is not here.)
LIBRARY_MANEUVERS = {
    "step_steer": StepSteer, "sine": Sine, "elk": Elk, "double_lane_change": DoubleLaneChange,
    "fishhook": Fishhook, "sine_with_dwell": SineWithDwell, "j_turn": JTurn,
}

# The fastest entry speed simulated: the cap of limits.max_speed_mps (360 km/h).
MAX_SPEED_MPS = 100.0


def library_maneuver(name: str):
    """The library's maneuver ``name`` (a type of docs/maneuvers.md) with every parameter at its
    default; KeyError if there is none."""
    return LIBRARY_MANEUVERS[name](type=name)


def resolve_maneuver(spec, name: str):
    """``(profile, from_library)``: the spec's maneuver ``name``, else the library's; SpecError
    naming both lists (and a near miss) if neither has it."""
    if name in spec.maneuvers:
        return spec.maneuvers[name], False
    if name in LIBRARY_MANEUVERS:
        return library_maneuver(name), True
    import difflib

    known = ", ".join(sorted(spec.maneuvers)) or "none"
    near = difflib.get_close_matches(name, list(spec.maneuvers) + list(LIBRARY_MANEUVERS), n=1, cutoff=0.6)
    hint = f" (did you mean {near[0]!r}?)" if near else ""
    raise SpecError(f"unknown maneuver {name!r}{hint}: the spec's maneuvers are {known}; the library's "
                    f"(docs/maneuvers.md, with their defaults) are {', '.join(LIBRARY_MANEUVERS)}")


def maneuver_of(spec, case: Case):
    """The steering profile of ``case`` (``Case.profile``, or the spec's maneuver of its name)."""
    return case.profile if case.profile is not None else spec.maneuvers[case.maneuver]


def make_case(spec, maneuver: str, *, fraction: float = 1.0, speed_mps: float | None = None,
              truth: RollParams | None = None, duration_s: float | None = None) -> Case:
    """A ``Case`` with the spec's defaults: the maneuver of the spec named ``maneuver``, else the
    library's (``resolve_maneuver``), amplitude ``fraction x limits.max_steering_wheel_angle_deg``,
    speed ``limits.max_speed_mps``, truth ``default_truth``, duration ``design.duration_s`` (10 s
    without a design section), step from ``design.time_step_s`` (1 ms without one)."""
    from rolldesign.spec.checks import kmh

    profile, library = resolve_maneuver(spec, maneuver)
    if not (0 < fraction <= 1):
        raise SpecError(f"--fraction must be in (0, 1], got {fraction:g}")
    d = spec.design
    speed = spec.limits.max_speed_mps if speed_mps is None else float(speed_mps)
    if not speed > 1.0:
        raise SpecError(f"--speed must exceed 1 m/s (the single-track model is singular at standstill), got {speed:g}")
    if speed > MAX_SPEED_MPS:
        meant = float(f"{speed / 3.6:.3g}")
        raise SpecError(f"--speed must be <= {MAX_SPEED_MPS:g} m/s ({kmh(MAX_SPEED_MPS)} km/h), got {speed:g} m/s "
                        f"({kmh(speed)} km/h); the speed is in m/s: for {speed:g} km/h give --speed {meant:g}")
    truth = default_truth(spec) if truth is None else truth
    if not (truth.h > 0 and truth.k > 0 and truth.c > 0):
        raise SpecError(f"the true vehicle needs h, k, c > 0, got h={truth.h:g} k={truth.k:g} c={truth.c:g}")
    if truth.k <= spec.vehicle.mass_kg * spec.vehicle.gravity_mps2 * truth.h:
        raise SpecError(f"the true vehicle (h={truth.h:g} m, k={truth.k:g} N m/rad) is statically roll-unstable: "
                        "k must exceed m g h")
    duration = (d.duration_s if d is not None else 10.0) if duration_s is None else float(duration_s)
    if not duration > 0:
        raise SpecError(f"--duration must be > 0, got {duration:g}")
    step = integration_step(d.time_step_s if d is not None else 1e-3, spec.estimator.sample_time_s)
    return Case(maneuver=maneuver, amplitude_deg=fraction * spec.limits.max_steering_wheel_angle_deg,
                speed_mps=speed, truth=truth, duration_s=duration, time_step_s=step, profile=profile,
                library=library)


def default_controllers(design) -> tuple[ControllerChoice, ...]:
    """none, and robust and adaptive if the spec has a gain table, and sliding if it has a
    sliding-mode design."""
    out = [ControllerChoice("none")]
    if design.gains is not None:
        out += [ControllerChoice("robust"), ControllerChoice("adaptive")]
    if design.sliding is not None:
        out.append(ControllerChoice("sliding"))
    return tuple(out)


def _tabulated_steering(maneuver, amplitude_deg: float, steering_ratio: float, dt: float, n: int):
    """The road-wheel angle (rad) at every RK4 stage time k dt / 2, looked up by index
    (evaluating the profile per call would cost more than the integration)."""
    t_half = np.arange(2 * n + 3) * (dt / 2.0)
    road = steering_wheel_deg(maneuver, t_half, amplitude_deg) * (math.pi / 180.0) / steering_ratio

    def steering(t: float) -> float:
        return float(road[int(round(t * 2.0 / dt))])

    return steering


# --------------------------------------------------------------------------- metrics
def _metrics(result: ClosedLoopResult, selected: np.ndarray, right: int, start_s: float, dt: float) -> Metrics:
    x, t = result.x, result.t
    altr = np.abs(result.ltr)
    k_peak = int(np.argmax(altr))
    after = t >= start_s
    wrong = np.flatnonzero(selected != right)
    if selected[-1] != right:
        settle = None
    else:
        k = 0 if wrong.size == 0 else int(wrong[-1]) + 1
        settle = max(float(t[k]) - start_s, 0.0)
    hits = np.flatnonzero(selected == right)
    first = None if hits.size == 0 else max(float(t[hits[0]]) - start_s, 0.0)
    u = result.u[:-1]  # u[k] is applied over [t_k, t_k+1); the last sample is not applied
    return Metrics(
        peak_abs_ltr=float(altr[k_peak]),
        t_peak_ltr_s=float(t[k_peak]),
        rms_roll_angle_rad=rms(x[:, 3]),
        rms_roll_rate_radps=rms(x[:, 2]),
        rms_ltr=rms(result.ltr),
        rms_yaw_rate_radps=rms(x[:, 1]),
        rms_sideslip_rad=rms(x[:, 0]),
        peak_brake_force_n=float(np.max(np.abs(u))) if u.size else 0.0,
        rms_brake_force_n=rms(u) if u.size else 0.0,
        brake_impulse_ns=float(np.sum(np.abs(u)) * dt),
        speed_lost_mps=float(result.v[0] - result.v[-1]),
        final_speed_mps=float(result.v[-1]),
        right_model=int(right),
        final_model=int(selected[-1]),
        time_to_right_model_s=settle,
        first_right_model_s=first,
        fraction_right_after_start=float(np.mean(selected[after] == right)) if np.any(after) else 0.0,
    )


# --------------------------------------------------------------------------- running
def run_one(design, case: Case, choice: ControllerChoice, sensors: Sensors, *,
            progress: Callable[[int], None] | None = None) -> Run:
    """Simulate ``choice`` on ``case``. ``progress(steps)`` is called every few hundred steps
    with the number of steps done since the previous call."""
    spec = design.spec
    man = maneuver_of(spec, case)
    dt = case.time_step_s
    n = int(round(case.duration_s / dt))
    ts = spec.estimator.sample_time_s
    per_sample = int(round(ts / dt))
    if not math.isclose(per_sample * dt, ts, rel_tol=1e-9):
        raise SpecError(f"the integration step {dt:g} s must divide estimator.sample_time_s = {ts:g} s")
    ctrl = SampledController(choice, design, sensors, steps_per_sample=per_sample)
    controller = ctrl
    reported = [0]
    if progress is not None:
        def controller(t, x, v, a_y):  # a thin wrapper that reports progress
            u = ctrl(t, x, v, a_y)
            if len(ctrl.selected) - reported[0] >= _PROGRESS_EVERY:
                progress(len(ctrl.selected) - reported[0])
                reported[0] = len(ctrl.selected)
            return u
    d = spec.design
    result = simulate(
        design.vehicle, case.truth, speed_mps=case.speed_mps,
        steering=_tabulated_steering(man, case.amplitude_deg, spec.vehicle.steering_ratio, dt, n),
        controller=controller, duration_s=n * dt, time_step_s=dt,
        speed_dynamics=d.speed_dynamics if d is not None else "braking",
        max_brake_force_n=spec.controller.max_brake_force_n,
    )
    if progress is not None and len(ctrl.selected) > reported[0]:
        progress(len(ctrl.selected) - reported[0])
    selected = np.array(ctrl.selected, dtype=np.int64)
    right = nearest_grid_index(spec, case.truth)
    return Run(
        controller=choice,
        result=result,
        steering_wheel_deg=steering_wheel_deg(man, result.t, case.amplitude_deg),
        ay_measured=np.array(ctrl.ay_measured),
        phi_measured=np.array(ctrl.phi_measured),
        selected=selected,
        cost_j=np.array(ctrl.cost_j),
        metrics=_metrics(result, selected, right, man.start_time_s, dt),
    )


def steps_of(case: Case) -> int:
    """Integration steps (controller calls) of one run of ``case``."""
    return int(round(case.duration_s / case.time_step_s)) + 1


def run_case(design, case: Case, controllers: Sequence[ControllerChoice], sensors: Sensors, *,
             progress: Progress | None = None) -> Simulation:
    """Run every controller on ``case``.

    Parameters
    ----------
    design : design.Design
    case : Case
    controllers : sequence of ControllerChoice
        Labels must be distinct.
    sensors : Sensors
        The same for every controller (same seed, same noise sequence).
    progress : callable ``(done, total)`` or None
        Called every few hundred steps with the steps done so far over all controllers.

    Returns
    -------
    Simulation
    """
    labels = [c.label for c in controllers]
    if len(set(labels)) != len(labels):
        raise SpecError(f"controllers listed twice: {', '.join(labels)}")
    if not controllers:
        raise SpecError("no controller to simulate")
    total = steps_of(case) * len(controllers)
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        progress(min(done[0], total), total)

    runs = tuple(run_one(design, case, c, sensors, progress=tick if progress else None) for c in controllers)
    return Simulation(case=case, sensors=sensors, runs=runs, grid_h=grid_heights(design.points),
                      right_model=nearest_grid_index(design.spec, case.truth),
                      maneuver_start_s=float(maneuver_of(design.spec, case).start_time_s))


def monte_carlo(design, case: Case, sensors: Sensors, n_runs: int, *, controller: ControllerChoice | None = None,
                progress: Progress | None = None) -> MonteCarlo:
    """Repeat one controller (default ``adaptive``) with seeds ``sensors.seed + i``, i < n_runs."""
    if n_runs < 1:
        raise SpecError(f"--monte-carlo must be >= 1, got {n_runs}")
    choice = controller or ControllerChoice("adaptive")
    total = steps_of(case) * n_runs
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        progress(min(done[0], total), total)

    seeds, final, ttr, frac, peak = [], [], [], [], []
    for i in range(n_runs):
        s = Sensors(noise_std_ay_mps2=sensors.noise_std_ay_mps2, noise_std_phi_rad=sensors.noise_std_phi_rad,
                    bias_ay_mps2=sensors.bias_ay_mps2, bias_phi_rad=sensors.bias_phi_rad, seed=sensors.seed + i)
        m = run_one(design, case, choice, s, progress=tick if progress else None).metrics
        seeds.append(s.seed)
        final.append(m.final_model)
        ttr.append(math.nan if m.time_to_right_model_s is None else m.time_to_right_model_s)
        frac.append(m.fraction_right_after_start)
        peak.append(m.peak_abs_ltr)
    return MonteCarlo(controller=choice.label, seeds=np.array(seeds), final_model=np.array(final),
                      right_model=nearest_grid_index(design.spec, case.truth),
                      time_to_right_model_s=np.array(ttr), fraction_right_after_start=np.array(frac),
                      peak_abs_ltr=np.array(peak))


# --------------------------------------------------------------------------- output
def _fmt(x: float) -> str:
    # 10 significant digits: below the integration error, and a third of repr's size (a 10 s run
    # of four controllers is 40 000 rows).
    return f"{x:.10g}"


def csv_text(sim: Simulation) -> str:
    """Every signal of every run, one row per (controller, sample), comma-separated.

    Columns: controller, t_s, steering_wheel_deg, delta_rad, beta_rad, psi_dot_radps,
    phi_dot_radps, phi_rad, a_y_mps2, a_y_measured_mps2, phi_measured_rad, ltr, u_n, v_mps,
    selected_model, selected_h_m, J_0 .. J_{M-1} (costs (9)).
    """
    m = len(sim.grid_h)
    head = ["controller", "t_s", "steering_wheel_deg", "delta_rad", "beta_rad", "psi_dot_radps", "phi_dot_radps",
            "phi_rad", "a_y_mps2", "a_y_measured_mps2", "phi_measured_rad", "ltr", "u_n", "v_mps", "selected_model",
            "selected_h_m"] + [f"J_{i}" for i in range(m)]
    out = io.StringIO()
    out.write(",".join(head) + "\n")
    for run in sim.runs:
        r = run.result
        cols = np.column_stack([r.t, run.steering_wheel_deg, r.delta, r.x, r.a_y, run.ay_measured,
                                run.phi_measured, r.ltr, r.u, r.v])
        h = sim.grid_h[run.selected]
        for k in range(len(r.t)):
            row = [_fmt(v) for v in cols[k]] + [str(int(run.selected[k])), _fmt(h[k])]
            row += [_fmt(v) for v in run.cost_j[k]]
            out.write(run.label + "," + ",".join(row) + "\n")
    return out.getvalue()


def _opt(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


SUMMARY_COLUMNS = ("controller", "peak |LTR|", "t peak [s]", "RMS roll [deg]", "RMS roll rate [deg/s]", "RMS LTR",
                   "RMS yaw rate [deg/s]", "RMS sideslip [deg]", "peak brake [N]", "brake impulse [N s]",
                   "speed lost [m/s]", "model at end (h [m])", "time to right model [s]")


def summary_rows(sim: Simulation) -> list[list[str]]:
    """The summary table, one row per controller, as text cells (``SUMMARY_COLUMNS``)."""
    rows = []
    deg = 180.0 / math.pi
    for run in sim.runs:
        m = run.metrics
        rows.append([
            run.label, f"{m.peak_abs_ltr:.4f}", f"{m.t_peak_ltr_s:.3f}", f"{m.rms_roll_angle_rad * deg:.3f}",
            f"{m.rms_roll_rate_radps * deg:.3f}", f"{m.rms_ltr:.4f}", f"{m.rms_yaw_rate_radps * deg:.3f}",
            f"{m.rms_sideslip_rad * deg:.3f}", f"{m.peak_brake_force_n:.0f}", f"{m.brake_impulse_ns:.0f}",
            f"{m.speed_lost_mps:.2f}", f"{m.final_model} ({sim.grid_h[m.final_model]:g})",
            _opt(m.time_to_right_model_s, ".3f"),
        ])
    return rows


def text_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table, columns padded to their widest cell (first column left-aligned)."""
    cells = [list(columns)] + [list(r) for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]

    def line(r):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))

    return "\n".join([line(cells[0]), "  ".join("-" * w for w in widths)] + [line(r) for r in cells[1:]])


@dataclass(frozen=True)
class SummaryTable:
    """The terminal's summary: one row per metric, one column per controller (the transpose of
    ``summary_rows``, so that four controllers fit 100 columns), every cell text.

    Attributes
    ----------
    header : tuple of str
        ``("", label, label, ...)``.
    rows : tuple of tuple of str
        The metric's name, then its value per controller. A value over its limit ends in ``!``,
        every other value (and label) in a space, so that the digits stay aligned.
    flagged : tuple of tuple of bool
        Per cell of ``rows``: over its limit.
    notes : tuple of str
        What ``!`` means in this table (empty if nothing is flagged).
    """

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    flagged: tuple[tuple[bool, ...], ...]
    notes: tuple[str, ...]


def summary_table(sim: Simulation, spec) -> SummaryTable:
    """The summary of ``sim`` for the terminal, values over a limit flagged: peak |LTR_d| above
    ``limits.ltr_limit``, peak brake force above what the tyres give, F_max = mu m g / 2
    (``over_brake_capacity``). The brake force is the differential brake force u (the brakes of one
    side), in kN."""
    deg = 180.0 / math.pi
    limit = spec.limits.ltr_limit
    cap, over = over_brake_capacity(sim, spec)
    over_labels = {label for label, _ in over}
    runs = sim.runs

    def row(name, fmt, flag=None):
        # Every value ends in "!" (over its limit) or a space, so the digits of a column align.
        flags = [bool(flag(r)) if flag is not None else False for r in runs]
        return (name, *(fmt(r) + ("!" if f else " ") for r, f in zip(runs, flags))), (False, *flags)

    spec_rows = [
        row("peak |LTR|", lambda r: f"{r.metrics.peak_abs_ltr:.4f}", lambda r: r.metrics.peak_abs_ltr > limit),
        row("t of peak |LTR| [s]", lambda r: f"{r.metrics.t_peak_ltr_s:.3f}"),
        row("RMS roll [deg]", lambda r: f"{r.metrics.rms_roll_angle_rad * deg:.3f}"),
        row("RMS roll rate [deg/s]", lambda r: f"{r.metrics.rms_roll_rate_radps * deg:.3f}"),
        row("RMS LTR", lambda r: f"{r.metrics.rms_ltr:.4f}"),
        row("RMS yaw rate [deg/s]", lambda r: f"{r.metrics.rms_yaw_rate_radps * deg:.3f}"),
        row("RMS sideslip [deg]", lambda r: f"{r.metrics.rms_sideslip_rad * deg:.3f}"),
        row("peak brake force [kN]", lambda r: f"{r.metrics.peak_brake_force_n / 1000.0:.2f}",
            lambda r: r.label in over_labels),
        row("brake impulse [kN s]", lambda r: f"{r.metrics.brake_impulse_ns / 1000.0:.2f}"),
        row("speed lost [m/s]", lambda r: f"{r.metrics.speed_lost_mps:.2f}"),
        row("model at end (h [m])", lambda r: f"{r.metrics.final_model} ({sim.grid_h[r.metrics.final_model]:g})"),
        row("time to right model [s]", lambda r: _opt(r.metrics.time_to_right_model_s, ".3f")),
    ]
    rows = tuple(r for r, _ in spec_rows)
    flagged = tuple(f for _, f in spec_rows)
    notes = []
    if any(r.metrics.peak_abs_ltr > limit for r in runs):
        notes.append(f"peak |LTR| above limits.ltr_limit = {limit:g}")
    if over_labels:
        mu = spec.vehicle.tyre_road_friction
        notes.append(f"peak brake force above what the tyres give, F_max = mu m g / 2 = {cap / 1000.0:.2f} kN "
                     f"(mu = {mu:g})")
    return SummaryTable(header=("", *(f"{r.label} " for r in runs)), rows=rows, flagged=flagged,
                        notes=tuple(f"! {n}" for n in notes))


def summary_lines(table: SummaryTable, *, width: int = 100, flag_style: Callable[[str], str] | None = None
                  ) -> list[str]:
    """``table`` as text lines of at most ``width`` columns: metric names left, values right-aligned;
    if the controllers do not fit side by side, the columns are split into several tables, each
    with the metric names. ``flag_style`` (e.g. red on a terminal) wraps each flagged cell after
    it is padded, so the alignment holds; without it the ``!`` alone marks them."""
    n = len(table.header)
    cells = [table.header] + list(table.rows)
    flags = [(False,) * n] + list(table.flagged)
    widths = [max(len(r[i]) for r in cells) for i in range(n)]
    chunks, cur, used = [], [], widths[0]
    for i in range(1, n):
        if cur and used + 2 + widths[i] > width:
            chunks.append(cur)
            cur, used = [], widths[0]
        cur.append(i)
        used += 2 + widths[i]
    if cur:
        chunks.append(cur)
    out: list[str] = []
    for c, cols in enumerate(chunks):
        if c:
            out.append("")
        for j, (r, f) in enumerate(zip(cells, flags)):
            parts = [r[0].ljust(widths[0])]
            for i in cols:
                text = r[i].rjust(widths[i])
                parts.append(flag_style(text) if (f[i] and flag_style is not None) else text)
            out.append("  ".join(parts).rstrip() if flag_style is None else "  ".join(parts))
            if j == 0:
                out.append("  ".join("-" * widths[i] for i in [0, *cols]))
    return out + list(table.notes)


def over_brake_capacity(sim: Simulation, spec) -> tuple[float, tuple[tuple[str, float], ...]]:
    """The tyres' differential brake capacity F_max = mu m g / 2 (N, ``gains.brake_capacity_n``) and
    the runs whose peak brake force exceeds it (by more than ``summary.BRAKE_RTOL``): ``(F_max,
    ((controller label, peak |u| in N), ...))`` in run order. The simulation limits |u| only to
    ``controller.max_brake_force_n``, as the design does."""
    from rolldesign.analysis.summary import BRAKE_RTOL
    from rolldesign.design.gains import brake_capacity_n

    cap = brake_capacity_n(spec)
    over = tuple((run.label, run.metrics.peak_brake_force_n) for run in sim.runs
                 if run.metrics.peak_brake_force_n > cap * (1.0 + BRAKE_RTOL))
    return cap, over


def describe_case(sim: Simulation, spec) -> str:
    """One line naming the case: maneuver, amplitude, speed, true vehicle, right model, sensors."""
    c, s = sim.case, sim.sensors
    right = sim.right_model
    sens = "ideal sensors"
    if s.noisy or s.bias_ay_mps2 or s.bias_phi_rad:
        sens = (f"sensors: a_y noise {s.noise_std_ay_mps2:g} m/s^2, bias {s.bias_ay_mps2:g} m/s^2; roll noise "
                f"{math.degrees(s.noise_std_phi_rad):g} deg, bias {math.degrees(s.bias_phi_rad):g} deg; seed {s.seed}")
    from rolldesign.spec.checks import kmh

    lib = " (the library's, with its defaults: docs/maneuvers.md)" if c.library else ""
    return (f"{spec.name}: '{c.maneuver}'{lib} at {c.amplitude_deg:g} deg (steering wheel), {c.speed_mps:g} m/s "
            f"({kmh(c.speed_mps)} km/h), {c.duration_s:g} s (step {c.time_step_s:g} s); true vehicle "
            f"h={c.truth.h:g} m k={c.truth.k:g} c={c.truth.c:g}; right model {right} (h={sim.grid_h[right]:g} m); "
            f"{sens}")


def monte_carlo_text(mc: MonteCarlo, grid_h: np.ndarray) -> str:
    """A summary paragraph of a Monte Carlo run."""
    n = len(mc.seeds)
    ok = np.isfinite(mc.time_to_right_model_s)
    counts = {int(i): int(np.sum(mc.final_model == i)) for i in np.unique(mc.final_model)}
    ends = ", ".join(f"{i} (h={grid_h[i]:g}): {c}" for i, c in sorted(counts.items()))
    t = (f"time to it median {np.median(mc.time_to_right_model_s[ok]):.3f} s, max "
         f"{np.max(mc.time_to_right_model_s[ok]):.3f} s" if ok.any() else "never selected at the end")
    return (f"Monte Carlo ({mc.controller}, seeds {mc.seeds[0]}..{mc.seeds[-1]}): right model "
            f"{mc.right_model} (h={grid_h[mc.right_model]:g}) selected at the end in {mc.n_right} of {n} runs; {t}; "
            f"models at the end: {ends}; right model in force {100 * np.mean(mc.fraction_right_after_start):.1f} % "
            f"of the time after the start; peak |LTR| {np.min(mc.peak_abs_ltr):.4f} .. {np.max(mc.peak_abs_ltr):.4f}")


def monte_carlo_csv(mc: MonteCarlo, grid_h: np.ndarray) -> str:
    """One row per Monte Carlo run: seed, final model and its h, whether it is the right one,
    time to the right model (empty if not selected at the end), fraction of the time after the
    start with the right model, peak |LTR_d|."""
    lines = ["seed,final_model,final_h_m,right_model,right,time_to_right_model_s,fraction_right_after_start,"
             "peak_abs_ltr"]
    for i in range(len(mc.seeds)):
        t = mc.time_to_right_model_s[i]
        lines.append(",".join([str(int(mc.seeds[i])), str(int(mc.final_model[i])), _fmt(grid_h[mc.final_model[i]]),
                               str(mc.right_model), str(int(mc.final_model[i] == mc.right_model)),
                               "" if not np.isfinite(t) else _fmt(t), _fmt(mc.fraction_right_after_start[i]),
                               _fmt(mc.peak_abs_ltr[i])]))
    return "\n".join(lines) + "\n"

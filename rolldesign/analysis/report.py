"""The design report (a last stage beside the emitters): one self-contained HTML page per spec,
from the Design, its JSON artifact and closed-loop simulations; images embedded as base64 PNGs.

``report_content`` computes everything (values, no I/O). The page opens with the verdict: does
the design set hold at every grid point (the margins of ``summary.synth_summary``), what the
adversarial search of `verify` found (``verify_summary.VerifySummary``, run for the page or read
back from an earlier run's verify.json), how the closed loop does at the worst-case grid point,
with a table per grid point and the charts of the gain schedule and of peak |LTR_d| against CG
height (``report_plots``). Then the spec, the estimator bank, the gain table with its binding
scenarios, the LMI margins of the sliding-mode design, the paper reproductions (only for the
bundled paper specs, ``paper_of``: ``mmst_table2`` puts the MMST paper's table (14) beside the
gains and reruns its elk test on its car, ``lmi_bus`` the LMI paper's Table 1 beside
``slidingmode.paper_step_test``), the simulations of every maneuver of the spec for every
controller at the worst-case grid point (``spec.grid.worst_case_index``), the braking cost on the
standard maneuvers at the grid's lowest and highest CG height (``rolldesign.analysis.compare``,
with a chart), an estimator study (the right model for every true CG height of the grid, and a
seeded noise Monte Carlo), and the verify result. ``render_html`` gives it its shape (jinja2
template under ``rolldesign/analysis/report_templates/``).

Every number of a table that is in the JSON artifact is taken from the JSON (the emitted text
parsed back, so the page shows exactly what firmware gets) and its cell carries the JSON path and
the exact value (``data-json``, ``data-value``), so a test can check the page against the JSON.
A peak |LTR_d| above ``limits.ltr_limit`` (and a brake force above the tyres' capacity) is marked
(``Cell.over``, drawn red).
The page holds no date, host or absolute path: the same spec and tool version give the same bytes.
"""

from __future__ import annotations

import base64
import dataclasses
import functools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from rolldesign import __version__
from rolldesign.sim.controllers import ControllerChoice, Sensors, grid_heights

# MMST paper, table (14): |K| per CG height 0.50 .. 0.85 m (printed as negative gains; the paper's
# sign, docs/reproduction.md). shared/seeds/paper-mmst-adaptive-rollover.txt, section 4.
PAPER_TABLE14 = {0.50: 220.0, 0.55: 350.0, 0.60: 480.0, 0.65: 620.0, 0.70: 780.0, 0.75: 930.0, 0.80: 1100.0,
                 0.85: 1280.0}
# The bundled specs that reproduce a paper: their names, and the papers' vehicles (MMST paper
# Table 2; the LMI paper's car, specs/lmi_bus.yaml). A spec is the paper's case (``paper_of``) only
# with both: `rolldesign init` writes the Table 2 car under the user's own name, and a user's spec
# that kept a bundled name but describes another vehicle is not the paper's case either.
MMST_SPEC, LMI_SPEC = "mmst_table2", "lmi_bus"
PAPER_VEHICLES = {
    MMST_SPEC: {"mass_kg": 1300.0, "roll_inertia_kgm2": 400.0, "yaw_inertia_kgm2": 1200.0, "cg_to_front_axle_m": 1.2,
                "cg_to_rear_axle_m": 1.3, "track_width_m": 1.5, "cornering_stiffness_front_n_per_rad": 60000.0,
                "cornering_stiffness_rear_n_per_rad": 90000.0, "steering_ratio": 18.0},
    LMI_SPEC: {"mass_kg": 1320.0, "roll_inertia_kgm2": 358.2, "yaw_inertia_kgm2": 1268.0, "cg_to_front_axle_m": 1.08,
               "cg_to_rear_axle_m": 1.26, "track_width_m": 1.5, "cornering_stiffness_front_n_per_rad": 90320.0,
               "cornering_stiffness_rear_n_per_rad": 180600.0, "steering_ratio": 14.4},
}
# The MMST paper's elk test (section 4, Fig. 4-7) drives its car, h = 0.5 m.
PAPER_ELK_CG_HEIGHT_M = 0.5

# Noise of the report's Monte Carlo (typical automotive MEMS sensors sampled at 1 kHz; state the
# values on the page). Kept as defaults of ``report_content``, overridable from the CLI.
DEFAULT_NOISE_AY_MPS2 = 0.1
DEFAULT_NOISE_ROLL_DEG = 0.2
DEFAULT_MONTE_CARLO_RUNS = 10

Progress = Callable[[int, int], None]


# --------------------------------------------------------------------------- page model
@dataclass(frozen=True)
class Cell:
    """One table cell. ``json_path`` (dotted, list indices as numbers) and ``value`` (the JSON
    number's exact text) are set where the number comes from the JSON artifact; ``over``: the
    value exceeds a limit (``limits.ltr_limit``, or the tyres' brake capacity), drawn red."""

    text: str
    json_path: str = ""
    value: str = ""
    numeric: bool = False
    over: bool = False


@dataclass(frozen=True)
class Table:
    caption: str
    columns: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]


@dataclass(frozen=True)
class Image:
    caption: str
    png: bytes

    @property
    def src(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode("ascii")


@dataclass(frozen=True)
class Block:
    """One element of a section, in order: ``kind`` is "p", "h3", "table", "figures", "list" or
    "status" (a verdict line: ``status`` "ok", "warn", "fail" or "note")."""

    kind: str
    text: str = ""
    table: Table | None = None
    images: tuple[Image, ...] = ()
    items: tuple[str, ...] = ()
    status: str = ""


@dataclass(frozen=True)
class Section:
    id: str
    title: str
    blocks: tuple[Block, ...]


@dataclass(frozen=True)
class ReportContent:
    title: str
    subtitle: str
    sections: tuple[Section, ...]
    footer: str
    artifact: dict = field(repr=False)  # the JSON artifact, parsed


# --------------------------------------------------------------------------- cells
def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return str(x)
        if x == 0:
            return "0"
        return f"{x:.6g}"
    return str(x)


def _get(obj, path: str):
    for part in path.split("."):
        obj = obj[int(part)] if isinstance(obj, list) else obj[part]
    return obj


class _Json:
    """Cells from the parsed artifact."""

    def __init__(self, artifact: dict):
        self.a = artifact

    def cell(self, path: str, *, none_text: str = "-", limit: float | None = None, none_over: bool = False) -> Cell:
        """The JSON value at ``path``; ``over`` if it is a number above ``limit`` (or null with
        ``none_over``: an unstable loop's bound)."""
        v = _get(self.a, path)
        if v is None:
            return Cell(none_text, json_path=path, value="null", over=none_over)
        if isinstance(v, bool):
            return Cell(_fmt(v), json_path=path, value="true" if v else "false")
        if isinstance(v, (int, float)):
            return Cell(_fmt(v), json_path=path, value=repr(v), numeric=True,
                        over=limit is not None and v > limit)
        return Cell(str(v), json_path=path, value=str(v))

    def get(self, path: str):
        return _get(self.a, path)


def _c(x, numeric: bool | None = None, *, over: bool = False) -> Cell:
    return Cell(_fmt(x), numeric=isinstance(x, (int, float)) and not isinstance(x, bool) if numeric is None else numeric,
                over=over)


def _pk(x: float, limit: float) -> str:
    """A peak |LTR_d| in words: 4 decimals, 6 where 4 would round it onto the limit (1.0000 above
    1 reads as a contradiction), "inf (diverged)" for a diverged loop."""
    if not math.isfinite(x):
        return "inf (diverged)"
    return f"{x:.6f}" if x != limit and abs(x - limit) < 5e-5 else f"{x:.4f}"


def _status(status: str, text: str) -> Block:
    return Block("status", text=text, status=status)


def paper_of(spec) -> str | None:
    """``MMST_SPEC`` or ``LMI_SPEC`` if ``spec`` is that bundled paper spec (its name and the
    paper's vehicle, ``PAPER_VEHICLES``), else None: the page of any other spec says nothing of
    the papers' tables and tests (it cites the papers' equations, which are the method)."""
    ref = PAPER_VEHICLES.get(spec.name)
    if ref is None:
        return None
    veh = spec.vehicle.model_dump()
    same = all(math.isclose(float(veh[k]), v, rel_tol=1e-12, abs_tol=0.0) for k, v in ref.items())
    return spec.name if same else None


def _t(caption: str, columns: Sequence[str], rows) -> Block:
    return Block("table", table=Table(caption, tuple(columns), tuple(tuple(r) for r in rows)))


def _p(text: str) -> Block:
    return Block("p", text=text)


# --------------------------------------------------------------------------- sections
def _spec_section(d, j: _Json) -> Section:
    s = d.spec
    veh_keys = list(j.get("vehicle"))
    blocks = [
        _p(f"File {d.source_file}, SHA-256 of the canonical spec {d.spec_sha256}; rolldesign {__version__}."),
        _t("Vehicle (JSON vehicle.*)", ("key", "value"), [[_c(k), j.cell(f"vehicle.{k}")] for k in veh_keys]),
    ]
    rows = []
    for key, unit in (("cg_height_m", "m"), ("roll_stiffness_nm_per_rad", "N m/rad"),
                      ("roll_damping_nms_per_rad", "N m s/rad")):
        vals = j.get(f"grid.{key}")
        rows.append([_c(key), _c(len(vals)), j.cell(f"grid.{key}.0"), j.cell(f"grid.{key}.{len(vals) - 1}"),
                     _c(", ".join(_fmt(v) for v in vals))])
    blocks.append(_t(f"Uncertainty grid ({j.get('grid.n_models')} models; index = (i_h q + i_k) d + i_c)",
                     ("axis", "values", "first", "last", "all"), rows))
    lim, ctl = s.limits, s.controller
    rows = [
        [_c("limits.max_speed_mps"), _c(lim.max_speed_mps)],
        [_c("limits.max_steering_wheel_angle_deg"), _c(lim.max_steering_wheel_angle_deg)],
        [_c("limits.max_steering_wheel_rate_degps"), _c(lim.max_steering_wheel_rate_degps)],
        [_c("limits.ltr_limit"), j.cell("gains.ltr_limit") if d.gains is not None else _c(lim.ltr_limit)],
        [_c("controller.activation_threshold_mps2"),
         j.cell("gains.activation_threshold_mps2") if d.gains is not None else _c(ctl.activation_threshold_mps2)],
        [_c("controller.gain_sign"), j.cell("conventions.gain_sign")],
        [_c("controller.max_brake_force_n"), _c("unlimited" if ctl.max_brake_force_n is None else ctl.max_brake_force_n)],
    ]
    blocks.append(_t("Limits and controller", ("key", "value"), rows))
    design_set = set(s.design.maneuvers) if s.design is not None else set()
    rows = []
    for name, m in s.maneuvers.items():
        params = ", ".join(f"{k} {_fmt(v)}" for k, v in m.model_dump().items() if k != "type")
        rows.append([_c(name), _c(m.type), _c(params), _c(name in design_set)])
    if rows:
        blocks.append(_t("Maneuvers (docs/maneuvers.md)", ("name", "type", "parameters", "in the design set"), rows))
    if s.design is not None:
        dd = s.design
        blocks.append(_p(
            f"Design set: maneuvers {', '.join(dd.maneuvers)} at steering fractions "
            f"{', '.join(_fmt(f) for f in dd.steering_fractions)} of {_fmt(lim.max_steering_wheel_angle_deg)} deg, "
            f"speeds {', '.join(_fmt(v) for v in dd.speeds_mps)} m/s, {_fmt(dd.duration_s)} s at "
            f"{_fmt(dd.time_step_s)} s steps, speed law {dd.speed_dynamics}, criterion {dd.criterion}."))
    return Section("spec", "Spec", tuple(blocks))


def _estimator_section(d, j: _Json) -> Section:
    keys = ("sample_time_s", "alpha", "beta", "forgetting_factor_per_s", "decay_per_sample", "error_norm_power",
            "initial_index", "tie_tolerance", "hysteresis", "min_dwell_samples")
    blocks = [
        _p(f"Discretization: {j.get('estimator.discretization')}. Cost (9): {j.get('estimator.cost')}. "
           "Switching (10): the lowest index among the costs within the tie tolerance of the minimum, if it "
           "beats the current model by the hysteresis after the minimum dwell."),
        _t("Constants (JSON estimator.*)", ("key", "value"), [[_c(k), j.cell(f"estimator.{k}")] for k in keys]),
    ]
    rows = []
    for i in range(len(j.get("estimator.models"))):
        base = f"estimator.models.{i}"
        rows.append([j.cell(f"{base}.index"), j.cell(f"{base}.cg_height_m"),
                     j.cell(f"{base}.roll_stiffness_nm_per_rad"), j.cell(f"{base}.roll_damping_nms_per_rad"),
                     j.cell(f"{base}.ad.0.0"), j.cell(f"{base}.ad.0.1"), j.cell(f"{base}.ad.1.0"),
                     j.cell(f"{base}.ad.1.1"), j.cell(f"{base}.bd.0"), j.cell(f"{base}.bd.1")])
    blocks.append(_t("Bank: one discretized roll-plane model (7) per grid point",
                     ("index", "h [m]", "k [N m/rad]", "c [N m s/rad]", "Ad[0,0]", "Ad[0,1]", "Ad[1,0]", "Ad[1,1]",
                      "Bd[0]", "Bd[1]"), rows))
    return Section("estimator", "Estimator bank", tuple(blocks))


def _paper_k(h: float) -> float | None:
    for hp, k in PAPER_TABLE14.items():
        if math.isclose(hp, h, abs_tol=1e-9):
            return k
    return None


def _gains_section(d, j: _Json) -> Section:
    if d.gains is None:
        return Section("gains", "Gain table", (_p("The spec has no `design` section: no proportional gains."),))
    paper = paper_of(d.spec) == MMST_SPEC
    limit = float(d.spec.limits.ltr_limit)
    certified = d.gains.criterion == "certified"
    cols = ["index", "h [m]", "k [N m/rad]", "c [N m s/rad]", "gain (artifact sign)", "feasible",
            "peak |LTR| simulated", "peak |LTR| certified", "peak |LTR| uncontrolled", "binding maneuver",
            "fraction", "speed [m/s]", "t peak [s]", "bisection steps"]
    if paper:
        cols[5:5] = ["table (14) |K|", "difference"]
    rows = []
    for i in range(len(j.get("gains.entries"))):
        b = f"gains.entries.{i}"
        row = [j.cell(f"{b}.index"), j.cell(f"{b}.cg_height_m"), j.cell(f"{b}.roll_stiffness_nm_per_rad"),
               j.cell(f"{b}.roll_damping_nms_per_rad"), j.cell(f"{b}.gain"),
               dataclasses.replace(j.cell(f"{b}.feasible"), over=not j.get(f"{b}.feasible")),
               j.cell(f"{b}.peak_ltr_simulation", limit=limit),
               j.cell(f"{b}.peak_ltr_certified", none_text="unstable", limit=limit if certified else None,
                      none_over=certified),
               j.cell(f"{b}.peak_ltr_uncontrolled", limit=limit), j.cell(f"{b}.binding_scenario.maneuver"),
               j.cell(f"{b}.binding_scenario.steering_fraction"), j.cell(f"{b}.binding_scenario.speed_mps"),
               j.cell(f"{b}.binding_scenario.t_peak_s"), j.cell(f"{b}.bisection_steps")]
        if paper:
            kp = _paper_k(j.get(f"{b}.cg_height_m"))
            k = j.get(f"{b}.gain_physical")
            row[5:5] = [_c(kp), _c("-" if kp is None else f"{100.0 * (k - kp) / kp:+.1f} %", numeric=True)]
        rows.append(row)
    g = d.gains
    blocks = [
        _p(f"u = K a_y while |a_y| > {_fmt(g.activation_threshold_mps2)} m/s^2 (MMST eq. (11), (13)); "
           f"criterion '{g.criterion}': the smallest gain per grid point that keeps the worst peak |LTR_d| of the "
           f"design set at or below {_fmt(d.spec.limits.ltr_limit)} (12). Sign: {d.spec.controller.gain_sign} "
           "(docs/architecture.md)."),
        _t("Gains per grid point (JSON gains.entries)", cols, rows),
    ]
    if g.warnings:
        blocks.append(Block("list", text="Warnings of the gain synthesis:", items=tuple(g.warnings)))
    return Section("gains", "Gain table", tuple(blocks))


def _cert_cells(j: _Json, base: str) -> list[Cell]:
    return [j.cell(f"{base}.min_eig_p"), j.cell(f"{base}.max_eig_lyapunov"), j.cell(f"{base}.decay_rate_per_s"),
            j.cell(f"{base}.condition_number")]


def _lmi_section(d, j: _Json) -> Section:
    if d.sliding is None:
        return Section("lmi", "LMI margins (sliding mode)",
                       (_p("sliding_mode.enabled is false in this spec: no LMI design, no margins."),))
    keys = ("gain_method", "input", "input_unit", "surface_normalization", "f_bar", "eps0", "boundary_layer",
            "decay_rate_per_s", "lmi_margin", "speed_interpolation")
    blocks = [
        _p(f"Law: {j.get('sliding_mode.law')}. Each P is re-checked in numpy; 'verified' columns are in physical "
           "coordinates (normalised P), 'certificate' columns in the balanced coordinates of the LMI."),
        _t("Design (JSON sliding_mode.*)", ("key", "value"),
           [[_c(k), j.cell(f"sliding_mode.{k}")] for k in keys]
           + [[_c("speeds_mps"), _c(", ".join(_fmt(v) for v in j.get("sliding_mode.speeds_mps")))]]),
    ]
    cols = ("grid index", "speed [m/s]", "verified min eig P", "verified max eig Lyapunov", "certificate min eig P",
            "certificate max eig Lyapunov", "certificate decay rate [1/s]", "certificate condition number",
            "switching gain", "reaching ratio")
    for kind in ("scheduled", "robust"):
        table = j.get(f"sliding_mode.{kind}")
        if table is None:
            continue
        if table["certificate_common_p"] is not None:
            blocks.append(_t(f"{kind}: common P over every vertex (JSON sliding_mode.{kind}.certificate_common_p)",
                             ("min eig P", "max eig Lyapunov", "decay rate [1/s]", "condition number"),
                             [_cert_cells(j, f"sliding_mode.{kind}.certificate_common_p")]))
        rows = []
        for i in range(len(table["points"])):
            b = f"sliding_mode.{kind}.points.{i}"
            rows.append([j.cell(f"{b}.grid_index"), j.cell(f"{b}.speed_mps"), j.cell(f"{b}.verified_min_eig_p"),
                         j.cell(f"{b}.verified_max_eig_lyapunov")] + _cert_cells(j, f"{b}.certificate_balanced")
                        + [j.cell(f"{b}.switching_gain"), j.cell(f"{b}.reaching_ratio")])
        blocks.append(_t(f"{kind} table: margins per grid point and design speed (JSON sliding_mode.{kind}.points)",
                         cols, rows))
    worst = max(float(p.reaching_ratio) for p in d.sliding.scheduled.points)
    blocks.append(_p(f"Largest reaching ratio of the scheduled table: {worst:.3g} (below 1: a steady steer up to the "
                     "limit keeps s inside the boundary layer; docs/sliding_mode.md)."))
    return Section("lmi", "LMI margins (sliding mode)", tuple(blocks))


def _reproduction_section(d, j: _Json, step_test, elk_blocks: Sequence[Block] = ()) -> Section | None:
    """The paper's tables beside ours, for a bundled paper spec only (``paper_of``); ``elk_blocks``:
    the MMST paper's elk test on its car (``_paper_elk_blocks``)."""
    paper = paper_of(d.spec)
    if paper == MMST_SPEC and d.gains is not None:
        rows = []
        for i in range(len(j.get("gains.entries"))):
            b = f"gains.entries.{i}"
            h = j.get(f"{b}.cg_height_m")
            kp = _paper_k(h)
            k = j.get(f"{b}.gain_physical")
            rows.append([j.cell(f"{b}.cg_height_m"), _c(kp), j.cell(f"{b}.gain_physical"),
                         _c("-" if kp is None else f"{100.0 * (k - kp) / kp:+.1f} %", numeric=True),
                         j.cell(f"{b}.peak_ltr_simulation")])
        return Section("reproduction", "Reproduction: MMST paper, table (14)", (
            _p("The paper's gains (printed as -K) beside ours (physical sign) for the design reading of "
               "specs/mmst_table2.yaml: a 0.3 s ramp to 90 deg at the wheel, held, at 124 km/h = 34.4 m/s "
               "(docs/reproduction.md, section 'Gain table (14)')."),
            _t("Table (14) and rolldesign", ("h [m]", "table (14) |K|", "rolldesign K", "difference",
                                             "peak |LTR| at K"), rows),
            *elk_blocks,
        ))
    if paper == LMI_SPEC and step_test is not None:
        from rolldesign.design.slidingmode import TABLE1_NO_CONTROL, TABLE1_ROWS, TABLE1_SLIDING

        rows = []
        for i, name in enumerate(TABLE1_ROWS):
            row = [_c(name), _c(TABLE1_NO_CONTROL[i]), _c(float(step_test.uncontrolled.rms[i])),
                   _c(TABLE1_SLIDING[i]), _c(float(step_test.scheduled.rms[i]))]
            row.append(_c(None if step_test.robust is None else float(step_test.robust.rms[i])))
            rows.append(row)
        eff = [["scheduled", step_test.scheduled]] + ([["robust", step_test.robust]] if step_test.robust else [])
        return Section("reproduction", "Reproduction: LMI paper, Table 1", (
            _p(f"RMS over the 0 .. {_fmt(d.spec.design.duration_s)} s step test at {_fmt(step_test.speed_mps)} m/s, "
               f"{_fmt(step_test.steering_wheel_deg)} deg steering-wheel step "
               f"(slidingmode.paper_step_test; docs/reproduction.md, section 'LMI paper, Table 1')."),
            _t("Table 1 and rolldesign", ("quantity", "paper, no control", "ours, no control", "paper, sliding",
                                          "ours, sliding (scheduled)", "ours, sliding (robust)"), rows),
            _t("Control effort of the step test", ("table", "peak |u| [N]", "RMS u [N]", "peak |M| [N m]"),
               [[_c(n), _c(r.peak_brake_force_n), _c(r.rms_brake_force_n), _c(r.peak_yaw_moment_nm)] for n, r in eff]),
        ))
    return None


def _metrics_table(d, sim, caption: str | None = None) -> Block:
    """The summary table of ``sim``; a peak |LTR_d| above the limit and a peak brake force above
    the tyres' capacity marked."""
    from rolldesign.analysis.simulate import SUMMARY_COLUMNS, summary_rows
    from rolldesign.design.gains import brake_capacity_n

    limit, cap = float(d.spec.limits.ltr_limit), brake_capacity_n(d.spec)
    col = {name: i for i, name in enumerate(SUMMARY_COLUMNS)}
    rows = []
    for run, texts in zip(sim.runs, summary_rows(sim)):
        m = run.metrics
        flags = {col.get("peak |LTR|"): m.peak_abs_ltr > limit,
                 col.get("peak brake [N]"): m.peak_brake_force_n > cap}
        rows.append([Cell(x, numeric=i > 0, over=bool(flags.get(i))) for i, x in enumerate(texts)])
    if caption is None:
        caption = (f"Summary of '{sim.case.maneuver}' (RMS over the whole run; time to the right model from the "
                   "maneuver start)")
    return _t(caption, SUMMARY_COLUMNS, rows)


def _comparison(sim, limit: float) -> str | None:
    labels = [r.label for r in sim.runs]
    if "robust" not in labels or "adaptive" not in labels:
        return None
    rb, ad = sim.run("robust").metrics, sim.run("adaptive").metrics
    if rb.peak_brake_force_n == 0 and ad.peak_brake_force_n == 0:
        return "Neither the robust nor the adaptive controller brakes in this run."

    def pct(a, b):
        return "-" if b == 0 else f"{100.0 * (a - b) / b:+.0f} %"

    return (f"Adaptive against robust: peak brake force {ad.peak_brake_force_n:.0f} N vs "
            f"{rb.peak_brake_force_n:.0f} N ({pct(ad.peak_brake_force_n, rb.peak_brake_force_n)}), brake impulse "
            f"{ad.brake_impulse_ns:.0f} vs {rb.brake_impulse_ns:.0f} N s "
            f"({pct(ad.brake_impulse_ns, rb.brake_impulse_ns)}), speed lost {ad.speed_lost_mps:.2f} vs "
            f"{rb.speed_lost_mps:.2f} m/s; peak |LTR_d| {ad.peak_abs_ltr:.4f} vs {rb.peak_abs_ltr:.4f} "
            f"(limit {_fmt(limit)}).")


_CAPTIONS = {"steering": "steering input", "ltr": "LTR_d", "roll": "roll angle and rate", "yaw_rate": "yaw rate",
             "sideslip": "sideslip", "speed": "speed", "brake": "brake force", "cg_estimate": "CG estimate"}


def _peaks_text(d, sim) -> str:
    peaks = ", ".join(f"{r.label} {_pk(r.metrics.peak_abs_ltr, d.spec.limits.ltr_limit)}" for r in sim.runs)
    over = [r.label for r in sim.runs if r.metrics.peak_abs_ltr > d.spec.limits.ltr_limit]
    limit = _fmt(d.spec.limits.ltr_limit)
    return f"Peak |LTR_d|: {peaks}. " + (
        f"Controllers above the limit {limit}: {', '.join(repr(o) for o in over)}." if over
        else f"Every controller within the limit {limit}.")


def _simulation_blocks(d, sim, pngs: dict[str, bytes], *, panels: Sequence[str] | None = None,
                       heading: str | None = None, caption: str | None = None) -> list[Block]:
    from rolldesign.analysis.plots import PANELS
    from rolldesign.analysis.simulate import describe_case

    blocks = [Block("h3", text=heading or f"{sim.case.maneuver}"), _p(describe_case(sim, d.spec)),
              _p(_peaks_text(d, sim))]
    cmp = _comparison(sim, d.spec.limits.ltr_limit)
    if cmp:
        blocks.append(_p(cmp))
    blocks.append(_metrics_table(d, sim, caption))
    prefix = f"simulate_{sim.case.maneuver}"
    blocks.append(Block("figures", images=tuple(Image(f"{sim.case.maneuver}: {_CAPTIONS.get(p, p)}",
                                                      pngs[f"{prefix}_{p}.png"])
                                                for p in (PANELS if panels is None else panels))))
    return blocks


def _study_maneuver(spec) -> str | None:
    """The maneuver of the estimator study: the first of the spec's maneuvers outside the design
    set (the paper's evaluation maneuver, the elk for mmst_table2), else the first one."""
    names = list(spec.maneuvers)
    if not names:
        return None
    design_set = set(spec.design.maneuvers) if spec.design is not None else set()
    outside = [n for n in names if n not in design_set]
    return (outside or names)[0]


def _braking_cost(d):
    """``compare.braking_cost`` at the grid's lowest and highest CG height."""
    from rolldesign.analysis.compare import braking_cost

    hs = sorted({p.params.h for p in d.points})
    return braking_cost(d, (hs[0], hs[-1]) if len(hs) > 1 else (hs[0],))


def _braking_cost_section(d, cost) -> Section:
    """What braking costs on the standard maneuvers (``cost``, ``_braking_cost``) at the grid's
    lowest and highest CG height: the adaptive gains (each point's own) against the robust one (the
    worst-case point's), the uncontrolled car for reference, and the ordinary drive; a chart."""
    from rolldesign.analysis.compare import (CONTROLLERS, DRIVE_COLUMNS, MANEUVER_COLUMNS, ORDINARY_AY_LIMIT_MPS2,
                                             STANDARD_MANEUVERS, drive_rows, maneuver_rows)
    from rolldesign.analysis.report_plots import braking_cost_png
    from rolldesign.design.gains import brake_capacity_n

    limit, cap = float(d.spec.limits.ltr_limit), brake_capacity_n(d.spec)
    lim = "unlimited" if math.isinf(cost.max_brake_force_n) else f"at most {_fmt(cost.max_brake_force_n)} N"
    blocks = [_p(
        f"The design's own loop (true state, no estimator: the gain laws compared, not the estimator) on "
        f"{', '.join(n for n, _ in STANDARD_MANEUVERS)} at their default parameters (docs/maneuvers.md), "
        f"{_fmt(cost.amplitude_deg)} deg at the steering wheel (the steering limit) and {_fmt(cost.speed_mps)} m/s, "
        f"{_fmt(cost.maneuver_duration_s)} s at {_fmt(cost.time_step_s)} s steps (not the page's simulation length); "
        f"activation {cost.activation}, speed law {cost.speed_dynamics}, brake force {lim}. The true vehicle is the "
        "grid point of each height; adaptive: its own gain (the estimator on the right model), robust: the "
        "worst-case point's gain. Impulse: the integral of |u| dt.")]
    col = {name: i for i, name in enumerate(MANEUVER_COLUMNS)}
    shown = {"none": "none", "proportional": "adaptive", "robust": "robust"}
    keys = [(h, name) for h in cost.heights_m for name, _ in STANDARD_MANEUVERS]  # maneuver_rows' order
    rows = []
    for (h, name), texts in zip(keys, maneuver_rows(cost)):
        flags = {}
        for ctl in CONTROLLERS:
            m = cost.maneuver_cost(h, name, ctl)
            flags[col.get(f"peak |LTR| {shown[ctl]}")] = m.peak_abs_ltr > limit
            flags[col.get(f"peak brake {shown[ctl]} [N]")] = m.peak_brake_force_n > cap
        rows.append([Cell(x, numeric=i >= 2, over=bool(flags.get(i))) for i, x in enumerate(texts)])
    blocks.append(_t("Braking cost per true CG height and maneuver", MANEUVER_COLUMNS, rows))
    blocks.append(Block("figures", images=(Image(
        "Adaptive against robust on the standard maneuvers: peak |LTR_d| (limit dashed), brake impulse, speed lost",
        braking_cost_png(cost, ltr_limit=limit, title=d.spec.name)),)))
    for h in cost.heights_m:
        a, r = ([cost.maneuver_cost(h, n, c) for n, _ in STANDARD_MANEUVERS] for c in ("proportional", "robust"))
        ia, ir = sum(m.brake_impulse_ns for m in a), sum(m.brake_impulse_ns for m in r)
        sa, sr = sum(m.speed_lost_mps for m in a), sum(m.speed_lost_mps for m in r)
        share = "-" if ir == 0 else f"{100.0 * ia / ir:.0f} %"
        blocks.append(_p(f"h = {h:g} m, over the four maneuvers: adaptive brake impulse {ia:.0f} N s against "
                         f"{ir:.0f} N s robust ({share}), speed lost {sa:.2f} against {sr:.2f} m/s."))
    dr = cost.drive
    lim_ay = _fmt(ORDINARY_AY_LIMIT_MPS2)
    verdict = (f"it stays below {lim_ay} m/s^2" if cost.drive_is_ordinary else
               f"on this vehicle it reaches {cost.drive_peak_abs_ay_mps2:.2f} m/s^2, above the {lim_ay} m/s^2 of an "
               "ordinary drive, so read its braking time as that of a brisker drive")
    blocks.append(_p(
        f"Ordinary drive: a {_fmt(dr.frequency_hz)} Hz sine of {_fmt(dr.amplitude_deg)} deg at the steering wheel for "
        f"{_fmt(dr.duration_s)} s at {_fmt(cost.speed_mps)} m/s; peak |a_y| is the largest of the three runs: "
        f"{verdict}. The goal is 0 s of braking."))
    blocks.append(_t("Time spent braking in the ordinary drive", DRIVE_COLUMNS,
                     [[Cell(x, numeric=i >= 1) for i, x in enumerate(r)] for r in drive_rows(cost)]))
    return Section("braking-cost", "Braking cost on standard maneuvers", tuple(blocks))


# --------------------------------------------------------------------------- verdict and verify
def _verify_section(d, v) -> Section:
    """The adversarial search of `rolldesign verify` (``v``: a ``verify_summary.VerifySummary``)."""
    limit = v.ltr_limit
    origin = ("Read back from the verify.json of an earlier `rolldesign verify` run of this very spec (same "
              "canonical SHA-256, same rolldesign version), not rerun for this page. " if v.reused else "")
    blocks = [_p(
        f"{origin}The worst steering input found within {v.max_steering_wheel_angle_deg:g} deg and "
        f"{v.max_steering_wheel_rate_degps:g} deg/s at the steering wheel (a global search, then CasADi + IPOPT on "
        "a smoothed threshold, every input re-simulated with the exact switched loop: the peaks below are exact for "
        "the input found, and a lower bound on the true worst case, docs/verify.md). Reproduce with "
        f"`rolldesign verify specs/{d.source_file}`.")]
    if v.breaking:
        worst = max(v.breaking, key=lambda c: c.peak_ltr)
        blocks.append(_p(
            f"The design set is NOT a worst case: {len(v.breaking)} controlled case(s) break the LTR limit "
            f"{limit:g}; the worst, {worst.label} at {worst.speed_mps:g} m/s with the "
            f"{worst.controller} controller, reaches peak |LTR| {worst.peak_ltr:.4f} against "
            f"{worst.design_peak_ltr:.4f} for the design set ({worst.design_maneuver})."))
    else:
        blocks.append(_p(f"No input found breaks the LTR limit {limit:g} for a controlled case."))
    rows = [[_c(c.label), _c(c.speed_mps), _c(c.controller), _c(c.gain),
             _c(c.design_peak_ltr, over=c.design_peak_ltr > limit),
             _c(f"{c.design_maneuver} x{c.design_fraction:g}"), _c(c.peak_ltr, over=c.peak_ltr > limit),
             _c(c.t_peak_s), _c(c.found_by),
             _c("BREAKS" if c.breaks else ("exceeds" if c.breaks_limit else "ok"), over=c.breaks_limit)]
            for c in v.rows]
    blocks.append(_t("Worst input found per grid point, speed and controller",
                     ("grid point", "speed [m/s]", "controller", "K", "design set peak |LTR|", "design maneuver",
                      "verify peak |LTR|", "t peak [s]", "found by", "limit"), rows))
    for w in v.warnings:
        blocks.append(_p(f"Warning: {w}"))
    if v.plots:
        blocks.append(Block("figures", images=tuple(Image(name, png) for name, png in v.plots)))
    return Section("verify", "Adversarial verification", tuple(blocks))


def _worst_case_label(d) -> str:
    from rolldesign.spec.grid import worst_case_index

    p = d.points[worst_case_index(d.spec)].params
    return f"h={p.h:g} m, k={p.k:g} N m/rad, c={p.c:g} N m s/rad"


def _verdict_section(d, j: _Json, summary, verify, sims, verify_note: str) -> Section:
    """The page's first section: the design set's margins per grid point (``summary``, a
    ``summary.SynthSummary``), verify's result (``verify`` or None, then ``verify_note``), the closed
    loop at the worst case (``sims``), a table per grid point and the two charts."""
    from rolldesign.analysis.report_plots import gain_schedule_png, peak_ltr_png
    from rolldesign.analysis.summary import ZERO_MARGIN
    from rolldesign.spec.grid import worst_case_index

    limit = summary.ltr_limit
    rows = summary.rows
    blocks: list[Block] = []
    if not rows:
        blocks.append(_status("note", "The spec has no `design` section: no gains to judge; the closed loop below is "
                                      "the uncontrolled car (and the sliding-mode law, if designed)."))
    else:
        n = len(rows)
        peaks = [r.peak_ltr for r in rows]
        failing = [r for r in rows if not r.feasible or r.peak_ltr > limit]
        t = summary.tightest
        if not failing:
            blocks.append(_status("ok" if not summary.at_limit else "warn", (
                f"Design set holds at {f'all {n} grid points' if n > 1 else 'its grid point'}: peak |LTR_d| "
                f"{_pk(min(peaks), limit)} .. {_pk(max(peaks), limit)} against "
                f"the limit {limit:g}; smallest margin {t.margin:.3g} ({t.margin_pct:.3g} %) at {t.label} "
                f"({t.maneuver} x{t.steering_fraction:g} at {t.speed_mps:g} m/s).")))
            if summary.at_limit:
                blocks.append(_status("warn", (
                    f"No margin at {len(summary.at_limit)} of {n} grid points (less than {ZERO_MARGIN:.1%} of the "
                    "limit): the design set sits at the limit there, so an input outside it can break it; "
                    "design.ltr_margin keeps headroom (docs/harden.md).")))
        else:
            w = max(failing, key=lambda r: r.peak_ltr)
            blocks.append(_status("fail", (
                f"Design set FAILS at {len(failing)} of {n} grid points ({', '.join(r.label for r in failing)}; "
                "emitted under design.on_infeasible: emit): worst peak |LTR_d| "
                f"{_pk(w.peak_ltr, limit)} at {w.label} against the limit {limit:g}.")))
        over = summary.over_brake_capacity
        if over:
            top = max(over, key=lambda r: r.peak_brake_force_n)
            blocks.append(_status("warn", (
                f"The design set needs more brake force than the tyres can give at {len(over)} of {n} grid points: "
                f"up to {top.peak_brake_force_n:.0f} N at {top.label} against F_max = mu m g / 2 = "
                f"{summary.brake_capacity_n:.0f} N (vehicle.tyre_road_friction = {summary.tyre_road_friction:g}).")))
    if verify is not None:
        controlled = [r for r in verify.rows if r.controlled]
        w = verify.worst_controlled
        again = " (read back from verify.json, same spec hash)" if verify.reused else ""
        if verify.breaking:
            worst = max(verify.breaking, key=lambda r: r.peak_ltr)
            blocks.append(_status("fail", (
                f"verify breaks the limit at {len(verify.broken_points)} of {len(verify.points)} grid points "
                f"({len(verify.breaking)} of {len(controlled)} controlled cases){again}: worst peak |LTR_d| "
                f"{_pk(worst.peak_ltr, limit)} at {worst.label}, {worst.speed_mps:g} m/s, {worst.controller} (design set "
                f"{_pk(worst.design_peak_ltr, limit)}): the design set is not a worst case.")))
        elif w is not None:
            blocks.append(_status("ok", (
                f"verify finds no input that breaks the limit ({len(controlled)} controlled cases at "
                f"{len(verify.points)} grid points){again}: worst peak |LTR_d| {_pk(w.peak_ltr, limit)} at {w.label}, "
                f"{w.controller}; margin {limit - w.peak_ltr:.3g}.")))
    elif verify_note:
        blocks.append(_status("note", verify_note))
    wc = d.points[worst_case_index(d.spec)]
    for sim in sims:
        over = [(r.label, r.metrics.peak_abs_ltr) for r in sim.runs
                if r.label != "none" and r.metrics.peak_abs_ltr > limit]
        controlled = [r.metrics.peak_abs_ltr for r in sim.runs if r.label != "none"]
        if over:
            blocks.append(_status("fail", (
                f"Closed loop at the worst case ({wc.label}), '{sim.case.maneuver}': above the limit: "
                + ", ".join(f"{label} {_pk(peak, limit)}" for label, peak in over) + ".")))
        elif controlled:
            blocks.append(_status("ok", (
                f"Closed loop at the worst case ({wc.label}), '{sim.case.maneuver}': every controller within the "
                f"limit (peak |LTR_d| up to {_pk(max(controlled), limit)}).")))
    if rows:
        axes = summary.varying_axes
        cols = (["index", "h [m]"] + (["k [N m/rad]"] if "k" in axes else [])
                + (["c [N m s/rad]"] if "c" in axes else []))
        cols += ["K (artifact sign)", "binding maneuver", "design set peak |LTR|", "margin", "margin [%]",
                 "uncontrolled peak |LTR|", "peak brake [N]"]
        ctls = verify.controllers if verify is not None else ()
        cols += [f"verify {c}" for c in ctls]
        table = []
        for i, r in enumerate(rows):
            b = f"gains.entries.{i}"
            row = [j.cell(f"{b}.index"), j.cell(f"{b}.cg_height_m")]
            if "k" in axes:
                row.append(j.cell(f"{b}.roll_stiffness_nm_per_rad"))
            if "c" in axes:
                row.append(j.cell(f"{b}.roll_damping_nms_per_rad"))
            row += [j.cell(f"{b}.gain"), _c(f"{r.maneuver} x{r.steering_fraction:g} at {r.speed_mps:g} m/s"),
                    dataclasses.replace(j.cell(f"{b}.peak_ltr_simulation", limit=limit), over=r.peak_ltr > limit
                                        or not r.feasible),
                    _c(float(f"{r.margin:.6g}"), over=r.margin < 0),
                    _c(float(f"{r.margin_pct:.4g}"), over=r.margin < 0),
                    j.cell(f"{b}.peak_ltr_uncontrolled", limit=limit),
                    dataclasses.replace(j.cell(f"{b}.peak_brake_force_n"), over=r.over_brake_capacity)]
            for c in ctls:
                vr = verify.worst_at(r.index, c)
                row.append(_c("-") if vr is None else _c(vr.peak_ltr, over=vr.breaks_limit))
            table.append(row)
        blocks.append(_t(f"Per grid point: the design set at the shipped gains, margin = {limit:g} - peak"
                         + (", verify's worst input per controller (over its speeds)" if ctls else ""), cols, table))
        blocks.append(_p(f"Red: above the LTR limit {limit:g} (a peak or a negative margin), an infeasible point, or a "
                         f"brake force above the tyres' capacity {summary.brake_capacity_n:.0f} N."))
        robust = next((r.gain_physical for r in rows if r.index == wc.index), None)
        uncontrolled = [float(e.peak_ltr_uncontrolled) for e in d.gains.entries]
        blocks.append(Block("figures", images=(
            Image("Gain schedule against CG height (physical sign)",
                  gain_schedule_png(rows, robust_gain=robust, title=d.spec.name)),
            Image("Peak |LTR_d| against CG height: design set, uncontrolled" + (", verify" if verify else "")
                  + ", limit", peak_ltr_png(rows, uncontrolled=uncontrolled, ltr_limit=limit, verify=verify,
                                            title=d.spec.name)),
        )))
    return Section("verdict", "Verdict", tuple(blocks))


def report_content(d, *, monte_carlo_runs: int = DEFAULT_MONTE_CARLO_RUNS,
                   noise_std_ay_mps2: float = DEFAULT_NOISE_AY_MPS2,
                   noise_std_phi_rad: float = math.radians(DEFAULT_NOISE_ROLL_DEG),
                   duration_s: float | None = None, progress: Progress | None = None,
                   verify=None) -> ReportContent:
    """Everything on the report page of design ``d``.

    Parameters
    ----------
    d : design.Design
    monte_carlo_runs : int
        Seeded noisy runs of the adaptive controller in the estimator study (0: none).
    noise_std_ay_mps2, noise_std_phi_rad : float
        Sensor noise of those runs, m/s^2 and rad.
    duration_s : float or None
        Length of the maneuver simulations (default ``design.duration_s``). The estimator study
        runs until 1 s after its maneuver ends.
    progress : callable ``(done, total)`` or None
        Simulation steps done over all runs.
    verify : verify_summary.VerifySummary or None
        The adversarial search (``verify_summary.verify_summary`` of a ``verify.run_verify``
        result, slow: run by the caller; or ``load_verify_json`` of an earlier run's verify.json);
        None leaves its section out and says so.

    Returns
    -------
    ReportContent
    """
    from rolldesign.emit.jsonout import emit_json
    from rolldesign.sim.maneuvers import maneuver_end_time
    from rolldesign.analysis.plots import simulation_plots
    from rolldesign.analysis import simulate as sm
    from rolldesign.analysis.summary import synth_summary
    from rolldesign.spec.grid import worst_case_index

    spec = d.spec
    artifact = json.loads(emit_json(d))
    j = _Json(artifact)
    paper = paper_of(spec)
    worst = d.points[worst_case_index(spec)]

    # The work list: one simulation per maneuver at the worst case, the paper's elk on its car (the
    # MMST spec only), then the estimator study.
    controllers = sm.default_controllers(d)
    cases = [sm.make_case(spec, name, duration_s=duration_s, truth=worst.params) for name in spec.maneuvers]
    elk_case = None
    if paper == MMST_SPEC and d.gains is not None and "elk" in spec.maneuvers:
        car = [p for p in d.points if math.isclose(p.params.h, PAPER_ELK_CG_HEIGHT_M, rel_tol=0.0, abs_tol=1e-9)]
        if car:
            elk_case = sm.make_case(spec, "elk", duration_s=duration_s, truth=car[0].params)
    study = _study_maneuver(spec) if len(d.points) > 1 and d.gains is not None else None
    study_cases = []
    if study is not None:
        man = spec.maneuvers[study]
        dur = maneuver_end_time(man, spec.limits.max_steering_wheel_angle_deg) + 1.0
        study_cases = [sm.make_case(spec, study, truth=gp.params, duration_s=dur) for gp in d.points]
    sim_cases = cases + ([elk_case] if elk_case is not None else [])
    total = sum(sm.steps_of(c) * len(controllers) for c in sim_cases)
    mc_case = None
    if study_cases:
        # The Monte Carlo's true vehicle: the grid point farthest in h from the estimator's initial
        # model (the first on a tie), the hardest for the estimator to reach.
        h0 = d.points[d.bank.initial_index].params.h
        mc_case = max(study_cases, key=lambda c: abs(c.truth.h - h0))
        total += sum(sm.steps_of(c) for c in study_cases) + sm.steps_of(mc_case) * monte_carlo_runs
    done = [0]  # steps of the runs finished so far

    def within(k: int, _total: int = 0) -> None:  # steps done inside the current run(s)
        if progress is not None:
            progress(min(done[0] + k, total), total)

    def steps_since():  # run_one reports increments; accumulate them
        acc = [0]

        def f(k: int) -> None:
            acc[0] += k
            within(acc[0])

        return f

    def simulate(case, title: str):
        sim = sm.run_case(d, case, controllers, Sensors(), progress=within if progress else None)
        done[0] += sm.steps_of(case) * len(controllers)
        return sim, simulation_plots(sim, ltr_limit=spec.limits.ltr_limit, prefix=f"simulate_{case.maneuver}",
                                     title=title)

    sims, sim_blocks = [], []
    for case in cases:
        sim, pngs = simulate(case, f"{spec.name}, {case.maneuver}, worst case h = {case.truth.h:g} m")
        sims.append(sim)
        sim_blocks += _simulation_blocks(d, sim, pngs)
    elk_blocks: list[Block] = []
    if elk_case is not None:
        sim, pngs = simulate(elk_case, f"{spec.name}, elk, the paper's car h = {elk_case.truth.h:g} m")
        elk_blocks = _simulation_blocks(
            d, sim, pngs, panels=("ltr", "brake", "speed", "cg_estimate"),
            heading=f"The paper's elk test on its car (section 4, Fig. 4-7): h = {elk_case.truth.h:g} m",
            caption=f"The paper's elk test on its car, h = {elk_case.truth.h:g} m")

    sections = [_spec_section(d, j), _estimator_section(d, j), _gains_section(d, j), _lmi_section(d, j)]
    step_test = None
    if paper == LMI_SPEC and d.sliding is not None and spec.design is not None:
        from rolldesign.design.slidingmode import paper_step_test

        step_test = paper_step_test(spec, sliding=d.sliding)
    rep = _reproduction_section(d, j, step_test, elk_blocks)
    if rep is not None:
        sections.append(rep)
    sim_intro = _p(f"Every maneuver of the spec at the steering limit and the speed limit, with the true vehicle at "
                   f"the grid's worst case, {_worst_case_label(d)} (spec.grid.worst_case_index: the highest CG, "
                   "softest and least damped suspension; the robust gain's design point and the estimator's "
                   f"worst case), ideal sensors; controllers: {', '.join(c.label for c in controllers)} "
                   "(docs/simulate.md). Reproduce one with "
                   f"`rolldesign simulate specs/{d.source_file} --maneuver NAME` (its default true vehicle is this "
                   "worst case).")
    sections.append(Section("simulations", "Closed-loop simulations at the worst case",
                            tuple([sim_intro] + sim_blocks)))
    if d.gains is not None:
        sections.append(_braking_cost_section(d, _braking_cost(d)))

    if study_cases:
        limit = float(spec.limits.ltr_limit)
        blocks = [_p(f"The adaptive controller on '{study}' (until 1 s after it ends) with the true vehicle at "
                     "every grid point, ideal sensors: does the estimator end on the right model, and when?")]
        rows = []
        hs = grid_heights(d.points)
        for case in study_cases:
            run = sm.run_one(d, case, ControllerChoice("adaptive"), Sensors(),
                             progress=steps_since() if progress else None)
            done[0] += sm.steps_of(case)
            m = run.metrics
            rows.append([_c(case.truth.h), _c(m.right_model), _c(f"{m.final_model} (h={hs[m.final_model]:g})"),
                         _c(m.final_model == m.right_model, over=m.final_model != m.right_model),
                         _c(m.time_to_right_model_s), _c(m.first_right_model_s),
                         _c(m.peak_abs_ltr, over=m.peak_abs_ltr > limit), _c(m.peak_brake_force_n)])
        blocks.append(_t("Right model per true CG height (adaptive, ideal sensors)",
                         ("true h [m]", "right model", "model at end", "right", "time to right model [s]",
                          "first selected [s]", "peak |LTR|", "peak brake [N]"), rows))
        if monte_carlo_runs:
            case = mc_case
            sens = Sensors(noise_std_ay_mps2=noise_std_ay_mps2, noise_std_phi_rad=noise_std_phi_rad, seed=0)
            mc = sm.monte_carlo(d, case, sens, monte_carlo_runs, progress=within if progress else None)
            done[0] += sm.steps_of(case) * monte_carlo_runs
            blocks.append(_p(f"Noise: a_y {noise_std_ay_mps2:g} m/s^2 and roll angle "
                             f"{math.degrees(noise_std_phi_rad):g} deg standard deviation per sample, true h = "
                             f"{case.truth.h:g} m (the grid point farthest from the estimator's initial model, the "
                             "hardest for it to reach). " + sm.monte_carlo_text(mc, hs) + "."))
            rows = [[_c(int(mc.seeds[i])), _c(f"{int(mc.final_model[i])} (h={hs[mc.final_model[i]]:g})"),
                     _c(bool(mc.final_model[i] == mc.right_model), over=bool(mc.final_model[i] != mc.right_model)),
                     _c(None if not np.isfinite(mc.time_to_right_model_s[i]) else float(mc.time_to_right_model_s[i])),
                     _c(float(mc.fraction_right_after_start[i])),
                     _c(float(mc.peak_abs_ltr[i]), over=float(mc.peak_abs_ltr[i]) > limit)]
                    for i in range(len(mc.seeds))]
            blocks.append(_t("Monte Carlo runs", ("seed", "model at end", "right", "time to right model [s]",
                                                  "fraction of time right", "peak |LTR|"), rows))
        sections.append(Section("estimator-study", "Estimator in the loop", tuple(blocks)))

    how = (f"run `rolldesign verify specs/{d.source_file}` (then `rolldesign report` reads its verify.json back "
           "instead of searching again)")
    if verify is not None:
        sections.append(_verify_section(d, verify))
    elif d.gains is not None:
        sections.append(Section("verify", "Adversarial verification", (
            _p(f"Not run for this page (`rolldesign report --no-verify`); {how}."),)))
    note = f"verify: not run for this page; {how}." if d.gains is not None else ""
    sections.insert(0, _verdict_section(d, j, synth_summary(d), verify, sims, note))

    return ReportContent(
        title=f"rolldesign report: {spec.name}",
        subtitle=spec.description,
        sections=tuple(sections),
        footer=(f"rolldesign {__version__}, spec {d.source_file} (SHA-256 {d.spec_sha256}). Numbers in tables "
                "marked with a dotted underline are the JSON artifact's (hover for the JSON path); red ones exceed "
                "a limit."),
        artifact=artifact,
    )


# --------------------------------------------------------------------------- rendering
@functools.lru_cache(maxsize=1)
def _env():
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader("rolldesign.analysis", "report_templates"),
        undefined=jinja2.StrictUndefined,
        autoescape=True,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def render_html(content: ReportContent) -> str:
    """The page: one HTML document, CSS inline, images as data URIs, no external reference."""
    return _env().get_template("report.html.j2").render(c=content)

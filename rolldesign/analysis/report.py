"""The design report (a last stage beside the emitters): one self-contained HTML page per spec,
from the Design, its JSON artifact and closed-loop simulations; images embedded as base64 PNGs.

``report_content`` computes everything (values, no I/O): the spec summary, the estimator bank,
the gain table with its binding scenarios, the LMI margins of the sliding-mode design, the paper
reproductions where the spec is one of the bundled paper specs (by name: ``mmst_table2`` puts the
MMST paper's table (14) beside the gains, ``lmi_bus`` the LMI paper's Table 1 beside
``slidingmode.paper_step_test``), the simulations of every maneuver of the spec for every
controller, the braking cost on the standard maneuvers at the grid's lowest and highest CG height
(``rolldesign.analysis.compare``), and an estimator study (the right model for every true CG height of the grid, and a
seeded noise Monte Carlo). ``render_html`` gives it its shape (jinja2 template under
``rolldesign/report_templates/``).

Every number of a table that is in the JSON artifact is taken from the JSON (the emitted text
parsed back, so the page shows exactly what firmware gets) and its cell carries the JSON path and
the exact value (``data-json``, ``data-value``), so a test can check the page against the JSON.
The page holds no date, host or absolute path: the same spec and tool version give the same bytes.
"""

from __future__ import annotations

import base64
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
# The bundled specs that reproduce a paper (by spec name).
MMST_SPEC, LMI_SPEC = "mmst_table2", "lmi_bus"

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
    number's exact text) are set where the number comes from the JSON artifact."""

    text: str
    json_path: str = ""
    value: str = ""
    numeric: bool = False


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
    """One element of a section, in order: ``kind`` is "p", "h3", "table", "figures" or "list"."""

    kind: str
    text: str = ""
    table: Table | None = None
    images: tuple[Image, ...] = ()
    items: tuple[str, ...] = ()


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

    def cell(self, path: str, *, none_text: str = "-") -> Cell:
        v = _get(self.a, path)
        if v is None:
            return Cell(none_text, json_path=path, value="null")
        if isinstance(v, bool):
            return Cell(_fmt(v), json_path=path, value="true" if v else "false")
        if isinstance(v, (int, float)):
            return Cell(_fmt(v), json_path=path, value=repr(v), numeric=True)
        return Cell(str(v), json_path=path, value=str(v))

    def get(self, path: str):
        return _get(self.a, path)


def _c(x, numeric: bool | None = None) -> Cell:
    return Cell(_fmt(x), numeric=isinstance(x, (int, float)) and not isinstance(x, bool) if numeric is None else numeric)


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
    paper = d.spec.name == MMST_SPEC
    cols = ["index", "h [m]", "k [N m/rad]", "c [N m s/rad]", "gain (artifact sign)", "feasible",
            "peak |LTR| simulated", "peak |LTR| certified", "peak |LTR| uncontrolled", "binding maneuver",
            "fraction", "speed [m/s]", "t peak [s]", "bisection steps"]
    if paper:
        cols[5:5] = ["table (14) |K|", "difference"]
    rows = []
    for i in range(len(j.get("gains.entries"))):
        b = f"gains.entries.{i}"
        row = [j.cell(f"{b}.index"), j.cell(f"{b}.cg_height_m"), j.cell(f"{b}.roll_stiffness_nm_per_rad"),
               j.cell(f"{b}.roll_damping_nms_per_rad"), j.cell(f"{b}.gain"), j.cell(f"{b}.feasible"),
               j.cell(f"{b}.peak_ltr_simulation"), j.cell(f"{b}.peak_ltr_certified", none_text="unstable"),
               j.cell(f"{b}.peak_ltr_uncontrolled"), j.cell(f"{b}.binding_scenario.maneuver"),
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


def _reproduction_section(d, j: _Json, step_test) -> Section | None:
    if d.spec.name == MMST_SPEC and d.gains is not None:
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
        ))
    if d.spec.name == LMI_SPEC and step_test is not None:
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


def _metrics_table(sim) -> Block:
    from rolldesign.analysis.simulate import SUMMARY_COLUMNS, summary_rows

    rows = [[Cell(x, numeric=i > 0) for i, x in enumerate(r)] for r in summary_rows(sim)]
    return _t(f"Summary of '{sim.case.maneuver}' (RMS over the whole run; time to the right model from the "
              "maneuver start)", SUMMARY_COLUMNS, rows)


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


def _simulation_blocks(d, sim, pngs: dict[str, bytes]) -> list[Block]:
    from rolldesign.analysis.plots import PANELS
    from rolldesign.analysis.simulate import describe_case

    blocks = [Block("h3", text=f"{sim.case.maneuver}"), _p(describe_case(sim, d.spec))]
    peaks = ", ".join(f"{r.label} {r.metrics.peak_abs_ltr:.4f}" for r in sim.runs)
    over = [r.label for r in sim.runs if r.metrics.peak_abs_ltr > d.spec.limits.ltr_limit]
    limit = _fmt(d.spec.limits.ltr_limit)
    blocks.append(_p(f"Peak |LTR_d|: {peaks}. " + (
        f"Controllers above the limit {limit}: {', '.join(repr(o) for o in over)}." if over
        else f"Every controller within the limit {limit}.")))
    cmp = _comparison(sim, d.spec.limits.ltr_limit)
    if cmp:
        blocks.append(_p(cmp))
    blocks.append(_metrics_table(sim))
    prefix = f"simulate_{sim.case.maneuver}"
    captions = {"steering": "steering input", "ltr": "LTR_d", "roll": "roll angle and rate", "yaw_rate": "yaw rate",
                "sideslip": "sideslip", "speed": "speed", "brake": "brake force", "cg_estimate": "CG estimate"}
    blocks.append(Block("figures", images=tuple(Image(f"{sim.case.maneuver}: {captions[p]}", pngs[f"{prefix}_{p}.png"])
                                                for p in PANELS)))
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


def _braking_cost_section(d) -> Section:
    """What braking costs on the standard maneuvers (``compare.braking_cost``) at the grid's lowest
    and highest CG height: the adaptive gains (each point's own) against the robust one (the
    worst-case point's), the uncontrolled car for reference, and the ordinary drive."""
    from rolldesign.analysis.compare import (DRIVE_COLUMNS, MANEUVER_COLUMNS, ORDINARY_AY_LIMIT_MPS2,
                                             STANDARD_MANEUVERS, braking_cost, drive_rows, maneuver_rows)

    hs = sorted({p.params.h for p in d.points})
    cost = braking_cost(d, (hs[0], hs[-1]) if len(hs) > 1 else (hs[0],))
    lim = "unlimited" if math.isinf(cost.max_brake_force_n) else f"at most {_fmt(cost.max_brake_force_n)} N"
    blocks = [_p(
        f"The design's own loop (true state, no estimator: the gain laws compared, not the estimator) on "
        f"{', '.join(n for n, _ in STANDARD_MANEUVERS)} at their default parameters (docs/maneuvers.md), "
        f"{_fmt(cost.amplitude_deg)} deg at the steering wheel (the steering limit) and {_fmt(cost.speed_mps)} m/s, "
        f"{_fmt(cost.maneuver_duration_s)} s at {_fmt(cost.time_step_s)} s steps (not the page's simulation length); "
        f"activation {cost.activation}, speed law {cost.speed_dynamics}, brake force {lim}. The true vehicle is the "
        "grid point of each height; adaptive: its own gain (the estimator on the right model), robust: the "
        "worst-case point's gain. Impulse: the integral of |u| dt.")]
    blocks.append(_t("Braking cost per true CG height and maneuver",
                     MANEUVER_COLUMNS, [[Cell(x, numeric=i >= 2) for i, x in enumerate(r)] for r in maneuver_rows(cost)]))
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


# --------------------------------------------------------------------------- content
def _verify_section(d, result) -> Section:
    """The adversarial search of `rolldesign verify` (verify.run_verify), run by the caller."""
    from rolldesign.analysis.verify import CONTROLLED, verify_files

    blocks = [_p(
        f"The worst steering input found within {result.max_steering_wheel_angle_deg:g} deg and "
        f"{result.max_steering_wheel_rate_degps:g} deg/s at the steering wheel (CasADi + IPOPT on a smoothed "
        "threshold, then the exact switched loop re-simulated: the peaks below are exact for the input found, "
        "and a lower bound on the true worst case, docs/verify.md). Reproduce with "
        f"`rolldesign verify specs/{d.source_file}`.")]
    broken = [c for c in result.cases if c.breaks_limit and c.controller in CONTROLLED]
    if broken:
        worst = max(broken, key=lambda c: c.peak_ltr)
        blocks.append(_p(
            f"The design set is NOT a worst case: {len(broken)} controlled case(s) break the LTR limit "
            f"{result.ltr_limit:g}; the worst, {worst.point.label} at {worst.speed_mps:g} m/s with the "
            f"{worst.controller} controller, reaches peak |LTR| {worst.peak_ltr:.4f} against "
            f"{worst.design_peak_ltr:.4f} for the design set ({worst.design_scenario.maneuver})."))
    else:
        blocks.append(_p(f"No input found breaks the LTR limit {result.ltr_limit:g} for a controlled case."))
    rows = [[_c(c.point.label), _c(c.speed_mps), _c(c.controller), _c(c.gain), _c(c.design_peak_ltr),
             _c(f"{c.design_scenario.maneuver} x{c.design_scenario.fraction:g}"), _c(c.peak_ltr), _c(c.t_peak_s),
             _c(c.found_by), _c("BREAKS" if (c.breaks_limit and c.controller in CONTROLLED)
                                else ("exceeds" if c.breaks_limit else "ok"))]
            for c in result.cases]
    blocks.append(_t("Worst input found per grid point, speed and controller",
                     ("grid point", "speed [m/s]", "controller", "K", "design set peak |LTR|", "design maneuver",
                      "verify peak |LTR|", "t peak [s]", "found by", "limit"), rows))
    for w in result.warnings:
        blocks.append(_p(f"Warning: {w}"))
    pngs = {rel.split("/", 1)[1]: data for rel, data in verify_files(result).items() if rel.endswith(".png")}
    if pngs:
        blocks.append(Block("figures", images=tuple(Image(name, pngs[name]) for name in sorted(pngs))))
    return Section("verify", "Adversarial verification", tuple(blocks))


def report_content(d, *, monte_carlo_runs: int = DEFAULT_MONTE_CARLO_RUNS,
                   noise_std_ay_mps2: float = DEFAULT_NOISE_AY_MPS2,
                   noise_std_phi_rad: float = math.radians(DEFAULT_NOISE_ROLL_DEG),
                   duration_s: float | None = None, progress: Progress | None = None,
                   verify_result=None) -> ReportContent:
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
    verify_result : verify.VerifyResult or None
        The adversarial search of ``verify.run_verify`` (slow: run by the caller); None leaves
        its section out and says so.

    Returns
    -------
    ReportContent
    """
    from rolldesign.emit.jsonout import emit_json
    from rolldesign.sim.maneuvers import maneuver_end_time
    from rolldesign.analysis.plots import simulation_plots
    from rolldesign.analysis import simulate as sm

    spec = d.spec
    artifact = json.loads(emit_json(d))
    j = _Json(artifact)

    # The work list: one simulation per maneuver, then the estimator study.
    controllers = sm.default_controllers(d)
    cases = [sm.make_case(spec, name, duration_s=duration_s) for name in spec.maneuvers]
    study = _study_maneuver(spec) if len(d.points) > 1 and d.gains is not None else None
    study_cases = []
    if study is not None:
        man = spec.maneuvers[study]
        dur = maneuver_end_time(man, spec.limits.max_steering_wheel_angle_deg) + 1.0
        study_cases = [sm.make_case(spec, study, truth=gp.params, duration_s=dur) for gp in d.points]
    total = sum(sm.steps_of(c) * len(controllers) for c in cases)
    if study_cases:
        total += sum(sm.steps_of(c) for c in study_cases) + sm.steps_of(study_cases[0]) * monte_carlo_runs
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

    sim_blocks: list[Block] = []
    for case in cases:
        sim = sm.run_case(d, case, controllers, Sensors(), progress=within if progress else None)
        done[0] += sm.steps_of(case) * len(controllers)
        pngs = simulation_plots(sim, ltr_limit=spec.limits.ltr_limit, prefix=f"simulate_{case.maneuver}",
                                title=f"{spec.name}, {case.maneuver}")
        sim_blocks += _simulation_blocks(d, sim, pngs)

    sections = [_spec_section(d, j), _estimator_section(d, j), _gains_section(d, j), _lmi_section(d, j)]
    step_test = None
    if spec.name == LMI_SPEC and d.sliding is not None and spec.design is not None:
        from rolldesign.design.slidingmode import paper_step_test

        step_test = paper_step_test(spec, sliding=d.sliding)
    rep = _reproduction_section(d, j, step_test)
    if rep is not None:
        sections.append(rep)
    sim_intro = _p("Every maneuver of the spec at the steering limit and the speed limit, the true vehicle the "
                   "grid's first point (for mmst_table2 the paper's car, h = 0.5 m), ideal sensors; controllers: "
                   f"{', '.join(c.label for c in controllers)} (docs/simulate.md). Reproduce one with "
                   f"`rolldesign simulate specs/{d.source_file} --maneuver NAME`.")
    sections.append(Section("simulations", "Closed-loop simulations", tuple([sim_intro] + sim_blocks)))
    if d.gains is not None:
        sections.append(_braking_cost_section(d))

    if study_cases:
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
                         _c(m.final_model == m.right_model), _c(m.time_to_right_model_s),
                         _c(m.first_right_model_s), _c(m.peak_abs_ltr), _c(m.peak_brake_force_n)])
        blocks.append(_t("Right model per true CG height (adaptive, ideal sensors)",
                         ("true h [m]", "right model", "model at end", "right", "time to right model [s]",
                          "first selected [s]", "peak |LTR|", "peak brake [N]"), rows))
        if monte_carlo_runs:
            case = study_cases[0]
            sens = Sensors(noise_std_ay_mps2=noise_std_ay_mps2, noise_std_phi_rad=noise_std_phi_rad, seed=0)
            mc = sm.monte_carlo(d, case, sens, monte_carlo_runs, progress=within if progress else None)
            done[0] += sm.steps_of(case) * monte_carlo_runs
            blocks.append(_p(f"Noise: a_y {noise_std_ay_mps2:g} m/s^2 and roll angle "
                             f"{math.degrees(noise_std_phi_rad):g} deg standard deviation per sample, true h = "
                             f"{case.truth.h:g} m. " + sm.monte_carlo_text(mc, hs) + "."))
            rows = [[_c(int(mc.seeds[i])), _c(f"{int(mc.final_model[i])} (h={hs[mc.final_model[i]]:g})"),
                     _c(bool(mc.final_model[i] == mc.right_model)),
                     _c(None if not np.isfinite(mc.time_to_right_model_s[i]) else float(mc.time_to_right_model_s[i])),
                     _c(float(mc.fraction_right_after_start[i])), _c(float(mc.peak_abs_ltr[i]))]
                    for i in range(len(mc.seeds))]
            blocks.append(_t("Monte Carlo runs", ("seed", "model at end", "right", "time to right model [s]",
                                                  "fraction of time right", "peak |LTR|"), rows))
        sections.append(Section("estimator-study", "Estimator in the loop", tuple(blocks)))

    if verify_result is not None:
        sections.append(_verify_section(d, verify_result))
    elif d.gains is not None:
        sections.append(Section("verify", "Adversarial verification", (
            _p(f"Not run for this page (`rolldesign report --no-verify`); run `rolldesign verify specs/{d.source_file}`."),)))

    return ReportContent(
        title=f"rolldesign report: {spec.name}",
        subtitle=spec.description,
        sections=tuple(sections),
        footer=(f"rolldesign {__version__}, spec {d.source_file} (SHA-256 {d.spec_sha256}). Numbers in tables "
                "marked with a dotted underline are the JSON artifact's (hover for the JSON path)."),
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

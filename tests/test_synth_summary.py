"""What `synth` says after writing (issue 14, item 1): the gain table with the margin to the LTR
limit, its verdict, and the warnings on stderr (an infeasible point emitted, a maneuver outside
the design set, no margin); and verify's progress off a terminal (item 2): a heartbeat line per
case on stderr, nothing of it on stdout. Small specs (one or two CG heights, 5 s runs): seconds."""

from __future__ import annotations

import io
import json
import re
import sys

import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app

from .helpers import design_for, spec_dict

runner = CliRunner()

TWO_H = {"uncertainty": {"cg_height_m": [0.5, 0.85]}, "design": {"duration_s": 5.0}}
# The verify of tests/test_adversary.py: one CG height, 40 ms nodes, small budgets, no IPOPT.
FAST_VERIFY = {"intervals": 75, "smoothing_mps2": [1.0, 0.3], "refine": "none",
               "search": {"population": 6, "generations": 4, "runs": 2, "knots": 12}}


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def write_spec(tmp_path, overrides: dict, *, drop_elk: bool = False, no_design: bool = False, name="car.yaml"):
    doc = _merge(spec_dict("mmst_table2"), overrides)
    if drop_elk:
        del doc["maneuvers"]["elk"]
    if no_design:
        del doc["design"]
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def synth(tmp_path, spec, *flags):
    out = tmp_path / "gen"
    r = runner.invoke(app, [*flags, "synth", str(spec), "--out", str(out)])
    return r, out


def flat(text: str) -> str:
    """Wrapped lines joined back (warnings and verdicts are wrapped to 100 columns)."""
    return re.sub(r"\s*\n\s+", " ", text)


def table_rows(stdout: str) -> list[dict[str, str]]:
    """The gain table's rows as {column: cell}, read by the header's column positions."""
    lines = stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.lstrip().startswith("h m"))
    head, rule = lines[i], lines[i + 1]
    spans = [m.span() for m in re.finditer(r"-+", rule)]
    names = [head[a:b].strip() for a, b in spans]
    rows = []
    for line in lines[i + 2:]:
        if line.startswith("verdict:"):
            break
        rows.append({n: line[a:b].strip() for n, (a, b) in zip(names, spans)})
    return rows


def test_the_table_carries_the_shipped_gains_and_margins_of_the_json(tmp_path):
    spec = write_spec(tmp_path, TWO_H)
    r, out = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output
    entries = json.loads((out / "mmst_table2" / "mmst_table2.json").read_text())["gains"]["entries"]
    rows = table_rows(r.stdout)
    assert len(rows) == len(entries) == 2
    for row, e in zip(rows, entries):
        assert float(row["h m"]) == e["cg_height_m"]
        assert row["K"] == f"{e['gain']:.1f}"
        b = e["binding_scenario"]
        assert row["maneuver"] == f"{b['maneuver']} x{b['steering_fraction']:g}"
        assert float(row["v m/s"]) == b["speed_mps"]
        assert row["peak |LTR|"] == f"{e['peak_ltr_simulation']:.4f}"
        assert row["margin"] == f"{1.0 - e['peak_ltr_simulation']:.4f}"
        assert row["margin %"] == f"{100.0 * (1.0 - e['peak_ltr_simulation']):.2f}"
        assert row["note"] == "at limit"  # design.ltr_margin 0: the bisection lands on the limit
    assert "k" not in rows[0] and "c" not in rows[0] and "N m/rad" not in r.stdout  # single-valued axes
    assert "verdict: the design set holds at all 2 grid points, with no margin" in flat(r.stdout)
    # (the "wrote PATH" lines carry pytest's temporary paths, whose length is not ours)
    assert all(len(line) <= 100 for line in r.output.splitlines() if not line.startswith("wrote "))

    # The pure stage behind it: the same numbers, unrounded.
    from rolldesign.analysis.summary import synth_summary

    s = synth_summary(design_for("mmst_table2", overrides=TWO_H))
    for row, e in zip(s.rows, entries):
        assert row.gain == e["gain"] and row.peak_ltr == e["peak_ltr_simulation"]
        assert row.margin == 1.0 - e["peak_ltr_simulation"] and row.feasible and row.at_limit
    assert s.unused_maneuvers == ("elk",) and s.infeasible == () and len(s.at_limit) == 2


def test_warnings_no_margin_and_a_maneuver_outside_the_design_set(tmp_path):
    spec = write_spec(tmp_path, TWO_H)
    r, _ = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output
    err = flat(r.stderr)
    assert f"warning: {spec}: maneuver 'elk' of `maneuvers` is not in design.maneuvers" in err
    assert f"warning: {spec}: the design set sits at limits.ltr_limit = 1 at all 2 grid points" in err
    assert "`rolldesign verify" in err and "will likely find" in err and "design.ltr_margin" in err
    assert "infeasible" not in err
    assert "warning:" not in r.stdout


def test_no_warning_with_a_margin_and_every_maneuver_designed(tmp_path):
    # The 1 % margin asks for a little more brake force at h = 0.85 (6.38 kN) than mu m g / 2 =
    # 6.3765 kN with the default friction 1.0: a grippier road keeps the brake warning away too.
    spec = write_spec(tmp_path, _merge(TWO_H, {"design": {"ltr_margin": 0.01}, "vehicle": {"tyre_road_friction": 1.1}}),
                      drop_elk=True)
    r, _ = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output
    assert r.stderr == ""
    rows = table_rows(r.stdout)
    assert all(float(row["margin"]) >= 0.0099 and "note" not in row for row in rows)
    assert re.search(r"verdict: the design set holds at all 2 grid points, smallest margin 0\.01\d\d "
                     r"\(1\.\d\d %\) at h=0\.\d+", flat(r.stdout))


def test_an_infeasible_point_emitted_is_warned_and_the_paper_sign_is_the_artifacts(tmp_path):
    spec = write_spec(tmp_path, _merge(TWO_H, {
        "design": {"on_infeasible": "emit", "bisection": {"gain_max": 800.0}},
        "controller": {"gain_sign": "paper"}}), drop_elk=True)
    r, out = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output  # emitted: exit 0, as before, but no longer silent
    entries = json.loads((out / "mmst_table2" / "mmst_table2.json").read_text())["gains"]["entries"]
    assert [e["feasible"] for e in entries] == [True, False]
    rows = table_rows(r.stdout)
    assert [row["K"] for row in rows] == [f"{e['gain']:.1f}" for e in entries] == ["-218.8", "-800.0"]
    assert rows[1]["note"] == "INFEASIBLE" and float(rows[1]["margin"]) < 0
    assert "paper sign" in r.stdout
    assert "verdict: no gain holds the design set at 1 of 2 grid point(s) (h=0.85)" in flat(r.stdout)
    err = flat(r.stderr)
    assert (f"warning: {spec}: 1 of 2 grid point(s) emitted infeasible under design.on_infeasible: emit "
            f"(h=0.85 peak {entries[1]['peak_ltr_simulation']:.4f})") in err
    assert "not in design.maneuvers" not in err
    # h=0.5 still sits at the limit, and says so; the infeasible point is not counted there.
    assert "at 1 of 2 grid points" in err


def test_quiet_drops_the_table_not_the_warnings(tmp_path):
    spec = write_spec(tmp_path, TWO_H)
    r, out = synth(tmp_path, spec, "-q")
    assert r.exit_code == 0, r.output
    assert r.stdout == ""
    assert "not in design.maneuvers" in flat(r.stderr) and "sits at limits.ltr_limit" in flat(r.stderr)
    assert (out / "mmst_table2" / "mmst_table2.json").exists()


def test_no_design_section_no_table_no_error(tmp_path):
    spec = write_spec(tmp_path, {}, no_design=True)
    r, _ = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output
    assert "no `design` section, so no proportional gains to tabulate" in r.stdout
    assert "h m" not in r.stdout and "verdict" not in r.stdout and r.stderr == ""


def test_several_k_and_c_and_long_maneuver_names_fit_100_columns(tmp_path):
    long = "a_recorded_worst_input_of_round_12_point_7_at_34_4"
    doc = _merge(spec_dict("mmst_table2"), {
        "uncertainty": {"cg_height_m": [0.5], "roll_stiffness_nm_per_rad": [36000, 40000],
                        "roll_damping_nms_per_rad": [5000, 6000]},
        "design": {"duration_s": 5.0, "maneuvers": [long]}})
    doc["maneuvers"] = {long: doc["maneuvers"]["step"]}
    spec = tmp_path / "car.yaml"
    spec.write_text(yaml.safe_dump(doc, sort_keys=False))
    r, out = synth(tmp_path, spec)
    assert r.exit_code == 0, r.output
    table = [line for line in r.output.splitlines() if not line.startswith("wrote ")]
    assert all(len(line) <= 100 for line in table), max(table, key=len)
    rows = table_rows(r.stdout)
    entries = json.loads((out / "mmst_table2" / "mmst_table2.json").read_text())["gains"]["entries"]
    assert [(float(row["k"]), float(row["c"])) for row in rows] == [
        (e["roll_stiffness_nm_per_rad"], e["roll_damping_nms_per_rad"]) for e in entries]
    assert "k in N m/rad, c in N m s/rad" in flat(r.stdout)
    assert [row["K"] for row in rows] == [f"{e['gain']:.1f}" for e in entries]
    for row in rows:
        name, frac = row["maneuver"].rsplit(" ", 1)
        assert frac == "x1" and name.endswith("...") and long.startswith(name.removesuffix("..."))
    assert "h=0.5 k=" in flat(r.stderr)  # the point named by its varying axes


# --------------------------------------------------------------------------- verify's progress
@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("verify")
    spec = write_spec(tmp, {"uncertainty": {"cg_height_m": [0.85]}, "design": {"duration_s": 5.0},
                            "verify": FAST_VERIFY})
    r = runner.invoke(app, ["verify", str(spec), "--out", str(tmp / "build")])
    return r, json.loads((tmp / "build" / "mmst_table2" / "verify.json").read_text()), spec


@pytest.mark.slow
def test_verify_off_a_terminal_prints_a_heartbeat_per_case_on_stderr(verified):
    r, doc, _ = verified
    assert r.exit_code == 1, r.output  # the step steer is not the worst case
    beats = [line for line in r.stderr.splitlines() if line.startswith("verify: ")]
    assert re.fullmatch(r"verify: mmst_table2: 2 case\(s\) to search \(grid point x speed x controller\), "
                        r"one line per finished case; rough estimate (\d+ s|\d+ min \d\d s) \(the simulator timed "
                        r"on this machine, \d+ ns per scenario-step; IPOPT at a typical 100 iterations per solve\)",
                        beats[0]), beats[0]
    assert re.fullmatch(r"verify: global search done \(.*\)", beats[1])
    cases = [line for line in beats if line.startswith("verify: case ")]
    assert len(cases) == 2 == len(doc["cases"])
    for n, (line, c) in enumerate(zip(cases, doc["cases"]), start=1):
        state = ("BREAKS" if c["controller"] == "proportional" else "exceeds") if c["breaks_limit"] else "holds"
        # Everything before the parenthesis (elapsed, left: the clock's) is deterministic.
        want = f"verify: case {n}/2 h=0.85 v=34.4 {c['controller']} peak {c['peak_ltr']:.4f} {state} ("
        assert line.startswith(want), (line, want)
    assert "verify: case" not in r.stdout and "global search done" not in r.stdout
    assert "verify mmst_table2: worst steering input" in r.stdout  # the results stay on stdout


def test_verify_quiet_has_no_heartbeat(tmp_path):
    spec = write_spec(tmp_path, {"uncertainty": {"cg_height_m": [0.5]}, "design": {"duration_s": 5.0},
                                 "limits": {"max_steering_wheel_angle_deg": 45},
                                 "verify": {**FAST_VERIFY, "controllers": ["proportional"]}})
    r = runner.invoke(app, ["-q", "verify", str(spec), "--out", str(tmp_path / "build")])
    assert r.exit_code == 0, r.output
    assert r.output == ""


def test_run_verify_reports_each_case_to_on_case_and_keeps_progress():
    from rolldesign.analysis.verify import CaseDone, run_verify

    d = design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.5]}, "design": {"duration_s": 5.0},
                                             "verify": {**FAST_VERIFY, "controllers": ["proportional", "none"]}})
    seen, steps = [], []
    res = run_verify(d, progress=lambda done, total, what: steps.append((done, total, what)),
                     on_case=lambda done, cases, case: seen.append((done, cases, case)))
    assert seen[0] == (0, 2, None)
    assert [(n, m) for n, m, _ in seen[1:]] == [(1, 2), (2, 2)]
    for (_, _, got), c in zip(seen[1:], res.cases):
        assert isinstance(got, CaseDone)
        assert (got.point, got.speed_mps, got.controller, got.gain, got.peak_ltr, got.breaks_limit) == (
            c.point, c.speed_mps, c.controller, c.gain, c.peak_ltr, c.breaks_limit)
    assert steps[0] == (1, 3, "global search") and [s[0] for s in steps] == [1, 2, 3]  # as before


def test_heartbeat_times_come_from_the_clock_and_close_the_line(monkeypatch, capsys):
    from rolldesign import cli
    from rolldesign.analysis.verify import CaseDone

    d = design_for("mmst_table2", overrides=TWO_H)
    beat = cli._Heartbeat(d)
    ticks = iter([10.0, 40.0, 70.0])  # the global search ends at 10 s, then 30 s per case
    beat.t0 = 0.0
    beat.clock = lambda: next(ticks)
    beat.on_case(0, 2, None)
    beat.progress(1, 3, "global search")
    p = d.points[1]
    beat.on_case(1, 2, CaseDone(point=p, speed_mps=34.4, controller="robust", gain=1.0, peak_ltr=1.25,
                                breaks_limit=True))
    beat.on_case(2, 2, CaseDone(point=p, speed_mps=34.4, controller="none", gain=0.0, peak_ltr=0.75,
                                breaks_limit=False))
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines()[1:] == [
        "verify: global search done (10 s elapsed)",
        "verify: case 1/2 h=0.85 v=34.4 robust peak 1.2500 BREAKS (40 s elapsed, about 30 s left)",
        "verify: case 2/2 h=0.85 v=34.4 none peak 0.7500 holds (1 min 10 s elapsed)",
    ]


def test_verify_progress_bar_is_on_stderr(monkeypatch):
    from rolldesign import cli

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(cli._State, "quiet", False)
    monkeypatch.setattr(sys, "stdout", Tty())
    with cli._Progress("verify", stderr=True) as cb:  # stdout a terminal, stderr not: no bar
        assert cb is None
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    monkeypatch.setattr(sys, "stderr", Tty())
    with cli._Progress("verify", stderr=True) as cb:
        assert callable(cb)
        cb(1, 2)
    assert sys.stdout.getvalue() == ""


def test_verify_work_estimate_counts_the_settings():
    """What verify will compute, from the settings alone: the global search's samples, the
    re-simulations and the exact polish per thresholded gain case over the evaluation horizon
    (the uncontrolled car, a linear loop: its structured families only), and IPOPT solves x
    intervals x the typical iterations (three widths for a thresholded law, none for the
    uncontrolled car under `refine: best`: its linear program is its worst input)."""
    from rolldesign.analysis import verify as V

    from .helpers import design_for

    over = {"uncertainty": {"cg_height_m": [0.6, 0.85]}, "design": {"duration_s": 5.0},
            "verify": {"intervals": 100, "refine": "best", "search": {"runs": 2, "population": 8, "generations": 5}}}
    d = design_for("mmst_table2", overrides=over)
    w = V.work_estimate(d)
    n_eval = round(5.0 / d.spec.design.time_step_s)
    assert w.cases == 4  # 2 points x 1 speed x (proportional, none)
    polish = d.spec.verify.polish.population * d.spec.verify.polish.generations
    assert w.scenario_steps == 2 * n_eval * (2 * 8 * 5 + V._EXACT_PER_CASE + polish) + 2 * n_eval * V._EXACT_PER_CASE
    assert w.interval_iterations == (2 * 3) * 100 * V._ITERATIONS_PER_SOLVE
    assert not w.compiled  # 600 interval-solves: below the compile threshold

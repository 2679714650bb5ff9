"""rolldesign simulate: the MMST paper's elk test (section 4, Fig. 4-7) on specs/mmst_table2.yaml,
the estimator in the loop, python-control as an oracle, and the command's files."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import re
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign.analysis import simulate as sm
from rolldesign.cli import app
from rolldesign.sim.controllers import ControllerChoice, Sensors, robust_gain
from rolldesign.model.vehicle import RollParams

from .helpers import ROOT, design_for

def flat(text: str) -> str:
    """Wrapped lines (continued with a two-space indent) as one."""
    return text.replace("\n  ", " ")


# The elk ends at 3.5 s (docs/maneuvers.md); nothing brakes after it, so 5 s hold every metric.
ELK_S = 5.0
H05 = RollParams(0.5, 36000.0, 5000.0)


@pytest.fixture(scope="module")
def mmst():
    return design_for("mmst_table2")


@pytest.fixture(scope="module")
def elk(mmst):
    """The paper's elk test: 90 deg at 124 km/h, true h = 0.5 m, none / robust / adaptive."""
    case = sm.make_case(mmst.spec, "elk", duration_s=ELK_S)
    assert case.truth == H05 and case.speed_mps == 34.4 and case.amplitude_deg == 90.0
    return sm.run_case(mmst, case, sm.default_controllers(mmst), Sensors())


def test_elk_uncontrolled_rolls_over_and_both_controllers_prevent_it(elk):
    peaks = {r.label: r.metrics.peak_abs_ltr for r in elk.runs}
    assert list(peaks) == ["none", "robust", "adaptive"]
    assert peaks["none"] > 1.0  # the paper: "the uncontrolled vehicle rolls over as |LTR| > 1"
    # Measured (docs/reproduction.md): none 1.267, robust 0.511, adaptive 0.987.
    assert peaks["robust"] < peaks["adaptive"] < 1.0
    assert peaks["none"] == pytest.approx(1.2673, abs=5e-4)


def test_adaptive_brakes_less_and_loses_less_speed_than_robust(elk):
    """The paper's Fig. 7 claim: much less actuation and less drop in speed."""
    rb, ad = elk.run("robust").metrics, elk.run("adaptive").metrics
    assert ad.peak_brake_force_n < 0.5 * rb.peak_brake_force_n  # 2316 vs 6484 N
    assert ad.brake_impulse_ns < 0.5 * rb.brake_impulse_ns  # 4448 vs 11315 N s
    assert ad.speed_lost_mps < 0.5 * rb.speed_lost_mps  # 3.42 vs 8.70 m/s
    assert elk.run("none").metrics.speed_lost_mps == 0.0


def test_estimator_selects_the_true_cg_height_shortly_after_the_start(elk):
    """Fig. 4: the worst case (0.85 m) until the steering starts, then 0.5 m."""
    run = elk.run("adaptive")
    start = elk.maneuver_start_s
    before = run.result.t < start
    assert np.all(run.selected[before] == 7)  # the worst-case initial model, held without excitation
    m = run.metrics
    assert m.right_model == 0 and m.final_model == 0
    # Measured: 0.156 s after the maneuver starts (t = 0.656 s), then held to the end.
    assert 0.0 < m.time_to_right_model_s < 0.25
    k = int(round((start + m.time_to_right_model_s) / elk.case.time_step_s))
    assert np.all(run.selected[k:] == 0) and run.selected[k - 1] != 0


@pytest.mark.slow
def test_estimator_selects_the_right_model_for_every_true_height(mmst):
    """Every grid height, and two off the grid (the nearest grid point is the right model)."""
    truths = [gp.params for gp in mmst.points] + [RollParams(0.62, 36000.0, 5000.0), RollParams(0.79, 36000.0, 5000.0)]
    want = [gp.index for gp in mmst.points] + [2, 6]
    for truth, idx in zip(truths, want):
        case = sm.make_case(mmst.spec, "elk", truth=truth, duration_s=4.5)
        m = sm.run_one(mmst, case, ControllerChoice("adaptive"), Sensors()).metrics
        assert m.right_model == idx
        assert m.final_model == idx, f"h = {truth.h}: ended on model {m.final_model}"
        assert m.time_to_right_model_s is not None and m.time_to_right_model_s < 0.5, truth


def test_noise_monte_carlo_counts_the_right_model(mmst):
    """Seeded Monte Carlo: a_y noise 0.1 m/s^2 and roll noise 0.2 deg per sample."""
    case = sm.make_case(mmst.spec, "elk", duration_s=4.5)
    sens = Sensors(noise_std_ay_mps2=0.1, noise_std_phi_rad=math.radians(0.2), seed=0)
    mc = sm.monte_carlo(mmst, case, sens, 4)
    assert list(mc.seeds) == [0, 1, 2, 3]
    assert mc.n_right == 4  # measured: 10 of 10 in the report's run
    assert np.all(np.isfinite(mc.time_to_right_model_s)) and np.all(mc.time_to_right_model_s < 1.0)
    assert np.all(mc.peak_abs_ltr < 1.0)
    text = sm.monte_carlo_text(mc, sm.grid_heights(mmst.points))
    assert "selected at the end in 4 of 4 runs" in text
    again = sm.monte_carlo(mmst, case, sens, 1)  # reproducible from the seed
    assert again.time_to_right_model_s[0] == mc.time_to_right_model_s[0]


def test_linear_loop_agrees_with_python_control_forced_response(mmst):
    """Always active (threshold 0), fixed speed: the robust loop is the LTI system
    x' = (A + B_u K C_ay) x + (B_delta + B_u K D_ay) delta. The simulator holds u over each
    sample (ZOH), so it differs from the continuous loop by O(Ts): the error halves with Ts."""
    import control as ct

    from rolldesign.design.estimator import synthesize_bank
    from rolldesign.design.gains import closed_loop
    from rolldesign.spec.loader import load_spec_text
    from rolldesign.model.vehicle import single_track

    from .helpers import spec_text

    errors = []
    for ts in (1e-3, 5e-4):
        text = spec_text("mmst_table2", overrides={
            "controller": {"activation_threshold_mps2": 0.0}, "estimator": {"sample_time_s": ts},
            "design": {"speed_dynamics": "constant", "time_step_s": ts}})
        spec = load_spec_text(text, "specs/mmst_table2.yaml").spec
        d = dataclasses.replace(mmst, spec=spec, bank=synthesize_bank(spec, mmst.vehicle, mmst.points))
        case = sm.make_case(spec, "elk", duration_s=4.0)
        assert case.time_step_s == ts
        res = sm.run_one(d, case, ControllerChoice("robust"), Sensors()).result
        k, _ = robust_gain(d.gains)
        a, b, c = closed_loop(d.vehicle, case.truth, case.speed_mps, k)
        m = single_track(d.vehicle, case.truth, case.speed_mps)
        out_c = np.vstack([np.eye(4), m.c_ay, c])
        out_d = np.array([[0.0], [0.0], [0.0], [0.0], [m.d_ay], [0.0]])
        y = ct.forced_response(ct.ss(a, b.reshape(4, 1), out_c, out_d), T=res.t, U=res.delta).outputs
        assert np.all(res.v == case.speed_mps)
        rel = [np.max(np.abs(sig - ref)) / np.max(np.abs(ref))
               for sig, ref in ((res.x[:, i], y[i]) for i in range(4))]
        rel.append(np.max(np.abs(res.ltr - y[5])) / np.max(np.abs(y[5])))
        rel.append(np.max(np.abs(res.u - k * y[4])) / np.max(np.abs(k * y[4])))
        errors.append(np.array(rel))
    assert np.all(errors[0] < 5e-3)  # measured 0.9 .. 3.6e-3
    np.testing.assert_allclose(errors[0] / errors[1], 2.0, rtol=0.1)  # first order in Ts: the ZOH


def test_integration_step_divides_the_sample_time():
    assert sm.integration_step(1e-3, 1e-3) == 1e-3
    assert sm.integration_step(1e-3, 5e-3) == 1e-3
    assert sm.integration_step(1e-3, 2.5e-3) == pytest.approx(2.5e-3 / 3)
    assert sm.integration_step(2e-3, 1e-3) == 1e-3


@pytest.mark.slow
def test_cli_writes_csv_plots_and_prints_the_summary(tmp_path, mmst):
    out = tmp_path / "out"
    r = CliRunner().invoke(app, [
        "simulate", str(ROOT / "specs" / "mmst_table2.yaml"), "--maneuver", "elk", "--duration", "3",
        "-c", "none,adaptive", "--noise-std-ay", "0.1", "--noise-std-roll", "0.2", "--seed", "5",
        "--monte-carlo", "2", "--cg-height", "0.5", "--out", str(out)])
    assert r.exit_code == 0, r.output
    for want in ("peak |LTR|", "time to right model", "none", "adaptive", "selected at the end in",
                 "true vehicle h=0.5 m", "true k, c from the grid's worst case"):
        assert want in flat(r.output)
    assert "\x1b[" not in r.output  # no progress bar: stdout is not a terminal
    folder = out / "mmst_table2"
    names = sorted(p.name for p in folder.iterdir())
    from rolldesign.analysis.plots import PANELS

    assert names == sorted(["simulate_elk.csv", "simulate_elk_monte_carlo.csv"]
                           + [f"simulate_elk_{p}.png" for p in PANELS])
    rows = list(csv.DictReader(io.StringIO((folder / "simulate_elk.csv").read_text())))
    assert len(rows) == 2 * 3001
    head = list(rows[0])
    assert head[:16] == ["controller", "t_s", "steering_wheel_deg", "delta_rad", "beta_rad", "psi_dot_radps",
                         "phi_dot_radps", "phi_rad", "a_y_mps2", "a_y_measured_mps2", "phi_measured_rad", "ltr",
                         "u_n", "v_mps", "selected_model", "selected_h_m"]
    assert head[16:] == [f"J_{i}" for i in range(8)]
    assert {r["controller"] for r in rows} == {"none", "adaptive"}
    last = [r for r in rows if r["controller"] == "adaptive"][-1]
    assert last["selected_model"] == "0" and float(last["selected_h_m"]) == 0.5
    assert (folder / "simulate_elk_ltr.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    mc = list(csv.DictReader(io.StringIO((folder / "simulate_elk_monte_carlo.csv").read_text())))
    assert [m["seed"] for m in mc] == ["5", "6"]

    # Same inputs, same bytes (plots included): nothing depends on the clock or the machine.
    from rolldesign.analysis.plots import simulation_plots

    case = sm.make_case(mmst.spec, "elk", duration_s=3.0)
    sens = Sensors(noise_std_ay_mps2=0.1, noise_std_phi_rad=math.radians(0.2), seed=5)
    sim = sm.run_case(mmst, case, (ControllerChoice("none"), ControllerChoice("adaptive")), sens)
    assert sm.csv_text(sim) == (folder / "simulate_elk.csv").read_text()
    pngs = simulation_plots(sim, ltr_limit=1.0, prefix="simulate_elk", title="mmst_table2, elk")
    for name, data in pngs.items():
        assert data == (folder / name).read_bytes(), name
        assert b"matplotlib" not in data.lower()  # no Software/version chunk

    q = CliRunner().invoke(app, ["-q", "simulate", str(ROOT / "specs" / "mmst_table2.yaml"), "-m", "step",
                                 "--duration", "0.5", "-c", "none", "--out", str(out)])
    assert q.exit_code == 0 and q.output == ""


@pytest.mark.parametrize("args, message", [
    (["-m", "moose"], "unknown maneuver 'moose'"),
    (["-m", "elk", "-c", "sliding"], "sliding_mode.enabled"),
    (["-m", "elk", "-c", "lqr"], "--controller 'lqr'"),
    (["-m", "elk", "--cg-height", "3.0"], "statically roll-unstable"),
    (["-m", "elk", "--fraction", "1.5"], "--fraction"),
    (["-m", "elk", "--speed", "124"], "--speed must be <= 100 m/s (360 km/h), got 124 m/s (446.4 km/h); the speed "
                                      "is in m/s: for 124 km/h give --speed 34.4"),
    (["-m", "fishook"], "unknown maneuver 'fishook' (did you mean 'fishhook'?): the spec's maneuvers are elk, step; "
                        "the library's (docs/maneuvers.md, with their defaults) are step_steer, sine, elk,"),
])
def test_cli_bad_input_exits_2(tmp_path, args, message):
    r = CliRunner().invoke(app, ["simulate", str(ROOT / "specs" / "mmst_table2.yaml"), *args, "--out",
                                 str(tmp_path)])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert not any(tmp_path.iterdir())


def test_progress_bar_only_on_a_terminal(monkeypatch):
    from rolldesign import cli

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr(sys, "stdout", tty)
    monkeypatch.setattr(cli._State, "quiet", False)
    with cli._Progress("work") as cb:
        assert callable(cb)
        cb(1, 2)
    monkeypatch.setattr(cli._State, "quiet", True)
    with cli._Progress("work") as cb:
        assert cb is None
    monkeypatch.setattr(cli._State, "quiet", False)
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    with cli._Progress("work") as cb:
        assert cb is None


# --------------------------------------------------------------------------- issue 14, item 7
def test_summary_fits_100_columns_flags_what_is_over_a_limit(elk, mmst):
    table = sm.summary_table(elk, mmst.spec)
    lines = sm.summary_lines(table)
    assert max(len(line) for line in lines) <= 100
    assert lines[0].split() == ["none", "robust", "adaptive"]
    rows = {line[:23].strip(): line[23:].split() for line in lines[2:] if not line.startswith("!")}
    # h = 0.5: the car without control rolls over (1.2673); the robust gain brakes 6.48 kN, above
    # mu m g / 2 = 6.38 kN; the adaptive one neither.
    assert rows["peak |LTR|"] == ["1.2673!", "0.5110", "0.9870"]
    assert rows["peak brake force [kN]"] == ["0.00", "6.48!", "2.32"]
    assert rows["brake impulse [kN s]"] == ["0.00", "11.31", "4.45"]
    assert lines[-2:] == ["! peak |LTR| above limits.ltr_limit = 1",
                          "! peak brake force above what the tyres give, F_max = mu m g / 2 = 6.38 kN (mu = 1)"]
    # The digits of a column align whether or not a value is flagged (both rows have 4 decimals).
    ltr = next(line for line in lines if line.startswith("peak |LTR|"))
    rms = next(line for line in lines if line.startswith("RMS LTR"))
    assert [m.start() for m in re.finditer(r"\.", ltr)] == [m.start() for m in re.finditer(r"\.", rms)]
    # A style (red on a terminal) wraps each flagged cell after padding, nothing else.
    styled = sm.summary_lines(table, flag_style=lambda t: f"<{t}>")
    assert sum(line.count("<") for line in styled) == 2
    assert [re.sub(r"[<>]", "", line).rstrip() for line in styled] == lines


def test_summary_splits_its_columns_when_they_do_not_fit():
    t = sm.SummaryTable(header=("", *(f"controller_{i} " for i in range(9))),
                        rows=(("peak |LTR|", *(f"0.{i}000 " for i in range(9))),),
                        flagged=((False,) * 10,), notes=())
    lines = sm.summary_lines(t, width=60)
    assert max(len(line) for line in lines) <= 60
    heads = [line for line in lines if "controller_" in line]
    assert len(heads) == 3 and all(len(line.split()) == 3 for line in heads)  # 3 + 3 + 3 columns


def test_plots_draw_none_beneath_and_keep_legends_off_the_axes(elk):
    from matplotlib.figure import Figure

    from rolldesign.analysis import plots

    sim = dataclasses.replace(elk, runs=(elk.run("adaptive"), elk.run("robust"), elk.run("none")))
    fig = Figure(figsize=(7.0, 3.2), dpi=100, layout="constrained")
    ax = fig.subplots()
    plots._overlay(ax, sim, lambda r: r.result.ltr, "LTR_d")
    plots._legend(ax, sim)
    z = {line.get_label(): line.get_zorder() for line in ax.get_lines()}
    assert z["none"] < z["adaptive"] < z["robust"]  # none first, beneath the others
    width = {line.get_label(): line.get_linewidth() for line in ax.get_lines()}
    assert width["none"] > width["adaptive"] > width["robust"]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    legend = ax.get_legend()
    box, axes_box = legend.get_window_extent(canvas.get_renderer()), ax.get_window_extent(canvas.get_renderer())
    assert box.x0 >= axes_box.x1  # beside the axes, over no curve
    assert [t.get_text() for t in legend.get_texts()] == ["adaptive", "robust", "none"]  # the order given


def test_library_maneuvers_by_name_and_the_worst_case_truth(mmst):
    spec = mmst.spec
    assert sm.worst_case_truth(spec) == RollParams(0.85, 36000.0, 5000.0)
    case = sm.make_case(spec, "fishhook", duration_s=1.0)
    assert case.library and case.profile == sm.library_maneuver("fishhook") and case.profile.rate_degps == 720.0
    own = sm.make_case(spec, "elk", duration_s=1.0)
    assert not own.library and own.profile is spec.maneuvers["elk"]  # the spec's name wins
    assert set(sm.LIBRARY_MANEUVERS) == {"step_steer", "sine", "elk", "double_lane_change", "fishhook",
                                         "sine_with_dwell", "j_turn"}
    run = sm.run_one(mmst, dataclasses.replace(case, truth=H05), ControllerChoice("none"), Sensors())
    assert run.steering_wheel_deg.max() == pytest.approx(90.0)  # ramps to 90 deg at 720 deg/s by 0.625 s


def test_cli_defaults_to_the_worst_case_and_names_it(tmp_path):
    from .helpers import spec_text

    spec = tmp_path / "car.yaml"  # two heights and a 2 s design set: a quick design
    spec.write_text(spec_text("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.5, 0.85]},
                                                        "design": {"duration_s": 2.0}}))
    r = CliRunner().invoke(app, ["simulate", str(spec), "-m", "j_turn", "--duration", "1", "-c", "none",
                                 "--speed", "36", "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    out = flat(r.stdout)
    assert "'j_turn' (the library's, with its defaults: docs/maneuvers.md)" in out
    assert "36 m/s (129.6 km/h)" in out and "true vehicle h=0.85 m k=36000 c=5000; right model 1" in out
    assert ("the true vehicle is the grid's worst case h=0.85 m k=36000 c=5000 (highest CG, softest and least "
            "damped suspension: the robust gain's design point)") in out
    assert "peak brake force [kN]" in out and "peak brake [N]" not in out
    assert max(len(line) for line in r.stdout.splitlines() if not line.startswith("wrote ")) <= 100
    assert (f"warning: {spec}: --speed 36 m/s (129.6 km/h) is above limits.max_speed_mps = 34.4 m/s (123.8 km/h)"
            in flat(r.stderr))
    assert (tmp_path / "out" / "mmst_table2" / "simulate_j_turn.csv").exists()

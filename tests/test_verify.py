"""`rolldesign verify`: the adversarial search finds inputs at least as bad as the design set, stays
within the steering limits, reports exact re-simulated peaks, approaches the L1 bound of the linear
loops (an analytic oracle), and maps its outcome to exit codes."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.errors import SpecError
from rolldesign.design.gains import certified_peak_ltr
from rolldesign.analysis.verify import run_verify, summary_table, verify_files, verify_json

from .helpers import ROOT, design_for, spec_dict, spec_text

runner = CliRunner()

# A reduced paper case: one grid point (the worst case), a coarser OCP grid (40 ms intervals).
FAST_VERIFY = {"intervals": 75, "smoothing_mps2": [1.0, 0.3]}
H085 = {"uncertainty": {"cg_height_m": [0.85]}, "verify": FAST_VERIFY}


@pytest.fixture(scope="module")
def h085():
    return run_verify(design_for("mmst_table2", overrides=H085))


def _limits(result):
    ratio = result.steering_ratio
    return (math.radians(result.max_steering_wheel_angle_deg) / ratio,
            math.radians(result.max_steering_wheel_rate_degps) / ratio)


@pytest.mark.slow
def test_at_least_as_bad_as_the_design_set(h085):
    res = h085
    assert [c.controller for c in res.cases] == ["proportional", "none"]
    for c in res.cases:
        # The design_worst start re-simulates the design maneuver (resampled to the OCP grid and
        # delayed to peak at T); the search only adds candidates to it.
        assert c.peak_ltr >= c.design_peak_ltr - 2e-3, c.controller
        assert c.design_scenario.maneuver == "step" and c.design_scenario.fraction == 1.0
        start = [a for a in c.attempts if a.start == "design_worst" and a.status == "start"][0]
        assert start.peak_ltr == pytest.approx(c.design_peak_ltr, abs=2e-3)
        assert c.peak_ltr == max(a.peak_ltr for a in c.attempts)
    prop, none = res.cases
    assert any(a.status == "Solve_Succeeded" for a in prop.attempts)
    # The uncontrolled car is a linear loop: its worst input is the linear program's (the
    # `linear_optimum` family), and with `refine: best` IPOPT does not run for it.
    assert all(a.status == "start" for a in none.attempts) and none.found_by.endswith(" start")
    # The step steer was not the worst case: the proportional law at its minimal gain (design
    # peak 1.0) breaks the limit for a steering input within the same angle and rate limits.
    assert prop.design_peak_ltr == pytest.approx(1.0, abs=1e-3)
    assert prop.peak_ltr > 1.2 and prop.breaks_limit and res.breaks_limit
    assert none.peak_ltr > none.design_peak_ltr + 0.3
    assert "BREAKS" in summary_table(res)


@pytest.mark.slow
def test_worst_input_is_within_the_limits_and_its_peak_is_exact(h085):
    res = h085
    dmax, rmax = _limits(res)
    for c in res.cases:
        dt = c.t_s[1] - c.t_s[0]
        assert c.delta_rad[0] == 0.0 and np.max(np.abs(c.delta_rad)) <= dmax
        assert np.max(np.abs(np.diff(c.delta_rad))) / dt <= rmax * (1 + 1e-12)
        # The trace is the numpy reference simulator (same RK4 as the numba kernel that gave the peak).
        tr = c.trace
        assert np.max(np.abs(tr.ltr)) == pytest.approx(c.peak_ltr, rel=1e-9)
        assert tr.t_s[np.argmax(np.abs(tr.ltr))] == pytest.approx(c.t_peak_s)
        assert np.allclose(tr.delta_rad, np.interp(tr.t_s, c.t_s, c.delta_rad))
        if c.controller == "proportional":
            on = np.abs(tr.ay_mps2) > res.activation_threshold_mps2
            assert np.allclose(tr.u_n[on], c.gain * tr.ay_mps2[on]) and np.all(tr.u_n[~on] == 0.0)
            assert tr.speed_mps[-1] < c.speed_mps  # braking: m v' = -|u|


@pytest.fixture(scope="module")
def h085_final_points():
    """The case of ``h085`` as verify ran before: IPOPT's final points only, no exact polish (the
    verify settings do not enter the case seeds: the same global search)."""
    d = design_for("mmst_table2", overrides={**H085, "verify": {**FAST_VERIFY, "polish": {"generations": 0}}})
    return run_verify(d, iterates=False)


@pytest.mark.slow
def test_every_iterate_and_the_polish_only_add(h085, h085_final_points):
    new, old = h085.cases[0], h085_final_points.cases[0]
    assert new.controller == old.controller == "proportional"
    solves = [a for a in new.attempts if a.status != "polish"]
    # The same starts and the same IPOPT runs (recording the iterates does not change the path).
    key = lambda a: (a.start, a.smoothing_mps2, a.status, a.iterations)  # noqa: E731
    assert [key(a) for a in solves] == [key(a) for a in old.attempts]
    for a, b in zip(solves, old.attempts):
        assert a.peak_ltr >= b.peak_ltr  # the final point is among the iterates
        if a.status == "start":
            assert a.iterate is None and a.peak_ltr == b.peak_ltr
        else:
            assert 0 <= a.iterate <= a.iterations
            assert (a.peak_ltr == b.peak_ltr) if a.iterate == a.iterations else (a.peak_ltr > b.peak_ltr)
    assert any(a.iterate is not None and a.iterate < a.iterations for a in solves), "no iterate beat a final point"
    assert new.peak_ltr >= old.peak_ltr
    polished = [a for a in new.attempts if a.status == "polish"]
    assert len(polished) <= 1
    if polished:
        assert new.found_by.endswith(" + exact polish") and new.peak_ltr == polished[0].peak_ltr
        assert polished[0].peak_ltr > max(a.peak_ltr for a in solves)
    # Reported in the JSON.
    doc = json.loads(verify_json(h085))
    assert [a["iterate"] for a in doc["cases"][0]["attempts"]] == [a.iterate for a in new.attempts]


@pytest.mark.slow
def test_the_uncontrolled_cars_linear_program_is_its_worst_input(h085):
    """K = 0 is a linear loop: with `refine: best` verify takes the linear program's input and runs
    no IPOPT nor CMA-ES; refining every start finds no more (up to the discretisation)."""
    lp = h085.cases[1]
    assert lp.controller == "none" and all(a.status == "start" for a in lp.attempts)
    assert lp.search.evaluations < 400  # the families and the known starts only, no CMA-ES samples
    d = design_for("mmst_table2", overrides={**H085, "verify": {**FAST_VERIFY, "controllers": ["none"],
                                                                "refine": "all"}})
    (c,) = run_verify(d).cases
    refined = [a.peak_ltr for a in c.attempts if a.status != "start"]
    assert refined and max(refined) <= lp.peak_ltr * (1 + 1e-3)
    assert c.peak_ltr == pytest.approx(lp.peak_ltr, rel=1e-3)


@pytest.mark.parametrize("case", ["uncontrolled", "always_active"])
@pytest.mark.slow
def test_linear_loops_approach_the_l1_bound(case):
    """With no threshold the loop is linear at constant speed: no input with |delta| <= delta_max
    exceeds delta_max x L1 (gains.certified_peak_ltr), and with a loose rate limit the bang-bang
    input in step with the impulse response nearly reaches it. The smoothed OCP and the exact
    re-simulation agree (nothing is smoothed here)."""
    over = {"uncertainty": {"cg_height_m": [0.7]},
            "limits": {"max_steering_wheel_rate_degps": 5000.0},
            "design": {"speed_dynamics": "constant"},
            "verify": {"controllers": ["none" if case == "uncontrolled" else "proportional"], "intervals": 150,
                       "starts": ["design_worst"]}}
    if case == "always_active":
        over["controller"] = {"activation_threshold_mps2": 0.0}
    d = design_for("mmst_table2", overrides=over)
    (c,) = run_verify(d).cases
    dmax = math.radians(90.0) / 18.0
    bound = certified_peak_ltr(d.vehicle, c.point.params, c.gain, [34.4], dmax)[0]
    assert c.l1_bound == pytest.approx(bound)
    assert (c.gain == 0.0) == (case == "uncontrolled")
    assert 0.98 * bound < c.peak_ltr <= bound * (1 + 1e-6)
    solved = [a for a in c.attempts if a.status == "Solve_Succeeded"]
    assert solved and all(a.smoothing_mps2 is None for a in solved)  # nothing to smooth
    best = max(solved, key=lambda a: a.smoothed_peak_ltr)
    assert best.smoothed_peak_ltr <= bound * (1 + 1e-6)
    # Smoothed model (RK4 at 20 ms) vs exact loop (RK4 at 1 ms) at the horizon, same input.
    tr = c.trace
    k = int(round(3.0 / (tr.t_s[1] - tr.t_s[0])))
    assert abs(tr.ltr[k]) == pytest.approx(best.smoothed_peak_ltr, rel=2e-3)
    # From a plain step steer, the search climbs far above it (the start is not the answer).
    assert c.design_peak_ltr < 0.9 * c.peak_ltr


@pytest.mark.slow
def test_speeds_are_checked():
    d = design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.5]}, "verify": {"speeds_mps": [40.0]}})
    with pytest.raises(SpecError, match=r"verify.speeds_mps\[0\]: must be <= limits.max_speed_mps"):
        run_verify(d)
    with pytest.raises(SpecError, match="no `design` section"):
        run_verify(design_for("mmst_table2", no_design=True))


@pytest.mark.slow
def test_files_and_json(h085):
    files = verify_files(h085)
    assert sorted(files) == ["mmst_table2/verify.json", "mmst_table2/verify_p0_v34.4.png"]
    assert files["mmst_table2/verify_p0_v34.4.png"][:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(files["mmst_table2/verify.json"])
    assert doc["breaks_limit"] is True and doc["ltr_limit"] == 1.0
    assert doc["settings"]["intervals"] == 75 and doc["settings"]["speeds_mps"] == [34.4]
    for c, j in zip(h085.cases, doc["cases"]):
        assert j["peak_ltr"] == c.peak_ltr and j["design_set"]["peak_ltr"] == c.design_peak_ltr
        assert j["worse_than_design_set"] is True
        assert len(j["input"]["steering_wheel_deg"]) == 76
        assert max(abs(x) for x in j["input"]["steering_wheel_deg"]) <= 90.0 * (1 + 1e-12)


# --------------------------------------------------------------------------- the command
def _write(tmp_path, overrides=None, no_design=False):
    p = tmp_path / "mmst_table2.yaml"
    p.write_text(spec_text("mmst_table2", overrides=overrides, no_design=no_design))
    return p


@pytest.mark.slow
def test_cli_exit_1_when_a_controlled_case_breaks(tmp_path):
    spec = _write(tmp_path, H085)
    r = runner.invoke(app, ["verify", str(spec), "--out", str(tmp_path / "out")])
    assert r.exit_code == 1, r.output
    assert "BREAKS" in r.output and "exceed limits.ltr_limit" in r.output
    doc = json.loads((tmp_path / "out" / "mmst_table2" / "verify.json").read_text())
    assert doc["breaks_limit"] is True and doc["spec"]["file"] == "mmst_table2.yaml"
    assert (tmp_path / "out" / "mmst_table2" / "verify_p0_v34.4.png").is_file()


@pytest.mark.slow
def test_cli_exit_0_when_nothing_breaks(tmp_path):
    # Half the steering limit: delta_max x L1 of the uncontrolled h = 0.5 car is 0.77 < 1, so the
    # gain is 0 and no input within the limits can break the limit.
    spec = _write(tmp_path, {"uncertainty": {"cg_height_m": [0.5]}, "limits": {"max_steering_wheel_angle_deg": 45},
                             "verify": FAST_VERIFY})
    r = runner.invoke(app, ["verify", str(spec), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "out" / "mmst_table2" / "verify.json").read_text())
    assert doc["breaks_limit"] is False
    assert all(0.7 < c["peak_ltr"] < c["always_active_l1_bound"] * (1 + 1e-6) for c in doc["cases"])


@pytest.mark.slow
def test_cli_exit_2_and_3(tmp_path):
    r = runner.invoke(app, ["verify", str(_write(tmp_path, no_design=True)), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no `design` section" in r.output
    r = runner.invoke(app, ["verify", str(tmp_path / "missing.yaml")])
    assert r.exit_code == 2 and "no such file" in r.output
    fast = _write(tmp_path, {"uncertainty": {"cg_height_m": [0.5]}, "verify": {"speeds_mps": [20.0, 50.0]}})
    r = runner.invoke(app, ["verify", str(fast), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2  # file, line and key path, as for the loader's own errors
    assert re.search(rf"error: {re.escape(str(fast))}:\d+: verify.speeds_mps\[1\]: must be <= limits.max_speed_mps",
                     r.output), r.output
    bad = _write(tmp_path, {"uncertainty": {"cg_height_m": [0.85]}, "design": {"bisection": {"gain_max": 10.0}}})
    r = runner.invoke(app, ["verify", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 3 and "[gains]" in r.output
    assert not (tmp_path / "o").exists()


def test_verify_section_is_validated(tmp_path):
    d = spec_dict("mmst_table2")
    d["verify"] = {"controllers": ["adaptive"], "intervals": 2}
    p = tmp_path / "x.yaml"
    p.write_text(yaml.safe_dump(d))
    r = runner.invoke(app, ["validate", str(p)])
    assert r.exit_code == 2
    assert "verify.controllers" in r.output and "verify.intervals" in r.output


def test_casadi_is_imported_only_by_verify():
    code = "import sys, rolldesign.cli, rolldesign.design.compose, rolldesign.analysis.verify; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------- the sliding-mode law
# specs/lmi_bus.yaml (sliding_mode.enabled), one speed, a short coarse OCP (20 ms intervals).
SLIDING_VERIFY = {"controllers": ["sliding"], "speeds_mps": [40.0], "horizon_s": 2.0, "intervals": 100}


@pytest.fixture(scope="module")
def lmi_sliding():
    d = design_for("lmi_bus", overrides={"verify": SLIDING_VERIFY})
    return d, run_verify(d)


def _sliding_exact(d, c, duration_s):
    from rolldesign.sim.closedloop import simulate
    from rolldesign.design.slidingmode import sliding_mode_controller

    spec = d.spec
    return simulate(d.vehicle, c.point.params, speed_mps=c.speed_mps,
                    steering=lambda t: float(np.interp(t, c.t_s, c.delta_rad)),
                    controller=sliding_mode_controller(d.sliding, d.sliding.scheduled, c.point.index),
                    duration_s=duration_s, time_step_s=spec.design.time_step_s,
                    speed_dynamics=spec.design.speed_dynamics, max_brake_force_n=spec.controller.max_brake_force_n)


def test_sliding_at_least_as_bad_as_its_design_set(lmi_sliding):
    from rolldesign.sim.closedloop import simulate
    from rolldesign.sim.maneuvers import steering_wheel_deg
    from rolldesign.design.slidingmode import sliding_mode_controller

    d, res = lmi_sliding
    (c,) = res.cases
    assert c.controller == "sliding" and c.gain == 0.0 and "sliding" in res.settings.controllers
    assert c.peak_ltr >= c.design_peak_ltr - 2e-3
    assert c.peak_ltr == max(a.peak_ltr for a in c.attempts)
    assert any(a.status == "Solve_Succeeded" for a in c.attempts)
    # The design set's peak is the step of the paper under the exact sliding law (closedloop).
    spec = d.spec
    gp = c.point
    to_road = math.radians(1.0) / spec.vehicle.steering_ratio
    step = spec.maneuvers["step"]
    run = simulate(d.vehicle, gp.params, speed_mps=40.0,
                   steering=lambda t: float(steering_wheel_deg(step, np.array([t]), 40.0)[0]) * to_road,
                   controller=sliding_mode_controller(d.sliding, d.sliding.scheduled, gp.index),
                   duration_s=res.evaluation_duration_s, time_step_s=spec.design.time_step_s,
                   speed_dynamics="constant")
    assert c.design_peak_ltr == pytest.approx(float(np.max(np.abs(run.ltr))), rel=1e-3)
    # The law keeps the car far from the limit: it holds for every input found, and the linear
    # boundary-layer loop's L1 bound is a tight reference (the law barely leaves the layer).
    assert not c.breaks_limit and not res.breaks_limit
    assert c.peak_ltr <= c.l1_bound * 1.01
    assert "sliding" in summary_table(res)


def test_sliding_worst_input_is_within_the_limits_and_exact(lmi_sliding):
    d, res = lmi_sliding
    (c,) = res.cases
    dmax, rmax = _limits(res)
    dt = c.t_s[1] - c.t_s[0]
    assert c.delta_rad[0] == 0.0 and np.max(np.abs(c.delta_rad)) <= dmax
    assert np.max(np.abs(np.diff(c.delta_rad))) / dt <= rmax * (1 + 1e-12)
    # The reported peak is closedloop.simulate with slidingmode.sliding_mode_controller (exact sat).
    run = _sliding_exact(d, c, res.evaluation_duration_s)
    assert float(np.max(np.abs(run.ltr))) == pytest.approx(c.peak_ltr, rel=1e-12)
    assert run.t[np.argmax(np.abs(run.ltr))] == pytest.approx(c.t_peak_s)
    tr = c.trace
    n = len(tr.t_s)
    assert np.array_equal(tr.ltr, run.ltr[:n]) and np.array_equal(tr.u_n, run.u[:n])
    assert np.allclose(tr.delta_rad, np.interp(tr.t_s, c.t_s, c.delta_rad))
    # The smoothed OCP model (RK4 at 20 ms, smooth sat) agrees with the exact law at the horizon.
    best = max((a for a in c.attempts if a.status != "start"), key=lambda a: a.peak_ltr)
    k = int(round(res.settings.horizon_s / (tr.t_s[1] - tr.t_s[0])))
    assert abs(run.ltr[k]) == pytest.approx(best.smoothed_peak_ltr, rel=5e-3)
    doc = json.loads(verify_files(res)["lmi_bus/verify.json"])
    assert doc["cases"][0]["controller"] == "sliding" and doc["cases"][0]["peak_ltr"] == c.peak_ltr


@pytest.mark.parametrize("rule", ["linear_in_inverse_speed", "linear_in_speed"])
def test_sliding_ocp_tables_follow_surface_at(rule):
    """The CasADi speed interpolation of the OCP is the firmware's rule (slidingmode.surface_at):
    linear in 1/v or v between the design speeds, clamped outside."""
    import casadi as ca

    from rolldesign.design.slidingmode import surface_at
    from rolldesign.analysis.verify import _SlidingLaw

    d = design_for("lmi_bus", overrides={"sliding_mode": {"speed_interpolation": rule}})
    law = _SlidingLaw.of(d.sliding, 0)
    v = ca.SX.sym("v")
    f = ca.Function("f", [v], list(law.at(ca, v)))
    for speed in (12.0, 20.0, 21.3, 25.0, 27.7, 33.0, 39.9, 40.0, 55.0):
        s_row, eq_row, g = (np.array(y, dtype=float).ravel() for y in f(speed))
        ref = surface_at(d.sliding, d.sliding.scheduled, 0, speed)
        assert np.allclose(s_row, ref.s_row, rtol=1e-12, atol=0) and np.allclose(eq_row, ref.eq_row, rtol=1e-12)
        assert g[0] == pytest.approx(ref.switching_gain, rel=1e-12)


@pytest.mark.slow
def test_sliding_is_a_default_only_with_the_sliding_design(tmp_path):
    d = design_for("lmi_bus", overrides={"verify": {"speeds_mps": [40.0], "horizon_s": 2.0, "intervals": 100,
                                                    "starts": ["l1"]}})
    assert d.spec.verify.controllers == ("proportional", "none")  # the schema default is unchanged
    res = run_verify(d)
    assert [c.controller for c in res.cases] == ["proportional", "none", "sliding"]
    with pytest.raises(SpecError, match=r"verify.controllers: `sliding` needs the sliding-mode design"):
        run_verify(design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.5]},
                                                        "verify": {"controllers": ["sliding"]}}))

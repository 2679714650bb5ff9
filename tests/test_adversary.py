"""The global adversary (rolldesign.analysis.adversary) and its use by `verify`: reproducible from its seed,
the worst input of a linear loop found to within a few % of its L1 bound (an analytic oracle), at
least as bad as the design set, levers that hold when re-simulated by the independent numpy
simulator (and "no gain holds" where the threshold binds), and `verify --save-worst` files in the
`recorded` maneuver's format, within the limits and byte-reproducible."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign.analysis import adversary as adv
from rolldesign.cli import app
from rolldesign.design.gains import certified_peak_ltr
from rolldesign.model.vehicle import single_track
from rolldesign.spec.recorded import limit_problems, parse_recorded
from rolldesign.sim.kernel import Batch, LoopSettings, horizon_steps, plant_table, simulate_reference
from rolldesign.analysis.verify import run_verify, summary_table, verify_json, worst_input_files

from .helpers import design_for, spec_text

runner = CliRunner()

# One grid point (the paper's worst case), 40 ms nodes, small budgets, runs of 5 s (the peaks
# come before 4 s; the step steer's gains are those of 10 s): seconds, not minutes.
SMALL_SEARCH = {"population": 6, "generations": 4, "runs": 2, "knots": 12}
FAST = {"intervals": 75, "smoothing_mps2": [1.0, 0.3], "refine": "none", "search": SMALL_SEARCH}
H085 = {"uncertainty": {"cg_height_m": [0.85]}, "design": {"duration_s": 5.0}, "verify": FAST}


@pytest.fixture(scope="module")
def h085():
    d = design_for("mmst_table2", overrides=H085)
    return d, run_verify(d)


def _space(d, *, horizon=3.0, intervals=75):
    spec = d.spec
    ratio = spec.vehicle.steering_ratio
    duration = max(spec.design.duration_s, horizon)
    return adv.SearchSpace(
        t_nodes=np.arange(intervals + 1) * (horizon / intervals),
        delta_max=math.radians(spec.limits.max_steering_wheel_angle_deg) / ratio,
        rate_max=math.radians(spec.limits.max_steering_wheel_rate_degps) / ratio,
        time_step_s=spec.design.time_step_s, n_steps=horizon_steps(duration, spec.design.time_step_s),
        loop=dataclasses.replace(LoopSettings.from_spec(spec), settle_tolerance=None))


def _case(d, i=0, speed=34.4, controller="proportional", seed=0):
    gain = d.gains.entries[i].gain if controller == "proportional" else 0.0
    return adv.SearchCase(plant=i, speed_mps=speed, gain=gain, model=single_track(d.vehicle, d.points[i].params, speed),
                          seed=adv.case_seed(d.spec_sha256, i, speed, controller, seed))


def _reference_peak(d, delta, space, gain, **loop_changes):
    """Peak |LTR_d| of one input at the nodes under the numpy reference simulator (no kernel, no settle exit)."""
    plants = plant_table(d.vehicle, [p.params for p in d.points])
    ins = adv.steering_rows(np.asarray(delta)[None, :], space.t_nodes, space.time_step_s, space.n_steps)
    res = simulate_reference(plants, ins, Batch(plant=np.array([0]), steering=np.array([0]),
                                                speed_mps=np.array([34.4]), gain=np.array([float(gain)])),
                             settings=dataclasses.replace(space.loop, **loop_changes), stop_at_violation=False)
    return float(res.peak_ltr[0])


def _admissible(delta, space):
    dt = np.diff(space.t_nodes)
    return (delta[0] == 0.0 and np.max(np.abs(delta)) <= space.delta_max
            and np.all(np.abs(np.diff(delta)) <= space.rate_max * dt * (1 + 1e-12)))


# --------------------------------------------------------------------------- the search
@pytest.mark.slow
def test_same_seed_same_result_and_seeds_follow_the_case():
    d = design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.85]}})
    space = _space(d)
    plants = plant_table(d.vehicle, [p.params for p in d.points])
    cases = [_case(d), _case(d, controller="none")]
    kw = dict(space=space, population=6, generations=5, runs=2, knots=10, families=adv.FAMILIES)
    a = adv.global_search(plants, cases, **kw)
    b = adv.global_search(plants, cases, **kw)
    for ra, rb in zip(a, b):
        assert ra.evaluations == rb.evaluations > 0
        for ca, cb in zip(ra.runs + (ra.family_best,), rb.runs + (rb.family_best,)):
            assert ca.source == cb.source and ca.peak_ltr == cb.peak_ltr and np.array_equal(ca.delta_rad, cb.delta_rad)
            assert _admissible(ca.delta_rad, space)
    # Each run's best is at least its base, and the runs start from distinct inputs.
    for r in a:
        assert all(c.peak_ltr >= 0.0 for c in r.runs) and r.best.peak_ltr >= r.family_best.peak_ltr
    # Batching does not change a case's result (its random choices come from its own seed only).
    (alone,) = adv.global_search(plants, cases[1:], **kw)
    assert [c.peak_ltr for c in alone.runs] == [c.peak_ltr for c in a[1].runs]
    # The seed is a function of every part of the case, nothing else.
    base = adv.case_seed("ab" * 32, 3, 34.4, "proportional", 0)
    assert base == adv.case_seed("ab" * 32, 3, 34.4, "proportional", 0)
    assert len({base, adv.case_seed("ab" * 32, 4, 34.4, "proportional", 0),
                adv.case_seed("ab" * 32, 3, 30.0, "proportional", 0), adv.case_seed("ab" * 32, 3, 34.4, "none", 0),
                adv.case_seed("ab" * 32, 3, 34.4, "proportional", 1), adv.case_seed("cd" * 32, 3, 34.4,
                                                                                    "proportional", 0)}) == 6


@pytest.mark.parametrize("families", [adv.FAMILIES, ("bang_bang", "resonant")])
@pytest.mark.slow
def test_finds_the_l1_worst_input_of_a_linear_loop(families):
    """Threshold 0 at constant speed: the loop is linear, no input with |delta| <= delta_max exceeds
    delta_max x L1 (gains.certified_peak_ltr), and with a loose rate limit its bang-bang worst input
    nearly reaches it. The linear program finds it; without it, the rate-limited bang-bang input at
    the loop's mode period and CMA-ES come within 1 %."""
    over = {"uncertainty": {"cg_height_m": [0.7]}, "controller": {"activation_threshold_mps2": 0.0},
            "limits": {"max_steering_wheel_rate_degps": 5000.0}, "design": {"speed_dynamics": "constant"}}
    d = design_for("mmst_table2", overrides=over)
    space = _space(d, intervals=150)
    case = _case(d)
    (r,) = adv.global_search(plant_table(d.vehicle, [p.params for p in d.points]), [case], space=space, population=8,
                             generations=15, runs=1, knots=30, families=families)
    bound = certified_peak_ltr(d.vehicle, d.points[0].params, case.gain, [34.4], space.delta_max)[0]
    best = r.best
    assert best.peak_ltr <= bound * (1 + 1e-6)
    assert best.peak_ltr >= 0.99 * bound  # measured: 99.9 % (99.8 % without the linear program)
    assert _admissible(best.delta_rad, space)
    # The reported peak is the input's exact peak (the numpy reference simulator agrees).
    assert _reference_peak(d, best.delta_rad, space, case.gain) == pytest.approx(best.peak_ltr, rel=1e-9)


def test_at_least_the_design_set(h085):
    """Without being given the design set's worst input, the families alone beat the step steer of
    the design set at the paper's worst case; in `verify` (which passes it in) no case ends below it."""
    d, res = h085
    space = _space(d)
    (r,) = adv.global_search(plant_table(d.vehicle, [p.params for p in d.points]), [_case(d)], space=space,
                             population=6, generations=0, runs=1, knots=10, families=adv.FAMILIES)
    design_peak = d.gains.entries[0].peak_ltr
    assert r.family_best.peak_ltr > design_peak + 0.2
    for c in res.cases:
        assert c.peak_ltr >= c.design_peak_ltr - 2e-3
        assert c.search is not None and c.spread.best == c.peak_ltr
        assert [k for k, _ in c.spread.peaks] == ["design_worst", "l1", "global1", "global2"]
        assert all(a.status == "start" for a in c.attempts)  # refine: none: no OCP
    assert "starts best/median/worst" in summary_table(res)


# --------------------------------------------------------------------------- the lever
@pytest.mark.slow
def test_lever_gain_holds_when_resimulated():
    """Threshold 0: more gain always helps, so a gain holds the worst input; the numpy reference
    simulator confirms it holds at that gain and breaks at the design gain."""
    over = {**H085, "controller": {"activation_threshold_mps2": 0.0}, "verify": {**FAST, "controllers": ["proportional"]}}
    d = design_for("mmst_table2", overrides=over)
    res = run_verify(d)
    (c,) = res.cases
    assert c.breaks_limit and c.lever is not None and c.lever.binds == "gain"
    space = _space(d)
    assert c.gain < c.lever.hold_gain <= d.spec.design.bisection.gain_max
    assert _reference_peak(d, c.delta_rad, space, c.lever.hold_gain) <= d.spec.limits.ltr_limit
    assert _reference_peak(d, c.delta_rad, space, c.gain) > d.spec.limits.ltr_limit
    assert c.lever.peak_at_hold_gain == pytest.approx(_reference_peak(d, c.delta_rad, space, c.lever.hold_gain),
                                                      rel=1e-9)
    assert "would hold this input" in summary_table(res)


def test_lever_threshold_binds(h085):
    """The paper's threshold at h = 0.85: the adversary rides just under 4 m/s^2, and no gain up to
    the cap holds its input; a lower threshold does."""
    d, res = h085
    (c,) = [c for c in res.cases if c.controller == "proportional"]
    lv = c.lever
    assert c.breaks_limit and lv is not None and lv.binds == "threshold" and lv.hold_gain is None
    space = _space(d)
    gmax = d.spec.design.bisection.gain_max
    assert _reference_peak(d, c.delta_rad, space, gmax) > d.spec.limits.ltr_limit
    assert lv.peak_at_gain_max == pytest.approx(_reference_peak(d, c.delta_rad, space, gmax), rel=1e-9)
    assert lv.hold_threshold_mps2 is not None and 0.0 <= lv.hold_threshold_mps2 < 4.0
    assert _reference_peak(d, c.delta_rad, space, gmax,
                           activation_threshold_mps2=lv.hold_threshold_mps2) <= d.spec.limits.ltr_limit
    assert c.near_threshold_s > 0.1  # it rides the threshold
    (none,) = [c for c in res.cases if c.controller == "none"]
    assert none.lever is None  # the uncontrolled car is a reference
    doc = json.loads(verify_json(res))
    j = [x for x in doc["cases"] if x["controller"] == "proportional"][0]
    assert j["lever"]["binds"] == "threshold" and j["near_threshold_s"] == c.near_threshold_s
    assert j["starts"]["distinct_optima"] >= 1 and j["global_search"]["evaluations"] > 0
    assert "activation threshold binds" in summary_table(res)


# --------------------------------------------------------------------------- --save-worst
@pytest.mark.slow
def test_save_worst_files_parse_respect_limits_and_reproduce(tmp_path, h085):
    d, res = h085
    spec = tmp_path / "mmst_table2.yaml"
    spec.write_text(spec_text("mmst_table2", overrides=H085))
    r = runner.invoke(app, ["verify", str(spec), "--out", str(tmp_path / "out"), "--save-worst", str(tmp_path / "w")])
    assert r.exit_code == 1, r.output
    assert "wrote 2 worst input(s) to" in r.output
    files = {p.name: p.read_bytes() for p in sorted((tmp_path / "w").iterdir())}
    assert sorted(files) == ["mmst_table2_p0_v34.4_none.csv", "mmst_table2_p0_v34.4_proportional.csv"]
    # Same spec, same seed: the command (another file name, a fresh design) writes the same bytes
    # as the library run of the fixture.
    assert {k: v.encode() for k, v in worst_input_files(res).items()} == files
    lim = d.spec.limits
    space = _space(d)
    for case in res.cases:
        name = f"mmst_table2_p0_v34.4_{case.controller}.csv"
        data = files[name]
        assert data.startswith(b"t_s,steering_wheel_deg\n")
        rec = parse_recorded(data, kind="csv", file=name, key_path="maneuvers.w.file")
        assert not isinstance(rec, list), rec
        assert limit_problems(rec, max_angle_deg=lim.max_steering_wheel_angle_deg,
                              max_rate_degps=lim.max_steering_wheel_rate_degps, file=name, key_path="k") == []
        assert rec.t_s[0] == 0.0 and rec.steering_wheel_deg[0] == 0.0 and len(rec.t_s) == 76
        # The file is the worst input: re-simulated from its own numbers, the reported peak.
        delta = np.radians(np.array(rec.steering_wheel_deg)) / d.spec.vehicle.steering_ratio
        assert np.allclose(np.array(rec.t_s), space.t_nodes, rtol=0, atol=1e-15)
        assert _reference_peak(d, delta, space, case.gain) == pytest.approx(case.peak_ltr, rel=1e-9)


def test_save_worst_writes_nothing_when_nothing_breaks(tmp_path):
    spec = tmp_path / "mmst_table2.yaml"
    spec.write_text(spec_text("mmst_table2", overrides={
        "uncertainty": {"cg_height_m": [0.5]}, "limits": {"max_steering_wheel_angle_deg": 45}, "verify": FAST}))
    r = runner.invoke(app, ["verify", str(spec), "--out", str(tmp_path / "o"), "--save-worst", str(tmp_path / "w")])
    assert r.exit_code == 0, r.output
    assert "nothing written for --save-worst" in r.output and not (tmp_path / "w").exists()

"""The roll-LTR activation law (issue 12, section 3): spec keys, the batched kernel against the
numpy reference, the switching itself (on at on_level, held for min_on_time_s, hysteresis), the
settle exit under it, the bisection, and the sampled controllers of ``simulate`` with the bank's
roll-rate estimate. The C runtime's equivalence is in tests/test_runtime.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rolldesign.errors import SpecError
from rolldesign.model.vehicle import RollParams
from rolldesign.sim.kernel import (Batch, LoopSettings, plant_table, roll_ltr_decision, simulate_batch, simulate_reference,
                            steering_inputs, trace_reference)
from rolldesign.spec.schema import Elk, Sine, SineWithDwell, StepSteer

from .conftest import TABLE2
from .helpers import assert_fast_matches_reference, spec_text

PARAMS = [RollParams(h=h, k=36000.0, c=5000.0) for h in (0.5, 0.7, 0.85)]
STEP = StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.3)
ELK = Elk(type="elk")
SWD = SineWithDwell(type="sine_with_dwell", start_time_s=0.2)
SINE = Sine(type="sine", frequency_hz=0.7, periods=3.0, start_time_s=0.2)
ROLL = dict(activation_law="roll_ltr", ltr_on_level=0.6, ltr_off_level=0.4, min_on_time_s=0.2)


@pytest.fixture(scope="module")
def plants():
    return plant_table(TABLE2, PARAMS)


def settings(**kw) -> LoopSettings:
    base = dict(activation_threshold_mps2=4.0, max_brake_force_n=math.inf, speed_dynamics="braking",
                ltr_limit=1.0, settle_tolerance=1e-4, **ROLL)
    base.update(kw)
    return LoopSettings(**base)


def _batch(n_inputs: int, n_plants: int, gains=(0.0, 300.0, 1280.0, 4000.0), speeds=(20.0, 34.4)):
    rows = [(p, i, v, k) for p in range(n_plants) for i in range(n_inputs) for v in speeds for k in gains]
    p, i, v, k = map(np.array, zip(*rows))
    return Batch(plant=p, steering=i, speed_mps=v.astype(float), gain=k.astype(float))


# --------------------------------------------------------------------------- spec
def _load(activation: dict):
    from rolldesign.spec.loader import load_spec_text

    return load_spec_text(spec_text("mmst_table2", overrides={"controller": {"activation": activation}}),
                          "specs/x.yaml").spec


def test_spec_defaults_and_keys():
    a = _load({"law": "roll_ltr"}).controller.activation
    assert (a.law, a.on_level, a.off_level, a.min_on_time_s) == ("roll_ltr", 0.6, 0.4, 0.2)
    assert a.min_on_samples(0.001) == 200 and a.min_on_samples(0.003) == 67
    from rolldesign.spec.loader import load_spec_text

    plain = load_spec_text(spec_text("mmst_table2"), "specs/x.yaml").spec
    assert plain.controller.activation.law == "accel_threshold"
    st = LoopSettings.from_spec(plain)
    assert st.activation_law == "accel_threshold" and st.ltr_on_level == 0.0


@pytest.mark.parametrize("activation, key, words", [
    ({"law": "roll_ltr", "on_level": 0.5, "off_level": 0.6}, "controller.activation.off_level", "<= on_level"),
    ({"law": "roll_ltr", "on_level": 0.0}, "controller.activation.on_level", "> 0"),
    ({"law": "roll_ltr", "on_level": 1.5}, "controller.activation.on_level", "<= 1"),
    ({"law": "roll_ltr", "min_on_time_s": -0.1}, "controller.activation.min_on_time_s", ">= 0"),
    ({"law": "roll_ltr", "on_levle": 0.5}, "controller.activation.on_levle", "unknown key"),
    ({"law": "accel_threshold", "on_level": 0.5}, "controller.activation.on_level", "unknown key"),
    ({"law": "ltr"}, "controller.activation.law", "roll_ltr"),
])
def test_spec_errors_name_file_line_key(activation, key, words):
    with pytest.raises(SpecError) as e:
        _load(activation)
    text = str(e.value)
    assert "specs/x.yaml:" in text and key in text and words in text, text


def test_cli_exit_2_on_bad_level(tmp_path):
    from typer.testing import CliRunner

    from rolldesign.cli import app

    p = tmp_path / "car.yaml"
    p.write_text(spec_text("mmst_table2", overrides={"controller": {"activation": {
        "law": "roll_ltr", "on_level": 0.3, "off_level": 0.5}}}))
    r = CliRunner().invoke(app, ["synth", str(p), "--out", str(tmp_path / "gen")])
    assert r.exit_code == 2, r.output
    assert "off_level" in r.output and not (tmp_path / "gen").exists()


# --------------------------------------------------------------------------- the decision
def test_decision_hysteresis_and_min_on():
    """A scripted LTR sequence through roll_ltr_decision: on at >= on_level (not before), held
    min_on samples even below off_level, off only below off_level, re-armed afterwards."""
    ltr = [0.0, 0.59, 0.6, 0.1, 0.1, 0.1, 0.45, 0.39, 0.5, 0.59, -0.61, 0.39, 0.39, 0.0]
    want = [0, 0, 1, 1, 1, 0, 0, 0, 0, 0, 1, 1, 1, 0]
    on, held = np.zeros(1, bool), np.zeros(1, np.int64)
    got = []
    for x in ltr:
        on, held = roll_ltr_decision(on, held, np.array([x]), on_level=0.6, off_level=0.4, min_on=3)
        got.append(int(on[0]))
        held = np.where(on, held + 1, held)
    assert got == want


# --------------------------------------------------------------------------- kernel vs reference
@pytest.mark.parametrize("kw", [
    dict(),
    dict(speed_dynamics="constant"),
    dict(max_brake_force_n=4000.0),
    dict(ltr_on_level=0.3, ltr_off_level=0.3, min_on_time_s=0.0, speed_dynamics="constant"),
    dict(ltr_on_level=0.5, ltr_off_level=0.1, min_on_time_s=1.0),
], ids=["braking", "constant", "saturated", "no_hysteresis", "long_on_time"])
def test_fast_path_matches_reference(plants, kw):
    inputs = steering_inputs([(STEP, 90.0), (ELK, 90.0), (SWD, 60.0), (SINE, 60.0)], steering_ratio=18.0,
                             time_step_s=0.002, duration_s=6.0)
    batch = _batch(inputs.size, plants.size)
    st = settings(**kw)
    for stop in (False, True):
        fast = simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=stop)
        ref = simulate_reference(plants, inputs, batch, settings=st, stop_at_violation=stop)
        # The settle exit reports an upper bound at most settle_tolerance above the full peak.
        assert_fast_matches_reference(fast, ref, st.settle_tolerance)
    # The law changes the outcome (not the threshold law under another name): with a gain, the
    # peaks differ from the accel_threshold loop's.
    thr = simulate_reference(plants, inputs, batch, settings=settings(activation_law="accel_threshold"),
                             stop_at_violation=False)
    braked = batch.gain > 0
    assert np.any(np.abs(thr.peak_ltr[braked] - ref.peak_ltr[braked]) > 1e-3)


def test_settle_exit_is_exact_and_early(plants):
    """The elk returns to 0 deg at 3.5 s: under roll_ltr the run still stops long before 10 s
    (off for good, proved against on_level), peak within settle_tolerance of the full run."""
    inputs = steering_inputs([(ELK, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=10.0)
    batch = Batch(plant=np.arange(3), steering=np.zeros(3, int), speed_mps=np.full(3, 34.4),
                  gain=np.array([300.0, 800.0, 1300.0]))
    for kw in (dict(), dict(speed_dynamics="constant")):
        fast = simulate_batch(plants, inputs, batch, settings=settings(**kw), stop_at_violation=False)
        exact = simulate_batch(plants, inputs, batch, settings=settings(settle_tolerance=None, **kw),
                               stop_at_violation=False)
        assert np.all(fast.t_stop_s < 6.0) and np.all(exact.t_stop_s == 10.0)
        assert np.all(fast.peak_ltr >= exact.peak_ltr) and np.all(fast.peak_ltr <= exact.peak_ltr + 1e-4)


def test_settle_exit_while_on_for_good(plants):
    """A held step steer at constant speed whose steady |LTR| stays above off_level: the law is on
    for good, the settle exit proves it (lower bound >= off_level) and stops early."""
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=8.0)
    batch = Batch(plant=np.array([2]), steering=np.zeros(1, int), speed_mps=np.array([34.4]),
                  gain=np.array([300.0]))
    st = settings(speed_dynamics="constant", ltr_on_level=0.5, ltr_off_level=0.2)
    tr = trace_reference(plants, inputs, batch, settings=st)
    assert np.all(tr.u_n[0, -100:] != 0) and np.all(np.abs(tr.ltr[0, -2000:]) > 0.3)
    fast = simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=False)
    exact = simulate_batch(plants, inputs, batch, settings=st.__class__(**{**st.__dict__, "settle_tolerance": None}),
                           stop_at_violation=False)
    assert fast.t_stop_s[0] < 7.0
    assert exact.peak_ltr[0] <= fast.peak_ltr[0] <= exact.peak_ltr[0] + 1e-4


def test_switches_on_at_level_and_stays_on(plants):
    """In the trace: u = 0 until the first step end with |LTR_d| >= on_level, u = K a_y from the
    step that starts there, for at least min_on_time_s, and off only once |LTR_d| < off_level."""
    dt = 0.001
    inputs = steering_inputs([(SINE, 60.0)], steering_ratio=18.0, time_step_s=dt, duration_s=6.0)
    batch = Batch(plant=np.array([2]), steering=np.zeros(1, int), speed_mps=np.array([30.0]),
                  gain=np.array([600.0]))
    st = settings(ltr_on_level=0.45, ltr_off_level=0.3, min_on_time_s=0.25)
    tr = trace_reference(plants, inputs, batch, settings=st)
    ltr, u, ay = tr.ltr[0], tr.u_n[0], tr.ay_mps2[0]
    on = u != 0
    k_on = int(np.argmax(np.abs(ltr) >= 0.45))
    assert np.abs(ltr[k_on]) >= 0.45 and not on[:k_on].any() and on[k_on]
    assert u[k_on] == 600.0 * ay[k_on]
    n_min = st.min_on_steps(dt)
    assert n_min == 250 and on[k_on:k_on + n_min].all()
    # every switch-off is at a sample with |LTR| < off_level after >= n_min samples on
    edges = np.nonzero(np.diff(on.astype(int)))[0] + 1
    assert len(edges) >= 2  # it switches off again (and maybe on)
    start = None
    for e in edges:
        if on[e]:
            start = e
            assert np.abs(ltr[e]) >= 0.45
        else:
            assert np.abs(ltr[e]) < 0.3 and e - start >= n_min
    # and while it is on, |a_y| may be anything: below 4 m/s^2 it still brakes
    assert np.any(on & (np.abs(ay) < 4.0))


def test_roll_ltr_cannot_be_ridden_below_threshold(plants):
    """The threshold-riding input: a_y held under 4 m/s^2 while the roll mode is pumped. Under the
    threshold law the controller never acts; under roll_ltr it does, and holds the LTR lower."""
    dt = 0.001
    # Sine near the roll mode (~0.7 Hz at h = 0.85 m) with an amplitude that keeps |a_y| < 4 m/s^2
    # at 34.4 m/s: uncontrolled |LTR| 0.82.
    sine = Sine(type="sine", frequency_hz=0.7, periods=6.0, start_time_s=0.2)
    inputs = steering_inputs([(sine, 30.0)], steering_ratio=18.0, time_step_s=dt, duration_s=6.0)
    batch = Batch(plant=np.array([2]), steering=np.zeros(1, int), speed_mps=np.array([34.4]),
                  gain=np.array([2000.0]))
    thr = trace_reference(plants, inputs, batch, settings=settings(activation_law="accel_threshold"))
    roll = trace_reference(plants, inputs, batch, settings=settings(ltr_on_level=0.3, ltr_off_level=0.2))
    assert np.max(np.abs(thr.ay_mps2)) < 4.0 and not np.any(thr.u_n)
    assert np.any(roll.u_n != 0)
    assert np.max(np.abs(thr.ltr)) > 0.8 and np.max(np.abs(roll.ltr)) < 0.5


# --------------------------------------------------------------------------- bisection
@pytest.mark.slow
def test_bisection_with_roll_ltr():
    """tune_gains with the law: the gains hold the limit over the design set under roll_ltr
    (re-simulated with the reference), the default-law gains of the same spec differ."""
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec_text

    over = {"uncertainty": {"cg_height_m": [0.5, 0.85]},
            "design": {"speeds_mps": [34.4]}}
    base = load_spec_text(spec_text("mmst_table2", overrides=over, no_sliding=True), "specs/x.yaml").spec
    over["controller"] = {"activation": {"law": "roll_ltr", "on_level": 0.6, "off_level": 0.4,
                                         "min_on_time_s": 0.2}}
    roll = load_spec_text(spec_text("mmst_table2", overrides=over, no_sliding=True), "specs/x.yaml").spec
    d0, d1 = design(base, source_name="x.yaml"), design(roll, source_name="x.yaml")
    g0 = [e.gain for e in d0.gains.entries]
    g1 = [e.gain for e in d1.gains.entries]
    assert all(e.feasible for e in d1.gains.entries) and g1 != g0
    from rolldesign.design.gains import design_scenarios

    scen, inputs, input_of = design_scenarios(roll)
    plants = plant_table(TABLE2, [e.point.params for e in d1.gains.entries])
    st = LoopSettings.from_spec(roll)
    assert st.activation_law == "roll_ltr" and st.min_on_steps(roll.design.time_step_s) == 200
    n_s = len(scen)
    b = Batch(plant=np.repeat(np.arange(len(g1)), n_s), steering=np.tile(input_of, len(g1)),
              speed_mps=np.tile([s.speed_mps for s in scen], len(g1)), gain=np.repeat(g1, n_s))
    ref = simulate_reference(plants, inputs, b, settings=st, stop_at_violation=False)
    assert np.all(ref.peak_ltr <= roll.limits.ltr_limit + 1e-9)


# --------------------------------------------------------------------------- sampled controllers
@pytest.mark.parametrize("kind", ["adaptive", "robust"])
def test_sampled_controllers_use_the_bank_roll_rate(kind):
    """`simulate`'s adaptive and robust controllers under roll_ltr: LTR_hat from the measured phi
    and the roll rate of the bank model (selected, or the robust gain's worst-case model) before
    the sample's advance, eq. (6) through models.ltr_row (an independent spelling); the on/off
    sequence is roll_ltr_decision's on it, and u = K a_m exactly while on."""
    from rolldesign.sim.closedloop import simulate as closed_loop_simulate
    from rolldesign.sim.controllers import ControllerChoice, SampledController, Sensors, robust_gain
    from rolldesign.design.estimator import BankRunner
    from rolldesign.model.vehicle import ltr_row

    from .helpers import design_for

    act = {"law": "roll_ltr", "on_level": 0.5, "off_level": 0.3, "min_on_time_s": 0.1}
    d = design_for("mmst_table2", overrides={"controller": {"activation": act}}, no_sliding=True)
    sens = Sensors(noise_std_ay_mps2=0.05, noise_std_phi_rad=2e-4, seed=5)
    ctrl = SampledController(ControllerChoice(kind), d, sens, steps_per_sample=1)
    elk = d.spec.maneuvers["elk"]
    from rolldesign.sim.maneuvers import steering_wheel_deg

    def steer(t):
        return float(np.deg2rad(steering_wheel_deg(elk, np.array([t]), 90.0)[0])) / 18.0

    res = closed_loop_simulate(d.vehicle, RollParams(0.7, 36000.0, 5000.0), speed_mps=30.0, steering=steer,
                               controller=ctrl, duration_s=3.0, time_step_s=d.bank.sample_time_s,
                               speed_dynamics="braking")
    ay, phi = np.array(ctrl.ay_measured), np.array(ctrl.phi_measured)
    runner = BankRunner(d.bank)
    gains = np.array([e.gain for e in d.gains.entries])
    k_rob, i_rob = robust_gain(d.gains)
    ltr, sel = [], []
    for a, p in zip(ay, phi):
        pd = runner.x[:, 1].copy()
        s = runner.step(a, p)
        j = s if kind == "adaptive" else i_rob
        row = ltr_row(d.vehicle, d.points[j].params)
        ltr.append(row[2] * pd[j] + row[3] * p)
        sel.append(s)
    ltr, sel = np.array(ltr), np.array(sel)
    np.testing.assert_allclose(ctrl.ltr_estimate, ltr, rtol=1e-12, atol=1e-15)
    on, held, want = np.zeros(1, bool), np.zeros(1, np.int64), []
    min_on = d.spec.controller.activation.min_on_samples(d.bank.sample_time_s)
    for x in ctrl.ltr_estimate:
        on, held = roll_ltr_decision(on, held, np.array([x]), on_level=0.5, off_level=0.3, min_on=min_on)
        want.append(bool(on[0]))
        held = np.where(on, held + 1, held)
    want = np.array(want)
    k = gains[sel] if kind == "adaptive" else np.full(len(sel), k_rob)
    np.testing.assert_array_equal(res.u, np.where(want, k * ay, 0.0))
    assert want.any() and not want.all() and np.any(want & (np.abs(ay) < 4.0))


# --------------------------------------------------------------------------- artifacts
@pytest.mark.slow
def test_artifacts_carry_the_law_and_classify_every_number():
    """Header and JSON of a roll_ltr design: the law's constants, each new number with a noise
    class (as tests/test_golden.py asserts for the bundled specs)."""
    import json

    from rolldesign.emit import emit_all
    from rolldesign.emit.noise import noise_model

    from .helpers import design_for
    from .test_golden import _COMMENT_RE, _code_literals, _floats, _strip_prefix

    act = {"law": "roll_ltr", "on_level": 0.55, "off_level": 0.35, "min_on_time_s": 0.25}
    d = design_for("mmst_table2", overrides={"controller": {"activation": act}}, no_sliding=True)
    files = emit_all(d)
    name = d.spec.name
    h, j = files[f"{name}/{name}.h"], json.loads(files[f"{name}/{name}.json"])
    P = name.upper()
    for line in (f"#define {P}_ACTIVATION_LAW 1u\n", f"#define {P}_LTR_ON_LEVEL 0.55f",
                 f"#define {P}_LTR_OFF_LEVEL 0.35f", f"#define {P}_MIN_ON_SAMPLES 250u\n",
                 f"#define {P}_LTR_MGT_N 19129.5f"):
        assert line in h, line
    a = j["gains"]["activation"]
    assert (a["law"], a["on_level"], a["off_level"], a["min_on_time_s"], a["min_on_samples"]) == \
        ("roll_ltr", 0.55, 0.35, 0.25, 250)
    assert a["ltr_mgt_n"] == 1300.0 * 9.81 * 1.5
    model = noise_model(d)
    paths = set(_floats(j))
    assert "gains.activation.ltr_mgt_n" in paths
    assert not [p for p in sorted(paths) if model.for_json(p) is None]
    symbols = {_strip_prefix(lit.symbol, name) for lit in _code_literals(_COMMENT_RE.sub("", h)) if lit.value is not None}
    assert {"ltr_on_level", "ltr_mgt_n"} <= symbols
    assert not [s for s in sorted(symbols) if model.for_symbol(s) is None]
    # the default law: the same constants, zeros for the unused levels
    d0 = design_for("mmst_table2", no_sliding=True)
    h0 = emit_all(d0)[f"{name}/{name}.h"]
    assert f"#define {P}_ACTIVATION_LAW 0u\n" in h0 and f"#define {P}_MIN_ON_SAMPLES 0u\n" in h0
    assert [e.gain for e in d0.gains.entries] != [e.gain for e in d.gains.entries]

"""rolldesign.sim.controllers: the sampled controllers of `simulate`, against the estimator, the gain
table and the sliding-mode step test they are built from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rolldesign.analysis import simulate as sm
from rolldesign.sim.closedloop import simulate as closed_loop_simulate
from rolldesign.sim.controllers import ControllerChoice, SampledController, Sensors, nearest_grid_index, robust_gain
from rolldesign.errors import SpecError
from rolldesign.design.estimator import run_bank
from rolldesign.model.vehicle import RollParams

from .helpers import design_for


@pytest.fixture(scope="module")
def mmst():
    return design_for("mmst_table2")


def _elk_run(d, choice, sensors, *, duration=3.0, truth=RollParams(0.5, 36000.0, 5000.0)):
    case = sm.make_case(d.spec, "elk", truth=truth, duration_s=duration)
    return sm.run_one(d, case, choice, sensors)


def test_robust_gain_is_the_largest_the_worst_case_points(mmst):
    k, i = robust_gain(mmst.gains)
    assert k == max(e.gain for e in mmst.gains.entries)
    assert i == 7 and mmst.points[i].params.h == 0.85  # the paper's K_h=0.85


def test_nearest_grid_index_on_and_off_the_grid(mmst):
    spec = mmst.spec
    for gp in mmst.points:
        assert nearest_grid_index(spec, gp.params) == gp.index
    assert nearest_grid_index(spec, RollParams(0.52, 36000.0, 5000.0)) == 0
    assert nearest_grid_index(spec, RollParams(0.58, 30000.0, 9000.0)) == 2  # k, c: one value each
    assert nearest_grid_index(spec, RollParams(1.2, 36000.0, 5000.0)) == 7  # beyond the grid: the end


def test_adaptive_runs_the_firmware_estimator_and_the_table_gain(mmst):
    """The controller's estimator is exactly run_bank on what the sensors gave (firmware order),
    and u is the selected model's gain times the measured a_y above the threshold."""
    sens = Sensors(noise_std_ay_mps2=0.1, noise_std_phi_rad=math.radians(0.2), bias_ay_mps2=0.05, seed=3)
    run = _elk_run(mmst, ControllerChoice("adaptive"), sens)
    trace = run_bank(mmst.bank, run.ay_measured, run.phi_measured)  # Ts = dt here: one sample per step
    np.testing.assert_array_equal(trace.selected, run.selected)
    np.testing.assert_allclose(trace.cost_j, run.cost_j, rtol=0, atol=0)
    gains = np.array([e.gain for e in mmst.gains.entries])
    thr = mmst.spec.controller.activation_threshold_mps2
    want = np.where(np.abs(run.ay_measured) > thr, gains[run.selected] * run.ay_measured, 0.0)
    np.testing.assert_array_equal(run.result.u, want)
    assert np.any(want == 0.0) and np.any(want != 0.0)  # both branches of (13) occur


def test_robust_uses_the_fixed_gain_and_none_never_brakes(mmst):
    k, _ = robust_gain(mmst.gains)
    run = _elk_run(mmst, ControllerChoice("robust"), Sensors())
    thr = mmst.spec.controller.activation_threshold_mps2
    np.testing.assert_array_equal(run.result.u, np.where(np.abs(run.ay_measured) > thr, k * run.ay_measured, 0.0))
    none = _elk_run(mmst, ControllerChoice("none"), Sensors())
    assert np.all(none.result.u == 0.0) and np.all(none.result.v == none.result.v[0])


def test_sensor_noise_is_seeded_and_has_the_stated_statistics(mmst):
    sens = Sensors(noise_std_ay_mps2=0.2, noise_std_phi_rad=0.004, bias_ay_mps2=0.3, bias_phi_rad=-0.01, seed=11)
    a = _elk_run(mmst, ControllerChoice("none"), sens)
    b = _elk_run(mmst, ControllerChoice("none"), sens)
    np.testing.assert_array_equal(a.ay_measured, b.ay_measured)
    other = _elk_run(mmst, ControllerChoice("none"), Sensors(noise_std_ay_mps2=0.2, seed=12))
    assert not np.array_equal(a.ay_measured, other.ay_measured)
    e_ay = a.ay_measured - a.result.a_y
    e_phi = a.phi_measured - a.result.x[:, 3]
    n = len(e_ay)
    assert abs(np.mean(e_ay) - 0.3) < 4 * 0.2 / math.sqrt(n) and abs(np.std(e_ay) - 0.2) < 0.01
    assert abs(np.mean(e_phi) + 0.01) < 4 * 0.004 / math.sqrt(n) and abs(np.std(e_phi) - 0.004) < 2e-4


def test_controller_samples_at_the_estimator_rate_and_holds(mmst):
    """With Ts = 5 dt the law is evaluated on every fifth call and held in between."""
    ctrl = SampledController(ControllerChoice("robust"), mmst, Sensors(), steps_per_sample=5)
    k, _ = robust_gain(mmst.gains)

    def steer(t):
        return math.radians(90.0) / 18.0 * min(t / 0.3, 1.0)

    res = closed_loop_simulate(mmst.vehicle, RollParams(0.5, 36000.0, 5000.0), speed_mps=34.4, steering=steer,
                               controller=ctrl, duration_s=1.0, time_step_s=2e-4, speed_dynamics="braking")
    u = res.u.reshape(-1)[:-1].reshape(-1, 5)
    assert np.all(u == u[:, :1])  # held over each sample
    samples = res.a_y[:-1].reshape(-1, 5)[:, 0]
    np.testing.assert_array_equal(u[:, 0], np.where(np.abs(samples) > 4.0, k * samples, 0.0))
    assert len(ctrl.selected) == len(res.t)


def test_sliding_controller_is_the_lmi_papers_step_test():
    """On lmi_bus the sliding controller (scheduled table, the estimator's model: the only one)
    reproduces slidingmode.paper_step_test exactly; the robust-P variant its robust run."""
    from rolldesign.design.slidingmode import paper_step_test

    d = design_for("lmi_bus")
    ref = paper_step_test(d.spec, sliding=d.sliding)
    case = sm.make_case(d.spec, "step")
    for choice, want in ((ControllerChoice("sliding"), ref.scheduled),
                         (ControllerChoice("sliding", sliding_table="robust", sliding_model="worst_case"), ref.robust)):
        run = sm.run_one(d, case, choice, Sensors())
        np.testing.assert_array_equal(run.result.u, want.result.u)
        np.testing.assert_array_equal(run.result.x, want.result.x)
    assert ControllerChoice("sliding", sliding_table="robust", sliding_model="worst_case").label == \
        "sliding-robust-P-fixed"


def test_missing_designs_and_bad_choices_are_spec_errors(mmst):
    with pytest.raises(SpecError, match="sliding_mode.enabled"):
        SampledController(ControllerChoice("sliding"), mmst, Sensors(), steps_per_sample=1)
    no_gains = design_for("mmst_table2", no_design=True)
    with pytest.raises(SpecError, match="no `design` section"):
        SampledController(ControllerChoice("adaptive"), no_gains, Sensors(), steps_per_sample=1)
    with pytest.raises(SpecError, match="unknown controller"):
        ControllerChoice("lqr")
    with pytest.raises(SpecError, match=">= 0"):
        Sensors(noise_std_ay_mps2=-1.0)


def test_a_rejected_sample_commands_zero_and_leaves_the_estimator(mmst, monkeypatch):
    """The firmware's plausibility gate in the loop: a sensor sample out of estimator.plausible
    (or not finite) is skipped by the bank (run_bank on what the sensors gave selects the same)
    and the law commands 0 for it, as rd_step does."""
    from rolldesign.design.estimator import SampleStatus

    spikes = {700: (3.2e3, None), 900: (None, 1e4), 1100: (float("nan"), None), 1300: (None, -0.61)}
    real = SampledController._measure
    calls = {"n": 0}

    def measure(self, a_y, phi):
        a, p = real(self, a_y, phi)
        k = calls["n"]
        calls["n"] += 1
        sa, sp = spikes.get(k, (None, None))
        return (a if sa is None else sa), (p if sp is None else sp)

    monkeypatch.setattr(SampledController, "_measure", measure)
    run = _elk_run(mmst, ControllerChoice("adaptive"), Sensors(noise_std_ay_mps2=0.05, noise_std_phi_rad=2e-4, seed=5))
    trace = run_bank(mmst.bank, run.ay_measured, run.phi_measured)
    np.testing.assert_array_equal(trace.selected, run.selected)
    bad = np.flatnonzero(trace.status != SampleStatus.OK)
    np.testing.assert_array_equal(bad, sorted(spikes))
    assert np.all(run.result.u[bad] == 0.0)
    gains = np.array([e.gain for e in mmst.gains.entries])
    thr = mmst.spec.controller.activation_threshold_mps2
    ok = trace.status == SampleStatus.OK
    want = np.where(ok & (np.abs(run.ay_measured) > thr), gains[run.selected] * run.ay_measured, 0.0)
    np.testing.assert_array_equal(run.result.u, want)


def test_the_law_is_clipped_to_the_brake_limit_as_firmware_clips_it(mmst):
    import dataclasses

    spec = mmst.spec.model_copy(update={"controller": mmst.spec.controller.model_copy(
        update={"max_brake_force_n": 3000.0})})
    d = dataclasses.replace(mmst, spec=spec)
    ctrl = SampledController(ControllerChoice("adaptive"), d, Sensors(), steps_per_sample=1)
    k = max(e.gain for e in mmst.gains.entries)
    assert ctrl(0.0, np.zeros(4), 30.0, 9.0) == (3000.0 if k * 9.0 > 3000.0 else k * 9.0)
    assert ctrl(0.001, np.zeros(4), 30.0, -9.0) in (-3000.0, -k * 9.0)
    assert abs(ctrl(0.002, np.zeros(4), 30.0, 3.0)) == 0.0  # below the threshold

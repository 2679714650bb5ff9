"""Gain synthesis: the paper's table (14), minimality, step-size independence, the certified L1
criterion against closed forms and long impulse responses, infeasible design sets."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rolldesign.errors import DesignError
from rolldesign.design.gains import (_monotonicity_warnings, certified_peak_ltr, closed_loop, design_scenarios, l1_norm,
                              tune_gains)
from rolldesign.spec.grid import grid_points
from rolldesign.model.vehicle import RollParams, VehicleParams
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, simulate_batch
from rolldesign.spec.schema import Spec

ROOT = Path(__file__).resolve().parents[1]
# MMST paper table (14), magnitudes (the paper prints -K), h = 0.50 .. 0.85.
TABLE_14 = (220.0, 350.0, 480.0, 620.0, 780.0, 930.0, 1100.0, 1280.0)


def paper_spec(**overrides) -> Spec:
    """specs/mmst_table2.yaml with dotted-key overrides (validated by the schema only)."""
    data = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    for key, value in overrides.items():
        node = data
        *head, last = key.split("__")
        for k in head:
            node = node.setdefault(k, {})
        node[last] = value
    return Spec.model_validate_json(json.dumps(data))


def run(spec: Spec):
    veh = VehicleParams.from_spec(spec.vehicle)
    return tune_gains(spec, veh, grid_points(spec))


@pytest.fixture(scope="module")
def paper():
    spec = paper_spec()
    return spec, run(spec)


def test_reproduces_table_14(paper):
    spec, sched = paper
    assert sched.criterion == "simulation" and sched.activation_threshold_mps2 == 4.0
    assert [e.point.params.h for e in sched.entries] == pytest.approx([0.5 + 0.05 * i for i in range(8)])
    for e, k_paper in zip(sched.entries, TABLE_14):
        assert e.feasible
        assert e.gain == pytest.approx(k_paper, rel=0.02), e.point.label
        assert e.binding.maneuver == "step" and e.binding.speed_mps == 34.4 and e.binding.fraction == 1.0
        assert 0.999 < e.peak_ltr <= 1.0  # minimal: at the limit
        assert 0.5 < e.t_peak_s < 1.0  # the first overshoot after the 0.3 s ramp
        assert e.bisection_steps == 14  # log2(5000 / 0.5) halvings
        # The always-active linear loop at these gains exceeds the limit for worst-case inputs.
        assert 1.0 < e.certified_peak_ltr < 2.0
    unc = [e.peak_ltr_uncontrolled for e in sched.entries]
    assert unc[0] == pytest.approx(1.27, abs=0.01) and unc[-1] == pytest.approx(2.59, abs=0.01)
    assert np.all(np.diff([e.gain for e in sched.entries]) > 0)
    assert not sched.warnings


def test_gains_hold_and_are_minimal(paper):
    """Re-simulated independently: each gain holds, and the gain one tolerance below does not."""
    spec, sched = paper
    veh = VehicleParams.from_spec(spec.vehicle)
    scen, inputs, input_of = design_scenarios(spec)
    assert len(scen) == 1
    plants = plant_table(veh, [e.point.params for e in sched.entries])
    n = len(sched.entries)
    gains = np.array([e.gain for e in sched.entries])
    batch = Batch(plant=np.tile(np.arange(n), 2), steering=np.zeros(2 * n, int), speed_mps=np.full(2 * n, 34.4),
                  gain=np.concatenate([gains, gains - spec.design.bisection.tolerance]))
    st = LoopSettings.from_spec(spec)
    r = simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=False)
    assert not r.violated[:n].any()
    assert r.violated[n:].all()


@pytest.mark.slow
def test_halving_the_step_moves_gains_less_than_half_a_percent():
    a = run(paper_spec(design__bisection={"tolerance": 0.05}))
    b = run(paper_spec(design__bisection={"tolerance": 0.05}, design__time_step_s=0.0005))
    ka = np.array([e.gain for e in a.entries])
    kb = np.array([e.gain for e in b.entries])
    assert np.all(np.abs(kb / ka - 1.0) < 0.005)


@pytest.mark.slow
def test_certified_criterion():
    spec = paper_spec(design__criterion="certified")
    sched = run(spec)
    veh = VehicleParams.from_spec(spec.vehicle)
    dmax = math.radians(90.0) / 18.0
    sim_gains = run(paper_spec())
    for e, s in zip(sched.entries, sim_gains.entries):
        assert e.feasible and e.certified_peak_ltr <= 1.0
        assert e.certified_binding_speed_mps == 34.4
        below, _ = certified_peak_ltr(veh, e.point.params, e.gain - 0.5, (34.4,), dmax)
        assert below > 1.0  # minimal
        assert e.gain > s.gain  # certifying every input within the limit costs more gain
        assert e.peak_ltr < 1.0  # and the simulated design set then holds with margin


def test_l1_closed_form_damped_sine():
    """h(t) = e^-t sin t: integral |h| = (1 + e^-pi) / (2 (1 - e^-pi))."""
    a = np.array([[-1.0, 1.0], [-1.0, -1.0]])
    b = np.array([0.0, 1.0])
    c = np.array([1.0, 0.0])
    q = math.exp(-math.pi)
    assert l1_norm(a, b, c) == pytest.approx((1 + q) / (2 * (1 - q)), rel=1e-9)


def test_l1_equals_dc_gain_for_a_nonnegative_response():
    a = np.diag([-1.0, -3.0])
    b = np.array([1.0, 1.0])
    c = np.array([1.0, 2.0])  # h = e^-t + 2 e^-3t >= 0
    dc = -c @ np.linalg.solve(a, b)
    assert l1_norm(a, b, c) == pytest.approx(dc, rel=1e-9)
    assert l1_norm(np.diag([-1.0, 0.5]), b, c) == math.inf


@pytest.mark.parametrize("k_gain", [0.0, 1280.0, 4000.0])
def test_l1_against_long_impulse_response(table2, k_gain):
    a, b, c = closed_loop(table2, RollParams(h=0.85, k=36000.0, c=5000.0), 34.4, k_gain)
    lam, vec = np.linalg.eig(a)
    coef = np.linalg.solve(vec, b)
    t = np.linspace(0.0, 40.0, 2_000_001)  # 20 us, 40 s: |h| < 1e-30 at the end
    h = np.real((c @ vec * coef) @ np.exp(np.outer(lam, t)))
    dense = np.trapezoid(np.abs(h), t)
    l1 = l1_norm(a, b, c)
    assert l1 == pytest.approx(dense, rel=1e-7)
    assert l1 >= abs(c @ np.linalg.solve(a, b))  # never below the DC gain


def test_infeasible_elk_floor():
    """With the 4 m/s^2 threshold the controller switches off mid-reversal: the elk test leaves a
    floor on peak |LTR_d| at h = 0.85 (about 0.99 whatever the gain) that a 0.95 limit cannot meet."""
    spec = paper_spec(design__maneuvers=["elk"], limits__ltr_limit=0.95,
                      uncertainty__cg_height_m=[0.5, 0.85])
    with pytest.raises(DesignError) as err:
        run(spec)
    msg = str(err.value)
    assert "[gains]" in msg and "h=0.85 k=36000 c=5000" in msg and "h=0.5 " not in msg
    for text in ("'elk' x1 at 34.4 m/s", "best peak reached is 0.9", "raise design.bisection.gain_max to 20000",
                 "lower controller.activation_threshold_mps2 to 2", "limits.max_speed_mps"):
        assert text in msg
    # Ranked by the data (issue 14): the floor is the threshold's, so lowering it comes first and
    # holds, while a 4 x larger bracket does not help; the only maneuver cannot be dropped.
    (e,) = [r for r in err.value.problems]
    lines = e.message.splitlines()
    first = next(line for line in lines if line.lstrip().startswith("1."))
    assert "activation_threshold_mps2" in first and "holds from K = " in first
    assert "raise design.bisection.gain_max to 20000" in next(line for line in lines if "gain_max to" in line)
    assert "(does not help)" in next(line for line in lines if "gain_max to" in line)
    assert "drop 'elk'" not in msg


def test_tiny_gain_max_names_every_point_and_emit_marks_them():
    spec = paper_spec(design__bisection={"gain_max": 100.0}, uncertainty__cg_height_m=[0.5, 0.85])
    with pytest.raises(DesignError) as err:
        run(spec)
    assert "h=0.5 k=36000" in str(err.value) and "h=0.85 k=36000" in str(err.value)
    sched = run(paper_spec(design__bisection={"gain_max": 100.0}, design__on_infeasible="emit",
                           uncertainty__cg_height_m=[0.5, 0.85]))
    assert [e.feasible for e in sched.entries] == [False, False]
    assert [e.gain for e in sched.entries] == [100.0, 100.0]
    assert all(e.peak_ltr > 1.0 for e in sched.entries)
    assert sum("no gain up to" in w for w in sched.warnings) == 2


def test_uncontrolled_car_that_holds_gets_zero_gain():
    sched = run(paper_spec(design__steering_fractions=[0.3, 0.6], uncertainty__cg_height_m=[0.5, 0.85]))
    low, high = sched.entries
    assert low.gain == 0.0 and low.bisection_steps == 0 and low.peak_ltr_uncontrolled <= 1.0
    assert low.peak_ltr == low.peak_ltr_uncontrolled
    assert high.gain > 0.0 and high.binding.fraction == 0.6


def test_design_set_order_and_amplitudes():
    spec = paper_spec(design__maneuvers=["step", "elk"], design__steering_fractions=[0.5, 1.0],
                      design__speeds_mps=[20.0, 34.4])
    scen, inputs, input_of = design_scenarios(spec)
    assert [(s.maneuver, s.fraction, s.speed_mps) for s in scen[:3]] == [("step", 0.5, 20.0), ("step", 0.5, 34.4),
                                                                           ("step", 1.0, 20.0)]
    assert inputs.size == 4 and list(input_of) == [0, 0, 1, 1, 2, 2, 3, 3]
    # 0.5 x 90 deg at the wheel / 18 = 2.5 deg at the road wheel, held after the ramp.
    assert inputs.road_wheel_rad[0, -1] == pytest.approx(math.radians(2.5))


def test_too_coarse_step_is_an_error():
    with pytest.raises(DesignError, match="time_step_s"):
        run(paper_spec(design__time_step_s=0.05, design__bisection={"gain_max": 100000.0}))


def test_monotonicity_warning():
    pt = grid_points(paper_spec())[0]
    ok = [(0.0, 2.0, False, True), (100.0, 1.2, False, False), (200.0, 0.9, True, True), (400.0, 0.8, True, True)]
    assert _monotonicity_warnings(pt, ok, "simulated", 1e-9) == []
    rising = ok + [(300.0, 0.95, True, True)]
    (w,) = _monotonicity_warnings(pt, rising, "simulated", 1e-9)
    assert "rises with |K|" in w and "K=200" in w and "K=300" in w
    inverted = [(0.0, 2.0, False, True), (200.0, 0.9, True, True), (300.0, 1.1, False, False)]
    assert len(_monotonicity_warnings(pt, inverted, "simulated", 1e-9)) == 1

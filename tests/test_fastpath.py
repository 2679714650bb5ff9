"""The fast path (numba lane kernel, settle exit, group abort) against the plain reference path
(batched numpy RK4 run to the horizon): the same gains on a small design set, and per-scenario
results that do not depend on where in a batch a scenario runs. No timing assertions: speed is
measured by benchmarks/run.py and reported in docs/performance.md."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rolldesign.design.gains import tune_gains, tune_gains_reference
from rolldesign.spec.grid import grid_points
from rolldesign.model.vehicle import VehicleParams
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, simulate_batch, simulate_reference, steering_inputs
from rolldesign.spec.schema import Elk, Spec, StepSteer

from .conftest import TABLE2

ROOT = Path(__file__).resolve().parents[1]


def small_spec(**design) -> Spec:
    """The paper's car at three CG heights, step steer and elk at two speeds, 3 s at 2 ms."""
    data = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    data["uncertainty"]["cg_height_m"] = [0.5, 0.7, 0.85]
    data["design"].update(maneuvers=["step", "elk"], speeds_mps=[25.0, 34.4], duration_s=3.0, time_step_s=0.002,
                          bisection={"gain_max": 5000.0, "tolerance": 2.0}, on_infeasible="emit")
    data["design"].update(design)
    return Spec.model_validate_json(json.dumps(data))


@pytest.mark.parametrize("design", [{}, {"speed_dynamics": "constant"}], ids=["braking", "constant"])
@pytest.mark.slow
def test_fast_and_reference_paths_give_the_same_gains(design):
    spec = small_spec(**design)
    veh = VehicleParams.from_spec(spec.vehicle)
    pts = grid_points(spec)
    fast = tune_gains(spec, veh, pts)
    ref = tune_gains_reference(spec, veh, pts)
    tol = spec.design.bisection.tolerance
    assert [e.point for e in fast.entries] == [e.point for e in ref.entries]
    for f, r in zip(fast.entries, ref.entries):
        # Both bisect on the same holds / fails decisions (the settle exit never changes whether
        # a scenario breaks the limit), so the gains agree exactly, not only to the tolerance.
        assert f.gain == r.gain, f.point.label
        assert abs(f.gain - r.gain) <= tol
        assert f.feasible == r.feasible and f.bisection_steps == r.bisection_steps
        assert f.binding == r.binding and f.t_peak_s == r.t_peak_s
        # Reported peaks: the settle exit's bound is at most settle_tolerance above the full peak.
        assert r.peak_ltr - 1e-12 <= f.peak_ltr <= r.peak_ltr + spec.design.settle_tolerance + 1e-12
        assert f.peak_ltr_uncontrolled == pytest.approx(r.peak_ltr_uncontrolled, abs=spec.design.settle_tolerance)
        assert f.certified_peak_ltr == r.certified_peak_ltr
    assert fast.warnings == ref.warnings
    assert any(e.gain > 0 for e in fast.entries) and len({e.gain for e in fast.entries}) == len(fast.entries)


def test_results_do_not_depend_on_the_lane_or_worker():
    """A scenario gives the same bits alone, in a small batch (one worker, partly filled lanes)
    and in a large one (two workers, lanes refilled and compacted as scenarios finish)."""
    hs = (0.5, 0.7, 0.85)
    from rolldesign.model.vehicle import RollParams

    plants = plant_table(TABLE2, [RollParams(h=h, k=36000.0, c=5000.0) for h in hs])
    inputs = steering_inputs([(StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.3), 90.0),
                              (Elk(type="elk"), 90.0), (StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.0), 40.0)],
                             steering_ratio=18.0, time_step_s=0.002, duration_s=5.0)
    rng = np.random.default_rng(7)
    n = 150
    big = Batch(plant=rng.integers(0, 3, n), steering=rng.integers(0, 3, n), speed_mps=rng.uniform(10.0, 40.0, n),
                gain=rng.uniform(0.0, 4000.0, n))
    st = LoopSettings(activation_threshold_mps2=4.0, max_brake_force_n=6000.0, speed_dynamics="braking",
                      ltr_limit=1.0, settle_tolerance=1e-4)
    full = simulate_batch(plants, inputs, big, settings=st, stop_at_violation=False)
    for sel in (np.array([17]), np.arange(3, 12), np.arange(n)[::-1][:70]):
        sub = Batch(plant=big.plant[sel], steering=big.steering[sel], speed_mps=big.speed_mps[sel], gain=big.gain[sel])
        part = simulate_batch(plants, inputs, sub, settings=st, stop_at_violation=False)
        for name in ("peak_ltr", "t_peak_s", "violated", "t_stop_s", "speed_end_mps", "ltr_end"):
            assert np.array_equal(getattr(part, name), getattr(full, name)[sel]), name
    # And the reference agrees with every one of them (full runs: exactly where no early exit).
    st_full = LoopSettings(4.0, 6000.0, "braking", math.inf, None)
    fast = simulate_batch(plants, inputs, big, settings=st_full, stop_at_violation=False)
    ref = simulate_reference(plants, inputs, big, settings=st_full, stop_at_violation=False)
    assert np.allclose(fast.peak_ltr, ref.peak_ltr, rtol=0, atol=1e-12)
    assert np.array_equal(fast.t_peak_s, ref.t_peak_s)
    assert np.allclose(fast.speed_end_mps, ref.speed_end_mps, rtol=1e-12)

"""The batched simulator: the plant table against models.py, the fast path against the numpy
reference, the linear case against python-control and a closed-form steady state, the sign
convention, the early exits, saturation and the speed law."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from rolldesign.design.gains import closed_loop
from rolldesign.model.vehicle import RollParams, single_track
from rolldesign.sim.kernel import (MIN_SPEED_MPS, Batch, LoopSettings, plant_table, simulate_batch, simulate_reference,
                            steering_inputs, trace_reference)
from rolldesign.spec.schema import Elk, SineWithDwell, StepSteer

from .helpers import assert_fast_matches_reference

from .conftest import TABLE2

HS = (0.5, 0.7, 0.85)
PARAMS = [RollParams(h=h, k=36000.0, c=5000.0) for h in HS]
STEP = StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.3)
ELK = Elk(type="elk")
SWD = SineWithDwell(type="sine_with_dwell", start_time_s=0.2)


@pytest.fixture(scope="module")
def plants():
    return plant_table(TABLE2, PARAMS)


def settings(**kw) -> LoopSettings:
    base = dict(activation_threshold_mps2=4.0, max_brake_force_n=math.inf, speed_dynamics="braking",
                ltr_limit=1.0, settle_tolerance=1e-4)
    base.update(kw)
    return LoopSettings(**base)


def test_plant_table_is_single_track(plants):
    rng = np.random.default_rng(3)
    for v in rng.uniform(1.5, 60.0, 5):
        w = np.array([v, 1.0, 1.0 / v, 1.0 / v**2])
        for i, p in enumerate(PARAMS):
            m = single_track(TABLE2, p, v)
            assert np.tensordot(w[1:], plants.a[i], axes=(0, 0)) == pytest.approx(m.a, rel=1e-12, abs=1e-9)
            assert np.tensordot(w[1:], plants.b_delta[i], axes=(0, 0)) == pytest.approx(m.b_delta, rel=1e-12)
            assert plants.b_u[i] == pytest.approx(m.b_u, rel=1e-12)
            assert w @ plants.c_ay[i] == pytest.approx(m.c_ay, rel=1e-12, abs=1e-9)
            assert w @ plants.d_ay[i] == pytest.approx(m.d_ay, rel=1e-12)
            assert plants.c_ltr[i] == pytest.approx(m.c_ltr, rel=1e-12)


def _mixed_batch(n_inputs: int, n_plants: int):
    """Every plant x input x a few gains and speeds."""
    gains = (0.0, 300.0, 1280.0, 4000.0)
    speeds = (20.0, 34.4)
    rows = [(p, i, v, k) for p in range(n_plants) for i in range(n_inputs) for v in speeds for k in gains]
    p, i, v, k = map(np.array, zip(*rows))
    return Batch(plant=p, steering=i, speed_mps=v.astype(float), gain=k.astype(float))


@pytest.mark.parametrize("kw", [
    dict(),
    dict(speed_dynamics="constant"),
    dict(max_brake_force_n=4000.0),
    dict(activation_threshold_mps2=0.0, speed_dynamics="constant"),
], ids=["braking", "constant", "saturated", "always_active"])
def test_fast_path_matches_reference(plants, kw):
    inputs = steering_inputs([(STEP, 90.0), (ELK, 90.0), (SWD, 60.0)], steering_ratio=18.0, time_step_s=0.002,
                             duration_s=6.0)
    batch = _mixed_batch(inputs.size, plants.size)
    st = settings(**kw)
    for stop in (False, True):
        fast = simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=stop)
        ref = simulate_reference(plants, inputs, batch, settings=st, stop_at_violation=stop)
        # The settle exit reports an upper bound at most settle_tolerance above the full peak.
        assert_fast_matches_reference(fast, ref, st.settle_tolerance)
        if stop:
            assert np.all(fast.t_stop_s[fast.violated] == fast.t_peak_s[fast.violated])


def test_settle_exit_is_exact_and_early(plants):
    """The elk returns to 0 deg at 3.5 s: the run stops long before 10 s, peak unchanged."""
    inputs = steering_inputs([(ELK, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=10.0)
    batch = Batch(plant=np.arange(3), steering=np.zeros(3, int), speed_mps=np.full(3, 34.4),
                  gain=np.array([300.0, 800.0, 1300.0]))
    fast = simulate_batch(plants, inputs, batch, settings=settings(), stop_at_violation=False)
    exact = simulate_batch(plants, inputs, batch, settings=settings(settle_tolerance=None), stop_at_violation=False)
    assert np.all(fast.t_stop_s < 6.0) and np.all(exact.t_stop_s == 10.0)
    assert np.all(fast.peak_ltr >= exact.peak_ltr) and np.all(fast.peak_ltr <= exact.peak_ltr + 1e-4)


def test_group_abort(plants):
    """With stop_at_violation, one failure stops the rest of its group; other groups run on."""
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=4.0)
    batch = Batch(plant=np.array([2, 2, 2, 0]), steering=np.zeros(4, int), speed_mps=np.array([34.4, 30.0, 25.0, 34.4]),
                  gain=np.array([0.0, 0.0, 0.0, 400.0]), group=np.array([0, 0, 0, 1]))
    r = simulate_batch(plants, inputs, batch, settings=settings(), stop_at_violation=True)
    # Which member of group 0 records the violation first depends on numba's thread schedule
    # (a violator aborts the others); what is deterministic: the group fails, every member
    # either violated or was aborted, and group 1 is untouched.
    assert r.violated[:3].any() and not r.violated[3]
    assert np.all(r.violated[:3] | r.aborted[:3])
    assert r.t_stop_s[3] == pytest.approx(4.0)


def _linear_case(h: float, v: float, k: float):
    """Always-active loop (threshold 0) at constant speed: a linear time-invariant system."""
    p = RollParams(h=h, k=36000.0, c=5000.0)
    return p, plant_table(TABLE2, [p]), settings(activation_threshold_mps2=0.0, speed_dynamics="constant",
                                                 ltr_limit=10.0, settle_tolerance=None)


def test_linear_case_against_python_control():
    import control

    p, pl, st = _linear_case(0.7, 34.4, 900.0)
    dt, dur = 0.001, 4.0
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=dt, duration_s=dur)
    batch = Batch(plant=np.zeros(1, int), steering=np.zeros(1, int), speed_mps=np.array([34.4]), gain=np.array([900.0]))
    tr = trace_reference(pl, inputs, batch, settings=st)
    a, b, c = closed_loop(TABLE2, p, 34.4, 900.0)
    sys_ = control.ss(a, b.reshape(4, 1), c.reshape(1, 4), np.zeros((1, 1)))
    # forced_response interpolates the input linearly between samples: exact for the ramp-hold.
    resp = control.forced_response(sys_, T=tr.t_s, U=tr.delta_rad[0])
    y = np.asarray(resp.outputs).ravel()
    assert tr.ltr[0] == pytest.approx(y, rel=0, abs=1e-7 * np.max(np.abs(y)))
    fast = simulate_batch(pl, inputs, batch, settings=st, stop_at_violation=False)
    assert fast.peak_ltr[0] == pytest.approx(np.max(np.abs(y)), rel=1e-7)
    assert fast.t_peak_s[0] == pytest.approx(tr.t_s[np.argmax(np.abs(y))], abs=1.5 * dt)


@pytest.mark.parametrize("k_gain", [0.0, 700.0, 2500.0])
def test_steady_state_against_closed_form(k_gain):
    """Steady state of the always-active linear loop from the force and moment balances alone:
    F_front + F_rear = m a_y, lv F_front - lh F_rear = (T/2) K a_y, alpha_f - alpha_r = delta - L a_y/v^2
    give a_y = delta / (L/v^2 + (lh m + T K/2)/(L Cv) - (lv m - T K/2)/(L Ch)); then eq. (1) at rest,
    phi = m h a_y / (k - m g h), and eq. (6), LTR_d = -2 k phi / (m g T)."""
    h, v = 0.7, 30.0
    p, pl, st = _linear_case(h, v, k_gain)
    inputs = steering_inputs([(STEP, 45.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=12.0)
    batch = Batch(plant=np.zeros(1, int), steering=np.zeros(1, int), speed_mps=np.array([v]), gain=np.array([k_gain]))
    r = simulate_batch(pl, inputs, batch, settings=st, stop_at_violation=False)
    q = TABLE2
    big_l = q.lv + q.lh
    delta = math.radians(45.0) / 18.0
    ay = delta / (big_l / v**2 + (q.lh * q.m + q.t * k_gain / 2) / (big_l * q.cv) - (q.lv * q.m - q.t * k_gain / 2) / (big_l * q.ch))
    phi = q.m * h * ay / (p.k - q.m * q.g * h)
    ltr_ss = -2.0 * p.k * phi / (q.m * q.g * q.t)
    assert r.ltr_end[0] == pytest.approx(ltr_ss, rel=1e-8)
    # And the speed is frozen in the `constant` law.
    assert r.speed_end_mps[0] == v


def test_sign_convention():
    """Paper's printed sign (K = -1280) destabilises the always-active loop at h = 0.5, 40 m/s;
    the physical sign (K = +1280) is stable."""
    p = RollParams(h=0.5, k=36000.0, c=5000.0)
    lam_neg = np.linalg.eigvals(closed_loop(TABLE2, p, 40.0, -1280.0)[0])
    lam_pos = np.linalg.eigvals(closed_loop(TABLE2, p, 40.0, 1280.0)[0])
    assert np.max(lam_neg.real) > 0.0
    assert np.max(lam_pos.real) < 0.0
    # The simulator agrees: with K < 0 the LTR runs away, with K > 0 it settles.
    pl = plant_table(TABLE2, [p])
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=6.0)
    batch = Batch(plant=np.zeros(2, int), steering=np.zeros(2, int), speed_mps=np.full(2, 40.0),
                  gain=np.array([-1280.0, 1280.0]))
    r = simulate_batch(pl, inputs, batch, settings=settings(activation_threshold_mps2=0.0, speed_dynamics="constant",
                                                            ltr_limit=50.0), stop_at_violation=True)
    assert r.violated[0] and not r.violated[1]


def test_saturation_and_speed_law(plants):
    """|u| never exceeds max_brake_force_n, and m dv/dt = -|u| (v drops by the impulse of |u| / m)."""
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=3.0)
    batch = Batch(plant=np.array([2]), steering=np.zeros(1, int), speed_mps=np.array([34.4]), gain=np.array([3000.0]))
    st = settings(max_brake_force_n=5000.0, ltr_limit=10.0)
    tr = trace_reference(plants, inputs, batch, settings=st)
    assert np.max(np.abs(tr.u_n)) == pytest.approx(5000.0)
    drop = np.trapezoid(np.abs(tr.u_n[0]), tr.t_s) / TABLE2.m
    assert tr.speed_mps[0, 0] - tr.speed_mps[0, -1] == pytest.approx(drop, rel=2e-3)
    # Controller off below the threshold: no braking, no speed change before a_y reaches it.
    off = np.abs(tr.ay_mps2[0]) <= 4.0
    assert np.all(tr.u_n[0][off] == 0.0)


def test_stopped_car_does_not_brake_on(plants):
    st = settings(activation_threshold_mps2=0.0, ltr_limit=10.0, settle_tolerance=None)
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.001, duration_s=20.0)
    batch = Batch(plant=np.array([0]), steering=np.zeros(1, int), speed_mps=np.array([5.0]), gain=np.array([4000.0]))
    r = simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=False)
    assert r.speed_end_mps[0] >= MIN_SPEED_MPS and np.isfinite(r.peak_ltr[0])


def test_bad_batches(plants):
    inputs = steering_inputs([(STEP, 90.0)], steering_ratio=18.0, time_step_s=0.01, duration_s=1.0)
    with pytest.raises(ValueError):
        simulate_batch(plants, inputs, Batch(np.array([5]), np.array([0]), np.array([30.0]), np.array([0.0])),
                       settings=settings(), stop_at_violation=False)
    with pytest.raises(ValueError):
        simulate_batch(plants, inputs, Batch(np.array([0]), np.array([0]), np.array([0.5]), np.array([0.0])),
                       settings=settings(), stop_at_violation=False)


def test_numba_is_imported_lazily():
    code = "import sys, rolldesign.sim.kernel, rolldesign.design.gains; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"

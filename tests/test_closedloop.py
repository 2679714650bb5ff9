"""rolldesign.sim.closedloop: the RK4 simulator against python-control and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from rolldesign.sim import closedloop
from rolldesign.sim.closedloop import simulate, uncontrolled
from rolldesign.errors import DesignError
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track

# The LMI paper's vehicle (specs/lmi_bus.yaml), written out by hand.
BUS = VehicleParams(m=1320.0, jxx=358.2, jzz=1268.0, lv=1.08, lh=1.26, t=1.5, cv=90320.0, ch=180600.0,
                    g=9.81, steering_ratio=14.4)
ROLL = RollParams(h=0.36, k=35086.0, c=3950.0)
DELTA = np.radians(40.0) / 14.4


def step(t: float) -> float:
    return DELTA  # a step at t = 0: the initial state is zero, so this is a step response


def test_open_loop_step_matches_python_control():
    import control as ct

    v = 40.0
    m = single_track(BUS, ROLL, v)
    res = simulate(BUS, ROLL, speed_mps=v, steering=step, controller=uncontrolled, duration_s=2.0,
                   time_step_s=1e-3, speed_dynamics="braking")
    sys = ct.ss(m.a, m.b_delta.reshape(4, 1), np.eye(4), np.zeros((4, 1)))
    ref = ct.step_response(sys, T=res.t).outputs[:, 0, :].T * DELTA
    np.testing.assert_allclose(res.x, ref, atol=1e-9 * np.max(np.abs(ref)) + 1e-12, rtol=1e-7)
    # No brake force: the speed stays, a_y and LTR are the model's outputs.
    assert np.all(res.v == v) and np.all(res.u == 0.0)
    np.testing.assert_allclose(res.a_y, res.x @ m.c_ay + m.d_ay * DELTA, rtol=1e-12)
    np.testing.assert_allclose(res.ltr, res.x @ m.c_ltr, rtol=1e-12)
    # a_y = v (beta' + psi_dot), the definition in models.single_track.
    beta_dot = np.gradient(res.x[:, 0], res.t)
    np.testing.assert_allclose(res.a_y[5:-5], v * (beta_dot + res.x[:, 1])[5:-5], rtol=1e-4, atol=1e-4)


def test_state_feedback_matches_the_closed_loop_step_response():
    import control as ct

    v = 30.0
    m = single_track(BUS, ROLL, v)
    k = np.array([0.0, -20000.0, 0.0, 0.0])  # yaw-rate feedback through the brake force

    def ctrl(t, x, vv, a_y):
        return float(-k @ x)

    # With a zero-order hold the exact discrete closed loop is known; at dt = 1e-4 it is within
    # O(dt) of the continuous one, which python-control gives.
    res = simulate(BUS, ROLL, speed_mps=v, steering=step, controller=ctrl, duration_s=1.0, time_step_s=1e-4,
                   speed_dynamics="constant")
    sys = ct.ss(m.a - np.outer(m.b_u, k), m.b_delta.reshape(4, 1), np.eye(4), np.zeros((4, 1)))
    ref = ct.step_response(sys, T=res.t).outputs[:, 0, :].T * DELTA
    assert np.max(np.abs(res.x - ref)) < 1e-3 * np.max(np.abs(ref))
    np.testing.assert_allclose(res.u, -(res.x @ k))


def test_braking_slows_the_car_by_the_brake_force():
    u0 = 1500.0
    for sign in (1.0, -1.0):  # either side's brakes slow the car: m v' = -|u|
        res = simulate(BUS, ROLL, speed_mps=30.0, steering=lambda t: 0.0, controller=lambda t, x, v, a: sign * u0,
                       duration_s=2.0, time_step_s=1e-3, speed_dynamics="braking")
        np.testing.assert_allclose(res.v, 30.0 - u0 / BUS.m * res.t, rtol=1e-12)
    const = simulate(BUS, ROLL, speed_mps=30.0, steering=lambda t: 0.0, controller=lambda t, x, v, a: u0,
                     duration_s=1.0, time_step_s=1e-3, speed_dynamics="constant")
    assert np.all(const.v == 30.0)


def test_actuator_limit_and_speed_floor():
    res = simulate(BUS, ROLL, speed_mps=30.0, steering=step, controller=lambda t, x, v, a: 1e9,
                   duration_s=0.1, time_step_s=1e-3, speed_dynamics="constant", max_brake_force_n=2000.0)
    assert np.all(res.u == 2000.0)
    with pytest.raises(DesignError, match="speed fell"):
        simulate(BUS, ROLL, speed_mps=5.0, steering=step, controller=lambda t, x, v, a: 20000.0,
                 duration_s=1.0, time_step_s=1e-3, speed_dynamics="braking")
    with pytest.raises(DesignError, match="controller returned nan"):
        simulate(BUS, ROLL, speed_mps=30.0, steering=step, controller=lambda t, x, v, a: float("nan"),
                 duration_s=0.1, time_step_s=1e-3, speed_dynamics="constant")


def test_controller_sees_sampled_signals_and_shapes():
    seen = []

    def ctrl(t, x, v, a_y):
        seen.append((t, x.copy(), v, a_y))
        return 0.0

    res = simulate(BUS, ROLL, speed_mps=25.0, steering=lambda t: DELTA * (t >= 0.05), controller=ctrl,
                   duration_s=0.1, time_step_s=0.01, speed_dynamics="constant")
    n = 10
    assert res.t.shape == (n + 1,) and res.x.shape == (n + 1, 4) and res.u.shape == (n + 1,)
    assert len(seen) == n + 1
    for k, (t, x, v, a_y) in enumerate(seen):
        assert t == res.t[k] and np.array_equal(x, res.x[k]) and v == res.v[k] and a_y == res.a_y[k]
    assert res.delta[4] == 0.0 and res.delta[5] == DELTA


def test_rms():
    assert closedloop.rms(np.array([3.0, -4.0])) == pytest.approx(np.sqrt(12.5))

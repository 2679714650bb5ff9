"""Steering-wheel profiles: shapes against their definitions (analytic values at known times)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rolldesign.sim.maneuvers import maneuver_end_time, steering_wheel_deg
from rolldesign.sim.kernel import steering_inputs
from rolldesign.spec.schema import DoubleLaneChange, Elk, Fishhook, JTurn, Sine, SineWithDwell, StepSteer

A = 90.0
ALL = (
    StepSteer(type="step_steer", start_time_s=0.2, ramp_time_s=0.3),
    Sine(type="sine", start_time_s=0.2, frequency_hz=0.5, periods=1.5),
    Elk(type="elk", start_time_s=0.2),
    DoubleLaneChange(type="double_lane_change", start_time_s=0.2),
    Fishhook(type="fishhook", start_time_s=0.2),
    SineWithDwell(type="sine_with_dwell", start_time_s=0.2),
    JTurn(type="j_turn", start_time_s=0.2),
)
T = np.linspace(0.0, 12.0, 240_001)  # 50 us spacing


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.type)
def test_common_properties(m):
    d = steering_wheel_deg(m, T, A)
    assert d.shape == T.shape
    assert np.all(d[T < m.start_time_s] == 0.0)
    assert np.max(np.abs(d)) == pytest.approx(A, rel=1e-6)  # the amplitude is reached
    assert np.max(d) == pytest.approx(A, rel=1e-6)  # left first ...
    first = T[np.argmax(np.abs(d) > 1e-9)]
    assert d[np.searchsorted(T, first)] > 0  # ... and the first motion is to the left
    # Continuous: the largest change over 50 us is what a < 5000 deg/s wheel can do.
    assert np.max(np.abs(np.diff(d))) < 5000.0 * 50e-6
    # Constant after maneuver_end_time, and not constant just before it.
    te = maneuver_end_time(m, A)
    after = d[T >= te + 1e-9]
    assert np.all(after == after[0])
    before = d[(T > te - 0.02) & (T < te - 1e-6)]
    assert np.ptp(before) > 0


def test_step_steer_ramp_and_ideal_step():
    m = StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.3)
    assert steering_wheel_deg(m, np.array([0.15, 0.3, 5.0]), 90.0) == pytest.approx([45.0, 90.0, 90.0])
    ideal = StepSteer(type="step_steer", start_time_s=1.0, ramp_time_s=0.0)
    assert list(steering_wheel_deg(ideal, np.array([0.999, 1.0, 2.0]), 40.0)) == [0.0, 40.0, 40.0]
    assert maneuver_end_time(ideal, 40.0) == 1.0


def test_sine_values():
    m = Sine(type="sine", start_time_s=0.0, frequency_hz=0.5, periods=1.0)
    assert steering_wheel_deg(m, np.array([0.5, 1.5, 2.5]), 10.0) == pytest.approx([10.0, -10.0, 0.0])


def test_elk_knots():
    m = Elk(type="elk", start_time_s=0.5, rise_time_s=0.5, hold_time_s=0.5, swing_time_s=1.0, return_time_s=0.5)
    t = 0.5 + np.array([0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 2.75, 3.0, 4.0])
    d = steering_wheel_deg(m, t, 90.0)
    # Half-cosine transitions pass their midpoint at half time; holds are flat.
    assert d == pytest.approx([45.0, 90.0, 90.0, 90.0, 0.0, -90.0, -90.0, -45.0, 0.0, 0.0], abs=1e-9)
    assert maneuver_end_time(m, 90.0) == pytest.approx(3.5)


def test_double_lane_change_returns_to_lane():
    m = DoubleLaneChange(type="double_lane_change", start_time_s=0.0, frequency_hz=0.5, gap_time_s=1.0)
    d = steering_wheel_deg(m, T, 30.0)
    assert steering_wheel_deg(m, np.array([0.5, 1.5, 2.5, 3.5, 4.5]), 30.0) == pytest.approx([30, -30, 0, -30, 30])
    # Each lane change is a full period (zero mean steering); the second mirrors the first.
    assert np.trapezoid(d, T) == pytest.approx(0.0, abs=1e-6)
    assert maneuver_end_time(m, 30.0) == pytest.approx(5.0)


def test_fishhook_rates_and_timing():
    m = Fishhook(type="fishhook", start_time_s=0.0)
    a = 270.0
    ramp = a / 720.0
    d = steering_wheel_deg(m, T, a)
    rate = np.diff(d) / np.diff(T)
    assert np.max(np.abs(rate)) == pytest.approx(720.0, rel=1e-6)
    t_counter = ramp + 0.25 + 2 * ramp  # reaches -A
    assert steering_wheel_deg(m, np.array([ramp, ramp + 0.25, t_counter, t_counter + 3.0]), a) == pytest.approx(
        [a, a, -a, -a])
    assert maneuver_end_time(m, a) == pytest.approx(t_counter + 3.0 + ramp)


def test_sine_with_dwell_fmvss126():
    m = SineWithDwell(type="sine_with_dwell", start_time_s=0.0)
    f = 0.7
    t_peak2 = 0.75 / f
    d = steering_wheel_deg(m, np.array([0.25 / f, 0.5 / f, t_peak2, t_peak2 + 0.25, t_peak2 + 0.5]), 100.0)
    assert d == pytest.approx([100.0, 0.0, -100.0, -100.0, -100.0], abs=1e-9)
    assert maneuver_end_time(m, 100.0) == pytest.approx(1 / f + 0.5)
    # After the dwell the sine resumes at its phase: back to 0 in a quarter period.
    assert steering_wheel_deg(m, np.array([t_peak2 + 0.5 + 0.125 / f]), 100.0)[0] == pytest.approx(
        -100 * math.cos(math.pi / 4), rel=1e-9)


def test_j_turn_rate_dependent_ramp():
    m = JTurn(type="j_turn", start_time_s=0.0, rate_degps=1000.0)
    assert maneuver_end_time(m, 200.0) == pytest.approx(0.2)
    assert maneuver_end_time(m, 100.0) == pytest.approx(0.1)  # not linear in the amplitude
    assert steering_wheel_deg(m, np.array([0.05, 0.1, 3.0]), 200.0) == pytest.approx([50.0, 100.0, 200.0])


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.type)
def test_road_wheel_samples_and_constant_from(m):
    """steering_inputs divides by the steering ratio and finds where the input is constant."""
    dt = 0.001
    inp = steering_inputs([(m, A)], steering_ratio=18.0, time_step_s=dt, duration_s=12.0)
    t = np.arange(2 * inp.n_steps + 1) * dt / 2
    assert inp.road_wheel_rad[0] == pytest.approx(np.deg2rad(steering_wheel_deg(m, t, A)) / 18.0)
    k = int(inp.constant_from_step[0])
    assert k == pytest.approx(maneuver_end_time(m, A) / dt, abs=1.0)


def test_linear_in_amplitude_unless_rate_given():
    for m in ALL:
        if isinstance(m, (Fishhook, JTurn)):
            continue
        t = T[::20]
        assert steering_wheel_deg(m, t, 2 * A) == pytest.approx(2 * steering_wheel_deg(m, t, A))


def test_bad_amplitude():
    with pytest.raises(ValueError):
        steering_wheel_deg(ALL[0], T, -1.0)

"""The braking cost of a design on the standard maneuvers (rolldesign.analysis.compare): structural
and analytic checks on small two-height copies of the Table 2 spec (2 ms steps, a 10 s drive).

What can be known without the simulation: the uncontrolled car never brakes; impulses, forces and
times are >= 0 and the step-end impulse is bounded by peak x time; under the braking speed law
m dv/dt = -|u|, so braking loses speed and the impulse is m x the speed lost; under the constant
law no speed is lost; the brake limit bounds
the force; with the |a_y| threshold law a drive that stays under the threshold never brakes, with
threshold 0 it brakes throughout; with roll_ltr a drive whose uncontrolled |LTR| stays under the
on-level never brakes, and once the law is on it brakes for at least its minimum on-time."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from rolldesign.analysis.compare import (CONTROLLERS, DRIVE_COLUMNS, MANEUVER_COLUMNS, STANDARD_MANEUVERS,
                                         OrdinaryDrive, braking_cost, drive_rows, maneuver_rows, point_at_height)
from rolldesign.errors import SpecError
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, steering_inputs, trace_reference
from rolldesign.spec.grid import grid_points, worst_case_index
from rolldesign.spec.loader import load_spec_text
from rolldesign.spec.schema import Elk

from .helpers import design_for, spec_text

HEIGHTS = (0.5, 0.85)
SMALL = {"uncertainty": {"cg_height_m": list(HEIGHTS)}, "design": {"time_step_s": 0.002}}
DRIVE = OrdinaryDrive(duration_s=10.0)  # two periods of the 0.2 Hz sine: both signs, every peak
MASS_KG = 1300.0


def _small(**over):
    o = {k: dict(v) for k, v in SMALL.items()}
    for k, v in over.items():
        o.setdefault(k, {}).update(v)
    return design_for("mmst_table2", overrides=o)


@pytest.fixture(scope="module")
def paper():
    """The paper's law (|a_y| > 4 m/s^2), braking speed law, no brake limit."""
    d = _small()
    return d, braking_cost(d, HEIGHTS, drive=DRIVE)


@pytest.fixture(scope="module")
def always_on():
    """Threshold 0 (always active), constant speed, brake limit 3000 N. No gain up to gain_max holds
    the step steer at h = 0.85 within that limit; `emit` keeps the bracket's top gain there."""
    d = _small(controller={"activation_threshold_mps2": 0.0, "max_brake_force_n": 3000.0},
               design={"speed_dynamics": "constant", "on_infeasible": "emit"})
    return d, braking_cost(d, HEIGHTS, drive=DRIVE)


def test_every_height_maneuver_and_controller_once(paper):
    _, c = paper
    keys = [(m.cg_height_m, m.maneuver, m.controller) for m in c.maneuvers]
    assert keys == [(h, n, k) for h in HEIGHTS for n, _ in STANDARD_MANEUVERS for k in CONTROLLERS]
    assert [(m.cg_height_m, m.controller) for m in c.drives] == [(h, k) for h in HEIGHTS for k in CONTROLLERS]
    assert c.speed_mps == 34.4 and c.amplitude_deg == 90.0 and c.heights_m == HEIGHTS
    assert c.maneuver_duration_s >= 10.0  # design.duration_s, and past every maneuver's end
    rows, drows = maneuver_rows(c), drive_rows(c)
    assert len(rows) == 8 and all(len(r) == len(MANEUVER_COLUMNS) for r in rows)
    assert len(drows) == 2 and all(len(r) == len(DRIVE_COLUMNS) for r in drows)


def test_gains_are_the_points_own_and_the_worst_case_points(paper):
    d, c = paper
    entries = d.gains.entries
    k_worst = entries[worst_case_index(d.spec)].gain
    for m in c.maneuvers + c.drives:
        want = {"none": 0.0, "proportional": entries[point_at_height(d, m.cg_height_m).index].gain,
                "robust": k_worst}[m.controller]
        assert m.gain == want
    # At the worst-case height the two laws are one: the same figures.
    for n, _ in STANDARD_MANEUVERS:
        a, r = c.maneuver_cost(0.85, n, "proportional"), c.maneuver_cost(0.85, n, "robust")
        assert a.peak_abs_ltr == pytest.approx(r.peak_abs_ltr, rel=1e-12)
        assert a.brake_impulse_ns == pytest.approx(r.brake_impulse_ns, rel=1e-12)


def test_uncontrolled_car_costs_nothing(paper, always_on):
    for _, c in (paper, always_on):
        for m in c.maneuvers + c.drives:
            if m.controller == "none":
                assert m.gain == 0.0 and m.braking_time_s == 0.0 and m.speed_lost_mps == 0.0
                if hasattr(m, "brake_impulse_ns"):
                    assert m.brake_impulse_ns == 0.0 and m.peak_brake_force_n == 0.0


def test_figures_are_signed_and_bounded(paper, always_on):
    for _, c in (paper, always_on):
        for m in c.maneuvers:
            assert m.brake_impulse_ns >= 0.0 and m.peak_brake_force_n >= 0.0
            assert 0.0 <= m.braking_time_s <= c.maneuver_duration_s
            assert (m.brake_impulse_ns > 0) == (m.braking_time_s > 0)
    _, c = always_on  # constant speed: the impulse is the step-end sum, sum |u_k| dt <= max |u_k| x dt #{u_k != 0}
    for m in c.maneuvers:
        assert m.brake_impulse_ns <= m.peak_brake_force_n * m.braking_time_s * (1 + 1e-12)


def test_controllers_brake_on_the_standard_maneuvers_and_lower_the_peak(paper):
    _, c = paper
    for h in HEIGHTS:
        for n, _ in STANDARD_MANEUVERS:
            none = c.maneuver_cost(h, n, "none")
            assert none.peak_abs_ltr > 1.0  # each maneuver at 90 deg, 34.4 m/s rolls the car over
            for k in ("proportional", "robust"):
                m = c.maneuver_cost(h, n, k)
                assert m.brake_impulse_ns > 0 and m.peak_abs_ltr < none.peak_abs_ltr


def test_braking_loses_speed_and_the_impulse_is_its_momentum(paper):
    """m dv/dt = -|u|: every controlled run loses speed, and the impulse is m x the speed lost (the
    RK4 stages' integral of |u|). Where |u| is smooth over each step (the adaptive gain at h = 0.5,
    which does not chatter along |a_y| = a_thr) it is also the step-end sum of |u_k| dt of an
    independent trace."""
    d, c = paper
    for m in c.maneuvers:
        if m.controller != "none":
            assert m.speed_lost_mps > 0.0
            assert m.brake_impulse_ns == pytest.approx(MASS_KG * m.speed_lost_mps, rel=1e-12)
    m = c.maneuver_cost(0.5, "elk", "proportional")
    inputs = steering_inputs([(Elk(type="elk"), 90.0)], steering_ratio=18.0, time_step_s=c.time_step_s,
                             duration_s=c.maneuver_duration_s)
    batch = Batch(plant=np.array([0]), steering=np.array([0]), speed_mps=np.array([34.4]), gain=np.array([m.gain]))
    tr = trace_reference(plant_table(d.vehicle, [point_at_height(d, 0.5).params]), inputs, batch,
                         settings=LoopSettings.from_spec(d.spec))
    assert m.brake_impulse_ns == pytest.approx(np.sum(np.abs(tr.u_n[0, :-1])) * c.time_step_s, rel=1e-3)


def test_constant_speed_law_loses_no_speed_and_the_limit_bounds_the_force(always_on):
    _, c = always_on
    assert c.speed_dynamics == "constant" and c.max_brake_force_n == 3000.0
    braked = [m for m in c.maneuvers if m.controller != "none"]
    assert all(m.brake_impulse_ns > 0 and m.speed_lost_mps == 0.0 for m in braked)
    assert all(m.peak_brake_force_n <= 3000.0 for m in braked)
    assert max(m.peak_brake_force_n for m in braked) == 3000.0  # the limit is reached (saturation)


def test_threshold_law_brakes_0_s_in_a_drive_under_the_threshold(paper):
    d, c = paper
    thr = d.spec.controller.activation_threshold_mps2
    assert c.drive_is_ordinary and c.drive_peak_abs_ay_mps2 == max(m.peak_abs_ay_mps2 for m in c.drives)
    for m in c.drives:
        assert m.peak_abs_ay_mps2 < 3.0 < thr  # the ordinary drive stays under 3 m/s^2
        assert m.braking_time_s == 0.0 and m.speed_lost_mps == 0.0


def test_threshold_0_brakes_throughout_the_drive(always_on):
    _, c = always_on
    for m in c.drives:
        if m.controller != "none":
            # On from the first step on: only u_0 (a_y = 0 at rest, |0| > 0 is false) is 0.
            assert m.braking_time_s == pytest.approx(DRIVE.duration_s - c.time_step_s, abs=1e-9)


@pytest.mark.slow
def test_roll_ltr_law_brakes_only_above_its_on_level():
    """on_level 0.3 lies between the drive's uncontrolled peak |LTR| at h = 0.5 (about 0.25) and at
    h = 0.85 (about 0.5): the law never switches on at 0.5 and, at 0.85, brakes for at least its
    minimum on-time every time it switches on."""
    d = _small(controller={"activation": {"law": "roll_ltr", "on_level": 0.3, "off_level": 0.2,
                                          "min_on_time_s": 0.2}})
    c = braking_cost(d, HEIGHTS, drive=DRIVE)
    assert c.activation.startswith("roll_ltr")
    low, high = (c.drive_cost(h, "none").peak_abs_ltr for h in HEIGHTS)
    assert low < 0.3 < high
    for k in ("proportional", "robust"):
        assert c.drive_cost(0.5, k).braking_time_s == 0.0
        t = c.drive_cost(0.85, k).braking_time_s
        assert t >= 0.2 - 1e-9 and t < DRIVE.duration_s


def test_a_height_off_the_grid_is_a_clear_error(paper):
    d, _ = paper
    with pytest.raises(SpecError, match=r"no grid point of mmst_table2 has CG height 0\.6 m; the grid's heights "
                                         r"are 0\.5, 0\.85 m"):
        braking_cost(d, [0.5, 0.6])
    with pytest.raises(SpecError, match="no CG height"):
        braking_cost(d, [])


def test_a_spec_without_gains_is_a_clear_error():
    d = design_for("mmst_table2", no_design=True)
    with pytest.raises(SpecError, match="no `design` section"):
        braking_cost(d, [0.5])


def test_height_picks_the_softest_least_damped_point():
    """A grid with two stiffnesses and two dampings: the point of a height is i_k = i_c = 0, and a
    height written differently from the range's expansion (0.5 + 7 x 0.05) still matches."""
    spec = load_spec_text(spec_text("mmst_table2", overrides={
        "uncertainty": {"roll_stiffness_nm_per_rad": [36000, 40000], "roll_damping_nms_per_rad": [5000, 6000]}}),
        "specs/x.yaml").spec
    d = SimpleNamespace(spec=spec, points=grid_points(spec))
    p = point_at_height(d, 0.85)
    assert (p.i_k, p.i_c, p.params.k, p.params.c) == (0, 0, 36000.0, 5000.0)
    assert math.isclose(p.params.h, 0.85) and p.index == worst_case_index(spec)
    assert point_at_height(d, 0.5 + 7 * 0.05).index == p.index

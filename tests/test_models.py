"""Model matrices against hand-computed values (MMST paper eq. (1)-(3), (6)) and the identity
between the roll row of (3) and the roll-plane model (1)."""

from __future__ import annotations

import numpy as np
import pytest

from rolldesign.model.vehicle import RollParams, ltr_row, roll_plane, single_track, static_roll_margin

from .conftest import TABLE2, TABLE2_H05


def test_single_track_matrices_by_hand():
    # h = 0.5, v = 40: Jxeq = 400 + 1300 * 0.25 = 725, sigma = 150000, rho = 45000, kappa = 238500,
    # m g h - k = 6376.5 - 36000 = -29623.5.
    st = single_track(TABLE2, TABLE2_H05, 40.0)
    mghk = 1300 * 9.81 * 0.5 - 36000
    expected = np.array(
        [
            [-150000 * 725 / (400 * 1300 * 40), 45000 * 725 / (400 * 1300 * 1600) - 1, -0.5 * 5000 / (400 * 40), 0.5 * mghk / (400 * 40)],
            [45000 / 1200, -238500 / (1200 * 40), 0, 0],
            [-0.5 * 150000 / 400, 0.5 * 45000 / (400 * 40), -5000 / 400, mghk / 400],
            [0, 0, 1, 0],
        ]
    )
    np.testing.assert_allclose(st.a, expected, rtol=1e-14)
    np.testing.assert_allclose(st.b_delta, [60000 * 725 / (400 * 1300 * 40), 60000 * 1.2 / 1200, 0.5 * 60000 / 400, 0], rtol=1e-14)
    np.testing.assert_allclose(st.b_u, [0, -1.5 / 2400, 0, 0], rtol=1e-14)
    assert st.a.shape == (4, 4) and st.a.dtype == np.float64
    assert st.b_delta.shape == (4,) and st.c_ltr.shape == (4,)


def test_roll_plane_by_hand():
    a, b = roll_plane(TABLE2, TABLE2_H05)
    np.testing.assert_allclose(a, [[0, 1], [-(36000 - 6376.5) / 725, -5000 / 725]], rtol=1e-14)
    np.testing.assert_allclose(b, [[0], [1300 * 0.5 / 725]], rtol=1e-14)
    assert b.shape == (2, 1)


def test_ltr_row():
    row = ltr_row(TABLE2, TABLE2_H05)
    s = -2 / (1300 * 9.81 * 1.5)
    np.testing.assert_allclose(row, [0, 0, s * 5000, s * 36000], rtol=1e-14)
    # Static check: a steady roll angle with k phi = m g T / 2 is a full wheel lift, |LTR| = 1.
    phi = 1300 * 9.81 * 1.5 / 2 / 36000
    assert abs(row @ [0, 0, 0, phi]) == pytest.approx(1.0)


@pytest.mark.parametrize("h", [0.3, 0.5, 0.85])
@pytest.mark.parametrize("v", [5.0, 20.0, 40.0])
def test_roll_row_driven_by_its_own_ay_is_the_roll_plane_model(h, v):
    """The roll rows of (3) with a_y = v (beta' + psi_dot) are exactly (1), for any state and
    steering: this is what makes the roll-plane bank an exact identification model."""
    p = RollParams(h=h, k=36000.0, c=5000.0)
    st = single_track(TABLE2, p, v)
    ar, br = roll_plane(TABLE2, p)
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(size=4) * [0.05, 0.3, 0.5, 0.05]
        delta, u = rng.normal() * 0.1, rng.normal() * 2000
        xdot = st.a @ x + st.b_delta * delta + st.b_u * u
        ay = st.c_ay @ x + st.d_ay * delta
        assert ay == pytest.approx(v * (xdot[0] + x[1]), rel=1e-12, abs=1e-12)
        roll = ar @ np.array([x[3], x[2]]) + br[:, 0] * ay
        np.testing.assert_allclose([xdot[3], xdot[2]], roll, rtol=1e-11, atol=1e-9)


def test_static_margin_and_speed_guard():
    assert static_roll_margin(TABLE2, TABLE2_H05) == pytest.approx(36000 - 1300 * 9.81 * 0.5)
    with pytest.raises(ValueError):
        single_track(TABLE2, TABLE2_H05, 0.0)


def test_uncontrolled_model_is_stable_over_grid_and_speeds():
    for h in np.arange(0.5, 0.851, 0.05):
        for v in (5.0, 15.0, 34.4, 40.0):
            st = single_track(TABLE2, RollParams(h=float(h), k=36000.0, c=5000.0), v)
            assert np.max(np.linalg.eigvals(st.a).real) < 0

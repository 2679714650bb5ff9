"""rolldesign.design.slidingmode: the LMI paper's model and design, against closed forms, python-control
and the paper's Table 1."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from rolldesign.design import slidingmode as sm
from rolldesign.errors import DesignError, SpecError
from rolldesign.spec.grid import grid_points
from rolldesign.spec.loader import load_spec_text
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track, yaw_moment_input

from .helpers import spec_text


@functools.lru_cache(maxsize=None)
def _load(name: str, overrides_json: str):
    spec = load_spec_text(spec_text(name, overrides=json.loads(overrides_json)), f"specs/{name}.yaml").spec
    return spec, VehicleParams.from_spec(spec.vehicle)


def load(name: str, overrides: dict | None = None):
    return _load(name, json.dumps(overrides or {}, sort_keys=True))


@functools.lru_cache(maxsize=None)
def _design(name: str, overrides_json: str):
    spec, veh = _load(name, overrides_json)
    return sm.design_sliding_mode(spec, veh)


def design(name: str, overrides: dict | None = None) -> sm.SlidingModeDesign:
    return _design(name, json.dumps(overrides or {}, sort_keys=True))


# The MMST car with the sliding mode enabled over its 8-point CG-height grid and three speeds.
MMST_SM = {"sliding_mode": {"enabled": True, "speeds_mps": [20.0, 27.0, 34.4]}}


# --------------------------------------------------------------------------- the model
def lmi_paper_matrices(m, ix, iz, c_phi, k_phi, a, b, h, kf, kr, g, vx):
    """The LMI paper's eq. (1)-(3), as printed (reconstructed from the OCR), solved for the state
    derivative of X = [beta, psi_dot, phi_dot, phi] with beta = V_y / V_x:

      (1) m V_y' + V_y (kf + kr) / V_x + m V_x psi_dot = m h phi'' + (kr b - kf a) / V_x psi_dot + kf delta
      (2) Ix phi'' + C_phi phi' + K_phi phi = m g h phi - V_y (kf + kr) h / V_x
                                              + (kr b - kf a) h / V_x psi_dot + kf h delta
      (3) Iz psi'' + (kf a^2 + kr b^2) / V_x psi_dot = (kr b - kf a) / V_x V_y + kf a delta + M

    (M, the yaw moment of the differential braking, enters (3): B = [0, 1/Iz, 0, 0], eq. (4).)
    Written as E X' = F X + G delta + H M and solved numerically, independent of models.py.
    """
    rho = kr * b - kf * a
    e = np.eye(4)
    f = np.zeros((4, 4))
    gvec = np.zeros(4)
    # (1) divided by V_x: m V_x beta' - m h phi'' = -(kf + kr) beta + (rho / V_x - m V_x) psi_dot + kf delta
    e[0] = [m * vx, 0.0, -m * h, 0.0]
    f[0] = [-(kf + kr), rho / vx - m * vx, 0.0, 0.0]
    gvec[0] = kf
    # (3): Iz psi'' = rho beta - (kf a^2 + kr b^2) / V_x psi_dot + kf a delta + M
    e[1] = [0.0, iz, 0.0, 0.0]
    f[1] = [rho, -(kf * a * a + kr * b * b) / vx, 0.0, 0.0]
    gvec[1] = kf * a
    # (2): Ix phi'' = -h (kf + kr) beta + h rho / V_x psi_dot - C_phi phi' + (m g h - K_phi) phi + kf h delta
    e[2] = [0.0, 0.0, ix, 0.0]
    f[2] = [-h * (kf + kr), h * rho / vx, -c_phi, m * g * h - k_phi]
    gvec[2] = kf * h
    # phi' = phi_dot
    f[3] = [0.0, 0.0, 1.0, 0.0]
    h_m = np.array([0.0, 1.0, 0.0, 0.0])
    return np.linalg.solve(e, f), np.linalg.solve(e, gvec), np.linalg.solve(e, h_m)


@pytest.mark.parametrize("v", [10.0, 40.0])
def test_lmi_paper_model_is_models_single_track(v):
    # Notation: a = lv, b = lh, kf = Cv, kr = Ch, B = T, C_phi = c, K_phi = k, Ix = Jxx, Iz = Jzz.
    spec, veh = load("lmi_bus")
    p = RollParams(h=0.36, k=35086.0, c=3950.0)
    a_p, bd_p, bm_p = lmi_paper_matrices(m=1320.0, ix=358.2, iz=1268.0, c_phi=3950.0, k_phi=35086.0, a=1.08,
                                         b=1.26, h=0.36, kf=90320.0, kr=180600.0, g=9.81, vx=v)
    st = single_track(veh, p, v)
    np.testing.assert_allclose(st.a, a_p, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(st.b_delta, bd_p, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(yaw_moment_input(veh), bm_p, rtol=1e-15)
    # The printed A of the paper, entry by entry (its (1, 1) and (1, 2) carry Ix + m h^2).
    jeq = 358.2 + 1320.0 * 0.36**2
    assert st.a[0, 0] == pytest.approx(-jeq * (90320 + 180600) / (1320 * v * 358.2), rel=1e-12)
    assert st.a[0, 1] == pytest.approx(jeq * (180600 * 1.26 - 90320 * 1.08) / (1320 * v * v * 358.2) - 1, rel=1e-12)
    assert st.a[0, 3] == pytest.approx((1320 * 9.81 * 0.36**2 - 35086 * 0.36) / (358.2 * v), rel=1e-12)
    # Differential braking: M = -(T/2) u.
    b_u, per = sm.input_column(veh, "brake_force")
    np.testing.assert_allclose(b_u, st.b_u, rtol=1e-15)
    assert sm.input_column(veh, "yaw_moment")[1] == pytest.approx(-2.0 / 1.5)


def test_inverse_speed_terms_and_polytope_vertices():
    spec, veh = load("lmi_bus")
    p = grid_points(spec)[0].params
    a0, a1, a2 = sm.inverse_speed_terms(veh, p)
    for v in (7.3, 20.0, 40.0):
        np.testing.assert_allclose(a0 + a1 / v + a2 / v**2, single_track(veh, p, v).a, rtol=1e-10, atol=1e-12)
    speeds = (20.0, 25.0, 30.0, 35.0, 40.0)
    verts = sm.speed_vertices(speeds)
    assert verts.shape == (9, 2)
    np.testing.assert_allclose(verts[:5, 0], [1 / v for v in speeds])
    # Every (1/v, 1/v^2) of the range lies in the triangle of its bracket (barycentric >= 0).
    for v in np.linspace(20.0, 40.0, 401):
        j = min(int(np.searchsorted(speeds, v, side="right")) - 1, 3)
        tri = np.array([verts[j], verts[j + 1], verts[5 + j]])
        lam = np.linalg.solve(np.vstack([tri.T, np.ones(3)]), np.array([1 / v, 1 / v**2, 1.0]))
        assert np.all(lam >= -1e-12), (v, lam)


# --------------------------------------------------------------------------- pole placement
@pytest.mark.parametrize("v", [20.0, 40.0])
def test_placement_matches_python_control(v):
    import control as ct

    spec, veh = load("lmi_bus")
    a = single_track(veh, grid_points(spec)[0].params, v).a
    b = yaw_moment_input(veh)
    poles = (-16 + 2j, -16 - 2j, -600 + 2j, -600 - 2j)
    k = sm.place_poles(a, b, poles, where="test")
    k_ref = ct.place(a, b.reshape(4, 1), list(poles)).ravel()
    np.testing.assert_allclose(k, k_ref, rtol=1e-6)
    assert np.max(np.abs(k)) > 1e8  # the gains the docs warn about
    got = np.sort_complex(np.linalg.eigvals(a - np.outer(b, k)))
    np.testing.assert_allclose(got, np.sort_complex(np.array(poles)), rtol=1e-8)


def test_placement_on_an_uncontrollable_pair_is_a_design_error():
    a = np.diag([-1.0, -2.0, -3.0, -4.0])
    b = np.array([0.0, 1.0, 0.0, 0.0])
    with pytest.raises(DesignError, match=r"grid point 3 .* is not controllable") as exc:
        sm.place_poles(a, b, (-1.0, -2.0, -3.0, -5.0), where="grid point 3 (h=0.7 k=36000 c=5000), v = 20 m/s")
    assert exc.value.stage == "sliding_mode"


# --------------------------------------------------------------------------- the design
def test_scheduled_constants_are_consistent_and_certified():
    spec, veh = load("lmi_bus")
    d = design("lmi_bus")
    assert d.input == "yaw_moment" and d.input_unit == "N m" and d.brake_force_per_input == pytest.approx(-2 / 1.5)
    np.testing.assert_array_equal(d.speeds_mps, [20.0, 25.0, 30.0, 35.0, 40.0])
    gp = grid_points(spec)[0]
    rng = np.random.default_rng(0)
    for si, pt in enumerate(d.scheduled.points):
        assert pt is d.scheduled.point(0, si) and pt.speed_mps == d.speeds_mps[si]
        st = single_track(veh, gp.params, pt.speed_mps)
        # Every constant is the float32 value the header holds (what is verified is what ships),
        # computed from the float32 P: each within one float32 rounding of its formula.
        for v in (pt.p, pt.k, pt.s_row, pt.eq_row, np.array([pt.switching_gain])):
            np.testing.assert_array_equal(v, np.asarray(v, dtype=np.float32).astype(float))
        np.testing.assert_allclose(pt.s_row, d.b @ pt.p, rtol=2 ** -23)
        assert np.linalg.norm(pt.s_row) == pytest.approx(1.0, rel=1e-6)  # unit_surface
        sb = pt.s_row @ d.b
        np.testing.assert_allclose(pt.eq_row, -(pt.s_row @ st.a) / sb, rtol=2 ** -23)
        assert pt.switching_gain == pytest.approx((0.1 + 0.2) / sb)
        # u_eq holds the surface: S (A x + B u_eq) = 0 for any x (9), to float32 rounding.
        x = rng.normal(size=4)
        assert abs(pt.s_row @ (st.a @ x + d.b * (pt.eq_row @ x))) < 1e-6 * np.linalg.norm(st.a @ x)
        # The placed K, (14) with margins, in physical coordinates and in the solver's.
        # (K is the float32 K of the header: the poles move by its rounding, ~1e-8 relative)
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(st.a - np.outer(d.b, pt.k)).real), [-600, -600, -16, -16],
                                   rtol=1e-6)
        assert pt.min_eig_p > 0 and pt.max_eig_lyap < 0
        c = pt.certificate
        assert c.min_eig_p >= 0.5 and c.max_eig_lyap <= -0.5 * d.lmi_margin
        assert c.decay_rate_per_s >= d.decay_rate_per_s
        # V decays at alpha on the surface, so the sliding poles lie left of -alpha.
        assert np.max(pt.sliding_poles[:, 0]) <= -d.decay_rate_per_s + 1e-9
        # The paper's f_bar and eps0 dominate the steering at the limit on this surface.
        assert 0 < pt.reaching_ratio < 1
    # Robust: one P over the whole table.
    rob = d.robust
    assert rob.kind == "robust" and rob.certificate.decay_rate_per_s >= d.decay_rate_per_s
    for pt in rob.points:
        np.testing.assert_allclose(pt.p, rob.points[0].p, rtol=0)
        assert pt.max_eig_lyap < 0


def _sliding_lyapunov_margin(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """lambda_max of N^T (P A + A^T P) N, N an orthonormal basis of ker(B^T P): negative iff some
    K satisfies (14) with this P (Finsler), i.e. iff the sliding motion is certified, K-free."""
    _, _, vt = np.linalg.svd((b @ p).reshape(1, -1))
    n = vt[1:].T
    return float(np.linalg.eigvalsh(n.T @ (p @ a + a.T @ p) @ n)[-1])


@pytest.mark.parametrize("name, overrides", [("lmi_bus", None), ("mmst_table2", MMST_SM)])
def test_robust_p_certifies_every_grid_point_over_the_whole_speed_range(name, overrides):
    spec, veh = load(name, overrides)
    d = design(name, overrides)
    p = d.robust.points[0].p
    vs = np.linspace(d.speeds_mps[0], d.speeds_mps[-1], 41)
    for gp in grid_points(spec):
        for v in vs:
            a = single_track(veh, gp.params, float(v)).a
            assert _sliding_lyapunov_margin(p, a, d.b) < 0, (gp.label, v)
            assert np.max(sm.sliding_poles(d.b @ p, a, d.b)[:, 0]) < 0
    assert len(d.robust.vertex_grid_index) == len(grid_points(spec)) * (2 * len(d.speeds_mps) - 1)


@pytest.mark.parametrize("table", ["scheduled", "robust"])
def test_firmware_interpolation_is_stable_between_design_speeds(table):
    # Inside the boundary layer the law is linear: u = (eq_row - switching_gain / Delta s_row) x.
    spec, veh = load("lmi_bus")
    d = design("lmi_bus")
    tab = getattr(d, table)
    gp = grid_points(spec)[0]
    for si, v in enumerate(d.speeds_mps):  # exact at the design speeds
        c = sm.surface_at(d, tab, 0, float(v))
        np.testing.assert_array_equal(c.eq_row, tab.point(0, si).eq_row)
    low, high = sm.surface_at(d, tab, 0, 5.0), sm.surface_at(d, tab, 0, 60.0)  # clamped
    np.testing.assert_array_equal(low.s_row, tab.point(0, 0).s_row)
    np.testing.assert_array_equal(high.s_row, tab.point(0, 4).s_row)
    for v in np.linspace(20.0, 40.0, 81):
        c = sm.surface_at(d, tab, 0, float(v))
        a = single_track(veh, gp.params, float(v)).a
        f = c.eq_row - c.switching_gain / d.boundary_layer * c.s_row
        assert np.max(np.linalg.eigvals(a + np.outer(d.b, f)).real) < 0, v
        assert np.max(sm.sliding_poles(c.s_row, a, d.b)[:, 0]) < 0, v


def test_inverse_speed_interpolation_beats_linear_in_speed():
    # The firmware rule is chosen by this: interpolate the 20..40 m/s tables at 21..39 m/s and
    # compare eq_row with the exact -(S B)^-1 S A(v) of the interpolated surface.
    spec, veh = load("lmi_bus")
    gp = grid_points(spec)[0]
    err = {}
    for rule in ("linear_in_speed", "linear_in_inverse_speed"):
        d = design("lmi_bus", {"sliding_mode": {"speed_interpolation": rule}})
        worst = 0.0
        for v in np.arange(21.0, 40.0, 1.0):
            c = sm.surface_at(d, d.robust, 0, float(v))
            exact = -(c.s_row @ single_track(veh, gp.params, float(v)).a) / (c.s_row @ d.b)
            worst = max(worst, np.linalg.norm(c.eq_row - exact) / np.linalg.norm(exact))
        err[rule] = worst
    assert err["linear_in_inverse_speed"] < 0.3 * err["linear_in_speed"]
    assert err["linear_in_inverse_speed"] < 1e-3


def test_the_law_is_the_same_for_either_input_with_unit_surface():
    m = design("lmi_bus")
    u = design("lmi_bus", {"sliding_mode": {"input": "brake_force"}})
    assert u.input_unit == "N" and u.brake_force_per_input == 1.0
    # Same closed loop A - B K, same LMI; K_u = -(2/T) K_M differs from the placed K_M by rounding
    # only. (Without the tie-break of rolldesign.design.lmi this moved S by 5e-4.)
    for pm, pu in zip(m.scheduled.points, u.scheduled.points):
        np.testing.assert_allclose(pm.s_row, -pu.s_row, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(m.brake_force_per_input * pm.eq_row, pu.eq_row, rtol=1e-5)
        assert m.brake_force_per_input * pm.switching_gain == pytest.approx(-pu.switching_gain, rel=1e-5)


def test_unit_btpb_normalisation():
    d = design("lmi_bus", {"sliding_mode": {"surface_normalization": "unit_btpb"}})
    for pt in d.scheduled.points:
        assert pt.s_row @ d.b == pytest.approx(1.0)
        assert pt.switching_gain == pytest.approx(np.linalg.norm(pt.s_row) * 0.1 + 0.2)
    assert d.surface_unit == "N m s"


def test_lmi_gain_method_respects_the_gain_bound():
    free = design("lmi_bus", {"sliding_mode": {"gain_method": "lmi"}})
    bound = 0.5 * max(np.linalg.norm(pt.k) for pt in free.scheduled.points)
    d = design("lmi_bus", {"sliding_mode": {"gain_method": "lmi", "max_gain_norm": bound}})
    for tab in (d.scheduled, d.robust):
        for pt in tab.points:
            assert np.linalg.norm(pt.k) <= bound * (1 + 1e-5)
            assert pt.max_eig_lyap < 0 and pt.certificate.decay_rate_per_s >= 1.0
    # The LMI's surface is mostly yaw rate: the paper's f_bar does not cover the steering there.
    assert max(pt.reaching_ratio for pt in free.scheduled.points) > 1


def test_an_infeasible_point_lmi_names_the_grid_point_speed_lmi_and_status():
    # The open loop decays at 3.9 1/s; a decay rate of 5 with |K| <= 1 N m/rad is out of reach.
    spec, veh = load("lmi_bus", {"sliding_mode": {"gain_method": "lmi", "max_gain_norm": 1.0, "decay_rate_per_s": 5.0}})
    with pytest.raises(DesignError) as exc:
        sm.design_sliding_mode(spec, veh)
    msg = str(exc.value)
    assert exc.value.stage == "lmi"
    assert "grid point 0 (h=0.36 k=35086 c=3950), v = 20 m/s" in msg
    assert "LMI (15)" in msg and "status 'infeasible'" in msg and "max_gain_norm" in msg


def test_spec_problems_are_spec_errors():
    spec, veh = load("lmi_bus", {"sliding_mode": {"poles": [[-16, 2], [-16, 3], [-600, 2], [-600, -2]]}})
    with pytest.raises(SpecError, match=r"sliding_mode.poles: complex poles must come in conjugate pairs"):
        sm.design_sliding_mode(spec, veh)
    spec, veh = load("lmi_bus", {"sliding_mode": {"decay_rate_per_s": 16.0}})
    with pytest.raises(SpecError, match=r"sliding_mode.decay_rate_per_s: must be below .* 16"):
        sm.design_sliding_mode(spec, veh)


def test_robust_infeasibility_names_the_robust_lmi():
    # Placed K's at every vertex of 10..40 m/s admit no common P; the message says what to change.
    spec, veh = load("lmi_bus", {"sliding_mode": {"speeds_mps": [10.0, 20.0, 30.0, 40.0]}})
    with pytest.raises(DesignError, match=r"robust design: one P for 1 grid point\(s\) x speeds 10..40 m/s .*"
                                          r"gain_method: lmi.*\(14\).*'infeasible'"):
        sm.design_sliding_mode(spec, veh)


# --------------------------------------------------------------------------- the paper's test
@pytest.fixture(scope="module")
def step_test() -> sm.PaperStepTest:
    spec, veh = load("lmi_bus")
    return sm.paper_step_test(spec, sliding=design("lmi_bus"))


def test_step_test_scenario(step_test):
    assert step_test.speed_mps == 40.0 and step_test.steering_wheel_deg == 40.0
    assert step_test.road_wheel_rad == pytest.approx(math.radians(40.0) / 14.4)
    r = step_test.uncontrolled.result
    assert r.t[-1] == pytest.approx(3.0) and np.all(r.delta[r.t < 1.0] == 0.0) and np.all(r.delta[r.t >= 1.0] > 0)


def test_uncontrolled_roll_rows_of_table1_within_ten_percent(step_test):
    # Roll angle, roll rate and LTR; the yaw-rate and sideslip rows are not reproduced
    # (docs/reproduction.md explains why).
    got = step_test.uncontrolled.rms[:3]
    np.testing.assert_allclose(got, sm.TABLE1_NO_CONTROL[:3], rtol=0.10)


@pytest.mark.parametrize("table", ["scheduled", "robust"])
def test_sliding_mode_reduces_rms_ltr_and_roll(step_test, table):
    run = getattr(step_test, table)
    base = step_test.uncontrolled
    assert run.rms[0] < 0.5 * base.rms[0]  # roll angle
    assert run.rms[2] < 0.5 * base.rms[2]  # LTR
    # The effort it takes, reported (no actuator limit in the paper).
    assert 0 < run.rms_brake_force_n < run.peak_brake_force_n < 50_000
    assert run.peak_yaw_moment_nm == pytest.approx(run.peak_brake_force_n * 1.5 / 2)
    # The brake force is u = -2 M / T of the yaw-moment law.
    assert np.all(np.isfinite(run.result.u)) and np.max(np.abs(run.result.ltr)) < 1.0

"""rolldesign.design.lmi: LMIs with closed-form answers, the status rule, the numpy re-check."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from rolldesign.design import lmi
from rolldesign.errors import DesignError
from rolldesign.spec.grid import GridPoint
from rolldesign.model.vehicle import RollParams

SETTINGS = lmi.SolverSettings(tol_gap_abs=1e-8, tol_gap_rel=1e-8, tol_feas=1e-8, max_iter=200, verify_fraction=0.5)
GP = GridPoint(5, 1, 0, 0, RollParams(h=0.85, k=36000.0, c=5000.0))
WHERE = f"grid point {GP.index} ({GP.label}), v = 34.4 m/s"


def identity(n: int) -> lmi.Scaling:
    return lmi.Scaling(d=np.ones(n), sigma=1.0)


def test_diagonal_lyapunov_has_p_identity_and_the_closed_form_decay():
    # A = diag(-1, -2, -3): P = I satisfies P A + A^T P + 2 alpha P = diag(2 (alpha - a_i)) and has
    # condition number 1, so it is the optimum; the verified decay rate is min a_i = 1 exactly.
    a = np.diag([-1.0, -2.0, -3.0])
    sol = lmi.solve_lyapunov([a], scaling=identity(3), margin=1e-3, decay_rate=0.5, settings=SETTINGS, where=WHERE)
    np.testing.assert_allclose(sol.p, np.eye(3), atol=1e-6)
    assert sol.certificate.condition_number == pytest.approx(1.0, abs=1e-6)
    assert sol.certificate.decay_rate_per_s == pytest.approx(1.0, abs=1e-6)
    assert sol.certificate.max_eig_lyap == pytest.approx(2 * (0.5 - 1.0), abs=1e-6)


@pytest.mark.parametrize("alpha, feasible", [(0.9, True), (0.99, True), (1.01, False), (1.2, False)])
def test_decay_rate_is_feasible_exactly_below_the_slowest_eigenvalue(alpha, feasible):
    # Known: some P > 0 has P A + A^T P + 2 alpha P < 0 iff alpha < -max Re eig(A), here 1, for
    # any A however non-normal (the off-diagonal 10 only raises the condition number).
    a = np.array([[-1.0, 10.0], [0.0, -2.0]])
    if feasible:
        sol = lmi.solve_lyapunov([a], scaling=identity(2), margin=1e-3, decay_rate=alpha, settings=SETTINGS, where=WHERE)
        assert sol.certificate.decay_rate_per_s >= alpha
        assert sol.certificate.max_eig_lyap <= -0.5e-3
    else:
        with pytest.raises(DesignError, match="status 'infeasible'"):
            lmi.solve_lyapunov([a], scaling=identity(2), margin=1e-3, decay_rate=alpha, settings=SETTINGS, where=WHERE)


@pytest.mark.parametrize("alpha, feasible", [(1.9, True), (1.99, True), (2.01, False)])
def test_scalar_synthesis_with_a_gain_bound(alpha, feasible):
    # x' = x + u, u = -k x, |k| <= 3: the closed loop 1 - k decays at most at rate 3 - 1 = 2.
    # For a scalar the sufficient gain bound (X >= nu, |Y| <= g nu) is exact.
    args = dict(scaling=identity(1), margin=1e-3, decay_rate=alpha, max_gain_norm=3.0, settings=SETTINGS, where=WHERE)
    if feasible:
        sol = lmi.solve_synthesis([np.array([[1.0]])], np.array([1.0]), **args)
        k = float(sol.k[0, 0])
        assert abs(k) <= 3.0 * (1 + 1e-6) and sol.gain_norm == pytest.approx(abs(k))
        assert 1.0 - k + alpha < 0
        assert sol.certificate.decay_rate_per_s == pytest.approx(k - 1.0, rel=1e-9)
    else:
        with pytest.raises(DesignError, match="status 'infeasible'"):
            lmi.solve_synthesis([np.array([[1.0]])], np.array([1.0]), **args)


def test_uncontrollable_pair_gives_a_clear_error():
    # The unstable mode x1' = x1 is not reached by b = [0, 1]: (15) is infeasible.
    a = np.array([[1.0, 0.0], [0.0, -1.0]])
    with pytest.raises(DesignError) as exc:
        lmi.solve_synthesis([a], np.array([0.0, 1.0]), scaling=identity(2), margin=1e-3, decay_rate=0.0,
                            max_gain_norm=None, settings=SETTINGS, where=WHERE)
    msg = str(exc.value)
    assert exc.value.stage == "lmi"
    assert "h=0.85 k=36000 c=5000" in msg and "v = 34.4 m/s" in msg
    assert "(15)" in msg and "'infeasible'" in msg and "uncontrollable" in msg


def test_any_status_but_optimal_is_an_error():
    tight = lmi.SolverSettings(tol_gap_abs=1e-8, tol_gap_rel=1e-8, tol_feas=1e-8, max_iter=1, verify_fraction=0.5)
    a = np.array([[-1.0, 10.0], [0.0, -2.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # cvxpy warns that the solution may be inaccurate
        with pytest.raises(DesignError, match="status 'user_limit', need 'optimal'.*max_iter"):
            lmi.solve_lyapunov([a], scaling=identity(2), margin=1e-3, decay_rate=0.5, settings=tight, where=WHERE)


def test_residual_check_catches_a_wrong_p():
    a = np.array([[-1.0, 10.0], [0.0, -2.0]])
    sol = lmi.solve_lyapunov([a], scaling=identity(2), margin=1e-3, decay_rate=0.5, settings=SETTINGS, where=WHERE)
    kw = dict(p_floor=1.0, margin=1e-3, decay_rate=0.5, verify_fraction=0.5, lmi=lmi.LYAPUNOV_LMI, where=WHERE)
    lmi.verify_lyapunov(sol.p, [a], **kw)  # the solved P passes
    # P = I is positive definite but not a Lyapunov matrix of this non-normal A.
    with pytest.raises(DesignError, match=r"numpy check failed for matrix 0: lambda_max"):
        lmi.verify_lyapunov(np.eye(2) * 2.0, [a], **kw)
    # A P for a different matrix (the transpose) fails too.
    with pytest.raises(DesignError, match="numpy check failed"):
        lmi.verify_lyapunov(sol.p, [a.T], **kw)
    # Indefinite, asymmetric and non-finite candidates.
    with pytest.raises(DesignError, match="lambda_min"):
        lmi.verify_lyapunov(np.diag([1.0, -1.0]), [a], **kw)
    with pytest.raises(DesignError, match="not symmetric"):
        lmi.verify_lyapunov(sol.p + np.array([[0.0, 1.0], [0.0, 0.0]]), [a], **kw)
    with pytest.raises(DesignError, match="non-finite"):
        lmi.verify_lyapunov(np.full((2, 2), np.nan), [a], **kw)
    # Scaling P down below the normalisation P >= I (times the verify fraction) fails.
    with pytest.raises(DesignError, match="lambda_min"):
        lmi.verify_lyapunov(sol.p * 0.4, [a], **kw)


def test_common_p_over_several_matrices():
    a1 = np.array([[-1.0, 1.0], [0.0, -2.0]])
    a2 = np.array([[-1.5, 0.5], [0.5, -1.0]])
    sol = lmi.solve_lyapunov([a1, a2], scaling=identity(2), margin=1e-3, decay_rate=0.1, settings=SETTINGS, where=WHERE)
    for a in (a1, a2):
        assert np.linalg.eigvalsh(sol.p @ a + a.T @ sol.p + 0.2 * sol.p)[-1] <= -0.5e-3


def test_balancing_is_exact_powers_of_two():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4, 4)) * np.array([1e-3, 1e5, 1.0, 1e-2])[:, None]
    b = np.array([0.0, 1.0 / 1268.0, 0.0, 0.0])
    sc = lmi.balance(a, b)
    assert np.all(np.log2(sc.d) == np.round(np.log2(sc.d))) and np.log2(sc.sigma) == round(np.log2(sc.sigma))
    assert 1.0 <= np.max(np.abs(sc.b(b))) < 2.0
    p = rng.normal(size=(4, 4))
    p = p @ p.T
    p_b = p * sc.d[:, None] * sc.d[None, :]
    assert np.array_equal(sc.p_from_balanced(p_b), p)  # exact: no rounding in the transform
    # Balancing shrinks the spread of the row and column norms.
    ab = sc.a(a)
    spread = lambda m: np.ptp(np.log10(np.linalg.norm(m, axis=0) * np.linalg.norm(m, axis=1)))
    assert spread(ab) < spread(a)


def test_synthesis_in_balanced_coordinates_matches_unbalanced_certificate():
    # The same problem posed with a non-trivial power-of-two scaling gives a K that stabilises
    # the physical pair with the same verified decay (the decay rate is invariant).
    a = np.array([[0.0, 1.0], [-4.0, 0.5]])
    b = np.array([0.0, 1.0])
    sc = lmi.Scaling(d=np.array([0.25, 4.0]), sigma=2.0)
    sol = lmi.solve_synthesis([a], b, scaling=sc, margin=1e-3, decay_rate=1.0, max_gain_norm=None,
                              settings=SETTINGS, where=WHERE)
    a_cl = a - np.outer(b, sol.k[0])
    assert np.max(np.linalg.eigvals(a_cl).real) < -1.0
    lyap = sol.p @ a_cl + a_cl.T @ sol.p + 2.0 * sol.p
    assert np.linalg.eigvalsh(lyap)[-1] < 0
    np.testing.assert_allclose(sol.p @ sol.x, np.eye(2), atol=1e-9)

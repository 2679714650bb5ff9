"""Every LMI of the sliding-mode design (stage ``solve_lmi``, called by ``slidingmode``): cvxpy with
Clarabel, then re-verified in numpy. This is the only module that imports cvxpy, and it does so
inside the solve functions, so that importing rolldesign stays fast.

The two LMIs of the LMI paper (``shared/seeds/paper-lmi-sliding-mode-bus.txt``):

* (14) with K fixed (after pole placement), in P, over one or many closed-loop matrices A_i:

      P >= I,   P A_i + A_i^T P + 2 alpha P <= -margin I   (every i),   P <= t I,   min t.

* (15), the joint synthesis in X = P^-1 and Y_i = K_i X, over one or many A_i with a common B:

      X >= I,   A_i X + X A_i^T - B Y_i - Y_i^T B^T + 2 alpha X <= -margin I   (every i),
      X <= t I,  min t;   optionally X >= nu I_phys and ||Y_i,phys|| <= g nu (then ||K_i|| <= g).

  X is common, Y_i may differ per matrix: only P enters the sliding-mode law, and over a
  polytope the certificate holds with K(theta) = sum theta_i Y_i X^-1 (the LMI is affine in
  (A_i, Y_i)). This is the least conservative robust form: by Finsler's lemma some Y_i exists iff
  x^T (P A_i + A_i^T P) x < 0 on B^T P x = 0, i.e. iff the sliding motion on the common surface is
  stable for A_i.

Both are homogeneous in P (X), so ``P >= I`` is the strictness margin of ``P > 0`` and fixes the
scale at the same time; ``margin`` is then relative to lambda_min(P) = 1. ``t`` is an upper bound
on the condition number, the objective that picks one P among the feasible (the paper gives none).
alpha >= 0 is a decay rate (alpha = 0 is the paper's bare (14)).

The least condition number is attained on a face of the feasible set, not at one point: solved
alone, P moved by 5e-4 (relative) under 1e-10 perturbations of A. So each LMI is solved twice:
first min t = t*, then, with t <= t* (1 + 1e-6), the least sum of squares of the entries of P (X,
and of the Y_i) in the balanced coordinates: a strictly convex tie-break with a unique minimiser,
which leaves P within 1e-6 under the same perturbations.

Conditioning: poles at -600 give gains K of order 1e8 (N m per rad) with B = [0, 1/Jzz, 0, 0], so
the problems are posed in balanced coordinates ``x = diag(d) x_b``, ``u = sigma u_b`` (``Scaling``),
d and sigma powers of two from LAPACK's balancing: the change of coordinates is then exact in
floating point, and the numpy re-check sees exactly the matrices the solver saw. The margins and
the condition number are measured in those coordinates (they are part of the design's definition
and recorded with it); the decay rate is invariant.

Solver: ``cp.CLARABEL`` named explicitly, with the tolerances of ``sliding_mode.solver``. The status
must be ``optimal``; anything else is a ``DesignError("lmi", ...)`` naming the grid point and speed
(``where``), the LMI and the status. Then every returned matrix is re-checked by
``verify_lyapunov``: eigenvalues of P and of every Lyapunov expression against the margins (at
least ``verify_fraction`` of each), and the result records the verified values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rolldesign.errors import DesignError

LYAPUNOV_LMI = "(14) P A_cl + A_cl^T P + 2 alpha P <= -margin I, P >= I"
SYNTHESIS_LMI = "(15) A X + X A^T - B Y - Y^T B^T + 2 alpha X <= -margin I, X >= I"


@dataclass(frozen=True)
class SolverSettings:
    """Clarabel tolerances and the acceptance fraction of the numpy re-check
    (``spec.sliding_mode.solver``)."""

    tol_gap_abs: float
    tol_gap_rel: float
    tol_feas: float
    max_iter: int
    verify_fraction: float

    @classmethod
    def from_spec(cls, solver) -> "SolverSettings":
        return cls(
            tol_gap_abs=solver.tol_gap_abs,
            tol_gap_rel=solver.tol_gap_rel,
            tol_feas=solver.tol_feas,
            max_iter=solver.max_iter,
            verify_fraction=solver.verify_fraction,
        )


@dataclass(frozen=True)
class Scaling:
    """Diagonal similarity ``x = diag(d) x_b`` and input scale ``u = sigma u_b``.

    In balanced coordinates ``A_b = D^-1 A D``, ``B_b = D^-1 B sigma``, ``K_b = K D / sigma``,
    ``P_b = D P D``, ``X_b = D^-1 X D^-1``. Every entry is a power of two.
    """

    d: np.ndarray  # (n,)
    sigma: float

    def a(self, a: np.ndarray) -> np.ndarray:
        """A_b = D^-1 A D, (n, n)."""
        return a / self.d[:, None] * self.d[None, :]

    def b(self, b: np.ndarray) -> np.ndarray:
        """B_b = D^-1 B sigma, (n,)."""
        return b / self.d * self.sigma

    def p_from_balanced(self, p_b: np.ndarray) -> np.ndarray:
        """P = D^-1 P_b D^-1, (n, n)."""
        return p_b / self.d[:, None] / self.d[None, :]

    def k_from_balanced(self, k_b: np.ndarray) -> np.ndarray:
        """K = sigma K_b D^-1, (n,)."""
        return self.sigma * k_b / self.d


def balance(a: np.ndarray, b: np.ndarray) -> Scaling:
    """The power-of-two scaling that balances ``a`` (LAPACK gebal, no permutation), with sigma
    making the largest entry of ``B_b`` lie in [1, 2).

    Parameters
    ----------
    a : (n, n) ndarray
        The matrix to balance (the reference closed loop A - B K for pole placement, A for (15)).
    b : (n,) ndarray
        The input column.
    """
    from scipy.linalg import matrix_balance  # lazy: scipy.linalg costs 0.2 s to import

    _, (d, _perm) = matrix_balance(np.asarray(a, dtype=float), permute=False, separate=True)
    d = np.asarray(d, dtype=float)
    bmax = float(np.max(np.abs(b / d)))
    if not bmax > 0:
        raise ValueError("input column is zero")
    sigma = float(2.0 ** -np.floor(np.log2(bmax)))
    return Scaling(d=d, sigma=sigma)


@dataclass(frozen=True)
class LyapunovCertificate:
    """What numpy verified about one P (or X) and its Lyapunov expressions, in the coordinates of
    the LMI (balanced, solver scale: lambda_min(P) >= 1).

    Attributes
    ----------
    min_eig_p : float
        lambda_min(P); the LMI asked >= 1.
    max_eig_lyap : float
        max over i of lambda_max(P A_i + A_i^T P + 2 alpha P), 1/s; the LMI asked <= -margin.
    decay_rate_per_s : float
        The largest alpha' with P A_i + A_i^T P + 2 alpha' P <= 0 for every i, i.e.
        min_i -lambda_max(R A_i R^-1 + (R A_i R^-1)^T) / 2 with P = R^T R. Invariant under any
        change of coordinates and scale of P: V = x^T P x decays at least as exp(-2 alpha' t).
    condition_number : float
        lambda_max(P) / lambda_min(P).
    """

    min_eig_p: float
    max_eig_lyap: float
    decay_rate_per_s: float
    condition_number: float


@dataclass(frozen=True)
class LyapunovSolution:
    """P of (14) for fixed closed-loop matrices.

    Attributes
    ----------
    p : (n, n) ndarray
        P in the original (physical) coordinates, at the solver's scale (``P_b >= I``).
    p_balanced : (n, n) ndarray
        P_b = D P D, the matrix the certificate is about.
    certificate : LyapunovCertificate
    """

    p: np.ndarray
    p_balanced: np.ndarray
    certificate: LyapunovCertificate


@dataclass(frozen=True)
class SynthesisSolution:
    """X, Y of (15) and what follows from them.

    Attributes
    ----------
    x, p : (n, n) ndarray
        X and P = X^-1 in physical coordinates (solver scale: ``X_b >= I``).
    k : (m, n) ndarray
        K_i = Y_i X^-1 for each of the m matrices A_i, physical units (input per state unit);
        u = -K_i x.
    gain_norm : float
        max_i ||K_i||_2, verified in numpy against ``max_gain_norm`` when one was given.
    certificate : LyapunovCertificate
        Of X_b with the matrices (A_i - B K_i)_b^T: (15) is (14) for (X, A_cl^T).
    """

    x: np.ndarray
    p: np.ndarray
    k: np.ndarray
    gain_norm: float
    certificate: LyapunovCertificate


def _sym(m: np.ndarray) -> np.ndarray:
    return (m + m.T) / 2.0


def _clarabel_kwargs(settings: SolverSettings) -> dict:
    return {
        "tol_gap_abs": settings.tol_gap_abs,
        "tol_gap_rel": settings.tol_gap_rel,
        "tol_feas": settings.tol_feas,
        "max_iter": settings.max_iter,
    }


# Weight of the strictly convex tie-break ||P_b||_F^2 / n added to the condition-number bound t
# (P_b >= I, so the term is >= 1): small enough to leave t within ~1e-3 of its least value, large
# enough to make the minimiser unique and well determined.
TIEBREAK_WEIGHT = 1e-3


def _solve_objective(t, cons: list, tiebreak, n: int, settings: SolverSettings, *, lmi: str, where: str) -> None:
    """min t + TIEBREAK_WEIGHT tiebreak / n s.t. cons (Clarabel, must be optimal)."""
    import cvxpy as cp

    _solve(cp.Problem(cp.Minimize(t + TIEBREAK_WEIGHT * tiebreak / n), cons), settings, lmi=lmi, where=where)


def _solve(problem, settings: SolverSettings, *, lmi: str, where: str) -> None:
    """Solve with Clarabel; anything but ``optimal`` is a DesignError naming where and which LMI."""
    import cvxpy as cp

    try:
        problem.solve(solver=cp.CLARABEL, **_clarabel_kwargs(settings))
        status = problem.status
    except cp.error.SolverError as exc:  # Clarabel failed outright (numerics, iteration limit)
        status = f"solver_error: {exc}"
    if status != cp.OPTIMAL:
        raise DesignError(
            "lmi",
            f"{where}: LMI {lmi}: Clarabel status {status!r}, need 'optimal'. "
            + _hint(status),
        )


def _hint(status: str) -> str:
    if status.startswith("infeasible"):
        return ("No such P exists: (A, B) may be uncontrollable, or sliding_mode.decay_rate_per_s "
                "(or max_gain_norm) asks too much; lower the decay rate, raise the gain bound, or move the poles.")
    if "inaccurate" in status or status.startswith("solver_error") or status == "user_limit":
        return ("The solver did not converge to the tolerances: raise sliding_mode.solver.max_iter "
                "or loosen sliding_mode.solver.tol_*.")
    return "Check the spec's sliding_mode section."


def verify_lyapunov(
    p: np.ndarray,
    a: Sequence[np.ndarray],
    *,
    p_floor: float,
    margin: float,
    decay_rate: float,
    verify_fraction: float,
    lmi: str,
    where: str,
) -> LyapunovCertificate:
    """Re-check ``P >= p_floor I`` and ``P A_i + A_i^T P + 2 alpha P <= -margin I`` in numpy.

    A constraint passes when its verified margin is at least ``verify_fraction`` of the asked one
    (solvers meet constraints to their feasibility tolerance, not exactly).

    Parameters
    ----------
    p : (n, n) ndarray
        Candidate P (symmetrised before the check; an asymmetry beyond rounding fails).
    a : sequence of (n, n) ndarray
        The matrices A_i of the Lyapunov expressions.
    p_floor, margin, decay_rate : float
        The LMI's normalisation of P, its margin and its alpha.
    verify_fraction : float
        In (0, 1].
    lmi, where : str
        For the error message: which LMI, and the grid point / speed.

    Returns
    -------
    LyapunovCertificate

    Raises
    ------
    DesignError
        ("lmi") if P is not finite or not symmetric, or a verified margin falls short.
    """
    p = np.asarray(p, dtype=float)
    if not np.all(np.isfinite(p)):
        raise DesignError("lmi", f"{where}: LMI {lmi}: the solver returned a non-finite P")
    asym = float(np.max(np.abs(p - p.T)))
    if asym > 1e-9 * float(np.max(np.abs(p))):
        raise DesignError("lmi", f"{where}: LMI {lmi}: P is not symmetric (max |P - P^T| = {asym:.3g})")
    p = _sym(p)
    eig_p = np.linalg.eigvalsh(p)
    min_eig_p = float(eig_p[0])
    if not min_eig_p >= verify_fraction * p_floor:
        raise DesignError(
            "lmi",
            f"{where}: LMI {lmi}: numpy check failed: lambda_min(P) = {min_eig_p:.6g}, "
            f"need >= {verify_fraction:g} x {p_floor:g}",
        )
    max_eig_lyap = -np.inf
    decay = np.inf
    r = np.linalg.cholesky(p).T  # P = R^T R
    for i, ai in enumerate(a):
        ai = np.asarray(ai, dtype=float)
        lyap = _sym(p @ ai + ai.T @ p + 2.0 * decay_rate * p)
        lam = float(np.linalg.eigvalsh(lyap)[-1])
        if not lam <= -verify_fraction * margin:
            raise DesignError(
                "lmi",
                f"{where}: LMI {lmi}: numpy check failed for matrix {i}: lambda_max(P A + A^T P + 2 alpha P) "
                f"= {lam:.6g}, need <= -{verify_fraction:g} x {margin:g}",
            )
        max_eig_lyap = max(max_eig_lyap, lam)
        m = r @ np.linalg.solve(r.T, ai.T).T  # R A R^-1
        decay = min(decay, -float(np.linalg.eigvalsh(_sym(m + m.T))[-1]) / 2.0)
    return LyapunovCertificate(
        min_eig_p=min_eig_p,
        max_eig_lyap=float(max_eig_lyap),
        decay_rate_per_s=float(decay),
        condition_number=float(eig_p[-1] / eig_p[0]),
    )


def solve_lyapunov(
    a_cl: Sequence[np.ndarray],
    *,
    scaling: Scaling,
    margin: float,
    decay_rate: float,
    settings: SolverSettings,
    where: str,
) -> LyapunovSolution:
    """P of LMI (14) common to every closed-loop matrix in ``a_cl``, least condition number.

    Parameters
    ----------
    a_cl : sequence of (n, n) ndarray, 1/s
        Closed-loop matrices A_i - B K_i in physical coordinates (one per grid point and speed,
        or every vertex of a polytope).
    scaling : Scaling
        The balanced coordinates the LMI is posed in.
    margin, decay_rate : float
        ``sliding_mode.lmi_margin`` and ``decay_rate_per_s``.
    settings : SolverSettings
    where : str
        Names the grid point and speed in errors (``GridPoint.label``, ``v = 40 m/s``).

    Returns
    -------
    LyapunovSolution

    Raises
    ------
    DesignError
        ("lmi") unless Clarabel reports ``optimal`` and the numpy check passes.
    """
    import cvxpy as cp

    a_b = [scaling.a(np.asarray(ai, dtype=float)) for ai in a_cl]
    n = a_b[0].shape[0]
    eye = np.eye(n)
    p = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    cons = [p >> eye, p << t * eye]
    for ai in a_b:
        lyap = p @ ai + ai.T @ p + 2.0 * decay_rate * p
        cons.append((lyap + lyap.T) / 2 << -margin * eye)
    _solve_objective(t, cons, cp.sum_squares(p), n, settings, lmi=LYAPUNOV_LMI, where=where)
    p_b = _sym(np.asarray(p.value, dtype=float))
    cert = verify_lyapunov(p_b, a_b, p_floor=1.0, margin=margin, decay_rate=decay_rate,
                           verify_fraction=settings.verify_fraction, lmi=LYAPUNOV_LMI, where=where)
    return LyapunovSolution(p=_sym(scaling.p_from_balanced(p_b)), p_balanced=p_b, certificate=cert)


def solve_synthesis(
    a: Sequence[np.ndarray],
    b: np.ndarray,
    *,
    scaling: Scaling,
    margin: float,
    decay_rate: float,
    max_gain_norm: float | None,
    settings: SolverSettings,
    where: str,
) -> SynthesisSolution:
    """X common to every A_i, Y_i per A_i, of LMI (15); least condition number of X.

    With ``max_gain_norm = g`` the LMI adds, in physical coordinates, ``X >= nu I`` and
    ``[[g nu, Y_i], [Y_i^T, g nu I]] >= 0`` (nu >= 0 a variable): then ||Y_i|| <= g nu and
    ||K_i|| = ||Y_i X^-1|| <= ||Y_i|| / lambda_min(X) <= g, a sufficient condition (the norm form of
    the input bound of Boyd et al., LMIs in System and Control Theory, sec. 7.2.3).

    Parameters
    ----------
    a : sequence of m (n, n) ndarray, 1/s
        Open-loop matrices (physical).
    b : (n,) ndarray
        The input column (physical), common to every A_i.
    scaling, margin, decay_rate, settings, where
        As in ``solve_lyapunov``.
    max_gain_norm : float or None
        Bound on every ||K_i||_2 in physical units, or None.

    Returns
    -------
    SynthesisSolution

    Raises
    ------
    DesignError
        ("lmi") unless Clarabel reports ``optimal`` and the numpy checks pass (the Lyapunov
        margins, and ||K_i|| <= max_gain_norm up to the solver's relative feasibility tolerance).
    """
    import cvxpy as cp

    a_b = [scaling.a(np.asarray(ai, dtype=float)) for ai in a]
    b_b = scaling.b(np.asarray(b, dtype=float)).reshape(-1, 1)
    n, m = a_b[0].shape[0], len(a_b)
    eye = np.eye(n)
    x = cp.Variable((n, n), symmetric=True)
    ys = [cp.Variable((1, n)) for _ in range(m)]
    t = cp.Variable()
    cons = [x >> eye, x << t * eye]
    for ai, y in zip(a_b, ys):
        lyap = ai @ x + x @ ai.T - b_b @ y - y.T @ b_b.T + 2.0 * decay_rate * x
        cons.append((lyap + lyap.T) / 2 << -margin * eye)
    if max_gain_norm is not None:
        # Physical X = D X_b D >= nu I  <=>  X_b >= nu D^-2;  Y = sigma Y_b D (a row).
        nu = cp.Variable(nonneg=True)
        cons.append(x >> nu * np.diag(scaling.d ** -2.0))
        for y in ys:
            y_phys = scaling.sigma * y @ np.diag(scaling.d)
            block = cp.bmat([[cp.reshape(max_gain_norm * nu, (1, 1), order="C"), y_phys],
                             [y_phys.T, max_gain_norm * nu * eye]])
            cons.append((block + block.T) / 2 >> 0)
    # The tie-break makes X (hence P, all the law uses) unique; the Y_i, only multipliers, may not be.
    _solve_objective(t, cons, cp.sum_squares(x), n, settings, lmi=SYNTHESIS_LMI, where=where)

    x_b = _sym(np.asarray(x.value, dtype=float))
    k_b = np.stack([np.linalg.solve(x_b, np.asarray(y.value, dtype=float).reshape(n)) for y in ys])  # Y_i X_b^-1
    # (15) with Y = K X is (14) for (X, A_cl^T): A_cl X + X A_cl^T = X A_cl^T + (A_cl^T)^T X.
    a_cl_t = [(ai - b_b @ ki.reshape(1, n)).T for ai, ki in zip(a_b, k_b)]
    cert = verify_lyapunov(x_b, a_cl_t, p_floor=1.0, margin=margin, decay_rate=decay_rate,
                           verify_fraction=settings.verify_fraction, lmi=SYNTHESIS_LMI, where=where)
    k = np.stack([scaling.k_from_balanced(ki) for ki in k_b])
    gain_norm = float(max(np.linalg.norm(ki) for ki in k))
    # The bound holds to the solver's feasibility tolerance, not exactly.
    if max_gain_norm is not None and not gain_norm <= max_gain_norm * (1.0 + 1e3 * settings.tol_feas):
        raise DesignError("lmi", f"{where}: LMI {SYNTHESIS_LMI}: numpy check failed: ||K|| = {gain_norm:.6g} "
                                 f"exceeds max_gain_norm = {max_gain_norm:g}")
    x_phys = _sym(x_b * scaling.d[:, None] * scaling.d[None, :])  # X = D X_b D, exact
    return SynthesisSolution(x=x_phys, p=_sym(np.linalg.inv(x_phys)), k=k, gain_norm=gain_norm, certificate=cert)

"""Sliding-mode design of the LMI paper (stage ``design_sliding``, after the models and the grid):
K and P per grid point and design speed (gain-scheduled), one P common to every grid point and the
whole speed range (robust), the firmware's interpolation rule, the controller callback for
``closedloop.simulate`` and the paper's step test.

Paper: ``shared/seeds/paper-lmi-sliding-mode-bus.txt`` (OCR; equations reconstructed, see
docs/sliding_mode.md). Model: ``models.single_track`` (MMST eq. (3); the LMI paper's (1)-(4) are
the same equations in other notation, tests/test_slidingmode.py), state
``x = [beta, psi_dot, phi_dot, phi]``. The law, for the input column B of ``sliding_mode.input``
(yaw moment M: ``B_M = [0, 1/Jzz, 0, 0]``; brake force u: ``B_u = -(T/2) B_M``):

    s    = B^T P x                                            (sliding surface)
    u_eq = -(B^T P B)^-1 B^T P A x                            (9)
    u_n  = -(B^T P B)^-1 (||B^T P|| f_bar + eps0) sat(s / Delta)   (switching, sign -> sat)
    u    = u_eq + u_n = eq_row . x - switching_gain sat(s_row . x / Delta)

with P > 0 and P (A - B K) + (A - B K)^T P < 0 (14) for a K that makes A - B K Hurwitz; with
X = P^-1, Y = K X this is A X + X A^T - B Y - Y^T B^T < 0 (15). On s = 0 (x^T P B = 0)
V = x^T P x has V' = x^T (P (A - B K) + (A - B K)^T P) x < 0 for any K: K is only the
multiplier that certifies P (Finsler's lemma); the law itself uses P and A alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rolldesign.design import lmi
from rolldesign.sim.closedloop import ClosedLoopResult, Controller, rms, simulate, uncontrolled
from rolldesign.errors import DesignError, Problem, SpecError
from rolldesign.spec.grid import GridPoint, grid_points, worst_case_index
from rolldesign.model.vehicle import RollParams, SingleTrack, VehicleParams, single_track, yaw_moment_input
from rolldesign.spec.schema import Spec

# Table 1 of the LMI paper: RMS over the 0..3 s step test (144 km/h, 40 deg steering-wheel step at 1 s).
TABLE1_ROWS = ("roll angle (rad)", "roll rate (rad/s)", "LTR", "yaw rate (rad/s)", "sideslip (rad)")
TABLE1_NO_CONTROL = (0.0982, 0.1384, 0.3694, 0.0689, 0.0750)
TABLE1_SLIDING = (0.0909, 0.1103, 0.3419, 0.0773, 0.0674)

INPUT_UNITS = {"yaw_moment": "N m", "brake_force": "N"}

# Relative accuracy demanded of the placed poles: an exact placement in double precision is far
# better (1e-12); a miss beyond this means the pair is (nearly) uncontrollable.
_PLACEMENT_RTOL = 1e-6
# Poles this close (relative to their size) count as one repeated pole when a placement misses.
_REPEAT_RTOL = 1e-3


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SlidingModePoint:
    """The sliding-mode constants of one model (grid point, design speed).

    Units: "in" is the input's unit (``SlidingModeDesign.input_unit``: N m for the yaw moment,
    N for the brake force); states are [rad, rad/s, rad/s, rad].

    Attributes
    ----------
    grid_index : int
        Index into the grid (``GridPoint.index``).
    speed_mps : float
        The design speed, m/s.
    k : (4,) ndarray, in per state unit
        The gain of A - B K (u = -K x): placed, or from (15). Not used by the law; it is the
        multiplier that certifies P, emitted for inspection.
    p : (4, 4) ndarray
        P, normalised by ``surface_normalization`` (||B^T P|| = 1 or B^T P B = 1).
    s_row : (4,) ndarray
        S = B^T P: the surface is s = S . x (units of s: ``SlidingModeDesign.surface_unit``).
    eq_row : (4,) ndarray, in per state unit
        -(B^T P B)^-1 B^T P A, so that u_eq = eq_row . x (9).
    switching_gain : float, in
        (B^T P B)^-1 (||B^T P|| f_bar + eps0): u_n = -switching_gain sat(s / Delta).
    min_eig_p : float
        lambda_min of ``p`` (physical coordinates, normalised scale); > 0.
    max_eig_lyap : float
        lambda_max of P (A - B K) + (A - B K)^T P with this point's K (14), physical
        coordinates, normalised scale; < 0.
    sliding_poles : (3, 2) ndarray, 1/s
        [re, im] of the reduced dynamics on s = 0 (x' = (I - B (S B)^-1 S) A x restricted to
        S x = 0), sorted by real part then imaginary part.
    reaching_ratio : float
        |S . B_delta(v)| delta_max / (||S|| f_bar + eps0), delta_max the road-wheel angle at
        ``limits.max_steering_wheel_angle_deg``. The steering is not in the paper's disturbance
        f, and u_eq does not cancel it: s' = S B_delta delta - (S B) switching_gain sat(s/Delta).
        Below 1, s settles inside the boundary layer under any steady steer up to the limit; at
        or above 1 it leaves the layer and the state drifts off the surface (raise ``f_bar``).
    certificate : lmi.LyapunovCertificate
        The numpy check in the LMI's (balanced) coordinates at the solver's scale: margins,
        verified decay rate, condition number.
    """

    grid_index: int
    speed_mps: float
    k: np.ndarray
    p: np.ndarray
    s_row: np.ndarray
    eq_row: np.ndarray
    switching_gain: float
    min_eig_p: float
    max_eig_lyap: float
    sliding_poles: np.ndarray
    reaching_ratio: float
    certificate: lmi.LyapunovCertificate


@dataclass(frozen=True)
class SlidingModeTable:
    """One table of sliding-mode constants on the grid x design speeds.

    Attributes
    ----------
    kind : str
        ``"scheduled"``: one P per (grid point, speed). ``"robust"``: one P (hence one S and one
        switching gain) for all of them; ``eq_row`` still depends on the model (9).
    n_speeds : int
        Number of design speeds.
    points : tuple of SlidingModePoint
        ``points[grid_index * n_speeds + speed_index]`` (grid order, speed fastest).
    certificate : lmi.LyapunovCertificate or None
        Robust only: the common P checked over every vertex of the polytope.
    vertex_grid_index : (n_vertices,) ndarray of int
        Robust only (empty otherwise): the grid point of each vertex.
    vertex_inverse_speed : (n_vertices, 2) ndarray
        Robust only: (w, w2) of each vertex, A = A0 + A1 w + A2 w2; (1/v, 1/v^2) at a design
        speed, ((w_j + w_j+1)/2, w_j w_j+1) at the tangent vertex between two (docs/sliding_mode.md).
    """

    kind: str
    n_speeds: int
    points: tuple[SlidingModePoint, ...]
    certificate: lmi.LyapunovCertificate | None
    vertex_grid_index: np.ndarray
    vertex_inverse_speed: np.ndarray

    def point(self, grid_index: int, speed_index: int) -> SlidingModePoint:
        return self.points[grid_index * self.n_speeds + speed_index]


@dataclass(frozen=True)
class SlidingModeDesign:
    """The sliding-mode design of a spec: the scheduled table, the robust one, and what both mean.

    Attributes
    ----------
    input : str
        ``"yaw_moment"`` or ``"brake_force"`` (``sliding_mode.input``).
    input_unit : str
        ``"N m"`` or ``"N"``.
    b : (4,) ndarray
        The input column the law is written for.
    brake_force_per_input : float
        Brake force u (N) per unit of the input: -2 / T for the yaw moment (M = -(T/2) u), 1 for
        the brake force.
    surface_normalization : str
        ``"unit_surface"`` (||S|| = 1) or ``"unit_btpb"`` (S B = 1).
    surface_unit : str
        The unit of s (and of ``boundary_layer``): "state norm" for unit_surface, "in s" for
        unit_btpb.
    gain_method : str
        ``"pole_placement"`` or ``"lmi"``.
    speeds_mps : (n_speeds,) ndarray, m/s
        Design speeds, increasing.
    speed_interpolation : str
        Firmware rule between speeds (``surface_at``): ``"linear_in_inverse_speed"`` or
        ``"linear_in_speed"``, clamped at the ends.
    f_bar, eps0, boundary_layer, decay_rate_per_s, lmi_margin : float
        From the spec; ``boundary_layer`` is Delta in the unit of s.
    scaling : lmi.Scaling
        The balanced coordinates of every LMI (x = diag(d) x_b, u = sigma u_b).
    scheduled : SlidingModeTable
    robust : SlidingModeTable or None
        None when ``sliding_mode.robust`` is false.
    """

    input: str
    input_unit: str
    b: np.ndarray
    brake_force_per_input: float
    surface_normalization: str
    surface_unit: str
    gain_method: str
    speeds_mps: np.ndarray
    speed_interpolation: str
    f_bar: float
    eps0: float
    boundary_layer: float
    decay_rate_per_s: float
    lmi_margin: float
    scaling: lmi.Scaling
    scheduled: SlidingModeTable
    robust: SlidingModeTable | None


@dataclass(frozen=True)
class SurfaceConstants:
    """What the firmware uses at one speed: s = s_row . x, u = eq_row . x - switching_gain sat(s / Delta)."""

    s_row: np.ndarray  # (4,)
    eq_row: np.ndarray  # (4,), in per state unit
    switching_gain: float  # in


# --------------------------------------------------------------------------- model pieces
def design_speeds(spec: Spec) -> tuple[float, ...]:
    """Design speeds (m/s, increasing, unique): ``sliding_mode.speeds_mps``, else
    ``design.speeds_mps``, else ``(limits.max_speed_mps,)``."""
    speeds = spec.sliding_mode.speeds_mps
    if not speeds:
        speeds = spec.design.speeds_mps if spec.design is not None else (spec.limits.max_speed_mps,)
    return tuple(sorted(set(float(v) for v in speeds)))


def input_column(veh: VehicleParams, which: str) -> tuple[np.ndarray, float]:
    """The input column B (4,) of ``sliding_mode.input`` and the brake force per input unit.

    The LMI paper's input is a yaw moment M (N m), ``B_M = [0, 1/Jzz, 0, 0]`` (its eq. (4));
    differential braking u (N) gives M = -(T/2) u, so ``B_u = -(T/2) B_M`` and u = -2 M / T.
    """
    b_m = yaw_moment_input(veh)
    if which == "yaw_moment":
        return b_m, -2.0 / veh.t
    if which == "brake_force":
        return -(veh.t / 2.0) * b_m, 1.0
    raise ValueError(f"unknown input {which!r}")


def inverse_speed_terms(veh: VehicleParams, p: RollParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A(v) = A0 + A1 / v + A2 / v^2 (each (4, 4), 1/s): the structure of ``models.single_track``
    (eq. (3): entries in 1, 1/v and 1/v^2), recovered exactly from three speeds and checked at a
    fourth, so that the polytope's vertices (which are not speeds) use the same model."""
    ws = (1.0, 0.5, 0.25)  # w = 1/v; powers of two keep the solve well conditioned
    vander = np.array([[1.0, w, w * w] for w in ws])
    stack = np.stack([single_track(veh, p, 1.0 / w).a for w in ws])  # (3, 4, 4)
    coef = np.linalg.solve(vander, stack.reshape(3, -1)).reshape(3, 4, 4)
    a0, a1, a2 = coef
    w = 1.0 / 3.0
    ref = single_track(veh, p, 3.0).a
    if not np.allclose(a0 + a1 * w + a2 * w * w, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref))):
        raise RuntimeError("models.single_track is no longer affine in 1/v and 1/v^2; update slidingmode")
    return a0, a1, a2


def speed_vertices(speeds: tuple[float, ...]) -> np.ndarray:
    """Vertices (w, w2) of a polytope containing {(1/v, 1/v^2) : v in [min, max] of ``speeds``}.

    A(v) is affine in (w, w2) = (1/v, 1/v^2), and (w, w^2) runs along a parabola. Between two
    consecutive design speeds (w_j > w_j+1) the arc lies below its chord and above the tangents
    at both ends (the parabola is convex), i.e. inside the triangle with the vertices
    (w_j, w_j^2), (w_j+1, w_j+1^2) and the tangents' intersection ((w_j + w_j+1)/2, w_j w_j+1).
    The union of these triangles covers the arc. Every design speed is a vertex.

    Returns
    -------
    (2 n - 1, 2) ndarray
        The n design speeds first (increasing speed), then the n - 1 tangent vertices.
    """
    w = np.array([1.0 / v for v in speeds])
    real = np.stack([w, w * w], axis=1)
    tangent = np.array([[(w[j] + w[j + 1]) / 2.0, w[j] * w[j + 1]] for j in range(len(w) - 1)]).reshape(-1, 2)
    return np.concatenate([real, tangent])


def place_poles(a: np.ndarray, b: np.ndarray, poles: tuple[complex, ...], *, where: str) -> np.ndarray:
    """K (4,) with eig(A - B K) = ``poles`` (single input), by Ackermann's formula in balanced
    coordinates: K_b = e_n^T C_b^-1 phi(A_b), C_b = [B_b, A_b B_b, ...], phi the desired
    characteristic polynomial; K = sigma K_b D^-1. The poles are then checked in numpy.

    Parameters
    ----------
    a : (n, n) ndarray, 1/s
    b : (n,) ndarray
    poles : n complex, closed under conjugation, 1/s
    where : str
        Grid point and speed, for the error.

    Raises
    ------
    DesignError
        ("sliding_mode") if (A, B) is (numerically) uncontrollable or the placed poles miss (the
        message says whether a repeated pole is the cause: with one input, poles must be distinct).
    """
    n = a.shape[0]
    sc = lmi.balance(a, b)
    a_b, b_b = sc.a(a), sc.b(b)
    ctrb = np.empty((n, n))
    col = b_b.copy()
    for j in range(n):
        ctrb[:, j] = col
        col = a_b @ col
    sv = np.linalg.svd(ctrb / np.linalg.norm(ctrb, axis=0), compute_uv=False)
    if not sv[-1] > 1e-10 * sv[0]:
        raise DesignError("sliding_mode", f"{where}: (A, B) is not controllable (controllability matrix "
                                          f"singular values {sv[0]:.3g} .. {sv[-1]:.3g}): no K places the poles; "
                                          "check the vehicle parameters")
    coeffs = np.real(np.poly(np.array(poles)))  # phi(s) = s^n + c1 s^(n-1) + ... + cn
    phi = np.zeros((n, n))
    for c in coeffs:  # Horner: phi(A) = (...((A + c1) A + c2) A ...) + cn
        phi = phi @ a_b + c * np.eye(n)
    e_n = np.zeros(n)
    e_n[-1] = 1.0
    k_b = np.linalg.solve(ctrb.T, e_n) @ phi
    got = np.linalg.eigvals(a_b - np.outer(b_b, k_b))
    scale = max(abs(p) for p in poles)
    for p in poles:
        miss = float(np.min(np.abs(got - p)))
        if not miss <= _PLACEMENT_RTOL * scale:
            missed = f"{where}: pole placement missed pole {p:.6g} by {miss:.3g} (placed: {np.round(got, 3)})"
            times = sum(1 for q in poles if abs(q - p) <= _REPEAT_RTOL * abs(p))
            if times > 1:
                # (A, B) passed the controllability test above: the cause is the repetition.
                raise DesignError("sliding_mode", f"{missed}: the pole is requested {times} times, and with a single "
                                                  f"input A - B K then has one Jordan block for it, whose eigenvalues "
                                                  f"move under rounding by about eps^(1/{times}) of their size, so no "
                                                  f"gain places them reliably. Poles must be distinct for pole placement "
                                                  f"with one input: spread them in sliding_mode.poles, e.g. "
                                                  f"{_spread_poles(poles)}")
            raise DesignError("sliding_mode", f"{missed}; (A, B) is nearly uncontrollable")
    return sc.k_from_balanced(k_b)


def _spread_poles(poles: tuple[complex, ...]) -> str:
    """``poles`` with repeated ones moved apart, as a ``sliding_mode.poles`` value: the k-th copy
    of a pole goes k x max(1, 5 % of its size) further left (conjugates move together, so the set
    stays closed under conjugation). Copies are counted as ``place_poles`` counts them."""
    out = []
    for i, p in enumerate(poles):
        k = sum(1 for q in poles[:i] if abs(q - p) <= _REPEAT_RTOL * abs(p))
        step = max(1.0, float(np.round(0.05 * abs(p.real))))
        out.append(f"[{p.real - k * step:g}, {p.imag:g}]")
    return "[" + ", ".join(out) + "]"


def sliding_poles(s_row: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Poles of the sliding motion on S x = 0, (n - 1, 2) [re, im], sorted.

    On the surface, u = u_eq keeps S x' = 0, so x' = Pi A x with Pi = I - B (S B)^-1 S; Pi A
    maps into ker S, and its restriction N^T Pi A N (N an orthonormal basis of ker S) has the
    n - 1 poles of the sliding motion (the n-th eigenvalue of Pi A is 0, along B).
    """
    n = a.shape[0]
    pi = np.eye(n) - np.outer(b, s_row) / float(s_row @ b)
    _, _, vt = np.linalg.svd(s_row.reshape(1, n))
    basis = vt[1:].T  # (n, n-1), orthonormal, spans ker S
    ev = np.linalg.eigvals(basis.T @ pi @ a @ basis)
    ev = sorted(ev, key=lambda z: (round(z.real, 9), round(z.imag, 9)))
    return np.array([[z.real, z.imag] for z in ev])


# --------------------------------------------------------------------------- design
def _check_spec(spec: Spec) -> None:
    sm = spec.sliding_mode
    if sm.gain_method == "pole_placement":
        poles = [complex(re, im) for re, im in sm.poles]
        for p in poles:
            if p.imag != 0 and sum(1 for q in poles if q == p.conjugate()) != sum(1 for q in poles if q == p):
                raise SpecError((Problem(f"complex poles must come in conjugate pairs: {p.real:g}{p.imag:+g}i "
                                         "has no conjugate", path="sliding_mode.poles"),))
        slowest = min(-p.real for p in poles)
        if not sm.decay_rate_per_s < slowest:
            raise SpecError((Problem(
                f"must be below the slowest placed pole's decay {slowest:g} 1/s (A - B K cannot decay "
                f"faster than its poles), got {sm.decay_rate_per_s:g}", path="sliding_mode.decay_rate_per_s"),))


def _normalise(p: np.ndarray, b: np.ndarray, how: str) -> np.ndarray:
    """Scale P (> 0) so that ||B^T P|| = 1 or B^T P B = 1: every inequality keeps its sign."""
    if how == "unit_surface":
        return p / float(np.linalg.norm(b @ p))
    if how == "unit_btpb":
        return p / float(b @ p @ b)
    raise ValueError(f"unknown surface normalization {how!r}")


def _point(
    gp: GridPoint, model: SingleTrack, b: np.ndarray, k: np.ndarray, p_solver: np.ndarray,
    cert: lmi.LyapunovCertificate, *, spec: Spec,
) -> SlidingModePoint:
    sm = spec.sliding_mode
    a = model.a
    # Ship what is verified: every constant is rounded to the header's scalar type first, and the
    # figures below (eigenvalues of P and of the Lyapunov matrix, sliding poles, reaching ratio)
    # are computed from the rounded values, the ones firmware runs. (The solver's own check in
    # balanced coordinates, `cert`, stays on the solver's P.)
    rd = _shipped(spec.output.c_scalar)
    p = rd(_normalise(p_solver, b, sm.surface_normalization))
    k = rd(np.asarray(k, dtype=float))
    s_row = rd(b @ p)
    sb = float(s_row @ b)
    eq_row = rd(-(s_row @ a) / sb)
    budget = float(np.linalg.norm(s_row)) * sm.f_bar + sm.eps0  # units of s per second
    switching_gain = float(rd(np.array([budget / sb]))[0])
    delta_max = math.radians(spec.limits.max_steering_wheel_angle_deg) / spec.vehicle.steering_ratio
    a_cl = a - np.outer(b, k)
    lyap = p @ a_cl + a_cl.T @ p
    min_eig_p = float(np.linalg.eigvalsh(p)[0])
    max_eig_lyap = float(np.linalg.eigvalsh((lyap + lyap.T) / 2.0)[-1])
    if not (min_eig_p > 0.0 and max_eig_lyap < 0.0):
        raise DesignError("lmi", f"grid point {gp.index} ({gp.label}), v = {float(model.v):g} m/s: P and K rounded "
                                 f"to {spec.output.c_scalar} no longer certify the loop (lambda_min(P) = "
                                 f"{min_eig_p:.3g}, lambda_max of the Lyapunov matrix = {max_eig_lyap:.3g}); "
                                 "raise sliding_mode.lmi_margin or set output.c_scalar: double")
    return SlidingModePoint(
        grid_index=gp.index,
        speed_mps=float(model.v),
        k=k,
        p=p,
        s_row=s_row,
        eq_row=eq_row,
        switching_gain=switching_gain,
        min_eig_p=min_eig_p,
        max_eig_lyap=max_eig_lyap,
        sliding_poles=sliding_poles(s_row, a, b),
        reaching_ratio=abs(float(s_row @ model.b_delta)) * delta_max / budget,
        certificate=cert,
    )


def _shipped(scalar: str):
    """Rounding to the header's scalar type: float32 round trip for ``float`` tables."""
    if scalar == "float":
        return lambda x: np.asarray(x, dtype=np.float32).astype(np.float64)
    return lambda x: np.asarray(x, dtype=np.float64)


@dataclass(frozen=True)
class _Solved:
    ks: list  # K (4,) per matrix
    p: np.ndarray  # physical, solver scale
    x: np.ndarray | None  # X = P^-1 of (15), None after (14)
    certificate: lmi.LyapunovCertificate


def _certify(sol: _Solved, a_cl: np.ndarray, scaling: lmi.Scaling, spec: Spec, settings: lmi.SolverSettings,
             where: str) -> lmi.LyapunovCertificate:
    """Re-check a solved P at one more closed-loop matrix, in the form its LMI was posed in."""
    sm = spec.sliding_mode
    kw = dict(p_floor=1.0, margin=sm.lmi_margin, decay_rate=sm.decay_rate_per_s,
              verify_fraction=settings.verify_fraction, where=where)
    a_b = scaling.a(a_cl)
    if sol.x is None:
        p_b = sol.p * scaling.d[:, None] * scaling.d[None, :]  # P_b = D P D, exact
        return lmi.verify_lyapunov(p_b, [a_b], lmi=lmi.LYAPUNOV_LMI, **kw)
    x_b = sol.x / scaling.d[:, None] / scaling.d[None, :]  # X_b = D^-1 X D^-1, exact
    return lmi.verify_lyapunov(x_b, [a_b.T], lmi=lmi.SYNTHESIS_LMI, **kw)


def _where(gp: GridPoint, v: float) -> str:
    return f"grid point {gp.index} ({gp.label}), v = {v:g} m/s"


def design_sliding_mode(spec: Spec, veh: VehicleParams, points: tuple[GridPoint, ...] | None = None) -> SlidingModeDesign:
    """The sliding-mode design of ``spec``: scheduled (per grid point and design speed) and,
    with ``sliding_mode.robust``, one P common to the whole grid and speed range.

    Parameters
    ----------
    spec : Spec
    veh : VehicleParams
    points : tuple of GridPoint, optional
        ``grid.grid_points(spec)`` (computed when omitted).

    Returns
    -------
    SlidingModeDesign

    Raises
    ------
    SpecError
        Poles not in conjugate pairs, or a decay rate no placement can reach.
    DesignError
        ("lmi") an LMI not solved to ``optimal`` or failing the numpy check; ("sliding_mode") an
        uncontrollable pair. The message names the grid point and speed.
    """
    _check_spec(spec)
    sm = spec.sliding_mode
    points = grid_points(spec) if points is None else points
    speeds = design_speeds(spec)
    b, brake_per_input = input_column(veh, sm.input)
    settings = lmi.SolverSettings.from_spec(sm.solver)
    poles = tuple(complex(re, im) for re, im in sm.poles)
    terms = [inverse_speed_terms(veh, gp.params) for gp in points]

    def a_at(i: int, w: float, w2: float) -> np.ndarray:
        a0, a1, a2 = terms[i]
        return a0 + a1 * w + a2 * w2

    # One scaling for every LMI, from the reference model (worst-case grid point, highest design
    # speed): the condition-number objective is measured in these coordinates, so the P's of
    # neighbouring speeds and grid points are comparable and vary smoothly (a per-point balancing
    # would jump by powers of two).
    ref = points[worst_case_index(spec)]
    a_ref = single_track(veh, ref.params, speeds[-1]).a
    if sm.gain_method == "pole_placement":
        k_ref = place_poles(a_ref, b, poles, where=_where(ref, speeds[-1]))
        scaling = lmi.balance(a_ref - np.outer(b, k_ref), b)
    else:
        scaling = lmi.balance(a_ref, b)

    common = dict(scaling=scaling, margin=sm.lmi_margin, decay_rate=sm.decay_rate_per_s, settings=settings)

    def synthesize(a_list: list[np.ndarray], where: str) -> _Solved:
        """K per matrix: placed, then P from (14); or K_i = Y_i X^-1 and P = X^-1 from (15)."""
        if sm.gain_method == "pole_placement":
            ks = [place_poles(a, b, poles, where=where) for a in a_list]
            sol = lmi.solve_lyapunov([a - np.outer(b, k) for a, k in zip(a_list, ks)], where=where, **common)
            return _Solved(ks=ks, p=sol.p, x=None, certificate=sol.certificate)
        syn = lmi.solve_synthesis(a_list, b, max_gain_norm=sm.max_gain_norm, where=where, **common)
        return _Solved(ks=list(syn.k), p=syn.p, x=syn.x, certificate=syn.certificate)

    sched: list[SlidingModePoint] = []
    for gp in points:
        for v in speeds:
            model = single_track(veh, gp.params, v)
            sol = synthesize([model.a], _where(gp, v))
            sched.append(_point(gp, model, b, sol.ks[0], sol.p, sol.certificate, spec=spec))
    scheduled = SlidingModeTable("scheduled", len(speeds), tuple(sched), None,
                                 np.zeros(0, dtype=int), np.zeros((0, 2)))

    robust = None
    if sm.robust:
        verts = speed_vertices(speeds)
        v_idx = np.repeat(np.arange(len(points)), len(verts))
        v_w = np.tile(verts, (len(points), 1))
        a_list = [a_at(int(i), float(w), float(w2)) for i, (w, w2) in zip(v_idx, v_w)]
        where = (f"robust design: one P for {len(points)} grid point(s) x speeds {speeds[0]:g}..{speeds[-1]:g} m/s "
                 f"({len(a_list)} vertices; set sliding_mode.robust: false, narrow speeds_mps, or use "
                 "gain_method: lmi, whose K may differ per vertex)")
        sol = synthesize(a_list, where)
        rob = []
        for gi, gp in enumerate(points):
            for si, v in enumerate(speeds):
                j = gi * len(verts) + si  # each grid point's design speeds are its first vertices
                model = single_track(veh, gp.params, v)
                cert = _certify(sol, model.a - np.outer(b, sol.ks[j]), scaling, spec, settings,
                                _where(gp, v) + " (robust P)")
                rob.append(_point(gp, model, b, sol.ks[j], sol.p, cert, spec=spec))
        robust = SlidingModeTable("robust", len(speeds), tuple(rob), sol.certificate, v_idx, v_w)

    surface_unit = "state norm" if sm.surface_normalization == "unit_surface" else f"{INPUT_UNITS[sm.input]} s"
    return SlidingModeDesign(
        input=sm.input,
        input_unit=INPUT_UNITS[sm.input],
        b=b,
        brake_force_per_input=brake_per_input,
        surface_normalization=sm.surface_normalization,
        surface_unit=surface_unit,
        gain_method=sm.gain_method,
        speeds_mps=np.array(speeds),
        speed_interpolation=sm.speed_interpolation,
        f_bar=sm.f_bar,
        eps0=sm.eps0,
        boundary_layer=sm.boundary_layer,
        decay_rate_per_s=sm.decay_rate_per_s,
        lmi_margin=sm.lmi_margin,
        scaling=scaling,
        scheduled=scheduled,
        robust=robust,
    )


# --------------------------------------------------------------------------- firmware rule
def surface_at(design: SlidingModeDesign, table: SlidingModeTable, grid_index: int, speed_mps: float) -> SurfaceConstants:
    """The constants the firmware uses at ``speed_mps`` for the estimator's selected model.

    Between grid points: none (the estimator's selected model, i.e. nearest). Between design
    speeds v_j <= v <= v_j+1: s_row, eq_row and switching_gain are each interpolated linearly in
    1/v (``linear_in_inverse_speed``, the default: A(v) is affine in 1/v and 1/v^2, and this rule
    is several times more accurate than linear in v, docs/sliding_mode.md) or in v; outside the
    design speeds the end values are held (clamped).

    Parameters
    ----------
    design, table : SlidingModeDesign, SlidingModeTable
    grid_index : int
    speed_mps : float, m/s (> 0)

    Returns
    -------
    SurfaceConstants
    """
    vs = design.speeds_mps
    first = grid_index * table.n_speeds
    pts = table.points[first:first + table.n_speeds]
    if len(vs) == 1 or speed_mps <= vs[0]:
        lo = hi = 0
        theta = 0.0
    elif speed_mps >= vs[-1]:
        lo = hi = len(vs) - 1
        theta = 0.0
    else:
        hi = int(np.searchsorted(vs, speed_mps, side="right"))
        lo = hi - 1
        if design.speed_interpolation == "linear_in_inverse_speed":
            theta = (1.0 / speed_mps - 1.0 / vs[lo]) / (1.0 / vs[hi] - 1.0 / vs[lo])
        else:
            theta = (speed_mps - vs[lo]) / (vs[hi] - vs[lo])
    a, b = pts[lo], pts[hi]
    return SurfaceConstants(
        s_row=(1.0 - theta) * a.s_row + theta * b.s_row,
        eq_row=(1.0 - theta) * a.eq_row + theta * b.eq_row,
        switching_gain=float((1.0 - theta) * a.switching_gain + theta * b.switching_gain),
    )


def sliding_mode_command(design: SlidingModeDesign, c: SurfaceConstants, x: np.ndarray) -> float:
    """u = eq_row . x - switching_gain sat(s_row . x / Delta), in the input's unit (9)."""
    s = float(c.s_row @ x)
    return float(c.eq_row @ x) - c.switching_gain * min(max(s / design.boundary_layer, -1.0), 1.0)


def sliding_mode_controller(design: SlidingModeDesign, table: SlidingModeTable, grid_index: int) -> Controller:
    """A ``closedloop.Controller``: the sliding-mode law of ``table`` at ``grid_index`` (the
    estimator's selected model), scheduled on the measured speed by ``surface_at``, returning the
    brake force u = ``brake_force_per_input`` x command (u = -2 M / T for the yaw moment)."""

    def control(t: float, x: np.ndarray, v: float, a_y: float) -> float:
        c = surface_at(design, table, grid_index, v)
        return design.brake_force_per_input * sliding_mode_command(design, c, x)

    return control


# --------------------------------------------------------------------------- the paper's test
@dataclass(frozen=True)
class StepRun:
    """One run of the step test and its Table 1 statistics.

    Attributes
    ----------
    result : closedloop.ClosedLoopResult
    rms : (5,) ndarray
        RMS over the whole run of roll angle (rad), roll rate (rad/s), |LTR|, yaw rate (rad/s),
        sideslip (rad): the rows of ``TABLE1_ROWS``.
    peak_brake_force_n, rms_brake_force_n : float, N
        The control effort, max |u| and RMS u.
    peak_yaw_moment_nm : float, N m
        max |M| = max |u| T / 2.
    """

    result: ClosedLoopResult
    rms: np.ndarray
    peak_brake_force_n: float
    rms_brake_force_n: float
    peak_yaw_moment_nm: float


@dataclass(frozen=True)
class PaperStepTest:
    """The LMI paper's step test (its Table 1): uncontrolled, scheduled and robust sliding mode.

    Attributes
    ----------
    speed_mps, steering_wheel_deg, road_wheel_rad : float
        Initial speed, step amplitude at the wheel and at the road wheels.
    grid_index : int
        The true (and selected) model: the worst-case grid point.
    uncontrolled, scheduled : StepRun
    robust : StepRun or None
    """

    speed_mps: float
    steering_wheel_deg: float
    road_wheel_rad: float
    grid_index: int
    uncontrolled: StepRun
    scheduled: StepRun
    robust: StepRun | None


def _step_run(result: ClosedLoopResult, track_width_m: float) -> StepRun:
    x = result.x
    stats = np.array([rms(x[:, 3]), rms(x[:, 2]), rms(result.ltr), rms(x[:, 1]), rms(x[:, 0])])
    peak = float(np.max(np.abs(result.u)))
    return StepRun(result=result, rms=stats, peak_brake_force_n=peak, rms_brake_force_n=rms(result.u),
                   peak_yaw_moment_nm=peak * track_width_m / 2.0)


def paper_step_test(spec: Spec, *, sliding: SlidingModeDesign | None = None) -> PaperStepTest:
    """Simulate the LMI paper's test on ``spec`` (specs/lmi_bus.yaml reproduces its setting).

    The scenario comes from the spec: speed ``limits.max_speed_mps`` (144 km/h in the paper), the
    first maneuver of ``design.maneuvers`` (a step at 1 s) at ``limits.max_steering_wheel_angle_deg``
    (40 deg) divided by ``vehicle.steering_ratio``, ``design.duration_s`` (3 s),
    ``design.time_step_s``, ``design.speed_dynamics`` and ``controller.max_brake_force_n``; the
    plant and the selected model are the worst-case grid point. The RMS is taken over the whole
    run, 0..duration, as the paper's Table 1 appears to be.

    Parameters
    ----------
    spec : Spec
        Must have a ``design`` section.
    sliding : SlidingModeDesign, optional
        A design of ``spec`` (computed when omitted).

    Returns
    -------
    PaperStepTest
    """
    from rolldesign.sim.maneuvers import steering_wheel_deg  # the maneuver profiles of the design set

    if spec.design is None:
        raise SpecError((Problem("the step test needs a `design` section (maneuver, duration, time step)",
                                 path="design"),))
    veh = VehicleParams.from_spec(spec.vehicle)
    points = grid_points(spec)
    if sliding is None:
        sliding = design_sliding_mode(spec, veh, points)
    gp = points[worst_case_index(spec)]
    maneuver = spec.maneuvers[spec.design.maneuvers[0]]
    amp_deg = spec.limits.max_steering_wheel_angle_deg
    to_road = math.radians(1.0) / veh.steering_ratio

    def steering(t: float) -> float:
        return float(steering_wheel_deg(maneuver, np.array([t]), amp_deg)[0]) * to_road

    v0 = spec.limits.max_speed_mps
    kw = dict(speed_mps=v0, steering=steering, duration_s=spec.design.duration_s,
              time_step_s=spec.design.time_step_s, speed_dynamics=spec.design.speed_dynamics,
              max_brake_force_n=spec.controller.max_brake_force_n)
    runs = [simulate(veh, gp.params, controller=uncontrolled, **kw),
            simulate(veh, gp.params, controller=sliding_mode_controller(sliding, sliding.scheduled, gp.index), **kw)]
    if sliding.robust is not None:
        runs.append(simulate(veh, gp.params, controller=sliding_mode_controller(sliding, sliding.robust, gp.index), **kw))
    stats = [_step_run(r, veh.t) for r in runs]
    return PaperStepTest(
        speed_mps=v0,
        steering_wheel_deg=amp_deg,
        road_wheel_rad=amp_deg * to_road,
        grid_index=gp.index,
        uncontrolled=stats[0],
        scheduled=stats[1],
        robust=stats[2] if len(stats) > 2 else None,
    )

"""Single-scenario closed-loop simulation of the single-track model with roll (a stage beside
``sim.py``): one steering input, one controller callback, fixed-step RK4, every signal returned.

This is the general simulator behind the LMI paper's step test and, later, ``rolldesign simulate``
for every controller kind; the batched fast path for the proportional law is ``rolldesign.sim.kernel``.

Plant (MMST paper eq. (3), built by ``models.single_track`` at the current speed):

    x' = A(v) x + B_delta(v) delta + B_u u,      a_y = C_ay(v) x + D_ay(v) delta,
    LTR_d = C_ltr x (eq. (6)),
    m v' = -|u|   if ``speed_dynamics == "braking"``, else v' = 0,

with ``x = [beta, psi_dot, phi_dot, phi]``, ``delta`` the road-wheel angle (rad, > 0 steers left)
and ``u`` the differential brake force (N, > 0 brakes the right wheels). The speed equation is the
``design.speed_dynamics`` reading of the MMST paper's lost eq. (4): the brake force is the only
longitudinal force (the engine balances drag and rolling resistance).

The controller is sampled: ``u_k = controller(t_k, x_k, v_k, a_y,k)`` is computed once per step
from the sampled state and held over ``[t_k, t_k + dt)`` (zero-order hold), as firmware running at
the step period would apply it. The steering callable is evaluated at the RK4 stage times.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rolldesign.errors import DesignError
from rolldesign.model.vehicle import RollParams, SingleTrack, VehicleParams, single_track

# controller(t s, x (4,) [rad, rad/s, rad/s, rad], v m/s, a_y m/s^2) -> brake force u, N
Controller = Callable[[float, np.ndarray, float, float], float]
# steering(t s) -> road-wheel angle delta, rad
Steering = Callable[[float], float]


@dataclass(frozen=True)
class ClosedLoopResult:
    """Every signal of one simulated scenario, sampled at ``t``.

    Attributes
    ----------
    t : (n + 1,) ndarray, s
        ``t_k = k dt``.
    delta : (n + 1,) ndarray, rad
        Road-wheel angle at ``t_k``.
    x : (n + 1, 4) ndarray
        State ``[beta rad, psi_dot rad/s, phi_dot rad/s, phi rad]``; ``x[0]`` is the initial state.
    v : (n + 1,) ndarray, m/s
        Speed.
    a_y : (n + 1,) ndarray, m/s^2
        Lateral acceleration ``C_ay(v) x + D_ay(v) delta``, what the controller was given.
    ltr : (n + 1,) ndarray
        ``LTR_d = C_ltr x`` (MMST eq. (6)); negative in a left turn (see ``models.ltr_row``).
    u : (n + 1,) ndarray, N
        Brake force applied over ``[t_k, t_k+1)`` (after the actuator limit); ``u[n]`` is the
        controller's output at the last sample (not applied, kept so every array has n + 1 rows).
    """

    t: np.ndarray
    delta: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a_y: np.ndarray
    ltr: np.ndarray
    u: np.ndarray


def uncontrolled(t: float, x: np.ndarray, v: float, a_y: float) -> float:
    """The controller that never brakes (u = 0): the uncontrolled car."""
    return 0.0


def simulate(
    veh: VehicleParams,
    roll: RollParams,
    *,
    speed_mps: float,
    steering: Steering,
    controller: Controller,
    duration_s: float,
    time_step_s: float,
    speed_dynamics: Literal["braking", "constant"],
    max_brake_force_n: float | None = None,
    min_speed_mps: float = 1.0,
    x0: np.ndarray | None = None,
) -> ClosedLoopResult:
    """Simulate one scenario with a fixed-step RK4 and a zero-order-held controller.

    Parameters
    ----------
    veh, roll : VehicleParams, RollParams
        The true vehicle (one grid point of the uncertainty, or any other).
    speed_mps : float
        Initial speed, m/s (> ``min_speed_mps``).
    steering : callable ``t -> delta``
        Road-wheel angle, rad (steering-wheel angle / ``veh.steering_ratio``).
    controller : callable ``(t, x, v, a_y) -> u``
        Brake force, N, from the sampled time (s), state (4,), speed (m/s) and lateral
        acceleration (m/s^2). Use ``uncontrolled`` for the open loop.
    duration_s, time_step_s : float
        Run length and step, s; ``n = round(duration_s / time_step_s)`` steps.
    speed_dynamics : ``"braking"`` or ``"constant"``
        ``m v' = -|u|`` or ``v' = 0`` (``design.speed_dynamics``).
    max_brake_force_n : float or None
        Actuator limit ``|u| <= max_brake_force_n`` (``controller.max_brake_force_n``); None =
        unlimited.
    min_speed_mps : float
        The model is singular at v = 0 (A has 1/v terms); braking below this speed is an error.
    x0 : (4,) ndarray or None
        Initial state; None = straight driving (zeros).

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    DesignError
        ("closedloop") if the state or the controller output is not finite, or the speed falls
        below ``min_speed_mps``.
    """
    if not (duration_s > 0 and time_step_s > 0):
        raise ValueError(f"duration and time step must be > 0, got {duration_s}, {time_step_s}")
    if not speed_mps > min_speed_mps:
        raise ValueError(f"initial speed {speed_mps} m/s must exceed min_speed_mps = {min_speed_mps}")
    if speed_dynamics not in ("braking", "constant"):
        raise ValueError(f"speed_dynamics must be 'braking' or 'constant', got {speed_dynamics!r}")
    n = int(round(duration_s / time_step_s))
    dt = float(time_step_s)
    braking = speed_dynamics == "braking"

    t = np.arange(n + 1) * dt
    delta = np.zeros(n + 1)
    xs = np.zeros((n + 1, 4))
    vs = np.zeros(n + 1)
    a_y = np.zeros(n + 1)
    us = np.zeros(n + 1)

    x = np.zeros(4) if x0 is None else np.array(x0, dtype=float).reshape(4)
    v = float(speed_mps)
    model = single_track(veh, roll, v)
    c_ltr = model.c_ltr

    def at(speed: float) -> SingleTrack:
        # At constant speed the model is built once; under braking once per RK4 stage (6 us).
        return single_track(veh, roll, speed) if braking else model

    def deriv(tt: float, xx: np.ndarray, vv: float, uu: float) -> tuple[np.ndarray, float]:
        mdl = at(vv)
        dx = mdl.a @ xx + mdl.b_delta * float(steering(tt)) + mdl.b_u * uu
        dv = -abs(uu) / veh.m if braking else 0.0
        return dx, dv

    for k in range(n + 1):
        tk = t[k]
        mdl = at(v)
        dk = float(steering(tk))
        ayk = float(mdl.c_ay @ x + mdl.d_ay * dk)
        uk = float(controller(float(tk), x.copy(), v, ayk))
        if not math.isfinite(uk):
            raise DesignError("closedloop", f"controller returned {uk} at t = {tk:g} s (v = {v:g} m/s)")
        if max_brake_force_n is not None:
            uk = min(max(uk, -max_brake_force_n), max_brake_force_n)
        delta[k], xs[k], vs[k], a_y[k], us[k] = dk, x, v, ayk, uk
        if k == n:
            break
        # RK4 on (x, v) with u held over the step.
        k1x, k1v = deriv(tk, x, v, uk)
        k2x, k2v = deriv(tk + dt / 2, x + dt / 2 * k1x, v + dt / 2 * k1v, uk)
        k3x, k3v = deriv(tk + dt / 2, x + dt / 2 * k2x, v + dt / 2 * k2v, uk)
        k4x, k4v = deriv(tk + dt, x + dt * k3x, v + dt * k3v, uk)
        x = x + dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v = v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if not np.all(np.isfinite(x)):
            raise DesignError("closedloop", f"state not finite at t = {t[k + 1]:g} s (v = {v:g} m/s)")
        if v < min_speed_mps:
            raise DesignError(
                "closedloop",
                f"speed fell to {v:.3g} m/s at t = {t[k + 1]:g} s, below min_speed_mps = {min_speed_mps:g} "
                "(the single-track model is singular at v = 0); shorten the run or limit the brake force",
            )

    ltr = xs @ c_ltr
    return ClosedLoopResult(t=t, delta=delta, x=xs, v=vs, a_y=a_y, ltr=ltr, u=us)


def rms(y: np.ndarray) -> float:
    """Root mean square over every sample of ``y`` (the LMI paper's Table 1 statistic)."""
    y = np.asarray(y, dtype=float)
    return float(np.sqrt(np.mean(y * y)))

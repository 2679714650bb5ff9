"""Vehicle models (stage 2): the roll-plane model and the single-track model with roll.

Reconstructed from the MMST paper (``shared/seeds/paper-mmst-adaptive-rollover.txt``), eq. (1)-(3)
and (6), notation of its Table 1. Pure functions returning plain 2-D float64 arrays; the state
order of the single-track model is ``x = [beta, psi_dot, phi_dot, phi]`` (rad, rad/s, rad/s, rad).

Sign conventions (ISO 8855, z up): positive road-wheel angle delta steers left; a left turn has
a_y > 0 and rolls the body to phi > 0 (outward). The differential-brake force u > 0 brakes the right
wheels, which yaws the car to the right: B_u = [0, -T/(2 Jzz), 0, 0] (paper eq. (3)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATE_NAMES = ("beta", "psi_dot", "phi_dot", "phi")
STATE_UNITS = ("rad", "rad/s", "rad/s", "rad")
ROLL_STATE_NAMES = ("phi", "phi_dot")


@dataclass(frozen=True)
class VehicleParams:
    """Fixed vehicle parameters (SI units). ``cv``/``ch`` are axle cornering stiffnesses."""

    m: float  # kg
    jxx: float  # kg m^2, roll inertia about the CG
    jzz: float  # kg m^2, yaw inertia
    lv: float  # m, CG to front axle
    lh: float  # m, CG to rear axle
    t: float  # m, track width
    cv: float  # N/rad, front
    ch: float  # N/rad, rear
    g: float  # m/s^2
    steering_ratio: float  # steering-wheel angle / road-wheel angle

    @classmethod
    def from_spec(cls, vehicle) -> "VehicleParams":
        return cls(
            m=vehicle.mass_kg,
            jxx=vehicle.roll_inertia_kgm2,
            jzz=vehicle.yaw_inertia_kgm2,
            lv=vehicle.cg_to_front_axle_m,
            lh=vehicle.cg_to_rear_axle_m,
            t=vehicle.track_width_m,
            cv=vehicle.cornering_stiffness_front_n_per_rad,
            ch=vehicle.cornering_stiffness_rear_n_per_rad,
            g=vehicle.gravity_mps2,
            steering_ratio=vehicle.steering_ratio,
        )


@dataclass(frozen=True)
class RollParams:
    """One point of the uncertainty grid: CG height h (m), roll stiffness k (N m/rad), roll
    damping c (N m s/rad)."""

    h: float
    k: float
    c: float


def equivalent_roll_inertia(veh: VehicleParams, h: float) -> float:
    """Jxeq = Jxx + m h^2 (paper eq. (2)): roll inertia about the ground-level roll axis, kg m^2."""
    return veh.jxx + veh.m * h * h


def roll_plane(veh: VehicleParams, p: RollParams) -> tuple[np.ndarray, np.ndarray]:
    """Roll-plane model (paper eq. (1), (7)), state [phi, phi_dot], input a_y (m/s^2):

        Jxeq phi'' = -c phi' - (k - m g h) phi + m h a_y

    Returns ``A (2, 2) 1/s``, ``B (2, 1)``; the output is phi = [1, 0] x.
    """
    jeq = equivalent_roll_inertia(veh, p.h)
    a = np.array([[0.0, 1.0], [-(p.k - veh.m * veh.g * p.h) / jeq, -p.c / jeq]])
    b = np.array([[0.0], [veh.m * p.h / jeq]])
    return a, b


@dataclass(frozen=True)
class SingleTrack:
    """Single-track model with roll at one speed (paper eq. (3)).

    ``x' = A x + B_delta delta + B_u u``; ``a_y = C_ay x + D_ay delta``;
    ``LTR_d = C_ltr x`` (eq. (6)). Shapes: A (4, 4); B_delta, B_u, C_ay, C_ltr (4,) 1-D;
    D_ay scalar. delta is the road-wheel angle (rad), u the differential brake force (N).
    """

    a: np.ndarray
    b_delta: np.ndarray
    b_u: np.ndarray
    c_ay: np.ndarray
    d_ay: float
    c_ltr: np.ndarray
    v: float


def single_track(veh: VehicleParams, p: RollParams, v: float) -> SingleTrack:
    """Build paper eq. (3) at speed ``v`` (m/s, > 0). With sigma = Cv + Ch,
    rho = Ch lh - Cv lv, kappa = Cv lv^2 + Ch lh^2:

    A = [[-sigma Jxeq/(Jxx m v),  rho Jxeq/(Jxx m v^2) - 1,  -h c/(Jxx v),  h (m g h - k)/(Jxx v)],
         [ rho/Jzz,               -kappa/(Jzz v),              0,             0                    ],
         [-h sigma/Jxx,            h rho/(Jxx v),             -c/Jxx,         (m g h - k)/Jxx      ],
         [ 0,                      0,                          1,             0                    ]]
    B_delta = [Cv Jxeq/(Jxx m v), Cv lv/Jzz, h Cv/Jxx, 0],  B_u = [0, -T/(2 Jzz), 0, 0].

    a_y = v (beta' + psi_dot): the lateral acceleration at the roll axis, the quantity the
    roll-plane model (1) is driven by (see tests/test_models.py: the roll row of (3) driven by
    this a_y is exactly (1)).
    """
    if not v > 0:
        raise ValueError(f"speed must be > 0, got {v}")
    m, g, h, k, c = veh.m, veh.g, p.h, p.k, p.c
    jeq = equivalent_roll_inertia(veh, h)
    sigma = veh.cv + veh.ch
    rho = veh.ch * veh.lh - veh.cv * veh.lv
    kappa = veh.cv * veh.lv**2 + veh.ch * veh.lh**2
    jxx, jzz = veh.jxx, veh.jzz
    a = np.array(
        [
            [-sigma * jeq / (jxx * m * v), rho * jeq / (jxx * m * v * v) - 1.0, -h * c / (jxx * v), h * (m * g * h - k) / (jxx * v)],
            [rho / jzz, -kappa / (jzz * v), 0.0, 0.0],
            [-h * sigma / jxx, h * rho / (jxx * v), -c / jxx, (m * g * h - k) / jxx],
            [0.0, 0.0, 1.0, 0.0],
        ]
    )
    b_delta = np.array([veh.cv * jeq / (jxx * m * v), veh.cv * veh.lv / jzz, h * veh.cv / jxx, 0.0])
    b_u = np.array([0.0, -veh.t / (2.0 * jzz), 0.0, 0.0])
    # a_y = v (beta' + psi_dot) = v (A[0] x + B_delta[0] delta) + v psi_dot; B_u[0] = 0 so u
    # has no feedthrough to a_y (no algebraic loop in u = K a_y).
    c_ay = v * a[0].copy()
    c_ay[1] += v
    d_ay = float(v * b_delta[0])
    return SingleTrack(a=a, b_delta=b_delta, b_u=b_u, c_ay=c_ay, d_ay=d_ay, c_ltr=ltr_row(veh, p), v=float(v))


def ltr_row(veh: VehicleParams, p: RollParams) -> np.ndarray:
    """LTR_d = -2 (c phi_dot + k phi) / (m g T) (paper eq. (6)) as a row on [beta, psi_dot,
    phi_dot, phi]. (With phi > 0 outward in a left turn this LTR_d is negative while the load
    moves to the right wheels: only |LTR_d| is used anywhere.)"""
    s = -2.0 / (veh.m * veh.g * veh.t)
    return np.array([0.0, 0.0, s * p.c, s * p.k])


def yaw_moment_input(veh: VehicleParams) -> np.ndarray:
    """B_M = [0, 1/Jzz, 0, 0]: the LMI paper's input, a yaw moment M (N m), eq. (4).
    Differential braking u relates by M = -(T/2) u, so B_u = -(T/2) B_M."""
    return np.array([0.0, 1.0 / veh.jzz, 0.0, 0.0])


def static_roll_margin(veh: VehicleParams, p: RollParams) -> float:
    """k - m g h (N m/rad): > 0 means the roll-plane model is statically roll-stable."""
    return p.k - veh.m * veh.g * p.h

"""The baselines of benchmarks/run.py (issue 8): what a user would otherwise write to simulate the
same closed loop, and the physical limit.

1. python-control: the loop of ``rolldesign.sim.kernel`` (eq. (3), (6), (11), (13), the threshold, the
   speed state m dv/dt = -|u|) as a ``control.nlsys`` (NonlinearIOSystem) simulated by
   ``control.input_output_response`` one scenario at a time, with its default integrator
   (scipy's RK45, rtol 1e-3, atol 1e-6) and the output sampled on the 1 ms grid. Tighter
   tolerances make it far slower (the switching law chatters along |a_y| = threshold during a
   held steer: rtol 1e-6 took 246 s for one 10 s step steer), so the defaults are the kind
   baseline. Its peaks agree with the fast path to ~4e-4 (run.py prints the largest difference).
2. batched numpy RK4: ``rolldesign.design.gains.tune_gains_reference``, the same bisection with every
   simulation by ``rolldesign.sim.kernel.simulate_reference`` (all scenarios of a call in one array,
   RK4 stages as numpy expressions, a Python loop over time, stop at the first violation).
3. the FLOP limit: the floating-point operations of the RK4 steps the fast path integrates
   (``FLOPS_PER_STEP`` x scenario-steps) at the machine's measured peak single-core rate.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np

from rolldesign.sim.maneuvers import steering_wheel_deg
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track
from rolldesign.sim.kernel import MIN_SPEED_MPS, LoopSettings

# Floating-point operations of one RK4 step of the kernel (rolldesign.sim.kernel._lanes_step_py),
# counting every add, multiply and divide (abs, negation, compares and selects not counted):
#   one right-hand side (_lane_stage_py): 1/v 1, a_y 10, K a_y 1, beta' 14, psi_dd 8, phi_dd 10,
#       phi' 1, v' 1                                                    = 46, four stages = 184
#   stage arguments x + (dt/2) k (twice) and x + dt k, 5 states           = 30
#   x + dt/6 (k1 + 2 k2 + 2 k3 + k4), 5 states                          = 35
#   LTR_d = L_2 phi_dot + L_3 phi                                         = 3
FLOPS_PER_STEP = 184 + 30 + 35 + 3


def python_control_system(veh: VehicleParams, p: RollParams, gain: float, settings: LoopSettings):
    """The closed loop as a python-control NonlinearIOSystem: states [beta, psi_dot, phi_dot,
    phi, v], input the road-wheel angle (rad), output LTR_d. The model matrices come from
    ``models.single_track`` at the current speed, as a user of the library would write it."""
    import control

    braking = settings.speed_dynamics == "braking"
    c_ltr = single_track(veh, p, 10.0).c_ltr  # LTR_d (6) does not depend on the speed

    def updfcn(t, x, u, params):
        v = max(x[4], MIN_SPEED_MPS)
        m = single_track(veh, p, v)
        d = u[0]
        ay = m.c_ay @ x[:4] + m.d_ay * d
        force = gain * ay if abs(ay) > settings.activation_threshold_mps2 else 0.0
        force = min(max(force, -settings.max_brake_force_n), settings.max_brake_force_n)
        dx = m.a @ x[:4] + m.b_delta * d + m.b_u * force
        dv = -abs(force) / veh.m if (braking and x[4] > MIN_SPEED_MPS) else 0.0
        return np.append(dx, dv)

    def outfcn(t, x, u, params):
        return np.array([c_ltr @ x[:4]])

    return control.nlsys(updfcn, outfcn, inputs=1, outputs=1, states=5, name="rollover_loop")


def python_control_peak(veh: VehicleParams, p: RollParams, maneuver, amplitude_deg: float, steering_ratio: float,
                        speed_mps: float, gain: float, settings: LoopSettings, *, duration_s: float,
                        time_step_s: float) -> tuple[float, float, float]:
    """Simulate one scenario with python-control. Returns (peak |LTR_d| on the time grid, its
    time in s, the wall time of the simulation in s)."""
    import control

    sys_ = python_control_system(veh, p, gain, settings)
    t = np.arange(int(round(duration_s / time_step_s)) + 1) * time_step_s
    delta = np.deg2rad(steering_wheel_deg(maneuver, t, amplitude_deg)) / steering_ratio
    t0 = time.perf_counter()
    resp = control.input_output_response(sys_, t, delta, X0=[0.0, 0.0, 0.0, 0.0, speed_mps])
    wall = time.perf_counter() - t0
    y = np.abs(np.asarray(resp.outputs).ravel())
    k = int(np.argmax(y))
    return float(y[k]), float(t[k]), wall


_PEAK_CODE = """
import time, numpy as np
n = 2048
a = np.random.default_rng(0).standard_normal((n, n)); b = a.copy()
a @ b
ts = []
for _ in range(5):
    t0 = time.perf_counter(); a @ b; ts.append(time.perf_counter() - t0)
print(2.0 * n**3 / min(ts))
"""


def peak_flops_single_core() -> float:
    """The machine's peak double-precision rate on one core (flop/s): the best of five
    2048 x 2048 matrix products (OpenBLAS dgemm, fused multiply-add on AVX-512 here) in a
    subprocess limited to one BLAS thread."""
    env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", _PEAK_CODE], capture_output=True, text=True, check=True, env=env)
    return float(out.stdout.strip().splitlines()[-1])


def scalar_mul_add_rate() -> float:
    """Rate (flop/s) of independent scalar multiply-adds in a numba loop without fast-math (no
    FMA contraction, no SIMD): the ceiling of a one-scenario-at-a-time RK4 loop on one core."""
    import numba

    @numba.njit(cache=False)
    def chains(n):
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 1.0
        m = 0.999999
        c = 1e-7
        for _ in range(n):
            a0 = a0 * m + c
            a1 = a1 * m + c
            a2 = a2 * m + c
            a3 = a3 * m + c
            a4 = a4 * m + c
            a5 = a5 * m + c
            a6 = a6 * m + c
            a7 = a7 * m + c
        return a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7

    chains(10)
    n = 20_000_000
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        chains(n)
        best = min(best, time.perf_counter() - t0)
    return 16.0 * n / best

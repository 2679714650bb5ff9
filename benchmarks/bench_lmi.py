"""Time the LMIs of the sliding-mode design (rolldesign.design.lmi) and whole designs (rolldesign.design.slidingmode).

    python benchmarks/bench_lmi.py [--repeat N]

1. One LMI of each kind on the LMI paper's bus at 40 m/s: (14) in P for the placed K, (15) in
   X, Y, (15) with the gain bound; and one pole placement. Median of N solves, each including
   cvxpy's canonicalisation (the problem is rebuilt every time, as the design does).
2. Whole designs (scheduled table + robust P): specs/lmi_bus.yaml (1 grid point x 5 speeds),
   the MMST car's 8-point grid x 3 speeds with pole placement, and x 4 speeds with (15).
3. The paper's step test (3 closed-loop runs of 3000 RK4 steps).

Prints wall times. The first cvxpy import and solve (about 1 s) is timed separately.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import yaml

from rolldesign.design import lmi
from rolldesign.design import slidingmode as sm
from rolldesign.spec.grid import grid_points
from rolldesign.spec.loader import load_spec_text
from rolldesign.model.vehicle import VehicleParams, single_track

ROOT = Path(__file__).resolve().parents[1]
POLES = (-16 + 2j, -16 - 2j, -600 + 2j, -600 - 2j)


def spec_from(name: str, sliding: dict | None = None):
    d = yaml.safe_load((ROOT / "specs" / f"{name}.yaml").read_text())
    if sliding:
        d.setdefault("sliding_mode", {}).update(sliding)
    return load_spec_text(yaml.safe_dump(d, sort_keys=False), f"{name}.yaml").spec


def timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    spec = spec_from("lmi_bus")
    veh = VehicleParams.from_spec(spec.vehicle)
    gp = grid_points(spec)[0]
    a = single_track(veh, gp.params, 40.0).a
    b, _ = sm.input_column(veh, "yaw_moment")
    settings = lmi.SolverSettings.from_spec(spec.sliding_mode.solver)
    k = sm.place_poles(a, b, POLES, where="bench")
    a_cl = a - np.outer(b, k)
    sc_cl, sc_ol = lmi.balance(a_cl, b), lmi.balance(a, b)
    common = dict(margin=1e-3, decay_rate=1.0, settings=settings, where="bench")

    t0 = time.perf_counter()
    lmi.solve_lyapunov([a_cl], scaling=sc_cl, **common)
    print(f"first solve (imports cvxpy, Clarabel):  {time.perf_counter() - t0:8.3f} s")

    print(f"per LMI (median of {args.repeat}), lmi_bus at 40 m/s:")
    rows = [
        ("pole placement (numpy)", lambda: sm.place_poles(a, b, POLES, where="bench")),
        ("(14) P for the placed K", lambda: lmi.solve_lyapunov([a_cl], scaling=sc_cl, **common)),
        ("(15) X, Y", lambda: lmi.solve_synthesis([a], b, scaling=sc_ol, max_gain_norm=None, **common)),
        ("(15) X, Y, ||K|| <= 2e4", lambda: lmi.solve_synthesis([a], b, scaling=sc_ol, max_gain_norm=2e4, **common)),
    ]
    for name, fn in rows:
        print(f"  {name:32s} {1e3 * timed(fn, args.repeat):8.1f} ms")

    print("whole designs (scheduled + robust):")
    designs = [
        ("lmi_bus: 1 point x 5 speeds", spec_from("lmi_bus")),
        ("mmst: 8 points x 3 speeds, placement", spec_from("mmst_table2", {"enabled": True, "speeds_mps": [20.0, 27.0, 34.4]})),
        ("mmst: 8 points x 4 speeds, (15)", spec_from("mmst_table2", {"enabled": True, "gain_method": "lmi",
                                                                      "speeds_mps": [10.0, 20.0, 27.0, 34.4]})),
    ]
    for name, s in designs:
        v = VehicleParams.from_spec(s.vehicle)
        n_lmi = len(grid_points(s)) * len(sm.design_speeds(s)) + 1
        dt = timed(lambda: sm.design_sliding_mode(s, v), max(1, args.repeat // 2))
        print(f"  {name:40s} {dt:7.3f} s  ({n_lmi} LMIs, {1e3 * dt / n_lmi:.1f} ms each)")

    d = sm.design_sliding_mode(spec, veh)
    dt = timed(lambda: sm.paper_step_test(spec, sliding=d), max(1, args.repeat // 2))
    print(f"paper step test (3 runs x 3000 RK4 steps): {dt:7.3f} s")


if __name__ == "__main__":
    main()

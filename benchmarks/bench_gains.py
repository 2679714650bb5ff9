"""Time the gain synthesis (rolldesign.design.gains.tune_gains) and the simulator behind it.

    python benchmarks/bench_gains.py [--threads N]

1. The paper's spec (specs/mmst_table2.yaml: 8 heights x 1 step steer x 1 speed).
2. A large design set: 8 heights x all 7 maneuver types x 7 speeds (16 .. 40 m/s), on_infeasible
   = emit (reversing maneuvers at the highest CG are infeasible with the 4 m/s^2 threshold).
3. Raw simulator throughput on full-horizon runs (no early exit) of the large set, numba kernel
   vs the batched-numpy reference (on a subset and a shorter horizon; the ratio is per step).

Prints wall times and scenarios simulated per second. The first call of the kernel compiles it
(or loads numba's cache); that time is printed separately and excluded from the rest.
benchmarks/run.py runs the workloads of issue 8 against their baselines (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

import rolldesign.design.gains as gains_mod
from rolldesign.spec.grid import grid_points
from rolldesign.model.vehicle import VehicleParams
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, simulate_batch, simulate_reference
from rolldesign.spec.schema import Spec

ROOT = Path(__file__).resolve().parents[1]

ALL_MANEUVERS = {
    "step": {"type": "step_steer", "start_time_s": 0.0, "ramp_time_s": 0.3},
    "sine": {"type": "sine", "frequency_hz": 0.5, "periods": 1.0},
    "elk": {"type": "elk"},
    "dlc": {"type": "double_lane_change"},
    "fishhook": {"type": "fishhook"},
    "swd": {"type": "sine_with_dwell"},
    "jturn": {"type": "j_turn"},
}


def paper_dict() -> dict:
    return yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())


def large_dict() -> dict:
    d = paper_dict()
    d["limits"]["max_speed_mps"] = 40.0
    d["maneuvers"] = ALL_MANEUVERS
    d["design"]["maneuvers"] = list(ALL_MANEUVERS)
    d["design"]["speeds_mps"] = [16.0, 20.0, 24.0, 28.0, 32.0, 36.0, 40.0]
    d["design"]["on_infeasible"] = "emit"
    return d


class Counter:
    """Wraps gains.simulate_batch to count the scenarios the synthesis simulates."""

    def __init__(self):
        self.calls = 0
        self.scenarios = 0
        self._inner = gains_mod.simulate_batch

    def __call__(self, plants, inputs, batch, **kw):
        self.calls += 1
        self.scenarios += batch.size
        return self._inner(plants, inputs, batch, **kw)


def time_synthesis(name: str, data: dict, repeat: int) -> None:
    spec = Spec.model_validate_json(json.dumps(data))
    veh = VehicleParams.from_spec(spec.vehicle)
    pts = grid_points(spec)
    counter = Counter()
    gains_mod.simulate_batch = counter
    try:
        best = float("inf")
        for _ in range(repeat):
            counter.calls = counter.scenarios = 0
            t0 = time.perf_counter()
            sched = gains_mod.tune_gains(spec, veh, pts)
            best = min(best, time.perf_counter() - t0)
    finally:
        gains_mod.simulate_batch = counter._inner
    d = spec.design
    n_set = len(d.maneuvers) * len(d.steering_fractions) * len(d.speeds_mps)
    print(f"{name}: {len(pts)} grid points x {n_set} scenarios; tune_gains {best:.3f} s (best of {repeat}), "
          f"{counter.calls} simulator calls, {counter.scenarios} scenarios, "
          f"{counter.scenarios / best:,.0f} scenarios/s")
    for e in sched.entries:
        b = e.binding
        print(f"  {e.point.label:24s} K = {e.gain:8.1f}  feasible={e.feasible!s:5s}  peak {e.peak_ltr:.4f} "
              f"({b.maneuver} at {b.speed_mps:g} m/s, t={e.t_peak_s:.3f} s)  certified {e.certified_peak_ltr:.3f}")


def time_raw(data: dict) -> None:
    spec = Spec.model_validate_json(json.dumps(data))
    veh = VehicleParams.from_spec(spec.vehicle)
    pts = grid_points(spec)
    scen, inputs, input_of = gains_mod.design_scenarios(spec)
    plants = plant_table(veh, [p.params for p in pts])
    n_p, n_s = len(pts), len(scen)
    batch = Batch(plant=np.repeat(np.arange(n_p), n_s), steering=np.tile(input_of, n_p),
                  speed_mps=np.tile([s.speed_mps for s in scen], n_p), gain=np.full(n_p * n_s, 1000.0))
    st = LoopSettings.from_spec(spec)
    st_full = LoopSettings(st.activation_threshold_mps2, st.max_brake_force_n, st.speed_dynamics, 1e9, None)
    steps = inputs.n_steps
    t0 = time.perf_counter()
    simulate_batch(plants, inputs, batch, settings=st_full, stop_at_violation=False)
    t_fast = time.perf_counter() - t0
    print(f"raw kernel, full {steps}-step runs: {batch.size} scenarios in {t_fast:.3f} s = "
          f"{batch.size / t_fast:,.0f} scenarios/s ({t_fast / batch.size / steps * 1e9:.0f} ns per scenario-step)")
    t0 = time.perf_counter()
    simulate_batch(plants, inputs, batch, settings=st, stop_at_violation=False)
    t_exit = time.perf_counter() - t0
    print(f"raw kernel with the settle exit: {batch.size / t_exit:,.0f} scenarios/s")
    # numpy reference: same scenarios, 1 s horizon (its cost is per step, nearly independent of S).
    short = dict(data)
    short["design"] = dict(data["design"], duration_s=1.0)
    spec_s = Spec.model_validate_json(json.dumps(short))
    _, inputs_s, _ = gains_mod.design_scenarios(spec_s)
    t0 = time.perf_counter()
    simulate_reference(plants, inputs_s, batch, settings=st_full, stop_at_violation=False)
    t_ref = (time.perf_counter() - t0) * steps / inputs_s.n_steps
    print(f"numpy reference (extrapolated from a 1 s horizon): {batch.size / t_ref:,.0f} scenarios/s; "
          f"kernel / numpy = {t_ref / t_fast:.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=0, help="numba threads (0: numba's default)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, layer {numba.config.THREADING_LAYER}")
    t0 = time.perf_counter()
    spec = Spec.model_validate_json(json.dumps(paper_dict()))
    gains_mod.tune_gains(spec, VehicleParams.from_spec(spec.vehicle), grid_points(spec))
    print(f"first call (kernel compile or cache load + one synthesis): {time.perf_counter() - t0:.2f} s")
    time_synthesis("paper spec", paper_dict(), args.repeat)
    time_synthesis("large design set", large_dict(), 1)
    time_raw(large_dict())


if __name__ == "__main__":
    main()

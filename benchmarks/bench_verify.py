"""Benchmark of `rolldesign verify` (issue 12, section 5): today's configuration (IPOPT from the
`design_worst` and `l1` starts) against the default (global search on the batched simulator, its
best inputs seeding IPOPT), in one process on the same design, with the per-grid-point peaks of both.

    python benchmarks/bench_verify.py [specs/mmst_table2.yaml] [--points 0,7]

Prints wall-clock and CPU seconds of each ``run_verify``, their ratio, and a table of the exact
peaks per grid point, speed and controller (and whether the default is at least today's). The
clock is read here, never in rolldesign. A warm-up (numba's kernel, cma and casadi imported)
comes first, so neither configuration pays for it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the CLI does (rolldesign.cli.main)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spec", nargs="?", default="specs/mmst_table2.yaml")
    ap.add_argument("--points", default="", help="comma-separated grid indices (default: every point)")
    args = ap.parse_args()

    import numpy as np

    from rolldesign.design.compose import design, spec_sha256
    from rolldesign.spec.loader import load_spec
    from rolldesign.analysis.verify import run_verify

    ls = load_spec(Path(args.spec))
    spec = ls.spec
    if args.points:
        keep = [int(x) for x in args.points.split(",")]
        hs = [p.params.h for p in design(spec, source_name=ls.source_name).points]
        spec = spec.model_copy(update={"uncertainty": spec.uncertainty.model_copy(
            update={"cg_height_m": tuple(hs[i] for i in keep)})})
    d_new = design(spec, source_name=ls.source_name)
    # Today: IPOPT from the two starts, its final points only (``iterates=False`` below), no polish.
    today = spec.model_copy(update={"verify": spec.verify.model_copy(
        update={"starts": ("design_worst", "l1"), "refine": "all",
                "polish": spec.verify.polish.model_copy(update={"generations": 0})})})
    d_old = dataclasses.replace(d_new, spec=today, spec_sha256=spec_sha256(today))

    # Warm-up: the numba kernel (cached on disk), cma and casadi.
    import casadi  # noqa: F401
    import cma  # noqa: F401

    from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, simulate_batch, steering_inputs

    warm = steering_inputs([(spec.maneuvers[spec.design.maneuvers[0]], 1.0)], steering_ratio=1.0, time_step_s=1e-3,
                           duration_s=0.1)
    simulate_batch(plant_table(d_new.vehicle, [d_new.points[0].params]), warm,
                   Batch(plant=np.zeros(64, int), steering=np.zeros(64, int), speed_mps=np.full(64, 20.0),
                         gain=np.zeros(64)), settings=LoopSettings.from_spec(spec), stop_at_violation=False)

    runs = {}
    for name, d, nlp in (("today", d_old, "interpreted"), ("default", d_new, "auto")):
        w0, c0 = time.perf_counter(), time.process_time()
        res = run_verify(d, nlp=nlp, iterates=name == "default")  # today: IPOPT's final points, as before
        runs[name] = (res, time.perf_counter() - w0, time.process_time() - c0)
        print(f"{name:8s} wall {runs[name][1]:7.1f} s  cpu {runs[name][2]:7.1f} s  "
              f"(starts {list(d.spec.verify.starts)}, refine {d.spec.verify.refine}, nlp {nlp})", flush=True)
    (old, w_old, c_old), (new, w_new, c_new) = runs["today"], runs["default"]
    print(f"ratio default / today: wall {w_new / w_old:.3f}, cpu {c_new / c_old:.3f}")
    print()
    print(f"{'grid point':24s} {'v':>5s} {'controller':12s} {'today':>8s} {'default':>8s} {'diff':>9s}  "
          f"{'default found by':28s} starts best/median/worst (optima)")
    ok = True
    for a, b in zip(old.cases, new.cases):
        at_least = b.peak_ltr >= a.peak_ltr
        ok &= at_least or a.controller not in ("proportional", "robust", "sliding")
        sp = b.spread
        print(f"{a.point.label:24s} {a.speed_mps:5g} {a.controller:12s} {a.peak_ltr:8.4f} {b.peak_ltr:8.4f} "
              f"{b.peak_ltr - a.peak_ltr:+9.5f}{' ' if at_least else '<'} {b.found_by:28s} "
              f"{sp.best:.4f}/{sp.median:.4f}/{sp.worst:.4f} ({sp.distinct_optima})")
    print()
    print("default >= today at every controlled case:", "yes" if ok else "NO (marked <)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

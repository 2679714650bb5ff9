"""Benchmarks of issue 8: the workloads W1-W4 against the baselines of benchmarks/baselines.py, one table.

    python benchmarks/run.py [--quick] [--plot docs/img/performance.png] [--json FILE]

Workloads:

- W1: specs/mmst_table2.yaml as committed (8 CG heights x 1 step steer x 1 speed): ``rolldesign
  synth`` end to end (wall, median of 5) and its gain synthesis in-process.
- W2: 8 CG heights x all 7 maneuvers of the library x 7 speeds (16 .. 40 m/s), bisection on
  [0, 5000] to 0.5 N/(m/s^2), 10 s at 1 ms (benchmarks/bench_gains.py ``large_dict``).
- W3: a 10 x 10 x 10 grid (h 0.40 .. 0.85 m, k 36 .. 54 kN m/rad, c 3 .. 7.5 kN m s/rad: 1,000
  bank models and gains) with the paper's design set (1 step steer, 1 speed): ``synth`` end to
  end, peak resident set.
- W4: ``rolldesign --help`` and ``rolldesign validate specs/mmst_table2.yaml`` start-up.

For W1-W3 the synthesis runs in a child process (its own peak RSS), fast path first (after one
warm-up run that loads numba's cache), then in the same process the baselines on the same
workload: (1) python-control, one scenario at a time, on a seeded sample of the scenarios the
fast path simulated (scaled per scenario: the table says so), (2) the whole bisection on the
batched-numpy path, gains compared (W3 and --quick: estimated from a 300-step run of every
batch size, scaled to the steps the reference would run), (3) the FLOP limit. Ratios are
baseline time / fast-path time for the same simulations (for (3): fast / limit, "x slower").
Peak RSS comes from os.wait4 (CLI runs) or getrusage in the child. Timings are noisy on a
shared machine: the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

PY = sys.executable
CLI = [PY, "-c", "import sys; from rolldesign.cli import main; sys.argv[0] = 'rolldesign'; main()"]


# --------------------------------------------------------------------------- workloads
def paper_dict() -> dict:
    import yaml

    return yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())


def w3_dict() -> dict:
    d = paper_dict()
    d["name"] = "w3_grid1000"
    d["uncertainty"] = {
        "cg_height_m": {"from": 0.40, "to": 0.85, "step": 0.05},
        "roll_stiffness_nm_per_rad": {"from": 36000.0, "to": 54000.0, "step": 2000.0},
        "roll_damping_nms_per_rad": {"from": 3000.0, "to": 7500.0, "step": 500.0},
    }
    return d


def workload_dict(name: str) -> dict:
    from bench_gains import large_dict

    return {"W1": paper_dict, "W2": large_dict, "W3": w3_dict}[name]()


def spec_of(data: dict):
    from rolldesign.spec.schema import Spec

    return Spec.model_validate_json(json.dumps(data))


def machine() -> dict:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba
    import numpy

    return {"nproc": os.cpu_count(), "cpu": model, "python": platform.python_version(), "numpy": numpy.__version__,
            "numba": numba.__version__, "numba_threads": numba.get_num_threads(),
            "loadavg": [round(x, 2) for x in os.getloadavg()]}


# --------------------------------------------------------------------------- CLI runs (W1, W3, W4)
def run_cli(args: list[str], *, repeat: int, env: dict | None = None, cwd: Path = ROOT) -> dict:
    """Wall time and peak RSS of a CLI command, each run its own process (os.wait4 gives its
    rusage). Returns medians and the largest RSS."""
    walls, rss = [], []
    for _ in range(repeat):
        with tempfile.TemporaryFile() as err:
            t0 = time.perf_counter()
            p = subprocess.Popen(CLI + args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=err,
                                 env=None if env is None else {**os.environ, **env})
            _, status, ru = os.wait4(p.pid, 0)
            walls.append(time.perf_counter() - t0)
            p.returncode = os.waitstatus_to_exitcode(status)
            if p.returncode != 0:
                err.seek(0)
                raise RuntimeError(f"{' '.join(args)} failed ({p.returncode}): {err.read().decode()[-2000:]}")
        rss.append(ru.ru_maxrss / 1024.0)  # KiB -> MiB
    return {"wall_s": statistics.median(walls), "walls_s": [round(w, 3) for w in walls], "rss_mib": max(rss)}


# --------------------------------------------------------------------------- in-process synthesis (child)
class Recorder:
    """Wraps gains.simulate_batch: counts scenarios and integrated steps, times the calls and
    keeps every batch (for sampling the python-control baseline)."""

    def __init__(self, inner):
        self.inner = inner
        self.reset()

    def reset(self):
        self.calls = 0
        self.scenarios = 0
        self.steps = 0.0
        self.kernel_s = 0.0
        self.batches = []

    def __call__(self, plants, inputs, batch, **kw):
        t0 = time.perf_counter()
        res = self.inner(plants, inputs, batch, **kw)
        self.kernel_s += time.perf_counter() - t0
        self.calls += 1
        self.scenarios += batch.size
        self.steps += float(res.t_stop_s.sum() / inputs.time_step_s)
        self.batches.append((plants, inputs, batch, kw["settings"]))
        return res


def child_tune(name: str, repeat: int, n_pc: int, reference: str, peak: float) -> dict:
    import numpy as np

    import rolldesign.design.gains as gains
    from baselines import FLOPS_PER_STEP, python_control_peak
    from rolldesign.spec.grid import grid_points
    from rolldesign.model.vehicle import VehicleParams
    from rolldesign.sim.kernel import Batch, LoopSettings, simulate_batch, simulate_reference

    spec = spec_of(workload_dict(name))
    veh = VehicleParams.from_spec(spec.vehicle)
    pts = grid_points(spec)
    rec = Recorder(gains.simulate_batch)
    gains.simulate_batch = rec
    t0 = time.perf_counter()
    gains.tune_gains(spec, veh, pts)  # warm-up: numba's cache load
    warm = time.perf_counter() - t0
    times, sim_times = [], []
    for _ in range(repeat):
        rec.reset()
        t0 = time.perf_counter()
        fast = gains.tune_gains(spec, veh, pts)
        times.append(time.perf_counter() - t0)
        sim_times.append(rec.kernel_s)
    gains.simulate_batch = rec.inner
    out = {"workload": name, "points": len(pts), "design_set": len(gains.design_scenarios(spec)[0]),
           "first_call_s": warm, "fast_s": statistics.median(times), "fast_runs_s": [round(t, 3) for t in times],
           "calls": rec.calls, "scenarios": rec.scenarios, "steps": rec.steps, "sim_s": statistics.median(sim_times),
           "gains": [e.gain for e in fast.entries],
           "rss_fast_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    n_steps = rec.batches[0][1].n_steps

    # Baseline 2: the batched-numpy path on the same workload.
    if reference == "full":
        ref_rec = Recorder(gains.simulate_reference)
        gains.simulate_reference = ref_rec
        t0 = time.perf_counter()
        ref = gains.tune_gains_reference(spec, veh, pts)
        out["numpy_s"] = time.perf_counter() - t0
        gains.simulate_reference = ref_rec.inner
        out["numpy_sim_s"] = ref_rec.kernel_s
        out["numpy_how"] = "measured: whole bisection"
        ref_gains = [e.gain for e in ref.entries]
        out["gain_max_diff"] = max(abs(a - b) for a, b in zip(out["gains"], ref_gains))
        out["gains_identical"] = out["gains"] == ref_gains
    else:
        short = 300
        cost = {}
        for plants, inputs, batch, st in rec.batches:
            if batch.size in cost:
                continue
            sub_inputs = type(inputs)(road_wheel_rad=inputs.road_wheel_rad[:, : 2 * short + 1],
                                      constant_from_step=inputs.constant_from_step, time_step_s=inputs.time_step_s,
                                      n_steps=short)
            st_full = LoopSettings(st.activation_threshold_mps2, st.max_brake_force_n, st.speed_dynamics, math.inf, None)
            t0 = time.perf_counter()
            simulate_reference(plants, sub_inputs, batch, settings=st_full, stop_at_violation=False)
            cost[batch.size] = (time.perf_counter() - t0) / short
        # The reference loop runs until every scenario of a call has stopped: the whole horizon
        # whenever one grid point holds (every call of a bisection but the rarest).
        # Plus what the synthesis spends outside the simulator (certified bounds, checks).
        out["numpy_sim_s"] = sum(cost[b.size] * n_steps for _, _, b, _ in rec.batches)
        out["numpy_s"] = out["numpy_sim_s"] + out["fast_s"] - out["sim_s"]
        out["numpy_how"] = (f"estimated: per-step cost of each batch size over {short} steps x {n_steps} steps, "
                            "plus the synthesis outside the simulator")

    # Baseline 1: python-control on a seeded sample of the scenarios the fast path simulated.
    rng = np.random.default_rng(8)
    flat = [(i, j) for i, (_, _, b, _) in enumerate(rec.batches) for j in range(b.size)]
    picks = [flat[k] for k in rng.choice(len(flat), size=min(n_pc, len(flat)), replace=False)]
    scen, inputs, input_of = gains.design_scenarios(spec)
    profiles = {}
    for s, row in zip(scen, input_of):
        profiles[int(row)] = (spec.maneuvers[s.maneuver], s.fraction * spec.limits.max_steering_wheel_angle_deg)
    pc_walls, diffs = [], []
    for i, j in picks:
        plants, inp, b, st = rec.batches[i]
        p, row, v, k = int(b.plant[j]), int(b.steering[j]), float(b.speed_mps[j]), float(b.gain[j])
        man, amp = profiles[row]
        peak_pc, _, wall = python_control_peak(veh, pts[p].params, man, amp, spec.vehicle.steering_ratio, v, k, st,
                                               duration_s=spec.design.duration_s, time_step_s=spec.design.time_step_s)
        full = simulate_batch(plants, inp, Batch(np.array([p]), np.array([row]), np.array([v]), np.array([k])),
                              settings=LoopSettings(st.activation_threshold_mps2, st.max_brake_force_n,
                                                    st.speed_dynamics, math.inf, None), stop_at_violation=False)
        pc_walls.append(wall)
        diffs.append(abs(peak_pc - float(full.peak_ltr[0])))
    out["pc_per_scenario_s"] = statistics.median(pc_walls)
    out["pc_sample"] = len(picks)
    out["pc_peak_max_diff"] = max(diffs)
    # Every scenario the synthesis simulates, plus what it spends outside the simulator.
    out["python_control_sim_s"] = out["pc_per_scenario_s"] * out["scenarios"]
    out["python_control_s"] = out["python_control_sim_s"] + out["fast_s"] - out["sim_s"]

    # Baseline 3: the FLOP limit of the steps the fast path integrated.
    out["flops"] = FLOPS_PER_STEP * out["steps"]
    out["flop_limit_s"] = out["flops"] / peak
    return out


def child_scaling() -> dict:
    """Fast-path synthesis time against grid size, maneuvers and speeds (W2's design set)."""
    import numpy as np

    import rolldesign.design.gains as gains
    from bench_gains import ALL_MANEUVERS, large_dict
    from rolldesign.spec.grid import grid_points
    from rolldesign.model.vehicle import VehicleParams

    rec = Recorder(gains.simulate_batch)
    gains.simulate_batch = rec

    def timed(data):
        spec = spec_of(data)
        veh = VehicleParams.from_spec(spec.vehicle)
        pts = grid_points(spec)
        rec.reset()
        t0 = time.perf_counter()
        gains.tune_gains(spec, veh, pts)
        return {"s": time.perf_counter() - t0, "scenarios": rec.scenarios, "steps": rec.steps}

    timed(paper_dict())  # warm-up
    out = {"points": [], "maneuvers": [], "speeds": []}
    for n in (1, 2, 4, 8, 16, 32):
        d = large_dict()
        d["uncertainty"]["cg_height_m"] = [round(float(h), 6) for h in np.linspace(0.5, 0.85, n)] if n > 1 else [0.7]
        out["points"].append({"n": n, **timed(d)})
    names = list(ALL_MANEUVERS)
    for n in (1, 2, 4, 7):
        d = large_dict()
        d["design"]["maneuvers"] = names[:n]
        out["maneuvers"].append({"n": n, **timed(d)})
    speeds = [16.0, 20.0, 24.0, 28.0, 32.0, 36.0, 40.0]
    for n in (1, 2, 4, 7):
        d = large_dict()
        d["design"]["speeds_mps"] = speeds[-n:]
        out["speeds"].append({"n": n, **timed(d)})
    return out


def run_child(args: list[str]) -> dict:
    t0 = time.perf_counter()
    r = subprocess.run([PY, str(Path(__file__).resolve()), "--child", *args], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"child {args} failed:\n{r.stderr[-4000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["child_wall_s"] = time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------- report
def table(res: dict) -> str:
    """Ratios as "simulation / synthesis": the simulations alone (per scenario, what the issue's
    targets compare), and the whole gain synthesis (the same non-simulation work on both sides)."""
    rows = ["| workload | scenarios simulated | synthesis (s) | of it simulation (s) | scenarios/s | "
            "x faster than numpy RK4 (simulation / synthesis) | x faster than python-control (simulation / "
            "synthesis) | simulation / FLOP limit | CLI wall (s) | peak RSS (MiB) |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name in ("W1", "W2", "W3"):
        t = res["tune"][name]
        cli = res["cli"].get(name)
        est = "" if t["numpy_how"].startswith("measured") else " (est.)"
        wall = f"{cli['wall_s']:.2f}" if cli else "-"
        rss = cli["rss_mib"] if cli else t["rss_fast_mib"]
        rows.append(f"| {name} ({t['points']} points x {t['design_set']} scenarios) | {t['scenarios']:,} | "
                    f"{t['fast_s']:.3f} | {t['sim_s']:.3f} | {t['scenarios'] / t['fast_s']:,.0f} | "
                    f"{t['numpy_sim_s'] / t['sim_s']:,.0f} / {t['numpy_s'] / t['fast_s']:,.0f}{est} | "
                    f"{t['python_control_sim_s'] / t['sim_s']:,.0f} / {t['python_control_s'] / t['fast_s']:,.0f} "
                    f"(sampled) | {t['sim_s'] / t['flop_limit_s']:.1f} | {wall} | {rss:.0f} |")
    for key, label in (("W4 --help", "W4 `rolldesign --help`"), ("W4 validate", "W4 `rolldesign validate`")):
        c = res["cli"][key]
        rows.append(f"| {label} | - | - | - | - | - | - | - | {c['wall_s']:.3f} | {c['rss_mib']:.0f} |")
    return "\n".join(rows)


def notes(res: dict) -> str:
    out = []
    m = res["machine"]
    out.append(f"machine: {m['nproc']} cores, {m['cpu']}; numba {m['numba']} ({m['numba_threads']} threads), "
               f"numpy {m['numpy']}, Python {m['python']}; load average {res['loadavg_before']} before, "
               f"{res['loadavg_after']} after")
    out.append(f"peak single-core rate (dgemm, 1 thread): {res['peak_flops'] / 1e9:.1f} GFLOP/s; scalar multiply-add "
               f"loop: {res['scalar_flops'] / 1e9:.1f} GFLOP/s")
    for name in ("W1", "W2", "W3"):
        t = res["tune"][name]
        line = (f"{name}: fast {t['fast_s']:.3f} s (median of {t['fast_runs_s']}; first call {t['first_call_s']:.2f} s), "
                f"{t['calls']} simulator calls, {t['steps']:,.0f} scenario-steps ({t['sim_s']:.3f} s in the simulator); "
                f"numpy {t['numpy_s']:.1f} s, {t['numpy_sim_s']:.1f} s of it simulating ({t['numpy_how']}")
        if "gains_identical" in t:
            line += f"; gains identical: {t['gains_identical']}, largest difference {t['gain_max_diff']:g}"
        line += (f"); python-control {t['pc_per_scenario_s']:.3f} s per scenario (median of a sample of {t['pc_sample']}, "
                 f"scaled to {t['scenarios']:,} scenarios; peaks within {t['pc_peak_max_diff']:.1e} of the fast path); "
                 f"FLOP limit {t['flop_limit_s'] * 1e3:.1f} ms ({t['flops'] / 1e9:.2f} GFLOP)")
        out.append(line)
    for key, c in res["cli"].items():
        out.append(f"CLI {key}: {c['wall_s']:.3f} s median of {c['walls_s']}, peak RSS {c['rss_mib']:.0f} MiB")
    return "\n".join("- " + x for x in out)


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = res["scaling"]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for ax, key, label in zip(axes, ("points", "maneuvers", "speeds"),
                              ("grid points (CG heights)", "maneuvers", "design speeds")):
        n = [r["n"] for r in sc[key]]
        s = [r["s"] for r in sc[key]]
        ax.plot(n, s, "o-", label="tune_gains wall")
        base = sc[key][-1]
        ax.plot([0, base["n"]], [0, base["s"]], ":", color="gray", label="proportional")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
        for r in sc[key]:
            ax.annotate(f"{r['scenarios']:,}", (r["n"], r["s"]), textcoords="offset points", xytext=(3, -11), fontsize=7)
    axes[0].set_ylabel("s (fast path, 2 threads)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Cost of the gain synthesis vs the size of the design problem (W2 design set; labels: scenarios simulated)",
                 fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


# --------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="estimate the numpy baseline everywhere, fewer repeats")
    ap.add_argument("--plot", type=Path, help="write the scaling plot here (PNG)")
    ap.add_argument("--json", type=Path, help="write every number here")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, *rest = args.child
        out = (child_tune(rest[0], int(rest[1]), int(rest[2]), rest[3], float(rest[4])) if kind == "tune"
               else child_scaling())
        print(json.dumps(out))
        return

    res = {"loadavg_before": [round(x, 2) for x in os.getloadavg()], "cli": {}, "tune": {}}
    rep = 3 if args.quick else 5
    # CLI runs first: a child's peak RSS counts the parent's pages until it execs, so the parent
    # must not have imported numpy or numba yet.
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        res["cli"]["W4 --help"] = run_cli(["--help"], repeat=rep + 2)
        res["cli"]["W4 validate"] = run_cli(["validate", "specs/mmst_table2.yaml"], repeat=rep + 2)
        res["cli"]["W1"] = run_cli(["-q", "synth", "specs/mmst_table2.yaml", "--out", str(tmp / "w1")], repeat=rep)
        res["cli"]["W1, OPENBLAS_NUM_THREADS=1"] = run_cli(["-q", "synth", "specs/mmst_table2.yaml", "--out",
                                                            str(tmp / "w1b")], repeat=rep,
                                                           env={"OPENBLAS_NUM_THREADS": "1"})
        import yaml

        w3 = tmp / "w3_grid1000.yaml"
        w3.write_text(yaml.safe_dump(w3_dict(), sort_keys=False))
        res["cli"]["W3"] = run_cli(["-q", "synth", str(w3), "--out", str(tmp / "w3")], repeat=1 if args.quick else 2)
        res["cli"]["W3, OPENBLAS_NUM_THREADS=1"] = run_cli(["-q", "synth", str(w3), "--out", str(tmp / "w3b")], repeat=1,
                                                           env={"OPENBLAS_NUM_THREADS": "1"})
    from baselines import peak_flops_single_core, scalar_mul_add_rate

    res["machine"] = machine()
    res["peak_flops"] = peak_flops_single_core()
    res["scalar_flops"] = scalar_mul_add_rate()
    ref = "estimate" if args.quick else "full"
    res["tune"]["W1"] = run_child(["tune", "W1", str(rep), "4", ref, repr(res["peak_flops"])])
    res["tune"]["W2"] = run_child(["tune", "W2", "3", "8", ref, repr(res["peak_flops"])])
    res["tune"]["W3"] = run_child(["tune", "W3", "1", "4", "estimate", repr(res["peak_flops"])])
    res["scaling"] = run_child(["scaling"])
    res["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    print(table(res))
    print()
    print(notes(res))
    if args.plot:
        plot(res, args.plot)
        print(f"\nwrote {args.plot}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

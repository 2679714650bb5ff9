"""Benchmark of verify at fleet scale (issue 15, section 4): a fleet of generated variants of
specs/mmst_table2.yaml (mass, roll and yaw inertia and the CG range varied), verified in one
process and on a local dask cluster, with what a case costs and what the scheduler costs.

    python benchmarks/bench_fleet.py [--variants 4] [--points 4] [--workers 2] [--reduced]

Prints, as one JSON document on stdout (progress on stderr):

- the wall and CPU time of ``run_verify`` of every variant in this process, one after the other;
- the first variant's cases one at a time in this process (``run_cases``) against one run: what
  cutting the batch into cases costs;
- the wall time of ``fleet.verify_fleet`` on a local cluster of ``--workers`` processes (the
  cluster started beforehand, its start-up timed apart), and whether every ``verify_json`` is
  byte for byte the one-process run's;
- each case's compute time on the workers (dask's task stream: min, median, max, sum) and
  the bytes a case moves (the pickled design once per variant, the pickled one-case result);
- per variant, the merge task (on a worker: levers and traces over all cases, then the JSON and
  the plots) and ``verify_files`` alone in this process;
- the scheduler's overhead per task: trivial tasks submitted and gathered in bulk.

``--reduced`` verifies with a small search (the tests' budget) to check the script in a minute;
the default is the spec's own verify settings (the real per-case cost). The clock is read here,
never in rolldesign. docs/scale.md reports a run and extrapolates it.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the CLI does (rolldesign.cli.main)
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def variant_docs(n: int, points: int, reduced: bool) -> list[dict]:
    """``n`` variants of the paper's car: mass 1100 .. 1700 kg (inertias scaled with it, the yaw
    inertia a further +-10 %), the CG range 0.45 .. 0.825 m, its ends shifted per variant, ``points`` heights."""
    import yaml

    base = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    docs = []
    for k in range(n):
        f = k / max(n - 1, 1)
        doc = json.loads(json.dumps(base))
        doc["name"] = f"variant_{k:03d}"
        m = 1100.0 + 600.0 * f
        doc["vehicle"]["mass_kg"] = m
        doc["vehicle"]["roll_inertia_kgm2"] = round(400.0 * m / 1300.0, 1)
        doc["vehicle"]["yaw_inertia_kgm2"] = round(1200.0 * m / 1300.0 * (0.9 + 0.2 * ((k * 7) % 5) / 4), 1)
        lo = 0.45 + 0.025 * (k % 3)
        hi = 0.80 + 0.025 * (k % 2)  # (0.9 m: no gain up to gain_max holds the step at 34.4 m/s)
        doc["uncertainty"]["cg_height_m"] = [round(lo + (hi - lo) * j / max(points - 1, 1), 4) for j in range(points)]
        if reduced:
            doc["verify"] = {"controllers": ["proportional", "none"], "intervals": 60,
                             "search": {"population": 8, "generations": 4, "runs": 1, "knots": 12}}
        docs.append(doc)
    return docs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", type=int, default=4)
    ap.add_argument("--points", type=int, default=4, help="CG heights per variant")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--reduced", action="store_true", help="a small verify search (a quick check of the script)")
    ap.add_argument("--scheduler-tasks", type=int, default=1000)
    args = ap.parse_args()

    import yaml
    from distributed import Client, get_task_stream

    from rolldesign.analysis.fleet import Where, local_cluster, scheduler_overhead, verify_case, verify_fleet
    from rolldesign.analysis.verify import case_keys, run_cases, run_verify, verify_files, verify_json
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec

    def say(msg):
        print(f"bench_fleet: {msg}", file=sys.stderr, flush=True)

    import tempfile

    tmpdir = tempfile.TemporaryDirectory(prefix="bench_fleet_")  # the variant specs; removed at exit
    tmp = Path(tmpdir.name)
    designs = []
    t = time.perf_counter()
    for doc in variant_docs(args.variants, args.points, args.reduced):
        p = tmp / f"{doc['name']}.yaml"
        p.write_text(yaml.safe_dump(doc, sort_keys=False))
        ls = load_spec(p)
        designs.append(design(ls.spec, source_name=ls.source_name))
    t_design = time.perf_counter() - t
    n_cases = sum(len(case_keys(d)) for d in designs)
    say(f"{len(designs)} variants, {n_cases} cases, designed in {t_design:.1f} s")

    # Warm-up in this process (numba's kernel, cma, casadi imported; the NLP compiled or cached).
    run_verify(designs[0], only=[0])

    say("verify in this process ...")
    t, c = time.perf_counter(), time.process_time()
    inproc = [run_verify(d) for d in designs]
    wall_in, cpu_in = time.perf_counter() - t, time.process_time() - c
    json_in = [verify_json(r) for r in inproc]
    say(f"in process: {wall_in:.1f} s wall, {cpu_in:.1f} s CPU")

    # The cost of cutting the batch: the first variant's cases one at a time, in this process.
    t, c = time.perf_counter(), time.process_time()
    for j in range(len(case_keys(designs[0]))):
        run_cases(designs[0], [j])
    wall_one, cpu_one = time.perf_counter() - t, time.process_time() - c
    t, c = time.perf_counter(), time.process_time()
    run_verify(designs[0])
    wall_all, cpu_all = time.perf_counter() - t, time.process_time() - c
    say(f"first variant: {wall_all:.1f} s as one run, {wall_one:.1f} s one case at a time")
    t_files = []
    for r in inproc:
        t = time.perf_counter()
        verify_files(r)
        t_files.append(time.perf_counter() - t)

    say(f"local cluster of {args.workers} worker(s) ...")
    t = time.perf_counter()
    cluster = local_cluster(args.workers)  # as `verify --workers N` starts it
    client = Client(cluster)
    t_start = time.perf_counter() - t
    where = Where(scheduler=cluster.scheduler_address)
    try:
        # Warm the workers as this process was warmed (imports, numba, the NLP): one case each.
        client.gather([client.submit(verify_case, designs[0], 0, key=f"warm-{w}", workers=[w])
                       for w in client.scheduler_info()["workers"]])
        with get_task_stream(client) as ts:
            t = time.perf_counter()
            fleet = verify_fleet(designs, where)
            wall_fleet = time.perf_counter() - t
        same = [verify_json(f.result) for f in fleet] == json_in
        say(f"fleet: {wall_fleet:.1f} s wall, identical: {same}")
        compute, merge = [], []
        for task in ts.data:
            for ss in task["startstops"]:
                if ss["action"] == "compute" and "rolldesign-verify" in str(task["key"]):
                    compute.append(ss["stop"] - ss["start"])
                elif ss["action"] == "compute" and "rolldesign-merge" in str(task["key"]):
                    merge.append(ss["stop"] - ss["start"])
        overhead = scheduler_overhead(where, tasks=args.scheduler_tasks)
        say(f"scheduler: {overhead * 1e3:.2f} ms per trivial task")
    finally:
        client.close()
        cluster.close()

    one_case = run_cases(designs[0], [0])
    doc = {
        "variants": len(designs), "points_per_variant": args.points, "cases": n_cases, "reduced": args.reduced,
        "workers": args.workers, "cpus_of_this_machine": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
        "design_s_per_variant": t_design / len(designs),
        "in_process": {"wall_s": wall_in, "cpu_s": cpu_in, "cpu_s_per_case": cpu_in / n_cases},
        "first_variant_in_process": {"one_run_wall_s": wall_all, "one_run_cpu_s": cpu_all,
                                      "one_case_at_a_time_wall_s": wall_one, "one_case_at_a_time_cpu_s": cpu_one,
                                      "cases": len(case_keys(designs[0]))},
        "fleet": {"wall_s": wall_fleet, "cluster_start_s": t_start, "speedup": wall_in / wall_fleet,
                  "identical_verify_json": same},
        "case_compute_s": {"min": min(compute), "median": statistics.median(compute), "max": max(compute),
                           "sum": sum(compute), "n": len(compute)},
        "bytes": {"design_pickled": len(pickle.dumps(designs[0])),
                  "one_case_result_pickled": len(pickle.dumps(one_case))},
        # Per variant: the merge task on a worker (levers and traces over all cases, then the
        # plots), and verify_files alone in this process (the plots, matplotlib).
        "merge_task_s_per_variant": {"median": statistics.median(merge), "max": max(merge)},
        "verify_files_s_per_variant": statistics.mean(t_files),
        "scheduler_s_per_trivial_task": overhead,
    }
    print(json.dumps(doc, indent=2))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

"""verify at fleet scale (rolldesign/analysis/fleet.py, `verify --workers N` / `--scheduler`): the
same bytes in one process, on one worker, on two, and on a scheduler whose worker is killed in a
case; an unreachable scheduler is exit 2 with nothing written; a case raising on a worker is
exit 3 naming the case, without the worker's traceback; so is a case whose workers die every
time; a scheduler lost mid-run is exit 2 with nothing written. `harden --workers` (one verify
per round on one cluster) writes the same hardened spec and corpus as in one process. Each test
runs a reduced spec (two grid points, 60 OCP intervals, a budget of a few dozen samples) in well
under a minute."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("distributed")


def fleet_spec(tmp_path: Path, *, refine: str = "best", name: str = "fleet") -> Path:
    """The paper's car at two CG heights, proportional and uncontrolled, a small search."""
    doc = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    doc["name"] = name
    doc["uncertainty"]["cg_height_m"] = [0.5, 0.85]
    doc["verify"] = {"controllers": ["proportional", "none"], "starts": ["design_worst", "l1", "global"],
                     "refine": refine, "horizon_s": 3.0, "intervals": 60,
                     "search": {"population": 8, "generations": 4, "runs": 1, "knots": 12}}
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def tree(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def load_design(spec: Path):
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec

    ls = load_spec(spec)
    return design(ls.spec, source_name=ls.source_name)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """(spec, the in-process `verify` output tree, its exit code)."""
    tmp = tmp_path_factory.mktemp("fleet")
    spec = fleet_spec(tmp)
    r = run("verify", spec, "--out", tmp / "inproc")
    assert r.exit_code in (0, 1), r.output
    return spec, tree(tmp / "inproc"), r.exit_code


@pytest.mark.slow
def test_subsets_merge_into_the_full_run_byte_for_byte(tmp_path):
    from rolldesign.analysis.verify import case_keys, merge_results, run_cases, run_verify, verify_files, verify_json

    d = load_design(fleet_spec(tmp_path, refine="none"))
    full = run_verify(d)
    keys = case_keys(d)
    assert keys == tuple((c.point.index, c.speed_mps, c.controller) for c in full.cases) and len(keys) == 4
    single = [run_verify(d, only=[j]) for j in reversed(range(len(keys)))]  # any order
    merged = merge_results(d, single)
    assert verify_json(merged) == verify_json(full)
    assert verify_json(merge_results(d, [run_verify(d, only=[1, 2]), run_verify(d, only=[3, 0])])) == \
        verify_json(full)
    light = [run_cases(d, [j]) for j in range(len(keys))]  # (what the workers run: no trace, no lever)
    assert verify_files(merge_results(d, light)) == verify_files(full)  # the plots too (traces over all cases)
    with pytest.raises(ValueError, match="missing"):
        merge_results(d, single[1:])
    with pytest.raises(ValueError, match="twice"):
        merge_results(d, single + single[:1])
    with pytest.raises(ValueError, match="only"):
        run_verify(d, only=[4])


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_workers_write_the_same_bytes_as_one_process(reference, tmp_path, workers):
    spec, inproc, code = reference
    r = run("verify", spec, "--out", tmp_path / "out", "--workers", workers)
    assert r.exit_code == code, r.output
    assert tree(tmp_path / "out") == inproc
    # One heartbeat line per case, in case order whatever order the workers finished in.
    lines = [ln.split(" h=")[0] for ln in r.output.splitlines() if ln.startswith("verify: case ")]
    assert lines == [f"verify: case {n}/4" for n in range(1, 5)]


@pytest.mark.slow
def test_a_worker_killed_in_a_case_is_retried_with_the_same_result(reference, tmp_path):
    from distributed import Client

    from rolldesign.analysis.fleet import Where, local_cluster, verify_fleet
    from rolldesign.analysis.verify import verify_json

    spec, inproc, _ = reference
    d = load_design(spec)
    with local_cluster(2) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)  # {worker address: pid}
        out: dict = {}

        def fleet():
            try:
                out["results"] = verify_fleet([d], Where(scheduler=cluster.scheduler_address))
            except BaseException as exc:  # noqa: BLE001 - the assertion below names it
                out["error"] = exc

        th = threading.Thread(target=fleet)
        th.start()
        killed = None
        deadline = time.monotonic() + 60
        while killed is None and time.monotonic() < deadline and th.is_alive():
            busy = [a for a, ks in client.processing().items() if any("rolldesign-verify" in str(k) for k in ks)]
            if busy and busy[0] in pids:
                time.sleep(0.5)  # inside the case
                killed = pids[busy[0]]
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        th.join(180)
        assert killed is not None, "no case was seen running"
        assert "error" not in out, out.get("error")
        assert killed not in client.run(os.getpid).values()  # the nanny started a new worker
    (done,) = out["results"]
    assert verify_json(done.result) == inproc["fleet/verify.json"].decode()
    assert done.files == {k: (v.decode() if k.endswith(".json") else v) for k, v in inproc.items()}


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_an_unreachable_scheduler_is_exit_2_and_nothing_is_written(tmp_path):
    spec = fleet_spec(tmp_path, refine="none")
    address = f"tcp://127.0.0.1:{closed_port()}"
    t0 = time.monotonic()
    r = run("verify", spec, "--out", tmp_path / "out", "--scheduler", address)
    assert r.exit_code == 2, r.output
    assert f"cannot reach the dask scheduler at {address}" in r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "out").exists()
    assert time.monotonic() - t0 < 40  # a short connect timeout, not the default minute
    r = run("verify", spec, "--workers", 1, "--scheduler", address)
    assert r.exit_code == 2 and "not both" in r.output


def test_a_case_raising_is_a_value_naming_the_case(tmp_path, monkeypatch):
    """No cluster: what the worker's function returns when the case raises."""
    import rolldesign.analysis.verify as verify
    from rolldesign.analysis.fleet import verify_case
    from rolldesign.errors import DesignError

    d = load_design(fleet_spec(tmp_path, refine="none"))

    def boom(design, only, *, nlp):
        raise RuntimeError("casadi exploded")

    monkeypatch.setattr(verify, "run_cases", boom)
    err = verify_case(d, 2).error()
    assert err.exit_code == 3
    assert err.format() == "error: [verify] h=0.85 k=36000 c=5000, 34.4 m/s, proportional: RuntimeError: casadi " \
                           "exploded (on a dask worker)"

    def bad_input(design, only, *, nlp):
        raise DesignError("gains", "h=0.85: infeasible")

    monkeypatch.setattr(verify, "run_cases", bad_input)
    err = verify_case(d, 0).error()
    assert err.exit_code == 3 and err.format() == "error: [gains] h=0.85: infeasible"


@pytest.mark.slow
def test_a_case_raising_on_a_worker_is_exit_3_naming_spec_point_and_stage(tmp_path):
    from distributed import Client

    from rolldesign.analysis.fleet import local_cluster

    spec = fleet_spec(tmp_path, refine="none")

    def patch():  # on the worker: the case at h = 0.85 raises, as a solver might
        import rolldesign.analysis.verify as v

        real = v.run_cases

        def run_cases(design, only, *, nlp="auto"):
            if list(only) == [2]:
                raise RuntimeError("IPOPT: invalid number in NLP function evaluation")
            return real(design, only, nlp=nlp)

        v.run_cases = run_cases

    with local_cluster(1) as cluster, Client(cluster) as client:
        client.run(patch)
        r = run("verify", spec, "--out", tmp_path / "out", "--scheduler", cluster.scheduler_address)
    assert r.exit_code == 3, r.output
    (line,) = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    assert "fleet.yaml: [verify] h=0.85 k=36000 c=5000, 34.4 m/s, proportional: RuntimeError: IPOPT" in line
    assert "Traceback" not in r.output
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_synth_on_workers_writes_the_same_files_and_locates_a_failing_design(tmp_path):
    specs = [ROOT / "specs" / "mmst_table2.yaml", ROOT / "specs" / "lmi_bus.yaml"]
    assert run("synth", *specs, "--out", tmp_path / "a").exit_code == 0
    r = run("synth", *specs, "--out", tmp_path / "b", "--workers", 2)
    assert r.exit_code == 0, r.output
    assert tree(tmp_path / "b") == tree(tmp_path / "a") and len(tree(tmp_path / "a")) == 8
    # A design that fails on a worker (no gain up to 100 holds h = 0.85 m) reads as in one process.
    doc = yaml.safe_load(specs[0].read_text())
    doc["name"] = "bad"
    doc["uncertainty"]["cg_height_m"] = [0.5, 0.85]
    doc["design"]["bisection"]["gain_max"] = 100.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc, sort_keys=False))
    here = run("synth", bad, "--out", tmp_path / "c")
    there = run("synth", bad, "--out", tmp_path / "c", "--workers", 1)
    assert here.exit_code == there.exit_code == 3, there.output
    errors = [[ln for ln in x.output.splitlines() if ln.startswith("error: ")] for x in (here, there)]
    assert errors[0] == errors[1] and "[gains]" in errors[0][0] and "bad.yaml" in errors[0][0]
    assert not (tmp_path / "c").exists()


def test_dask_is_imported_only_when_used():
    import subprocess
    import sys

    code = ("import sys, rolldesign.cli, rolldesign.analysis.fleet, rolldesign.analysis.verify; "
            "print('dask' in sys.modules, 'distributed' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def harden_spec(tmp_path: Path) -> Path:
    """A harden that takes 3 rounds in some 10 s in one process: the paper's car at two CG heights,
    the |a_y| law at 3 m/s^2 (no threshold co-design needed), a short coarse design simulation
    (5 s at 2 ms), proportional only, a small global search without refinement."""
    doc = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    doc["name"] = "small"
    doc["uncertainty"]["cg_height_m"] = [0.5, 0.85]
    doc["controller"]["activation_threshold_mps2"] = 3.0
    doc["design"]["duration_s"] = 5.0
    doc["design"]["time_step_s"] = 0.002
    doc["verify"] = {"controllers": ["proportional"], "starts": ["design_worst", "l1", "global"], "refine": "none",
                     "horizon_s": 3.0, "intervals": 150,
                     "search": {"population": 12, "generations": 8, "runs": 1, "knots": 16}}
    tmp_path.mkdir(parents=True, exist_ok=True)
    p = tmp_path / "small.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


@pytest.mark.slow
def test_harden_on_workers_writes_the_same_bytes_on_one_cluster_for_every_round(tmp_path, monkeypatch):
    import rolldesign.analysis.fleet as fleet

    harden_spec(tmp_path / "a")
    harden_spec(tmp_path / "b")
    monkeypatch.chdir(tmp_path / "a")  # (relative paths: the lines naming the files written are the same)
    here = run("harden", "small.yaml", "--rounds", 4)
    assert here.exit_code == 0, here.output
    assert "harden: round 3:" in here.stdout  # (several rounds: the cluster serves each)
    started = []
    real = fleet.local_cluster

    def counted(workers):
        started.append(real(workers))
        return started[-1]

    monkeypatch.setattr(fleet, "local_cluster", counted)
    monkeypatch.chdir(tmp_path / "b")
    there = run("harden", "small.yaml", "--rounds", 4, "--workers", 2)
    assert there.exit_code == 0, there.output
    assert tree(tmp_path / "b") == tree(tmp_path / "a")  # the hardened spec, its corpus (and the input spec)
    assert there.stdout == here.stdout  # the rounds, the trade-off table, what was written
    assert len(started) == 1 and started[0].status.name == "closed"  # opened once, closed at the end
    # Each round's heartbeat, in case order.
    lines = [ln.split(" h=")[0] for ln in there.stderr.splitlines() if ln.startswith("verify: case ")]
    assert lines == ["verify: case 1/2", "verify: case 2/2"] * 3


def test_harden_takes_workers_or_a_scheduler_not_both(tmp_path):
    r = run("harden", harden_spec(tmp_path), "--workers", 1, "--scheduler", "tcp://127.0.0.1:1")
    assert r.exit_code == 2 and "error: harden: give --workers N or --scheduler ADDRESS, not both" in r.output
    r = run("harden", harden_spec(tmp_path), "--workers", 0)
    assert r.exit_code == 2 and "--workers" in r.output


@pytest.mark.slow
def test_harden_with_an_unreachable_scheduler_is_exit_2_and_nothing_is_written(tmp_path):
    spec = harden_spec(tmp_path)
    address = f"tcp://127.0.0.1:{closed_port()}"
    t0 = time.monotonic()
    r = run("harden", spec, "--scheduler", address)
    assert r.exit_code == 2, r.output
    (line,) = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    # (before any design: the cluster is opened first; not located in the spec, which is not the cause)
    assert line == f"error: cannot reach the dask scheduler at {address} (no answer within 5 s); nothing was written"
    assert "Traceback" not in r.output and "harden: round" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.yaml"]
    assert time.monotonic() - t0 < 40


@pytest.mark.slow
def test_a_case_whose_workers_die_every_time_is_exit_3_naming_it(tmp_path):
    """A case that kills its worker (as running out of memory would) on a scheduler that allows
    no deaths (``distributed.scheduler.allowed-failures`` 0: the first is final; by default dask
    reruns it on another worker up to 3 times): KilledWorker, reported as the case's failure."""
    import dask
    from distributed import Client

    from rolldesign.analysis.fleet import local_cluster

    spec = fleet_spec(tmp_path, refine="none")

    def patch():  # on the workers present (the nanny's restarted ones run the real case)
        import rolldesign.analysis.verify as v

        real = v.run_cases

        def run_cases(design, only, *, nlp="auto"):
            if list(only) == [0]:
                os._exit(1)
            return real(design, only, nlp=nlp)

        v.run_cases = run_cases

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with local_cluster(2) as cluster, Client(cluster) as client:
            client.run(patch)
            r = run("verify", spec, "--out", tmp_path / "out", "--scheduler", cluster.scheduler_address)
    assert r.exit_code == 3, r.output
    (line,) = [ln for ln in r.output.splitlines() if ln.startswith("error: ")]
    # Case 0 is the first in case order: named first whichever other cases its worker held.
    assert line.startswith("error: ") and "fleet.yaml: [verify] h=0.5 k=36000 c=5000, 34.4 m/s, proportional: the " \
                                          "workers running it died every time it was tried (out of memory?)" in line
    assert "Traceback" not in r.output and "KilledWorker" not in r.output
    assert not (tmp_path / "out").exists()


def start_scheduler(tmp_path: Path):
    """A dask scheduler and one worker, each a process of its own: (scheduler, worker, address)."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    info = tmp_path / "scheduler.json"
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
                              "0", "--no-dashboard", "--scheduler-file", str(info)], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    address = None
    while address is None and time.monotonic() < deadline:
        try:
            address = json.loads(info.read_text())["address"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.1)
    assert address is not None, "the scheduler did not start"
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--nthreads", "1", "--no-nanny",
                               "--no-dashboard", address], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return sched, worker, address


@pytest.mark.slow
@pytest.mark.parametrize("command, stream, cue", [
    ("verify", "stderr", "case(s) to search"),  # while the cases run
    ("harden", "stderr", "case(s) to search"),  # while round 1's cases run
    ("harden", "stdout", "harden: round 1:"),  # between rounds: round 2's cases submitted to a lost scheduler
], ids=["verify", "harden-in-a-round", "harden-between-rounds"])
def test_a_scheduler_lost_mid_run_is_exit_2_and_nothing_is_written(tmp_path, command, stream, cue):
    """The scheduler process killed during the run: the client's futures are cancelled, which the
    CLI reports as the lost scheduler (exit 2, one line; in a process of its own, so that what
    distributed logs on stderr is seen too)."""
    spec = fleet_spec(tmp_path, refine="none") if command == "verify" else harden_spec(tmp_path)
    sched, worker, address = start_scheduler(tmp_path)
    cli = None
    try:
        args = ["--out", str(tmp_path / "out")] if command == "verify" else []
        cli = subprocess.Popen([sys.executable, "-c", "from rolldesign.cli import main; main()", command, str(spec),
                                *args, "--scheduler", address], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=tmp_path)
        seen = []
        for ln in getattr(cli, stream):
            seen.append(ln)
            if cue in ln:
                break
        assert any(cue in ln for ln in seen), "".join(seen)
        time.sleep(0.5 if stream == "stderr" else 0.0)
        sched.kill()
        t0 = time.monotonic()
        out, err = cli.communicate(timeout=120)
        assert time.monotonic() - t0 < 30  # (the client's reconnection attempts: 5 s)
    finally:
        for proc in (cli, worker, sched):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert cli.returncode == 2, err
    errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert errors == [f"error: lost the dask scheduler at {address} during the run (the connection to it closed); "
                      "nothing was written"], err
    assert "Traceback" not in err and "ERROR" not in err
    assert not (tmp_path / "out").exists() and not list(tmp_path.glob("*hardened*"))


@pytest.mark.slow
def test_ctrl_c_in_harden_on_workers_ends_the_cluster_too(tmp_path):
    """SIGINT while a round's cases run on a local cluster: exit 130, the one `interrupted` line,
    nothing written, and no process of the cluster left (its workers exit with their parent)."""
    import psutil

    spec = harden_spec(tmp_path)
    cli = subprocess.Popen([sys.executable, "-c", "from rolldesign.cli import main; main()", "harden", str(spec),
                            "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        for ln in cli.stderr:
            if "case(s) to search" in ln:
                break
        kids = psutil.Process(cli.pid).children(recursive=True)
        assert len(kids) >= 2  # the workers (and multiprocessing's resource tracker)
        cli.send_signal(signal.SIGINT)
        _, err = cli.communicate(timeout=60)
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait()
    assert cli.returncode == 130
    assert err.strip().splitlines()[-1:] == ["interrupted; nothing was written"]  # (no warning after it)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(k.is_running() and k.status() != psutil.STATUS_ZOMBIE for k in kids):
        time.sleep(0.2)
    assert not [k.pid for k in kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.yaml"]

"""verify at fleet scale (rolldesign/analysis/fleet.py, `verify --workers N` / `--scheduler`): the
same bytes in one process, on one worker, on two, and on a scheduler whose worker is killed in a
case; an unreachable scheduler is exit 2 with nothing written; a case raising on a worker is
exit 3 naming the case, without the worker's traceback. Each test runs a reduced spec (two grid
points, 60 OCP intervals, a budget of a few dozen samples) in well under a minute."""

from __future__ import annotations

import os
import signal
import socket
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

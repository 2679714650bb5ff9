"""The command line through typer's CliRunner: exit codes, messages, nothing written on failure,
and the golden-file check on the committed generated/ folder."""

from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from rolldesign import __version__
from rolldesign.cli import app

from .helpers import ROOT, spec_text

runner = CliRunner()
SPECS = sorted((ROOT / "specs").glob("*.yaml"))


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0 and __version__ in r.output
    for cmd in ([], ["synth"], ["check"], ["validate"], ["init"]):
        r = run(*cmd, "-h")
        assert r.exit_code == 0, cmd
        assert "Example" in r.output or "Examples" in r.output


def test_validate_ok_and_bad(tmp_path):
    r = run("validate", *SPECS)
    assert r.exit_code == 0, r.output
    bad = tmp_path / "bad.yaml"
    bad.write_text(spec_text("mmst_table2").replace("mass_kg: 1300", "mass_kg: -1300"))
    r = run("validate", bad)
    assert r.exit_code == 2
    assert "vehicle.mass_kg" in r.output and "-1300" in r.output and "Traceback" not in r.output
    assert f"{bad}:" in r.output  # file (and line) named


def test_golden_check_passes_on_committed_artifacts():
    r = run("check", *SPECS, "--out", ROOT / "generated")
    assert r.exit_code == 0, r.output


def test_synth_over_the_committed_artifacts_changes_no_byte(tmp_path):
    # Regenerating on any machine (other BLAS kernels) makes no git diff: files whose content is
    # the same within floating-point noise are left as they are (issue 11).
    out = tmp_path / "gen"
    shutil.copytree(ROOT / "generated", out)
    r = run("synth", *SPECS, "--out", out)
    assert r.exit_code == 0, r.output
    for f in (ROOT / "generated").rglob("*"):
        if f.is_file():
            assert (out / f.relative_to(ROOT / "generated")).read_bytes() == f.read_bytes(), f


def test_fresh_synth_means_what_is_committed(tmp_path):
    r = run("synth", *SPECS, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    # the committed files, checked against the spec with the fresh ones' noise model
    r = run("check", *SPECS, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*.*")) == sorted(
        p.relative_to(ROOT / "generated") for p in (ROOT / "generated").rglob("*.*"))


def test_check_fails_with_diff_when_spec_changes(tmp_path):
    out = tmp_path / "gen"
    shutil.copytree(ROOT / "generated", out)
    spec = tmp_path / "lmi_bus.yaml"
    spec.write_text(spec_text("lmi_bus").replace("roll_inertia_kgm2: 358.2", "roll_inertia_kgm2: 360.0"))
    r = run("check", spec, "--out", out)
    assert r.exit_code == 1
    assert "stale:" in r.output and "@@" in r.output and "rolldesign synth" in r.output


def test_check_missing_and_rtol(tmp_path):
    spec = ROOT / "specs" / "lmi_bus.yaml"
    r = run("check", spec, "--out", tmp_path)
    assert r.exit_code == 1 and "missing" in r.output
    assert run("synth", spec, "--out", tmp_path).exit_code == 0
    js = tmp_path / "lmi_bus" / "lmi_bus.json"
    text = js.read_text()
    # Perturb one number in its last digits: byte check fails, a loose --rtol passes.
    import json

    d = json.loads(text)
    d["vehicle"]["mass_kg"] = d["vehicle"]["mass_kg"] * (1 + 1e-12)
    js.write_text(json.dumps(d, sort_keys=True, indent=2) + "\n")
    assert run("check", spec, "--out", tmp_path).exit_code == 1
    assert run("check", spec, "--out", tmp_path, "--rtol", "1e-9").exit_code == 0


def test_bad_spec_writes_nothing(tmp_path):
    good = ROOT / "specs" / "lmi_bus.yaml"
    bad = tmp_path / "bad.yaml"
    bad.write_text(spec_text("lmi_bus").replace("name: lmi_bus", "name: int"))
    out = tmp_path / "out"
    r = run("synth", good, bad, "--out", out)
    assert r.exit_code == 2 and "name" in r.output
    assert not out.exists()


def test_init_writes_a_valid_spec(tmp_path):
    p = tmp_path / "my_car.yaml"
    r = run("init", p)
    assert r.exit_code == 0, r.output
    assert run("validate", p).exit_code == 0
    assert "\nname: my_car\n" in p.read_text()  # named after the file, not the bundled spec
    q = tmp_path / "my-car.yaml"  # not a C identifier: the example's name is kept
    assert run("init", q).exit_code == 0 and "\nname: mmst_table2\n" in q.read_text()
    assert run("init", p).exit_code == 2  # refuses to overwrite
    assert run("init", p, "--force").exit_code == 0


def test_no_specs_found(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = run("synth")
    assert r.exit_code == 2 and "no SPEC" in r.output


def test_debug_shows_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\n")
    r = runner.invoke(app, ["--debug", "validate", str(bad)])
    assert r.exit_code != 0 and r.exception is not None


def test_global_flags_anywhere():
    from rolldesign.cli import hoist_global_flags

    assert hoist_global_flags(["synth", "-q", "a.yaml"]) == ["-q", "synth", "a.yaml"]
    assert hoist_global_flags(["validate", "--debug", "x", "--", "-q"]) == ["--debug", "validate", "x", "--", "-q"]

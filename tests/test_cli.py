"""The command line through typer's CliRunner: exit codes, messages, nothing written on failure,
and the golden-file check on the committed generated/ folder."""

from __future__ import annotations

import re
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


@pytest.mark.slow
def test_golden_check_passes_on_committed_artifacts():
    r = run("check", *SPECS, "--out", ROOT / "generated")
    assert r.exit_code == 0, r.output


@pytest.mark.slow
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


@pytest.mark.slow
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


# --------------------------------------------------------------------------- issue 14, item 8
def test_help_lists_the_commands_in_workflow_order_with_an_example_each():
    r = run("--help")
    assert r.exit_code == 0
    commands = r.output.split("Commands:")[1].split()
    listed = [w for w in commands if w in {c.name or c.callback.__name__ for c in app.registered_commands}]
    workflow = ["init", "validate", "synth", "check", "simulate", "verify", "harden", "report", "diff", "schema"]
    assert listed[: len(workflow)] == workflow
    examples = r.output.split("Options:")[0]
    for name in workflow:
        assert f"  rolldesign {name}" in examples, name  # one example line per command
        sub = run(name, "-h")
        assert sub.exit_code == 0 and "Example" in sub.output, name


def test_shell_completion_is_enabled():
    r = runner.invoke(app, ["--show-completion", "bash"], prog_name="rolldesign")
    assert r.exit_code == 0
    assert "_ROLLDESIGN_COMPLETE=complete_bash" in r.output and "complete -o default -F _rolldesign_completion" in r.output
    assert "--install-completion" in run("--help").output
    # What the shell runs on <TAB>: the completion environment-variable protocol.
    env = {"_ROLLDESIGN_COMPLETE": "complete_bash", "COMP_WORDS": "rolldesign sy", "COMP_CWORD": "1"}
    r = runner.invoke(app, [], env=env, prog_name="rolldesign")
    assert r.exit_code == 0 and r.output.split() == ["synth"]
    env = {"_ROLLDESIGN_COMPLETE": "complete_bash", "COMP_WORDS": "rolldesign check --r", "COMP_CWORD": "2"}
    r = runner.invoke(app, [], env=env, prog_name="rolldesign")
    assert r.output.split() == ["--rtol"]


# A commented-out block of the init template: a line `<indent># key: ...` and the lines after it
# that continue it one level deeper (`<indent>#   ...`). Explanations never start with `key:`.
_BLOCK_START = re.compile(r"^(\s*)# ([a-z_][a-z0-9_]*):(\s|$)")


def _commented_blocks(lines: list[str]) -> list[tuple[int, int, str]]:
    """(first line, end line, key) of every outermost commented-out block."""
    blocks, i = [], 0
    while i < len(lines):
        m = _BLOCK_START.match(lines[i])
        if not m:
            i += 1
            continue
        j = i + 1
        while j < len(lines) and lines[j].startswith(m.group(1) + "#  "):
            j += 1
        blocks.append((i, j, m.group(2)))
        i = j
    return blocks


def _uncommented(lines: list[str], block: tuple[int, int, str]) -> str:
    i, j, _ = block
    indent = _BLOCK_START.match(lines[i]).group(1)
    return "".join(lines[:i] + [indent + line[len(indent) + 2:] for line in lines[i:j]] + lines[j:])


def test_init_template_loads_with_each_commented_block_uncommented():
    from rolldesign.spec.loader import init_spec_text, load_spec_text

    text = init_spec_text()
    lines = text.splitlines(keepends=True)
    base = load_spec_text(text, "init.yaml").spec
    blocks = _commented_blocks(lines)
    keys = [k for _, _, k in blocks]
    for needed in ("activation", "plausible", "bisection", "on_infeasible", "ltr_margin", "settle_tolerance",
                   "sliding_mode", "verify", "sine", "fishhook", "rise_time_s"):
        assert needed in keys, needed
    for block in blocks:
        spec = load_spec_text(_uncommented(lines, block), "init.yaml").spec  # raises if it does not load
        if block[2] not in ("sine", "double_lane_change", "fishhook", "sine_with_dwell", "j_turn", "activation",
                            "sliding_mode"):
            assert spec == base, block  # the values shown are the defaults
    # The LMI design is one line away.
    (one_line,) = [b for b in blocks if b[2] == "sliding_mode" and b[1] == b[0] + 1]
    assert load_spec_text(_uncommented(lines, one_line), "init.yaml").spec.sliding_mode.enabled


def test_init_template_shows_every_spec_key():
    import typing

    from pydantic import BaseModel

    from rolldesign.spec import schema as spec_mod
    from rolldesign.spec.loader import init_spec_text

    def models_in(annotation):
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield annotation
            return
        for arg in typing.get_args(annotation):
            yield from models_in(arg)

    keys, seen = set(), set()

    def walk(model):
        if model in seen:
            return
        seen.add(model)
        for name, field in model.model_fields.items():
            if model is spec_mod.Spec and name == "verification":
                continue  # written by `rolldesign harden`, not by hand
            if (field.json_schema_extra or {}).get(spec_mod.LOADER_FILLED):
                continue  # filled in by the loader, never written
            keys.add(field.alias or name)
            for sub in models_in(field.annotation):
                walk(sub)

    walk(spec_mod.Spec)
    text = init_spec_text()
    missing = sorted(k for k in keys if not re.search(rf"(?<![\w-]){re.escape(k)}:", text))
    assert not missing, f"keys the init template does not show: {missing}"
    assert all(len(line) <= 100 for line in text.splitlines())

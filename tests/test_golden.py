"""Golden files by meaning (issue 11): `check` passes where results differ only by floating-point
noise (another CPU's BLAS kernels) and fails on every change of meaning; `synth` leaves files
that mean the same untouched."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.design.compose import design
from rolldesign.emit import emit_all
from rolldesign.emit.cformat import c_float
from rolldesign.emit.noise import noise_model
from rolldesign.emit.golden import _COMMENT_RE, _code_literals, _strip_prefix, compare
from rolldesign.spec.loader import load_spec

ROOT = Path(__file__).resolve().parents[1]
SPECS = ("mmst_table2", "lmi_bus")


@pytest.fixture(scope="module")
def built():
    """{spec name: (files, noise model)} of the bundled specs, designed in this process."""
    out = {}
    for name in SPECS:
        ls = load_spec(ROOT / "specs" / f"{name}.yaml")
        d = design(ls.spec, source_name=ls.source_name)
        out[name] = (emit_all(d), noise_model(d))
    return out


def _tables_rel(files: dict, name: str) -> str:
    """The artifact that defines the tables: N/N.c (output.c_layout: split, the default) or
    N/N.h (header_only)."""
    return f"{name}/{name}.c" if f"{name}/{name}.c" in files else f"{name}/{name}.h"


def _floats(o, path=""):
    if isinstance(o, dict):
        for k in sorted(o):
            yield from _floats(o[k], f"{path}.{k}" if path else k)
    elif isinstance(o, list):
        for x in o:
            yield from _floats(x, f"{path}[]")
    elif isinstance(o, float):
        yield path


@pytest.mark.parametrize("name", SPECS)
def test_every_number_has_an_allowance(built, name):
    files, model = built[name]
    paths = set(_floats(json.loads(files[f"{name}/{name}.json"])))
    assert paths and not [p for p in sorted(paths) if model.for_json(p) is None]
    symbols = set()
    for rel in {f"{name}/{name}.h", _tables_rel(files, name)}:
        code = _COMMENT_RE.sub("", files[rel])
        symbols |= {_strip_prefix(lit.symbol, name) for lit in _code_literals(code) if lit.value is not None}
    assert {"bank_ad", "sample_time_s"} <= symbols
    assert not [s for s in sorted(symbols) if model.for_symbol(s) is None]


# --------------------------------------------------------------------------- changes of meaning
def _json_edit(text: str, edit) -> str:
    d = json.loads(text)
    edit(d)
    return json.dumps(d, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=True) + "\n"


def _judge(built, name, suffix, on_disk):
    files, model = built[name]
    rel = f"{name}/{name}.{suffix}"
    return compare(rel, on_disk, files[rel], model)


def test_a_gain_moved_by_one_bisection_tolerance_is_caught(built):
    name = "mmst_table2"
    files, model = built[name]
    tol = 0.5  # design.bisection.tolerance of the bundled spec

    def bump(d):
        d["gains"]["entries"][3]["gain"] += tol

    c = _judge(built, name, "json", _json_edit(files[f"{name}/{name}.json"], bump))
    assert not c.same and [m.where for m in c.moved] == ["gains.entries[3].gain"]
    assert c.moved[0].kind == "bisection" and "x its allowance" in c.moved[0].text()
    # the same in the C gain table (N.c, or N.h when header-only)
    rel = _tables_rel(files, name)
    h = files[rel]
    gain = json.loads(files[f"{name}/{name}.json"])["gains"]["entries"][3]["gain"]
    lit = c_float(gain, "float")
    i = h.index("_gain[MMST_TABLE2_N_MODELS]")
    j = h.index(lit, i)
    c = compare(rel, h[:j] + c_float(gain + tol, "float") + h[j + len(lit):], h, model)
    assert not c.same and c.moved[0].where.endswith("mmst_table2_gain") and c.moved[0].kind == "bisection"
    assert "TABLE_CRC32" in c.structure  # and the file's CRC no longer matches its tables


def test_a_changed_spec_value_is_caught(built):
    name = "mmst_table2"
    files, _ = built[name]

    def mass(d):
        d["vehicle"]["mass_kg"] = float(np.nextafter(d["vehicle"]["mass_kg"], 2e3))  # one ulp

    c = _judge(built, name, "json", _json_edit(files[f"{name}/{name}.json"], mass))
    assert [m.where for m in c.moved] == ["vehicle.mass_kg"] and c.moved[0].kind == "exact"

    def sha(d):
        d["spec"]["sha256"] = "0" + d["spec"]["sha256"][1:]

    c = _judge(built, name, "json", _json_edit(files[f"{name}/{name}.json"], sha))
    assert c.structure and "spec.sha256" in c.structure


def _p_allowance(built):
    files, model = built["lmi_bus"]
    p = json.loads(files["lmi_bus/lmi_bus.json"])["sliding_mode"]["scheduled"]["points"][2]["p"]
    scale = max(abs(x) for row in p for x in row)
    return model.for_json("sliding_mode.scheduled.points[].p[][]").limit(scale)


@pytest.mark.parametrize("factor, caught", [(0.1, False), (0.9, False), (1.5, True), (10.0, True)])
def test_p_moved_beyond_its_allowance_is_caught(built, factor, caught):
    files, _ = built["lmi_bus"]
    allowed = _p_allowance(built)

    def move(d):
        d["sliding_mode"]["scheduled"]["points"][2]["p"][1][1] += factor * allowed

    c = _judge(built, "lmi_bus", "json", _json_edit(files["lmi_bus/lmi_bus.json"], move))
    assert c.structure is None
    assert (not c.same) == caught
    if caught:
        assert [m.where for m in c.moved] == ["sliding_mode.scheduled.points[2].p[1][1]"]
        assert c.moved[0].kind == "lmi"


def test_structure_and_printed_numbers(built):
    name = "mmst_table2"
    h = built[name][0][f"{name}/{name}.h"]
    # a word of a comment
    assert _judge(built, name, "h", h.replace("row-major", "col-major", 1)).structure
    # a symbol
    assert _judge(built, name, "h", h.replace("mmst_table2_bank_bd", "mmst_table2_bank_b", 1)).structure
    # an integer (a dimension)
    assert _judge(built, name, "h", h.replace("MMST_TABLE2_N_MODELS 8", "MMST_TABLE2_N_MODELS 9")).structure
    # a number printed rounded in a comment (the gain table's): one unit of its last digit is
    # noise, two are not
    files, model = built[name]
    rel = _tables_rel(files, name)
    t = files[rel]
    m = re.search(r"peak \|LTR\| (\d\.\d{4})", t)
    x = m.group(1)
    for step, same in ((1, True), (2, False)):
        y = f"{float(x) + step * 1e-4:.4f}"
        c = compare(rel, t[:m.start(1)] + y + t[m.end(1):], t, model)
        assert c.structure is None and c.same == same, (x, y, c)


def test_t_peak_may_move_by_one_time_step(built):
    name = "mmst_table2"
    text = built[name][0][f"{name}/{name}.json"]
    for steps, same in ((1, True), (3, False)):
        def move(d):
            d["gains"]["entries"][0]["binding_scenario"]["t_peak_s"] += steps * 0.001
        assert _judge(built, name, "json", _json_edit(text, move)).same == same


# --------------------------------------------------------------------------- other CPUs' kernels
_MAIN = "import sys; from rolldesign.cli import main; sys.argv[0] = 'rolldesign'; main()"
CORETYPES = ("Prescott", "Nehalem", "Sandybridge", "Haswell", "SkylakeX")


def _synth_under(coretype: str, out: Path) -> tuple[int, str]:
    env = dict(os.environ, OPENBLAS_CORETYPE=coretype, OPENBLAS_VERBOSE="2", PYTHONHASHSEED="0")
    env.pop("OPENBLAS_L2_SIZE", None)  # set together with a coretype on some hosts
    p = subprocess.run([sys.executable, "-c", _MAIN, "-q", "synth",
                        *(str(ROOT / "specs" / f"{n}.yaml") for n in SPECS), "--out", str(out)],
                       env=env, capture_output=True, text=True, cwd=ROOT)
    return p.returncode, p.stdout + p.stderr


@pytest.mark.slow
def test_artifacts_of_other_cpu_kernels_mean_the_same(built, tmp_path):
    """Every OpenBLAS kernel this CPU can run gives artifacts that `check` accepts against the
    committed generated/, while their bytes do differ for some (the test is not vacuous)."""
    ran, differed = [], []
    for ct in CORETYPES:
        out = tmp_path / ct
        rc, log = _synth_under(ct, out)
        if rc == -signal.SIGILL or "Illegal instruction" in log:
            continue  # this CPU cannot run that kernel
        assert rc == 0, log
        # (numpy and scipy each load an OpenBLAS; each says which kernel it picked)
        cores = {c.lower() for c in re.findall(r"Core: (\w+)", log)}
        assert ct.lower() in cores, (ct, log[:400])
        ran.append(ct)
        for name in SPECS:
            files, model = built[name]
            for rel, text in files.items():
                got = (out / rel).read_text()
                committed = (ROOT / "generated" / rel).read_text()
                assert compare(rel, got, text, model).same, (ct, rel, compare(rel, got, text, model))
                assert compare(rel, committed, got, model).same, (ct, rel)
                if got != text:
                    differed.append((ct, rel))
    assert len(ran) >= 3, f"only {ran} of {CORETYPES} run on this CPU"
    assert differed, "no kernel changed a byte: the comparison by meaning was not exercised"
    print(f"\nkernels run: {ran}; files that differ in bytes but not in meaning: {len(differed)}")


@pytest.mark.slow
def test_check_passes_under_another_kernel():
    env = dict(os.environ, OPENBLAS_CORETYPE="Prescott")
    env.pop("OPENBLAS_L2_SIZE", None)
    p = subprocess.run([sys.executable, "-c", _MAIN, "check", "--out", str(ROOT / "generated"),
                        *(str(ROOT / "specs" / f"{n}.yaml") for n in SPECS)],
                       env=env, capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "within floating-point noise" in p.stdout


# --------------------------------------------------------------------------- synth keeps noise out of git
def test_synth_keeps_a_file_that_differs_only_by_noise(built, tmp_path):
    out = tmp_path / "gen"
    shutil.copytree(ROOT / "generated", out)
    js = out / "lmi_bus" / "lmi_bus.json"
    allowed = _p_allowance(built)
    spec = str(ROOT / "specs" / "lmi_bus.yaml")

    def with_p(factor):
        def move(d):
            d["sliding_mode"]["scheduled"]["points"][2]["p"][1][1] += factor * allowed
        return _json_edit((ROOT / "generated" / "lmi_bus" / "lmi_bus.json").read_text(), move)

    noisy = with_p(0.5)
    js.write_text(noisy)
    r = CliRunner().invoke(app, ["synth", spec, "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert js.read_text() == noisy
    assert f"unchanged (same within floating-point noise) {js}" in r.output
    js.write_text(with_p(5.0))  # a real change: the pair is rewritten
    r = CliRunner().invoke(app, ["synth", spec, "--out", str(out)])
    assert r.exit_code == 0 and f"wrote {js}" in r.output
    assert js.read_text() == built["lmi_bus"][0]["lmi_bus/lmi_bus.json"]


# --------------------------------------------------------------------------- the A2L (issue 13, item 8)
def _a2l_floats(text: str, name: str) -> list[tuple[str, int, str]]:
    from rolldesign.emit.golden import _A2L_TEXT_RE, _a2l_literals

    code = _A2L_TEXT_RE.sub('""', text)
    return [(tok, line, key) for tok, line, key in _a2l_literals(code, name) if not re.fullmatch(r"\d+", tok)]


@pytest.mark.parametrize("name", SPECS)
def test_every_a2l_number_has_an_allowance(built, name):
    files, model = built[name]
    floats = _a2l_floats(files[f"{name}/{name}.a2l"], name)
    keys = {key for _, _, key in floats}
    assert floats and not [k for k in sorted(keys) if model.for_a2l(k) is None]
    # every one is a limit copied from the spec or a constant: exact
    assert {model.for_a2l(k).kind for k in keys} == {"exact"}


def test_a2l_changes_of_meaning_are_caught(built):
    name = "mmst_table2"
    files, model = built[name]
    text = files[f"{name}/{name}.a2l"]

    def judge(on_disk, **kw):
        return compare(f"{name}/{name}.a2l", on_disk, text, model, **kw)

    assert judge(text).same
    # the gain's upper limit (design.bisection.gain_max) moved by one ulp
    lim = "mmst_table2_cm_n_per_mps2 0.0 5000.0"
    assert text.count(lim) == 1
    moved = text.replace(lim, f"mmst_table2_cm_n_per_mps2 0.0 {float(np.nextafter(5000.0, 1e4))!r}")
    c = judge(moved)
    assert c.structure is None and [m.where.split(": ")[1] for m in c.moved] == ["characteristic.gain"]
    assert c.moved[0].kind == "exact"
    assert judge(moved, rtol=1e-12).same  # the override
    # the CG-height axis's limit inside the gain curve
    ax = "mmst_table2_cm_m 8 0.5 0.8500000238418579\n        AXIS_PTS_REF"
    c = judge(text.replace(ax, ax.replace("0.8500000238418579", "0.85"), 1))
    assert [m.where.split(": ")[1] for m in c.moved] == ["characteristic.gain.axis_descr"]
    # structure: a dimension, the number of axis points, an address, a type, a unit, a word, a name
    for old, new in (("MATRIX_DIM 8 4", "MATRIX_DIM 8 5"), ("mmst_table2_cm_m 8 0.5", "mmst_table2_cm_m 9 0.5"),
                     ("CURVE 0x0", "CURVE 0x1000"), ("FNC_VALUES 1 FLOAT32_IEEE", "FNC_VALUES 1 FLOAT64_IEEE"),
                     ('"N/(m/s^2)"', '"N/(km/h)"'), ("row-major 2x2", "col-major 2x2"),
                     ("SYMBOL_LINK \"mmst_table2_gain\"", "SYMBOL_LINK \"mmst_table2_gains\""),
                     ("ADDRESSES ARE PLACEHOLDERS", "ADDRESSES ARE FINAL")):
        assert text.count(old) >= 1, old
        c = judge(text.replace(old, new, 1))
        assert c.structure and not c.same, (old, c)


@pytest.mark.slow
def test_check_covers_the_a2l(tmp_path):
    out = tmp_path / "gen"
    spec = str(ROOT / "specs" / "mmst_table2.yaml")
    r = CliRunner().invoke(app, ["synth", spec, "--out", str(out)])
    assert r.exit_code == 0, r.output
    a2l = out / "mmst_table2" / "mmst_table2.a2l"
    good = a2l.read_text()
    assert "ASAP2_VERSION 1 71" in good
    a2l.write_text(good.replace("mmst_table2_cm_n_per_mps2 0.0 5000.0", "mmst_table2_cm_n_per_mps2 0.0 5000.5"))
    r = CliRunner().invoke(app, ["check", spec, "--out", str(out)])
    assert r.exit_code == 1
    assert f"stale: {a2l} (differs:" in r.output and "characteristic.gain: 5000.5 -> 5000.0" in r.output
    assert f"1 of {len(list(a2l.parent.iterdir()))} artifacts stale" in r.output
    a2l.write_text(good)
    r = CliRunner().invoke(app, ["check", spec, "--out", str(out)])
    assert r.exit_code == 0, r.output

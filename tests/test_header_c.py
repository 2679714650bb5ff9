"""The generated header compiled for real: C99 strict and C++, included twice, and a small C
program printing its tables, compared with the JSON (the two artifacts carry the same numbers)."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from .helpers import design_for

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wdouble-promotion", "-Wshadow"]


def _dump_program(prefix: str, has_gains: bool) -> str:
    P, p = prefix.upper(), prefix.lower()
    lines = [
        f'#include "{p}.h"',
        f'#include "{p}.h"  /* twice: the include guard must make this harmless */',
        "#include <stdio.h>",
        "int main(void) {",
        "    int i, j;",
        f'    printf("n_models %d\\n", {P}_N_MODELS);',
        f'    printf("schema %d\\n", {P}_SCHEMA_VERSION);',
        f'    printf("sha %s\\n", {P}_SPEC_SHA256);',
        f'    printf("ts %.9g\\n", (double){P}_SAMPLE_TIME_S);',
        f'    printf("decay %.9g\\n", (double){P}_MMST_DECAY);',
        f'    for (i = 0; i < {P}_N_MODELS; ++i) {{',
        '        printf("model %d", i);',
        f'        for (j = 0; j < 4; ++j) printf(" %.9g", (double){p}_bank_ad[i][j]);',
        f'        for (j = 0; j < 2; ++j) printf(" %.9g", (double){p}_bank_bd[i][j]);',
        f'        printf(" %.9g", (double){p}_bank_cg_height_m[i]);',
    ]
    if has_gains:
        lines.append(f'        printf(" %.9g %.9g %d", (double){p}_gain[i], (double){p}_gain_peak_ltr[i], (int){p}_gain_feasible[i]);')
    lines += ['        printf("\\n");', "    }", "    return 0;", "}"]
    return "\n".join(lines) + "\n"


def _f32(x):
    return float(np.float32(x))


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_header_compiles_and_matches_json(tmp_path, spec_name):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    files = design_for(spec_name, artifacts=True)
    h = files[f"{spec_name}/{spec_name}.h"]
    js = json.loads(files[f"{spec_name}/{spec_name}.json"])
    (tmp_path / f"{spec_name}.h").write_text(h)
    has_gains = "gains" in js
    (tmp_path / "dump.c").write_text(_dump_program(spec_name, has_gains))
    exe = tmp_path / "dump"
    subprocess.run(["gcc", *CFLAGS, "-I", str(tmp_path), str(tmp_path / "dump.c"), "-o", str(exe)], check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()
    kv = {ln.split()[0]: ln.split()[1:] for ln in out if not ln.startswith("model")}
    assert int(kv["n_models"][0]) == js["grid"]["n_models"]
    assert int(kv["schema"][0]) == js["schema_version"]
    assert kv["sha"][0] == js["spec"]["sha256"]
    assert _f32(float(kv["ts"][0])) == _f32(js["estimator"]["sample_time_s"])
    assert _f32(float(kv["decay"][0])) == _f32(js["estimator"]["decay_per_sample"])
    rows = [ln.split()[2:] for ln in out if ln.startswith("model")]
    assert len(rows) == js["grid"]["n_models"]
    for row, m in zip(rows, js["estimator"]["models"]):
        vals = [float(x) for x in row]
        expect = [*np.ravel(m["ad"]), *m["bd"], m["cg_height_m"]]
        # %.9g of a float prints it exactly enough to compare as float32.
        assert [_f32(v) for v in vals[:7]] == [_f32(v) for v in expect]
    if has_gains:
        for row, e in zip(rows, js["gains"]["entries"]):
            vals = row[7:]
            assert _f32(float(vals[0])) == _f32(e["gain"])
            assert _f32(float(vals[1])) == _f32(e["peak_ltr_simulation"])
            assert int(vals[2]) == int(e["feasible"])


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_header_compiles_as_cpp(tmp_path, spec_name):
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed")
    files = design_for(spec_name, artifacts=True)
    (tmp_path / f"{spec_name}.h").write_text(files[f"{spec_name}/{spec_name}.h"])
    src = tmp_path / "t.cpp"
    src.write_text(f'#include "{spec_name}.h"\n#include "{spec_name}.h"\nint main() {{ return {spec_name.upper()}_N_MODELS > 0 ? 0 : 1; }}\n')
    subprocess.run(["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(tmp_path), str(src), "-o", str(tmp_path / "t")], check=True, capture_output=True, text=True)
    subprocess.run([str(tmp_path / "t")], check=True)


def test_double_tables_compile(tmp_path):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    files = design_for("mmst_table2", artifacts=True, overrides={"output": {"c_scalar": "double"}}, no_design=True)
    h = files["mmst_table2/mmst_table2.h"]
    assert "typedef double mmst_table2_real_t;" in h and "0.001f" not in h
    (tmp_path / "mmst_table2.h").write_text(h)
    (tmp_path / "t.c").write_text('#include "mmst_table2.h"\nint main(void) { return mmst_table2_bank_ad[0][0] > 0.0 ? 0 : 1; }\n')
    subprocess.run(["gcc", *CFLAGS, "-I", str(tmp_path), str(tmp_path / "t.c"), "-o", str(tmp_path / "t")], check=True, capture_output=True, text=True)


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_negative_macros_are_parenthesised(spec_name):
    import re

    files = design_for(spec_name, artifacts=True, overrides={"controller": {"gain_sign": "paper"}})
    h = files[f"{spec_name}/{spec_name}.h"]
    assert re.search(r"^#define \S+ -", h, re.M) is None
    assert f"#define {spec_name.upper()}_GAIN_SIGN (-1)" in h

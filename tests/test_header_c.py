"""The generated header compiled for real: C99 strict and C++, included twice, and a small C
program printing its tables, compared with the JSON (the two artifacts carry the same numbers)."""

from __future__ import annotations

import json
import re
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
        "    unsigned int i, j;  /* the counts are unsigned (8u) */",
        f'    printf("n_models %u\\n", {P}_N_MODELS);',
        f'    printf("schema %d\\n", {P}_SCHEMA_VERSION);',
        f'    printf("sha %s\\n", {P}_SPEC_SHA256);',
        f'    printf("ts %.9g\\n", (double){P}_SAMPLE_TIME_S);',
        f'    printf("decay %.9g\\n", (double){P}_MMST_DECAY);',
        f'    for (i = 0u; i < {P}_N_MODELS; ++i) {{',
        '        printf("model %u", i);',
        f'        for (j = 0u; j < 4u; ++j) printf(" %.9g", (double){p}_bank_ad[i][j]);',
        f'        for (j = 0u; j < 2u; ++j) printf(" %.9g", (double){p}_bank_bd[i][j]);',
        f'        printf(" %.9g", (double){p}_bank_cg_height_m[i]);',
    ]
    if has_gains:
        lines.append(f'        printf(" %.9g %.9g %d", (double){p}_gain[i], (double){p}_gain_peak_ltr[i], (int){p}_gain_feasible[i]);')
    lines += ['        printf("\\n");', "    }", "    return 0;", "}"]
    return "\n".join(lines) + "\n"


def _f32(x):
    return float(np.float32(x))


def write_c(files: dict, name: str, out) -> list:
    """Write the C artifacts of ``files`` (``emit_all``) for vehicle ``name`` into ``out``: N.h,
    and N.c with the split layout (the default). Returns the sources to compile with a
    consumer: [N.c], or [] for a header-only header."""
    (out / f"{name}.h").write_text(files[f"{name}/{name}.h"])
    if f"{name}/{name}.c" not in files:
        return []
    (out / f"{name}.c").write_text(files[f"{name}/{name}.c"])
    return [str(out / f"{name}.c")]


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_header_compiles_and_matches_json(tmp_path, spec_name):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    files = design_for(spec_name, artifacts=True)
    js = json.loads(files[f"{spec_name}/{spec_name}.json"])
    tables = write_c(files, spec_name, tmp_path)
    has_gains = "gains" in js
    (tmp_path / "dump.c").write_text(_dump_program(spec_name, has_gains))
    exe = tmp_path / "dump"
    subprocess.run(["gcc", *CFLAGS, "-I", str(tmp_path), str(tmp_path / "dump.c"), *tables, "-o", str(exe)],
                   check=True, capture_output=True, text=True)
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
    tables = write_c(files, spec_name, tmp_path)
    src = tmp_path / "t.cpp"
    src.write_text(f'#include "{spec_name}.h"\n#include "{spec_name}.h"\n'
                   f'int main() {{ return {spec_name.upper()}_N_MODELS > 0 && {spec_name}_bank_ad[0][0] > 0.0f ? 0 : 1; }}\n')
    # the tables compiled as C++ too (split layout): their C linkage comes from the header's extern "C"
    subprocess.run(["g++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I", str(tmp_path), str(src),
                    *(["-x", "c++", *tables] if tables else []), "-o", str(tmp_path / "t")],
                   check=True, capture_output=True, text=True)
    subprocess.run([str(tmp_path / "t")], check=True)


def test_double_tables_compile(tmp_path):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    files = design_for("mmst_table2", artifacts=True, overrides={"output": {"c_scalar": "double"}}, no_design=True)
    h = files["mmst_table2/mmst_table2.h"]
    assert "typedef double mmst_table2_real_t;" in h and "0.001f" not in h
    assert "0.001f" not in files.get("mmst_table2/mmst_table2.c", "")
    tables = write_c(files, "mmst_table2", tmp_path)
    (tmp_path / "t.c").write_text('#include "mmst_table2.h"\nint main(void) { return mmst_table2_bank_ad[0][0] > 0.0 ? 0 : 1; }\n')
    subprocess.run(["gcc", *CFLAGS, "-I", str(tmp_path), str(tmp_path / "t.c"), *tables, "-o", str(tmp_path / "t")],
                   check=True, capture_output=True, text=True)


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_negative_macros_are_parenthesised(spec_name):
    import re

    files = design_for(spec_name, artifacts=True, overrides={"controller": {"gain_sign": "paper"}})
    h = files[f"{spec_name}/{spec_name}.h"]
    assert re.search(r"^#define \S+ -", h, re.M) is None
    assert f"#define {spec_name.upper()}_GAIN_SIGN (-1)" in h


# --------------------------------------------------------------------------- issue 13, item 6
# Count and index macros: unsigned literals (8u); codes compared with the runtime's unsigned codes.
UNSIGNED = ("N_MODELS", "N_CG_HEIGHT", "N_ROLL_STIFFNESS", "N_ROLL_DAMPING", "MMST_ERROR_POWER",
            "MMST_MIN_DWELL_SAMPLES", "INITIAL_MODEL", "MIN_ON_SAMPLES", "SM_N_SPEEDS", "ACTIVATION_LAW",
            "SM_INTERP_INVERSE_SPEED")
_MACRO = re.compile(r"^#define (\w+)(?: (.*))?$", re.M)


def _macros(h: str, prefix: str) -> dict[str, str]:
    P = prefix.upper() + "_"
    return {m.group(1)[len(P):]: (m.group(2) or "") for m in _MACRO.finditer(h) if m.group(1).startswith(P)}


@pytest.mark.parametrize("spec_name", ["mmst_table2", "lmi_bus"])
def test_count_macros_are_unsigned(spec_name):
    macros = _macros(design_for(spec_name, artifacts=True)[f"{spec_name}/{spec_name}.h"], spec_name)
    for name in UNSIGNED:
        assert re.fullmatch(r"\d+u", macros[name]), (name, macros[name])


def test_every_macro_is_defined_whatever_the_flags():
    """A flag (HAS_BRAKE_LIMIT, HAS_GAINS, HAS_SLIDING_MODE, SM_HAS_ROBUST) decides which tables
    exist, never which macros: every configuration defines the same macros."""
    from .test_c_names import CONFIGS, artifacts

    sets = {c: set(_macros(artifacts(c, "veh")["veh/veh.h"], "veh")) for c in CONFIGS}
    first = sets["bus_robust"]
    assert {"HAS_BRAKE_LIMIT", "MAX_BRAKE_FORCE_N", "SM_ROBUST_SWITCHING_GAIN", "GAIN_SIGN", "LTR_MGT_N"} <= first
    for c, s in sets.items():
        assert s == first, (c, sorted(s ^ first))


# A consumer that reads the macros under plain `if`, as a firmware engineer writes it.
_PLAIN_IF = r"""
#include "{p}.h"
{p}_real_t command({p}_real_t u, {p}_real_t a_y);
{p}_real_t command({p}_real_t u, {p}_real_t a_y)
{{
    {p}_real_t thr = ({p}_real_t)0;
    if ({P}_HAS_BRAKE_LIMIT) {{
        const {p}_real_t lim = {P}_MAX_BRAKE_FORCE_N;
        u = u > lim ? lim : (u < -lim ? -lim : u);
    }}
    if ({P}_HAS_GAINS) {{
        thr = {P}_ACTIVATION_THRESHOLD_MPS2 + {P}_LTR_ON_LEVEL + {P}_LTR_OFF_LEVEL + {P}_LTR_MGT_N;
        if ({P}_ACTIVATION_LAW == 1u && {P}_MIN_ON_SAMPLES > 0u && {P}_ALL_GAINS_FEASIBLE) {{
            thr = thr * ({p}_real_t){P}_GAIN_SIGN;
        }}
    }}
    if ({P}_HAS_SLIDING_MODE) {{
        thr = thr + {P}_SM_BOUNDARY_LAYER * {P}_SM_BRAKE_FORCE_PER_INPUT;
        if ({P}_SM_N_SPEEDS > 1u && {P}_SM_INTERP_INVERSE_SPEED == 1u && {P}_SM_INPUT_IS_YAW_MOMENT) {{
            thr = -thr;
        }}
        if ({P}_SM_HAS_ROBUST) {{
            thr = thr + {P}_SM_ROBUST_SWITCHING_GAIN;
        }}
    }}
    return a_y > thr ? u : ({p}_real_t)0;
}}
"""


@pytest.mark.parametrize("config", ["bus_robust", "bus_scheduled", "car_roll_ltr", "car_bare", "car_double"])
def test_macros_read_under_a_plain_if_compile_either_way(tmp_path, config):
    """`if (HAS_BRAKE_LIMIT) ... MAX_BRAKE_FORCE_N` (and the same for the gains, the sliding mode
    and its robust design) compiles whether the flag is 1 or 0, in C and in C++."""
    from .test_c_names import artifacts
    from .test_runtime_support import require_tool, run

    (tmp_path / "veh.h").write_text(artifacts(config, "veh")["veh/veh.h"])
    (tmp_path / "c.c").write_text(_PLAIN_IF.format(p="veh", P="VEH"))
    run([require_tool("gcc"), *CFLAGS, "-c", tmp_path / "c.c", "-o", tmp_path / "c.o"])
    run([require_tool("g++"), "-x", "c++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion",
         "-c", tmp_path / "c.c", "-o", tmp_path / "cpp.o"])


# docs/header.md's pseudocode, written out in C as it reads (the estimator bank with the
# plausibility gate, the renormalised costs, switching (10) with the dwell counted down, both
# activation laws, the clipped command). Reads "a_y phi" per line (hex floats), prints "sel u".
_PSEUDOCODE = r"""
#include <stdio.h>
#include <stdlib.h>
#include "veh.h"

static veh_real_t absr(veh_real_t v) { return v < (veh_real_t)0 ? -v : v; }

int main(void)
{
    static veh_real_t x[VEH_N_MODELS][2], I[VEH_N_MODELS], J[VEH_N_MODELS];
    veh_real_t m = (veh_real_t)0;
    unsigned int sel = VEH_INITIAL_MODEL, wait = VEH_MMST_MIN_DWELL_SAMPLES;
    unsigned int on = 0u, left = 0u, i;
    char line[256];
    while (fgets(line, (int)sizeof line, stdin) != NULL) {
        char *end;
        veh_real_t a_y = (veh_real_t)strtod(line, &end);
        veh_real_t phi = (veh_real_t)strtod(end, NULL);
        veh_real_t u = (veh_real_t)0, imin = (veh_real_t)0, jmin = (veh_real_t)0;
        unsigned int cand = 0u;
        if (!(absr(a_y) <= VEH_PLAUSIBLE_MAX_ABS_AY_MPS2 && absr(phi) <= VEH_PLAUSIBLE_MAX_ABS_ROLL_RAD)) {
            printf("%u %a\n", sel, (double)u); /* rejected: nothing changes, u = 0 */
            continue;
        }
        for (i = 0u; i < VEH_N_MODELS; ++i) {
            veh_real_t e = phi - x[i][0];                                       /* (8) */
            veh_real_t E = VEH_MMST_ERROR_POWER == 1u ? absr(e) : e * e;
            I[i] = VEH_MMST_DECAY * (I[i] - m) + VEH_SAMPLE_TIME_S * E;
            J[i] = VEH_MMST_ALPHA * E + VEH_MMST_BETA * I[i];                   /* (9) */
            if (i == 0u || I[i] < imin) imin = I[i];
            if (i == 0u || J[i] < jmin) jmin = J[i];
        }
        m = imin;
        while (!(J[cand] <= jmin + VEH_MMST_TIE_TOLERANCE)) ++cand;
        if (cand != sel && wait == 0u && J[cand] < J[sel] - VEH_MMST_HYSTERESIS) {
            sel = cand;                                                         /* (10) */
            wait = VEH_MMST_MIN_DWELL_SAMPLES;
        } else if (wait > 0u) {
            --wait;
        }
        if (VEH_ACTIVATION_LAW == 1u) { /* roll_ltr; phi_dot = x_sel[1] before the advance */
            veh_real_t ltr = (-2 * (veh_bank_roll_damping[sel] * x[sel][1] + veh_bank_roll_stiffness[sel] * phi))
                             / VEH_LTR_MGT_N;
            if (!on && absr(ltr) >= VEH_LTR_ON_LEVEL) {
                on = 1u;
                left = VEH_MIN_ON_SAMPLES;
            } else if (on && absr(ltr) < VEH_LTR_OFF_LEVEL && left == 0u) {
                on = 0u;
            }
            if (on && left > 0u) --left;
        } else {
            on = absr(a_y) > VEH_ACTIVATION_THRESHOLD_MPS2 ? 1u : 0u;
        }
        if (on) {
            const veh_real_t L = VEH_MAX_BRAKE_FORCE_N;
            u = VEH_GAIN_SIGN * veh_gain[sel] * a_y;
            u = u > L ? L : (u < -L ? -L : u);
        }
        for (i = 0u; i < VEH_N_MODELS; ++i) { /* advance with this sample's a_y */
            veh_real_t x0 = x[i][0], x1 = x[i][1];
            x[i][0] = veh_bank_ad[i][0] * x0 + veh_bank_ad[i][1] * x1 + veh_bank_bd[i][0] * a_y;
            x[i][1] = veh_bank_ad[i][2] * x0 + veh_bank_ad[i][3] * x1 + veh_bank_bd[i][1] * a_y;
        }
        printf("%u %a\n", sel, (double)u);
    }
    return 0;
}
"""

# MIN_DWELL_SAMPLES and MIN_ON_SAMPLES 0 (the defaults' dwell) and not 0; both laws.
PSEUDO_CASES = {
    "dwell 0, roll_ltr min-on 0": ({"min_dwell_time_s": 0.0},
                                   {"law": "roll_ltr", "on_level": 0.5, "off_level": 0.3, "min_on_time_s": 0.0}),
    "dwell 30, roll_ltr min-on 200": ({"min_dwell_time_s": 0.03, "hysteresis": 1e-7},
                                      {"law": "roll_ltr", "on_level": 0.5, "off_level": 0.3, "min_on_time_s": 0.2}),
    "dwell 0, threshold, |e|": ({"min_dwell_time_s": 0.0, "error_norm_power": 1, "tie_tolerance": 1e-9},
                                {"law": "accel_threshold"}),
}


def _trace(des, n: int = 4000):
    """a_y and phi (float32) of 4 s at 1 kHz: phi from bank model 0, then from the last one (the
    estimator must switch), with noise and three samples the gate rejects."""
    rng = np.random.default_rng(13)
    t = np.arange(n) * des.bank.sample_time_s
    ay = 6.0 * np.sin(2 * np.pi * 0.7 * t) + 1.5 * np.sign(np.sin(2 * np.pi * 0.25 * t))
    x, phi = np.zeros(2), np.empty(n)
    for k in range(n):
        mdl = des.bank.models[0 if k < n // 2 else -1]
        phi[k] = x[0] + 2e-4 * rng.standard_normal()
        x = mdl.ad @ x + mdl.bd.ravel() * ay[k]
    ay, phi = ay.astype(np.float32), phi.astype(np.float32)
    ay[700], phi[1500], ay[2500] = np.float32(1e4), np.float32("nan"), np.float32("inf")
    return ay, phi


@pytest.mark.parametrize("case", sorted(PSEUDO_CASES))
def test_header_md_pseudocode_compiles_with_wextra_and_matches_the_runtime(tmp_path, case):
    """docs/header.md's pseudocode written out as C compiles under -Wall -Wextra -Werror (with
    MIN_DWELL_SAMPLES and MIN_ON_SAMPLES 0: no `unsigned >= 0u`), and selects and commands bit
    for bit what the runtime's reference (FirmwareController, float32) does."""
    from rolldesign.sim.controllers import FirmwareController

    from .test_runtime_support import c_sources, make_design, require_tool, run, spec_dict, write_header

    est, act = PSEUDO_CASES[case]
    d = spec_dict("mmst_table2")
    d["name"] = "veh"
    d["uncertainty"]["cg_height_m"] = [0.5, 0.6, 0.7, 0.85]
    d["estimator"].update(est)
    d["controller"]["activation"] = act
    des = make_design(d)
    header = write_header(des, tmp_path)
    dwell = "0u" if est["min_dwell_time_s"] == 0 else "30u"
    assert f"#define VEH_MMST_MIN_DWELL_SAMPLES {dwell}\n" in header.read_text()
    (tmp_path / "p.c").write_text(_PSEUDOCODE)
    exe = tmp_path / "p"
    run([require_tool("gcc"), *CFLAGS, "-ffp-contract=off", f"-I{header.parent}", tmp_path / "p.c",
         *c_sources(header), "-o", exe])

    ay, phi = _trace(des)
    lines = "".join(f"{float(a).hex()} {float(p).hex()}\n" for a, p in zip(ay, phi))
    out = subprocess.run([str(exe)], input=lines, capture_output=True, text=True, check=True).stdout.split("\n")
    ref = FirmwareController(des, dtype=np.float32)
    sels, us = [], []
    for k, (a, p) in enumerate(zip(ay, phi)):
        o = ref.step(float(a), float(p))
        sel_c, u_c = out[k].split()
        assert (int(sel_c), float.fromhex(u_c)) == (o.selected, float(o.brake_force_n)), (k, out[k], o)
        sels.append(o.selected)
        us.append(float(o.brake_force_n))
    # the trace exercises what the pseudocode decides: a switch, braking, the gate
    assert len(set(sels)) > 1 and any(us) and ref.runner.rejected == 3

"""The A2L (ASAP2) calibration description (issue 13, item 8), read by an independent parser:
a2ltool (PyPI; the Rust a2lfile crate) parses every emitted file in strict mode with its
consistency checks, and its own dump of what it parsed is compared with the generated header
and JSON: every object is a header symbol with the header's type and dimensions, the limits
hold the values, the numbers are the header's and the spec's. Then the address placeholders are
filled in from real Cortex-M ELF files by a2ltool's update, which also re-derives each object's
type and dimensions from the DWARF debug information: it must change nothing but the addresses."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rolldesign.emit.a2l import emit_a2l
from rolldesign.spec.schema import Bisection

from .helpers import ROOT, design_for
from .test_runtime_support import ARM_FLAGS, EXAMPLES, RUNTIME, RUNTIME_C, in_ci, require_tool, run

SPECS = ("mmst_table2", "lmi_bus", "mmst_table2_hardened")
# A 2 x 2 grid (k varies: the tables are blocks over the models, not curves), double tables and
# the paper's gain sign: the other branches of the emitter.
GRID = {"uncertainty": {"cg_height_m": [0.5, 0.6], "roll_stiffness_nm_per_rad": [36000, 40000]},
        "output": {"c_scalar": "double"}, "controller": {"gain_sign": "paper"}}
ASAP2_TYPE = {"FLOAT32_IEEE": "Float32Ieee", "FLOAT64_IEEE": "Float64Ieee", "ULONG": "Ulong", "UBYTE": "Ubyte"}


# --------------------------------------------------------------------------- the parser
def a2ltool() -> str:
    exe = shutil.which("a2ltool")
    if exe is None and Path(sys.executable).with_name("a2ltool").exists():
        exe = str(Path(sys.executable).with_name("a2ltool"))
    if exe:
        return exe
    msg = "a2ltool not installed (pip install -e '.[test]')"
    if in_ci():
        pytest.fail(f"{msg}; CI is set, so the A2L validation may not skip")
    pytest.skip(f"{msg}; skipped because CI is not set")


_TOKEN = re.compile(r'\s*(?:(?P<str>"(?:[^"\\]|\\.)*")|(?P<num>-?\d+(?:\.\d+)?(?:e[-+]?\d+)?)(?!\w)'
                    r"|(?P<id>[A-Za-z_]\w*)|(?P<punct>[{}\[\](),:]))")


def parse_debug(text: str):
    """a2ltool's ``--debug-print`` (Rust's pretty Debug of the parsed file) as Python values:
    structs as dicts (``_type``: the struct's name), ``Some(x)`` as x, ``None`` as None, enum
    variants as their names, lists, maps, strings, ints and floats."""
    toks, pos = [], 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            if text[pos:].strip():
                raise ValueError(f"unexpected text at {pos}: {text[pos:pos + 40]!r}")
            break
        pos = m.end()
        kind = m.lastgroup
        toks.append((kind, m.group(kind)))
    i = 0

    def take(expect=None):
        nonlocal i
        tok = toks[i]
        i += 1
        assert expect is None or tok[1] == expect, (expect, tok, i)
        return tok

    def items(close):
        out = []
        while toks[i][1] != close:
            out.append(value())
            if toks[i][1] == ",":
                take(",")
        take(close)
        return out

    def value():
        kind, tok = take()
        if kind == "str":
            return re.sub(r"\\(.)", lambda m: {"n": "\n", "t": "\t"}.get(m.group(1), m.group(1)), tok[1:-1])
        if kind == "num":
            return float(tok) if re.search(r"[.e]", tok) else int(tok)
        if tok == "[":
            return items("]")
        if tok == "{":  # a map: key: value, ...
            out = {}
            while toks[i][1] != "}":
                k = value()
                take(":")
                out[k] = value()
                if toks[i][1] == ",":
                    take(",")
            take("}")
            return out
        assert kind == "id", (kind, tok)
        nxt = toks[i][1] if i < len(toks) else None
        if nxt == "{":
            take("{")
            out = {"_type": tok}
            while toks[i][1] != "}":
                _, key = take()
                take(":")
                out[key] = value()
                if toks[i][1] == ",":
                    take(",")
            take("}")
            return out
        if nxt == "(":
            take("(")
            args = items(")")
            return args[0] if tok == "Some" and len(args) == 1 else {"_type": tok, "_args": args}
        return {"None": None, "true": True, "false": False}.get(tok, tok)

    return value()


def run_a2ltool(*args, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run([a2ltool(), *map(str, args)], capture_output=True, text=True, timeout=120)
    if check:
        assert p.returncode == 0, p.stdout + p.stderr
    return p


def strict_parse(path: Path) -> dict:
    """The module a2ltool parsed from ``path`` in strict mode with its consistency checks; any
    error or warning fails the test."""
    p = run_a2ltool(path, "--strict", "--check", "--debug-print")
    out = p.stdout
    assert not p.stderr.strip(), p.stderr
    head, sep, rest = out.partition("================\n")  # the dump comes between two rules
    dump, sep2, tail = rest.partition("\n================")
    assert sep and sep2 and not head.strip(), out[:400]
    assert tail.strip() == "Consistency check complete. No problems found.", tail
    a2l = parse_debug(dump)
    assert a2l["asap2_version"]["version_no"] == 1 and a2l["asap2_version"]["upgrade_no"] == 71
    (module,) = a2l["project"]["module"]["items"]
    return module


# --------------------------------------------------------------------------- the header, read independently
# A table definition: `static const` in a header-only N.h, `const .. N_CALIB_SECTION` in N.c (split).
_DECL = re.compile(r"(?:static )?const ([\w ]+?) (\w+)((?:\[\w+\])+)(?: \w+)? = \{(.*?)\};", re.S)
_DEFINE = re.compile(r"^#define (\w+) (.+)$", re.M)
_LIT = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?[fF]?")


def _value(tok: str) -> float:
    if tok[-1] in "uU":  # an unsigned count (8u)
        return float(_int(tok))
    return float(np.float32(tok[:-1])) if tok[-1] in "fF" else float(tok)


def _int(tok: str) -> int:
    """A C integer literal: decimal digits, an optional u suffix (the header's counts are 8u)."""
    assert re.fullmatch(r"\d+[uU]?", tok), tok
    return int(tok.rstrip("uU"))


def read_header(text: str) -> tuple[dict, dict]:
    """(``{symbol: (C type, dims, values)}`` of the tables, ``{macro: literal}``)."""
    defines = {m.group(1): m.group(2).strip() for m in _DEFINE.finditer(text)}
    tables = {}
    for m in _DECL.finditer(text):
        ctype, name, dims, body = m.groups()
        dims = [_int(defines.get(x, x)) for x in re.findall(r"\[(\w+)\]", dims)]
        body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
        tables[name] = (ctype, dims, [_value(t) for t in _LIT.findall(body)])
    return tables, defines


def _objects(module: dict) -> dict[str, dict]:
    return {o["name"]: o for o in module["characteristic"]["items"] + module["axis_pts"]["items"]}


def _layout_type(module: dict, name: str) -> str:
    (rl,) = [r for r in module["record_layout"]["items"] if r["name"] == name]
    entry = rl["fnc_values"] or rl["axis_pts_x"]
    return entry["datatype"]


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def emitted(tmp_path_factory):
    """{case: (A2L path, header text, JSON, spec dict)} of the bundled specs and the 2 x 2 grid."""
    out = {}
    base = tmp_path_factory.mktemp("a2l")
    cases = {name: (name, None) for name in SPECS} | {"grid": ("mmst_table2", GRID)}
    for case, (name, over) in cases.items():
        files = design_for(name, artifacts=True, overrides=over)
        d = base / case
        d.mkdir()
        for rel, text in files.items():
            (d / Path(rel).name).write_text(text)
        spec = yaml.safe_load((ROOT / "specs" / f"{name}.yaml").read_text())
        # the header's text and, with the split layout, the tables' N.c after it (read_header reads both)
        c_text = files[f"{name}/{name}.h"] + files.get(f"{name}/{name}.c", "")
        out[case] = (d / f"{name}.a2l", c_text, json.loads(files[f"{name}/{name}.json"]), spec)
    return out


CASES = (*SPECS, "grid")


# --------------------------------------------------------------------------- what the parser sees
@pytest.mark.parametrize("case", CASES)
def test_a2l_parses_strictly_with_no_problem(emitted, case):
    path, *_ = emitted[case]
    module = strict_parse(path)
    assert module["name"] == path.stem
    assert _objects(module)


@pytest.mark.parametrize("case", CASES)
def test_every_object_is_a_header_symbol_with_its_type_and_dims(emitted, case):
    path, header, _, _ = emitted[case]
    module = strict_parse(path)
    tables, defines = read_header(header)
    real = "FLOAT64_IEEE" if defines[f"{path.stem.upper()}_SCALAR_IS_DOUBLE"] == "1" else "FLOAT32_IEEE"
    ctype_of = {f"{path.stem}_real_t": real, "unsigned char": "UBYTE"}
    objs = _objects(module)
    assert set(objs) <= set(tables) | set(defines)
    for name, o in objs.items():
        deposit = o.get("deposit") if o["_type"] == "Characteristic" else o["deposit_record"]
        dtype = _layout_type(module, deposit)
        if name in defines:  # a #define: a VALUE of the table type (a float literal) or ULONG
            assert o["_type"] == "Characteristic" and o["characteristic_type"] == "Value", name
            lit = defines[name].strip("()")
            assert dtype == ASAP2_TYPE["ULONG" if re.fullmatch(r"\d+u", lit) else real], name
            assert o["symbol_link"] is None and o["annotation"], name  # no storage: said so
            continue
        ctype, dims, values = tables[name]
        assert dtype == ASAP2_TYPE[ctype_of[ctype]], name
        assert o["symbol_link"]["symbol_name"] == name and o["address"] == 0, name
        if o["_type"] == "AxisPts":
            assert dims == [o["max_axis_points"]] and all(np.diff(values) > 0), name
        elif o["characteristic_type"] == "ValBlk":
            assert o["matrix_dim"]["dim_list"] == dims, name
        else:
            assert o["characteristic_type"] == "Curve", name
            (ax,) = o["axis_descr"]
            ref = objs[ax["axis_pts_ref"]["axis_points"]]
            assert ax["attribute"] == "ComAxis" and dims == [ax["max_axis_points"]] == [ref["max_axis_points"]]
    # what the brief asks for is there
    p = path.stem
    gain = objs[f"{p}_gain"]
    if case == "grid":
        assert gain["characteristic_type"] == "ValBlk" and objs[f"{p}_bank_cg_height_m"]["_type"] == "Characteristic"
    else:
        assert gain["characteristic_type"] == "Curve"
        assert gain["axis_descr"][0]["axis_pts_ref"]["axis_points"] == f"{p}_bank_cg_height_m"
    assert objs[f"{p}_bank_ad"]["matrix_dim"]["dim_list"] == [len(tables[f"{p}_gain"][2]), 4]
    for macro in ("MMST_ALPHA", "MMST_BETA", "MMST_DECAY", "MMST_HYSTERESIS", "MMST_TIE_TOLERANCE",
                  "MMST_MIN_DWELL_SAMPLES"):
        assert f"{p.upper()}_{macro}" in objs
    law = "LTR_ON_LEVEL" if case == "mmst_table2_hardened" else "ACTIVATION_THRESHOLD_MPS2"
    assert f"{p.upper()}_{law}" in objs
    assert (f"{p}_sm_s_row" in objs) == (case == "lmi_bus")


@pytest.mark.parametrize("case", CASES)
def test_limits_hold_the_values(emitted, case):
    path, header, _, _ = emitted[case]
    module = strict_parse(path)
    tables, defines = read_header(header)
    for name, o in _objects(module).items():
        values = tables[name][2] if name in tables else [_value(defines[name].strip("()"))]
        assert o["lower_limit"] <= min(values) <= max(values) <= o["upper_limit"], (name, o["lower_limit"],
                                                                                     values, o["upper_limit"])
        for ax in o.get("axis_descr", []):
            axis = tables[ax["axis_pts_ref"]["axis_points"]][2]
            assert ax["lower_limit"] <= min(axis) and max(axis) <= ax["upper_limit"], name


def _f32(x: float, up: bool = False) -> float:
    f = np.float32(x)
    if up and float(f) < x:
        f = np.nextafter(f, np.float32(np.inf))
    return float(f)


@pytest.mark.parametrize("case", SPECS)
def test_a2l_numbers_are_the_header_and_json_numbers(emitted, case):
    """The numbers of the A2L (limits, dimensions) are copies of header and spec values."""
    path, header, js, spec = emitted[case]
    p = path.stem
    objs = _objects(strict_parse(path))
    tables, defines = read_header(header)
    n = _int(defines[f"{p.upper()}_N_MODELS"])
    hs = tables[f"{p}_bank_cg_height_m"][2]
    axis = objs[f"{p}_bank_cg_height_m"]
    # the CG-height axis: the header's table, the JSON grid, rounded to float32 as the header is
    assert axis["max_axis_points"] == n == js["grid"]["n_models"]
    assert (axis["lower_limit"], axis["upper_limit"]) == (hs[0], hs[-1])
    assert (axis["lower_limit"], axis["upper_limit"]) == (_f32(min(js["grid"]["cg_height_m"])),
                                                         _f32(max(js["grid"]["cg_height_m"])))
    ax = objs[f"{p}_gain"]["axis_descr"][0]
    assert (ax["lower_limit"], ax["upper_limit"], ax["max_axis_points"]) == (hs[0], hs[-1], n)
    # the gain's range: 0 .. the bisection bracket's top (the spec's gain_max), in the gain's sign
    gmax = _f32(spec["design"].get("bisection", {}).get("gain_max", Bisection().gain_max), up=True)
    gains = [e["gain"] for e in js["gains"]["entries"]]
    assert (objs[f"{p}_gain"]["lower_limit"], objs[f"{p}_gain"]["upper_limit"]) == (0.0, gmax)
    assert [_f32(g) for g in gains] == tables[f"{p}_gain"][2]
    assert objs[f"{p.upper()}_INITIAL_MODEL"]["upper_limit"] == n - 1
    k = js["grid"]["roll_stiffness_nm_per_rad"]
    assert (objs[f"{p}_bank_roll_stiffness"]["lower_limit"], objs[f"{p}_bank_roll_stiffness"]["upper_limit"]) == (
        _f32(min(k)), _f32(max(k)))
    if "sliding_mode" in js:
        v = js["sliding_mode"]["speeds_mps"]
        sp = objs[f"{p}_sm_speed_mps"]
        assert sp["matrix_dim"]["dim_list"] == [len(v)] and (sp["lower_limit"], sp["upper_limit"]) == (
            _f32(min(v)), _f32(max(v)))


@pytest.mark.parametrize("case", CASES)
def test_units_byte_order_and_placeholders(emitted, case):
    path, *_ = emitted[case]
    module = strict_parse(path)
    p = path.stem
    objs = _objects(module)
    cms = {c["name"]: c for c in module["compu_method"]["items"]}
    assert all(c["conversion_type"] == "Identical" for c in cms.values())

    def unit(name):
        return cms[objs[name]["conversion"]]["unit"]

    assert unit(f"{p}_gain") == "N/(m/s^2)" and unit(f"{p}_bank_cg_height_m") == "m"
    assert unit(f"{p.upper()}_SAMPLE_TIME_S") == "s" and unit(f"{p}_bank_roll_stiffness") == "N m/rad"
    if f"{p.upper()}_ACTIVATION_THRESHOLD_MPS2" in objs:
        assert unit(f"{p.upper()}_ACTIVATION_THRESHOLD_MPS2") == "m/s^2"
    (common,) = [module["mod_common"]]
    assert common["byte_order"]["byte_order"] == "MsbLast"  # little-endian (ARM Cortex-M)
    assert common["alignment_long"]["alignment_border"] == 4
    assert common["alignment_float64_ieee"]["alignment_border"] == 8
    assert {o["address"] for o in objs.values()} == {0}  # placeholders, to be updated from the ELF
    text = path.read_text()
    assert "--elffile" in text and "--update" in text and "PLACEHOLDERS" in text


def test_a2l_is_deterministic_ascii_and_undated(emitted):
    d = design_for("mmst_table2")
    a, b = emit_a2l(d), emit_a2l(d)
    assert a == b and a.isascii() and "\r" not in a
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", a)


def test_the_parser_rejects_a_broken_a2l(emitted, tmp_path):
    """The validation is not vacuous: a dangling reference, a limit outside the type's range and
    an unknown keyword each fail a2ltool's strict check."""
    path, *_ = emitted["mmst_table2"]
    text = path.read_text()
    p = path.stem
    broken = {
        "reference": text.replace(f"CURVE 0x0 {p}_rl_float32", f"CURVE 0x0 {p}_rl_float16", 1),
        "limit": text.replace(f"{p}_cm_flag 0 1", f"{p}_cm_flag 0 300", 1),
        "keyword": text.replace("READ_ONLY", "READ_ONLY\n      NOT_A_KEYWORD 1", 1),
    }
    for what, bad in broken.items():
        assert bad != text, what
        f = tmp_path / f"{what}.a2l"
        f.write_text(bad)
        p_ = run_a2ltool(f, "--strict", "--check", check=False)
        assert p_.returncode != 0, (what, p_.stdout)


# --------------------------------------------------------------------------- the address update
def _arm_elf(tmp: Path, sources: list, includes: list, *, gc: bool, defines: tuple = ()) -> Path:
    """A linked Cortex-M4 image with DWARF (-g); ``gc``: drop unreferenced sections, as a firmware
    build does (a dropped object keeps its DWARF entry, at address 0)."""
    require_tool("arm-none-eabi-gcc")
    elf = tmp / "fw.elf"
    gc_flags = ["-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections"] if gc else []
    cmd = ["arm-none-eabi-gcc", *ARM_FLAGS, "-g", *defines, *(f"-I{i}" for i in includes), "--specs=nano.specs",
           "--specs=nosys.specs", *gc_flags, *sources, "-o", elf]
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return elf


def _table_sources(a2l: Path) -> list[Path]:
    """N.c beside N.a2l (output.c_layout: split, the default): the tables' definitions; none for a
    header-only header."""
    c = a2l.with_suffix(".c")
    return [c] if c.exists() else []


def _symbols(elf: Path) -> dict[str, tuple[int, int]]:
    """{symbol: (address, size)} of the ELF's data objects."""
    nm = require_tool("arm-none-eabi-nm")
    out = subprocess.run([nm, "-S", str(elf)], capture_output=True, text=True, check=True).stdout
    syms = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2].lower() in "rdb":
            syms[parts[3]] = (int(parts[0], 16), int(parts[1], 16))
    return syms


def _update(a2l: Path, elf: Path, out: Path) -> dict:
    run_a2ltool(a2l, "--elffile", elf, "--update", "--output", out)
    return strict_parse(out)


def _without_address(o: dict) -> dict:
    return {k: v for k, v in o.items() if k != "address"}


@pytest.mark.parametrize("case", CASES)
def test_update_from_a_cortex_m_elf_fills_in_every_table(emitted, case, tmp_path):
    """A Cortex-M4 image that references every table of the header: a2ltool's update (FULL: the
    addresses and the type info from DWARF) gives each table its linker address and changes
    nothing else, so the A2L's types and dimensions are the compiler's; the #defines, which have
    no storage, are dropped."""
    path, header, _, _ = emitted[case]
    p = path.stem
    tables, defines = read_header(header)
    src = tmp_path / "keep.c"
    refs = ", ".join(f"(const void *){t}" for t in sorted(tables))
    src.write_text(f'#include "{p}.h"\nconst void *const keep_tables[] = {{ {refs} }};\n'
                   "int main(void) { return 0; }\n")
    elf = _arm_elf(tmp_path, [src, *_table_sources(path)], [path.parent], gc=False)
    before = _objects(strict_parse(path))
    after = _objects(_update(path, elf, tmp_path / "updated.a2l"))
    syms = _symbols(elf)
    assert set(after) == {n for n in before if n in tables}
    for name, o in after.items():
        assert o["address"] == syms[name][0] != 0, name
        assert _without_address(o) == _without_address(before[name]), name


def test_update_from_the_example_firmware_and_the_runtime_config(emitted, tmp_path):
    """runtime/examples' Cortex-M firmware (the reference runtime and its rd_config): the tables it
    uses get their addresses. Header-only: a table it does not use is not in the image and is
    dropped. Split (mmst_table2.c): the tables are placed together in a calibration section
    (MMST_TABLE2_CALIB_SECTION), which --gc-sections keeps or drops as a whole, so that every
    table is in the image with its address (compiled with -fdata-sections and no section, an
    unused table would be dropped from the image but keep its DWARF entry: a2ltool would give
    it address 0). The #define constants become addressable as the ANNOTATION of each says:
    linked to the member of the firmware's rd_config object (``car_config`` in the example)."""
    path, *_ = emitted["mmst_table2"]
    split = bool(_table_sources(path))
    calib = ('-DMMST_TABLE2_CALIB_SECTION=__attribute__((section(".calib")))',) if split else ()
    elf = _arm_elf(tmp_path, [RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "firmware_main.c",
                              *_table_sources(path)], [RUNTIME, EXAMPLES, path.parent], gc=True, defines=calib)
    syms = _symbols(elf)
    before = _objects(strict_parse(path))
    after = _objects(_update(path, elf, tmp_path / "updated.a2l"))
    assert "mmst_table2_gain" in after and "mmst_table2_bank_cg_height_m" in after
    assert set(after) == {n for n in before if n in syms}
    assert ("mmst_table2_gain_peak_ltr" in after) == split  # (runtime/examples does not read it)
    if split:  # every table in the calibration section
        heads = run([require_tool("arm-none-eabi-objdump"), "-t", elf]).stdout
        assert all(re.search(rf"\s\.calib\s+\w+\s+{n}$", heads, re.M) for n in after), heads[-2000:]
    for name, o in after.items():
        assert o["address"] == syms[name][0] != 0, name
        assert _without_address(o) == _without_address(before[name]), name
    # link every #define that the runtime stores to its member of car_config, as annotated
    text = path.read_text()
    linked = {}
    for name, o in before.items():
        if o["symbol_link"] is not None:
            continue
        note = " ".join(s for a in o["annotation"] for s in a["annotation_text"]["annotation_text_list"])
        m = re.search(r"stores it in member (\w+) of the caller's (\w+)", note)
        if m and m.group(2) == "rd_config":
            linked[name] = m.group(1)
            block = re.search(rf"/begin CHARACTERISTIC {name} .*?(?=\n\s*/end CHARACTERISTIC)", text, re.S)
            text = text[:block.end()] + f'\n      SYMBOL_LINK "car_config.{m.group(1)}" 0' + text[block.end():]
    assert {"MMST_TABLE2_MMST_ALPHA", "MMST_TABLE2_ACTIVATION_THRESHOLD_MPS2",
            "MMST_TABLE2_MMST_MIN_DWELL_SAMPLES"} <= set(linked)
    (tmp_path / "linked.a2l").write_text(text)
    after = _objects(_update(tmp_path / "linked.a2l", elf, tmp_path / "linked_updated.a2l"))
    base, size = syms["car_config"]
    addrs = {name: after[name]["address"] for name in linked}
    assert all(base <= a < base + size for a in addrs.values()), (addrs, base, size)
    assert len(set(addrs.values())) == len(addrs)
    for name in linked:  # the type a2ltool found in DWARF is the A2L's (float or unsigned int)
        assert _without_address(after[name]) == _without_address(before[name]) | {
            "symbol_link": after[name]["symbol_link"]}, name

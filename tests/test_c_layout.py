"""The C layouts and the tables' CRC-32 (issue 13, item 5): ``output.c_layout: split`` (the
default: N.h with the macros and ``extern const`` declarations, N.c with the definitions, once in
the image, each with the section hook N_CALIB_SECTION) and ``header_only`` (``static const`` in
N.h); the CRC-32 both carry (``rolldesign.emit.tablecrc``) against an independent computation
and against the runtime's, which refuses corrupted tables at start-up (``rd_init``,
``rd_sliding_check``: RD_ERR_CRC); and the golden check of N.c.

The runtime feeds each element least significant byte first on any target; only the
little-endian path runs here (no big-endian toolchain in CI)."""

from __future__ import annotations

import re
import struct
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.emit import emit_all
from rolldesign.emit.golden import _COMMENT_RE, code_crcs, code_tables, compare, crc_mismatches, unit_within_noise
from rolldesign.emit.noise import noise_model
from rolldesign.emit.tablecrc import GROUPS, c_hex32, crc32, design_tables, group_crcs, table_bytes

from .helpers import design_for
from .test_runtime_support import RUNTIME, RUNTIME_C, WARN, c_sources, require_tool, run, write_header

ROOT = Path(__file__).resolve().parents[1]
SPECS = ("mmst_table2", "lmi_bus")
LAYOUTS = ("split", "header_only")
RD_OK, RD_ERR_CRC = 0, 9


def _files(name: str, layout: str, **over) -> dict[str, str]:
    return design_for(name, artifacts=True, overrides={"output": {"c_layout": layout, **over}})


def _design(name: str, layout: str = "split", **over):
    return design_for(name, overrides={"output": {"c_layout": layout, **over}})


def _crc32_bitwise(data: bytes) -> int:
    """CRC-32 of IEEE 802.3 written out from its definition (reflected 0xEDB88320, init and final
    XOR 0xFFFFFFFF), independently of zlib and of the emitter."""
    c = 0xFFFFFFFF
    for byte in data:
        c ^= byte
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
    return c ^ 0xFFFFFFFF


# --------------------------------------------------------------------------- the CRC definition
def test_crc32_is_the_ieee_crc_and_the_bytes_are_little_endian_ieee754():
    assert crc32(b"123456789") == _crc32_bitwise(b"123456789") == 0xCBF43926  # the check value
    assert crc32(b"") == 0
    a = np.array([[1.0, -0.5], [3.25, 1e-7]], dtype=np.float32)
    assert table_bytes(a) == b"".join(struct.pack("<f", float(x)) for x in a.ravel())
    d = a.astype(np.float64)
    assert table_bytes(d) == b"".join(struct.pack("<d", float(x)) for x in d.ravel())
    assert table_bytes(np.array([1, 0, 1], dtype=np.uint8)) == b"\x01\x00\x01"
    assert table_bytes(a.astype(">f4")) == table_bytes(a)  # the bytes, not the host's order
    with pytest.raises(TypeError):
        table_bytes(np.array([1, 2], dtype=np.int64))
    assert c_hex32(0xCBF43926) == "0xcbf43926u" and c_hex32(0) == "0x00000000u"


@pytest.mark.parametrize("name", SPECS)
@pytest.mark.parametrize("scalar", ["float", "double"])
def test_header_crcs_are_the_crc32_of_the_emitted_tables(name, scalar):
    """The CRC macros of N.h are the CRC-32 of the tables as N.c (or the header-only N.h) writes
    them, in the documented order, computed here with zlib and bitwise; both layouts carry the
    same values and the same table text."""
    texts = {}
    for layout in LAYOUTS:
        files = _files(name, layout, c_scalar=scalar)
        h = _COMMENT_RE.sub("", files[f"{name}/{name}.h"])
        src = _COMMENT_RE.sub("", files.get(f"{name}/{name}.c", files[f"{name}/{name}.h"]))
        tables = code_tables(src, name)
        stated = {m[len(name) + 1:]: v for m, (_, v) in code_crcs(h).items()}
        assert set(stated) == {g.macro for g in GROUPS}
        for g in GROUPS:
            if g.requires not in tables:
                assert stated[g.macro] == "0x00000000u", g
                continue
            data = b"".join(table_bytes(tables[t]) for t in g.tables if t in tables)
            assert len(data) == sum(tables[t].size * tables[t].itemsize for t in g.tables if t in tables)
            assert stated[g.macro] == c_hex32(zlib.crc32(data)) == c_hex32(_crc32_bitwise(data)), g
        # the emitter's values are the ones the C text holds
        real = np.float32 if scalar == "float" else np.float64
        for key, values in design_tables(_design(name, layout, c_scalar=scalar)).items():
            assert np.array_equal(tables[key], np.ravel(values)) and tables[key].dtype == values.dtype, key
            assert values.dtype in (real, np.uint8)
        texts[layout] = {k: v.tobytes() for k, v in tables.items()}
    assert texts["split"] == texts["header_only"]
    if name == "lmi_bus":  # every group is exercised
        assert "sm_robust_s_row" in tables and "gain" in tables


# --------------------------------------------------------------------------- the two layouts
@pytest.mark.parametrize("name", SPECS)
def test_split_declares_in_the_header_and_defines_once_in_the_source(name):
    files = _files(name, "split")
    assert sorted(files) == sorted(f"{name}/{name}.{s}" for s in ("h", "c", "json", "a2l"))
    h, c = files[f"{name}/{name}.h"], files[f"{name}/{name}.c"]
    P = name.upper()
    tables = set(code_tables(_COMMENT_RE.sub("", c), name))
    assert tables and not code_tables(_COMMENT_RE.sub("", h), name)  # no definition in the header
    for t in tables:
        decl = re.search(rf"^extern const [\w ]+ {name}_{t}(\[\w+\])+;$", h, re.M)
        defn = re.search(rf"^const [\w ]+ {name}_{t}(\[\w+\])+ {P}_CALIB_SECTION = \{{", c, re.M)
        assert decl and defn, t
        assert decl.group(0)[len("extern "):-1] == defn.group(0)[:defn.group(0).index(f" {P}_CALIB")], t
    assert "static const" not in h and "static" not in _COMMENT_RE.sub("", c)
    assert f'#include "{name}.h"' in c and f"#ifndef {P}_CALIB_SECTION\n#define {P}_CALIB_SECTION\n#endif" in c
    assert f"#if {P}_TABLE_CRC32 != " in c


@pytest.mark.parametrize("name", SPECS)
def test_header_only_keeps_static_tables_in_the_header(name):
    files = _files(name, "header_only")
    assert sorted(files) == sorted(f"{name}/{name}.{s}" for s in ("h", "json", "a2l"))
    h = files[f"{name}/{name}.h"]
    assert "extern const" not in h and "CALIB_SECTION" not in h
    assert code_tables(_COMMENT_RE.sub("", h), name) and re.search(r"^static const", h, re.M)
    # the rest of the header is the split header's: the same macros (but the spec's hash: the
    # layout is a key of the spec)
    defs = lambda t: re.findall(r"^#define (?!\w+_SPEC_SHA256)\w+ .*$", t, re.M)  # noqa: E731
    assert defs(h) == defs(_files(name, "split")[f"{name}/{name}.h"])


def test_the_default_layout_is_split_and_a_bad_layout_is_refused(tmp_path):
    from rolldesign.spec.schema import Output

    assert Output().c_layout == "split"
    assert _design("mmst_table2").spec.output.c_layout == "split"
    import yaml

    spec = tmp_path / "car.yaml"
    d = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    d.setdefault("output", {})["c_layout"] = "source_only"
    spec.write_text(yaml.safe_dump(d, sort_keys=False))
    r = CliRunner().invoke(app, ["validate", str(spec)])
    assert r.exit_code == 2 and "output.c_layout" in r.output, r.output


def _two_units(tmp_path: Path, header: Path) -> Path:
    """An image of two units that both include the header and read a table, linked with its
    tables (N.c, split) and main."""
    n, cc = header.stem, require_tool("gcc")
    srcs = []
    for unit in ("a", "b"):
        src = tmp_path / f"{unit}.c"
        src.write_text(f'#include "{n}.h"\nfloat read_{unit}(unsigned int i);\n'
                       f"float read_{unit}(unsigned int i) {{ return {n}_bank_cg_height_m[i]; }}\n")
        srcs.append(src)
    main = tmp_path / "main.c"
    main.write_text("float read_a(unsigned int i);\nfloat read_b(unsigned int i);\n"
                    "int main(void) { return read_a(0u) == read_b(0u) ? 0 : 1; }\n")
    exe = tmp_path / "two"
    run([cc, *WARN, "-O0", f"-I{header.parent}", main, *srcs, *c_sources(header), "-o", exe])
    run([exe])
    return exe


def test_split_tables_exist_once_in_an_image_of_two_units(tmp_path):
    """Split: two units include N.h, the tables are in the image once (global symbols of N.c).
    Header-only: each unit has its own copy (local symbols): the reason split is the default."""
    des = _design("mmst_table2")
    counts = {}
    for layout in LAYOUTS:
        exe = _two_units(tmp_path / layout, write_header(des, tmp_path / layout, layout=layout))
        syms = run(["nm", exe]).stdout
        counts[layout] = re.findall(r" ([rR]) mmst_table2_bank_cg_height_m$", syms, re.M)
    assert counts["split"] == ["R"]
    assert counts["header_only"] == ["r", "r"]


@pytest.mark.parametrize("cc", ["gcc", "arm-none-eabi-gcc"])
def test_the_section_hook_places_every_table(tmp_path, cc):
    exe = require_tool(cc)
    name = "lmi_bus"  # every kind of table: bank, gains, sliding mode, robust
    header = write_header(_design(name), tmp_path, layout="split")
    (src,) = c_sources(header)
    obj = tmp_path / "t.o"
    arch = ["-mcpu=cortex-m4", "-mthumb"] if cc.startswith("arm") else []
    run([exe, *WARN, *arch, "-O2", "-fdata-sections", f"-I{header.parent}",
         '-DLMI_BUS_CALIB_SECTION=__attribute__((section(".calib")))', "-c", src, "-o", obj])
    objdump = "arm-none-eabi-objdump" if cc.startswith("arm") else "objdump"
    table = run([require_tool(objdump), "-t", obj]).stdout
    placed = set(re.findall(rf"\s\.calib\s+\w+\s+({name}_\w+)$", table, re.M))
    assert placed == {f"{name}_{t}" for t in code_tables(_COMMENT_RE.sub("", src.read_text()), name)}
    assert len(placed) == 16  # 5 bank, 3 gain, 6 scheduled and 2 robust sliding-mode tables


# --------------------------------------------------------------------------- the runtime's check
PROBE = r"""
#include <stdio.h>
#include <string.h>
#include "{n}.h"
#include "rolldesign_runtime.h"

static const rd_config cfg = RD_CONFIG({n}, {P});
static const rd_config cfg_estimator = RD_CONFIG_NO_GAINS({n}, {P}); /* PREFIX_BANK_CRC32 */
#if {P}_HAS_SLIDING_MODE
static const rd_sliding_config sm[2] = {{RD_SLIDING_CONFIG({n}, {P}), RD_SLIDING_CONFIG_ROBUST({n}, {P})}};
#endif
static rd_real_t ram[4096];
static unsigned char ram_u8[256];

/* rd_init of c; prints its status and whether the state was left as it was (0xA5 bytes). */
static void init(const char *what, const rd_config *c)
{{
    rd_state st;
    unsigned char before[sizeof(rd_state)];
    int s;
    memset(&st, 0xA5, sizeof st);
    memcpy(before, &st, sizeof st);
    s = (int)rd_init(&st, c);
    printf("%s %d %d\n", what, s, memcmp(before, &st, sizeof st) == 0);
}}

/* A RAM copy of n reals at src with byte `at` (of the copy) flipped by `bit` (0: unchanged). */
static const rd_real_t *copy(const void *src, size_t n, size_t at, unsigned int bit)
{{
    memcpy(ram, src, n * sizeof(rd_real_t));
    ((unsigned char *)ram)[at] ^= (unsigned char)bit;
    return ram;
}}

int main(void)
{{
    const size_t m = (size_t){P}_N_MODELS;
    const size_t w = sizeof(rd_real_t);
    rd_config c;
    init("header", &cfg);
    init("no_gains", &cfg_estimator);
    c = cfg_estimator; c.bd = (const rd_real_t (*)[2])copy(cfg.bd, 2u * m, 0u, 1u); init("no_gains_bd", &c);
    c = cfg; c.ad = (const rd_real_t (*)[4])copy(cfg.ad, 4u * m, 0u, 0u); init("ram_copy", &c);
    c = cfg; c.ad = (const rd_real_t (*)[4])copy(cfg.ad, 4u * m, 0u, 1u); init("ad_first_lsb", &c);
    c = cfg; c.ad = (const rd_real_t (*)[4])copy(cfg.ad, 4u * m, 4u * m * w - 1u, 0x80u); init("ad_last_sign", &c);
    c = cfg; c.bd = (const rd_real_t (*)[2])copy(cfg.bd, 2u * m, w, 0x10u); init("bd", &c);
    c = cfg; c.cg_height_m = copy(cfg.cg_height_m, m, 2u, 4u); init("cg_height_m", &c);
    c = cfg; c.roll_stiffness = copy(cfg.roll_stiffness, m, 1u, 1u); init("roll_stiffness", &c);
    c = cfg; c.roll_damping = copy(cfg.roll_damping, m, m * w - 1u, 1u); init("roll_damping", &c);
    c = cfg; c.roll_damping = NULL; init("roll_damping_null", &c);
    c = cfg; c.gain = copy(cfg.gain, m, 0u, 1u); init("gain", &c);
    memcpy(ram_u8, cfg.gain_feasible, m); ram_u8[m - 1u] ^= 1u;
    c = cfg; c.gain_feasible = ram_u8; init("gain_feasible", &c);
    c = cfg; c.table_crc32 ^= 0x80000000u; init("crc_macro", &c);
#if {P}_HAS_SLIDING_MODE
    {{
        rd_sliding_config s;
        const size_t rows = m * (size_t){P}_SM_N_SPEEDS;
        printf("sm %d %d\n", (int)rd_sliding_check(&sm[0]), (int)rd_sliding_check(&sm[1]));
        s = sm[0]; s.equivalent = copy(sm[0].equivalent, 4u * rows, 4u * rows * w - 1u, 1u);
        printf("sm_equivalent %d\n", (int)rd_sliding_check(&s));
        s = sm[0]; s.switching_gain = copy(sm[0].switching_gain, rows, 0u, 1u);
        printf("sm_switching_gain %d\n", (int)rd_sliding_check(&s));
        s = sm[1]; s.surface = copy(sm[1].surface, 4u, 3u, 1u);
        printf("sm_robust_surface %d\n", (int)rd_sliding_check(&s));
        s = sm[1]; s.inverse_speed = copy(sm[1].inverse_speed, (size_t){P}_SM_N_SPEEDS, 0u, 1u);
        printf("sm_robust_inverse_speed %d\n", (int)rd_sliding_check(&s));
    }}
#endif
    return 0;
}}
"""


def _probe(tmp_path: Path, header: Path, *, double: bool = False, extra_sources=()) -> dict[str, list[int]]:
    n = header.stem
    src = tmp_path / "probe.c"
    src.write_text(PROBE.format(n=n, P=n.upper()))
    exe = tmp_path / "probe"
    run([require_tool("gcc"), *WARN, "-O2", *(["-DRD_REAL_IS_DOUBLE=1"] if double else []), f"-I{RUNTIME}",
         f"-I{header.parent}", src, RUNTIME_C, *(extra_sources or c_sources(header)), "-o", exe])
    return {ln.split()[0]: [int(v) for v in ln.split()[1:]] for ln in run([exe]).stdout.splitlines()}


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("name,scalar", [("mmst_table2", "float"), ("lmi_bus", "float"), ("mmst_table2", "double")])
def test_rd_init_accepts_the_tables_and_refuses_a_corrupted_byte(tmp_path, layout, name, scalar):
    """The unmodified tables (and a RAM copy of them) pass; one flipped bit in any table the
    config reads (first, last and sign bytes included), a NULL table or another CRC gives
    RD_ERR_CRC and leaves the state as it was. rd_sliding_check does the same for the sliding-
    mode tables, scheduled and robust."""
    header = write_header(_design(name, c_scalar=scalar), tmp_path, layout=layout)
    got = _probe(tmp_path, header, double=scalar == "double")
    assert got.pop("header") == [RD_OK, 0] and got.pop("ram_copy") == [RD_OK, 0]
    assert got.pop("no_gains") == [RD_OK, 0]  # the bank's own CRC (BANK_CRC32)
    sm = {k: got.pop(k) for k in list(got) if k.startswith("sm")}
    assert got and all(v == [RD_ERR_CRC, 1] for v in got.values()), got
    if name == "lmi_bus":
        assert sm.pop("sm") == [RD_OK, RD_OK]
        assert sm and all(v == [RD_ERR_CRC] for v in sm.values()), sm


def test_a_corrupted_generated_source_fails_rd_init(tmp_path):
    """A copy of the generated mmst_table2.c with one gain's last digit changed compiles (its
    guard compares the header's CRC macro with its own copy, which did not change), and rd_init
    refuses it: RD_ERR_CRC. The unmodified copy passes."""
    header = write_header(_design("mmst_table2"), tmp_path / "gen", layout="split")
    (src,) = c_sources(header)
    text = src.read_text()
    m = re.search(r"_gain\[MMST_TABLE2_N_MODELS\] MMST_TABLE2_CALIB_SECTION = \{\n\s+(\d+\.\d*)(\d)f", text)
    bad = tmp_path / "bad" / "mmst_table2.c"
    bad.parent.mkdir()
    bad.write_text(text[:m.start(2)] + str((int(m.group(2)) + 1) % 10) + text[m.end(2):])
    assert _probe(tmp_path, header, extra_sources=[src])["header"] == [RD_OK, 0]
    assert _probe(tmp_path, header, extra_sources=[bad])["header"] == [RD_ERR_CRC, 1]


def test_a_source_and_header_of_two_runs_do_not_compile(tmp_path):
    """N.c guards its pair: with the header of another run (other tables, another CRC) the build
    stops at N.c's #error, naming both files. (The .c is copied alone: beside its own header,
    `#include "N.h"` finds that one first.)"""
    a = write_header(_design("mmst_table2"), tmp_path / "a", layout="split")
    b = write_header(_design("mmst_table2", c_scalar="double"), tmp_path / "b", layout="split")
    (src,) = c_sources(a)
    alone = tmp_path / "src" / src.name
    alone.parent.mkdir()
    alone.write_text(src.read_text())
    p = subprocess.run([require_tool("gcc"), *WARN, f"-I{b.parent}", "-c", str(alone), "-o", str(tmp_path / "x.o")],
                       capture_output=True, text=True)
    assert p.returncode != 0 and "come from different rolldesign runs" in p.stderr, p.stderr


# --------------------------------------------------------------------------- the golden check
def test_golden_check_of_the_source_and_its_crc():
    """N.c is compared by meaning like N.h; a table value moved within noise changes the CRC,
    which is then checked against the tables of the file on disk, not against the fresh build's
    (noise may flip a float32 bit); a CRC that is not its tables' is a structural difference;
    a unit whose N.h and N.c state different CRCs is not kept by synth."""
    name = "mmst_table2"
    d = _design(name)
    files, model = emit_all(d), noise_model(d)
    rel_c, rel_h = f"{name}/{name}.c", f"{name}/{name}.h"
    c, h = files[rel_c], files[rel_h]
    assert compare(rel_c, c, c, model).same
    # one float32 ulp of a gain: within its allowance; with the CRC the moved table gives
    lit = re.search(r"_gain\[\w+\] \w+ = \{\n\s+([\d.]+)f", c).group(1)
    moved = f"{float(np.nextafter(np.float32(lit), np.float32(np.inf)))!r}"
    moved = np.format_float_positional(np.float32(moved), unique=True)
    c2 = c.replace(f" {lit}f,", f" {moved}f,", 1)
    assert c2 != c
    old = code_crcs(_COMMENT_RE.sub("", c))[f"{name.upper()}_TABLE_CRC32"][1]
    new = c_hex32(group_crcs(code_tables(_COMMENT_RE.sub("", c2), name))["TABLE_CRC32"])
    assert new != old
    stale = compare(rel_c, c2, c, model)  # the old CRC with the moved table: not its tables' CRC
    assert stale.structure and "TABLE_CRC32" in stale.structure and "is not the CRC-32" in stale.structure
    c3, h3 = c2.replace(old, new), h.replace(old, new)
    ok = compare(rel_c, c3, c, model)
    assert ok.same and ok.within == 1
    assert compare(rel_h, h3, h, model).same  # (the split header has no tables: checked with N.c)
    assert compare(rel_h, h.replace(old, new).replace("row-major", "col-major", 1), h, model).structure
    # the unit: the pair must agree
    assert crc_mismatches({rel_h: h3, rel_c: c3}) == []
    (msg,) = crc_mismatches({rel_h: h, rel_c: c3})
    assert f"{name.upper()}_TABLE_CRC32" in msg
    on_disk = dict(files, **{rel_c: c3, rel_h: h3})
    assert unit_within_noise(files, on_disk, lambda u: model) == [name]
    assert unit_within_noise(files, dict(on_disk, **{rel_h: h}), lambda u: model) == []
    # header-only: the CRC is checked against the header's own tables
    ho = _files(name, "header_only")[rel_h]
    ho_model = noise_model(_design(name, "header_only"))
    assert compare(rel_h, ho, ho, ho_model).same
    assert compare(rel_h, ho.replace(old, "0x00000001u"), ho, ho_model).structure


def test_check_reports_a_corrupted_source(tmp_path):
    out = tmp_path / "gen"
    spec = str(ROOT / "specs" / "mmst_table2.yaml")
    assert CliRunner().invoke(app, ["synth", spec, "--out", str(out)]).exit_code == 0
    src = out / "mmst_table2" / "mmst_table2.c"
    assert src.exists()
    good = src.read_text()
    src.write_text(good.replace("36000.0f,", "36000.5f,", 1))
    r = CliRunner().invoke(app, ["check", spec, "--out", str(out)])
    assert r.exit_code == 1 and f"stale: {src} (differs:" in r.output, r.output
    assert "mmst_table2_bank_roll_stiffness" in r.output and "is not the CRC-32" in r.output
    src.write_text(good)
    assert CliRunner().invoke(app, ["check", spec, "--out", str(out)]).exit_code == 0


def test_a_switch_to_header_only_removes_the_source_and_check_names_a_leftover(tmp_path):
    """synth of a header-only spec over a split unit removes the old N.c (it would define the
    tables a second time beside the header's static ones); check reports an N.c left beside a
    header-only header; back to split, synth writes it again."""
    import yaml

    out, spec = tmp_path / "gen", tmp_path / "mmst_table2.yaml"
    d = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    d.pop("design", None)  # (the estimator's tables suffice here, and it designs in a second)
    for layout in ("split", "header_only", "split"):
        d.setdefault("output", {})["c_layout"] = layout
        spec.write_text(yaml.safe_dump(d, sort_keys=False))
        r = CliRunner().invoke(app, ["synth", str(spec), "--out", str(out)])
        assert r.exit_code == 0, r.output
        names = sorted(p.name for p in (out / "mmst_table2").iterdir())
        want = ["mmst_table2.a2l", "mmst_table2.h", "mmst_table2.json"]
        assert names == sorted(want + (["mmst_table2.c"] if layout == "split" else [])), (layout, names)
        assert CliRunner().invoke(app, ["check", str(spec), "--out", str(out)]).exit_code == 0
        left = (out / "mmst_table2" / "mmst_table2.c").read_text() if layout == "split" else None
    d["output"]["c_layout"] = "header_only"
    spec.write_text(yaml.safe_dump(d, sort_keys=False))
    assert CliRunner().invoke(app, ["synth", str(spec), "--out", str(out)]).exit_code == 0
    (out / "mmst_table2" / "mmst_table2.c").write_text(left)  # a copy put back by hand
    r = CliRunner().invoke(app, ["check", str(spec), "--out", str(out)])
    assert r.exit_code == 1 and "mmst_table2.c (not generated)" in r.output, r.output

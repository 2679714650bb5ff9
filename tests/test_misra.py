"""MISRA C:2012 on the reference runtime and on the generated headers in context (issue 13,
item 7): cppcheck's MISRA addon over every program of runtime/ and over consumers of each
committed header (one unit, and two units that both include it), and the runtime's strict
warning set and its contraction guard.

How a finding is judged (docs/misra.md has the records):

- A **program** is one cppcheck run over all of its translation units, so that the rules that look
  across units (2.5 unused macro, 5.9 internal names, 8.7 linkage) see the program. The runtime's
  programs are the ones its examples and tests build; a header's are a firmware unit that binds it
  (``rd_config``, and the sliding-mode configs where the header has them) and, for the two-unit
  build, a diagnostics unit that includes it too. Each program that binds a header links its
  tables, generated/N/N.c (the default split layout), which must have no finding (the two tests
  aside: see ``programs``).
- Every run is made **without** the inline suppressions, so that the raw finding set is compared
  with the documented one: a finding in a repository file must sit on the line after an inline
  ``cppcheck-suppress misra-c2012-R.R ; deviation RD-Dn (docs/misra.md)`` comment for its rule,
  every such comment must suppress a finding of some program (a deviation that is no longer
  needed fails, so that docs/misra.md is updated), and RD-Dn must be a record of docs/misra.md
  for that rule whose scope names the file. One more run of each runtime program **with**
  ``--inline-suppr`` shows that cppcheck itself honours the comments (nothing left outside the
  generated headers).
- The generated headers cannot carry suppressions (rolldesign/emit/ writes them, and fixes belong
  there): their findings, normalised to the header's symbol with the prefix written ``P_`` /
  ``p_``, must equal ``EXPECTED_HEADER_FINDINGS`` below, which docs/misra.md records as H-n; the
  same programs built with header_only headers (emitted into a temporary directory) add
  ``HEADER_ONLY_FINDINGS``, the records of that layout.

The configuration analysed: C99, a 32-bit Arm target (``--platform=arm32-wchar_t4``, what the
Cortex-M4 build is), compiled by GCC (``__GNUC__``: the contraction pragma's branch). The verdicts are
those of cppcheck 2.10 (Debian 12's package, which .ci/run installs); another version may judge
differently, and its version is in every failure message. Outside CI a missing cppcheck skips with
the package to install; with ``CI`` set it fails.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from .test_runtime_support import EXAMPLES, ROOT, RUNTIME, RUNTIME_C, c_sources, in_ci, require_tool, run

GENERATED = ROOT / "generated"
MISRA_DOC = ROOT / "docs" / "misra.md"
TEST_C = RUNTIME / "test"

CPPCHECK_ARGS = ("--addon=misra", "--std=c99", "--platform=arm32-wchar_t4", "-D__GNUC__=12",
                 "--suppress=missingIncludeSystem", "-q", "--template={file}:{line}:{column}:{id}")

# The strict warning set of issue 13 on top of the compile matrix's (tests/test_runtime_support.WARN);
# the last five are C-only.
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wdouble-promotion",
          "-Wshadow", "-Wcast-qual", "-Wstrict-prototypes", "-Wmissing-prototypes", "-Wfloat-equal", "-Wundef"]

# The findings of cppcheck's MISRA addon in the generated headers, in context (the programs of
# this module), by rule and header symbol ("P_" / "p_" for the vehicle's prefix). They are
# docs/misra.md's records H-n, to be fixed in rolldesign/emit/ (not suppressed: the header is
# generated). A change of the emitter that adds or removes one fails here: update both.
# The committed headers have the default layout (output.c_layout: split): N.h declares the tables
# extern const, generated/N/N.c defines them once, and every program that binds N.h links N.c.
EXPECTED_HEADER_FINDINGS = {
    # H-1, rule 2.5 (advisory), every program: macros of the header that the program does not
    # use. They are there for the consumer (versions and hash, the grid axes, the LTR limit,
    # informational constants, the constants of a section the header does not have, the CRC-32
    # of tables the program does not bind); no one program uses all of them. (P_TABLE_CRC32 and
    # P_BANK_CRC32 are read by N.c's check that N.h and N.c come from one run.)
    "2.5": {
        "P_TOOL_VERSION", "P_SPEC_FILE", "P_SPEC_SHA256", "P_N_CG_HEIGHT", "P_N_ROLL_STIFFNESS",
        "P_N_ROLL_DAMPING", "P_LTR_LIMIT", "P_HAS_BRAKE_LIMIT", "P_MMST_LAMBDA_PER_S",
        "P_ALL_GAINS_FEASIBLE", "P_HAS_SLIDING_MODE", "P_SM_N_SPEEDS", "P_SM_INPUT_IS_YAW_MOMENT",
        "P_SM_BRAKE_FORCE_PER_INPUT", "P_SM_BOUNDARY_LAYER", "P_SM_INTERP_INVERSE_SPEED",
        "P_SM_HAS_ROBUST", "P_SM_ROBUST_SWITCHING_GAIN", "P_SM_CRC32", "P_SM_ROBUST_CRC32",
    },
}

# The findings that the header_only layout (output.c_layout: header_only, the tables static const
# in N.h) adds to those of EXPECTED_HEADER_FINDINGS, in the same programs built with header_only
# headers (test_header_only_layout_keeps_its_records): docs/misra.md's records for that layout
# only. The split layout has none of them (its tables have external linkage, one definition).
HEADER_ONLY_FINDINGS = {
    # H-2, rule 5.9 (advisory), two units: the static tables are defined in each unit that includes
    # the header (the same internal identifier twice, and the table twice in flash). Not listed
    # for p_bank_cg_height_m: the addon reports one rule per site, and that site reports 8.9 (H-3).
    "5.9": {
        "p_bank_ad", "p_bank_bd", "p_bank_roll_stiffness", "p_bank_roll_damping", "p_gain",
        "p_gain_peak_ltr", "p_gain_feasible", "p_sm_speed_mps", "p_sm_inverse_speed", "p_sm_k",
        "p_sm_s_row", "p_sm_eq_row", "p_sm_switching_gain_table", "p_sm_robust_s_row",
        "p_sm_robust_eq_row",
    },
    # H-3, rule 8.9 (advisory): a static table that one function of the unit uses (the second unit
    # reads the CG heights in one function; two_vehicles.c binds its configs inside main).
    "8.9": {
        "p_bank_ad", "p_bank_bd", "p_bank_cg_height_m", "p_bank_roll_stiffness", "p_bank_roll_damping",
        "p_gain", "p_gain_feasible",
    },
}
# ... and P_BANK_CRC32 is an unused macro (2.5) there too: without N.c no unit reads it. H-1's
# reason says so; it is not a symbol of a record of its own.
HEADER_ONLY_ALSO_UNUSED = {"P_BANK_CRC32"}


# --------------------------------------------------------------------------- cppcheck
def _cppcheck() -> str:
    """cppcheck with its MISRA addon; skip outside CI, fail in CI."""
    path = shutil.which("cppcheck")
    if path is None:
        msg = "cppcheck not found (apt-get install cppcheck: its MISRA C:2012 addon is part of the package)"
        if in_ci():
            pytest.fail(f"{msg}; CI is set, so the MISRA check may not skip")
        pytest.skip(f"{msg}; skipped because CI is not set")
    return path


@functools.lru_cache(maxsize=None)
def _version(cppcheck: str) -> str:
    return run([cppcheck, "--version"]).stdout.strip()


@dataclasses.dataclass(frozen=True)
class Program:
    """One cppcheck run: the translation units of one program, its include path and defines."""

    name: str
    sources: tuple
    includes: tuple = ()
    defines: tuple = ()
    kind: str = "runtime"  # "runtime", "one unit" or "two units" (a header consumer)


@dataclasses.dataclass(frozen=True)
class Finding:
    file: str  # relative to the repository, or the file name of a file the test wrote
    line: int
    rule: str  # "2.5", or a cppcheck id that is not a MISRA rule
    text: str  # the source line, stripped


def _rel(path: str, scratch: Path) -> str:
    p = Path(path).resolve()
    for base in (ROOT, scratch):
        try:
            return str(p.relative_to(base.resolve()))
        except ValueError:
            pass
    return str(p)


def _line(path: Path, n: int) -> str:
    lines = path.read_text().splitlines()
    return lines[n - 1].strip() if 0 < n <= len(lines) else ""


def analyse(cppcheck: str, prog: Program, scratch: Path, *, inline_suppr: bool = False) -> list[Finding]:
    """cppcheck --addon=misra on ``prog``; every reported line as a Finding. Anything cppcheck
    prints that is not a finding (the addon missing, an include not found) fails here."""
    cmd = [cppcheck, *CPPCHECK_ARGS, *(["--inline-suppr"] if inline_suppr else []),
           *(f"-I{i}" for i in prog.includes), *prog.defines, *map(str, prog.sources)]
    p = subprocess.run(cmd, cwd=scratch, capture_output=True, text=True, timeout=600)
    out = []
    for ln in (p.stdout + p.stderr).splitlines():
        m = re.fullmatch(r"(.+):(\d+):(\d+):([\w.-]+)", ln.strip())
        if not ln.strip():
            continue
        assert m and p.returncode == 0, (f"cppcheck failed on {prog.name} ({_version(cppcheck)}):\n"
                                         f"{' '.join(cmd)}\n{p.stdout}\n{p.stderr}")
        file, line, rule = m.group(1), int(m.group(2)), m.group(4)
        rule = rule.removeprefix("misra-c2012-")
        out.append(Finding(_rel(file, scratch), line, rule, _line(Path(scratch, file), line)))
    return sorted(set(out), key=lambda f: (f.file, f.line, f.rule))


# --------------------------------------------------------------------------- the programs
def _consumer_files(d: Path, n: str) -> tuple[Path, Path]:
    """A firmware unit that binds generated/<n>/<n>.h (as docs/firmware.md shows) and a second
    unit that includes the header too (a diagnostics log of the CG height), with the header that
    declares their functions."""
    P = n.upper()
    d.mkdir(parents=True, exist_ok=True)
    (d / "vehicle.h").write_text("""\
#ifndef VEHICLE_H
#define VEHICLE_H
#include "rolldesign_runtime.h"
int vehicle_init(void);
rd_real_t vehicle_tick(rd_real_t a_y_mps2, rd_real_t roll_rad, unsigned int *selected);
rd_real_t vehicle_sliding(unsigned int model, rd_real_t speed_mps, const rd_real_t x[4]);
rd_real_t vehicle_sliding_robust(unsigned int model, rd_real_t speed_mps, const rd_real_t x[4]);
rd_real_t vehicle_cg_height_m(unsigned int model);
rd_real_t vehicle_sample_time_s(void);
#endif
""")
    one = d / "vehicle.c"
    one.write_text(f"""\
/* The firmware unit of vehicle {n}: its config (flash), its state (RAM), init and tick. */
#include "{n}.h"
#include "rolldesign_runtime.h"
/* cppcheck-suppress misra-c2012-2.5 ; deviation RD-D5 (docs/misra.md): used by rolldesign_check.h */
#define RD_CHECK_PREFIX {P}
#include "rolldesign_check.h"
#include "vehicle.h"

#if {P}_HAS_GAINS
static const rd_config vehicle_config = RD_CONFIG({n}, {P});
#else
static const rd_config vehicle_config = RD_CONFIG_NO_GAINS({n}, {P});
#endif
static rd_state vehicle_state;
#if {P}_HAS_SLIDING_MODE
static const rd_sliding_config vehicle_sm = RD_SLIDING_CONFIG({n}, {P});
#if {P}_SM_HAS_ROBUST
static const rd_sliding_config vehicle_sm_robust = RD_SLIDING_CONFIG_ROBUST({n}, {P});
#endif
#endif

int vehicle_init(void)
{{
    rd_status s = rd_init(&vehicle_state, &vehicle_config);
#if {P}_HAS_SLIDING_MODE
    if (s == RD_OK) {{
        s = rd_sliding_check(&vehicle_sm);
    }}
#if {P}_SM_HAS_ROBUST
    if (s == RD_OK) {{
        s = rd_sliding_check(&vehicle_sm_robust);
    }}
#endif
#endif
    return (int)s;
}}

rd_real_t vehicle_sample_time_s(void)
{{
    return vehicle_config.sample_time_s;
}}

rd_real_t vehicle_tick(rd_real_t a_y_mps2, rd_real_t roll_rad, unsigned int *selected)
{{
    rd_output out;
    rd_real_t u = (rd_real_t)0;
    if (rd_step(&vehicle_state, a_y_mps2, roll_rad, &out) == RD_OK) {{
        u = out.brake_force_n;
    }}
    if (selected != NULL) {{
        *selected = out.selected;
    }}
    return u;
}}
#if {P}_HAS_SLIDING_MODE

rd_real_t vehicle_sliding(unsigned int model, rd_real_t speed_mps, const rd_real_t x[4])
{{
    rd_real_t u = (rd_real_t)0;
    if (rd_sliding_command(&vehicle_sm, model, speed_mps, x, &u) != RD_OK) {{
        u = (rd_real_t)0;
    }}
    return u;
}}
#if {P}_SM_HAS_ROBUST

rd_real_t vehicle_sliding_robust(unsigned int model, rd_real_t speed_mps, const rd_real_t x[4])
{{
    rd_real_t u = (rd_real_t)0;
    if (rd_sliding_command(&vehicle_sm_robust, model, speed_mps, x, &u) != RD_OK) {{
        u = (rd_real_t)0;
    }}
    return u;
}}
#endif
#endif
""")
    two = d / "vehicle_log.c"
    two.write_text(f"""\
/* A second unit of the same image that includes {n}.h too: the CG height of a model, for a log. */
#include "{n}.h"
#include "rolldesign_runtime.h"
#include "vehicle.h"

rd_real_t vehicle_cg_height_m(unsigned int model)
{{
    rd_real_t h = (rd_real_t)0;
    if (model < (unsigned int){P}_N_MODELS) {{
        h = {n}_bank_cg_height_m[model];
    }}
    return h;
}}
""")
    return one, two


def headers(generated: Path = GENERATED) -> list[Path]:
    return sorted(generated.glob("*/*.h"))


TEST_DEFINES = ('-DRD_TEST_HEADER="mmst_table2.h"', "-DRD_TEST_P=mmst_table2", "-DRD_TEST_PU=MMST_TABLE2")
PLANT_STUB = "drive_plant.h"  # the test's stand-in for the plant header test_runtime_safety writes


def programs(scratch: Path, generated: Path = GENERATED) -> list[Program]:
    """Every program of runtime/ and the consumers of every committed header (or of the headers
    under ``generated``, laid out as generated/ is)."""
    gen = (generated / "mmst_table2", generated / "lmi_bus")
    inc = (RUNTIME, EXAMPLES, *gen, scratch)
    (scratch / PLANT_STUB).write_text("static const double plant_ad[2][4] = {{1.0, 0.001, -0.02, 0.99},"
                                      " {1.0, 0.001, -0.03, 0.99}};\n"
                                      "static const double plant_bd[2][2] = {{4e-7, 8e-4}, {4e-7, 9e-4}};\n")
    # The generated tables (generated/N/N.c, split layout) are linked once into each image that
    # binds N.h, and analysed with it; they must have no finding. Not into the two tests: their
    # computed #include RD_TEST_HEADER hides their uses of the header's macros from the addon
    # (see docs/misra.md), so a direct include of the header through N.c would make every macro
    # an unused one (2.5) of those programs.
    car = tuple(c_sources(gen[0]))  # mmst_table2.c
    both = tuple(c_sources(*gen))
    progs = [
        Program("firmware image", (RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "firmware_main.c", *car),
                inc),
        Program("host example", (RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "host_main.c", *car), inc),
        Program("two vehicles", (RUNTIME_C, EXAMPLES / "two_vehicles.c", *both), inc),
        Program("contract test", (RUNTIME_C, TEST_C / "rd_contract_test.c"), inc, TEST_DEFINES),
        Program("long drive test", (RUNTIME_C, TEST_C / "rd_long_drive_test.c"), inc,
                (*TEST_DEFINES, f'-DDRIVE_PLANT_HEADER="{PLANT_STUB}"')),
    ]
    for h in headers(generated):
        n = h.stem
        one, two = _consumer_files(scratch / n, n)
        hinc = (RUNTIME, h.parent, one.parent)
        tables = tuple(c_sources(h))  # generated/N/N.c (split layout), or nothing (header_only)
        progs.append(Program(f"{n}, one unit", (RUNTIME_C, one, *tables), hinc, kind="one unit"))
        progs.append(Program(f"{n}, two units", (RUNTIME_C, one, two, *tables), hinc, kind="two units"))
    return progs


@dataclasses.dataclass(frozen=True)
class Analysis:
    scratch: Path  # the consumers and stubs this module wrote
    findings: dict  # {Program: [Finding]}, raw (no suppression applied)


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Analysis:
    """The raw findings of every program (about 2 s each)."""
    cppcheck = _cppcheck()
    scratch = tmp_path_factory.mktemp("misra")
    return Analysis(scratch, {prog: analyse(cppcheck, prog, scratch) for prog in programs(scratch)})


def _is_header(f: Finding) -> bool:
    """A finding in a committed generated header (generated/N/N.h). Findings in the generated
    tables (generated/N/N.c, split layout) are not: they must be none (judged with the runtime's)."""
    return f.file.startswith("generated/") and f.file.endswith(".h")


# --------------------------------------------------------------------------- the runtime
@dataclasses.dataclass(frozen=True)
class Suppression:
    file: str
    line: int  # the line it applies to (the one after the comment)
    rule: str
    deviation: str


SUPPRESS = re.compile(r"^\s*/\* cppcheck-suppress misra-c2012-(\d+\.\d+) ; deviation (RD-D\d+) \(docs/misra\.md\)")


def suppressions(files=None, base: Path = ROOT) -> list[Suppression]:
    """Every inline suppression of ``files`` (default: the runtime's sources), each applying to
    the line after it (they stand on a line of their own)."""
    out = []
    for path in sorted(RUNTIME.rglob("*.[ch]")) if files is None else files:
        lines = path.read_text().splitlines()
        for i, ln in enumerate(lines):
            if "cppcheck-suppress" not in ln or not ln.lstrip().startswith("/*"):
                continue
            m = SUPPRESS.match(ln)
            assert m, f"{path}:{i + 1}: a suppression must name its deviation: {ln.strip()}"
            out.append(Suppression(str(path.relative_to(base)), i + 2, m.group(1), m.group(2)))
    return out


def deviation_records() -> dict[str, dict[str, str]]:
    """docs/misra.md's deviation records: {"RD-D1": {"rule": "20.10", "scope": "...", ...}}."""
    text = MISRA_DOC.read_text()
    recs = {}
    for m in re.finditer(r"^### (RD-D\d+|H-\d+)\b.*?$(.*?)(?=^#{2,3} |\Z)", text, re.M | re.S):
        rows = dict(re.findall(r"^\| \*\*(\w[\w ]*)\*\* \| (.*?) \|$", m.group(2), re.M))
        recs[m.group(1)] = {k.lower(): v for k, v in rows.items()}
    return recs


@pytest.mark.slow
def test_runtime_findings_are_exactly_the_documented_deviations(results):
    """Every finding outside the generated headers (runtime/, and the consumers this module
    writes) is on the line an inline suppression for its rule applies to, and every suppression
    suppresses a finding of some program. (The plant stub of the long-drive test stands in for a
    file test_runtime_safety.py writes; its tables are not judged.)"""
    sups = suppressions() + suppressions(sorted(results.scratch.rglob("*.[ch]")), results.scratch)
    sites = {(s.file, s.line, s.rule) for s in sups}
    unexpected, seen = [], set()
    for prog, found in results.findings.items():
        for f in found:
            if _is_header(f) or f.file == PLANT_STUB:
                continue
            key = (f.file, f.line, f.rule)
            if key in sites:
                seen.add(key)
            else:
                unexpected.append(f"{prog.name}: {f.file}:{f.line}: {f.rule}: {f.text}")
    stale = sorted(f"{s.file}:{s.line}: {s.rule} ({s.deviation})" for s in sups if (s.file, s.line, s.rule) not in seen)
    version = _version(_cppcheck())
    assert not unexpected, f"MISRA findings without a documented deviation ({version}):\n" + "\n".join(unexpected)
    assert not stale, (f"suppressions that suppress nothing any more: remove them, and their record in "
                       f"docs/misra.md once it has no site left ({version}):\n" + "\n".join(stale))


def test_every_suppression_is_a_deviation_record():
    """Each suppression names a record of docs/misra.md for its rule whose scope names the file,
    and every runtime record (RD-Dn) has a suppression."""
    recs = deviation_records()
    sups = suppressions()
    for s in sups:
        rec = recs.get(s.deviation)
        assert rec is not None, f"{s.file}:{s.line}: {s.deviation} is not a record of docs/misra.md"
        assert re.search(rf"\b{re.escape(s.rule)}\b", rec.get("rule", "")), (s, rec.get("rule"))
        assert Path(s.file).name in rec.get("scope", ""), (s, rec.get("scope"))
        for field in ("category", "reason", "risk and mitigation"):
            assert rec.get(field), f"{s.deviation}: docs/misra.md has no {field!r} row"
    used = {s.deviation for s in sups}
    assert {k for k in recs if k.startswith("RD-D")} == used, "records without a suppression, or the reverse"


@pytest.mark.slow
def test_cppcheck_honours_the_inline_suppressions(tmp_path):
    """With --inline-suppr, the runtime's programs have no finding outside the generated headers
    (what a firmware team sees when it runs cppcheck on its own build)."""
    cppcheck = _cppcheck()
    left = []
    for prog in programs(tmp_path):
        if prog.kind != "runtime":
            continue
        for f in analyse(cppcheck, prog, tmp_path, inline_suppr=True):
            if not _is_header(f) and f.file != PLANT_STUB:
                left.append(f"{prog.name}: {f.file}:{f.line}: {f.rule}: {f.text}")
    assert not left, f"({_version(cppcheck)})\n" + "\n".join(left)


# --------------------------------------------------------------------------- the generated headers
def _symbol(f: Finding) -> str:
    """The header symbol a finding's line declares (a macro, or the object before its ``[`` or
    ``=``), with the prefix written P_ / p_; the line itself if it names none."""
    n = Path(f.file).stem
    names = [(m.group(0), m.end()) for m in re.finditer(rf"\b(?:{re.escape(n)}|{re.escape(n.upper())})_\w+", f.text)]
    if not names:
        return f.text
    declared = [s for s, end in names if re.match(r"\s*[\[=]", f.text[end:])]
    s = declared[0] if declared and not f.text.startswith("#") else names[0][0]
    return ("P_" if s.startswith(n.upper() + "_") else "p_") + s[len(n) + 1:]


def header_findings(results: Analysis) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for found in results.findings.values():
        for f in found:
            if _is_header(f):
                out.setdefault(f.rule, set()).add(_symbol(f))
    return out


@pytest.mark.slow
def test_generated_header_findings_are_the_expected_deviations(results):
    """The findings in generated/*/*.h, in context, are EXPECTED_HEADER_FINDINGS (docs/misra.md,
    H-n): a new one, or one the emitter fixed, fails until both are updated."""
    got = header_findings(results)
    detail = {prog.name: [f"{f.file}:{f.line}: {f.rule}: {f.text}" for f in found if _is_header(f)]
              for prog, found in results.findings.items()}
    assert got == EXPECTED_HEADER_FINDINGS, (
        f"header findings changed ({_version(_cppcheck())}):\n"
        + "\n".join(f"  {r}: new {sorted(got.get(r, set()) - EXPECTED_HEADER_FINDINGS.get(r, set()))}, "
                    f"gone {sorted(EXPECTED_HEADER_FINDINGS.get(r, set()) - got.get(r, set()))}"
                    for r in sorted(set(got) | set(EXPECTED_HEADER_FINDINGS)))
        + "\n" + "\n".join(f"{k}:\n  " + "\n  ".join(v) for k, v in detail.items() if v))


def test_docs_record_the_expected_header_findings():
    """docs/misra.md's H-n records list exactly EXPECTED_HEADER_FINDINGS (rule and symbols) in the
    records whose **Layouts** row names `split` and `header_only`, and HEADER_ONLY_FINDINGS in
    those that name only `header_only` (the names before any parenthesis of the row)."""
    recs = {k: v for k, v in deviation_records().items() if k.startswith("H-")}
    documented: dict[tuple[str, ...], dict[str, set[str]]] = {}
    for key, rec in recs.items():
        rule = re.search(r"\b(\d+\.\d+)\b", rec.get("rule", ""))
        assert rule, f"{key}: no rule"
        syms = set(re.findall(r"`([Pp]_\w+)`", rec.get("scope", "")))
        assert syms, f"{key}: its scope names no symbol"
        # the layouts the row names before any parenthesis (which may say why another has none)
        layouts = tuple(sorted(set(re.findall(r"`(\w+)`", rec.get("layouts", "").split("(")[0]))))
        assert layouts in {("header_only", "split"), ("header_only",)}, f"{key}: layouts {layouts}"
        documented.setdefault(layouts, {}).setdefault(rule.group(1), set()).update(syms)
        for field in ("category", "reason", "risk and mitigation"):
            assert rec.get(field), f"{key}: docs/misra.md has no {field!r} row"
    assert documented.get(("header_only", "split")) == EXPECTED_HEADER_FINDINGS
    assert documented.get(("header_only",)) == HEADER_ONLY_FINDINGS


@pytest.mark.slow
def test_two_units_are_analysed_as_one_program(results):
    """Each header's two units are one program to the addon, and the two-unit build finds in the
    header everything the one-unit build does. With the split layout the header defines no table,
    so no program has a rule 5.9 or 8.9 finding in it (H-2 and H-3 are the header_only layout's),
    and the tables' own unit, generated/N/N.c, which every program but the two tests links, has
    no finding at all."""
    by_name = {p.name: found for p, found in results.findings.items()}
    for h in headers():
        one = {(f.rule, _symbol(f)) for f in by_name[f"{h.stem}, one unit"] if _is_header(f)}
        two = {(f.rule, _symbol(f)) for f in by_name[f"{h.stem}, two units"] if _is_header(f)}
        assert one <= two, (h.stem, sorted(one - two))
        assert h.with_suffix(".c").exists(), f"{h.stem}: the committed header is not in the split layout"
    linked = set()
    for prog, found in results.findings.items():
        assert not [f for f in found if _is_header(f) and f.rule in ("5.9", "8.9")], prog.name
        tables = {str(c.relative_to(ROOT)) for c in prog.sources if c.parent.parent == GENERATED}
        linked |= tables
        assert not [f for f in found if f.file in tables], (prog.name, [f for f in found if f.file in tables])
    assert linked == {str(h.with_suffix(".c").relative_to(ROOT)) for h in headers()}


@pytest.mark.slow
def test_header_only_layout_keeps_its_records(tmp_path):
    """The records of the header_only layout stay true: the programs of this module, built with
    header_only headers of mmst_table2 and lmi_bus (the bundled designs, emitted into tmp_path),
    find in them exactly HEADER_ONLY_FINDINGS for 5.9 and 8.9 (H-2, H-3; 5.9 in two-unit
    builds only), and no unused macro outside H-1 but P_BANK_CRC32."""
    from .test_runtime_support import bundled_design, write_header

    cppcheck = _cppcheck()
    gen = tmp_path / "generated"
    for n in ("mmst_table2", "lmi_bus"):
        h = write_header(bundled_design(n), gen, layout="header_only")
        assert not c_sources(h), f"{n}: a header_only header has no N.c"
    found = {prog: analyse(cppcheck, prog, tmp_path) for prog in programs(tmp_path, gen)}
    got = header_findings(Analysis(tmp_path, found))
    version = _version(cppcheck)
    assert {r: got.get(r, set()) for r in HEADER_ONLY_FINDINGS} == HEADER_ONLY_FINDINGS, (version, got)
    assert got.get("2.5", set()) <= EXPECTED_HEADER_FINDINGS["2.5"] | HEADER_ONLY_ALSO_UNUSED, (
        version, sorted(got.get("2.5", set()) - EXPECTED_HEADER_FINDINGS["2.5"]))
    assert HEADER_ONLY_ALSO_UNUSED <= got.get("2.5", set()), (version, sorted(got.get("2.5", set())))
    assert set(got) <= {"2.5", *HEADER_ONLY_FINDINGS}, (version, got)
    for prog, fs in found.items():
        if prog.kind != "two units":
            assert not [f for f in fs if _is_header(f) and f.rule == "5.9"], prog.name


# --------------------------------------------------------------------------- skip policy
def test_missing_cppcheck_skips_outside_ci_and_fails_in_ci(monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="apt-get install cppcheck"):
        _cppcheck()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="may not skip"):
        _cppcheck()


# --------------------------------------------------------------------------- compile flags, FMA
STRICT_UNITS = [RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "host_main.c", EXAMPLES / "firmware_main.c",
                EXAMPLES / "two_vehicles.c"]


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_runtime_and_examples_compile_clean_with_the_strict_warning_set(cc, tmp_path):
    """The runtime and the examples, against the committed headers, compile without a warning
    under -Wcast-qual -Wstrict-prototypes -Wmissing-prototypes -Wfloat-equal -Wundef on top of the
    matrix's flags (-Werror), at -O2 and, for the runtime, in the double build too."""
    exe = require_tool(cc)
    inc = [f"-I{d}" for d in (RUNTIME, EXAMPLES, GENERATED / "mmst_table2", GENERATED / "lmi_bus")]
    for src in STRICT_UNITS:
        run([exe, *STRICT, "-O2", *inc, "-c", src, "-o", tmp_path / (src.stem + ".o")])
    run([exe, *STRICT, "-O2", "-DRD_REAL_IS_DOUBLE=1", f"-I{RUNTIME}", "-c", RUNTIME_C, "-o", tmp_path / "d.o"])


def test_runtime_and_example_compile_clean_with_the_strict_warning_set_for_the_cortex_m4(tmp_path):
    cc = require_tool("arm-none-eabi-gcc")
    inc = [f"-I{d}" for d in (RUNTIME, EXAMPLES, GENERATED / "mmst_table2")]
    arm = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2"]
    for src in (RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "firmware_main.c"):
        run([cc, *STRICT, *arm, *inc, "-c", src, "-o", tmp_path / (src.stem + ".o")])


def test_the_header_consumers_compile_clean_with_the_strict_warning_set(tmp_path):
    """The units this module analyses are real C: each header's consumers compile under the strict
    set (so the headers do, in context)."""
    exe = require_tool("gcc")
    for h in headers():
        one, two = _consumer_files(tmp_path / h.stem, h.stem)
        for src in (one, two):
            run([exe, *STRICT, "-O2", f"-I{RUNTIME}", f"-I{h.parent}", f"-I{one.parent}", "-c", src,
                 "-o", tmp_path / h.stem / (src.stem + ".o")])


def test_other_compilers_must_confirm_that_contraction_is_off(tmp_path):
    """rolldesign_runtime.c turns FMA contraction off for GCC and clang itself; any other compiler
    (here: gcc with __GNUC__ undefined) stops at an #error that names RD_FP_CONTRACT_OFF_CONFIRMED,
    and builds once the user defines it."""
    exe = require_tool("gcc")
    base = [exe, "-std=c99", "-U__GNUC__", f"-I{RUNTIME}", "-c", RUNTIME_C, "-o", tmp_path / "rt.o"]
    p = subprocess.run(list(map(str, base)), capture_output=True, text=True)
    assert p.returncode != 0 and "RD_FP_CONTRACT_OFF_CONFIRMED" in p.stderr, p.stderr
    run([*base, "-DRD_FP_CONTRACT_OFF_CONFIRMED", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror"])

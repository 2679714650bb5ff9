"""Collision-proof C names (issue 13, item 4): adversarial pairs of vehicle names emitted from
real designs and compiled together into one translation unit, with the runtime and a firmware
header of its own; the suffix vocabulary of every header and A2L checked for the one shape that
could make two vehicles share a name; the rejected names through the spec checks (exit 2,
file:line:key)."""

from __future__ import annotations

import dataclasses
import functools
import re

import pytest
import yaml

from rolldesign.emit import emit_all
from rolldesign.emit.cformat import Naming, underscore_tail_clashes
from rolldesign.spec.checks import name_problems
from rolldesign.spec.schema import MAX_NAME_LENGTH

from .helpers import cli, load_errors, sed, spec_dict
from .test_runtime_support import RUNTIME, require_tool, run

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


# --------------------------------------------------------------------------- designs (tiny grids)
def _tiny(base: str, **edits) -> dict:
    """A bundled spec on a tiny grid with a short design loop (a design takes about a second)."""
    d = spec_dict(base)
    d["name"] = "base"
    if base == "mmst_table2":
        d["uncertainty"]["cg_height_m"] = [0.5, 0.85]
        d.pop("sliding_mode", None)
    else:
        d["sliding_mode"]["speeds_mps"] = [30, 40]
    d["design"]["duration_s"] = 2.0
    for path, value in edits.items():
        node = d
        *head, last = path.split(".")
        for k in head:
            node = node.setdefault(k, {})
        if value is None:
            node.pop(last, None)
        else:
            node[last] = value
    return d


# Configurations that between them emit every suffix: gains under both activation laws, the
# sliding mode scheduled and robust, a brake limit, no design at all, double tables.
CONFIGS = {
    "bus_robust": ("lmi_bus", {}),
    "bus_scheduled": ("lmi_bus", {"sliding_mode.robust": False, "controller.max_brake_force_n": 8000.0}),
    "car_roll_ltr": ("mmst_table2", {"controller.activation": {"law": "roll_ltr", "on_level": 0.5,
                                                               "off_level": 0.3, "min_on_time_s": 0.2}}),
    "car_bare": ("mmst_table2", {"design": None}),
    "car_double": ("mmst_table2", {"design": None, "output.c_scalar": "double"}),  # not for the runtime (float)
}


@functools.lru_cache(maxsize=None)
def _design(config: str):
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec_text

    base, edits = CONFIGS[config]
    ls = load_spec_text(yaml.safe_dump(_tiny(base, **edits)), "base.yaml")
    return design(ls.spec, source_name="base.yaml")


def renamed(config: str, name: str):
    """The design of ``config`` under the vehicle name ``name``, which must be a valid name."""
    assert name_problems(name) == [], (name, name_problems(name))
    d = _design(config)
    return dataclasses.replace(d, spec=d.spec.model_copy(update={"name": name}), source_file=f"{name}.yaml")


def artifacts(config: str, name: str) -> dict[str, str]:
    return emit_all(renamed(config, name))


_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.S)
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def identifiers(text: str) -> set[str]:
    return set(re.findall(r"\b[A-Za-z_]\w*\b", _STRING.sub('""', _COMMENT.sub(" ", text))))


def suffixes(text: str, name: str) -> set[str]:
    """What follows the vehicle's prefix (either case) in every identifier of ``text``."""
    out = set()
    for w in identifiers(text):
        for pre in (name + "_", name.upper() + "_"):
            if w.startswith(pre):
                out.add(w[len(pre):])
    return out


# --------------------------------------------------------------------------- the vocabulary
def test_no_generated_suffix_ends_in_another():
    """``A_s == B_t`` for two vehicles needs a suffix ``s`` ending in ``_`` + a suffix ``t``
    (cformat.Naming): no header or A2L of any configuration has such a pair, in C (header) or in
    ASAP2 names (the A2L's compu methods and record layouts too)."""
    vocab = set()
    for config in CONFIGS:
        for path, text in artifacts(config, "veh").items():
            if path.endswith((".h", ".c", ".a2l")):
                vocab |= suffixes(text, "veh")
    # the vocabulary is the real one: tables, macros, types, A2L-only names of every section
    assert {"bank_ad", "gain", "sm_switching_gain_table", "sm_robust_eq_row", "real_t", "N_MODELS",
            "SM_ROBUST_SWITCHING_GAIN", "LTR_ON_LEVEL", "cm_n_per_mps2", "rl_float32", "rl_float64",
            "TABLE_CRC32", "BANK_CRC32", "SM_CRC32", "SM_ROBUST_CRC32", "CALIB_SECTION"} <= vocab
    assert underscore_tail_clashes(vocab) == []
    # the check finds the clash this test is about
    assert underscore_tail_clashes({"gain", "sm_switching_gain"}) == [("sm_switching_gain", "gain")]


def test_every_c_identifier_of_a_longest_name_has_at_most_63_characters():
    name = "v" * MAX_NAME_LENGTH
    assert name_problems(name) == [] and name_problems(name + "v") != []
    for config in CONFIGS:
        h = artifacts(config, name)[f"{name}/{name}.h"]
        ours = {w for w in identifiers(h) if w.lower().startswith(name) or w.startswith("ROLLDESIGN_")}
        assert ours and max(len(w) for w in ours) <= 63, sorted(ours, key=len)[-3:]


def test_the_guard_is_in_rolldesigns_namespace():
    assert Naming("adc").guard == "ROLLDESIGN_VEHICLE_ADC_H"
    h = artifacts("car_bare", "adc")["adc/adc.h"]
    assert "#ifndef ROLLDESIGN_VEHICLE_ADC_H\n#define ROLLDESIGN_VEHICLE_ADC_H\n" in h
    assert not re.search(r"\bADC_H\b", h)
    with pytest.raises(ValueError):
        Naming("Car")  # the emitter refuses what the spec checks refuse


# --------------------------------------------------------------------------- one translation unit
def _uses(name: str, config: str) -> tuple[list[str], list[str]]:
    """C statements that read a symbol of each kind the header of ``config`` defines, and bind
    it to the runtime, so that a header skipped by a colliding guard fails to compile."""
    p, P = name, name.upper()
    d = _design(config)
    lines = [f"    acc += (double){p}_bank_ad[0][0] + (double){P}_SAMPLE_TIME_S + (double){P}_N_MODELS;",
             f"    acc += (double){P}_MAX_BRAKE_FORCE_N + (double){P}_GAIN_SIGN;",
             f"    {{ {p}_real_t r = {p}_bank_cg_height_m[{P}_INITIAL_MODEL]; acc += (double)r; }}"]
    binder = "RD_CONFIG" if d.gains is not None else "RD_CONFIG_NO_GAINS"
    globals_ = [f"static const rd_config cfg_{p} = {binder}({p}, {P});"]
    lines.append(f"    acc += (double)cfg_{p}.n_models;")
    if d.gains is not None:
        lines.append(f"    acc += (double){p}_gain[0] + (double){p}_gain_feasible[0];")
    if d.sliding is not None:
        globals_.append(f"static const rd_sliding_config sm_{p} = RD_SLIDING_CONFIG({p}, {P});")
        lines.append(f"    acc += (double){p}_sm_switching_gain_table[0][0] + (double)sm_{p}.n_speeds;")
        if d.sliding.robust is not None:
            globals_.append(f"static const rd_sliding_config smr_{p} = RD_SLIDING_CONFIG_ROBUST({p}, {P});")
            lines.append(f"    acc += (double){p}_sm_robust_s_row[0] + (double)smr_{p}.n_speeds;")
    return globals_, lines


def compile_together(tmp_path, vehicles: list[tuple[str, str]], *, firmware: dict[str, str] | None = None,
                     before: tuple[str, ...] = (), lang: str = "c"):
    """Emit each (name, config) as gen/NAME/NAME.h (and NAME.c: the split layout) and compile one
    unit that includes all of them (after the firmware headers ``before``), the runtime's header
    and rolldesign_check.h, and reads a symbol of every vehicle; the vehicles' .c files and the
    unit are linked into one relocatable object (a symbol defined twice stops the link).
    Returns the unit; a failure shows the compiler's output."""
    cc = require_tool("gcc" if lang == "c" else "g++")
    gen = tmp_path / "gen"
    tables = []
    for name, config in vehicles:
        (gen / name).mkdir(parents=True)
        files = artifacts(config, name)
        (gen / name / f"{name}.h").write_text(files[f"{name}/{name}.h"])
        if f"{name}/{name}.c" in files:
            (gen / name / f"{name}.c").write_text(files[f"{name}/{name}.c"])
            tables.append(gen / name / f"{name}.c")
    for rel, text in (firmware or {}).items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    src = [f'#include "{b}"' for b in before]
    for name, _ in vehicles:
        src.append(f'#include "gen/{name}/{name}.h"')
        src.append(f'#include "gen/{name}/{name}.h"  /* twice: the guard makes it harmless */')
    src += ['#include "rolldesign_runtime.h"']
    for name, _ in vehicles:
        src += [f"#define RD_CHECK_PREFIX {name.upper()}", '#include "rolldesign_check.h"']
    body = []
    for name, config in vehicles:
        g, lines = _uses(name, config)
        src += g
        body += lines
    src += ["double use_all(void);", "double use_all(void)", "{", "    double acc = 0.0;", *body,
            "    return acc;", "}", ""]
    unit = tmp_path / ("unit.c" if lang == "c" else "unit.cpp")
    unit.write_text("\n".join(src))
    flags = STRICT if lang == "c" else ["-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic"]
    run([cc, *flags, "-c", f"-I{tmp_path}", f"-I{RUNTIME}", unit, "-o", tmp_path / "unit.o"])
    objs = [tmp_path / "unit.o"]
    for src in tables:
        objs.append(tmp_path / f"{src.stem}.o")
        run([cc, *flags, "-c", f"-I{src.parent}", *(["-x", "c++"] if lang != "c" else []), src, "-o", objs[-1]])
    run([cc, "-r", "-nostdlib", *objs, "-o", tmp_path / "all.o"])
    return unit


# Pairs (and groups) of names chosen to collide under a naive prefix scheme.
PAIRS = {
    # x + sm_switching_gain == x_sm_switching + gain (the case), and its relatives
    "sliding tails": [("x", "bus_robust"), ("x_sm_switching", "bus_robust"), ("x_sm", "bus_robust"),
                      ("x_sm_robust", "bus_robust"), ("x_sm_switching_gain", "bus_robust")],
    "bank and gain tails": [("v", "car_roll_ltr"), ("v_bank", "car_roll_ltr"), ("v_bank_roll", "car_roll_ltr"),
                            ("v_gain", "car_roll_ltr"), ("v_gain_peak", "car_roll_ltr"), ("v_cm", "car_roll_ltr")],
    "macro tails": [("m", "bus_scheduled"), ("m_mmst", "bus_scheduled"), ("m_plausible_max_abs", "bus_scheduled"),
                    ("m_sm_robust", "bus_scheduled"), ("m_ltr", "car_bare"), ("m_n", "car_bare"),
                    ("m_real", "car_bare")],
    # the runtime's words as vehicle names next to it
    "runtime words": [("runtime", "bus_robust"), ("check", "car_bare"), ("config", "car_roll_ltr"),
                      ("state", "car_bare"), ("rdx", "car_bare")],
}


@pytest.mark.parametrize("group", sorted(PAIRS))
def test_adversarial_names_compile_in_one_unit(tmp_path, group):
    compile_together(tmp_path, PAIRS[group])


def test_adversarial_names_compile_in_one_unit_as_cpp(tmp_path):
    compile_together(tmp_path, PAIRS["sliding tails"] + PAIRS["runtime words"][:1], lang="c++")


FIRMWARE_ADC_H = """\
#ifndef ADC_H
#define ADC_H
#define ADC_N_CHANNELS 4u
static inline unsigned int adc_channels(void) { return ADC_N_CHANNELS; }
#endif
"""


@pytest.mark.parametrize("order", ["firmware first", "vehicle first"])
def test_a_vehicle_named_adc_coexists_with_the_firmwares_adc_h(tmp_path, order):
    """The old guard ADC_H of a vehicle `adc` silently skipped the firmware's adc.h (or the
    vehicle's): both are read now, whichever comes first."""
    fw = {"drivers/adc.h": FIRMWARE_ADC_H}
    if order == "firmware first":
        compile_together(tmp_path, [("adc", "car_roll_ltr")], firmware=fw, before=("drivers/adc.h",))
    else:
        # the firmware's header after the vehicle's, read by a function of its own
        unit = compile_together(tmp_path, [("adc", "car_roll_ltr")], firmware=fw)
        text = unit.read_text().replace('#include "rolldesign_runtime.h"',
                                        '#include "drivers/adc.h"\n#include "rolldesign_runtime.h"')
        text += "unsigned int fw(void);\nunsigned int fw(void) { return adc_channels() + ADC_N_MODELS; }\n"
        unit.write_text(text)
        run([require_tool("gcc"), *STRICT, "-c", f"-I{tmp_path}", f"-I{RUNTIME}", unit, "-o", tmp_path / "u.o"])


def test_case_variants_are_one_name_and_refused(tmp_path):
    """`Car` and `car` made the same CAR_H and car_*: the upper-case one is refused at load."""
    a = sed(tmp_path, "mmst_table2", "name: mmst_table2", "name: car", name="a.yaml")
    b = sed(tmp_path, "mmst_table2", "name: mmst_table2", "name: Car", name="b.yaml")
    r = cli("synth", a, b, "--out", tmp_path / "out")
    assert r.exit_code == 2 and f"error: {b}:5: name: must be lower case" in r.output, r.output
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- refused names
REFUSED = [
    ("Car", "must be lower case (a-z, 0-9 and '_'), got 'Car': its macros are upper-cased (CAR_N_MODELS) and its "
            "objects are not, so names that differ only in case would collide in one firmware build; use e.g. "
            "'car'"),
    ("MMST_Table2", "must be lower case (a-z, 0-9 and '_'), got 'MMST_Table2'"),
    ("rd", "'rd' is in the runtime's namespace (rd_real_t, rd_state, RD_CONFIG, RD_ERR_...: identifiers starting "
           "with 'rd_' in any case); choose another name (e.g. 'v_rd')"),
    ("RD", "'RD' is in the runtime's namespace"),
    ("rd_car", "'rd_car' is in the runtime's namespace"),
    ("rolldesign", "'rolldesign' is in rolldesign's own namespace (the include guards ROLLDESIGN_VEHICLE_..._H, "
                   "the runtime's rolldesign_runtime.h and ROLLDESIGN_RUNTIME_H: identifiers starting with "
                   "'rolldesign_' in any case); choose another name (e.g. 'v_rolldesign')"),
    ("rolldesign_vehicle_car", "'rolldesign_vehicle_car' is in rolldesign's own namespace"),
    ("Rolldesign_x", "'Rolldesign_x' is in rolldesign's own namespace"),
    ("_car", "'_car' is reserved: C reserves identifiers starting with '_' at file scope, where the generated "
             "tables are; start with a letter"),
    ("v" * (MAX_NAME_LENGTH + 1), f"must have at most {MAX_NAME_LENGTH} characters, got {MAX_NAME_LENGTH + 1}"),
]


@pytest.mark.parametrize("name,message", REFUSED, ids=[n[:12] for n, _ in REFUSED])
def test_refused_names_are_spec_errors_with_file_line_and_key(tmp_path, name, message):
    p = sed(tmp_path, "mmst_table2", "name: mmst_table2", f"name: {name}")
    (msg,) = load_errors(p)
    assert msg.startswith(f"error: {p}:5: name: {message}"), msg


def test_a_refused_name_exits_2_through_validate(tmp_path):
    p = sed(tmp_path, "mmst_table2", "name: mmst_table2", "name: rd")
    r = cli("validate", p)
    assert r.exit_code == 2 and f"error: {p}:5: name: 'rd' is in the runtime's namespace" in r.output, r.output


@pytest.mark.parametrize("name", ["x_sm_switching", "adc", "runtime", "rdx", "rolldesignx", "car2",
                                  "v" * MAX_NAME_LENGTH])
def test_names_near_the_refused_ones_are_fine(name):
    assert name_problems(name) == []


def test_the_json_schema_tells_editors_the_rule():
    from rolldesign.spec.schema import spec_json_schema

    prop = spec_json_schema()["properties"]["name"]
    assert prop["maxLength"] == MAX_NAME_LENGTH
    pattern = re.compile(prop["pattern"])
    assert pattern.search("mmst_table2") and not any(pattern.search(n) for n in ("Car", "_car", "car_", "a__b"))

"""Property tests of the spec loader: every mutation of the bundled specs, and random documents.

Mutations are enumerated exhaustively (every leaf x every bad value, every key deleted, an
unknown key at every level) and combined by hypothesis (derandomized: CI is deterministic).
For every input the loader either returns a spec or raises SpecError (exit 2) - never another
exception - and:

- a failure names the mutated key path (or, for a cross-field check, its sibling or parent)
  with the line where that key is, computed here independently from PyYAML's node marks;
- an input that must be invalid (NaN, inf, a string, null, a list, a mapping or a boolean where
  a number is due, an unknown key, a deleted required key) never loads;
- a spec that loads holds the mutated value unchanged (nothing coerced or clamped) and passes an
  independent check of the physical invariants the design stages rely on;
- through the CLI, `validate` exits 0 or 2 and `synth --out` exits 0 (both files written) or
  2/3 with nothing written.
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.errors import SpecError
from rolldesign.spec.loader import LoadedSpec, load_spec_text

from .helpers import spec_dict

SOURCE = "specs/m.yaml"
SETTINGS = dict(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
MISSING = object()


# --------------------------------------------------------------------------- the specs and their paths
def reduced_dict(name: str) -> dict:
    d = spec_dict(name)
    d.pop("design", None)
    d.pop("sliding_mode", None)
    return d


BASES = {
    "mmst_table2": spec_dict("mmst_table2"),
    "lmi_bus": spec_dict("lmi_bus"),
    "reduced": reduced_dict("mmst_table2"),
}


def fmt(segs) -> str:
    """A key path as the loader spells it: dots between identifiers, [i] for items, ['k'] else."""
    out = ""
    for s in segs:
        if isinstance(s, int):
            out += f"[{s}]"
        elif re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", s):
            out += ("." if out else "") + s
        else:
            out += f"[{s!r}]"
    return out


def leaves(d, segs=()):
    """Every (segments, value) of a scalar in the document (mapping values and list items)."""
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        if isinstance(v, (dict, list)):
            yield from leaves(v, segs + (k,))
        else:
            yield segs + (k,), v


def mappings(d, segs=()):
    if isinstance(d, dict):
        yield segs
        for k, v in d.items():
            yield from mappings(v, segs + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from mappings(v, segs + (i,))


def get(d, segs):
    for s in segs:
        d = d[s]
    return d


def put(d, segs, value):
    d = copy.deepcopy(d)
    parent = get(d, segs[:-1])
    if value is MISSING:
        del parent[segs[-1]]
    else:
        parent[segs[-1]] = value
    return d


def dump(d) -> str:
    return yaml.safe_dump(d, sort_keys=False, allow_unicode=False)


def expected_line(text: str, segs) -> int | None:
    """The line the loader must report for ``segs``: of the key (of the item, in a list); for a
    path that does not exist (a deleted key), of its deepest existing ancestor."""
    node, line = yaml.compose(text), None
    for s in segs:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == s:
                    node, line = v, k.start_mark.line + 1
                    break
            else:
                return line
        elif isinstance(node, yaml.SequenceNode) and isinstance(s, int) and s < len(node.value):
            node = node.value[s]
            line = node.start_mark.line + 1
        else:
            return line
    return line


def parent_of(path: str) -> str:
    cut = path.rfind("[") if path.endswith("]") else path.rfind(".")
    return path[:cut] if cut > 0 else ""


def related(a: str, b: str) -> bool:
    """Same key, one inside the other, or siblings (a cross-field check names the other key)."""
    return a == b or a.startswith((b + ".", b + "[")) or b.startswith((a + ".", a + "[")) or (
        parent_of(a) == parent_of(b))


# --------------------------------------------------------------------------- mutations
NUMERIC_BAD = {  # must fail wherever a number is expected
    "nan": math.nan, "inf": math.inf, "-inf": -math.inf, "text": "abc", "quoted number": "1300",
    "null": None, "list": [1], "mapping": {"zz": 1}, "bool": True,
}
NUMERIC_MAYBE = {"negative": None, "zero": 0, "huge": 1e300, "tiny": 1e-300}  # valid or not by key
STRING_BAD = {"number": 12, "null": None, "list": ["x"], "mapping": {"zz": 1}, "bool": False}
STRING_MAYBE = {"empty": "", "long": "x" * 3000, "path": "../x/y", "other": "zz_other"}
BOOL_BAD = {"text": "true", "number": 1, "null": None, "list": [True]}


def single_mutations(base: dict):
    """(label, document, segments, must_fail) for every single mutation of ``base``."""
    for segs, v in leaves(base):
        if isinstance(v, bool):
            cases = [(k, x, True) for k, x in BOOL_BAD.items()] + [("flipped", not v, False)]
        elif isinstance(v, (int, float)):
            cases = [(k, x, True) for k, x in NUMERIC_BAD.items()]
            cases += [(k, (-abs(v) - 1 if k == "negative" else x), False) for k, x in NUMERIC_MAYBE.items()]
        else:
            cases = [(k, x, True) for k, x in STRING_BAD.items()] + [(k, x, False) for k, x in STRING_MAYBE.items()]
        for label, x in ((c[0], c[1]) for c in cases):
            yield f"{fmt(segs)}={label}", put(base, segs, x), segs, dict((c[0], c[2]) for c in cases)[label]
    for segs in mappings(base):
        for k in list(get(base, segs)):
            # A deleted key may be optional (it then takes its default): not necessarily a failure.
            yield f"del {fmt(segs + (k,))}", put(base, segs + (k,), MISSING), segs + (k,), None
        yield f"{fmt(segs) or 'top'}+unknown", put(base, segs + ("zz_unknown_key",), 1), segs + ("zz_unknown_key",), True


def load(text: str) -> LoadedSpec | SpecError:
    try:
        return load_spec_text(text, SOURCE)
    except SpecError as exc:
        assert exc.exit_code == 2
        return exc


def check_problems(err: SpecError, text: str, segs, label: str) -> None:
    """Every problem is located in this file at the right line; one names the mutated key."""
    target = fmt(segs)
    assert err.problems, label
    deleted_name = segs[-1] if isinstance(segs[-1], str) else None
    named = False
    for p in err.problems:
        assert p.file == SOURCE and p.message, (label, p)
        assert p.format().startswith(f"error: {SOURCE}"), p.format()
        # The line of the key path it names (for a missing key, of its nearest ancestor; none for
        # a missing top-level key).
        assert p.line == expected_line(text, _segments(p.path)), (label, p.format())
        # named: at the key, beside it (a cross-field check), or in the text of a cross-reference
        # ("must be <= limits.max_speed_mps = ..."; "unknown maneuver 'step'" for a deleted maneuver)
        named = named or related(p.path, target) or target in p.message or (
            deleted_name is not None and repr(deleted_name) in p.message)
    assert named, (label, [p.format() for p in err.problems])


def _segments(path: str) -> tuple:
    segs: list = []
    for m in re.finditer(r"\[(\d+)\]|\['((?:[^'\\]|\\.)*)'\]|\[\"([^\"]*)\"\]|([^.\[\]]+)", path):
        if m.group(1) is not None:
            segs.append(int(m.group(1)))
        else:
            segs.append(next(g for g in m.groups()[1:] if g is not None))
    return tuple(segs)


def check_invariants(ls: LoadedSpec) -> None:
    """Independent physical checks of a spec that loaded (what the design stages rely on)."""
    s = ls.spec
    dump_ = s.model_dump(mode="python", by_alias=True)
    for segs, v in leaves(dump_):
        if isinstance(v, float):
            assert math.isfinite(v), fmt(segs)
    veh = s.vehicle
    for f in ("mass_kg", "roll_inertia_kgm2", "yaw_inertia_kgm2", "cg_to_front_axle_m", "cg_to_rear_axle_m",
              "track_width_m", "cornering_stiffness_front_n_per_rad", "cornering_stiffness_rear_n_per_rad",
              "gravity_mps2", "steering_ratio"):
        assert getattr(veh, f) > 0, f
    axes = []
    for key in ("cg_height_m", "roll_stiffness_nm_per_rad", "roll_damping_nms_per_rad"):
        raw = dump_["uncertainty"][key]
        if isinstance(raw, dict):
            n = (raw["to"] - raw["from"]) / raw["step"]
            assert abs(n - round(n)) < 1e-6, key  # the range reaches `to`
            vals = [raw["from"] + i * raw["step"] for i in range(round(n) + 1)]
        else:
            vals = list(raw)
        assert vals and all(b > a for a, b in zip(vals, vals[1:])), key
        axes.append(vals)
    hs, ks, cs = axes
    assert len(hs) * len(ks) * len(cs) <= 4096
    assert all(h > 0 for h in hs) and all(c >= 0 for c in cs)
    assert all(k > veh.mass_kg * veh.gravity_mps2 * h for h in hs for k in ks)  # static roll stability
    if s.design is not None:
        assert all(0 < v <= s.limits.max_speed_mps for v in s.design.speeds_mps)
        assert set(s.design.maneuvers) <= set(s.maneuvers)
    assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", s.name)


def check_value_kept(ls: LoadedSpec, segs, value) -> None:
    if value is MISSING:
        return
    got = get(ls.spec.model_dump(mode="python", by_alias=True), segs)
    assert got == value and isinstance(got, bool) == isinstance(value, bool), (fmt(segs), got, value)


CASES = {name: list(single_mutations(base)) for name, base in BASES.items() if name != "reduced"}


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_single_mutation(name):
    """Exhaustive: each leaf with each bad value, each key deleted, an unknown key everywhere."""
    counts = {"cases": 0, "failed": 0, "loaded": 0}
    for label, doc, segs, must_fail in CASES[name]:
        text = dump(doc)
        res = load(text)
        counts["cases"] += 1
        if isinstance(res, SpecError):
            counts["failed"] += 1
            check_problems(res, text, segs, label)
        else:
            counts["loaded"] += 1
            assert not must_fail, f"{label}: loaded, but it must be invalid"
            check_invariants(res)
            value = get(doc, segs) if not label.startswith("del ") else MISSING
            check_value_kept(res, segs, value)
    print(f"\n{name}: {counts}")
    assert counts["failed"] > counts["cases"] // 2 and counts["loaded"] > 0


# --------------------------------------------------------------------------- combined mutations
def _must_fail_choices(base):
    out = []
    for segs, v in leaves(base):
        bad = BOOL_BAD if isinstance(v, bool) else NUMERIC_BAD if isinstance(v, (int, float)) else STRING_BAD
        out += [(segs, x) for x in bad.values()]
    out += [(segs + ("zz_unknown_key",), 1) for segs in mappings(base)]
    return out


CHOICES = _must_fail_choices(BASES["mmst_table2"])


@settings(max_examples=150, **SETTINGS)
@given(st.lists(st.sampled_from(range(len(CHOICES))), min_size=2, max_size=5, unique=True))
def test_several_schema_faults_are_all_reported_at_once(picks):
    doc, targets = BASES["mmst_table2"], []
    for i in picks:
        segs, value = CHOICES[i]
        if any(segs[: len(t)] == t or t[: len(segs)] == segs for t in targets):
            continue  # one inside another: only the outer one can be reported
        doc = put(doc, segs, value)
        targets.append(segs)
    text = dump(doc)
    res = load(text)
    assert isinstance(res, SpecError)
    paths = [p.path for p in res.problems]
    for t in targets:
        assert any(related(p, fmt(t)) for p in paths), (fmt(t), paths)


# --------------------------------------------------------------------------- random documents
JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=12), c, max_size=4),
    max_leaves=30,
)
YAML_CHARS = st.sampled_from(list(":-[]{},&*!|>#'\"?%@`\n\t ~.=+0123456789abcexyz_\\/") + ["!!python/", "<<", "---",
                                                                                          "...", "&a", "*a"])


def assert_clean(text, source: str = SOURCE) -> LoadedSpec | SpecError:
    """No exception but SpecError; problems located in this file, lines within it."""
    try:
        res = load_spec_text(text, source)
    except SpecError as exc:
        n_lines = (text if isinstance(text, str) else text.decode("utf-8", "replace")).count("\n") + 1
        for p in exc.problems:
            assert p.file == source and p.message
            assert p.line is None or 1 <= p.line <= n_lines + 1, p.format()
        return exc
    return res


@settings(max_examples=200, **SETTINGS)
@given(JSONISH)
def test_random_documents(value):
    res = assert_clean(yaml.safe_dump(value))
    assert isinstance(res, SpecError)


@settings(max_examples=300, **SETTINGS)
@given(st.lists(YAML_CHARS, max_size=60).map("".join))
def test_random_yaml_text(text):
    assert_clean(text)


@settings(max_examples=150, **SETTINGS)
@given(st.binary(max_size=300))
def test_random_bytes(data):
    assert_clean(data)


GOOD_TEXT = dump(BASES["mmst_table2"])


@settings(max_examples=200, **SETTINGS)
@given(st.lists(st.tuples(st.integers(0, len(GOOD_TEXT)), st.integers(0, 3), YAML_CHARS), min_size=1, max_size=4))
def test_character_level_edits_of_a_valid_spec(edits):
    """Typos anywhere: deleted, replaced or inserted characters (syntax errors, broken indents)."""
    text = GOOD_TEXT
    for pos, n_del, ins in edits:
        pos = min(pos, len(text))
        text = text[:pos] + ins + text[pos + n_del:]
    res = assert_clean(text)
    if isinstance(res, LoadedSpec):
        check_invariants(res)


@settings(max_examples=150, **SETTINGS)
@given(st.one_of(st.text(max_size=60), st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,60}", fullmatch=True)))
def test_any_name_is_a_safe_c_identifier_and_file_name_or_an_error(name):
    doc = dict(BASES["reduced"], name=name)
    text = dump(doc)
    res = assert_clean(text)
    if isinstance(res, SpecError):
        assert [p.path for p in res.problems] == ["name"] and res.problems[0].line == expected_line(text, ("name",))
        return
    n = res.spec.name
    assert n == name and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,47}", n) and "__" not in n and not n.endswith("_")
    assert n.lower() not in {"int", "class", "con", "nul", "aux"}


# --------------------------------------------------------------------------- through the CLI
REDUCED = list(single_mutations(BASES["reduced"]))


@pytest.mark.slow
def test_every_single_mutation_through_validate_and_synth(tmp_path):
    """`validate` exits 0 or 2; `synth --out` exits 0 with both files, or 2/3 writing nothing."""
    runner = CliRunner()
    spec = tmp_path / "m.yaml"
    counts = {"0": 0, "2": 0, "3": 0}
    for i, (label, doc, segs, must_fail) in enumerate(REDUCED):
        spec.write_text(dump(doc))
        v = runner.invoke(app, ["validate", str(spec)])
        assert v.exit_code in (0, 2) and "Traceback" not in v.output, (label, v.output)
        if v.exit_code == 2:
            assert v.output.startswith(f"error: {spec}"), (label, v.output)
        out = tmp_path / f"out{i}"
        if i % (4 if v.exit_code == 2 else 2):  # synth: a quarter of the invalid, half of the valid specs
            continue
        s = runner.invoke(app, ["synth", str(spec), "--out", str(out)])
        counts[str(s.exit_code)] = counts.get(str(s.exit_code), 0) + 1
        assert "Traceback" not in s.output, (label, s.output)
        if v.exit_code == 2:
            assert s.exit_code == 2 and not out.exists(), (label, s.output)
        elif s.exit_code == 0:
            n = doc["name"]
            assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
                f"{n}/{n}.a2l", f"{n}/{n}.c", f"{n}/{n}.h", f"{n}/{n}.json"]
        else:
            assert s.exit_code == 3 and "[estimator]" in s.output and "grid point h=" in s.output, (label, s.output)
            assert not out.exists()
    print(f"\nsynth exit codes over {len(REDUCED)} mutations: {counts}")
    assert counts["0"] > 0 and counts["2"] > 0

"""The loader's file and YAML layer: bundled specs load, the LoadedSpec records name, hash and
lines, and every malformed file (missing, directory, binary, huge, empty, bad YAML, duplicate keys,
tags, alias bombs) is a clear SpecError naming the file. Writes only under tmp_path."""

from __future__ import annotations

import hashlib
import os
import pathlib
from pathlib import Path

import pytest

from rolldesign.spec import loader
from rolldesign.errors import SpecError
from rolldesign.spec.loader import LoadedSpec, init_spec_text, load_spec, load_spec_text

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))

GOOD = (ROOT / "specs" / "mmst_table2.yaml").read_text(encoding="utf-8")


def problems_of(fn, *args) -> list[str]:
    with pytest.raises(SpecError) as info:
        fn(*args)
    assert info.value.exit_code == 2
    return [p.format() for p in info.value.problems]


def write(tmp_path: Path, data: str | bytes, name: str = "x.yaml") -> Path:
    p = tmp_path / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data, encoding="utf-8")
    return p


# --------------------------------------------------------------------------- valid input
@pytest.mark.parametrize("path", SPECS, ids=[p.name for p in SPECS])
def test_bundled_specs_load(path):
    loaded = load_spec(path)
    assert isinstance(loaded, LoadedSpec)
    assert loaded.spec.name == path.stem
    assert loaded.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_loaded_spec_records_source_hash_and_lines(tmp_path):
    p = write(tmp_path, GOOD)
    loaded = load_spec(str(p))
    assert loaded.source_name == str(p)
    assert loaded.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    text_lines = GOOD.splitlines()
    for path, key in [("vehicle.mass_kg", "  mass_kg:"), ("maneuvers.step.type", "    type: step_steer"),
                      ("design.maneuvers[0]", "  maneuvers: [step]"), ("uncertainty.cg_height_m.step", "  cg_height_m:")]:
        assert text_lines[loaded.lines[path] - 1].startswith(key), path
    with pytest.raises(TypeError):
        loaded.lines["vehicle"] = 1  # read-only


def test_source_name_is_kept_as_given(tmp_path, monkeypatch):
    write(tmp_path, GOOD.replace("  mass_kg: 1300", "  mass_kg: -1300"), "car.yaml")
    monkeypatch.chdir(tmp_path)
    assert problems_of(load_spec, "car.yaml") == ["error: car.yaml:9: vehicle.mass_kg: must be > 0, got -1300"]


def test_text_and_bytes_hash_the_same():
    a = load_spec_text(GOOD, "a.yaml")
    b = load_spec_text(GOOD.encode("utf-8"), "a.yaml")
    assert a.sha256 == b.sha256 == hashlib.sha256(GOOD.encode("utf-8")).hexdigest()
    assert a.spec == b.spec


def test_utf8_bom_is_accepted():
    assert load_spec_text(b"\xef\xbb\xbf" + GOOD.encode("utf-8"), "bom.yaml").spec.name == "mmst_table2"


def test_init_spec_is_commented_and_valid():
    text = init_spec_text()
    loaded = load_spec_text(text, "init.yaml")
    # The example is the mmst_table2 spec with every key commented.
    assert loaded.spec == load_spec(ROOT / "specs" / "mmst_table2.yaml").spec
    lines = text.splitlines()
    for path, line in loaded.lines.items():
        if "[" in path.rsplit(".", 1)[-1] or lines[line - 1].lstrip().startswith("-"):
            continue  # list items share their key's comment
        above = lines[line - 2].strip()
        assert above.startswith("#") or "#" in lines[line - 1], f"{path} (line {line}) has no comment"


# --------------------------------------------------------------------------- the file
def test_missing_file(tmp_path):
    p = tmp_path / "nope.yaml"
    assert problems_of(load_spec, p) == [f"error: {p}: no such file"]


def test_directory(tmp_path):
    assert problems_of(load_spec, tmp_path) == [f"error: {tmp_path}: is a directory, not a spec file"]


def test_unreadable_file(tmp_path, monkeypatch):
    p = write(tmp_path, GOOD)
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        p.chmod(0)
    else:  # root reads anything: simulate the permission error instead
        real_open = pathlib.Path.open

        def deny(self, *args, **kwargs):
            if self == p:
                raise PermissionError(13, "Permission denied")
            return real_open(self, *args, **kwargs)

        monkeypatch.setattr(pathlib.Path, "open", deny)
    try:
        assert problems_of(load_spec, p) == [f"error: {p}: cannot read the file: permission denied"]
    finally:
        p.chmod(0o644)


def test_binary_file(tmp_path):
    p = write(tmp_path, b"\x7fELF\x02\x01\x01\x00\x00\x00")
    assert problems_of(load_spec, p) == [
        f"error: {p}: binary data (NUL bytes), not a YAML text file (if it is UTF-16 text, save it as UTF-8)"]


def test_non_utf8_file(tmp_path):
    p = write(tmp_path, b"schema_version: 1\nname: caf\xe9\n")
    assert problems_of(load_spec, p) == [f"error: {p}:2: not UTF-8 text: invalid byte 0xe9"]


def test_file_too_large(tmp_path):
    p = write(tmp_path, "#" * (loader.MAX_FILE_BYTES + 1))
    assert problems_of(load_spec, p) == [
        f"error: {p}: the file is larger than 1048576 bytes (1 MiB); a spec is a few kB: is this the right file?"]


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"], ids=["empty", "blank", "comment"])
def test_empty_file(tmp_path, text):
    p = write(tmp_path, text)
    assert problems_of(load_spec, p) == [
        f"error: {p}: the file is empty (a spec is a mapping: schema_version, name, vehicle, ...; "
        "`rolldesign init` writes a commented example)"]


def test_top_level_list(tmp_path):
    p = write(tmp_path, "# a list\n- schema_version: 1\n- name: x\n")
    assert problems_of(load_spec, p) == [
        f"error: {p}:2: the top level must be a mapping of keys (schema_version, name, vehicle, ...), got a list"]


def test_top_level_scalar():
    assert problems_of(load_spec_text, "hello\n", "s.yaml") == [
        "error: s.yaml:1: the top level must be a mapping of keys (schema_version, name, vehicle, ...), "
        "got a scalar ('hello')"]


# --------------------------------------------------------------------------- YAML
def test_syntax_error_has_line_and_column():
    text = GOOD.replace("  mass_kg: 1300", "  mass_kg: [1300")
    assert problems_of(load_spec_text, text, "s.yaml") == [
        "error: s.yaml:10:20: YAML syntax error: did not find expected ',' or ']' "
        "(while parsing a flow sequence at line 9, column 12)"]


def test_tab_indentation_is_explained():
    text = GOOD.replace("  mass_kg: 1300", "\tmass_kg: 1300")
    line = 1 + GOOD.splitlines().index("  mass_kg: 1300")
    assert problems_of(load_spec_text, text, "s.yaml") == [
        f"error: s.yaml:{line}:1: YAML syntax error: found character that cannot start any token "
        "(while scanning for the next token); tabs cannot indent YAML, use spaces"]


def test_two_documents():
    got = problems_of(load_spec_text, GOOD + "---\nname: other\n", "s.yaml")
    # Lines computed from the bundled spec, so editing its comments does not break the test.
    second = GOOD.count("\n") + 1
    first = 1 + next(i for i, ln in enumerate(GOOD.splitlines()) if ln.strip() and not ln.startswith("#"))
    assert got == [f"error: s.yaml:{second}:1: YAML syntax error: but found another document "
                   f"(expected a single document in the stream at line {first}, column 1)"]


def test_control_character():
    got = problems_of(load_spec_text, "schema_version: 1\nname: a\x01b\n", "s.yaml")
    assert got == ["error: s.yaml:2:8: invalid YAML: unacceptable character #x0001 (control characters are not allowed)"]


def test_duplicate_key_names_both_lines():
    text = GOOD.replace("  mass_kg: 1300", "  mass_kg: 1300\n  roll_inertia_kgm2: 400\n  mass_kg: 1400", 1)
    assert problems_of(load_spec_text, text, "s.yaml") == [
        "error: s.yaml:11: vehicle.mass_kg: duplicate key 'mass_kg' (first at line 9, again at line 11); "
        "each key may appear once",
        "error: s.yaml:12: vehicle.roll_inertia_kgm2: duplicate key 'roll_inertia_kgm2' (first at line 10, "
        "again at line 12); each key may appear once",
    ]


@pytest.mark.parametrize("value", [
    "!!python/object/apply:os.system ['touch pwned']",
    "!!python/object:collections.OrderedDict {}",
    "!!python/name:os.system",
])
def test_python_tags_are_rejected_not_executed(tmp_path, monkeypatch, value):
    monkeypatch.chdir(tmp_path)
    text = GOOD.replace("  mass_kg: 1300", f"  mass_kg: {value}")
    got = problems_of(load_spec_text, text, "s.yaml")
    tag = value.split()[0]
    assert got == [f"error: s.yaml:9: vehicle.mass_kg: YAML tag {tag!r} is not allowed (a spec holds plain mappings, "
                   "lists, strings, numbers, booleans and null; tags are never executed)"]
    assert not (tmp_path / "pwned").exists()


def test_custom_tag_is_rejected():
    got = problems_of(load_spec_text, GOOD.replace("name: mmst_table2", "name: !env CAR"), "s.yaml")
    assert got == ["error: s.yaml:5: name: YAML tag '!env' is not allowed (a spec holds plain mappings, lists, "
                   "strings, numbers, booleans and null; tags are never executed)"]


def test_keys_must_be_strings():
    text = GOOD.replace("  mass_kg: 1300", "  mass_kg: 1300\n  on: 1\n  2: 3")
    assert problems_of(load_spec_text, text, "s.yaml") == [
        "error: s.yaml:10: vehicle.on: keys must be strings, got true (a boolean) as a key (from 'on'); "
        "quote it if it is meant as text: 'on'",
        "error: s.yaml:11: vehicle['2']: keys must be strings, got 2 (an integer) as a key (from '2'); "
        "quote it if it is meant as text: '2'",
    ]


def test_merge_keys_are_rejected():
    text = GOOD.replace("  elk:\n    type: elk", "  elk:\n    <<: {type: elk}")
    line = 1 + text.splitlines().index("    <<: {type: elk}")
    assert problems_of(load_spec_text, text, "s.yaml") == [
        f"error: s.yaml:{line}: maneuvers.elk: merge keys ('<<') are not supported; write the keys out"]


def test_aliases_are_allowed():
    text = GOOD.replace("  ramp_time_s: 0.3", "  ramp_time_s: &r 0.3").replace(
        "  elk:\n    type: elk", "  elk:\n    type: elk\n    hold_time_s: *r")
    assert load_spec_text(text, "s.yaml").spec.maneuvers["elk"].hold_time_s == 0.3


def test_alias_bomb_is_rejected_fast():
    # "Billion laughs": 10 levels of 10 aliases each would expand to 10^10 nodes.
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    from rolldesign.spec import loader

    visits = [0]
    walk = loader._Builder._value

    def counted(self, *args):
        visits[0] += 1
        return walk(self, *args)
    loader._Builder._value = counted
    try:
        got = problems_of(load_spec_text, "\n".join(lines) + "\n", "bomb.yaml")
    finally:
        loader._Builder._value = walk
    assert visits[0] <= loader.MAX_NODES + 1  # work bound: the walk stops at the cap, never expands
    assert len(got) == 1
    assert got[0].startswith("error: bomb.yaml:")
    assert "the document expands to more than 100000 values (after expanding aliases)" in got[0]


def test_recursive_alias_is_rejected():
    got = problems_of(load_spec_text, "a: &x [1, *x]\n", "r.yaml")
    assert got == ["error: r.yaml:1: a[1]: recursive alias: an anchor is used inside its own value"]


def test_deep_nesting_is_rejected():
    got = problems_of(load_spec_text, "a: " + "[" * 40 + "]" * 40 + "\n", "d.yaml")
    assert got == ["error: d.yaml:1: a" + "[0]" * 32 + ": nested more than 32 levels deep; the schema has at most 4"]
    got = problems_of(load_spec_text, "a: " + "[" * 5000 + "\n", "d.yaml")
    assert len(got) == 1 and got[0].startswith("error: d.yaml:1:")

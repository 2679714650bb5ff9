"""`rolldesign diff` (two designs per grid point) and `rolldesign schema` (the JSON Schema of a
spec, for editors), through typer's CliRunner; the diff's pure core in rolldesign.analysis.diff."""

from __future__ import annotations

import json
import re

import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.analysis.diff import PointValues, Side, diff_lines, diff_sides, side_from_json
from rolldesign.cli import app
from rolldesign.errors import SpecError

from .helpers import ROOT, spec_text

runner = CliRunner()
SPECS = sorted((ROOT / "specs").glob("*.yaml"))


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def small_spec(tmp_path, name: str = "small", **over) -> str:
    """The Table 2 car on two CG heights (a design of a second); ``over`` merged in."""
    overrides = {"name": name, "uncertainty": {"cg_height_m": [0.5, 0.85]}, "design": {"duration_s": 4.0}}
    for key, value in over.items():
        overrides.setdefault(key, {}).update(value)
    p = tmp_path / f"{name}.yaml"
    p.write_text(spec_text("mmst_table2", overrides=overrides))
    return p


# --------------------------------------------------------------------------- schema
def schema_of() -> dict:
    r = run("schema")
    assert r.exit_code == 0, r.output
    return json.loads(r.output)


def test_schema_is_deterministic_sorted_and_written_by_out(tmp_path):
    first, second = run("schema"), run("schema")
    assert first.exit_code == 0 and first.output == second.output
    doc = json.loads(first.output)
    assert first.output == json.dumps(doc, indent=2, sort_keys=True) + "\n"  # sorted keys
    assert doc["$schema"].endswith("2020-12/schema") and doc["additionalProperties"] is False
    out = tmp_path / "editor" / "rolldesign.schema.json"
    r = run("schema", "--out", out)
    assert r.exit_code == 0 and out.read_text() == first.output and f"wrote {out}" in r.output
    r = run("schema", "--out", tmp_path)  # a directory: exit 2, nothing written
    assert r.exit_code == 2 and "is a directory" in r.output and sorted(tmp_path.iterdir()) == [tmp_path / "editor"]


def test_schema_has_the_yaml_keys_not_the_internal_fields():
    doc = schema_of()
    defs = doc["$defs"]
    assert "from" in defs["AxisRange"]["properties"] and "from_" not in defs["AxisRange"]["properties"]
    rec = defs["Recorded"]
    assert set(rec["properties"]) == {"type", "file"} and set(rec["required"]) == {"type", "file"}
    assert not any("samples_sha256" in d.get("properties", {}) for d in defs.values())  # computed, never written
    assert "verification" in doc["properties"] and "harden" in doc["properties"]["verification"]["description"]
    assert "title" not in defs["Vehicle"]["properties"]["mass_kg"]  # no "Mass Kg" titles
    assert defs["Vehicle"]["properties"]["gravity_mps2"]["default"] == 9.81


def test_schema_validates_the_bundled_specs_and_rejects_a_typo():
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema is in the test extra: pip install -e '.[test]'")
    doc = schema_of()
    jsonschema.Draft202012Validator.check_schema(doc)
    validator = jsonschema.Draft202012Validator(doc)
    from rolldesign.spec.loader import init_spec_text

    for text, name in [(p.read_text(), p.name) for p in SPECS] + [(init_spec_text(), "init")]:
        errors = [e.message for e in validator.iter_errors(yaml.safe_load(text))]
        assert not errors, (name, errors[:3])
    typo = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    typo["vehicle"]["mas_kg"] = typo["vehicle"].pop("mass_kg")
    messages = [e.message for e in validator.iter_errors(typo)]
    assert any("'mas_kg' was unexpected" in m for m in messages), messages
    quoted = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    quoted["vehicle"]["mass_kg"] = "1300"  # text is not a number, as for the loader
    assert not validator.is_valid(quoted)


def test_init_template_names_the_schema_file_in_its_modeline():
    from rolldesign.spec.loader import init_spec_text

    first = init_spec_text().splitlines()[0]
    assert first == "# yaml-language-server: $schema=rolldesign.schema.json"
    assert "rolldesign schema --out" in init_spec_text()


# --------------------------------------------------------------------------- diff
def test_diff_of_a_spec_with_itself_shows_no_changes(tmp_path, monkeypatch):
    p = small_spec(tmp_path)
    monkeypatch.chdir(tmp_path)  # short relative paths: the line widths below do not depend on tmp_path's
    r = run("diff", p.name, p.name)
    assert r.exit_code == 0, r.output
    assert "no changes: the same gain, peak |LTR| and margin at all 2 grid point(s)" in r.output
    assert "h=0.5" in r.output and "h=0.85" in r.output
    assert all(len(line) <= 100 for line in r.output.splitlines())
    assert sorted(tmp_path.iterdir()) == [p]  # nothing written


def test_diff_of_two_masses_shows_the_changed_gains(tmp_path):
    a = small_spec(tmp_path, "light")
    b = small_spec(tmp_path, "heavy", vehicle={"mass_kg": 1600})
    r = run("diff", a, b)
    assert r.exit_code == 0, r.output
    assert "K changed at 2 of 2 common point(s)" in r.output
    gain_lines = [line for line in r.output.splitlines() if line.startswith("h=")]
    assert len(gain_lines) == 2 and all(" K " in line and "%" in line for line in gain_lines)
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec

    # The numbers are the designs' own.
    ga, gb = (design(load_spec(p).spec, source_name=p.name).gains.entries[1].gain for p in (a, b))
    row = next(line for line in gain_lines if line.startswith("h=0.85"))
    assert f"{ga:.1f}" in row and f"{gb:.1f}" in row and f"{gb - ga:+.1f}" in row


def test_diff_reads_a_json_artifact_and_lists_points_of_one_side(tmp_path):
    a = small_spec(tmp_path, "two")
    out = tmp_path / "gen"
    assert run("synth", a, "--out", out).exit_code == 0
    js = out / "two" / "two.json"
    r = run("diff", js, a)  # the committed design against the spec it came from
    assert r.exit_code == 0, r.output
    assert "(two, artifact)" in r.output and "no changes" in r.output
    b = small_spec(tmp_path, "three", uncertainty={"cg_height_m": [0.5, 0.6, 0.85]})
    r = run("diff", js, b)
    assert r.exit_code == 0, r.output
    assert re.search(r"^h=0\.6 +only in B: K \d+\.\d, peak", r.output, re.M), r.output
    assert "1 of B's 3 point(s) only in B" in r.output


def test_diff_bad_input_exit_2_naming_every_problem(tmp_path):
    good = small_spec(tmp_path)
    not_json = tmp_path / "broken.json"
    not_json.write_text('{"tool":\n  ')
    foreign = tmp_path / "package.json"
    foreign.write_text('{"name": "left-pad", "version": "1.3.0"}\n')
    bad_spec = tmp_path / "bad.yaml"
    bad_spec.write_text(spec_text("mmst_table2").replace("mass_kg: 1300", "mass_kg: -1300"))
    r = run("diff", not_json, foreign)
    assert r.exit_code == 2 and "Traceback" not in r.output
    assert f"error: {not_json}:2: not valid JSON" in r.output
    assert f"error: {foreign}: not a rolldesign artifact" in r.output
    r = run("diff", good, bad_spec)
    assert r.exit_code == 2 and f"{bad_spec}:" in r.output and "vehicle.mass_kg" in r.output
    r = run("diff", tmp_path / "missing.json", good)
    assert r.exit_code == 2 and "no such file" in r.output
    no_design = tmp_path / "nodesign.yaml"
    no_design.write_text(spec_text("mmst_table2", no_design=True, overrides={"name": "nodesign"}))
    r = run("diff", good, no_design)
    assert r.exit_code == 2 and "no `design` section" in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.yaml", "broken.json", "nodesign.yaml",
                                                          "package.json", "small.yaml"]


def test_a_json_artifact_is_checked_key_by_key():
    doc = json.loads((ROOT / "generated" / "mmst_table2" / "mmst_table2.json").read_text())
    side = side_from_json(doc, source="m.json")
    assert len(side.points) == 8 and side.spec_name == "mmst_table2" and side.kind == "artifact"
    doc["gains"]["entries"][3]["gain_physical"] = "218.8"
    with pytest.raises(SpecError) as exc:
        side_from_json(doc, source="m.json")
    assert exc.value.format() == ("error: m.json: gains.entries[3].gain_physical: missing or not a finite number, "
                                  "got string")
    doc["schema_version"] = 2
    with pytest.raises(SpecError, match="schema_version 2"):
        side_from_json(doc, source="m.json")
    with pytest.raises(SpecError, match="not a rolldesign artifact"):
        side_from_json([1, 2], source="m.json")


def _side(name, points, limit=1.0):
    return Side(source=f"{name}.yaml", spec_name=name, kind="spec", ltr_limit=limit, points=tuple(
        PointValues(h, 36000.0, 5000.0, k, peak, limit - peak, ok) for h, k, peak, ok in points))


def test_diff_matches_by_grid_point_and_reports_each_change():
    a = _side("a", [(0.5, 200.0, 0.99, True), (0.7, 500.0, 0.995, True), (0.9, 0.0, 0.8, True)])
    b = _side("b", [(0.5, 200.0, 0.99, True), (0.7, 550.0, 0.999, False), (0.9, 100.0, 0.8, True),
                    (1.1, 900.0, 0.97, True)])
    d = diff_sides(a, b)
    assert [r.key[0] for r in d.rows] == [0.5, 0.7, 0.9, 1.1]
    assert d.rows[0].changed == () and d.rows[1].changed == ("gain", "peak_ltr", "margin", "feasible")
    assert [r.key[0] for r in d.only_b] == [1.1] and not d.only_a and not d.same
    text = "\n".join(diff_lines(d))
    assert "+50.0  +10.0 %  feasible: yes -> NO" in text
    row = next(x for x in text.splitlines() if x.startswith("h=0.9"))
    assert row.split()[-1] == "-"  # no % of a zero gain
    assert "h=1.1  only in B: K 900.0, peak 0.9700, margin 0.0300" in text
    assert "feasibility changed at 1" in text and "1 of B's 4 point(s) only in B" in text
    # A range and a list of the same heights are the same points (12 significant digits).
    c = _side("c", [(0.1 + 0.2, 1.0, 0.5, True)])
    assert diff_sides(c, _side("d", [(0.3, 1.0, 0.5, True)])).same

"""`rolldesign report` and an earlier verify run: verify.json read back (``verify_summary``) when it is
of the same spec hash and rolldesign version, ignored with one line on stderr otherwise, and
``--no-reuse`` / ``--no-verify``; the paper-reference gate ``report.paper_of``. Fast: the page and
the search are stubbed where the test is about the command's choice, not their content."""

from __future__ import annotations

import json
import math

import pytest

from rolldesign import __version__
from rolldesign.analysis import report as report_module
from rolldesign.analysis.verify_summary import VERIFY_FORMAT, VerifyJsonError, load_verify_json

from .helpers import ROOT, cli, design_for, spec_text

PNG = b"\x89PNG\r\n\x1a\n" + b"\0" * 16  # the signature is all the loader checks
ONE_POINT = {"uncertainty": {"cg_height_m": [0.85]}}


def _doc(sha: str, *, version: str | None = __version__, peak=1.2, name: str = "mmst_table2") -> dict:
    """A verify.json as ``verify.verify_json`` writes it (the keys the report reads)."""
    case = {"grid_index": 0, "label": "h=0.85 k=36000 c=5000", "cg_height_m": 0.85,
            "roll_stiffness_nm_per_rad": 36000.0, "roll_damping_nms_per_rad": 5000.0, "speed_mps": 34.4,
            "gain": 1271.6, "peak_ltr": peak, "t_peak_s": 2.5, "found_by": "global1 start",
            "design_set": {"peak_ltr": 0.9999, "maneuver": "step", "steering_fraction": 1.0},
            "plot": "verify_p0_v34.4.png"}
    doc = {"format": VERIFY_FORMAT, "spec": {"name": name, "file": f"{name}.yaml", "sha256": sha},
           "ltr_limit": 1.0, "limits": {"max_steering_wheel_angle_deg": 90.0, "max_steering_wheel_rate_degps": 1000.0},
           "warnings": [], "breaks_limit": True,
           "cases": [{**case, "controller": "proportional", "breaks_limit": not isinstance(peak, float) or peak > 1.0},
                     {**case, "controller": "none", "gain": 0.0, "peak_ltr": 3.1, "breaks_limit": True}]}
    if version is not None:
        doc["tool"] = {"name": "rolldesign", "version": version}
    return doc


# --------------------------------------------------------------------------- the loader
def test_load_verify_json_reads_the_cases_and_the_named_plots():
    v = load_verify_json(json.dumps(_doc("abc")), spec_sha256="abc",
                         plots={"verify_p0_v34.4.png": PNG, "verify_p9_v1.png": PNG})
    assert [r.controller for r in v.rows] == ["proportional", "none"]
    assert v.breaking == (v.rows[0],) and v.broken_points == (0,) and v.points == (0,)
    assert v.worst_controlled is v.rows[0] and v.worst_at(0, "none").peak_ltr == 3.1
    assert v.plots == (("verify_p0_v34.4.png", PNG),)  # only the plots its cases name
    assert not v.reused
    diverged = load_verify_json(json.dumps(_doc("abc", peak=None)), spec_sha256="abc")
    assert diverged.rows[0].peak_ltr == math.inf and diverged.rows[0].breaks  # null: a diverged loop
    no_version = load_verify_json(json.dumps(_doc("abc", version=None)), spec_sha256="abc")
    assert no_version.tool_version == __version__  # accepted: nothing recorded to compare


@pytest.mark.parametrize("text, why", [
    ("{not json", "not valid JSON"),
    (b"\xff\xfe", "not UTF-8"),
    ("[1, 2]", f"not a {VERIFY_FORMAT!r}"),
    (json.dumps({**_doc("abc"), "format": "something else"}), "not a 'rolldesign verify report"),
    (json.dumps(_doc("def")), "made for another version of the spec (SHA-256 def..., the spec's is abc...)"),
    (json.dumps(_doc("abc", version="0.0.1")), f"made by rolldesign 0.0.1, this is {__version__}"),
    (json.dumps({**_doc("abc"), "cases": []}), "no cases"),
    (json.dumps({**_doc("abc"), "cases": [{"grid_index": 0}]}), "case 0 is malformed"),
    (json.dumps(_doc("abc", peak="high")), "case 0: peak_ltr is not a number"),
])
def test_load_verify_json_says_in_one_line_why_a_file_cannot_be_used(text, why):
    with pytest.raises(VerifyJsonError) as e:
        load_verify_json(text, spec_sha256="abc")
    assert why in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------- the command
@pytest.fixture
def setup(tmp_path, monkeypatch):
    """A one-point copy of the MMST spec, its design (cached), the page and the search stubbed:
    ``calls`` records what the command asked of them."""
    spec = tmp_path / "mmst_table2.yaml"
    spec.write_text(spec_text("mmst_table2", overrides=ONE_POINT))
    d = design_for("mmst_table2", overrides=ONE_POINT)
    calls = {"verify": 0, "page": []}
    monkeypatch.setattr("rolldesign.cli._design_located", lambda ls: d)

    def run_verify(design, **_):
        calls["verify"] += 1
        return "fresh"

    def verify_files(result):
        assert result == "fresh"
        doc = _doc(d.spec_sha256, peak=1.3)
        return {"mmst_table2/verify.json": json.dumps(doc), "mmst_table2/verify_p0_v34.4.png": PNG}

    def report_content(design, *, verify, **_):
        calls["page"].append(verify)
        return report_module.ReportContent(title="t", subtitle="s", sections=(), footer="f", artifact={})

    monkeypatch.setattr("rolldesign.analysis.verify.run_verify", run_verify)
    monkeypatch.setattr("rolldesign.analysis.verify.verify_files", verify_files)
    monkeypatch.setattr(report_module, "report_content", report_content)
    out = tmp_path / "build"
    (out / "mmst_table2").mkdir(parents=True)
    return spec, d, out, calls


def test_report_reuses_a_verify_json_of_the_same_spec(setup):
    spec, d, out, calls = setup
    path = out / "mmst_table2" / "verify.json"
    path.write_text(json.dumps(_doc(d.spec_sha256, peak=1.2)))
    (out / "mmst_table2" / "verify_p0_v34.4.png").write_bytes(PNG)
    r = cli("report", spec, "--out", out)
    assert r.exit_code == 0, r.output
    assert f"report: reusing {path} (same spec hash)" in r.stderr
    assert calls["verify"] == 0
    (v,) = calls["page"]
    assert v.reused and v.rows[0].peak_ltr == 1.2 and v.plots == (("verify_p0_v34.4.png", PNG),)
    assert (out / "mmst_table2" / "report.html").is_file()
    assert json.loads(path.read_text())["cases"][0]["peak_ltr"] == 1.2  # left as it was


@pytest.mark.parametrize("content, why", [
    ("{oops", "not valid JSON"),
    ("other", "made for another version of the spec"),
    ("version", "made by rolldesign 0.0.1"),
])
def test_report_ignores_a_verify_json_it_cannot_use_and_runs_verify(setup, content, why):
    spec, d, out, calls = setup
    path = out / "mmst_table2" / "verify.json"
    text = {"other": json.dumps(_doc("0" * 64)), "version": json.dumps(_doc(d.spec_sha256, version="0.0.1"))}
    path.write_text(text.get(content, content))
    r = cli("report", spec, "--out", out)
    assert r.exit_code == 0, r.output
    (line,) = [ln for ln in r.stderr.splitlines() if ln.startswith("report: ")]
    assert line.startswith(f"report: ignoring {path}: ") and why in line and line.endswith("; running verify")
    assert calls["verify"] == 1
    (v,) = calls["page"]
    assert not v.reused and v.rows[0].peak_ltr == 1.3
    assert json.loads(path.read_text())["cases"][0]["peak_ltr"] == 1.3  # the fresh run, for the next page
    assert (out / "mmst_table2" / "verify_p0_v34.4.png").read_bytes() == PNG


def test_report_no_reuse_runs_verify_and_no_verify_runs_nothing(setup):
    spec, d, out, calls = setup
    (out / "mmst_table2" / "verify.json").write_text(json.dumps(_doc(d.spec_sha256, peak=1.2)))
    r = cli("report", spec, "--out", out, "--no-reuse")
    assert r.exit_code == 0, r.output
    assert "report: reusing" not in r.stderr and calls["verify"] == 1 and calls["page"][-1].rows[0].peak_ltr == 1.3
    r = cli("report", spec, "--out", out, "--no-verify")
    assert r.exit_code == 0, r.output
    assert "report: " not in r.stderr and calls["verify"] == 1 and calls["page"][-1] is None


# --------------------------------------------------------------------------- the paper gate
def test_paper_of_needs_the_bundled_name_and_the_papers_vehicle():
    from rolldesign.spec.loader import init_spec_text, load_spec, load_spec_text

    for name, paper in (("mmst_table2", "mmst_table2"), ("lmi_bus", "lmi_bus"), ("mmst_table2_hardened", None)):
        assert report_module.paper_of(load_spec(ROOT / "specs" / f"{name}.yaml").spec) == paper
    # `rolldesign init specs/my_car.yaml` writes the Table 2 car under the user's name...
    mine = init_spec_text().replace("\nname: mmst_table2\n", "\nname: my_car\n", 1)
    assert report_module.paper_of(load_spec_text(mine, "my_car.yaml").spec) is None
    # ...and a spec that kept the bundled name is the paper's only with the paper's car.
    heavier = init_spec_text().replace("mass_kg: 1300", "mass_kg: 2200", 1).replace(
        "cg_height_m: {from: 0.50, to: 0.85, step: 0.05}", "cg_height_m: [0.5]", 1)
    assert report_module.paper_of(load_spec_text(heavier, "mmst_table2.yaml").spec) is None

"""`rolldesign harden` (issue 12, section 2): design, verify, add the breaking inputs, bisect again."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.spec.loader import load_spec

ROOT = Path(__file__).resolve().parents[1]


def small_spec(tmp_path: Path, *, threshold: float = 4.0, extra: dict | None = None) -> Path:
    """The paper's car at one CG height (0.85 m), a fast verify (global search only, small budget)."""
    doc = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    doc["name"] = "small"
    doc["uncertainty"]["cg_height_m"] = [0.85]
    doc["controller"]["activation_threshold_mps2"] = threshold
    doc["verify"] = {"controllers": ["proportional"], "starts": ["design_worst", "l1", "global"], "refine": "none",
                     "horizon_s": 3.0, "intervals": 150,
                     "search": {"population": 12, "generations": 8, "runs": 1, "knots": 16}}
    for k, v in (extra or {}).items():
        doc[k] = {**doc.get(k, {}), **v}
    p = tmp_path / "small.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.mark.slow
def test_harden_without_codesign_names_the_threshold(tmp_path):
    spec = small_spec(tmp_path)
    r = run("harden", spec, "--rounds", "3")
    # The threshold-riding input breaks the |a_y| law at any gain: harden says what binds.
    assert r.exit_code == 3, r.output
    assert "activation threshold" in r.output or "--threshold-step" in r.output
    assert not (tmp_path / "small_hardened.yaml").exists()
    assert not list(tmp_path.glob("small_hardened.corpus-*"))


@pytest.mark.slow
def test_harden_with_threshold_codesign_converges_and_writes_a_spec_synth_designs(tmp_path):
    spec = small_spec(tmp_path)
    r = run("harden", spec, "--rounds", "8", "--threshold-step", "1.0")
    assert r.exit_code == 0, r.output
    assert "harden: round 1:" in r.output
    # The threshold trade-off (section 4): the threshold it started from, no gain held there;
    # the co-designed one shipped, with its gain and braking cost.
    assert "harden: the threshold trade-off" in r.output
    rows = [ln.split() for ln in r.output.splitlines() if ln.strip().startswith(("4 ", "3 ")) and "0.85" in ln]
    assert [row[0] for row in rows] == ["4", "3"]
    assert " ".join(rows[0][6:]) == "no gain up to gain_max holds the corpus" and rows[1][6:] == ["shipped"]
    assert float(rows[1][2]) > float(rows[0][2]) and float(rows[1][4]) == 0.0  # (|a_y| of the drive < 3 m/s^2)
    out = tmp_path / "small_hardened.yaml"
    ls = load_spec(out)  # what was written loads (the corpus files validate)
    corpus = list(tmp_path.glob("small_hardened.corpus-*"))
    assert len(corpus) == 1
    recorded = {n: m for n, m in ls.spec.maneuvers.items() if m.type == "recorded"}
    assert recorded and set(recorded) <= set(ls.spec.design.maneuvers)
    assert ls.spec.controller.activation_threshold_mps2 < 4.0  # co-designed
    # synth of the hardened spec: deterministic, and its design set holds the corpus.
    gen = tmp_path / "gen"
    assert run("synth", out, "--out", gen).exit_code == 0
    js = json.loads((gen / "small_hardened" / "small_hardened.json").read_text())
    (entry,) = js["gains"]["entries"]
    assert entry["feasible"] and entry["peak_ltr_simulation"] <= 1.0
    first = (gen / "small_hardened" / "small_hardened.h").read_bytes()
    assert run("synth", out, "--out", tmp_path / "gen2").exit_code == 0
    assert (tmp_path / "gen2" / "small_hardened" / "small_hardened.h").read_bytes() == first
    # The record of the verify that converged (section 7): of this very spec, carried per grid
    # point into the JSON with the search that found each peak.
    from rolldesign.spec.schema import corpus_sha256, spec_sha256

    rec = ls.spec.verification
    assert rec is not None and rec.spec_sha256 == spec_sha256(ls.spec) == js["spec"]["sha256"]
    from rolldesign.design.compose import design, design_fingerprint

    d = design(ls.spec, source_name=ls.source_name)
    assert rec.design_fingerprint == design_fingerprint(d.spec, d.gains) == entry["verification"]["design_fingerprint"]
    assert rec.corpus_sha256 == corpus_sha256(ls.spec)
    ver = entry["verification"]
    assert ver["holds"] and ver["peak_ltr"] <= 1.0 and ver["corpus_sha256"] == rec.corpus_sha256
    (case,) = ver["cases"]
    assert case["controller"] == "proportional" and case["search"]["evaluations"] > 0
    assert case["search"]["starts"][:2] == ["design_worst", "l1"] and case["search"]["seed"] > 0
    # verify of the hardened spec is the verify harden ran last: the same seeds, the same peak.
    r = run("verify", out, "--out", tmp_path / "build")
    assert r.exit_code == 0, r.output
    (vcase,) = [c for c in json.loads((tmp_path / "build" / "small_hardened" / "verify.json").read_text())["cases"]
                if c["controller"] == "proportional"]
    assert vcase["peak_ltr"] == case["peak_ltr"]
    # An edit after hardening makes the record stale: refused with file, line and key, exit 2.
    edited = out.read_text().replace("ltr_limit: 1.0", "ltr_limit: 0.99")
    assert edited != out.read_text()
    bad = tmp_path / "edited.yaml"
    bad.write_text(edited)
    r = run("synth", bad, "--out", tmp_path / "gen3")
    assert r.exit_code == 2 and "verification.design_fingerprint" in r.output and "harden" in r.output
    assert "edited.yaml:" in r.output and not (tmp_path / "gen3").exists()
    # ... while a key verify's loop does not depend on leaves it valid (the estimator's weights).
    kept = tmp_path / "kept.yaml"
    kept.write_text(out.read_text().replace("alpha: 0.2", "alpha: 0.25"))
    assert kept.read_text() != out.read_text()
    r = run("synth", kept, "--out", tmp_path / "gen4")
    assert r.exit_code == 0, r.output
    js4 = json.loads((tmp_path / "gen4" / "small_hardened" / "small_hardened.json").read_text())
    assert js4["gains"]["entries"][0]["verification"] == entry["verification"]
    assert js4["spec"]["sha256"] != js["spec"]["sha256"]
    # Hardening the hardened spec under its own name keeps the corpus the spec still names.
    r = run("harden", out, "--rounds", "2", "--name", "small_hardened")
    assert r.exit_code == 0, r.output
    assert corpus[0].is_dir() and load_spec(out).spec.verification is not None


def test_harden_needs_a_design_section(tmp_path):
    doc = yaml.safe_load((ROOT / "specs" / "lmi_bus.yaml").read_text())
    doc.pop("design", None)
    p = tmp_path / "bus.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    r = run("harden", p)
    assert r.exit_code in (2, 3) and "design" in r.output
    assert not list(tmp_path.glob("*hardened*"))


def _named(tmp_path: Path, sub: str, name: str, **kw) -> Path:
    """``small_spec`` in ``tmp_path/sub`` under another name."""
    (tmp_path / sub).mkdir(exist_ok=True)
    p = small_spec(tmp_path / sub, **kw)
    doc = yaml.safe_load(p.read_text())
    doc["name"] = name
    p.unlink()
    out = tmp_path / sub / f"{name}.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_several_specs_in_one_run_write_what_each_run_alone_writes(tmp_path):
    # car_a holds at once (20 deg at the wheel); car_b needs the threshold co-design.
    gentle = {"limits": {"max_steering_wheel_angle_deg": 20.0}}
    a = _named(tmp_path, "one", "car_a", extra=gentle)
    b = _named(tmp_path, "two", "car_b", extra={"vehicle": {"mass_kg": 1400}})
    alone = _named(tmp_path, "alone", "car_a", extra=gentle)
    r1 = run("harden", alone, "--rounds", "8", "--threshold-step", "1.0")
    assert r1.exit_code == 0, r1.output
    r = run("harden", a, b, "--rounds", "8", "--threshold-step", "1.0")
    assert r.exit_code == 0, r.output
    assert "harden: car_a: round 1:" in r.output and "harden: car_b: round 1:" in r.output
    assert _tree(tmp_path / "one") == _tree(tmp_path / "alone")
    hb = tmp_path / "two" / "car_b_hardened.yaml"
    assert load_spec(hb).spec.verification is not None and list((tmp_path / "two").glob("car_b_hardened.corpus-*"))


@pytest.mark.slow
def test_one_spec_that_cannot_be_hardened_writes_nothing_for_any(tmp_path):
    # car_a holds at once (20 deg at the wheel); car_b's |a_y| law breaks at any gain.
    a = _named(tmp_path, "one", "car_a", extra={"limits": {"max_steering_wheel_angle_deg": 20.0}})
    b = _named(tmp_path, "two", "car_b")
    r = run("harden", a, b, "--rounds", "1")
    assert r.exit_code == 3, r.output
    assert "small" not in r.output and "car_b" in r.output
    assert not list(tmp_path.rglob("*hardened*"))


def test_several_specs_refuse_one_name_and_an_output_over_a_given_spec(tmp_path):
    a = _named(tmp_path, "one", "car_a")
    b = _named(tmp_path, "one", "car_a_hardened")
    r = run("harden", a, b, "--name", "x")
    assert r.exit_code == 2 and "--name" in r.output, r.output
    r = run("harden", a, b)
    assert r.exit_code == 2 and "car_a_hardened.yaml" in r.output and "one at a time" in r.output, r.output
    assert {p.name for p in (tmp_path / "one").iterdir()} == {"car_a.yaml", "car_a_hardened.yaml"}


@pytest.mark.parametrize("name", ["int", "x" * 60])
def test_harden_refuses_a_bad_name(tmp_path, name):
    spec = small_spec(tmp_path)
    r = run("harden", spec, "--name", name)
    assert r.exit_code == 2 and "--name" in r.output


@pytest.mark.slow
def test_verify_attacks_the_law_the_design_runs(tmp_path):
    """A roll_ltr design is verified against roll_ltr (not the |a_y| threshold law): the design
    set's worst peak that verify re-simulates is the one the bisection reported."""
    from rolldesign.design.compose import design
    from rolldesign.analysis.verify import run_verify

    spec = small_spec(tmp_path, extra={"controller": {"activation": {"law": "roll_ltr"}}})
    ls = load_spec(spec)
    d = design(ls.spec, source_name=ls.source_name)
    (entry,) = d.gains.entries
    v = run_verify(d)
    (case,) = v.cases
    assert case.design_peak_ltr == pytest.approx(entry.peak_ltr, abs=1e-4)  # (the design's settle slack)
    # (the laws differ on this design set: the threshold law's gain is another one)
    lt = load_spec(small_spec(tmp_path / "thr" if (tmp_path / "thr").mkdir() is None else tmp_path))
    assert design(lt.spec, source_name=lt.source_name).gains.entries[0].gain != entry.gain


@pytest.mark.slow
def test_design_margin_holds_the_design_set_below_the_limit(tmp_path):
    from rolldesign.design.compose import design

    plain = load_spec(small_spec(tmp_path))
    (tmp_path / "m").mkdir()
    margin = load_spec(small_spec(tmp_path / "m", extra={"design": {"ltr_margin": 0.05}}))
    e0 = design(plain.spec, source_name="a.yaml").gains.entries[0]
    e1 = design(margin.spec, source_name="b.yaml").gains.entries[0]
    assert e0.peak_ltr <= 1.0 and e0.peak_ltr > 0.95  # the bisection sits at the limit ...
    assert e1.peak_ltr <= 0.95 and e1.gain > e0.gain  # ... or at the limit less the margin
    bad = small_spec(tmp_path / "m", extra={"design": {"ltr_margin": 0.5}})
    r = run("validate", bad)
    assert r.exit_code == 2 and "design.ltr_margin" in r.output


def test_harden_names_a_saturated_brake_and_stops_at_an_exact_on_level(tmp_path):
    """A brake limit no gain can get past: harden stops before verify with the on-level it reached
    (the step's grid, not 0.6 - 6 x 0.1 = 2.8e-17), the remedies ranked by simulation and the
    brake limit as what binds; nothing is written."""
    spec = small_spec(tmp_path, extra={"controller": {"activation": {"law": "roll_ltr", "on_level": 0.6},
                                                        "max_brake_force_n": 3000.0}})
    r = run("harden", spec, "--rounds", "2", "--threshold-step", "0.2")
    assert r.exit_code == 3, r.output
    out = " ".join(r.output.split())
    assert "controller.activation.on_level = 0.2." in out and "e-1" not in out
    assert "Ranked by simulation" in out and "controller.max_brake_force_n = 3000 N" in out
    assert not list(tmp_path.glob("small_hardened*"))

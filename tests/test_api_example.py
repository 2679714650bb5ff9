"""The Python API of docs/api.md: its snippets run, the sweep example runs on a small spec, and
``with_changes`` re-runs the schema and the physical checks; the JSON's times are on the time grid."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from rolldesign.errors import SpecError
from rolldesign.spec.loader import load_spec, load_spec_text, with_changes
from rolldesign.spec.schema import spec_sha256

from .helpers import ROOT, design_for, spec_text

TABLE2 = ROOT / "specs" / "mmst_table2.yaml"


def problems(changes, base=None) -> list[str]:
    with pytest.raises(SpecError) as exc:
        with_changes(base or load_spec(TABLE2), changes)
    return [p.format() for p in exc.value.problems]


# --------------------------------------------------------------------------- docs
@pytest.mark.slow
def test_the_snippets_of_docs_api_md_run_in_order(monkeypatch, capsys):
    # They read specs/ and generated/ relative to the repository root, and write nothing.
    monkeypatch.chdir(ROOT)
    code = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)
    assert len(code) >= 6
    namespace: dict = {}
    for block in code:
        exec(compile(block, "docs/api.md", "exec"), namespace)  # noqa: S102 - our own documentation
    out = capsys.readouterr().out
    assert "a controlled case breaks the limit:" in out and "uncertainty.roll_stiffness_nm_per_rad[0]" in out


@pytest.mark.slow
def test_the_sweep_example_plots_the_gains_against_the_mass(tmp_path):
    spec = tmp_path / "small.yaml"
    spec.write_text(spec_text("mmst_table2", overrides={
        "name": "small", "uncertainty": {"cg_height_m": [0.5, 0.85]}, "design": {"duration_s": 4.0}}))
    png = tmp_path / "plots" / "sweep.png"
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, str(ROOT / "docs" / "examples" / "sweep_mass.py"), str(spec), str(png),
                        "--masses", "1200", "1500", "5000"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = [line.split() for line in r.stdout.splitlines() if re.match(r"\s*\d+\s", line)]
    assert [row[0] for row in rows] == ["1200", "1500"]  # 5000 kg: k <= m g h, skipped with the reason
    assert "mass 5000 kg: skipped: uncertainty.roll_stiffness_nm_per_rad[0]" in r.stderr
    assert float(rows[1][2]) > float(rows[0][2])  # at h = 0.85 m the heavier car needs more gain
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["plots", "small.yaml", "sweep.png"]


# --------------------------------------------------------------------------- with_changes
def test_with_changes_revalidates_the_changed_spec():
    ls = load_spec(TABLE2)
    s = with_changes(ls, {"vehicle.mass_kg": np.float64(1500.0), "design.speeds_mps[0]": 30,
                          "design.bisection.gain_max": 8000.0, "sliding_mode.poles[0][1]": 3.0,
                          "uncertainty.cg_height_m": np.array([0.5, 0.7])})
    assert s.vehicle.mass_kg == 1500.0 and type(s.vehicle.mass_kg) is float
    assert s.design.speeds_mps == (30.0,) and s.design.bisection.gain_max == 8000.0
    assert s.design.bisection.tolerance == 0.5  # filled in from the default
    assert s.sliding_mode.poles[0] == (-16.0, 3.0) and s.sliding_mode.poles[1] == (-16.0, -2.0)
    assert s.uncertainty.cg_height_m == (0.5, 0.7)
    assert ls.spec.vehicle.mass_kg == 1300  # the base is unchanged
    # The same as writing the change into the YAML.
    text = spec_text("mmst_table2", overrides={"vehicle": {"mass_kg": 1500.0}})
    assert with_changes(ls, {"vehicle.mass_kg": 1500.0}) == load_spec_text(text, "x.yaml").spec
    assert with_changes(ls.spec, {"sliding_mode": {"enabled": True}}).sliding_mode.enabled


def test_with_changes_of_nothing_is_the_spec_and_keeps_defaults_unset():
    for p in (TABLE2, ROOT / "specs" / "lmi_bus.yaml"):
        ls = load_spec(p)
        same = with_changes(ls, {})
        assert same == ls.spec and spec_sha256(same) == spec_sha256(ls.spec)
    # verify.controllers not written means "and sliding when sliding_mode is enabled".
    s = with_changes(load_spec(TABLE2), {"verify.search.seed": 3})
    assert s.verify.search.seed == 3 and "controllers" not in s.verify.model_fields_set


def test_with_changes_runs_the_schema_and_the_physical_checks():
    assert problems({"vehicle.mass_kg": -1}) == ["error: vehicle.mass_kg: must be > 0, got -1"]
    assert problems({"vehicle.mas_kg": 1}) == ["error: vehicle.mas_kg: unknown key 'mas_kg' (did you mean 'mass_kg'?)"]
    assert problems({"vehicle.mass_kg": "1500"})[0].startswith("error: vehicle.mass_kg: ")
    unstable = problems({"vehicle.mass_kg": 5000})
    assert unstable[0].startswith("error: uncertainty.roll_stiffness_nm_per_rad[0]: at grid point h=0.75 ")
    assert "statically roll-unstable" in unstable[0]
    assert problems({"design.maneuvers": ["nope"]}) == [
        "error: design.maneuvers[0]: unknown maneuver 'nope'; defined maneuvers: 'step', 'elk'"]


def test_with_changes_refuses_paths_that_do_not_fit():
    assert problems({"design.speeds_mps[3]": 1.0}) == ["error: design.speeds_mps: has 1 item(s), so no item [3]"]
    assert problems({"vehicle.mass_kg.x": 1.0}) == [
        "error: vehicle.mass_kg: holds 1300.0 (a number), not a mapping, so it has no key 'x'"]
    assert problems({"a..b": 1})[0].startswith("error: not a key path: 'a..b'")
    assert problems({"maneuvers.rec": {"type": "recorded", "file": "x.csv"}}) == [
        "error: maneuvers.rec: with_changes reads no file, so it cannot add or change a recorded maneuver; "
        "edit the YAML and load it with load_spec"]
    s = with_changes(load_spec(TABLE2), {"maneuvers['a.b']": {"type": "sine"}})
    assert s.maneuvers["a.b"].frequency_hz == 0.5


def test_with_changes_drops_a_verification_record_that_no_longer_applies():
    hardened = ROOT / "specs" / "mmst_table2_hardened.yaml"
    ls = load_spec(hardened)
    assert ls.spec.verification is not None
    assert with_changes(ls, {"vehicle.mass_kg": ls.spec.vehicle.mass_kg}).verification == ls.spec.verification
    changed = with_changes(ls, {"vehicle.mass_kg": 1400})
    assert changed.verification is None  # a changed spec claims no verified peak
    # Its recorded inputs are checked against a changed steering limit.
    assert "is beyond limits.max_steering_wheel_angle_deg = 30" in problems(
        {"limits.max_steering_wheel_angle_deg": 30}, ls)[0]


# --------------------------------------------------------------------------- JSON times
def test_json_times_are_written_on_the_time_grid():
    d = design_for("mmst_table2")
    dt = d.spec.design.time_step_s
    doc = json.loads(design_for("mmst_table2", artifacts=True)["mmst_table2/mmst_table2.json"])
    for e, entry in zip(d.gains.entries, doc["gains"]["entries"]):
        t = entry["binding_scenario"]["t_peak_s"]
        assert t == round(round(e.t_peak_s / dt) * dt, 3) and abs(t - e.t_peak_s) < 1e-12
        assert len(repr(t).partition(".")[2]) <= 3, t  # 0.818, never 0.8180000000000001
    from rolldesign.emit.jsonout import _sample_time

    assert _sample_time(3006 * 0.001, 0.001) == 3.006 and repr(3006 * 0.001) == "3.0060000000000002"
    assert _sample_time(3 * 0.0005, 0.0005) == 0.0015 and _sample_time(7e-5, 1e-05) == 7e-05
    assert _sample_time(2.5, 0.5) == 2.5

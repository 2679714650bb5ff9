"""Brakes that exist (issue 14, item 3): the tyre-road friction of the spec, the differential brake
capacity F_max = mu m g / 2 it gives, the peak brake force of every grid point's binding scenario
(in the JSON and synth's table), and the warnings of synth and simulate when a design or a run
asks for more than F_max. None of it may move a gain. Small specs (one or two CG heights, 5 s
runs): seconds each."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.design.gains import brake_capacity_n, design_scenarios
from rolldesign.emit.noise import noise_model
from rolldesign.errors import SpecError
from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, trace_reference
from rolldesign.spec.loader import load_spec_text

from .helpers import _merge, design_for, spec_dict, spec_text

runner = CliRunner()

TWO_H = {"uncertainty": {"cg_height_m": [0.5, 0.85]}, "design": {"duration_s": 5.0}}
MASS, G = 1300.0, 9.81  # specs/mmst_table2.yaml


def _write(tmp_path, overrides: dict, name: str = "car.yaml"):
    p = tmp_path / name
    doc = _merge(spec_dict("mmst_table2"), overrides)
    del doc["maneuvers"]["elk"]  # (no "not in design.maneuvers" warning to read past)
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def _flat(text: str) -> str:
    return re.sub(r"\s*\n\s+", " ", text)


def test_the_friction_key_has_a_physical_default_and_range():
    spec = load_spec_text(spec_text("mmst_table2"), "car.yaml").spec
    assert spec.vehicle.tyre_road_friction == 1.0
    assert brake_capacity_n(spec) == 1.0 * MASS * G / 2 == 6376.5
    icy = load_spec_text(spec_text("mmst_table2", overrides={"vehicle": {"tyre_road_friction": 0.1}}), "c.yaml").spec
    assert brake_capacity_n(icy) == pytest.approx(0.1 * MASS * G / 2, rel=1e-15)
    for bad, expected in ((0.01, "must be >= 0.05"), (2.5, "must be <= 2"), ("1", "must be a number")):
        with pytest.raises(SpecError) as err:
            load_spec_text(spec_text("mmst_table2", overrides={"vehicle": {"tyre_road_friction": bad}}), "c.yaml")
        assert "vehicle.tyre_road_friction" in err.value.format() and expected in err.value.format()


def test_the_friction_never_moves_a_gain():
    """The brake capacity is for warnings only: the reproduction depends on the unlimited actuator."""
    base = design_for("mmst_table2", overrides=TWO_H)
    wet = design_for("mmst_table2", overrides=_merge(TWO_H, {"vehicle": {"tyre_road_friction": 0.5}}))
    for a, b in zip(base.gains.entries, wet.gains.entries):
        assert (a.gain, a.peak_ltr, a.peak_brake_force_n, a.t_peak_s) == (b.gain, b.peak_ltr, b.peak_brake_force_n,
                                                                           b.t_peak_s)
    assert base.gains.warnings == wet.gains.warnings


def test_peak_brake_force_is_the_binding_scenarios_peak_u():
    """Against an independent reading of the same run: u = K a_y while |a_y| > threshold, so the
    peak |u| is K times the largest |a_y| above the threshold at the step ends."""
    d = design_for("mmst_table2", overrides=TWO_H)
    scen, inputs, input_of = design_scenarios(d.spec)
    plants = plant_table(d.vehicle, [p.params for p in d.points])
    for i, e in enumerate(d.gains.entries):
        j = scen.index(e.binding)
        tr = trace_reference(plants, inputs, Batch(plant=np.array([i]), steering=input_of[[j]],
                                                   speed_mps=np.array([e.binding.speed_mps]), gain=np.array([e.gain])),
                             settings=LoopSettings.from_spec(d.spec))
        ay = np.abs(tr.ay_mps2[0])
        assert e.peak_brake_force_n == pytest.approx(e.gain * ay[ay > 4.0].max(), rel=1e-12)
        assert e.peak_brake_force_n > 0
    # The Table 2 car's step design stays (just) within mu m g / 2 = 6376.5 N, up to 6338 N at h = 0.85.
    assert [round(e.peak_brake_force_n) for e in d.gains.entries] == [2325, 6338]


def test_with_a_brake_limit_the_peak_is_the_limit():
    d = design_for("mmst_table2", overrides=_merge(TWO_H, {"controller": {"max_brake_force_n": 4000.0},
                                                          "design": {"on_infeasible": "emit"}}))
    low, high = d.gains.entries
    assert low.peak_brake_force_n < 4000.0  # h = 0.5 needs 2.3 kN: the limit does not bind
    assert high.peak_brake_force_n == 4000.0  # saturated


def test_the_json_carries_friction_capacity_and_peaks_with_their_noise_classes():
    d = design_for("mmst_table2", overrides=TWO_H)
    files = design_for("mmst_table2", artifacts=True, overrides=TWO_H)
    doc = json.loads(files["mmst_table2/mmst_table2.json"])
    assert doc["vehicle"]["tyre_road_friction"] == 1.0
    assert doc["gains"]["brake_capacity_n"] == 6376.5
    assert [e["peak_brake_force_n"] for e in doc["gains"]["entries"]] == [e.peak_brake_force_n for e in d.gains.entries]
    nm = noise_model(d)
    assert nm.for_json("vehicle.tyre_road_friction").kind == "exact"
    assert nm.for_json("gains.brake_capacity_n").kind == "closed_form"
    assert nm.for_json("gains.entries[].peak_brake_force_n").kind == "simulation"


def test_synth_warns_where_the_design_needs_more_than_the_tyres_give(tmp_path):
    # A wet road (mu = 0.5): F_max = 3188 N, below the 6338 N that h = 0.85 needs, above h = 0.5's 2325 N.
    spec = _write(tmp_path, _merge(TWO_H, {"vehicle": {"tyre_road_friction": 0.5}}))
    r = runner.invoke(app, ["synth", str(spec), "--out", str(tmp_path / "gen")])
    assert r.exit_code == 0, r.output
    doc = json.loads((tmp_path / "gen" / "mmst_table2" / "mmst_table2.json").read_text())
    peaks = [e["peak_brake_force_n"] for e in doc["gains"]["entries"]]
    err = _flat(r.stderr)
    assert (f"warning: {spec}: the design set needs more differential brake force than the tyres can give at 1 of 2 "
            f"grid point(s) (h=0.85 {peaks[1] / 1000:.2f} kN; the binding scenario's peak |u| at the gain): up to "
            f"{peaks[1]:.0f} N at h=0.85, {100 * (peaks[1] / 3188.25 - 1):.1f} % above F_max = mu m g / 2 = "
            "0.5 x 1300 x 9.81 / 2 = 3188 N (vehicle.tyre_road_friction = 0.5); set controller.max_brake_force_n "
            "(e.g. 3188) to design with the limit") in err
    # The table: a "peak brake kN" column with the JSON's numbers, and the point flagged.
    lines = r.stdout.splitlines()
    head = next(i for i, line in enumerate(lines) if line.lstrip().startswith("h m"))
    assert "peak brake kN" in lines[head] and "F_max = mu m g / 2 = 3.19 kN" in _flat(r.stdout)
    rows = lines[head + 2: head + 4]
    assert f"{peaks[0] / 1000:.2f}" in rows[0] and "brake > F_max" not in rows[0]
    assert f"{peaks[1] / 1000:.2f}" in rows[1] and "brake > F_max" in rows[1]
    for line in lines[head:] + r.stderr.splitlines():
        assert len(line) <= 100 or line.startswith("warning:"), line  # (a first line names the tmp path)


def test_no_brake_warning_within_the_tyres_or_with_a_limit_at_f_max(tmp_path):
    r = runner.invoke(app, ["synth", str(_write(tmp_path, TWO_H)), "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert "brake force" not in r.stderr and "brake > F_max" not in r.stdout  # 6338 N < 6376.5 N
    # A limit at F_max of a wet road: the design saturates there, never above.
    spec = _write(tmp_path, _merge(TWO_H, {"vehicle": {"tyre_road_friction": 0.5},
                                           "controller": {"max_brake_force_n": 3188.25},
                                           "design": {"on_infeasible": "emit"}}), "wet.yaml")
    r = runner.invoke(app, ["synth", str(spec), "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert "more differential brake force" not in r.stderr


def test_a_limit_above_f_max_is_named(tmp_path):
    spec = _write(tmp_path, _merge(TWO_H, {"vehicle": {"tyre_road_friction": 0.5},
                                           "controller": {"max_brake_force_n": 5000.0},
                                           "design": {"on_infeasible": "emit"}}))
    r = runner.invoke(app, ["synth", str(spec), "--out", str(tmp_path / "gen")])
    assert r.exit_code == 0, r.output
    assert ("controller.max_brake_force_n = 5000 N is above F_max: lower it (e.g. to 3188) to design with the "
            "tyres' limit") in _flat(r.stderr)


@pytest.mark.slow
def test_simulate_warns_when_a_run_brakes_harder_than_the_tyres(tmp_path):
    spec = _write(tmp_path, {"uncertainty": {"cg_height_m": [0.5]}, "design": {"duration_s": 2.0},
                             "vehicle": {"tyre_road_friction": 0.2}})
    cap = 0.2 * MASS * G / 2  # 1275.3 N: the adaptive controller's step needs 2.3 kN
    r = runner.invoke(app, ["simulate", str(spec), "-m", "step", "-c", "none,adaptive", "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    csv = (tmp_path / "b" / "mmst_table2" / "simulate_step.csv").read_text().splitlines()
    col = csv[0].split(",").index("u_n")
    rows = [line.split(",") for line in csv[1:]]
    peak = max(abs(float(row[col])) for row in rows[:-1] if row[0] == "adaptive")
    err = _flat(r.stderr)
    assert (f"warning: {spec}: the simulated brake force exceeds what the tyres can give: peak |u| adaptive "
            f"{peak:.0f} N against F_max = mu m g / 2 = {cap:.0f} N (vehicle.tyre_road_friction = 0.2); set "
            f"controller.max_brake_force_n (e.g. {math.floor(cap)}) to simulate and design with the limit") in err
    assert "none" not in err.split("peak |u|")[1].split("against")[0]  # the uncontrolled car does not brake
    assert err.count("warning:") == 1
    ok = runner.invoke(app, ["simulate", str(_write(tmp_path, {"uncertainty": {"cg_height_m": [0.5]},
                                                                "design": {"duration_s": 2.0}}, "dry.yaml")),
                             "-m", "step", "-c", "adaptive", "--out", str(tmp_path / "c")])
    assert ok.exit_code == 0, ok.output
    assert "brake force" not in ok.stderr

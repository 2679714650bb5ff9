"""A large grid (issue 16, case 5): its design shows progress on stderr off a terminal (an
estimate in work up front, a line per halving and stage), and synth's table stays readable (one
row per CG height: the tightest point), while the JSON keeps every point. 8 x 8 x 4 = 256 points
with 2 s runs at 2 ms: seconds."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from rolldesign.cli import app

from .helpers import spec_text

runner = CliRunner()

LARGE = {
    "uncertainty": {"cg_height_m": {"from": 0.5, "to": 0.85, "step": 0.05},
                    "roll_stiffness_nm_per_rad": {"from": 36000, "to": 43000, "step": 1000},
                    "roll_damping_nms_per_rad": [4000, 4500, 5000, 5500]},
    "design": {"duration_s": 2.0, "time_step_s": 0.002},
}


@pytest.fixture(scope="module")
def large(tmp_path_factory):
    d = tmp_path_factory.mktemp("large")
    p = d / "large.yaml"
    p.write_text(spec_text("mmst_table2", overrides={**LARGE, "name": "large"}, no_sliding=True))
    r = runner.invoke(app, ["synth", str(p), "--out", str(d / "gen")])
    return r, d


@pytest.mark.slow
def test_a_large_design_reports_its_progress_on_stderr(large):
    r, _ = large
    assert r.exit_code == 0, r.output
    err = r.stderr.splitlines()
    assert err[0].startswith("design: large: 256 grid points x 1 design scenario(s) x 1000 steps")
    halvings = [ln for ln in err if ": gains: bisection " in ln]
    assert halvings and halvings[-1].split("bisection ")[1].split(" ")[0].split("/")[0] == \
        halvings[-1].split("/")[1].split(" ")[0]  # the last halving is the last the tolerance allows
    assert any("certified L1 bounds 256/256" in ln for ln in err)
    assert "design: " not in r.stdout  # progress is not a result


@pytest.mark.slow
def test_a_large_grid_table_has_one_row_per_height_and_the_json_every_point(large):
    r, d = large
    js = json.loads((d / "gen" / "large" / "large.json").read_text())
    entries = js["gains"]["entries"]
    assert len(entries) == 256
    out = r.stdout
    assert "256 grid points: per CG height the point with the least margin" in " ".join(out.split())
    rows = [ln for ln in out.splitlines() if ln[:4] in {f"{h:.2f}" for h in (0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85)}]
    assert len(rows) == 8
    # each row is the point of least margin at its height (the JSON's numbers)
    for ln in rows:
        h = float(ln.split()[0])
        at_h = [e for e in entries if abs(e["cg_height_m"] - h) < 1e-9]
        tight = min(at_h, key=lambda e: 1.0 - e["peak_ltr_simulation"])
        assert f"{abs(tight['gain']):.1f}" in ln.split()


def test_a_small_design_prints_no_progress(tmp_path):
    p = tmp_path / "small.yaml"
    p.write_text(spec_text("mmst_table2", overrides={"name": "small", "design": {"duration_s": 2.0}}, no_sliding=True))
    r = runner.invoke(app, ["synth", str(p), "--out", str(tmp_path / "gen")])
    assert r.exit_code == 0, r.output
    assert "design: small" not in r.stderr

"""Remedies ranked by the data (issue 14, item 2): when no gain up to design.bisection.gain_max
holds a grid point, the candidate changes are simulated on that point's design set and ranked
by the peak they reach; where one holds, its smallest gain is what a design with the change gives.
One message (one `error: FILE:` prefix) per failing point. Small specs (1-2 CG heights, 5 s)."""

from __future__ import annotations

import math
from pathlib import Path
import re

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.design import gains
from rolldesign.design.compose import design
from rolldesign.errors import DesignError
from rolldesign.spec.loader import load_spec_text

from .helpers import _merge, spec_dict, spec_text

runner = CliRunner()

FAST = {"design": {"duration_s": 5.0}}


def _spec(overrides: dict, *, drop_elk: bool = True):
    doc = _merge(spec_dict("mmst_table2"), _merge(FAST, overrides))
    if drop_elk and "elk" not in doc["design"]["maneuvers"]:
        del doc["maneuvers"]["elk"]
    return load_spec_text(yaml.safe_dump(doc, sort_keys=False), "car.yaml").spec


def _design(overrides: dict, **kw):
    return design(_spec(overrides, **kw), source_name="car.yaml")


def _emitted(overrides: dict, **kw):
    return _design(_merge(overrides, {"design": {"on_infeasible": "emit"}}), **kw)


@pytest.mark.slow
def test_a_threshold_floor_ranks_the_threshold_first_and_its_gain_is_the_designs():
    """The elk test leaves a floor on the peak that no gain removes (the controller switches off
    mid-reversal below the 4 m/s^2 threshold): a larger bracket does not help, a lower threshold
    does, and the gain it needs is exactly what the design with that threshold gives."""
    over = {"uncertainty": {"cg_height_m": [0.85]}, "limits": {"ltr_limit": 0.95},
            "design": {"maneuvers": ["elk"], "duration_s": 10.0}}
    (e,) = _emitted(over, drop_elk=False).gains.entries
    assert not e.feasible and e.remedies
    best = e.remedies[0]
    assert best.change.startswith("lower controller.activation_threshold_mps2 to ") and best.holds
    assert [r.peak_ltr for r in e.remedies] == sorted(r.peak_ltr for r in e.remedies)
    (big,) = [r for r in e.remedies if r.change.startswith("raise design.bisection.gain_max")]
    assert big.change == "raise design.bisection.gain_max to 20000" and big.verdict == "does not help"
    assert not big.holds and big.peak_ltr > 0.95
    # The remedy's "holds from K" is the design's gain with the change (same bracket, same bisection).
    thr = float(re.search(r"to (\S+) \(now", best.change).group(1))
    (fixed,) = _design(_merge(over, {"controller": {"activation_threshold_mps2": thr}}), drop_elk=False).gains.entries
    assert fixed.feasible and fixed.gain == best.hold_gain
    assert any(f"holds from K = {best.hold_gain:.1f}" in line for line in e.diagnosis)


def test_a_small_bracket_ranks_gain_max_first_and_it_holds_near_the_table():
    (low, high) = _emitted({"uncertainty": {"cg_height_m": [0.5, 0.85]},
                            "design": {"bisection": {"gain_max": 800.0}}}).gains.entries
    assert low.feasible and low.remedies == () and low.diagnosis == ()
    first = high.remedies[0]
    assert first.change == "raise design.bisection.gain_max to 3200" and first.holds
    (ref,) = _design({"uncertainty": {"cg_height_m": [0.85]}}).gains.entries  # bracket [0, 5000]
    assert abs(first.hold_gain - ref.gain) <= 2 * 0.5  # another bracket, the same tolerance
    threshold = [r for r in high.remedies if "activation_threshold" in r.change]
    assert len(threshold) == 2 and all(not r.holds for r in threshold)  # a step steer: the threshold is no lever


def test_a_binding_brake_limit_is_named_and_raising_it_ranks_first():
    (e,) = _emitted({"uncertainty": {"cg_height_m": [0.85]}, "controller": {"max_brake_force_n": 3000.0}}).gains.entries
    assert e.peak_brake_force_n == 3000.0
    text = "\n".join(e.diagnosis)
    assert "the brake limit binds there: |u| reaches controller.max_brake_force_n = 3000 N" in text
    first = e.remedies[0]
    assert first.change == "raise controller.max_brake_force_n to 6376 N, F_max = mu m g / 2 (now 3000 N)"
    assert first.holds
    (big,) = [r for r in e.remedies if "gain_max" in r.change]
    assert big.verdict == "does not help"  # saturated: more gain brakes no harder


def test_roll_ltr_remedies_move_its_levels():
    (e,) = _emitted({"uncertainty": {"cg_height_m": [0.85]}, "design": {"bisection": {"gain_max": 100.0}},
                     "controller": {"activation": {"law": "roll_ltr", "on_level": 0.5, "off_level": 0.4}}}
                    ).gains.entries
    changes = [r.change for r in e.remedies]
    assert "lower controller.activation.on_level to 0.25 (now 0.5), off_level to 0.25 (now 0.4)" in changes
    assert "raise controller.activation.min_on_time_s to 0.5 s (now 0.2 s)" in changes
    assert not any("activation_threshold" in c for c in changes)


def test_dropping_the_binding_maneuver_is_offered_only_with_another():
    over = {"uncertainty": {"cg_height_m": [0.85]}, "design": {"bisection": {"gain_max": 800.0},
                                                              "maneuvers": ["step", "elk"]}}
    (e,) = _emitted(over, drop_elk=False).gains.entries
    binding = e.binding.maneuver
    (drop,) = [r for r in e.remedies if r.change.startswith("drop ")]
    assert drop.change == f"drop '{binding}' from design.maneuvers"
    (single,) = _emitted({"uncertainty": {"cg_height_m": [0.85]},
                          "design": {"bisection": {"gain_max": 800.0}}}).gains.entries
    assert not any(r.change.startswith("drop ") for r in single.remedies)


def test_certified_remedies_scale_the_steering_limit_to_the_bound():
    spec = _spec({"uncertainty": {"cg_height_m": [0.85]},
                  "design": {"criterion": "certified", "bisection": {"gain_max": 300.0}, "on_infeasible": "emit"}})
    (e,) = design(spec, source_name="car.yaml").gains.entries
    (steer,) = [r for r in e.remedies if r.change.startswith("lower limits.max_steering_wheel_angle_deg")]
    deg = float(re.search(r"to (\S+) deg", steer.change).group(1))
    assert steer.holds and 0 < deg < 90
    # the bound at the lower steering limit, recomputed: within the limit, and where the remedy says
    delta = math.radians(deg) / spec.vehicle.steering_ratio
    veh = design(spec, source_name="car.yaml").vehicle
    bound, _ = gains.certified_peak_ltr(veh, e.point.params, 300.0, [34.4], delta)
    assert bound <= 1.0 and bound == pytest.approx(steer.peak_ltr, rel=1e-9)


def test_the_remedies_cost_the_same_kernel_calls_for_one_or_many_failing_points(monkeypatch):
    """Bounded work: candidates are simulated for every failing point in one batched call each."""
    calls = []
    real = gains._Evaluator.run

    def counted(self, idx, *a, **k):
        calls.append(len(idx))
        return real(self, idx, *a, **k)

    monkeypatch.setattr(gains._Evaluator, "run", counted)
    counts = []
    for hs in ([0.85], [0.7, 0.75, 0.8, 0.85]):
        calls.clear()
        d = _emitted({"uncertainty": {"cg_height_m": hs}, "design": {"bisection": {"gain_max": 100.0}}})
        assert not any(e.feasible for e in d.gains.entries)
        counts.append(len(calls))
    assert counts[0] == counts[1] and counts[0] <= 2 + 6 * (2 + gains.MAX_BISECTION_STEPS)


def test_each_failing_point_gets_its_own_error_prefix(tmp_path):
    p = tmp_path / "car.yaml"
    p.write_text(spec_text("mmst_table2", overrides=_merge(FAST, {"uncertainty": {"cg_height_m": [0.5, 0.85]},
                                                                  "design": {"bisection": {"gain_max": 100.0}}})))
    r = runner.invoke(app, ["synth", str(p), "--out", str(tmp_path / "gen")])
    assert r.exit_code == 3, r.output
    lines = r.stderr.splitlines()
    heads = [line for line in lines if line.startswith("error:")]
    assert heads == [f"error: {p}: [gains] no gain up to design.bisection.gain_max = 100 N/(m/s^2) keeps the "
                     f"simulated peak |LTR_d| <= 1 at h={h} k=36000 c=5000:" for h in ("0.5", "0.85")]
    assert all(line.startswith("  ") for line in lines if not line.startswith("error:"))
    assert sum("remedies, ranked by the peak |LTR_d| they reach" in line for line in lines) == 2
    assert not (tmp_path / "gen").exists()


def test_after_ten_failing_points_the_rest_are_counted():
    hs = [round(0.5 + 0.03 * i, 2) for i in range(12)]
    with pytest.raises(DesignError) as err:
        _design({"uncertainty": {"cg_height_m": hs}, "design": {"bisection": {"gain_max": 100.0}, "duration_s": 2.0}})
    probs = err.value.problems
    assert len(probs) == 11
    assert all(f"at h={h:g} k=36000" in pr.message for pr, h in zip(probs[:10], hs))
    assert probs[-1].message.startswith("[gains] ... and 2 more grid point(s) where no gain up to "
                                        "design.bisection.gain_max = 100 holds")


def test_emit_prints_each_points_remedies_as_warnings_and_keeps_them_in_the_json(tmp_path, monkeypatch):
    import json

    # Relative paths from tmp_path: the wrapped lines' widths must not depend on where tmp_path is
    # (pytest-xdist's are longer).
    monkeypatch.chdir(tmp_path)
    p = Path("car.yaml")
    doc = _merge(spec_dict("mmst_table2"), _merge(FAST, {"uncertainty": {"cg_height_m": [0.5, 0.85]},
                                                         "design": {"bisection": {"gain_max": 800.0},
                                                                    "on_infeasible": "emit"}}))
    del doc["maneuvers"]["elk"]
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    r = runner.invoke(app, ["synth", str(p), "--out", "gen"])
    assert r.exit_code == 0, r.output
    err = r.stderr.splitlines()
    (i,) = [k for k, line in enumerate(err) if line.startswith(f"warning: {p}: no gain up to")]
    head = " ".join(line.strip() for line in err[i:i + 3]).split(":", 2)[2]
    assert head.startswith(" no gain up to design.bisection.gain_max = 800 N/(m/s^2) keeps the simulated peak "
                           "|LTR_d| <= 1 at h=0.85 k=36000 c=5000:")
    assert any(line.startswith("    1. raise design.bisection.gain_max to 3200: peak ") for line in err[i:])
    assert all(len(line) <= 100 for line in err if not line.startswith("warning:"))
    warnings = json.loads((tmp_path / "gen" / "mmst_table2" / "mmst_table2.json").read_text())["gains"]["warnings"]
    (w,) = [w for w in warnings if w.startswith("no gain up to")]
    assert "\n    1. raise design.bisection.gain_max to 3200: peak " in w
    assert np.isfinite(json.loads((tmp_path / "gen" / "mmst_table2" / "mmst_table2.json").read_text())
                       ["gains"]["entries"][1]["peak_brake_force_n"])

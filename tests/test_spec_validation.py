"""Schema and physical-check messages: each invalid spec is checked for its exact key path, line
and message (the formatted ``error: file:line: path: message``), and all problems are reported
at once."""

from __future__ import annotations


import pytest

from rolldesign.errors import SpecError
from rolldesign.spec.loader import load_spec_text

# A valid spec with known line numbers (the mmst_table2 vehicle); each case edits one place.
BASE = """\
schema_version: 1
name: testcar
vehicle:
  mass_kg: 1300
  roll_inertia_kgm2: 400
  yaw_inertia_kgm2: 1200
  cg_to_front_axle_m: 1.2
  cg_to_rear_axle_m: 1.3
  track_width_m: 1.5
  cornering_stiffness_front_n_per_rad: 60000
  cornering_stiffness_rear_n_per_rad: 90000
  steering_ratio: 18
uncertainty:
  cg_height_m: {from: 0.50, to: 0.85, step: 0.05}
  roll_stiffness_nm_per_rad: [36000]
  roll_damping_nms_per_rad: [5000]
limits:
  max_speed_mps: 34.4
  max_steering_wheel_angle_deg: 90
controller:
  gain_sign: physical
estimator:
  sample_time_s: 0.001
  initial_model: {policy: worst_case}
maneuvers:
  step:
    type: step_steer
    ramp_time_s: 0.3
  elk:
    type: elk
design:
  maneuvers: [step]
  speeds_mps: [34.4]
"""

F = "specs/x.yaml"


def edit(old: str, new: str) -> str:
    assert BASE.count(old) == 1, old
    return BASE.replace(old, new)


def errors(text: str) -> list[str]:
    with pytest.raises(SpecError) as info:
        load_spec_text(text, F)
    assert info.value.exit_code == 2
    return [p.format() for p in info.value.problems]


def test_base_is_valid():
    loaded = load_spec_text(BASE, F)
    assert loaded.spec.name == "testcar"
    assert loaded.lines["vehicle.mass_kg"] == 4
    assert loaded.lines["uncertainty.cg_height_m.step"] == 14
    assert loaded.lines["design.maneuvers[0]"] == 32
    assert loaded.lines["maneuvers.step.type"] == 27


CASES = [
    # ---- numbers
    ("negative mass", "  mass_kg: 1300", "  mass_kg: -1300",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be > 0, got -1300"]),
    ("above the upper bound", "  mass_kg: 1300", "  mass_kg: 200000",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be <= 100000, got 200000"]),
    ("string number", "  mass_kg: 1300", "  mass_kg: '1300'",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be a number, got '1300' (a string)"]),
    ("text", "  mass_kg: 1300", "  mass_kg: abc",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be a number, got 'abc' (a string)"]),
    ("bool number", "  mass_kg: 1300", "  mass_kg: true",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be a number, got true (a boolean)"]),
    ("empty value", "  mass_kg: 1300", "  mass_kg:",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be a number, got null (an empty value)"]),
    ("inf", "  track_width_m: 1.5", "  track_width_m: .inf",
     ["error: specs/x.yaml:9: vehicle.track_width_m: must be finite, got inf"]),
    ("nan", "  mass_kg: 1300", "  mass_kg: .nan",
     ["error: specs/x.yaml:4: vehicle.mass_kg: must be finite, got nan"]),
    ("nan in a grid list", "[5000]", "[.nan]",
     ["error: specs/x.yaml:16: uncertainty.roll_damping_nms_per_rad[0]: must be finite, got nan"]),
    ("string in a grid list", "[36000]", "[36000, x]",
     ["error: specs/x.yaml:15: uncertainty.roll_stiffness_nm_per_rad[1]: must be a number, got 'x' (a string)"]),
    ("bool integer choice", "  sample_time_s: 0.001", "  sample_time_s: 0.001\n  error_norm_power: true",
     ["error: specs/x.yaml:24: estimator.error_norm_power: must be an integer, got true (a boolean)"]),
    ("float integer choice", "  sample_time_s: 0.001", "  sample_time_s: 0.001\n  error_norm_power: 2.0",
     ["error: specs/x.yaml:24: estimator.error_norm_power: must be an integer, got 2.0 (a number)"]),
    ("bad integer choice", "  sample_time_s: 0.001", "  sample_time_s: 0.001\n  error_norm_power: 3",
     ["error: specs/x.yaml:24: estimator.error_norm_power: must be one of 1, 2, got 3"]),
    ("negative index", "{policy: worst_case}", "{policy: index, index: -1}",
     ["error: specs/x.yaml:24: estimator.initial_model.index: must be >= 0, got -1"]),
    # ---- keys
    ("unknown key with suggestion", "  mass_kg: 1300", "  mass_kg: 1300\n  mas_kg: 1300",
     ["error: specs/x.yaml:5: vehicle.mas_kg: unknown key 'mas_kg' (did you mean 'mass_kg'?)"]),
    ("unknown top-level key", "limits:", "limts:",
     ["error: specs/x.yaml: limits: required key missing",
      "error: specs/x.yaml:17: limts: unknown key 'limts' (did you mean 'limits'?)"]),
    ("unknown key in a range", "step: 0.05}", "stp: 0.05}",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m.step: required key missing",
      "error: specs/x.yaml:14: uncertainty.cg_height_m.stp: unknown key 'stp' (did you mean 'step'?)"]),
    ("unknown key in a maneuver", "    ramp_time_s: 0.3", "    ramp_tme_s: 0.3",
     ["error: specs/x.yaml:28: maneuvers.step.ramp_tme_s: unknown key 'ramp_tme_s' (did you mean 'ramp_time_s'?)"]),
    ("unknown key, nothing close", "    ramp_time_s: 0.3", "    zzz: 0.3",
     ["error: specs/x.yaml:28: maneuvers.step.zzz: unknown key 'zzz' "
      "(allowed here: 'start_time_s', 'type', 'ramp_time_s')"]),
    ("unknown key in a nested model", "{policy: worst_case}", "{polcy: worst_case}",
     ["error: specs/x.yaml:24: estimator.initial_model.polcy: unknown key 'polcy' (did you mean 'policy'?)"]),
    ("missing required key", "  steering_ratio: 18\n", "",
     ["error: specs/x.yaml:3: vehicle.steering_ratio: required key missing"]),
    ("missing maneuver type", "    type: elk\n", "    hold_time_s: 1\n",
     ["error: specs/x.yaml:29: maneuvers.elk.type: required key missing (one of 'step_steer', 'sine', 'elk', "
      "'double_lane_change', 'fishhook', 'sine_with_dwell', 'j_turn', 'recorded')"]),
    # ---- choices and shapes
    ("bad literal", "  gain_sign: physical", "  gain_sign: pos",
     ["error: specs/x.yaml:21: controller.gain_sign: must be one of 'physical', 'paper', got 'pos'"]),
    ("bad literal with suggestion", "  gain_sign: physical", "  gain_sign: papr",
     ["error: specs/x.yaml:21: controller.gain_sign: must be one of 'physical', 'paper', got 'papr' "
      "(did you mean 'paper'?)"]),
    ("bad maneuver type", "    type: elk", "    type: elkk",
     ["error: specs/x.yaml:30: maneuvers.elk.type: must be one of 'step_steer', 'sine', 'elk', "
      "'double_lane_change', 'fishhook', 'sine_with_dwell', 'j_turn', 'recorded', got 'elkk' (did you mean 'elk'?)"]),
    ("maneuver parameter out of range", "  elk:\n    type: elk", "  elk:\n    type: elk\n    hold_time_s: -1",
     ["error: specs/x.yaml:31: maneuvers.elk.hold_time_s: must be >= 0, got -1"]),
    ("schema version", "schema_version: 1", "schema_version: 2",
     ["error: specs/x.yaml:1: schema_version: unsupported schema version 2; this rolldesign reads schema_version 1"]),
    ("schema version as bool", "schema_version: 1", "schema_version: true",
     ["error: specs/x.yaml:1: schema_version: must be an integer, got true (a boolean)"]),
    ("axis as a scalar", "[36000]", "36000",
     ["error: specs/x.yaml:15: uncertainty.roll_stiffness_nm_per_rad: must be a list of values or a "
      "{from, to, step} range, got 36000 (an integer)"]),
    ("section as a scalar", "controller:\n  gain_sign: physical", "controller: 3",
     ["error: specs/x.yaml:20: controller: must be a mapping, got 3 (an integer)"]),
    ("empty design list", "  maneuvers: [step]", "  maneuvers: []",
     ["error: specs/x.yaml:32: design.maneuvers: must have at least 1 item, got 0"]),
    ("scalar for a list", "  speeds_mps: [34.4]", "  speeds_mps: 30",
     ["error: specs/x.yaml:33: design.speeds_mps: must be a list, got 30 (an integer)"]),
    # pydantic also says "at least 1 item after validation, not 0" here: only the item error is real.
    ("bad item, no length echo", "  speeds_mps: [34.4]", "  speeds_mps: [-1]",
     ["error: specs/x.yaml:33: design.speeds_mps[0]: must be > 0, got -1"]),
    ("name too long", "name: testcar", "name: " + "a" * 37,
     ["error: specs/x.yaml:2: name: must have at most 36 characters, got 37"]),
    ("name not a string", "name: testcar", "name: 12",
     ["error: specs/x.yaml:2: name: must be a string, got 12 (an integer)"]),
    # ---- names (checks.py)
    ("name not an identifier", "name: testcar", "name: 2fast",
     ["error: specs/x.yaml:2: name: must be a C identifier (letters, digits and '_', not starting with a digit), "
      "got '2fast': it prefixes every identifier in the generated header"]),
    ("name with a dash", "name: testcar", "name: test-car",
     ["error: specs/x.yaml:2: name: must be a C identifier (letters, digits and '_', not starting with a digit), "
      "got 'test-car': it prefixes every identifier in the generated header"]),
    ("C keyword", "name: testcar", "name: int",
     ["error: specs/x.yaml:2: name: 'int' is a C or C++ keyword; choose another name "
      "(it prefixes every generated identifier)"]),
    ("C++ keyword", "name: testcar", "name: class",
     ["error: specs/x.yaml:2: name: 'class' is a C or C++ keyword; choose another name "
      "(it prefixes every generated identifier)"]),
    ("reserved underscore", "name: testcar", "name: _Car",
     ["error: specs/x.yaml:2: name: '_Car' is reserved: C reserves identifiers starting with '__' or '_' "
      "and an uppercase letter"]),
    ("reserved double underscore", "name: testcar", "name: __car",
     ["error: specs/x.yaml:2: name: '__car' is reserved: C reserves identifiers starting with '__' or '_' "
      "and an uppercase letter"]),
    ("trailing underscore", "name: testcar", "name: car_",
     ["error: specs/x.yaml:2: name: 'car_' would make identifiers containing '__', which C++ reserves; "
      "use single underscores and no trailing '_'"]),
    ("reserved macro prefix", "name: testcar", "name: lc",
     ["error: specs/x.yaml:2: name: 'lc' makes macros like LC_N_MODELS, and <locale.h> reserves macros "
      "starting with LC_; choose another name (e.g. 'v_lc')"]),
    ("reserved locale prefix", "name: testcar", "name: lc_car",
     ["error: specs/x.yaml:2: name: 'lc_car' makes macros like LC_CAR_N_MODELS, and <locale.h> reserves macros "
      "starting with LC_; choose another name (e.g. 'v_lc_car')"]),
    # ---- grid (checks.py)
    ("non-increasing grid", "[36000]", "[37000, 36000]",
     ["error: specs/x.yaml:15: uncertainty.roll_stiffness_nm_per_rad[1]: values must be strictly increasing, "
      "got 36000 after 37000"]),
    ("duplicate grid value", "[5000]", "[5000, 6000, 5000]",
     ["error: specs/x.yaml:16: uncertainty.roll_damping_nms_per_rad[2]: duplicate value 5000 (also at [0]); "
      "grid values must be unique"]),
    ("empty axis", "[5000]", "[]",
     ["error: specs/x.yaml:16: uncertainty.roll_damping_nms_per_rad: must not be empty: list at least one value"]),
    ("inexact range", "step: 0.05}", "step: 0.06}",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m.step: (to - from) / step = (0.85 - 0.5) / 0.06 = "
      "5.83333333333 is not an integer: the range would stop at 0.8, not at to = 0.85; adjust to or step"]),
    ("backwards range", "{from: 0.50, to: 0.85, step: 0.05}", "{from: 0.85, to: 0.5, step: 0.05}",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m.to: must be >= from = 0.85, got 0.5"]),
    ("zero step", "step: 0.05}", "step: 0}",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m.step: must be > 0, got 0"]),
    ("CG height too high", "{from: 0.50, to: 0.85, step: 0.05}", "[0.5, 6]",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m[1]: must be < 5 m (no road vehicle has its CG that high), "
      "got 6"]),
    ("CG height not positive", "{from: 0.50, to: 0.85, step: 0.05}", "[0, 0.5]",
     ["error: specs/x.yaml:14: uncertainty.cg_height_m[0]: must be > 0 m (the CG height above the ground-level "
      "roll axis), got 0"]),
    ("negative damping", "[5000]", "[-1]",
     ["error: specs/x.yaml:16: uncertainty.roll_damping_nms_per_rad[0]: must be >= 0, got -1"]),
    ("axis cap", "[5000]", "{from: 0, to: 1001, step: 1}",
     ["error: specs/x.yaml:16: uncertainty.roll_damping_nms_per_rad: has 1002 values, more than the cap of 1000 "
      "per axis; use a coarser grid"]),
    ("bank cap", "[36000]", "{from: 36000, to: 100000, step: 100}",
     ["error: specs/x.yaml:13: uncertainty: the estimator bank would have 8 x 641 x 1 = 5128 models "
      "(CG height x roll stiffness x roll damping), more than the cap of 4096; use a coarser grid"]),
    # ---- estimator (checks.py)
    ("index policy without index", "{policy: worst_case}", "{policy: index}",
     ["error: specs/x.yaml:24: estimator.initial_model.index: required key missing: policy 'index' needs the "
      "index of the initial grid point"]),
    ("index beyond the bank", "{policy: worst_case}", "{policy: index, index: 8}",
     ["error: specs/x.yaml:24: estimator.initial_model.index: must be < the bank size 8 (indices 0..7), got 8"]),
    ("index without index policy", "{policy: worst_case}", "{index: 3}",
     ["error: specs/x.yaml:24: estimator.initial_model.index: only allowed with policy 'index' (policy is "
      "'worst_case'); remove it or set policy: index"]),
    # ---- design (checks.py)
    ("unknown maneuver name", "  maneuvers: [step]", "  maneuvers: [step, stpe]",
     ["error: specs/x.yaml:32: design.maneuvers[1]: unknown maneuver 'stpe' (did you mean 'step'?); "
      "defined maneuvers: 'step', 'elk'"]),
    ("speed above limit", "  speeds_mps: [34.4]", "  speeds_mps: [30,\n    40]",
     ["error: specs/x.yaml:34: design.speeds_mps[1]: must be <= limits.max_speed_mps = 34.4 m/s (123.8 km/h), "
      "got 40 m/s (144 km/h)"]),
    ("sliding-mode speed above limit", "design:", "sliding_mode:\n  speeds_mps: [50]\ndesign:",
     ["error: specs/x.yaml:32: sliding_mode.speeds_mps[0]: must be <= limits.max_speed_mps = 34.4 m/s (123.8 km/h), "
      "got 50 m/s (180 km/h)"]),
]


@pytest.mark.parametrize("old,new,expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_invalid_spec_message(old, new, expected):
    assert errors(edit(old, new)) == expected


def test_roll_unstable_points_are_named():
    # m g h = 1300 * 9.81 * h exceeds 9000 for h >= 0.75: three of the eight heights, one message
    # (issue 14: the same cause is not repeated per grid point).
    got = errors(edit("[36000]", "[9000]"))
    assert got == [
        "error: specs/x.yaml:15: uncertainty.roll_stiffness_nm_per_rad[0]: at grid point h=0.75 k=9000 (every c) "
        "and at h=0.8, 0.85: k=9000 <= m g h = 1300*9.81*h = 9564.75 .. 10840 N m/rad: the model is statically "
        "roll-unstable at these 3 CG heights; raise the roll stiffness or lower the CG height"
    ]


def test_many_unstable_points_are_summarised():
    got = errors(edit("[36000]", "[100, 200, 300]"))  # 8 heights x 3 stiffnesses, all unstable
    # One message per roll stiffness (every height of the grid), with the unit that would fit.
    assert len(got) == 3
    assert all("statically roll-unstable at these 8 CG heights" in g for g in got)
    assert got[0].endswith("if k is in kN m/rad, write 100000")


def test_huge_range_rejected_fast_without_expanding():
    text = edit("[36000]", "{from: 36000, to: 1000000036000, step: 1}")
    import tracemalloc

    tracemalloc.start()
    try:
        got = errors(text)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # Memory, not time, bounds the work: 10^12 values expanded would need terabytes.
    assert peak < 32 * 2**20
    assert got == ["error: specs/x.yaml:15: uncertainty.roll_stiffness_nm_per_rad: has 1000000000001 values, "
                   "more than the cap of 1000 per axis; use a coarser grid"]


def test_tiny_step_rejected():
    got = errors(edit("step: 0.05}", "step: 1.0e-300}"))
    assert got == ["error: specs/x.yaml:14: uncertainty.cg_height_m: has about 3.5e+299 values, more than the cap "
                   "of 1000 per axis; use a larger step"]


def test_all_schema_problems_at_once():
    text = edit("  mass_kg: 1300", "  mass_kg: -1")
    text = text.replace("  gain_sign: physical", "  gain_sign: pos")
    text = text.replace("  sample_time_s: 0.001", "  sample_time: 0.001")
    assert errors(text) == [
        "error: specs/x.yaml:4: vehicle.mass_kg: must be > 0, got -1",
        "error: specs/x.yaml:21: controller.gain_sign: must be one of 'physical', 'paper', got 'pos'",
        "error: specs/x.yaml:22: estimator.sample_time_s: required key missing",
        "error: specs/x.yaml:23: estimator.sample_time: unknown key 'sample_time' (did you mean 'sample_time_s'?)",
    ]


def test_all_physical_problems_at_once():
    text = edit("name: testcar", "name: int")
    text = text.replace("[5000]", "[5000, 5000]")
    text = text.replace("  maneuvers: [step]", "  maneuvers: [stp]")
    got = errors(text)
    assert len(got) == 3
    assert [g.split(": ")[2] for g in got] == ["name", "uncertainty.roll_damping_nms_per_rad[1]", "design.maneuvers[0]"]


def test_exponent_floats_are_numbers():
    # YAML 1.1 reads 1e-3 as text; the loader resolves YAML 1.2 exponent floats as numbers.
    loaded = load_spec_text(edit("  sample_time_s: 0.001", "  sample_time_s: 1e-3"), F)
    assert loaded.spec.estimator.sample_time_s == 0.001


def test_no_design_section_is_valid():
    text = BASE[: BASE.index("design:")]
    assert load_spec_text(text, F).spec.design is None


def test_unknown_maneuver_without_maneuvers():
    text = BASE[: BASE.index("maneuvers:\n  step:")] + "design:\n  maneuvers: [step]\n  speeds_mps: [30]\n"
    assert errors(text) == ["error: specs/x.yaml:26: design.maneuvers[0]: unknown maneuver 'step'; no maneuvers "
                            "are defined (add a `maneuvers:` section)"]

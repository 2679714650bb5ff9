"""Unit mistakes (issue 14, item 4): plausibility warnings with a unit hint (exit 0), one message
per roll stiffness where k <= m g h fails at several CG heights, km/h beside m/s where a speed is
out of range, and a design that fails on an implausible mass names the mass first."""

from __future__ import annotations

import re

import pytest

from rolldesign.spec import checks
from rolldesign.spec.loader import init_spec_text, load_spec, load_spec_text

from .helpers import ROOT, cli, load_errors, sed


def flat(text: str) -> str:
    """Wrapped warnings as one line each (continuation lines are indented by two spaces)."""
    return re.sub(r"\n  ", " ", text)


# --------------------------------------------------------------------------- nothing to warn about
@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "specs").glob("*.yaml")))
def test_bundled_specs_have_no_warnings(name):
    assert load_spec(ROOT / "specs" / name).warnings == ()


def test_the_init_template_has_no_warnings():
    assert load_spec_text(init_spec_text(), "init.yaml").warnings == ()


def test_a_scale_model_is_not_warned_of(tmp_path):
    # The MMST car at 1:10: lengths / 10, mass / 1000, inertias / 1e5, k / 1e4 (m g h), c / 10^4.5
    # (the damping ratio is scale-free), axle cornering stiffness / 1000 (it scales with the load).
    text = (ROOT / "specs" / "mmst_table2.yaml").read_text()
    scaled = {"mass_kg": ("1300", "1.3"), "roll_inertia_kgm2": ("400", "0.004"), "yaw_inertia_kgm2": ("1200", "0.012"),
              "cg_to_front_axle_m": ("1.2", "0.12"), "cg_to_rear_axle_m": ("1.3", "0.13"),
              "track_width_m": ("1.5", "0.15"), "cornering_stiffness_front_n_per_rad": ("60000", "60"),
              "cornering_stiffness_rear_n_per_rad": ("90000", "90"), "roll_stiffness_nm_per_rad": ("[36000]", "[3.6]"),
              "roll_damping_nms_per_rad": ("[5000]", "[0.158]"),
              "cg_height_m": ("{from: 0.50, to: 0.85, step: 0.05}", "{from: 0.050, to: 0.085, step: 0.005}")}
    for key, (old, new) in scaled.items():
        assert text.count(f"{key}: {old}") == 1, key
        text = text.replace(f"{key}: {old}", f"{key}: {new}")
    ls = load_spec_text(text, "model.yaml")
    assert ls.warnings == ()


# --------------------------------------------------------------------------- the mass
def test_a_mass_in_tonnes_warns_with_the_fix_and_validates(tmp_path):
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", "mass_kg: 2.2")
    (w,) = load_spec(p).warnings  # the inertia and stiffness checks, judged against the mass, are skipped
    assert (w.file, w.path, w.line) == (str(p), "vehicle.mass_kg", 9)
    r = cli("validate", p)
    assert r.exit_code == 0 and f"ok: {p}" in r.stdout
    err = flat(r.stderr)
    assert err.startswith(f"warning: {p}:9: vehicle.mass_kg: a vehicle of 2.2 kg? ")
    assert "0.587 kg per m^2 of footprint" in err and "if this is tonnes, write 2200" in err
    assert err.count("warning:") == 1 and "error" not in err
    assert max(len(line) for line in r.stderr.splitlines()) <= 100
    q = cli("-q", "validate", p)  # --quiet keeps the warnings
    assert q.stdout == "" and "vehicle.mass_kg" in q.stderr


def test_a_design_failing_on_an_implausible_mass_names_the_mass_first(tmp_path):
    # 2.2 kg with k = 36000 N m/rad: the roll mode is so fast that RK4 at 1 ms is unstable; the
    # [gains] message alone speaks of the time step.
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", "mass_kg: 2.2")
    out = tmp_path / "gen"
    r = cli("synth", p, "--out", out)
    assert r.exit_code in (2, 3), r.output
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert errors[0] == (f"error: {p}:9: vehicle.mass_kg: implausible (the warning above), most likely the cause "
                         "of the design's failure below")
    assert len(errors) >= 2  # the design's own message follows
    assert "a vehicle of 2.2 kg?" in flat(r.stderr).split("error:")[0]  # the warning came first
    assert not out.exists()


# --------------------------------------------------------------------------- inertias, stiffnesses
@pytest.mark.parametrize("old, new, path, wants", [
    ("roll_inertia_kgm2: 400", "roll_inertia_kgm2: 0.4", "vehicle.roll_inertia_kgm2",
     ["roll radius of gyration sqrt(J / m) = 0.0175 m", "if this is t m^2, write 400"]),
    ("yaw_inertia_kgm2: 1200", "yaw_inertia_kgm2: 1.2", "vehicle.yaw_inertia_kgm2",
     ["yaw radius of gyration", "if this is t m^2, write 1200"]),
    ("yaw_inertia_kgm2: 1200", "yaw_inertia_kgm2: 1200000", "vehicle.yaw_inertia_kgm2",
     ["yaw radius of gyration sqrt(J / m) = 30.4 m", "if this is g m^2, write 1200"]),
    ("cornering_stiffness_front_n_per_rad: 60000", "cornering_stiffness_front_n_per_rad: 60",
     "vehicle.cornering_stiffness_front_n_per_rad",
     ["of the front axle's static load", "if this is kN/rad, write 60000"]),
    ("roll_stiffness_nm_per_rad: [36000]", "roll_stiffness_nm_per_rad: [36000000]",
     "uncertainty.roll_stiffness_nm_per_rad[0]", ["3321 x m g h at the highest CG height", "deg/g",
                                                  "if this is N mm/rad, write 36000"]),
    ("roll_damping_nms_per_rad: [5000]", "roll_damping_nms_per_rad: [5]", "uncertainty.roll_damping_nms_per_rad[0]",
     ["roll damping ratio", "if this is kN m s/rad, write 5000"]),
    ("max_speed_mps: 34.4", "max_speed_mps: 90", "limits.max_speed_mps",
     ["90 m/s is 324 km/h", "if it is in km/h, write 25"]),
])
def test_implausible_values_warn_with_a_unit_hint(tmp_path, old, new, path, wants):
    p = sed(tmp_path, "mmst_table2", old, new)
    (w,) = load_spec(p).warnings
    assert w.path == path and w.file == str(p) and w.line is not None
    for want in wants:
        assert want in w.message, (want, w.message)
    r = cli("validate", p)
    assert r.exit_code == 0
    assert flat(r.stderr).startswith(f"warning: {p}:{w.line}: {path}: ")


def test_undamped_is_not_warned_of(tmp_path):
    assert load_spec(sed(tmp_path, "mmst_table2", "roll_damping_nms_per_rad: [5000]",
                         "roll_damping_nms_per_rad: [0, 5000]")).warnings == ()


# --------------------------------------------------------------------------- collapsed errors
def test_a_roll_stiffness_in_kn_is_one_error_naming_every_height(tmp_path):
    p = sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]", "roll_stiffness_nm_per_rad: [90]")
    assert load_errors(p) == [
        f"error: {p}:21: uncertainty.roll_stiffness_nm_per_rad[0]: at grid point h=0.5 k=90 (every c) and every "
        "other CG height of the grid (7, up to h=0.85): k=90 <= m g h = 1300*9.81*h = 6376.5 .. 10840 N m/rad: the "
        "model is statically roll-unstable at these 8 CG heights; raise the roll stiffness or lower the CG height; "
        "if k is in kN m/rad, write 90000"]
    r = cli("validate", p)
    assert r.exit_code == 2 and r.stderr.count("error:") == 1


def test_a_stiffness_in_n_m_per_deg_gets_that_hint(tmp_path):
    # 36000 N m/rad is 628.3 N m/deg
    (msg,) = load_errors(sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]",
                             "roll_stiffness_nm_per_rad: [628.3]"))
    assert msg.endswith("if k is in N m/deg, write 36000")


def test_a_stiffness_too_soft_at_some_heights_is_one_error_without_a_unit_hint(tmp_path):
    (msg,) = load_errors(sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]",
                             "roll_stiffness_nm_per_rad: [9000]"))
    assert msg.endswith("uncertainty.roll_stiffness_nm_per_rad[0]: at grid point h=0.75 k=9000 (every c) and at "
                        "h=0.8, 0.85: k=9000 <= m g h = 1300*9.81*h = 9564.75 .. 10840 N m/rad: the model is "
                        "statically roll-unstable at these 3 CG heights; raise the roll stiffness or lower the "
                        "CG height")


def test_one_unstable_point_keeps_the_single_point_message(tmp_path):
    (msg,) = load_errors(sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]",
                             "roll_stiffness_nm_per_rad: [10500]"))
    assert msg.endswith("at grid point h=0.85 k=10500 (every c): k=10500 <= m g h = 1300*9.81*0.85 = 10840 N m/rad: "
                        "the model is statically roll-unstable at this point; raise the roll stiffness or lower the "
                        "CG height")


def test_many_unstable_stiffnesses_are_capped_with_a_count(tmp_path):
    ks = ", ".join(str(100 * (i + 1)) for i in range(12))  # 12 stiffnesses, each unstable at all 8 heights
    got = load_errors(sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]",
                          f"roll_stiffness_nm_per_rad: [{ks}]"))
    assert len(got) == 11
    assert got[0].endswith("uncertainty: ... and 2 more roll stiffnesses statically roll-unstable at some CG "
                           "height (16 more (h, k) pairs, k <= m g h)")
    assert all("at these 8 CG heights" in g for g in got[1:])


def test_barely_stable_heights_are_one_error(tmp_path):
    # k = 10850: k - m g h = 22.7 N m/rad at h = 0.849 and 9.95 at 0.85, both below c / 100 s = 50.
    p = sed(tmp_path, "mmst_table2", "cg_height_m: {from: 0.50, to: 0.85, step: 0.05}",
            "cg_height_m: [0.5, 0.849, 0.85]")
    text = p.read_text().replace("roll_stiffness_nm_per_rad: [36000]", "roll_stiffness_nm_per_rad: [10850]")
    p.write_text(text)
    (msg,) = load_errors(p)
    assert ("at grid point h=0.849 k=10850 c=5000 and at h=0.85: k - m g h = 22.7 .. 9.95 N m/rad (m g h = "
            "10827.297 .. 10840.05): the roll mode's time constant would be c / (k - m g h) = 220 .. 503 s") in msg
    assert "more than 100 s; need a margin of at least c / 100 s = 50 N m/rad (k >= 10890.05)" in msg


# --------------------------------------------------------------------------- speeds in km/h
def test_a_max_speed_in_kmh_is_refused_with_kmh_beside_mps(tmp_path):
    p = sed(tmp_path, "mmst_table2", "max_speed_mps: 34.4", "max_speed_mps: 124")
    (msg,) = load_errors(p)
    assert msg.endswith("limits.max_speed_mps: must be <= 100 m/s (360 km/h), got 124 m/s (446.4 km/h); if it is "
                        "in km/h, write 34.4")


def test_a_design_speed_above_the_limit_shows_kmh(tmp_path):
    p = sed(tmp_path, "mmst_table2", "speeds_mps: [34.4]", "speeds_mps: [124]")
    (msg,) = load_errors(p)
    assert msg.endswith("design.speeds_mps[0]: must be <= limits.max_speed_mps = 34.4 m/s (123.8 km/h), got 124 m/s "
                        "(446.4 km/h); if it is in km/h, write 34.4")


def test_kmh_and_the_speed_hint():
    assert checks.kmh(34.4) == "123.8" and checks.kmh(40.0) == "144"
    assert checks.speed_hint(124.0, 34.4) == "; if it is in km/h, write 34.4"
    assert checks.speed_hint(200.0, 34.4) == ""  # 55.6 m/s is still above the limit
    assert checks.speed_hint(40.0, 34.4, v_min_mps=17.2) == ""  # just above the envelope, not km/h

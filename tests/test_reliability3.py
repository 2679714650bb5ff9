"""Reliability, second round (issue 16), case 14: the small ones.

(a) ``from_`` is not a spec key; (b) YAML 1.1's hex, octal, binary, ``_`` and base-60 numbers are
refused with the decimal to write; (c) messages quote at most 40 characters of a value; (d) an
unreadable spec gives the loader's message, not the command-line parser's usage error; (e) a
non-UTF-8 spec file name is refused; (f) repeated poles in the sliding-mode placement name their
cause. Every refusal is exit 2 (3 for the placement) with one message, no traceback, nothing written.
"""

from __future__ import annotations

import errno
import os
import pathlib
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.design import slidingmode as sm
from rolldesign.errors import DesignError, SpecError, clip
from rolldesign.spec.loader import load_spec, load_spec_text
from rolldesign.spec.schema import AxisRange

from .helpers import ROOT, cli, load_errors, sed, spec_text

runner = CliRunner()
LINUX = sys.platform.startswith("linux")
RULE = "a spec takes plain decimal numbers and scientific notation (1300, 0.85, 1.5e-3)"




def text_errors(text: str, name: str = "x.yaml") -> list[str]:
    with pytest.raises(SpecError) as ei:
        load_spec_text(text, name)
    return [q.format() for q in ei.value.problems]


def reduced(tmp_path: Path, name: str = "small.yaml") -> Path:
    """A spec that validates and synthesizes in well under a second (no gains, no sliding mode)."""
    p = tmp_path / name
    p.write_text(spec_text("mmst_table2", no_design=True, no_sliding=True))
    return p


def assert_refused_by_synth(tmp_path: Path, p: Path, expected: str) -> None:
    out = tmp_path / "out"
    r = cli("synth", p, "--out", out)
    assert r.exit_code == 2 and r.output == expected + "\n", r.output
    assert not out.exists()


# --------------------------------------------------------------------------- (a) from_
def test_14a_from_underscore_is_an_unknown_key_naming_from(tmp_path):
    p = sed(tmp_path, "mmst_table2", "cg_height_m: {from: 0.50,", "cg_height_m: {from_: 0.50,")
    expected = (f"error: {p}:20: uncertainty.cg_height_m.from_: unknown key 'from_': write 'from' ('from_' is "
                "this key's name inside rolldesign's Python code, not a spec key)")
    assert load_errors(p) == [expected]
    assert_refused_by_synth(tmp_path, p, expected)


def test_14a_from_underscore_beside_from_is_refused_once(tmp_path):
    p = sed(tmp_path, "mmst_table2", "cg_height_m: {from: 0.50,", "cg_height_m: {from: 0.50, from_: 0.50,")
    errs = load_errors(p)
    assert len(errs) == 1 and errs[0].startswith(f"error: {p}:20: uncertainty.cg_height_m.from_: unknown key 'from_'")


def test_14a_the_python_field_keeps_its_name_and_from_still_reads(tmp_path):
    assert AxisRange(from_=0.5, to=0.85, step=0.05).from_ == 0.5  # code may still say from_=
    ls = load_spec(ROOT / "specs" / "mmst_table2.yaml")
    assert ls.spec.uncertainty.cg_height_m.from_ == 0.5


# --------------------------------------------------------------------------- (b) number forms
@pytest.mark.parametrize("written, message", [
    ("0x514", f"0x514 is a hexadecimal number (1300); {RULE}: write 1300"),
    ("0b10100010100", f"0b10100010100 is a binary number (1300); {RULE}: write 1300"),
    ("1_300", f"1_300 has '_' digit separators, which YAML 1.1 drops and YAML 1.2 reads as text; {RULE}: write 1300"),
    ("1_300.5", f"1_300.5 has '_' digit separators, which YAML 1.1 drops and YAML 1.2 reads as text; {RULE}: "
                "write 1300.5"),
    ("21:40", f"21:40 is a base-60 (sexagesimal) number like a time of day: YAML 1.1 reads it as 1300, YAML 1.2 as "
              f"text; {RULE}: write 1300 if that is what you meant (a time or a ratio must be converted to the "
              "key's unit)"),
    ("21:40.5", f"21:40.5 is a base-60 (sexagesimal) number like a time of day: YAML 1.1 reads it as 1300.5, YAML "
                f"1.2 as text; {RULE}: write 1300.5 if that is what you meant (a time or a ratio must be converted "
                "to the key's unit)"),
    ("02424", f"a leading zero makes YAML 1.1 read an integer as octal (02424 = 1300, while YAML 1.2 reads 2424); "
              f"{RULE}: write 2424 (or 1300 if octal was meant)"),
    ("!!int 0x514", f"0x514 is a hexadecimal number (1300); {RULE}: write 1300"),  # an explicit tag too
])
def test_14b_yaml_1_1_number_forms_are_refused_with_the_decimal_to_write(tmp_path, written, message):
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", f"mass_kg: {written}")
    expected = f"error: {p}:9: vehicle.mass_kg: {message}"
    assert load_errors(p) == [expected]
    assert_refused_by_synth(tmp_path, p, expected)


@pytest.mark.parametrize("written", ["1300", "+1300", "1300.0", "1300.", "1.3e3", "1.3E+3", "13e2", "1.3e+03",
                                     ".13e4", "13000e-1", "!!float 1300"])
def test_14b_plain_decimal_and_scientific_notation_are_read(tmp_path, written):
    ls = load_spec(sed(tmp_path, "mmst_table2", "mass_kg: 1300", f"mass_kg: {written}"))
    assert ls.spec.vehicle.mass_kg == 1300


def test_14b_the_rule_holds_in_lists_and_ranges_with_each_line(tmp_path):
    text = (ROOT / "specs" / "mmst_table2.yaml").read_text()
    text = text.replace("roll_stiffness_nm_per_rad: [36000]", "roll_stiffness_nm_per_rad: [36_000]")
    text = text.replace("{from: 0.50, to: 0.85, step: 0.05}", "{from: 0.50, to: 0x1, step: 0.05}")
    p = tmp_path / "x.yaml"
    p.write_text(text)
    assert load_errors(p) == [
        f"error: {p}:20: uncertainty.cg_height_m.to: 0x1 is a hexadecimal number (1); {RULE}: write 1",
        f"error: {p}:21: uncertainty.roll_stiffness_nm_per_rad[0]: 36_000 has '_' digit separators, which YAML 1.1 "
        f"drops and YAML 1.2 reads as text; {RULE}: write 36000"]


def test_14b_inf_and_nan_still_reach_the_schema_message(tmp_path):
    p = sed(tmp_path, "mmst_table2", "track_width_m: 1.5", "track_width_m: .inf")
    assert load_errors(p) == [f"error: {p}:14: vehicle.track_width_m: must be finite, got inf"]


def test_14b_the_bundled_and_the_init_specs_use_only_accepted_forms():
    from rolldesign.spec.loader import init_spec_text

    for p in sorted((ROOT / "specs").glob("*.yaml")):
        load_spec(p)
    load_spec_text(init_spec_text(), "init.yaml")


# --------------------------------------------------------------------------- (c) message length
def test_14c_a_5000_digit_integer_is_quoted_in_40_digits(tmp_path):
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", "mass_kg: " + "9" * 5000)
    expected = (f"error: {p}:9: vehicle.mass_kg: must be at most 1.7976931348623157e+308 in magnitude (the largest "
                "double; rolldesign computes in doubles), got " + "9" * 40 + "... (5000 digits)")
    assert load_errors(p) == [expected]
    assert_refused_by_synth(tmp_path, p, expected)


def test_14c_an_integer_beyond_a_double_is_out_of_range_not_an_invalid_int(tmp_path):
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", "mass_kg: 1" + "0" * 400)
    assert load_errors(p) == [f"error: {p}:9: vehicle.mass_kg: must be at most 1.7976931348623157e+308 in magnitude "
                              "(the largest double; rolldesign computes in doubles), got 1" + "0" * 39 +
                              "... (401 digits)"]


def test_14c_long_strings_keys_and_integers_are_clipped_everywhere(tmp_path):
    base = (ROOT / "specs" / "mmst_table2.yaml").read_text()
    long = "a" * 3000
    # a string value (schema message)
    errs = text_errors(base.replace("gain_sign: physical", f"gain_sign: {long}"))
    assert errs == [f"error: x.yaml:29: controller.gain_sign: must be one of 'physical', 'paper', got "
                    f"'{'a' * 40}'... (3000 characters)"]
    # an unknown key (YAML allows 1024 characters for a plain key): clipped in the message and the key path
    errs = text_errors(base.replace("  mass_kg: 1300\n", f"  mass_kg: 1300\n  {'k' * 1000}: 1\n"))
    assert errs == ["error: x.yaml:10: vehicle." + "k" * 112 + "... (1008 characters): unknown key '" + "k" * 40 +
                    "'... (1000 characters) (allowed here: " + errs[0].split("(allowed here: ", 1)[1]], errs
    assert len(errs[0]) < 700
    # a big integer quoted by the physical checks
    big = "1" + "0" * 300
    errs = text_errors(base.replace("initial_model: {policy: worst_case}", f"initial_model: {{policy: index, "
                                                                           f"index: {big}}}"))
    assert errs == [f"error: x.yaml:36: estimator.initial_model.index: must be < the bank size 8 (indices 0..7), "
                    f"got {big[:40]}... (301 digits)"]


def test_14c_clip_keeps_short_values_whole():
    assert clip("1300") == "1300" and clip("abc", quoted=True) == "'abc'"
    assert clip("x" * 40) == "x" * 40
    assert clip("-" + "1" * 50) == "-" + "1" * 39 + "... (50 digits)"


# --------------------------------------------------------------------------- (d) unreadable spec
COMMANDS = [
    ["validate"], ["synth", "--out", "OUT"], ["check", "--out", "OUT"], ["simulate", "-m", "step", "--out", "OUT"],
    ["verify", "--out", "OUT"], ["harden"], ["report", "--out", "OUT"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
def test_14d_an_unreadable_spec_gives_the_loaders_message_for_every_command(tmp_path, monkeypatch, command):
    p = sed(tmp_path, "mmst_table2", "mass_kg: 1300", "mass_kg: 1300")
    before = sorted(os.listdir(tmp_path))
    real_access, real_open = os.access, pathlib.Path.open

    def access(path, mode, *a, **k):  # what a chmod 000 file answers for a user (not for root)
        return False if os.fspath(path) == str(p) else real_access(path, mode, *a, **k)

    def open_(self, *a, **k):
        if str(self) == str(p):
            raise PermissionError(errno.EACCES, "Permission denied", str(p))
        return real_open(self, *a, **k)

    monkeypatch.setattr(os, "access", access)
    monkeypatch.setattr(pathlib.Path, "open", open_)
    out = tmp_path / "out"
    args = [str(out) if a == "OUT" else a for a in command]
    r = cli(args[0], p, *args[1:])
    assert r.exit_code == 2 and r.output == f"error: {p}: cannot read the file: permission denied\n", r.output
    assert sorted(os.listdir(tmp_path)) == before  # nothing written (no out/, no hardened spec)


@pytest.mark.skipif(not LINUX, reason="POSIX permissions")
def test_14d_a_chmod_000_spec_through_the_real_command_line(tmp_path):
    p = reduced(tmp_path, "x.yaml")
    p.chmod(0)
    prefix: list[str] = []
    if os.access(p, os.R_OK):  # root reads anything, unless the capabilities that allow it are dropped
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: a chmod 000 file stays readable")
        prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    if subprocess.run([*prefix, "cat", str(p)], capture_output=True).returncode == 0:
        pytest.skip("the file stays readable here")
    try:
        r = subprocess.run([*prefix, sys.executable, "-c", "from rolldesign.cli import main; main()", "synth", str(p),
                            "--out", str(tmp_path / "out")], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    finally:
        p.chmod(0o644)
    assert r.returncode == 2 and r.stderr == f"error: {p}: cannot read the file: permission denied\n", r
    assert "Usage" not in r.stdout + r.stderr and not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- (e) non-UTF-8 file name
@pytest.mark.skipif(not LINUX, reason="byte file names")
def test_14e_a_non_utf8_file_name_is_refused(tmp_path):
    p = Path(os.fsdecode(os.fsencode(str(tmp_path)) + b"/\xff.yaml"))
    p.write_text(spec_text("mmst_table2", no_design=True, no_sliding=True))
    expected = (f"error: {tmp_path}/\\xff.yaml: the file name '\\xff.yaml' is not UTF-8 (invalid byte 0xff): the "
                "artifacts record it (the JSON's spec.file, the header's comment) and they are UTF-8 text; rename "
                "the file (e.g. letters, digits, '_', '-' and '.yaml')")
    assert load_errors(p) == [expected]
    for cmd in (["validate"], ["synth", "--out", tmp_path / "out"]):
        r = cli(cmd[0], p, *cmd[1:])
        assert r.exit_code == 2 and r.output == expected + "\n", r.output
        r.output.encode("utf-8")  # no lone surrogate in the message
    assert not (tmp_path / "out").exists()


def test_14e_a_source_name_with_a_lone_surrogate_is_refused_in_text_input():
    errs = text_errors(spec_text("mmst_table2", no_design=True, no_sliding=True), "\udcff.yaml")
    assert errs == ["error: \\xff.yaml: the file name '\\xff.yaml' is not UTF-8 (invalid byte 0xff): the artifacts "
                    "record it (the JSON's spec.file, the header's comment) and they are UTF-8 text; rename the file "
                    "(e.g. letters, digits, '_', '-' and '.yaml')"]


@pytest.mark.skipif(not LINUX, reason="byte file names")
def test_14e_a_non_utf8_directory_is_fine_and_not_recorded(tmp_path):
    d = Path(os.fsdecode(os.fsencode(str(tmp_path)) + b"/d\xff"))
    d.mkdir()
    p = reduced(d, "car.yaml")
    out = tmp_path / "out"
    r = cli("synth", p, "--out", out)
    assert r.exit_code == 0, r.output
    assert '"file": "car.yaml"' in (out / "mmst_table2" / "mmst_table2.json").read_text(encoding="utf-8")


# --------------------------------------------------------------------------- (f) repeated poles
def _bus_pair():
    from rolldesign.model.vehicle import VehicleParams, single_track, yaw_moment_input
    from rolldesign.spec.grid import grid_points

    spec = load_spec(ROOT / "specs" / "lmi_bus.yaml").spec
    veh = VehicleParams.from_spec(spec.vehicle)
    return single_track(veh, grid_points(spec)[0].params, 40.0).a, yaw_moment_input(veh)


def test_14f_repeated_poles_name_the_repetition_and_a_spread_that_places():
    a, b = _bus_pair()
    with pytest.raises(DesignError) as ei:
        sm.place_poles(a, b, (-16 + 0j,) * 4, where="grid point 0 (h=1), v = 40 m/s")
    msg = ei.value.format()
    assert ei.value.stage == "sliding_mode" and ei.value.exit_code == 3
    assert "missed pole -16+0j" in msg and "nearly uncontrollable" not in msg, msg
    assert ("the pole is requested 4 times, and with a single input A - B K then has one Jordan block for it" in msg
            and "Poles must be distinct for pole placement with one input: spread them in sliding_mode.poles, e.g. "
                "[[-16, 0], [-17, 0], [-18, 0], [-19, 0]]" in msg), msg
    suggested = re.search(r"e\.g\. (\[\[.*\]\])$", msg).group(1)
    poles = tuple(complex(re_, im) for re_, im in eval(suggested))  # noqa: S307 - our own message
    k = sm.place_poles(a, b, poles, where="test")
    got = np.sort_complex(np.linalg.eigvals(a - np.outer(b, k)))
    np.testing.assert_allclose(got, np.sort_complex(np.array(poles)), rtol=1e-8)


def test_14f_the_spread_keeps_conjugate_pairs_closed():
    assert sm._spread_poles((-16 + 2j, -16 - 2j, -16 + 2j, -16 - 2j)) == "[[-16, 2], [-16, -2], [-17, 2], [-17, -2]]"
    assert sm._spread_poles((-600 + 0j, -600 + 0j)) == "[[-600, 0], [-630, 0]]"


def test_14f_through_synth_exit_3_and_nothing_written(tmp_path):
    p = tmp_path / "bus.yaml"
    p.write_text(spec_text("lmi_bus", no_design=True, overrides={"sliding_mode": {"poles": [[-16, 0]] * 4}}))
    out = tmp_path / "out"
    r = cli("synth", p, "--out", out)
    assert r.exit_code == 3, r.output
    assert r.output.startswith(f"error: {p}: [sliding_mode] grid point ") and "requested 4 times" in r.output, r.output
    assert r.output.count("\n") == 1 and not out.exists()

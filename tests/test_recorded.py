"""The `recorded` maneuver: steering-wheel angle against time from a CSV or JSON file beside the
spec. Reading both formats, every validation failure (exit 2, the data file and its line named,
nothing written), the spec hash following the file's content, the design and `simulate` with a
record that reproduces a step steer."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import threading

import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from rolldesign.spec import recorded
from rolldesign.cli import app
from rolldesign.design.compose import design, spec_sha256
from rolldesign.errors import SpecError
from rolldesign.design.gains import design_scenarios
from rolldesign.spec.loader import load_spec
from rolldesign.sim.maneuvers import maneuver_end_time, steering_wheel_deg
from rolldesign.spec.schema import Recorded, StepSteer, recorded_csv_text

SPEC = """\
schema_version: 1
name: reccar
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
  cg_height_m: [0.5, 0.85]
  roll_stiffness_nm_per_rad: [36000]
  roll_damping_nms_per_rad: [5000]
limits:
  max_speed_mps: 34.4
  max_steering_wheel_angle_deg: 90
  max_steering_wheel_rate_degps: 1000
estimator:
  sample_time_s: 0.001
maneuvers:
  step:
    type: step_steer
    start_time_s: 0.0
    ramp_time_s: 0.3
  rec:
    type: recorded
    file: FILE
design:
  maneuvers: [DESIGN]
  speeds_mps: [34.4]
  duration_s: 3.0
"""
FILE_LINE = SPEC.splitlines().index("    file: FILE") + 1
HEADER = "t_s,steering_wheel_deg\n"
# The step steer above (0 -> 90 deg in 0.3 s from t = 0, then held), sampled every millisecond.
STEP_T = tuple(i / 1000 for i in range(301))
STEP_A = tuple(90.0 * i / 300 for i in range(301))

runner = CliRunner()


def write_spec(tmp_path, file="corpus/rec.csv", design_set="rec", text=SPEC):
    p = tmp_path / "car.yaml"
    p.write_text(text.replace("FILE", file).replace("DESIGN", design_set))
    return p


def write_data(tmp_path, content, name="corpus/rec.csv"):
    p = tmp_path / name
    p.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, newline="")
    return p


def csv_rows(rows) -> str:
    return HEADER + "".join(f"{t},{a}\n" for t, a in rows)


def errors_for(tmp_path, content, *, name="corpus/rec.csv", spec=None):
    """The formatted problems of loading a spec whose `rec` maneuver names ``name`` holding ``content``."""
    if content is not None:
        write_data(tmp_path, content, name)
    p = spec if spec is not None else write_spec(tmp_path, name)
    with pytest.raises(SpecError) as info:
        load_spec(p)
    assert info.value.exit_code == 2
    return [q.format() for q in info.value.problems]


# --------------------------------------------------------------------------- good files
def test_csv_is_read(tmp_path):
    write_data(tmp_path, csv_rows([(0, 0), (0.5, 0), (1.0, 30), (1.5, -30.5), (2.0, -30.5)]))
    spec = load_spec(write_spec(tmp_path)).spec
    m = spec.maneuvers["rec"]
    assert isinstance(m, Recorded)
    assert m.t_s == (0.0, 0.5, 1.0, 1.5, 2.0) and m.steering_wheel_deg == (0.0, 0.0, 30.0, -30.5, -30.5)
    assert m.full_scale_deg == 90.0 and m.file == "corpus/rec.csv"
    assert m.start_time_s == 0.5  # the last sample before the wheel leaves center
    assert maneuver_end_time(m, 90.0) == 1.5  # the trailing run of -30.5 starts there
    t = np.array([-1.0, 0.0, 0.25, 0.75, 1.25, 1.5, 7.0])
    # Linear between samples, 0 (the first angle) before the first, the last held after the last.
    assert steering_wheel_deg(m, t, 90.0).tolist() == [0.0, 0.0, 0.0, 15.0, -0.25, -30.5, -30.5]
    # Fraction f of the limit plays the record at f times its angles.
    assert steering_wheel_deg(m, t, 45.0).tolist() == [0.0, 0.0, 0.0, 7.5, -0.125, -15.25, -15.25]
    # The samples are not dumped (only their digest): the spec hash input stays small.
    assert set(m.model_dump()) == {"type", "samples_sha256"}


def test_json_is_read_and_equals_the_csv(tmp_path):
    write_data(tmp_path, json.dumps({"steering_wheel_deg": [0, 10, 20.5], "t_s": [0, 0.1, 0.2]}, indent=2),
               "corpus/rec.json")
    js = load_spec(write_spec(tmp_path, "corpus/rec.json")).spec
    assert js.maneuvers["rec"].t_s == (0.0, 0.1, 0.2) and js.maneuvers["rec"].steering_wheel_deg == (0.0, 10.0, 20.5)
    # The same samples spelled differently in CSV, with a BOM and CRLF line ends: the same spec.
    write_data(tmp_path, b"\xef\xbb\xbf" + b"t_s,steering_wheel_deg\r\n0.0,0\r\n0.10,1e1\r\n.2,+20.50\r\n")
    cs = load_spec(write_spec(tmp_path, "corpus/rec.csv")).spec
    assert cs.maneuvers["rec"].steering_wheel_deg == js.maneuvers["rec"].steering_wheel_deg
    assert spec_sha256(cs) == spec_sha256(js)


def test_canonical_text_round_trips_and_hashes_to_itself(tmp_path):
    # The contract with `verify --save-worst`: shortest round-trip floats read back exactly, and
    # a file in the canonical form hashes to its own SHA-256.
    t = tuple(np.arange(31) * (3.0 / 30))
    a = tuple(np.concatenate([[0.0], np.cumsum(np.full(30, 1.0 / 3.0))]))
    text = recorded_csv_text(t, a)
    p = write_data(tmp_path, text)
    m = load_spec(write_spec(tmp_path)).spec.maneuvers["rec"]
    assert m.t_s == tuple(float(x) for x in t) and m.steering_wheel_deg == tuple(float(x) for x in a)
    assert m.samples_sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert next(csv.reader(text.splitlines())) == ["t_s", "steering_wheel_deg"]


def test_spec_hash_follows_the_content_not_the_name(tmp_path):
    write_data(tmp_path, csv_rows([(0, 0), (1, 10)]))
    first = spec_sha256(load_spec(write_spec(tmp_path)).spec)
    write_data(tmp_path, csv_rows([(0, 0), (1, 10.5)]))
    changed = spec_sha256(load_spec(write_spec(tmp_path)).spec)
    assert changed != first
    write_data(tmp_path, csv_rows([(0, 0), (1, 10)]), "other/name.csv")
    assert spec_sha256(load_spec(write_spec(tmp_path, "other/name.csv")).spec) == first


def test_limit_tolerance_admits_rounding_only(tmp_path):
    # 90 deg in 0.09 s is the 1000 deg/s limit. A few ulps beyond a limit is a rate-limited
    # optimizer's rounding (accepted); 1e-8 beyond it is not.
    for factor, ok in ((1.0, True), (1.0 + 4e-10, True), (1.0 + 1e-8, False)):
        rate = HEADER + f"0,0\n{0.09 / factor!r},90\n"
        angle = HEADER + f"0,0\n1,{90.0 * factor!r}\n"
        for content, limit in ((rate, "limits.max_steering_wheel_rate_degps = 1000"),
                               (angle, "limits.max_steering_wheel_angle_deg = 90")):
            write_data(tmp_path, content)
            if ok:
                assert len(load_spec(write_spec(tmp_path)).spec.maneuvers["rec"].t_s) == 2
            else:
                got = errors_for(tmp_path, None)
                assert len(got) == 1 and limit in got[0], got


def test_records_built_in_code_are_checked():
    kw = dict(type="recorded", file="x.csv", full_scale_deg=90.0)
    with pytest.raises(ValidationError, match="strictly increasing"):
        Recorded(t_s=(0.0, 1.0, 1.0), steering_wheel_deg=(0.0, 1.0, 2.0), **kw)
    with pytest.raises(ValidationError, match="same number"):
        Recorded(t_s=(0.0, 1.0), steering_wheel_deg=(0.0,), **kw)
    with pytest.raises(ValidationError, match="first steering_wheel_deg must be 0"):
        Recorded(t_s=(0.0, 1.0), steering_wheel_deg=(5.0, 1.0), **kw)
    with pytest.raises(ValidationError):
        Recorded(t_s=(0.0, float("nan")), steering_wheel_deg=(0.0, 1.0), **kw)


# --------------------------------------------------------------------------- the reference
def test_missing_file(tmp_path):
    assert errors_for(tmp_path, None) == [
        f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {tmp_path}/corpus/rec.csv: no such file "
        f"(the path is relative to the spec's directory {str(tmp_path)!r})"]


@pytest.mark.parametrize("file, message", [
    ("/abs/rec.csv", "must be a path relative to the spec's directory (a spec and its recorded files move together), "
                     "got '/abs/rec.csv'"),
    ("'corpus\\rec.csv'", "separate directories with '/' (the spec must read the same on every system), "
                          "got 'corpus\\\\rec.csv'"),
    ("corpus/rec.txt", "must name a .csv or .json file (the extension chooses the format), got 'corpus/rec.txt'"),
])
def test_bad_reference(tmp_path, file, message):
    assert errors_for(tmp_path, None, spec=write_spec(tmp_path, file)) == [
        f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {message}"]


def test_directory(tmp_path):
    (tmp_path / "corpus" / "d.csv").mkdir(parents=True)
    assert errors_for(tmp_path, None, name="corpus/d.csv") == [
        f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {tmp_path}/corpus/d.csv: is a directory, "
        "not a recorded steering file"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_fifo_is_refused_without_blocking(tmp_path):
    (tmp_path / "corpus").mkdir()
    os.mkfifo(tmp_path / "corpus" / "rec.csv")  # no writer: a blocking open() would wait forever
    spec = write_spec(tmp_path)
    got = []
    # A regression would hang in open(); the guard turns that into a failure, not a hung suite.
    worker = threading.Thread(target=lambda: got.extend(errors_for(tmp_path, None, spec=spec)), daemon=True)
    worker.start()
    worker.join(60)
    assert not worker.is_alive(), "load_spec blocked on a FIFO"
    assert got == [f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {tmp_path}/corpus/rec.csv: is not "
                   "a regular file (a FIFO, device or socket); name a .csv or .json file"]


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_device_is_refused(tmp_path):
    (tmp_path / "corpus").mkdir()
    (tmp_path / "corpus" / "rec.csv").symlink_to("/dev/zero")
    got = errors_for(tmp_path, None)
    assert got == [f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {tmp_path}/corpus/rec.csv: is not "
                   "a regular file (a FIFO, device or socket); name a .csv or .json file"]


def test_unreadable_file(tmp_path, monkeypatch):
    p = write_data(tmp_path, csv_rows([(0, 0), (1, 1)]))
    real_open = os.open

    def deny(path, *args, **kwargs):  # also works as root, who reads anything
        if os.fspath(path) == str(p):
            raise PermissionError(13, "Permission denied")
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", deny)
    assert errors_for(tmp_path, None) == [
        f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.file: {p}: cannot read the file: permission denied"]


def test_samples_are_not_written_in_the_spec(tmp_path):
    write_data(tmp_path, csv_rows([(0, 0), (1, 1)]))
    text = SPEC.replace("    file: FILE\n", "    file: FILE\n    t_s: [0, 1]\n")
    got = errors_for(tmp_path, None, spec=write_spec(tmp_path, text=text))
    assert got == [f"error: {tmp_path}/car.yaml:{FILE_LINE + 1}: maneuvers.rec.t_s: 't_s' is not written in a spec: "
                   "rolldesign fills it in (the samples from `file`, the full scale from "
                   "limits.max_steering_wheel_angle_deg); remove 't_s'"]


def test_schema_errors_of_a_recorded_maneuver(tmp_path):
    # Without `file` only that is reported (not the keys the loader would have filled in), and
    # the allowed keys named are the ones a spec writes.
    text = SPEC.replace("    file: FILE\n", "    start_time_s: 1\n")
    got = errors_for(tmp_path, None, spec=write_spec(tmp_path, text=text))
    assert got == [f"error: {tmp_path}/car.yaml:{FILE_LINE - 2}: maneuvers.rec.file: required key missing",
                   f"error: {tmp_path}/car.yaml:{FILE_LINE}: maneuvers.rec.start_time_s: unknown key 'start_time_s' "
                   "(allowed here: 'type', 'file')"]
    # A bad steering limit is reported once, at the limit.
    write_data(tmp_path, csv_rows([(0, 0), (1, 1)]))
    text = SPEC.replace("max_steering_wheel_angle_deg: 90", "max_steering_wheel_angle_deg: '90'")
    got = errors_for(tmp_path, None, spec=write_spec(tmp_path, text=text))
    assert got == [f"error: {tmp_path}/car.yaml:19: limits.max_steering_wheel_angle_deg: must be a number, "
                   "got '90' (a string)"]


# --------------------------------------------------------------------------- inside the file
def at(tmp_path, line, column, message, name="corpus/rec.csv"):
    where = f"{line}:{column}:" if column else (f"{line}:" if line else "")
    return f"error: {tmp_path}/{name}:{where} maneuvers.rec.file: {message}".replace(":: ", ": ")


CSV_CASES = [
    ("header", "t,angle\n0,0\n1,1\n",
     [(1, 1, "the first line must be exactly 't_s,steering_wheel_deg' (time in s, steering-wheel angle in deg), "
             "got 't,angle'")]),
    ("empty", "", [(None, None, "the file is empty; a recorded steering CSV starts with the header line "
                                "'t_s,steering_wheel_deg', then one row 't,angle' per sample (at least 2)")]),
    ("one sample", HEADER + "0,0\n",
     [(None, None, "needs at least 2 samples (between samples the angle is interpolated), got 1")]),
    ("not numbers", HEADER + "0,0\n0.1,abc\n0.2, 1\n1_0,3\n",
     [(3, 5, "steering_wheel_deg must be a decimal number (such as 0.25 or -1.5e-3), got 'abc'"),
      (4, 5, "steering_wheel_deg must be a decimal number (such as 0.25 or -1.5e-3), got ' 1'"),
      (5, 1, "t_s must be a decimal number (such as 0.25 or -1.5e-3), got '1_0'")]),
    ("not finite", HEADER + "0,0\n0.1,inf\nNaN,1\n0.3,1e999\n",
     [(3, 5, "steering_wheel_deg must be finite, got 'inf'"), (4, 1, "t_s must be finite, got 'NaN'"),
      (5, 5, "steering_wheel_deg must be finite, got '1e999' (it overflows a double)")]),
    ("row shape", HEADER + "0,0\n0.1\n\n0.2,1,2\n",
     [(3, 1, "expected 2 comma-separated values (t_s, steering_wheel_deg), got 1"),
      (4, 1, "empty line: one sample per line ('t,angle'), no blank lines"),
      (5, 1, "expected 2 comma-separated values (t_s, steering_wheel_deg), got 3")]),
    ("times", HEADER + "-0.5,0\n0.1,1\n0.1,2\n0.05,3\n",
     [(2, 1, "t_s must be >= 0 (s since the start of the run, which starts at 0), got -0.5; shift the record's times"),
      (4, 1, "t_s must be strictly increasing, got 0.1 after 0.1 (line 3); sort the rows or drop the repeated time"),
      (5, 1, "t_s must be strictly increasing, got 0.05 after 0.1 (line 4); sort the rows or drop the repeated time")]),
    ("first angle", HEADER + "0,2.5\n1,3\n",
     [(2, 3, "the first steering_wheel_deg must be 0 (the run starts from straight driving), got 2.5; start the "
             "record with the wheel centered (prepend a sample with angle 0, e.g. at t_s = 0)")]),
    ("angle limit", HEADER + "0,0\n1,95\n2,-90\n",
     [(3, 3, "steering_wheel_deg 95.0 at t_s = 1.0 is beyond limits.max_steering_wheel_angle_deg = 90; scale the "
             "record down or raise the limit")]),
]


@pytest.mark.parametrize("content, expected", [c[1:] for c in CSV_CASES], ids=[c[0] for c in CSV_CASES])
def test_bad_csv(tmp_path, content, expected):
    assert errors_for(tmp_path, content) == [at(tmp_path, *e) for e in expected]


def test_rate_limit(tmp_path):
    got = errors_for(tmp_path, HEADER + "0,0\n0.01,20\n0.02,20\n0.03,0\n")
    assert got == [at(tmp_path, 3, 6, "the steering-wheel rate from t_s = 0.0 to 0.01 is 2000 deg/s, above "
                                      "limits.max_steering_wheel_rate_degps = 1000; slow the record down, smooth it "
                                      "or raise the limit"),
                   at(tmp_path, 5, 6, "the steering-wheel rate from t_s = 0.02 to 0.03 is 2000 deg/s, above "
                                      "limits.max_steering_wheel_rate_degps = 1000; slow the record down, smooth it "
                                      "or raise the limit")]


def test_encoding(tmp_path):
    assert errors_for(tmp_path, b"t_s,steering_wheel_deg\n0,0\n1,caf\xe9\n") == [
        at(tmp_path, 3, None, "not UTF-8 text: invalid byte 0xe9; save the file as UTF-8")]
    assert errors_for(tmp_path, "t_s,steering_wheel_deg\n0,0\n".encode("utf-16")) == [
        at(tmp_path, None, None, "binary data (NUL bytes), not a CSV or JSON text file (if it is UTF-16 text, save it "
                                 "as UTF-8)")]


def test_size_caps(tmp_path, monkeypatch):
    monkeypatch.setattr(recorded, "MAX_BYTES", 64)
    assert errors_for(tmp_path, csv_rows([(i, 0) for i in range(20)])) == [
        at(tmp_path, None, None, "the file is larger than 64 bytes (0 MiB), the cap for a recorded steering file "
                                 f"({recorded.MAX_SAMPLES} samples fit); resample it more coarsely or shorten it")]
    monkeypatch.setattr(recorded, "MAX_BYTES", 1 << 20)
    monkeypatch.setattr(recorded, "MAX_SAMPLES", 3)
    assert errors_for(tmp_path, csv_rows([(i, 0) for i in range(4)])) == [
        at(tmp_path, None, None, "has 4 samples, more than the cap of 3 (design.duration_s <= 120 s at 1 kHz is "
                                 "120,000); resample it more coarsely")]
    assert errors_for(tmp_path, json.dumps({"t_s": [0, 1, 2, 3], "steering_wheel_deg": [0, 0, 0, 0]}),
                      name="corpus/rec.json") == [
        at(tmp_path, 1, 19, "t_s has more than 3 values, the cap (design.duration_s <= 120 s at 1 kHz is 120,000); "
                            "resample it more coarsely", "corpus/rec.json")]


def test_many_problems_are_capped(tmp_path):
    got = errors_for(tmp_path, HEADER + "0,0\n" + "".join(f"{i},x\n" for i in range(1, 31)))
    assert len(got) == 11 and got[-1] == at(tmp_path, None, None, "... and 20 more problems in this file")


JSON_CASES = [
    ("not an object", "[1, 2]",
     [(1, 1, 'the file must hold one JSON object {"t_s": [...], "steering_wheel_deg": [...]}')]),
    ("syntax", '{"t_s": [0, 1]\n "steering_wheel_deg": [0, 1]}',
     [(2, 2, "invalid JSON: expected ',' or '}', got '\"'")]),
    ("keys", '{"t_s": [0, 1], "steering_wheel_degs": [0, 1], "t_s": [0]}',
     [(1, 17, "unknown key 'steering_wheel_degs' (did you mean 'steering_wheel_deg'?)"),
      (1, 48, "duplicate key 't_s' (first at line 1); each key may appear once"),
      (1, 1, "required key 'steering_wheel_deg' missing (a list of numbers, one per sample)")]),
    ("values", '{"t_s": [0, "0.1", true, null],\n "steering_wheel_deg": [0, NaN, 1e400, [1]]}',
     [(1, 13, "t_s[1] must be a number, got the string '0.1'"), (1, 20, "t_s[2] must be a number, got true"),
      (1, 26, "t_s[3] must be a number, got null"), (2, 28, "steering_wheel_deg[1] must be finite, got NaN"),
      (2, 33, "steering_wheel_deg[2] must be finite, got '1e400' (it overflows a double)"),
      (2, 40, "steering_wheel_deg[3] must be a number, got a list")]),
    ("not a list", '{"t_s": 0, "steering_wheel_deg": [0]}', [(1, 9, "t_s must be a list of numbers, got 0")]),
    ("lengths", '{"t_s": [0, 1, 2], "steering_wheel_deg": [0, 1]}',
     [(1, 20, "t_s has 3 values and steering_wheel_deg 2; give one of each per sample")]),
    ("extra data", '{"t_s": [0, 1], "steering_wheel_deg": [0, 1]} {}',
     [(1, 47, "invalid JSON: extra data after the object (the file holds one object)")]),
    ("sequence", '{"t_s": [0, 2, 1],\n "steering_wheel_deg": [1, 0, 0]}',
     [(1, 16, "t_s must be strictly increasing, got 1.0 after 2.0 (line 1); sort the rows or drop the repeated time"),
      (2, 25, "the first steering_wheel_deg must be 0 (the run starts from straight driving), got 1.0; start the "
              "record with the wheel centered (prepend a sample with angle 0, e.g. at t_s = 0)")]),
    ("limits", '{"t_s": [0, 1],\n "steering_wheel_deg": [0, -91]}',
     [(2, 28, "steering_wheel_deg -91.0 at t_s = 1.0 is beyond limits.max_steering_wheel_angle_deg = 90; scale the "
              "record down or raise the limit")]),
]


@pytest.mark.parametrize("content, expected", [c[1:] for c in JSON_CASES], ids=[c[0] for c in JSON_CASES])
def test_bad_json(tmp_path, content, expected):
    name = "corpus/rec.json"
    assert errors_for(tmp_path, content, name=name) == [at(tmp_path, *e, name=name) for e in expected]


def test_cli_exit_2_and_nothing_written(tmp_path):
    write_data(tmp_path, HEADER + "0,0\n0.01,50\n")
    spec = write_spec(tmp_path)
    for args in (["validate", spec], ["synth", spec, "--out", tmp_path / "gen"]):
        r = runner.invoke(app, [str(a) for a in args])
        assert r.exit_code == 2, r.output
        assert f"{tmp_path}/corpus/rec.csv:3:6: maneuvers.rec.file: the steering-wheel rate" in r.output
        assert "Traceback" not in r.output
    assert not (tmp_path / "gen").exists()


# --------------------------------------------------------------------------- design and simulation
def test_design_set_row_is_the_record(tmp_path):
    # synth's design set and verify's design_worst start both come from design_scenarios.
    write_data(tmp_path, recorded_csv_text(STEP_T, STEP_A))
    spec = load_spec(write_spec(tmp_path, design_set="step, rec")).spec
    spec = spec.model_copy(update={"design": spec.design.model_copy(update={"steering_fractions": (0.5, 1.0)})})
    scenarios, inputs, input_of = design_scenarios(spec)
    assert [(s.maneuver, s.fraction) for s in scenarios] == [("step", 0.5), ("step", 1.0), ("rec", 0.5), ("rec", 1.0)]
    th = np.arange(inputs.road_wheel_rad.shape[1]) * (0.5 * inputs.time_step_s)
    for row, frac in ((2, 0.5), (3, 1.0)):
        expected = np.deg2rad(frac * np.interp(th, STEP_T, STEP_A)) / 18.0
        np.testing.assert_allclose(inputs.road_wheel_rad[row], expected, rtol=0, atol=1e-15)
        np.testing.assert_allclose(inputs.road_wheel_rad[row], inputs.road_wheel_rad[row - 2], rtol=0, atol=1e-15)


def test_recorded_step_gives_the_step_steer_gain(tmp_path):
    write_data(tmp_path, recorded_csv_text(STEP_T, STEP_A))
    by_rec = load_spec(write_spec(tmp_path, design_set="rec")).spec
    by_step = load_spec(write_spec(tmp_path, design_set="step")).spec
    assert spec_sha256(by_rec) != spec_sha256(by_step)
    g_rec = design(by_rec, source_name="car.yaml").gains
    g_step = design(by_step, source_name="car.yaml").gains
    tol = by_step.design.bisection.tolerance
    for a, b in zip(g_rec.entries, g_step.entries, strict=True):
        assert a.feasible and b.feasible and b.gain > 0
        assert abs(a.gain - b.gain) <= tol, (a.point.label, a.gain, b.gain)
        assert a.binding.maneuver == "rec"


def test_simulate_plays_the_record(tmp_path):
    write_data(tmp_path, recorded_csv_text(STEP_T, STEP_A))
    spec = write_spec(tmp_path, design_set="step")
    out = tmp_path / "out"
    for fraction in ("1.0", "0.5"):
        r = runner.invoke(app, ["simulate", str(spec), "-m", "rec", "-c", "none", "--duration", "1",
                                "--fraction", fraction, "--out", str(out)])
        assert r.exit_code == 0, r.output
        with open(out / "reccar" / "simulate_rec.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        t = np.array([float(x["t_s"]) for x in rows])
        wheel = np.array([float(x["steering_wheel_deg"]) for x in rows])
        assert t[-1] == pytest.approx(1.0)
        expected = steering_wheel_deg(StepSteer(type="step_steer", start_time_s=0.0, ramp_time_s=0.3), t,
                                      float(fraction) * 90.0)
        np.testing.assert_allclose(wheel, expected, rtol=0, atol=1e-9)

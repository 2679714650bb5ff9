"""Reliability, second round (issue 16): every case of the red-team pass is a clear error or a
correct result, within bounded work.

Each spec case is a one-line edit of a bundled spec (the ``sed`` of the issue), loaded or run
through the CLI. Work is bounded by counts (samples, halvings, steps), never by wall-clock time;
the SIGINT tests use timeouts only as guards against a hang.
"""

from __future__ import annotations

import errno
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rolldesign import artifacts
from rolldesign.design import gains
from rolldesign.artifacts import write_artifacts
from rolldesign.cli import app
from rolldesign.emit.cformat import c_count, c_float
from rolldesign.errors import DesignError, SpecError
from rolldesign.spec.loader import load_spec, load_spec_text

from .helpers import ROOT, cli, load_errors, sed, spec_text

runner = CliRunner()
LINUX = sys.platform.startswith("linux")




def _two_reduced_specs(tmp_path: Path) -> list[Path]:
    out = []
    for n in ("car_a", "car_b"):
        p = tmp_path / f"{n}.yaml"
        p.write_text(spec_text("mmst_table2", no_design=True, no_sliding=True).replace("name: mmst_table2",
                                                                                        f"name: {n}"))
        out.append(p)
    return out


def tree(d: Path) -> dict[str, bytes]:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()} if d.exists() else {}


# --------------------------------------------------------------------------- 1-3: bounded work
def test_1_bisection_tolerance_below_the_gain_spacing_is_rejected_with_its_line(tmp_path):
    p = sed(tmp_path, "mmst_table2", "tolerance: 0.5}", "tolerance: 1.0e-300}")
    assert load_errors(p) == [
        f"error: {p}:58: design.bisection.tolerance: must be at least gain_max / 2^40 = 5000 / 2^40 = "
        "4.54747e-09 N/(m/s^2) (at most 40 halvings of the bracket [0, gain_max]; finer steps move the gain by "
        "less than 1e-12 of gain_max, below the precision of the simulated peak), got 1e-300"]
    # at the bound it loads
    load_spec(sed(tmp_path, "mmst_table2", "tolerance: 0.5}", f"tolerance: {5000 / 2**40!r}}}", name="ok.yaml"))


def test_1_the_bisection_loop_is_capped_even_for_a_spec_built_in_code(tmp_path, monkeypatch):
    """A Spec made without the loader (tolerance 1e-300): the loop stops after MAX_BISECTION_STEPS
    halvings instead of evaluating the same midpoint forever."""
    from rolldesign.design.compose import design

    ls = load_spec_text(spec_text("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.85]}}), "x.yaml")
    spec = ls.spec.model_copy(update={"design": ls.spec.design.model_copy(update={
        "bisection": ls.spec.design.bisection.model_copy(update={"tolerance": 1e-300})})})
    calls = []
    real = gains._Evaluator.__call__

    def counted(self, *a, **k):
        calls.append(1)
        return real(self, *a, **k)

    monkeypatch.setattr(gains._Evaluator, "__call__", counted)
    d = design(spec, source_name="x.yaml")
    (e,) = d.gains.entries
    assert e.bisection_steps == gains.MAX_BISECTION_STEPS == 40
    assert len(calls) == 1 + 40 + 1  # K = 0 and gain_max together, the halvings, the re-check


def test_2_barely_stable_roll_is_rejected_with_the_numbers(tmp_path):
    # m g h at h = 0.85 is 1300 * 9.81 * 0.85 = 10840.05; k is 1e-4 above it
    p = sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]", "roll_stiffness_nm_per_rad: [10840.0501]")
    (msg,) = load_errors(p)
    assert msg.startswith(f"error: {p}:21: uncertainty.roll_stiffness_nm_per_rad[0]: at grid point h=0.85 "
                          "k=10840.0501 c=5000: k - m g h = 0.0001 N m/rad (m g h = 10840.05): the roll mode's time "
                          "constant would be c / (k - m g h) = 5e+07 s, more than 100 s; need a margin of at least "
                          "c / 100 s = 50 N m/rad (k >= 10890.05)"), msg
    # 100 s exactly is allowed (k - m g h = c / 100 at the highest CG)
    load_spec(sed(tmp_path, "mmst_table2", "roll_stiffness_nm_per_rad: [36000]",
                  "roll_stiffness_nm_per_rad: [10890.06]", name="ok.yaml"))


def test_2_l1_norm_of_a_nearly_marginal_loop_is_bounded_and_raises():
    """A slow mode 1e-7 1/s beside a fast one 1e3 1/s: the horizon would need ~10^13 samples.
    Memory is bounded by the chunk (the doubling never holds more than _L1_CHUNK rows) and the
    work by _L1_MAX_SAMPLES; the answer is an L1HorizonError (a [gains] DesignError)."""
    a = np.diag([-1e-7, -1e3])
    rows = []
    real = gains._powers_apply

    def spy(phi, x0, n):
        rows.append(n)
        return real(phi, x0, n)

    gains._powers_apply, saved = spy, gains._powers_apply
    try:
        with pytest.raises(gains.L1HorizonError) as ei:
            gains.l1_norm(a, np.array([1.0, 1.0]), np.array([1.0, 1.0]))
    finally:
        gains._powers_apply = saved
    assert max(rows) <= gains._L1_CHUNK and sum(rows) <= gains._L1_MAX_SAMPLES + gains._L1_CHUNK
    assert isinstance(ei.value, DesignError) and ei.value.exit_code == 3
    assert "[gains] the L1 norm of the always-active loop did not converge within 16777216 samples" in str(ei.value)


def test_2_l1_norm_of_a_well_damped_loop_is_exact():
    # h(t) = e^{-t} - e^{-2 t} >= 0: integral = 1 - 1/2
    a = np.diag([-1.0, -2.0])
    assert gains.l1_norm(a, np.array([1.0, 1.0]), np.array([1.0, -1.0])) == pytest.approx(0.5, rel=1e-8)


def test_2_a_loop_too_slow_to_certify_is_a_design_error_naming_point_and_speed(tmp_path, monkeypatch):
    monkeypatch.setattr(gains, "_L1_MAX_SAMPLES", 64)  # make the bundled loop "too slow"
    p = sed(tmp_path, "mmst_table2", "criterion: simulation", "criterion: certified")
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 3, r.output
    assert r.output.startswith(f"error: {p}: [gains] grid point h=0.5 k=36000 c=5000: at K = 0, v = 34.4 m/s: "
                               "the L1 norm of the always-active loop did not converge within 64 samples"), r.output
    assert not (tmp_path / "out").exists()


def test_3_simulation_step_count_is_capped_at_load_time(tmp_path):
    p = sed(tmp_path, "mmst_table2", "time_step_s: 0.001 ", "time_step_s: 1.0e-12 ")
    assert load_errors(p) == [
        f"error: {p}:54: design.time_step_s: design.duration_s / design.time_step_s = 10 / 1e-12 = 1e+13 RK4 "
        "steps per simulated run, more than the cap of 1000000; need time_step_s >= duration_s / 1000000 = "
        "1e-05 s, or a shorter duration_s"]
    load_spec(sed(tmp_path, "mmst_table2", "time_step_s: 0.001 ", "time_step_s: 1.0e-5 ", name="ok.yaml"))


# --------------------------------------------------------------------------- 4: FIFO
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_4_a_fifo_spec_is_refused_without_opening_it(tmp_path):
    p = tmp_path / "x.yaml"
    os.mkfifo(p)  # no writer: open() would block forever
    r = cli("validate", p)
    assert r.exit_code == 2 and r.output == (f"error: {p}: is not a regular file (a FIFO, socket or block "
                                             "device); name a .yaml file\n")


# --------------------------------------------------------------------------- 6: internal errors
@pytest.mark.parametrize("spec, old, new, expected", [
    ("mmst_table2", "mass_kg: 1300", "mass_kg: 5.0e-324",
     ":9: vehicle.mass_kg: must be at least 1 kg (smaller than any vehicle, even a scale model; the model's "
     "matrices would overflow), got 5e-324"),
    ("mmst_table2", "sample_time_s: 0.001", "sample_time_s: 1.0e-300",
     ":31: estimator.sample_time_s: must be at least 1e-06 s (a 1 MHz estimator; below it the bank's input "
     "matrix Bd ~ Ts^2 vanishes in the tables), got 1e-300"),
    ("lmi_bus", "speeds_mps: [20, 25", "speeds_mps: [1.0e-300, 25",
     ":60: sliding_mode.speeds_mps[0]: must exceed 1 m/s (the single-track model (3) is singular at "
     "standstill), got 1e-300"),
])
def test_6_values_that_crashed_a_stage_are_input_errors(tmp_path, spec, old, new, expected):
    p = sed(tmp_path, spec, old, new)
    r = cli("synth", p, "--out", tmp_path / "out")
    # one message per key: the generic float-range rule does not repeat a specific one
    assert r.exit_code == 2 and r.output == f"error: {p}{expected}\n", r.output
    assert not (tmp_path / "out").exists()


def test_6_dwell_of_1e30_samples_is_an_input_error(tmp_path):
    p = sed(tmp_path, "mmst_table2", "  sample_time_s: 0.001\n", "  sample_time_s: 0.001\n  min_dwell_time_s: 1.0e30\n")
    assert load_errors(p) == [
        f"error: {p}:32: estimator.min_dwell_time_s: is 1e+33 samples of estimator.sample_time_s = 0.001 s, more "
        "than 2147483647 (the header's MMST_TABLE2_MMST_MIN_DWELL_SAMPLES must fit a 32-bit int; the runtime "
        "holds it in an unsigned int), got 1e+30"]


def test_6_runtime_warnings_do_not_print_without_debug(tmp_path, monkeypatch):
    import warnings

    from rolldesign.design import compose as design_mod

    def warn_then_fail(*a, **k):
        warnings.warn("overflow encountered in matmul", RuntimeWarning)
        raise DesignError("gains", "grid point h=1 k=2 c=3: boom")

    monkeypatch.setattr(design_mod, "design", warn_then_fail)
    p = sed(tmp_path, "lmi_bus", "name: lmi_bus", "name: lmi_bus")
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 3 and r.output == f"error: {p}: [gains] grid point h=1 k=2 c=3: boom\n", r.output


# --------------------------------------------------------------------------- 7-8: wrong headers
@pytest.mark.parametrize("spec, old, new, line, path", [
    ("mmst_table2", "alpha: 0.2", "alpha: 1.0e-50", 32, "estimator.alpha"),
    ("lmi_bus", "boundary_layer: 0.05", "boundary_layer: 1.0e-300", 58, "sliding_mode.boundary_layer"),
])
def test_7_values_that_would_be_emitted_as_zero_are_rejected(tmp_path, spec, old, new, line, path):
    p = sed(tmp_path, spec, old, new)
    v = new.split(": ")[1]
    assert load_errors(p) == [
        f"error: {p}:{line}: {path}: is non-zero but below 1.1754944e-38 in magnitude, the smallest normal C float "
        f"(output.c_scalar is 'float'): the header would hold 0 or a subnormal while the JSON keeps the value; "
        f"got {float(v)!r}"]


def test_7_double_tables_take_what_a_double_holds(tmp_path):
    text = spec_text("mmst_table2", no_design=True, no_sliding=True,
                     overrides={"estimator": {"alpha": 1e-300}, "output": {"c_scalar": "double"}})
    load_spec_text(text, "x.yaml")
    text = spec_text("mmst_table2", no_design=True, no_sliding=True,
                     overrides={"estimator": {"alpha": 5e-324}, "output": {"c_scalar": "double"}})
    with pytest.raises(SpecError, match="smallest normal C double"):
        load_spec_text(text, "x.yaml")


def test_7_8_the_emitters_refuse_underflow_and_oversized_counts():
    assert c_float(1.2e-38, "float") == "1.2e-38f"
    assert c_float(0.0, "float") == "0.0f"
    with pytest.raises(ValueError, match="underflows float"):
        c_float(1e-50, "float")
    with pytest.raises(ValueError, match="underflows float"):
        c_float(1e-40, "float")  # a subnormal float32
    assert c_count(2**31 - 1) == "2147483647u"  # unsigned, as the runtime stores counts
    for n in (2**31, -1, 10**33):
        with pytest.raises(ValueError, match="does not fit a 32-bit int"):
            c_count(n)


# --------------------------------------------------------------------------- 9: names
@pytest.mark.parametrize("name, why", [
    ("stdint", "is the base name of a C standard or rolldesign runtime header: the generated stdint/stdint.h "
               "would shadow <stdint.h>"),
    ("stddef", "<stddef.h>"), ("math", "<math.h>"), ("errno", "<errno.h>"), ("assert", "<assert.h>"),
    ("limits", "<limits.h>"), ("string", "<string.h>"), ("Math", "<math.h>"), ("rolldesign_runtime", "header"),
    ("'NULL'", "is the C standard library's NULL (compared in any case)"), ("'null'", "NULL"), ("Eof", "EOF"),
    ("int_max", "INT_MAX"), ("stdout", "stdout"),
    ("rd", "is in the runtime's namespace"), ("RD", "runtime's namespace"), ("rd_config", "runtime's namespace"),
])
def test_9_names_that_make_a_harmful_header_are_rejected(tmp_path, name, why):
    p = sed(tmp_path, "mmst_table2", "name: mmst_table2", f"name: {name}")
    (msg,) = load_errors(p)
    assert msg.startswith(f"error: {p}:5: name: '{name.strip(chr(39))}' ") and why in msg, msg


@pytest.mark.parametrize("name", ["stdint_car", "v_math", "nullable", "errno_x", "bird", "card", "rdx"])
def test_9_names_near_them_are_fine(tmp_path, name):
    load_spec(sed(tmp_path, "mmst_table2", "name: mmst_table2", f"name: {name}"))


# --------------------------------------------------------------------------- 10-12: atomicity
def pairs(v: int, *names: str) -> dict[str, str]:
    return {f"{n}/{n}.{ext}": f"{n} v{v} {ext}\n" for n in names for ext in ("h", "json")}


def _fail_nth(monkeypatch, name: str, n: int):
    real = getattr(artifacts, name)
    calls = [0]

    def wrapper(*a, **k):
        calls[0] += 1
        if calls[0] == n:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*a, **k)

    monkeypatch.setattr(artifacts, name, wrapper)
    return calls


@pytest.mark.skipif(not LINUX, reason="the directory exchange is Linux-specific")
@pytest.mark.parametrize("fn, n", [("_exchange", 2), ("_exchange", 3), ("_stage", 2), ("_stage", 3)])
def test_10_a_failing_unit_leaves_every_unit_of_the_run_old(tmp_path, monkeypatch, fn, n):
    """Three units: fail the n-th stage or swap. The swapped ones are swapped back: every unit holds
    its previous pair and nothing else is left in OUT."""
    out = tmp_path / "out"
    write_artifacts(pairs(1, "a", "b", "c"), out)
    before = tree(out)
    _fail_nth(monkeypatch, fn, n)
    with pytest.raises(SpecError, match="No space left on device") as ei:
        write_artifacts(pairs(2, "a", "b", "c"), out)
    assert "half done" not in str(ei.value)
    assert tree(out) == before and sorted(os.listdir(out)) == ["a", "b", "c"]
    monkeypatch.undo()
    write_artifacts(pairs(2, "a", "b", "c"), out)
    assert tree(out) == {k: v.encode() for k, v in pairs(2, "a", "b", "c").items()}


@pytest.mark.skipif(not LINUX, reason="the directory exchange is Linux-specific")
def test_10_a_failure_that_cannot_be_undone_says_which_units_are_new(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_artifacts(pairs(1, "a", "b"), out)
    real = artifacts._exchange
    calls = [0]

    def exchange(*a):  # swap a, fail b, then fail swapping a back
        calls[0] += 1
        if calls[0] >= 2:
            raise OSError(errno.EIO, "Input/output error")
        return real(*a)

    monkeypatch.setattr(artifacts, "_exchange", exchange)
    with pytest.raises(SpecError) as ei:
        write_artifacts(pairs(2, "a", "b"), out)
    assert str(ei.value).endswith("Input/output error; the write is half done and could not be undone: new: a; "
                                  "previous (unchanged): b; run synth again")
    got = tree(out)
    assert got["a/a.h"] == b"a v2 h\n" and got["b/b.h"] == b"b v1 h\n"


def test_10_synth_of_two_specs_is_all_or_nothing(tmp_path, monkeypatch):
    """`synth A B` where B's swap fails: A is swapped back, both hold the previous artifacts."""
    a, b = _two_reduced_specs(tmp_path)
    out = tmp_path / "out"
    assert cli("synth", a, b, "--out", out).exit_code == 0
    before = tree(out)
    for p in (a, b):
        p.write_text(p.read_text().replace("mass_kg: 1300", "mass_kg: 1350"))
    _fail_nth(monkeypatch, "_exchange" if LINUX else "_stage", 2)
    r = cli("synth", a, b, "--out", out)
    assert r.exit_code == 2 and "No space left on device" in r.output, r.output
    assert tree(out) == before and sorted(os.listdir(out)) == ["car_a", "car_b"]


def test_11_a_read_only_unit_directory_does_not_pile_up_staging_dirs(tmp_path, monkeypatch):
    """OUT/car mode 0555, OUT writable: three runs, each writes, nothing is left over, and the
    folder keeps its mode. Root ignores the mode, so unlink is given an unprivileged user's rule
    (EACCES in a directory without owner write permission)."""
    real_unlink = os.unlink

    def unlink(name, *, dir_fd=None):
        if dir_fd is not None and not os.fstat(dir_fd).st_mode & 0o200:
            raise PermissionError(errno.EACCES, "Permission denied", name)
        return real_unlink(name, dir_fd=dir_fd)

    monkeypatch.setattr(artifacts.os, "unlink", unlink)
    out = tmp_path / "out"
    write_artifacts(pairs(0, "car"), out)
    os.chmod(out / "car", 0o555)
    try:
        for i in range(1, 4):
            write_artifacts(pairs(i, "car"), out)
            assert os.listdir(out) == ["car"], i
            assert tree(out) == {k: v.encode() for k, v in pairs(i, "car").items()}
        assert os.stat(out / "car").st_mode & 0o777 == 0o555
    finally:
        os.chmod(out / "car", 0o755)


def test_11_a_read_only_unit_directory_of_another_user_is_refused_up_front(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_artifacts(pairs(1, "car"), out)
    before = tree(out)
    monkeypatch.setattr(artifacts.os, "access", lambda *a, **k: False)
    monkeypatch.setattr(artifacts.os, "geteuid", lambda: os.getuid() + 12345)
    with pytest.raises(SpecError) as ei:
        write_artifacts(pairs(2, "car"), out)
    assert str(ei.value).startswith(f"error: cannot write {out / 'car'}/: it is read-only (mode 0")
    assert tree(out) == before and os.listdir(out) == ["car"]


@pytest.mark.parametrize("fn", ["_tmpfile", "_stage"])
def test_12_a_failed_write_removes_the_out_directory_it_created(tmp_path, monkeypatch, fn):
    _fail_nth(monkeypatch, fn, 1)
    out = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(SpecError, match="No space left on device"):
        write_artifacts(pairs(1, "car"), out)
    assert os.listdir(tmp_path) == []  # every directory it made is gone; tmp_path itself stays


def test_12_an_existing_out_directory_stays(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    _fail_nth(monkeypatch, "_stage", 1)
    with pytest.raises(SpecError):
        write_artifacts(pairs(1, "car"), out)
    assert out.is_dir() and os.listdir(out) == []


# --------------------------------------------------------------------------- 13: SIGINT
SIGINT_DRIVER = textwrap.dedent(r"""
    import os, sys, time
    import rolldesign.artifacts as a
    trace, pause_at = sys.argv[1], sys.argv[2]
    tfd = os.open(trace, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    def checkpoint(event, name):
        os.write(tfd, f"{event} {name}\n".encode())
        if f"{event} {name}" == pause_at:
            time.sleep(3)  # the SIGINT lands here
    a._checkpoint = checkpoint
    from rolldesign.cli import main
    sys.argv = ["rolldesign", *sys.argv[3:]]
    main()
""")


def _interrupt_at(tmp_path: Path, pause_at: str, args: list[str]) -> subprocess.CompletedProcess:
    trace = tmp_path / "trace"
    trace.write_text("")
    proc = subprocess.Popen([sys.executable, "-c", SIGINT_DRIVER, str(trace), pause_at, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600_000):  # a guard against a hang, not a measurement
            if pause_at in trace.read_text() or proc.poll() is not None:
                break
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.skipif(not LINUX, reason="signals and the directory exchange")
def test_13_sigint_before_the_write_exits_130_with_one_line_and_writes_nothing(tmp_path):
    a, b = _two_reduced_specs(tmp_path)
    out = tmp_path / "out"
    r = _interrupt_at(tmp_path, "prepared ", ["synth", str(a), str(b), "--out", str(out)])
    assert r.returncode == 130 and r.stderr == "interrupted; nothing was written\n", r
    assert tree(out) == {}


@pytest.mark.skipif(not LINUX, reason="signals and the directory exchange")
@pytest.mark.slow
def test_13_sigint_between_the_swaps_is_deferred_until_every_unit_is_new(tmp_path):
    a, b = _two_reduced_specs(tmp_path)
    out = tmp_path / "out"
    assert cli("synth", a, b, "--out", out).exit_code == 0
    for p in (a, b):
        p.write_text(p.read_text().replace("mass_kg: 1300", "mass_kg: 1350"))
    r = _interrupt_at(tmp_path, "swap car_a", ["synth", str(a), str(b), "--out", str(out)])
    assert r.returncode == 130, r
    assert r.stderr == f"interrupted; written (complete): {out / 'car_a'}, {out / 'car_b'}; nothing else was written\n"
    assert sorted(os.listdir(out)) == ["car_a", "car_b"]
    for n in ("car_a", "car_b"):
        assert '"mass_kg": 1350' in (out / n / f"{n}.json").read_text()
    assert "Traceback" not in r.stdout + r.stderr


@pytest.mark.skipif(not LINUX, reason="signals")
@pytest.mark.slow
def test_13_sigint_during_the_design_exits_130(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text(spec_text("mmst_table2"))
    # pause before the first write step; the design ran before it, the write has not begun
    r = _interrupt_at(tmp_path, "cleaned ", ["synth", str(p), "--out", str(tmp_path / "out")])
    assert r.returncode == 130 and r.stderr == "interrupted; nothing was written\n", r

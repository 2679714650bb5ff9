"""Reliability of the toolchain end to end, through the CLI: bad files, hostile YAML, enormous
grids, unsafe names, numerical faults in every design stage, and a `check` that helps.

Each failure must be an expected error (exit 2 input, 3 design, 1 stale; never a traceback),
name where (file, line, key path; stage and grid point), and write nothing: a previous set of
artifacts in --out stays byte-identical. Cases already covered message by message in
test_loader.py and test_spec_validation.py are not repeated; here they go through the CLI and
the resource bounds are measured. Writes only under tmp_path."""

from __future__ import annotations

import dataclasses
import math
import os
import shlex
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from rolldesign.spec import checks
from rolldesign.design import estimator
from rolldesign.spec import loader
from rolldesign.artifacts import check_artifacts
from rolldesign.spec.loader import MAX_NODES
from rolldesign.cli import app
from rolldesign.errors import SpecError
from rolldesign.spec.loader import load_spec_text

from .helpers import spec_text

runner = CliRunner()


def cli(*args) -> "CliRunner.Result":
    r = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    return r


def tree(d: Path) -> dict[str, bytes]:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()} if d.exists() else {}


def reduced(tmp_path: Path, name: str = "mmst_table2", *, file: str | None = None, **kw) -> Path:
    """A spec without a design section and without sliding mode (fast: estimator bank only)."""
    p = tmp_path / (file or f"{name}.yaml")
    p.write_text(spec_text(name, no_design=True, no_sliding=True, **kw))
    return p


@pytest.fixture
def previous(tmp_path):
    """An output folder holding the artifacts of a good spec: a failing run must not touch it."""
    out = tmp_path / "out"
    good = reduced(tmp_path, file="good.yaml")
    assert cli("synth", good, "--out", out).exit_code == 0
    return out, tree(out)


# --------------------------------------------------------------------------- bad files, via the CLI
ALIAS_BOMB = "\n".join(["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]"] + [
    f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]) + "\n"


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """name -> (path, expected start of the message after 'error: PATH')."""
    d = tmp_path / "bad"
    d.mkdir()

    def w(name: str, data: str | bytes) -> Path:
        p = d / name
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        return p

    cases = {
        "directory": (d, ": is a directory"),
        "missing": (d / "nope.yaml", ": no such file"),
        "binary": (w("elf.yaml", b"\x7fELF\x02\x01\x01\x00" + bytes(range(256))), ": binary data"),
        "latin1": (w("latin1.yaml", "name: caf\xe9\n".encode("latin-1")), ":1: not UTF-8 text"),
        "empty": (w("empty.yaml", ""), ": the file is empty"),
        "top-level list": (w("list.yaml", "- a\n- b\n"), ":1: the top level must be a mapping"),
        "alias bomb": (w("bomb.yaml", ALIAS_BOMB), ":"),
        "syntax": (w("syntax.yaml", "a: [1,\n"), ":2:1: YAML syntax error"),
        "tagged top level": (w("tag.yaml", "!!python/object/apply:os.system {args: ['touch pwned']}\n"),
                             ":1: the top level must be a mapping of keys (schema_version, name, vehicle, ...), "
                             "got a mapping tagged '!!python/object/apply:os.system'"),
    }
    if Path("/dev/zero").exists():
        cases["/dev/zero"] = (Path("/dev/zero"), ": the file is larger than 1048576 bytes")
    return cases


def test_every_bad_file_is_exit_2_naming_the_file_and_writes_nothing(tmp_path, previous, monkeypatch):
    out, before = previous
    monkeypatch.chdir(tmp_path)  # a tag that ran `touch pwned` would leave it here
    good = reduced(tmp_path, file="other.yaml")
    for name, (path, start) in _bad_files(tmp_path).items():
        for args in (["validate", path], ["synth", good, path, "--out", out], ["check", path, "--out", out]):
            r = cli(*args)
            assert r.exit_code == 2, (name, args, r.output)
            assert r.output.startswith(f"error: {path}{start}"), (name, r.output)
        assert tree(out) == before, name
    assert not (tmp_path / "pwned").exists()


def test_unreadable_file_via_cli(tmp_path, monkeypatch):
    p = reduced(tmp_path)
    real_open = Path.open

    def deny(self, *a, **k):  # (root reads anything, so simulate the permission error)
        if self == p:
            raise PermissionError(13, "Permission denied")
        return real_open(self, *a, **k)

    monkeypatch.setattr(Path, "open", deny)
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 2 and r.output == f"error: {p}: cannot read the file: permission denied\n"
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- YAML resource bounds
def _measure(fn, *args, memory: bool = True) -> tuple[SpecError, float, int]:
    """(the SpecError, seconds, peak traced bytes or 0): timed without tracemalloc (it slows every
    allocation several-fold), then run again under it for the peak."""
    def run() -> SpecError:
        try:
            fn(*args)
        except SpecError as exc:
            return exc
        raise AssertionError("expected a SpecError")  # pragma: no cover

    t0 = time.perf_counter()
    err = run()
    elapsed = time.perf_counter() - t0
    if not memory:
        return err, elapsed, 0
    tracemalloc.start()
    try:
        run()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return err, elapsed, peak


@pytest.mark.parametrize("bomb", [
    ALIAS_BOMB,  # 10^10 nodes if expanded
    # wide: one level, 10^3 x 10^3 = 10^6
    "a: &a [" + ", ".join(["x"] * 1000) + "]\nb: [" + ", ".join(["*a"] * 1000) + "]\n",
    # mappings: every level doubles, 2^40 keys
    "m0: &m0 {a: 1, b: 2}\n" + "".join(f"m{i}: &m{i} {{a: *m{i - 1}, b: *m{i - 1}}}\n" for i in range(1, 40)),
    # inside an otherwise valid spec
    spec_text("mmst_table2") + "bomb:\n" + "".join(f"  {line}\n" for line in ALIAS_BOMB.splitlines()),
], ids=["billion-laughs", "wide", "mapping-doubling", "inside-a-spec"])
def test_alias_bombs_are_cut_fast_with_bounded_memory(bomb, monkeypatch):
    # Work is bounded by counting the nodes the walk visits, not by the clock (a loaded CI
    # machine made a 2 s wall-clock bound flaky). (Memory traced for the classic only:
    # tracemalloc makes each run several seconds.)
    visits = _count_node_visits(monkeypatch)
    err, elapsed, peak = _measure(load_spec_text, bomb, "bomb.yaml", memory=bomb is ALIAS_BOMB)
    msgs = [p.format() for p in err.problems]
    assert len(msgs) == 1 and "expands to more than 100000 values" in msgs[0], msgs
    print(f"\nalias bomb: {elapsed * 1e3:.0f} ms, {visits[0]} node visits"
          + (f", peak {peak / 2**20:.1f} MiB (tracemalloc)" if peak else ""))
    # Expanding would need up to ~10^12 nodes; the walk stops at 10^5 (per run: twice with memory).
    runs = 2 if bomb is ALIAS_BOMB else 1
    assert visits[0] <= runs * (MAX_NODES + 1)
    assert peak < 64 * 2**20  # measured 10-20 MiB: the visited paths' line map and the node tree


def _count_node_visits(monkeypatch) -> list[int]:
    """Count the calls of the loader's node walk (one per value built)."""
    visits = [0]
    walk = loader._Builder._value

    def counted(self, *args):
        visits[0] += 1
        return walk(self, *args)
    monkeypatch.setattr(loader._Builder, "_value", counted)
    return visits


def test_a_billion_laughs_through_the_cli_is_quick(tmp_path, monkeypatch):
    p = tmp_path / "bomb.yaml"
    p.write_text(ALIAS_BOMB)
    visits = _count_node_visits(monkeypatch)
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 2 and "expands to more than 100000 values" in r.output
    assert visits[0] <= MAX_NODES + 1 and not (tmp_path / "out").exists()


HOSTILE_TAGS = [
    "!!python/object/apply:os.system ['touch {m}']",
    "!!python/object/apply:subprocess.call [['touch', '{m}']]",
    "!!python/object/apply:builtins.open ['{m}', 'w']",
    "!!python/object/new:pathlib.Path ['{m}']",
    "!!python/object/apply:os.system {{args: ['touch {m}']}}",
    "!!python/name:os.system",
    "!!python/module:os",
    "!<tag:yaml.org,2002:python/object/apply:os.system> ['touch {m}']",
]


@pytest.mark.parametrize("where", ["value", "list item", "key", "anchored and aliased", "document"])
@pytest.mark.parametrize("tag", HOSTILE_TAGS, ids=[t.split()[0][:40] for t in HOSTILE_TAGS])
def test_python_tags_are_never_executed_anywhere(tmp_path, monkeypatch, tag, where):
    """Whatever node a Python tag sits on, nothing is constructed: no file appears, os.system
    and subprocess are never called, no unsafe PyYAML loader is used, and the message is exit 2."""
    marker = tmp_path / "pwned"
    t = tag.format(m=marker)
    text = spec_text("mmst_table2", no_design=True, no_sliding=True)
    called = []
    for mod, fn in [(os, "system"), (os, "popen"), (yaml, "load"), (yaml, "unsafe_load"), (yaml, "full_load"),
                    (__import__("subprocess"), "Popen")]:
        monkeypatch.setattr(mod, fn, lambda *a, _n=fn, **k: called.append(_n))
    text = {
        "value": text.replace("  mass_kg: 1300", f"  mass_kg: {t}"),
        "list item": text.replace("  - 36000", f"  - {t}"),
        "key": text.replace("  mass_kg: 1300", f"  mass_kg: 1300\n  ? {t}\n  : 1"),
        "anchored and aliased": text.replace("  mass_kg: 1300", f"  mass_kg: &x {t}\n  track_width_m: *x"),
        "document": f"--- {t}\n",
    }[where]
    assert t in text
    spec = tmp_path / "s.yaml"
    spec.write_text(text)
    r = cli("synth", spec, "--out", tmp_path / "out")
    assert r.exit_code == 2, r.output
    assert "tag" in r.output and "never executed" in r.output or "keys must be plain strings" in r.output, r.output
    assert not marker.exists() and called == [] and not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- enormous grids
def test_enormous_cross_product_is_rejected_before_any_allocation(monkeypatch, tmp_path):
    """1000 x 1000 x 1000 points (each axis at its own cap): the bank size is computed from the
    axis lengths; no axis is expanded and no grid point is made (the expanders would raise)."""
    def boom(*a, **k):
        raise AssertionError("the grid was expanded")

    from rolldesign.design import compose as design
    from rolldesign.spec import grid

    for mod, fn in [(checks, "axis_values"), (grid, "axis_values"), (grid, "grid_points"), (design, "grid_points")]:
        monkeypatch.setattr(mod, fn, boom)
    text = spec_text("mmst_table2", no_design=True, no_sliding=True, overrides={"uncertainty": {
        "cg_height_m": {"from": 0.001, "to": 0.999, "step": 0.001},
        "roll_stiffness_nm_per_rad": {"from": 36000, "to": 45990, "step": 10},
        "roll_damping_nms_per_rad": {"from": 0, "to": 9990, "step": 10}}})
    err, elapsed, peak = _measure(load_spec_text, text, "big.yaml")
    assert [p.format() for p in err.problems] == [
        "error: big.yaml:16: uncertainty: the estimator bank would have 999 x 1000 x 1000 = 999000000 models "
        "(CG height x roll stiffness x roll damping), more than the cap of 4096; use a coarser grid"]
    print(f"\nenormous grid: {elapsed * 1e3:.1f} ms, peak {peak / 2**10:.0f} KiB")
    assert peak < 4 * 2**20  # 10^9 float64 would be 8 GB
    # and through the CLI
    p = tmp_path / "big.yaml"
    p.write_text(text)
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 2 and "999000000 models" in r.output and "cap of 4096" in r.output
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- values a C float cannot hold
def test_numbers_beyond_the_c_float_range_are_input_errors_for_float_tables(tmp_path):
    """estimator.alpha: 1e39 is a valid double but no C float: with c_scalar float it is exit 2
    at its key (it used to reach the emitter and end as an internal error); with double it designs."""
    p = reduced(tmp_path, overrides={"estimator": {"alpha": 1e39}})
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 2 and not (tmp_path / "out").exists()
    assert r.output == (f"error: {p}:34: estimator.alpha: must be at most 3.4028235e+38 in magnitude (the largest "
                        "C float; output.c_scalar is 'float'), got 1e+39; or set output.c_scalar: double\n")
    p = reduced(tmp_path, overrides={"estimator": {"alpha": 1e39}, "output": {"c_scalar": "double"}})
    assert cli("synth", p, "--out", tmp_path / "out").exit_code == 0
    assert "#define MMST_TABLE2_MMST_ALPHA 1e+39\n" in (tmp_path / "out/mmst_table2/mmst_table2.h").read_text()


# --------------------------------------------------------------------------- names
# Independent of checks.C_KEYWORDS: C11 6.4.1, C23 additions, and the C++20 keywords.
C11 = ("auto break case char const continue default do double else enum extern float for goto if inline int "
       "long register restrict return short signed sizeof static struct switch typedef union unsigned void "
       "volatile while _Alignas _Alignof _Atomic _Bool _Complex _Generic _Imaginary _Noreturn _Static_assert "
       "_Thread_local").split()
C23 = "alignas alignof bool constexpr false nullptr static_assert thread_local true typeof typeof_unqual".split()
CPP = ("and and_eq asm bitand bitor catch char8_t char16_t char32_t class compl concept const_cast consteval "
       "constinit co_await co_return co_yield decltype delete dynamic_cast explicit export friend mutable "
       "namespace new noexcept not not_eq operator or or_eq private protected public reinterpret_cast requires "
       "static_cast template this throw try typeid typename using virtual wchar_t xor xor_eq").split()


def name_errors(name) -> list[str]:
    text = spec_text("mmst_table2", no_design=True, no_sliding=True)
    text = text.replace("name: mmst_table2", "name: " + yaml.safe_dump(name, default_style='"').strip())
    try:
        load_spec_text(text, "n.yaml")
    except SpecError as exc:
        return [p.format() for p in exc.problems]
    return []


@pytest.mark.parametrize("word", C11 + C23 + CPP)
def test_every_c_and_cpp_keyword_is_rejected_as_a_name(word):
    assert name_errors(word) == [f"error: n.yaml:2: name: {word!r} is a C or C++ keyword; choose another name "
                                 "(it prefixes every generated identifier)"]


@pytest.mark.parametrize("name", ["a/b", "../x", "..", ".", "a\\b", "a.b", "a b", "car\n", "c:", "~car", "Ä",
                                  "car\u200b", "x\0y"])
def test_names_that_are_not_plain_identifiers_are_rejected(name):
    got = name_errors(name)
    assert len(got) == 1 and got[0].startswith("error: n.yaml:2: name: must be a C identifier"), got


@pytest.mark.parametrize("name", ["nul", "CON", "Aux", "com1", "LPT9", "prn"])
def test_windows_device_names_are_rejected(name):
    assert name_errors(name) == [f"error: n.yaml:2: name: {name!r} is a reserved device name on Windows: the "
                                 f"artifacts {name}/{name}.h could not be created or checked out there; choose "
                                 "another name"]


def test_names_colliding_after_upper_casing_are_rejected(tmp_path):
    # Names are lower case (issue 13, item 4): the upper-case one is refused at load, before the
    # two could collide (tests/test_c_names.py has the rest of the naming rule).
    a = reduced(tmp_path, file="a.yaml")
    b = tmp_path / "b.yaml"
    b.write_text(a.read_text().replace("name: mmst_table2", "name: MMST_table2"))
    r = cli("synth", a, b, "--out", tmp_path / "out")
    assert r.exit_code == 2 and "name: must be lower case" in r.output and "'mmst_table2'" in r.output, r.output
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- numerical faults
def design_fails(args, out: Path, before: dict, *needles: str, code: int = 3) -> str:
    r = cli("synth", *args, "--out", out)
    assert r.exit_code == code, r.output
    for n in needles:
        assert n in r.output, (n, r.output)
    assert tree(out) == before  # nothing emitted, the previous artifacts intact
    return r.output


def _fault_in_model(monkeypatch, at_h: float, how: str):
    real = estimator.roll_plane

    def faulty(veh, p):
        a, b = real(veh, p)
        if p.h == at_h:
            a = a.copy()
            if how == "nan":
                a[1, 1] = np.nan
            else:  # flip the sign of the restoring term: a saddle, exponentially unstable
                a[1, 0] = abs(a[1, 0])
        return a, b

    monkeypatch.setattr(estimator, "roll_plane", faulty)


def test_unstable_model_at_one_grid_point_is_a_design_error(tmp_path, previous, monkeypatch):
    out, before = previous
    _fault_in_model(monkeypatch, 0.65, "unstable")
    spec = reduced(tmp_path)
    design_fails([spec], out, before, f"error: {spec}: [estimator] grid point h=0.65 k=36000 c=5000: discretized "
                                      "roll-plane model is unstable (spectral radius")


def test_nan_in_a_model_is_a_design_error(tmp_path, previous, monkeypatch):
    out, before = previous
    _fault_in_model(monkeypatch, 0.8, "nan")
    spec = reduced(tmp_path)
    design_fails([spec], out, before, f"error: {spec}: [estimator] grid point h=0.8 k=36000 c=5000: non-finite")


def gains_spec(tmp_path: Path, **design) -> Path:
    p = tmp_path / "g.yaml"
    p.write_text(spec_text("mmst_table2", no_sliding=True, overrides={
        "uncertainty": {"cg_height_m": [0.5, 0.85]}, **({"design": design} if design else {})}))
    return p


def test_bisection_that_cannot_bracket_is_a_design_error(tmp_path, previous):
    out, before = previous
    spec = gains_spec(tmp_path, bisection={"gain_max": 100.0})
    msg = design_fails([spec], out, before, f"error: {spec}: [gains]", "h=0.5 k=36000 c=5000",
                       "h=0.85 k=36000 c=5000", "gain_max")
    assert "no gain up to" in msg


def test_gain_that_fails_its_recheck_is_a_design_error(tmp_path, previous, monkeypatch):
    """The re-simulation at the returned gain disagrees with the bisection (a numerical fault)."""
    from rolldesign.design import gains

    out, before = previous
    real = gains._Evaluator.__call__
    full_runs = []

    def lying(self, idx, g, *, stop, first=None):
        e = real(self, idx, g, stop=stop, first=first)
        if not stop:
            full_runs.append(1)
            if len(full_runs) == 2:  # the final re-check (the first full run is K = 0 and K = gain_max)
                return dataclasses.replace(e, holds=np.zeros_like(e.holds), worst=e.worst + 1.0)
        return e

    monkeypatch.setattr(gains._Evaluator, "__call__", lying)
    design_fails([gains_spec(tmp_path)], out, before, "[gains] the gain", "found for h=0.5 k=36000 c=5000",
                 "does not hold when re-checked")


def test_loop_unstable_at_one_design_speed_is_a_design_error(tmp_path, previous, monkeypatch):
    """Certified criterion: the always-active loop of one grid point is unstable at one of the
    design speeds (a fault injected into its model): the point and the speed are named."""
    from rolldesign.design import gains

    out, before = previous
    real = gains.closed_loop

    def unstable(veh, p, v, gain):
        a, b, c = real(veh, p, v, gain)
        return (a + 20.0 * np.eye(4) if p.h == 0.85 and v == 30.0 else a), b, c

    monkeypatch.setattr(gains, "closed_loop", unstable)
    msg = design_fails([gains_spec(tmp_path, criterion="certified", speeds_mps=[30.0, 34.4])], out, before,
                       "[gains] no gain up to design.bisection.gain_max", "certified peak",
                       "at h=0.85 k=36000 c=5000", "at 30 m/s")
    assert "h=0.5 " not in msg


def _nan_from_simulator(monkeypatch, plant: int):
    from rolldesign.design import gains

    real = gains.simulate_batch

    def nan_sim(plants, inputs, batch, **kw):
        r = real(plants, inputs, batch, **kw)
        peak = r.peak_ltr.copy()
        peak[np.asarray(batch.plant) == plant] = np.nan
        return dataclasses.replace(r, peak_ltr=peak)

    monkeypatch.setattr(gains, "simulate_batch", nan_sim)


def test_nan_from_the_simulator_never_reaches_the_artifacts(tmp_path, previous, monkeypatch):
    """Today the emitters' finiteness guard stops it (exit 70, nothing written)."""
    out, before = previous
    _nan_from_simulator(monkeypatch, 1)
    r = cli("synth", gains_spec(tmp_path), "--out", out)
    assert r.exit_code in (3, 70) and ("non-finite" in r.output or "nan" in r.output), r.output
    assert tree(out) == before


def test_nan_from_the_simulator_is_a_gains_design_error(tmp_path, previous, monkeypatch):
    out, before = previous
    _nan_from_simulator(monkeypatch, 1)
    design_fails([gains_spec(tmp_path)], out, before, "[gains]", "h=0.85 k=36000 c=5000")


def lmi_spec(tmp_path: Path, **sliding) -> Path:
    p = tmp_path / "lmi_bus.yaml"
    p.write_text(spec_text("lmi_bus", no_design=True, overrides={"sliding_mode": sliding} if sliding else None))
    return p


WHERE = "grid point 0 (h=0.36 k=35086 c=3950), v = "


def test_infeasible_lmi_is_a_design_error(tmp_path, previous):
    out, before = previous
    spec = lmi_spec(tmp_path, gain_method="lmi", max_gain_norm=1.0, decay_rate_per_s=5.0)
    design_fails([spec], out, before, f"error: {spec}: [lmi] {WHERE}", "LMI (15)", "Clarabel status 'infeasible'",
                 "max_gain_norm")


@pytest.mark.parametrize("status", ["optimal_inaccurate", "infeasible_inaccurate", "unbounded", "user_limit",
                                    "solver_error"])
def test_a_solver_that_is_not_optimal_is_a_design_error(tmp_path, previous, monkeypatch, status):
    import cvxpy as cp

    out, before = previous
    real = cp.Problem.solve

    def not_optimal(self, *a, **k):
        if status == "solver_error":
            raise cp.error.SolverError("Clarabel: numerical error")
        value = real(self, *a, **k)
        self._status = status
        return value

    monkeypatch.setattr(cp.Problem, "solve", not_optimal)
    design_fails([lmi_spec(tmp_path)], out, before, f"[lmi] {WHERE}", f"Clarabel status '{status}",
                 "need 'optimal'")


@pytest.mark.parametrize("fault, needle", [
    ("tiny", "numpy check failed"),  # an optimal-looking but wrong answer (badly conditioned solve)
    ("nan", "the solver returned a non-finite P"),
])
def test_a_solver_answer_that_fails_the_numpy_recheck_is_a_design_error(tmp_path, previous, monkeypatch, fault,
                                                                       needle):
    from rolldesign.design import lmi

    out, before = previous
    real = lmi._solve

    def wrong(problem, settings, **kw):
        real(problem, settings, **kw)
        for v in problem.variables():
            if v.ndim == 2 and v.shape[0] == v.shape[1]:
                v._value = np.full(v.shape, np.nan) if fault == "nan" else v.value * 1e-9

    monkeypatch.setattr(lmi, "_solve", wrong)
    design_fails([lmi_spec(tmp_path)], out, before, f"[lmi] {WHERE}", needle)


def test_a_design_error_in_the_second_spec_writes_nothing_for_the_first(tmp_path, previous, monkeypatch):
    out, before = previous
    _fault_in_model(monkeypatch, 0.36, "unstable")  # only lmi_bus has h = 0.36
    other = reduced(tmp_path, file="first.yaml")
    second = reduced(tmp_path, "lmi_bus", file="second.yaml")
    design_fails([other, second], out, before, f"error: {second}: [estimator] grid point h=0.36")


# --------------------------------------------------------------------------- check that helps
def test_stale_check_shows_a_short_diff_and_a_command_that_fixes_it(tmp_path, monkeypatch):
    spec = reduced(tmp_path, file="my car.yaml")  # a space: the command must be quoted
    out = tmp_path / "gen dir"
    assert cli("synth", spec, "--out", out).exit_code == 0
    spec.write_text(spec.read_text().replace("  track_width_m: 1.5", "  track_width_m: 1.52"))
    r = cli("check", spec, "--out", out)
    assert r.exit_code == 1
    lines = r.output.splitlines()
    # each stale file: the reason (what moved, by meaning), then its diff
    assert f"stale: {out}/mmst_table2/mmst_table2.h (differs:" in lines
    assert f"stale: {out}/mmst_table2/mmst_table2.json (differs:" in lines
    assert any(l.strip().startswith("vehicle.track_width_m: 1.5 -> 1.52") for l in lines)
    assert any(l.startswith("@@") for l in lines)
    assert any(l.startswith("+") and "1.52" in l for l in lines)  # the JSON's vehicle.track_width_m
    assert f"stale: {out}/mmst_table2/mmst_table2.a2l (differs:" in lines  # (it carries the spec hash)
    assert f"stale: {out}/mmst_table2/mmst_table2.c (differs:" in lines  # (the tables: the hash too)
    assert len(lines) <= 4 * (40 + 2 + 23) + 1  # each diff cut at 40 lines, at most 22 reason lines
    assert lines[-1].startswith("4 of 4 artifacts stale; regenerate with: ")
    cmd = shlex.split(lines[-1].split("regenerate with: ", 1)[1])
    assert cmd == ["rolldesign", "synth", str(spec), "--out", str(out)]
    assert cli(*cmd[1:]).exit_code == 0
    assert cli("check", spec, "--out", out).exit_code == 0


def test_stale_check_with_default_specs_suggests_plain_synth(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "specs").mkdir()
    reduced(tmp_path / "specs", file="car.yaml")
    r = cli("check")
    assert r.exit_code == 1 and "(missing)" in r.output
    assert r.output.splitlines()[-1] == "4 of 4 artifacts stale; regenerate with: rolldesign synth"
    assert cli("synth").exit_code == 0 and cli("check").exit_code == 0


@pytest.fixture(scope="module")
def emitted(tmp_path_factory):
    from rolldesign.design.compose import design
    from rolldesign.emit import emit_all

    # header-only: the header holds the tables and the macros these tests edit
    ls = load_spec_text(spec_text("mmst_table2", overrides={"output": {"c_layout": "header_only"}}, no_design=True,
                                  no_sliding=True), "car.yaml")
    return emit_all(design(ls.spec, source_name="car.yaml"))


def _on_disk(tmp_path: Path, files: dict[str, str], rel: str, edit) -> Path:
    from .helpers import restamp_crcs

    # the edited header with the tables' CRC its edited tables give (as another machine writes it)
    edited = restamp_crcs({rel: edit(files[rel])}, "mmst_table2")[rel]
    for r, text in files.items():
        (tmp_path / r).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / r).write_text(edited if r == rel else text)
    return tmp_path


def _first_float_literal(text: str) -> str:
    import re

    return re.search(r"(?<=\{ )0\.\d+f", text).group()


def _bump_hash(text: str) -> str:
    """Change one hex digit of the spec hash in the #define (digits there are not numbers)."""
    i = text.index('SHA256 "') + len('SHA256 "') + 5
    return text[:i] + ("1" if text[i] != "1" else "2") + text[i + 1:]


HEADER = "mmst_table2/mmst_table2.h"
JSON = "mmst_table2/mmst_table2.json"


def _rtol(rtol: float):
    """The judge of `rolldesign check --rtol R` (every float within R of its own magnitude)."""
    from rolldesign.emit.golden import compare

    def judge(rel, on_disk, expected):
        c = compare(rel, on_disk, expected, None, rtol=rtol)
        return None if c.same else (c.structure or c.moved[0].text())
    return judge


@pytest.mark.parametrize("what, edit, stale_at_rtol", [
    # a float literal (f suffix) in its last digits: a platform's rounding
    ("float in last digit", lambda t, x: t.replace(x, x[:-2] + str((int(x[-2]) + 1) % 10) + "f", 1), {1e-6: False}),
    ("float by 1 %", lambda t, x: t.replace(x, repr(float(x[:-1]) * 1.01) + "f", 1), {1e-6: True, 0.1: False}),
    ("f suffix dropped", lambda t, x: t.replace(x, x[:-1], 1), {0.5: True}),
    ("an integer (a dimension)", lambda t, x: t.replace("#define MMST_TABLE2_N_MODELS 8", "#define MMST_TABLE2_N_MODELS 9"),
     {0.5: True}),
    ("a digit inside an identifier", lambda t, x: t.replace("MMST_TABLE2_N_MODELS", "MMST_TABLE3_N_MODELS"), {0.5: True}),
    ("a digit of the hash", lambda t, x: _bump_hash(t), {0.5: True}),
    ("a word", lambda t, x: t.replace("row-major", "col-major", 1), {0.5: True}),
])
def test_rtol_compares_only_float_literals_of_the_header(tmp_path, emitted, what, edit, stale_at_rtol):
    x = _first_float_literal(emitted[HEADER])
    out = _on_disk(tmp_path, emitted, HEADER, lambda t: edit(t, x))
    assert (out / HEADER).read_text() != emitted[HEADER], what
    assert [s.rel for s in check_artifacts(emitted, out)] == [HEADER]  # byte-exact by default
    for rtol, stale in stale_at_rtol.items():
        got = check_artifacts(emitted, out, judge=_rtol(rtol))
        assert bool(got) == stale, (what, rtol, got)
        if stale:
            assert got[0].reason.startswith("differs: ")


@pytest.mark.parametrize("what, edit, stale_at_rtol", [
    ("float in last digits", lambda d: d["vehicle"].update(mass_kg=math.nextafter(1300.0, 2000.0)), {1e-12: False}),
    ("float by 1 %", lambda d: d["vehicle"].update(mass_kg=1313.0), {1e-3: True, 0.02: False}),
    ("an integer count", lambda d: d["grid"].update(n_models=9), {0.5: True}),
    ("int becomes float", lambda d: d["grid"].update(n_models=8.0), {0.5: True}),
    ("a string", lambda d: d["spec"].update(file="other.yaml"), {0.5: True}),
    ("a key", lambda d: d["vehicle"].update(extra=1.0), {0.5: True}),
])
def test_rtol_compares_only_floats_of_the_json(tmp_path, emitted, what, edit, stale_at_rtol):
    import json

    def change(text):
        d = json.loads(text)
        edit(d)
        return json.dumps(d, sort_keys=True, indent=2) + "\n"

    out = _on_disk(tmp_path, emitted, JSON, change)
    assert [s.rel for s in check_artifacts(emitted, out)] == [JSON]
    for rtol, stale in stale_at_rtol.items():
        got = check_artifacts(emitted, out, judge=_rtol(rtol))
        assert bool(got) == stale, (what, rtol, got)


def test_rtol_via_the_cli(tmp_path):
    spec = reduced(tmp_path)
    out = tmp_path / "gen"
    assert cli("synth", spec, "--out", out).exit_code == 0
    import numpy as np

    from rolldesign.emit.cformat import c_float

    from .helpers import restamp_crcs

    # the tables (mmst_table2.c, the default split layout) and the header that states their CRC
    h, c = out / HEADER, out / HEADER.replace(".h", ".c")
    x = _first_float_literal(c.read_text())  # a ZOH literal: the next float32 is noise, two ulps are not
    one_ulp = c_float(float(np.nextafter(np.float32(x[:-1]), np.float32(2))), "float")
    two_ulps = c_float(float(np.nextafter(np.nextafter(np.float32(x[:-1]), np.float32(2)), np.float32(2))), "float")
    text = {HEADER: h.read_text(), "c": c.read_text()}

    def write(lit):  # the moved table, and the CRCs (in both files) that it gives
        unit = restamp_crcs({HEADER: text[HEADER], str(c): text["c"].replace(x, lit, 1)}, "mmst_table2")
        h.write_text(unit[HEADER])
        c.write_text(unit[str(c)])

    write(two_ulps)
    r = cli("check", spec, "--out", out)
    assert r.exit_code == 1 and "mmst_table2_bank_ad" in r.output and "(closed_form)" in r.output
    write(one_ulp)
    assert cli("check", spec, "--out", out).exit_code == 0
    assert cli("check", spec, "--out", out, "--exact").exit_code == 1
    assert cli("check", spec, "--out", out, "--rtol", "1e-5").exit_code == 0
    assert cli("check", spec, "--out", out, "--rtol", "1e-12").exit_code == 1
    r = cli("check", spec, "--out", out, "--rtol", "-1")
    assert r.exit_code == 2  # typer's own usage error for a negative tolerance
    r = cli("check", spec, "--out", out, "--rtol", "1e-5", "--exact")
    assert r.exit_code == 2 and "contradict" in r.output


def test_input_errors_found_by_a_design_stage_name_the_file_and_line(tmp_path):
    p = tmp_path / "lmi_bus.yaml"
    p.write_text(spec_text("lmi_bus", no_design=True, overrides={
        "sliding_mode": {"poles": [[-16, 2], [-16, 3], [-600, 2], [-600, -2]]}}))
    line = p.read_text().splitlines().index("  poles:") + 1
    r = cli("synth", p, "--out", tmp_path / "out")
    assert r.exit_code == 2 and not (tmp_path / "out").exists()
    assert r.output == (f"error: {p}:{line}: sliding_mode.poles: complex poles must come in conjugate pairs: "
                        "-16+2i has no conjugate\n")


def test_a_nan_reaching_the_design_is_a_design_error_naming_the_point(tmp_path, monkeypatch):
    """The last gate (design.check_finite): a NaN in any emitted number is exit 3, never exit 70."""
    import dataclasses

    import numpy as np

    from rolldesign.design import compose as design_mod
    from rolldesign.errors import DesignError

    real = design_mod.synthesize_bank

    def poisoned(spec, veh, points):
        bank = real(spec, veh, points)
        m = bank.models[2]
        bad = dataclasses.replace(m, bd=np.array([[np.nan], [0.0]]))
        return dataclasses.replace(bank, models=bank.models[:2] + (bad,) + bank.models[3:])

    monkeypatch.setattr(design_mod, "synthesize_bank", poisoned)
    from rolldesign.spec.loader import load_spec_text

    ls = load_spec_text(spec_text("mmst_table2", no_design=True, no_sliding=True), "x.yaml")
    with pytest.raises(DesignError) as exc:
        design_mod.design(ls.spec, source_name="x.yaml")
    assert "[estimator]" in exc.value.format() and "h=0.6 k=36000 c=5000" in exc.value.format()


def test_design_speed_at_the_simulator_floor_is_a_spec_error_with_its_line(tmp_path):
    from rolldesign.spec.loader import load_spec_text
    from rolldesign.errors import SpecError

    text = spec_text("mmst_table2", overrides={"design": {"speeds_mps": [34.4, 0.5]}})
    with pytest.raises(SpecError) as exc:
        load_spec_text(text, "x.yaml")
    line = 1 + next(i for i, ln in enumerate(text.splitlines()) if ln.strip() == "- 0.5")
    assert exc.value.format() == (f"error: x.yaml:{line}: design.speeds_mps[1]: must exceed 1 m/s (the single-track "
                                  "model (3) is singular at standstill), got 0.5")

"""How verify evaluates its IPOPT refinement (`run_verify(nlp=...)`): the NLP shared by every grid
point (plant as parameters) gives the same bits compiled and in casadi's virtual machine, leaves
no file behind, falls back when compiling fails, and stays within rounding of the per-point NLP
of before (the benchmark's baseline)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import rolldesign.analysis.verify as verify_mod
from rolldesign.analysis.verify import c_compiler, run_verify
from rolldesign.errors import RolldesignError

from .helpers import design_for

# Two grid points with the same law: one compiled NLP serves both (the plant is a parameter).
OVER = {"uncertainty": {"cg_height_m": [0.6, 0.85]},
        "verify": {"intervals": 75, "smoothing_mps2": [1.0, 0.3], "starts": ["design_worst"],
                   "controllers": ["proportional", "none"]}}


def _key(res):
    return [(c.controller, c.peak_ltr, c.delta_rad.tobytes(), tuple((a.status, a.iterations) for a in c.attempts))
            for c in res.cases]


@pytest.fixture(scope="module")
def small():
    return design_for("mmst_table2", overrides=OVER)


def _need_cc():
    if c_compiler() is None:
        if os.environ.get("CI") == "true":
            pytest.fail("CI must have a C compiler (cc or gcc) for verify's compiled NLP")
        pytest.skip("no C compiler (cc or gcc) on PATH")


@pytest.mark.slow
def test_compiled_and_virtual_machine_give_the_same_bits(small, monkeypatch, tmp_path):
    _need_cc()
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    verify_mod._shared_nlp.cache_clear()
    compiled = run_verify(small, nlp="compiled")
    assert os.getcwd() == str(work) and list(work.iterdir()) == []  # no generated C, no library left
    # The cold- and warm-start solvers compiled one object, kept in the cache for the next process.
    assert [p.suffix for p in (tmp_path / "cache" / "rolldesign" / "jit").iterdir()] == [".o"]
    verify_mod._shared_nlp.cache_clear()
    assert _key(run_verify(small, nlp="compiled")) == _key(compiled)  # from the cached object
    # auto below the compile threshold: the same shared NLP, interpreted.
    verify_mod._shared_nlp.cache_clear()
    monkeypatch.setattr(verify_mod, "c_compiler", lambda: None)
    vm = run_verify(small, nlp="auto")
    assert _key(vm) == _key(compiled)
    assert not any("compil" in w for w in vm.warnings)


@pytest.mark.slow
def test_the_per_point_nlp_agrees_to_rounding(small):
    shared = run_verify(small, nlp="auto")
    per_point = run_verify(small, nlp="interpreted")
    for a, b in zip(shared.cases, per_point.cases):
        # Derivatives round differently; the local optimum IPOPT reaches is the same here.
        assert a.peak_ltr == pytest.approx(b.peak_ltr, rel=2e-3), a.controller
        assert a.design_peak_ltr == b.design_peak_ltr


@pytest.mark.slow
def test_a_failing_compiler_falls_back_with_a_warning(small, monkeypatch, tmp_path):
    script = tmp_path / "broken-cc"
    script.write_text("#!/bin/sh\necho 'broken-cc: cannot compile' >&2\nexit 1\n")
    script.chmod(0o755)
    verify_mod._shared_nlp.cache_clear()
    monkeypatch.setattr(verify_mod, "c_compiler", lambda: str(script))
    monkeypatch.setattr(verify_mod, "_COMPILE_WORK", 0)  # compile even this small run
    res = run_verify(small, nlp="auto")
    assert any("compiling the NLP" in w and "virtual machine" in w for w in res.warnings)
    verify_mod._shared_nlp.cache_clear()
    monkeypatch.setattr(verify_mod, "c_compiler", lambda: None)
    assert _key(run_verify(small, nlp="auto")) == _key(res)
    verify_mod._shared_nlp.cache_clear()
    monkeypatch.setattr(verify_mod, "c_compiler", lambda: str(script))
    with pytest.raises(RuntimeError):
        run_verify(small, nlp="compiled")
    verify_mod._shared_nlp.cache_clear()


def test_bad_nlp_arguments(small, monkeypatch):
    with pytest.raises(ValueError, match="nlp must be"):
        run_verify(small, nlp="fast")
    monkeypatch.setattr(verify_mod, "c_compiler", lambda: None)
    with pytest.raises(RolldesignError, match="no C compiler"):
        run_verify(small, nlp="compiled")


def test_the_shared_parameters_are_the_plant(small):
    """q holds the kernel's structurally nonzero coefficients of each point, then the law's scalars."""
    from rolldesign.sim.kernel import _PACKED, plant_table

    plants = plant_table(small.vehicle, [p.params for p in small.points])
    for row in range(len(small.points)):
        q = verify_mod._q_values(plants, row, mass_kg=small.vehicle.m, threshold=4.0, ltr_on_level=None,
                                 umax=float("inf"))
        assert len(q) == len(_PACKED) + 4
        assert np.array_equal(q[:len(_PACKED)], plants.packed[row])
        assert list(q[len(_PACKED):]) == [small.vehicle.m, 4.0, 0.0, 0.0]


def test_the_compiler_front_end_caches_compile_steps_only(tmp_path):
    from rolldesign.analysis import jitcc

    assert jitcc._compile_step(["-O1", "-fPIC", "-c", "a.c", "-o", "a.o"]) == (3, 5)
    assert jitcc._compile_step(["a.o", "-o", "a.so", "-shared"]) is None  # a link: passed through
    _need_cc()
    src = tmp_path / "f.c"
    src.write_text("double f(double x) { return x * x; }\n")
    cache = tmp_path / "cache"
    cc = c_compiler()
    assert jitcc.main([str(cache), cc, "-O1", "-fPIC", "-c", str(src), "-o", str(tmp_path / "a.o")]) == 0
    assert jitcc.main([str(cache), cc, "-O1", "-fPIC", "-c", str(src), "-o", str(tmp_path / "b.o")]) == 0
    assert (tmp_path / "a.o").read_bytes() == (tmp_path / "b.o").read_bytes()
    assert len(list(cache.iterdir())) == 1
    src.write_text("double f(double x) { return x + x; }\n")  # another source: another object
    assert jitcc.main([str(cache), cc, "-O1", "-fPIC", "-c", str(src), "-o", str(tmp_path / "c.o")]) == 0
    assert len(list(cache.iterdir())) == 2
    # A failing compile is reported and stores nothing.
    src.write_text("this is not C\n")
    assert jitcc.main([str(cache), cc, "-c", str(src), "-o", str(tmp_path / "d.o")]) != 0
    assert len(list(cache.iterdir())) == 2

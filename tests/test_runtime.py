"""The reference C runtime (runtime/) against the Python design: the compile matrix (gcc, clang,
g++ as C++, arm-none-eabi-gcc for a Cortex-M4), bit-for-bit equivalence with
``estimator.run_bank(..., dtype=np.float32)`` on simulated elk tests, the closed loop, two
vehicles in one image, the header checks, the sliding-mode entry point, and the API contract.

Tolerances (stated once, used below):

- Selected model, model states, costs I and J: bit-identical to ``run_bank(dtype=float32)``.
  Both do the same IEEE single operations in the same order, one rounding each, no FMA.
- Brake force of the proportional law: bit-identical to the float32 law
  ``float32(GAIN_SIGN*gain) * float32(a_y)``, and within ``2**-23 * |u|`` of the float64 law
  with the design's unrounded gain on the same (float32-read) a_y: one rounding of the gain to
  float32 (<= 2**-24 relative) plus one rounding of the product (<= 2**-24).
- The plausibility gate's status of every sample: identical (the open-loop elk traces at the
  steering limit roll the uncontrolled linear model past 0.6 rad, the default bound, near their
  end: those samples are rejected in C and in Python alike). The gate, the renormalisation and
  the brake limit have their own tests in tests/test_runtime_safety.py.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from rolldesign.emit.cformat import c_float
from rolldesign.emit.tablecrc import c_hex32, group_crcs
from rolldesign.design.estimator import run_bank
from rolldesign.model.vehicle import RollParams, single_track, yaw_moment_input

from .test_runtime_support import (
    ARM_FLAGS, EXAMPLES, RUNTIME, RUNTIME_C, WARN, WARN_CXX, build_runtime_lib, c_sources, gain_table,
    bundled_design, make_design, open_loop_trace, proportional_reference, require_tool, run, spec_dict,
    with_infeasible, write_header,
)

U_RTOL = 2.0**-23  # proportional law, float32 against float64 (see the module docstring)


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def gen(tmp_path_factory) -> Path:
    """Generated headers of this module, from the full designs of the committed specs:
    mmst_table2 (gains; model 7, the initial one, marked infeasible so that gain_feasible has a
    0) and lmi_bus (one model, gain and sliding-mode section)."""
    out = tmp_path_factory.mktemp("generated")
    write_header(with_infeasible(bundled_design("mmst_table2"), (7,)), out)
    write_header(bundled_design("lmi_bus"), out)
    return out


def _compile_host(cc: str, out: Path, sources: list, includes: list, *, cxx: bool = False, extra=()) -> Path:
    flags = WARN_CXX if cxx else WARN
    run([cc, *flags, "-O2", *extra, *(f"-I{i}" for i in includes), *sources, "-o", out])
    return out


# --------------------------------------------------------------------------- compile matrix
HOST_COMPILERS = [("gcc", False), ("clang", False), ("g++", True)]


@pytest.mark.parametrize("cc,cxx", HOST_COMPILERS, ids=[c for c, _ in HOST_COMPILERS])
@pytest.mark.slow
def test_host_compile_matrix_example_and_contract(cc, cxx, gen, tmp_path):
    """Runtime + the minimal example + the contract test compile warning-free (-Werror) with
    each host compiler, and run: the contract test passes, the example prints one line per
    sample with the selection in range."""
    exe = require_tool(cc)
    inc = [RUNTIME, EXAMPLES, gen / "mmst_table2"]
    tables = c_sources(gen / "mmst_table2")  # mmst_table2.c (split layout), or nothing
    contract = _compile_host(exe, tmp_path / "contract", [RUNTIME / "test" / "rd_contract_test.c", RUNTIME_C,
                                                          *tables], inc,
                             cxx=cxx, extra=['-DRD_TEST_HEADER="mmst_table2.h"', "-DRD_TEST_P=mmst_table2",
                                             "-DRD_TEST_PU=MMST_TABLE2"])
    p = run([contract])
    assert re.search(r"rd_contract_test: \d+ checks, 0 failed", p.stdout), p.stdout
    example = _compile_host(exe, tmp_path / "example",
                            [EXAMPLES / "host_main.c", EXAMPLES / "rollover_controller.c", RUNTIME_C, *tables], inc,
                            cxx=cxx)
    p = subprocess.run([example], input="0.1 0.0\n6.0 0.01\n-7.5 -0.02\n", capture_output=True, text=True, check=True)
    lines = [ln.split() for ln in p.stdout.splitlines()]
    assert len(lines) == 3 and all(0 <= int(ln[0]) < 8 for ln in lines)
    assert float(lines[0][2]) == 0.0 and float(lines[1][2]) > 0.0 > float(lines[2][2])  # sign of u follows a_y


def test_double_build_compiles_with_every_host_compiler(tmp_path):
    """-DRD_REAL_IS_DOUBLE=1 against a double header, strict warnings, C and C++."""
    d = spec_dict("mmst_table2")
    d["output"] = {"c_scalar": "double"}
    h = write_header(make_design(d), tmp_path)
    for cc, cxx in HOST_COMPILERS:
        exe = require_tool(cc)
        _compile_host(exe, tmp_path / f"ex_{cc}", [EXAMPLES / "host_main.c", EXAMPLES / "rollover_controller.c",
                                                   RUNTIME_C, *c_sources(h)], [RUNTIME, EXAMPLES, h.parent], cxx=cxx,
                      extra=["-DRD_REAL_IS_DOUBLE=1"])


def test_arm_cortex_m4_compile_and_size(gen, tmp_path):
    """arm-none-eabi-gcc for a Cortex-M4F (hard float, fpv4-sp-d16, -O2, strict warnings): the
    runtime and the example compile, a complete image links with newlib's nosys stubs, and the
    runtime uses no double arithmetic, no libm call and no fused multiply-add."""
    cc = require_tool("arm-none-eabi-gcc")
    size = require_tool("arm-none-eabi-size")
    objdump = require_tool("arm-none-eabi-objdump")
    inc = [f"-I{RUNTIME}", f"-I{EXAMPLES}", f"-I{gen / 'mmst_table2'}"]
    objs = []
    for src in (RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "firmware_main.c",
                *c_sources(gen / "mmst_table2")):
        o = tmp_path / (src.stem + ".o")
        run([cc, *WARN, *ARM_FLAGS, *inc, "-c", src, "-o", o])
        objs.append(o)
    # GNU C mode too: GCC contracts a*b+c into VFMA there by default; the runtime turns it off.
    o_gnu = tmp_path / "runtime_gnu11.o"
    run([cc, "-std=gnu11", "-Wall", "-Wextra", "-Werror", *ARM_FLAGS, f"-I{RUNTIME}", "-c", RUNTIME_C, "-o", o_gnu])
    elf = tmp_path / "fw.elf"
    run([cc, *ARM_FLAGS, "--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections", *objs, "-o", elf])
    p = run([size, objs[0], elf])
    rows = {Path(ln.split()[-1]).name: [int(v) for v in ln.split()[:3]] for ln in p.stdout.splitlines()[1:]}
    text, data, bss = rows["rolldesign_runtime.o"]
    assert data == 0 and bss == 0, "the runtime must have no static data"
    assert 0 < text < 8192
    nm = require_tool("arm-none-eabi-nm")
    for obj in (objs[0], o_gnu):
        dis = run([objdump, "-d", obj]).stdout
        assert not re.search(r"\bv(fma|fms|fnma|fnms)\.", dis), "fused multiply-add breaks bit equality"
        assert not re.search(r"\.f64\b", dis), "double arithmetic on a single-precision FPU"
        # No libm, no soft-float helpers: at most the memset GCC may emit for rd_reset's loop.
        undefined = set(run([nm, "-u", obj]).stdout.split()) - {"U"}
        assert undefined <= {"memset", "memcpy"}, undefined


def test_makefile_builds_the_example(gen, tmp_path):
    """runtime/Makefile (a convenience for integrators): host contract test and Cortex-M4 image."""
    import shutil

    if shutil.which("make") is None:  # not a compiler of the matrix: .ci/run does not install make
        pytest.skip("make not installed (apt-get install make)")
    require_tool("gcc")
    require_tool("arm-none-eabi-gcc")
    p = run(["make", "-C", RUNTIME, "host", "arm", f"GEN={gen / 'mmst_table2'}", f"BUILD={tmp_path / 'build'}",
             "CC=gcc"])
    assert "0 failed" in p.stdout and "fw.elf" in p.stdout
    assert not (RUNTIME / "build").exists()


# --------------------------------------------------------------------------- equivalence
BANK_VARIANTS = {
    # The spec as committed: p = 2, no forgetting, no tie tolerance, hysteresis or dwell.
    "table2": {},
    # p = 1, forgetting, an explicit initial model.
    "p1_forgetting": {"error_norm_power": 1, "forgetting_factor_per_s": 2.0,
                      "initial_model": {"policy": "index", "index": 3}},
    # Tie tolerance, hysteresis and dwell all active. The tie tolerance is a float32 value
    # (2^-24): switch_decision adds it in float64 to the float32 minimum (see docs/firmware.md).
    "tie_hysteresis_dwell": {"tie_tolerance": 2.0**-24, "hysteresis": 1e-7, "min_dwell_time_s": 0.02},
}

# True vehicles: on the grid (0.5, 0.7, 0.85) and off it (0.62, 0.9 above the top), and a
# softer suspension than any bank model; noisy sensors (seeded) and a roll-angle bias.
TRACES = {
    "h0.50": dict(h=0.50, k=36000.0, noise=False),
    "h0.62_noise": dict(h=0.62, k=36000.0, noise=True),
    "h0.70_noise": dict(h=0.70, k=36000.0, noise=True, seed=3),
    "h0.85_noise_bias": dict(h=0.85, k=36000.0, noise=True, bias=2e-3),
    "h0.90_soft_25mps": dict(h=0.90, k=30000.0, noise=True, speed=25.0),
}


@functools.lru_cache(maxsize=None)
def _trace(key: str):
    t = TRACES[key]
    des = bundled_design("mmst_table2")
    noise = t["noise"]
    return open_loop_trace(des.vehicle, RollParams(t["h"], t["k"], 5000.0), speed_mps=t.get("speed", 34.4),
                           ts=des.bank.sample_time_s, duration_s=4.0, amplitude_deg=90.0,
                           noise_ay=0.05 if noise else 0.0, noise_phi=2e-4 if noise else 0.0,
                           bias_phi=t.get("bias", 0.0), seed=t.get("seed", 1))


@pytest.fixture(scope="module")
def variant_libs(tmp_path_factory):
    cache = {}

    def get(name):
        if name not in cache:
            d = spec_dict("mmst_table2")
            d["name"] = f"v_{name}"
            d["estimator"].update(BANK_VARIANTS[name])
            des = with_infeasible(make_design(d, gains=bundled_design("mmst_table2").gains), (2,))
            out = tmp_path_factory.mktemp(name)
            cache[name] = (des, build_runtime_lib(write_header(des, out), out))
        return cache[name]

    return get


@pytest.mark.parametrize("trace", list(TRACES))
@pytest.mark.parametrize("variant", list(BANK_VARIANTS))
def test_c_runtime_equals_python_estimator_float32(variant, trace, variant_libs):
    des, lib = variant_libs(variant)
    ay, phi = _trace(trace)
    c = lib.run(ay, phi)
    ref = run_bank(des.bank, ay, phi, dtype=np.float32)
    # The selected sequence exactly, the gate's verdicts, and the internals bit for bit.
    np.testing.assert_array_equal(c["selected"], ref.selected)
    np.testing.assert_array_equal(c["status"], ref.status)
    assert c["rejected"] == np.count_nonzero(ref.status)
    np.testing.assert_array_equal(c["phi_model"], ref.phi_model.astype(np.float64))
    np.testing.assert_array_equal(c["cost_i"], ref.cost_i.astype(np.float64))
    np.testing.assert_array_equal(c["cost_j"], ref.cost_j.astype(np.float64))
    # Brake force: bitwise against the float32 law, 2^-23 relative against float64.
    u32 = proportional_reference(des, ref.selected, ay, np.float32, ref.status)
    u64 = proportional_reference(des, ref.selected, ay, np.float64, ref.status)
    np.testing.assert_array_equal(c["u"], u32.astype(np.float64))
    np.testing.assert_array_equal(c["active"], (u64 != 0).astype(np.int32))
    assert np.all(np.abs(c["u"] - u64) <= U_RTOL * np.abs(u64))
    # The trace exercises both sides of the activation threshold (switching: the next test).
    assert c["active"].any() and not c["active"].all()
    # The renormalised costs: none below 0, and the smallest at most the increment Ts |e|^p of a
    # model (the previous minimum's, whose shifted cost was 0).
    e = np.abs(np.asarray(phi, np.float32).astype(np.float64)[:, None] - c["phi_model"])
    inc = des.bank.sample_time_s * (e if des.bank.error_norm_power == 1 else e * e)
    assert np.all(c["cost_i"] >= 0.0) and np.all(c["cost_i"].min(axis=1) <= 1.001 * inc.max(axis=1))


def test_switching_rules_are_exercised_by_the_variants(variant_libs):
    """Guard against a vacuous variant: with tie tolerance, hysteresis and dwell the selection
    switches far less than without, on the same noisy trace."""
    ay, phi = _trace("h0.62_noise")
    n_switch = {}
    for name in ("table2", "tie_hysteresis_dwell"):
        des, lib = variant_libs(name)
        sel = lib.run(ay, phi)["selected"]
        n_switch[name] = int(np.count_nonzero(np.diff(sel)))
    assert n_switch["tie_hysteresis_dwell"] * 5 < n_switch["table2"]
    assert n_switch["tie_hysteresis_dwell"] >= 3
    des, _ = variant_libs("tie_hysteresis_dwell")
    assert des.bank.min_dwell_samples == 20 and des.bank.hysteresis > 0 and des.bank.tie_tolerance > 0


def test_double_build_equals_python_estimator_float64(tmp_path):
    """output.c_scalar: double with -DRD_REAL_IS_DOUBLE=1: bit-identical to run_bank in float64,
    and the brake force is exactly the float64 law (the header prints round-trip doubles)."""
    d = spec_dict("mmst_table2")
    d["name"] = "dbl"
    d["output"] = {"c_scalar": "double"}
    d["estimator"].update(BANK_VARIANTS["tie_hysteresis_dwell"])
    des = make_design(d, gains=bundled_design("mmst_table2").gains)
    lib = build_runtime_lib(write_header(des, tmp_path), tmp_path, double=True)
    for key in ("h0.62_noise", "h0.90_soft_25mps"):
        ay, phi = _trace(key)
        c = lib.run(ay, phi)
        ref = run_bank(des.bank, ay, phi, dtype=np.float64)
        np.testing.assert_array_equal(c["selected"], ref.selected)
        np.testing.assert_array_equal(c["status"], ref.status)
        np.testing.assert_array_equal(c["cost_j"], ref.cost_j)
        np.testing.assert_array_equal(c["phi_model"], ref.phi_model)
        a = np.asarray(ay, dtype=np.float64)
        thr = des.gains.activation_threshold_mps2
        u = np.where((np.abs(a) > thr) & (ref.status == 0), gain_table(des)[ref.selected] * a, 0.0)
        np.testing.assert_array_equal(c["u"], u)


def test_host_example_program_reads_a_trace_and_matches_python(gen, tmp_path):
    """The example's host driver (runtime/examples/host_main.c) on an elk trace with a few bad
    sensor samples (the issue's spikes, NaN, inf): the printed selection and brake force are
    the Python estimator's and the float32 law's, rollover_tick returns 0 on each bad sample and
    counts it."""
    exe = _compile_host(require_tool("gcc"), tmp_path / "example",
                        [EXAMPLES / "host_main.c", EXAMPLES / "rollover_controller.c", RUNTIME_C,
                         *c_sources(gen / "mmst_table2")],
                        [RUNTIME, EXAMPLES, gen / "mmst_table2"])
    ay, phi = (np.array(v) for v in _trace("h0.62_noise"))
    bad = {1200: (3.2e3, None), 1800: (None, 1e4), 2100: (float("nan"), None), 2500: (None, float("-inf"))}
    for k, (a, f) in bad.items():
        ay[k] = ay[k] if a is None else a
        phi[k] = phi[k] if f is None else f
    text = "".join(f"{float(a)!r} {float(p)!r}\n" for a, p in zip(ay, phi))
    out = subprocess.run([exe], input=text, capture_output=True, text=True, check=True).stdout.split()
    got = np.array(out, dtype=np.float64).reshape(-1, 4)
    des = bundled_design("mmst_table2")
    ref = run_bank(des.bank, ay, phi, dtype=np.float32)
    assert all(ref.status[k] != 0 for k in bad)
    np.testing.assert_array_equal(got[:, 0].astype(int), ref.selected)
    np.testing.assert_array_equal(got[:, 1].astype(np.float32), np.array([m.point.params.h for m in des.bank.models],
                                                                         dtype=np.float32)[ref.selected])
    np.testing.assert_array_equal(got[:, 2].astype(np.float32),  # %.9g: exact for float
                                  proportional_reference(des, ref.selected, ay, np.float32, ref.status))
    np.testing.assert_array_equal(got[:, 3], np.cumsum(ref.status != 0))


# --------------------------------------------------------------------------- closed loop
class PythonController:
    """The Python closed loop's controller: ``controllers.FirmwareController`` (rd_step in numpy:
    the gate, the bank one sample at a time, the proportional law, the brake limit) in
    ``dtype``."""

    def __init__(self, des, dtype):
        from rolldesign.sim.controllers import FirmwareController

        self.fw = FirmwareController(des, dtype=dtype)

    def step(self, ay: float, phi: float) -> tuple[int, float]:
        o = self.fw.step(ay, phi)  # float32: the rounding of the firmware's read
        return o.selected, float(o.brake_force_n)


def _closed_loop(des, true: RollParams, speed: float, controller_step):
    """The project's closed-loop simulator (rolldesign.sim.closedloop.simulate: RK4, controller
    sampled and held, braking speed dynamics) on the spec's elk at the steering limit, with the
    estimator-and-law ``controller_step(a_y, phi) -> (selected, u)`` fed seeded noisy sensors."""
    from rolldesign.sim.closedloop import simulate
    from rolldesign.sim.maneuvers import steering_wheel_deg

    spec = des.spec
    elk = spec.maneuvers["elk"]
    amp, ratio = spec.limits.max_steering_wheel_angle_deg, spec.vehicle.steering_ratio
    rng = np.random.default_rng(11)
    rec = {"ay": [], "phi": [], "sel": [], "u": []}

    def control(t, x, v, a_y):
        ay_m, phi_m = a_y + 0.05 * rng.standard_normal(), x[3] + 2e-4 * rng.standard_normal()
        sel, u = controller_step(ay_m, phi_m)
        for k, val in zip(rec, (ay_m, phi_m, sel, u)):
            rec[k].append(val)
        return u

    res = simulate(des.vehicle, true, speed_mps=speed,
                   steering=lambda t: float(np.deg2rad(steering_wheel_deg(elk, np.array([t]), amp)[0])) / ratio,
                   controller=control, duration_s=3.5, time_step_s=des.bank.sample_time_s,
                   speed_dynamics="braking", max_brake_force_n=spec.controller.max_brake_force_n)
    out = {k: np.array(v) for k, v in rec.items()}
    out.update(x=res.x, v=res.v, ltr=res.ltr, applied_u=res.u)
    return out


@pytest.mark.parametrize("h", [0.62])  # off the grid
@pytest.mark.slow
def test_closed_loop_python_plant_with_c_controller(h, variant_libs):
    """The Python plant (rolldesign.sim.closedloop.simulate) driven by the C controller step by step
    reproduces the Python closed loop with the float32 reference controller bit for bit (every
    state, speed, LTR, brake force and selection), and the float64 controller's closed loop to
    within a peak-|LTR| difference of 1e-6 (selection timing may differ by a sample where two
    costs are within float32 rounding)."""
    des, lib = variant_libs("table2")
    true = RollParams(h, 36000.0, 5000.0)
    lib.init()
    c = _closed_loop(des, true, 34.4, lambda a, p: lib.step(a, p)[:2])
    p32 = _closed_loop(des, true, 34.4, PythonController(des, np.float32).step)
    for k in ("sel", "u", "ay", "phi", "x", "v", "ltr", "applied_u"):
        np.testing.assert_array_equal(c[k], p32[k], err_msg=k)
    # The record the C controller saw, replayed through run_bank: the same selection.
    np.testing.assert_array_equal(run_bank(des.bank, c["ay"], c["phi"], dtype=np.float32).selected, c["sel"])
    assert np.max(np.abs(c["u"])) > 1000.0 and c["v"][-1] < c["v"][0] - 1.0  # the law brakes
    p64 = _closed_loop(des, true, 34.4, PythonController(des, np.float64).step)
    assert abs(np.max(np.abs(c["ltr"])) - np.max(np.abs(p64["ltr"]))) < 1e-6
    assert np.mean(c["sel"] == p64["sel"]) > 0.99


# --------------------------------------------------------------------------- two vehicles
def test_two_vehicles_in_one_image(gen, tmp_path):
    """Two generated headers with different prefixes and the runtime linked once: compile
    (strict, C and C++) and run together, each vehicle matching its own Python bank."""
    # The bus with a synthetic, non-zero gain (its designed gain is 0: K = 0 holds the limit).
    bus = make_design(spec_dict("lmi_bus"))
    inc = [RUNTIME, gen / "mmst_table2", write_header(bus, tmp_path).parent]
    ay1, phi1 = _trace("h0.62_noise")
    ay2, phi2 = _trace("h0.90_soft_25mps")
    text = "".join(f"{float(a)!r} {float(b)!r} {float(c)!r} {float(d)!r}\n" for a, b, c, d in zip(ay1, phi1, ay2, phi2))
    car = bundled_design("mmst_table2")
    r1 = run_bank(car.bank, ay1, phi1, dtype=np.float32)
    r2 = run_bank(bus.bank, ay2, phi2, dtype=np.float32)
    assert not r1.status.any() and r2.status.any()  # the soft car's trace rolls past 0.6 rad: rejected
    for cc, cxx in (("gcc", False), ("g++", True)):
        exe = _compile_host(require_tool(cc), tmp_path / f"two_{cc}",
                            [EXAMPLES / "two_vehicles.c", RUNTIME_C, *c_sources(*inc[1:])], inc, cxx=cxx)
        out = subprocess.run([exe], input=text, capture_output=True, text=True, check=True).stdout.split()
        got = np.array(out, dtype=np.float64).reshape(-1, 4).astype(np.float32)  # %.9g: exact for float
        np.testing.assert_array_equal(got[:, 0].astype(int), r1.selected)
        np.testing.assert_array_equal(got[:, 1], proportional_reference(car, r1.selected, ay1, np.float32, r1.status))
        np.testing.assert_array_equal(got[:, 2].astype(int), r2.selected)
        np.testing.assert_array_equal(got[:, 3], proportional_reference(bus, r2.selected, ay2, np.float32, r2.status))
    # The runtime object is linked once: its symbols appear once in the image.
    nm = subprocess.run(["nm", tmp_path / "two_gcc"], capture_output=True, text=True)
    if nm.returncode == 0:
        assert len(re.findall(r"\bT rd_step\b", nm.stdout)) == 1


# --------------------------------------------------------------------------- header checks
def _mutated_header(src: Path, dst_dir: Path, old: str, new: str) -> Path:
    dst_dir.mkdir(parents=True, exist_ok=True)
    text = src.read_text()
    assert old in text
    (dst_dir / src.name).write_text(text.replace(old, new))
    return dst_dir / src.name


def _compile_fails(cc: str, src: Path, includes: list, extra=()) -> str:
    p = subprocess.run([cc, *WARN, "-c", *extra, *(f"-I{i}" for i in includes), str(src), "-o", "/dev/null"],
                       capture_output=True, text=True)
    assert p.returncode != 0, "compilation should have failed"
    return p.stderr


def test_schema_version_mismatch_is_a_compile_error(gen, tmp_path):
    cc = require_tool("gcc")
    h = _mutated_header(gen / "mmst_table2" / "mmst_table2.h", tmp_path / "v2",
                        "#define MMST_TABLE2_SCHEMA_VERSION 1", "#define MMST_TABLE2_SCHEMA_VERSION 2")
    # With rolldesign_check.h: a readable #error.
    err = _compile_fails(cc, EXAMPLES / "rollover_controller.c", [RUNTIME, EXAMPLES, h.parent])
    assert "#error" in err and "SCHEMA_VERSION" in err
    # Without it, RD_CONFIG itself refuses (negative array size).
    tu = tmp_path / "bare.c"
    tu.write_text('#include "mmst_table2.h"\n#include "rolldesign_runtime.h"\n'
                  "const rd_config car = RD_CONFIG(mmst_table2, MMST_TABLE2);\n")
    err = _compile_fails(cc, tu, [RUNTIME, h.parent])
    assert "negative" in err or "RD_REQUIRE_" in err
    # And the unmodified header compiles.
    run([cc, *WARN, "-c", f"-I{RUNTIME}", f"-I{gen / 'mmst_table2'}", tu, "-o", tmp_path / "bare.o"])


def test_scalar_type_and_capacity_mismatch_are_compile_errors(gen):
    cc = require_tool("gcc")
    inc = [RUNTIME, EXAMPLES, gen / "mmst_table2"]
    err = _compile_fails(cc, EXAMPLES / "rollover_controller.c", inc, extra=["-DRD_REAL_IS_DOUBLE=1"])
    assert "scalar type" in err
    err = _compile_fails(cc, EXAMPLES / "rollover_controller.c", inc, extra=["-DRD_MAX_MODELS=4"])
    assert "RD_MAX_MODELS" in err


# --------------------------------------------------------------------------- sliding mode
@dataclasses.dataclass(frozen=True)
class SmTables:
    """One sliding-mode table as the runtime sees it: surface, equivalent (M, V, 4) and
    switching gain (M, V) per bank model and design speed (a robust table repeats its one S and
    G), the design speeds and their inverses, Delta, brake force per input unit."""

    speeds: np.ndarray
    inverse: np.ndarray
    surface: np.ndarray
    equivalent: np.ndarray
    switching_gain: np.ndarray
    boundary_layer: float
    brake_force_per_input: float
    inverse_speed: bool

    def as_float32(self) -> "SmTables":
        """The table as the float header holds it (every number rounded to float)."""
        f = lambda z: np.asarray(z, np.float32).astype(np.float64)  # noqa: E731
        return dataclasses.replace(self, speeds=f(self.speeds), inverse=f(self.inverse), surface=f(self.surface),
                                   equivalent=f(self.equivalent), switching_gain=f(self.switching_gain),
                                   boundary_layer=float(f(self.boundary_layer)),
                                   brake_force_per_input=float(f(self.brake_force_per_input)))

    def robust(self) -> "SmTables":
        """A robust-shaped table from this one: the first entry's S and G for every entry."""
        return dataclasses.replace(self, surface=np.broadcast_to(self.surface[0, 0], self.surface.shape).copy(),
                                   switching_gain=np.full_like(self.switching_gain, self.switching_gain[0, 0]))


def _constructed_tables(des, speeds, inverse_speed) -> SmTables:
    """Tables built here, independent of rolldesign.design.slidingmode: K by pole placement, P from
    (A-BK)^T P + P (A-BK) = -I normalised to B^T P B = 1, input the yaw moment (B_M)."""
    veh = des.vehicle
    b = yaw_moment_input(veh)[:, None]
    m, v = len(des.bank.models), len(speeds)
    surf, eq, gain = np.zeros((m, v, 4)), np.zeros((m, v, 4)), np.zeros((m, v))
    for i, bm in enumerate(des.bank.models):
        for j, spd in enumerate(speeds):
            a = single_track(veh, bm.point.params, spd).a
            k = scipy.signal.place_poles(a, b, [-16 + 2j, -16 - 2j, -30 + 2j, -30 - 2j]).gain_matrix
            p = scipy.linalg.solve_continuous_lyapunov((a - b @ k).T, -np.eye(4))
            p = p / float(b[:, 0] @ p @ b[:, 0])
            btp = (b.T @ p)[0]
            surf[i, j], eq[i, j] = btp, -(btp @ a)
            gain[i, j] = np.linalg.norm(btp) * 0.1 + 0.2
    sp = np.asarray(speeds, dtype=np.float64)
    return SmTables(sp, 1.0 / sp, surf, eq, gain, 0.05, -2.0 / veh.t, inverse_speed)


def _design_tables(smd, table, n_models) -> SmTables:
    """The tables of a rolldesign.design.slidingmode design, in the runtime's shape."""
    get = lambda f: np.array([[getattr(table.point(i, j), f) for j in range(table.n_speeds)]  # noqa: E731
                              for i in range(n_models)])
    sp = np.asarray(smd.speeds_mps, dtype=np.float64)
    return SmTables(sp, 1.0 / sp, get("s_row"), get("eq_row"), get("switching_gain"), float(smd.boundary_layer),
                    float(smd.brake_force_per_input), smd.speed_interpolation == "linear_in_inverse_speed")


def _sm_standin(name: str, t: SmTables) -> str:
    """A stand-in for the header's sliding-mode section (rolldesign/emit/templates/sliding.h.j2:
    the same names and shapes, float literals as the emitter writes them), for a header whose
    spec has no sliding-mode design; the robust table takes the first entry's S and G."""
    P, p = name.upper(), name
    lit = lambda z: c_float(z, "float")  # noqa: E731
    row = lambda r: "{" + ", ".join(lit(z) for z in r) + "}"  # noqa: E731
    arr3 = lambda a: ",\n".join("  {" + ", ".join(row(r) for r in m) + "}" for m in a)  # noqa: E731
    n = len(t.speeds)
    # the header (without a sliding-mode design) defines these as 0: replaced here
    undef = [f"#undef {P}_{m}" for m in ("SM_N_SPEEDS", "SM_BRAKE_FORCE_PER_INPUT", "SM_BOUNDARY_LAYER",
                                         "SM_INTERP_INVERSE_SPEED", "SM_ROBUST_SWITCHING_GAIN",
                                         "SM_CRC32", "SM_ROBUST_CRC32")]
    # the tables' CRC-32 as the emitter computes it (rolldesign.emit.tablecrc), over these tables
    f32 = lambda a: np.asarray(a, dtype=np.float64).astype(np.float32)  # noqa: E731
    crc = group_crcs({"sm_speed_mps": f32(t.speeds), "sm_inverse_speed": f32(t.inverse),
                      "sm_s_row": f32(t.surface), "sm_eq_row": f32(t.equivalent),
                      "sm_switching_gain_table": f32(t.switching_gain), "sm_robust_s_row": f32(t.surface[0, 0]),
                      "sm_robust_eq_row": f32(t.equivalent)})
    return "\n".join([
        *undef,
        f"#define {P}_SM_N_SPEEDS {n}u",
        f"#define {P}_SM_BRAKE_FORCE_PER_INPUT ({lit(t.brake_force_per_input)})",
        f"#define {P}_SM_BOUNDARY_LAYER ({lit(t.boundary_layer)})",
        f"#define {P}_SM_INTERP_INVERSE_SPEED {1 if t.inverse_speed else 0}u",
        f"#define {P}_SM_CRC32 {c_hex32(crc['SM_CRC32'])}",
        f"#define {P}_SM_ROBUST_CRC32 {c_hex32(crc['SM_ROBUST_CRC32'])}",
        f"static const {p}_real_t {p}_sm_speed_mps[{n}] = {row(t.speeds)};",
        f"static const {p}_real_t {p}_sm_inverse_speed[{n}] = {row(t.inverse)};",
        f"static const {p}_real_t {p}_sm_s_row[{P}_N_MODELS][{n}][4] = {{\n{arr3(t.surface)}\n}};",
        f"static const {p}_real_t {p}_sm_eq_row[{P}_N_MODELS][{n}][4] = {{\n{arr3(t.equivalent)}\n}};",
        f"static const {p}_real_t {p}_sm_switching_gain_table[{P}_N_MODELS][{n}] = {{\n"
        + ",\n".join("  " + row(m) for m in t.switching_gain) + "\n};",
        f"static const {p}_real_t {p}_sm_robust_s_row[4] = {row(t.surface[0, 0])};",
        f"#define {P}_SM_ROBUST_SWITCHING_GAIN ({lit(t.switching_gain[0, 0])})",
        f"static const {p}_real_t {p}_sm_robust_eq_row[{P}_N_MODELS][{n}][4] = {{\n{arr3(t.equivalent)}\n}};",
    ]) + "\n"


SM_SHIM = r"""
#include "{name}.h"
#include "{name}_sm.h"
#include "rolldesign_runtime.h"
static const rd_sliding_config sc[2] = {{RD_SLIDING_CONFIG({name}, {P}), RD_SLIDING_CONFIG_ROBUST({name}, {P})}};
int sm_check(int table) {{ return (int)rd_sliding_check(&sc[table]); }}
int sm_command(int table, unsigned int model, double v, const double *x, double *u)
{{
    rd_real_t xs[4], us = (rd_real_t)-99;
    int i, s;
    for (i = 0; i < 4; ++i) xs[i] = (rd_real_t)x[i];
    s = (int)rd_sliding_command(&sc[table], model, (rd_real_t)v, xs, &us);
    *u = (double)us;
    return s;
}}
/* Configs the check must reject. */
int sm_check_bad(int which)
{{
    rd_sliding_config b = sc[0];
    static const rd_real_t down[3] = {{40.0f, 30.0f, 20.0f}};
    static const rd_real_t up[3] = {{20.0f, 30.0f, 40.0f}};
    static const rd_real_t bad_gain[1] = {{-1.0f}};
    if (which == 0) {{ b.speed_mps = down; b.inverse_speed = NULL; b.n_speeds = 3u; b.n_models = 1u; }}
    if (which == 1) b.boundary_layer = (rd_real_t)0;
    if (which == 2) b.n_speeds = 0u;
    if (which == 3) b.surface = NULL;
    if (which == 4) b.schema_version = 99u;
    if (which == 5) {{ b.n_models = 1u; b.n_speeds = 1u; b.switching_gain = bad_gain; }}
    if (which == 6) b.interpolation = 7u;
    if (which == 7) {{ b.switching_gain = NULL; b.switching_gain_common = (rd_real_t)-1; }}
    if (which == 8) {{ b.speed_mps = up; b.inverse_speed = up; b.n_speeds = 3u; b.n_models = 1u; }}
    return (int)rd_sliding_check(&b);
}}
"""
# RD_ERR_CONFIG 4 (decreasing speeds, Delta 0, G < 0, unknown interpolation, robust G < 0,
# increasing inverse speeds), RD_ERR_CAPACITY 3, RD_ERR_NULL 1, RD_ERR_SCHEMA 2.
SM_BAD = [4, 4, 3, 1, 2, 4, 4, 4, 4]


class SmLib:
    """The runtime's sliding-mode entry point bound (RD_SLIDING_CONFIG, _ROBUST) to a header's
    sliding-mode section, or to a stand-in for it, compiled into a shared library."""

    def __init__(self, header: Path, out: Path, standin: str = ""):
        import ctypes

        name = header.stem
        (out / f"{name}_sm.h").write_text(standin)
        (out / "sm_shim.c").write_text(SM_SHIM.format(name=name, P=name.upper()))
        so = out / "libsm.so"
        run([require_tool("gcc"), *WARN, "-O2", "-fPIC", "-shared", f"-I{RUNTIME}", f"-I{header.parent}",
             f"-I{out}", out / "sm_shim.c", RUNTIME_C, *c_sources(header), "-o", so])
        self.lib = ctypes.CDLL(str(so))
        self.dp = ctypes.POINTER(ctypes.c_double)
        self.lib.sm_command.argtypes = [ctypes.c_int, ctypes.c_uint, ctypes.c_double, self.dp, self.dp]
        self.ctypes = ctypes

    def __call__(self, model, v, x, table=0):
        xa = np.ascontiguousarray(x, dtype=np.float64)
        u = self.ctypes.c_double()
        rc = self.lib.sm_command(table, model, v, xa.ctypes.data_as(self.dp), self.ctypes.byref(u))
        return rc, u.value


def _sm_law(t: SmTables, model, v, x, dtype):
    """The firmware rule of rolldesign.design.slidingmode (surface_at, sliding_mode_command, times
    brake_force_per_input) in ``dtype`` and in the runtime's operation order (1/v from the
    tabulated inverses), on the float32-read inputs."""
    sp, inv = np.asarray(t.speeds, dtype=dtype), np.asarray(t.inverse, dtype=dtype)
    v, x = dtype(np.float32(v)), np.asarray(np.asarray(x, np.float32), dtype=dtype)
    one, th = dtype(1.0), dtype(0.0)
    if len(sp) == 1 or v <= sp[0]:
        lo = hi = 0
    elif v >= sp[-1]:
        lo = hi = len(sp) - 1
    else:
        hi = int(np.searchsorted(sp, v, side="right"))
        lo = hi - 1
        th = (one / v - inv[lo]) / (inv[hi] - inv[lo]) if t.inverse_speed else (v - sp[lo]) / (sp[hi] - sp[lo])
    w = one - th
    c = lambda tab: w * np.asarray(tab[model, lo], dtype) + th * np.asarray(tab[model, hi], dtype)  # noqa: E731
    srow, erow, g = c(t.surface), c(t.equivalent), c(t.switching_gain)
    s = ueq = dtype(0.0)
    for k in range(4):
        s, ueq = s + srow[k] * x[k], ueq + erow[k] * x[k]
    z = s / dtype(t.boundary_layer)
    sat = one if z > 1 else (-one if z < -1 else z)
    return dtype(t.brake_force_per_input) * (ueq - g * sat), float(z)


def _sm_bound(t: SmTables, model, x) -> float:
    """|u_C - u_64| <= 16 eps |b| (sum_k max|E_k| |x_k| + G + G sum_k max|S_k| |x_k| / Delta),
    eps = 2^-24, b = brake_force_per_input, maxima over the speeds: a few roundings for each
    table entry (float literal), for th, for each interpolated coefficient and for each dot
    product, relative to the magnitudes involved; sat() is 1/Delta-Lipschitz in s."""
    xa = np.abs(np.asarray(x, np.float32)).astype(np.float64)
    mag_e = float(np.abs(t.equivalent[model]).max(axis=0) @ xa)
    mag_s = float(np.abs(t.surface[model]).max(axis=0) @ xa)
    g = float(np.abs(t.switching_gain[model]).max())
    return 16 * 2.0**-24 * abs(t.brake_force_per_input) * (mag_e + g + g * mag_s / t.boundary_layer)


def _random_states(rng, n):
    scale = np.array([0.02, 0.3, 0.3, 0.05])
    return [rng.standard_normal(4) * scale * rng.choice([1e-4, 1e-2, 1.0]) for _ in range(n)]


SM_SPEED_SETS = {"3_speeds_inverse": ((20.0, 30.0, 40.0), True), "3_speeds_linear": ((20.0, 30.0, 40.0), False),
                 "1_speed": ((30.0,), True)}


@pytest.mark.parametrize("case", list(SM_SPEED_SETS))
def test_sliding_mode_command_on_constructed_tables(case, gen, tmp_path):
    """rd_sliding_command on 8 bank models, bit for bit against a float32 emulation of its
    operation order and within the stated bound of the float64 law; interpolation in 1/v or v,
    clamping below and above the speed grid, both branches of sat(), the scheduled and the
    robust layout, the error returns and the config checks."""
    speeds, inverse = SM_SPEED_SETS[case]
    des = bundled_design("mmst_table2")
    t64 = _constructed_tables(des, speeds, inverse)
    sm = SmLib(gen / "mmst_table2" / "mmst_table2.h", tmp_path, _sm_standin("mmst_table2", t64))
    assert sm.lib.sm_check(0) == 0 and sm.lib.sm_check(1) == 0
    assert [sm.lib.sm_check_bad(i) for i in range(len(SM_BAD))] == SM_BAD
    rng = np.random.default_rng(5)
    zs = []
    for table, t in enumerate((t64, t64.robust())):
        t32 = t.as_float32()
        for model in range(len(des.bank.models)):
            for v in (5.0, 20.0, 24.2, 25.0, 30.0, 33.3, 39.99, 40.0, 55.0):
                for x in _random_states(rng, 6):
                    rc, u = sm(model, v, x, table)
                    assert rc == 0
                    u32, _ = _sm_law(t32, model, v, x, np.float32)
                    u64, z = _sm_law(t, model, v, x, np.float64)
                    zs.append(abs(z))
                    assert u == float(u32), (table, model, v, x)
                    assert abs(u - u64) <= _sm_bound(t, model, x), (table, model, v, u, u64)
            x = np.array([0.01, 0.1, -0.05, 0.02])
            assert sm(model, 1.0, x, table) == sm(model, speeds[0], x, table)  # clamped below
            assert sm(model, 99.0, x, table) == sm(model, speeds[-1], x, table)  # and above
            if len(speeds) > 1:
                assert sm(model, 25.0, x, table)[1] not in (sm(model, 20.0, x, table)[1], sm(model, 30.0, x, table)[1])
    assert min(zs) < 1.0 < max(zs)  # both branches of sat()
    x = np.array([0.01, 0.1, -0.05, 0.02])
    assert sm(0, float("nan"), x) == (5, 0.0)
    assert sm(0, 0.0, x) == (5, 0.0)
    assert sm(0, 30.0, np.array([0.0, float("inf"), 0.0, 0.0])) == (5, 0.0)
    assert sm(len(des.bank.models), 30.0, x) == (6, 0.0)
    # Finite but huge states overflow the law in float: refused like non-finite ones, u = 0.
    for big in (np.array([3e38, 3e38, -3e38, 3e38]), np.array([0.0, 0.0, 0.0, 1e38]),
                np.array([1e38, -1e38, 1e38, -1e38])):
        rc, u = sm(0, 30.0, big)
        assert (rc, u) == (5, 0.0) or (rc == 0 and np.isfinite(u)), (big, rc, u)
    rc, u = sm(0, 30.0, np.array([3e38, 3e38, 3e38, 3e38]))
    assert (rc, u) == (5, 0.0)


def test_sliding_mode_command_equals_rolldesign_slidingmode(gen, tmp_path):
    """The generated header's own sliding-mode section (lmi_bus: the LMI paper's bus, scheduled
    and robust tables) bound with RD_SLIDING_CONFIG / _ROBUST, against the design stage's
    firmware rule rolldesign.design.slidingmode.surface_at + sliding_mode_command, times
    brake_force_per_input, in float64 on the design's unrounded tables: within the bound."""
    from rolldesign.design import slidingmode

    des = bundled_design("lmi_bus")
    smd = des.sliding
    assert smd is not None and smd.robust is not None
    header = gen / "lmi_bus" / "lmi_bus.h"
    assert "#define LMI_BUS_HAS_SLIDING_MODE 1" in header.read_text()
    sm = SmLib(header, tmp_path)
    assert sm.lib.sm_check(0) == 0 and sm.lib.sm_check(1) == 0
    rng = np.random.default_rng(8)
    lo, hi = float(smd.speeds_mps[0]), float(smd.speeds_mps[-1])
    speeds = [lo - 5.0, lo, float(smd.speeds_mps[1]), 0.5 * (lo + hi), hi - 0.01, hi, hi + 5.0,
              *rng.uniform(lo, hi, 8)]
    zs = []
    for table, tab in enumerate((smd.scheduled, smd.robust)):
        t = _design_tables(smd, tab, len(des.points))
        for v in speeds:
            for x in _random_states(rng, 20):
                rc, u = sm(0, v, x, table)
                assert rc == 0
                xr = np.asarray(x, np.float32).astype(np.float64)  # what the firmware reads
                c = slidingmode.surface_at(smd, tab, 0, float(np.float32(v)))
                ref = smd.brake_force_per_input * slidingmode.sliding_mode_command(smd, c, xr)
                zs.append(abs(float(c.s_row @ xr) / smd.boundary_layer))
                assert abs(u - ref) <= _sm_bound(t, 0, x), (table, v, x, u, ref)
    assert min(zs) < 1.0 < max(zs)


# --------------------------------------------------------------------------- skip policy
def test_missing_compiler_skips_outside_ci_and_fails_in_ci(monkeypatch):
    from .test_runtime_support import require_tool as req

    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="skipped because CI is not set"):
        req("no-such-compiler-rolldesign")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="may not skip"):
        req("no-such-compiler-rolldesign")


def test_docs_listing_is_the_example_file():
    """docs/firmware.md shows runtime/examples/rollover_controller.c as it is (the example the
    compile matrix builds), so the listing cannot drift from code that compiles."""
    doc = (RUNTIME.parent / "docs" / "firmware.md").read_text()
    src = (EXAMPLES / "rollover_controller.c").read_text()
    start = doc.index("```c\n", doc.index("is the whole integration of one vehicle")) + len("```c\n")
    listing = doc[start:doc.index("```", start)]
    assert listing.strip() and listing in src


def test_examples_build_against_the_committed_headers(tmp_path):
    """The headers committed under generated/ (what `rolldesign synth` wrote for specs/) bind to
    the runtime as they are: the one-vehicle example, both vehicles in one image, and the
    sliding-mode tables of lmi_bus (scheduled and robust) pass rd_sliding_check."""
    cc = require_tool("gcc")
    gen_dir = RUNTIME.parent / "generated"
    inc = [RUNTIME, EXAMPLES, gen_dir / "mmst_table2", gen_dir / "lmi_bus"]
    car, bus = c_sources(gen_dir / "mmst_table2"), c_sources(gen_dir / "lmi_bus")  # split: N.c
    exe = _compile_host(cc, tmp_path / "one", [EXAMPLES / "host_main.c", EXAMPLES / "rollover_controller.c",
                                               RUNTIME_C, *car], inc)
    assert subprocess.run([exe], input="6.0 0.01\n", capture_output=True, text=True, check=True).stdout
    _compile_host(cc, tmp_path / "two", [EXAMPLES / "two_vehicles.c", RUNTIME_C, *car, *bus], inc)
    tu = tmp_path / "sm.c"
    tu.write_text('#include "lmi_bus.h"\n#include "rolldesign_runtime.h"\n'
                  "static const rd_sliding_config a = RD_SLIDING_CONFIG(lmi_bus, LMI_BUS);\n"
                  "static const rd_sliding_config b = RD_SLIDING_CONFIG_ROBUST(lmi_bus, LMI_BUS);\n"
                  "int main(void) { return (int)rd_sliding_check(&a) * 10 + (int)rd_sliding_check(&b); }\n")
    run([_compile_host(cc, tmp_path / "sm", [tu, RUNTIME_C, *bus], inc)])


# --------------------------------------------------------------------------- roll_ltr activation
ROLL_SHIM = r"""
#include "{name}.h"
#include "rolldesign_runtime.h"
#include <stddef.h>

static const rd_config cfg = RD_CONFIG({name}, {P});

/* A whole record: selection, brake force, active and the LTR estimate of every sample (a
 * sample the gate rejects gives the safe output: u 0, law off, ltr 0). */
int roll_run(size_t n, const double *ay, const double *phi, int *sel, double *u, int *active,
             double *ltr)
{{
    size_t k;
    rd_state st;
    int s = (int)rd_init(&st, &cfg);
    if (s != 0) return s;
    for (k = 0; k < n; ++k) {{
        rd_output o;
        s = (int)rd_step(&st, (rd_real_t)ay[k], (rd_real_t)phi[k], &o);
        if (s != RD_OK && s != RD_ERR_IMPLAUSIBLE) return s;
        sel[k] = (int)o.selected;
        u[k] = (double)o.brake_force_n;
        active[k] = (int)o.active;
        ltr[k] = (double)o.ltr_estimate;
    }}
    return 0;
}}

/* A non-finite sample in the middle of a held-on phase: status, u, and the law's state. */
int roll_fault(double ay, double phi, double *u, unsigned int *on_before, unsigned int *on_after,
               unsigned int *held_before, unsigned int *held_after, int *status)
{{
    rd_state st;
    rd_output o;
    int k;
    if (rd_init(&st, &cfg) != RD_OK) return -1;
    st.law_on = 1u; /* as if switched on: the fault must not move it */
    for (k = 0; k < 5; ++k) rd_step(&st, (rd_real_t)0.5, (rd_real_t)0, &o);
    *on_before = st.law_on;
    *held_before = (unsigned int)st.on_held;
    *status = (int)rd_step(&st, (rd_real_t)ay, (rd_real_t)phi, &o);
    *u = (double)o.brake_force_n;
    *on_after = st.law_on;
    *held_after = (unsigned int)st.on_held;
    return 0;
}}

/* rd_init of the config with one roll_ltr member changed: 0 on, 1 off, 2 m g T, 3 law, 4 tables. */
int roll_init_with(int which, double value)
{{
    rd_config c = cfg;
    rd_state st;
    if (which == 0) c.ltr_on_level = (rd_real_t)value;
    if (which == 1) c.ltr_off_level = (rd_real_t)value;
    if (which == 2) c.ltr_mgt_n = (rd_real_t)value;
    if (which == 3) c.activation_law = (unsigned int)value;
    if (which == 4) c.roll_damping = NULL;
    return (int)rd_init(&st, &c);
}}
"""


def _roll_design(levels: dict, name: str):
    d = spec_dict("mmst_table2")
    d["name"] = name
    d["controller"]["activation"] = {"law": "roll_ltr", **levels}
    return make_design(d, gains=bundled_design("mmst_table2").gains)


def _roll_lib(des, out: Path):
    import ctypes

    header = write_header(des, out)
    name = header.stem
    shim = out / f"roll_shim_{name}.c"
    shim.write_text(ROLL_SHIM.format(name=name, P=name.upper()))
    so = out / f"libroll_{name}.so"
    run([require_tool("gcc"), *WARN, "-O2", "-fPIC", "-shared", f"-I{RUNTIME}", f"-I{header.parent}", shim,
         RUNTIME_C, *c_sources(header), "-o", so])
    return ctypes.CDLL(str(so)), header


def _roll_c_run(lib, ay, phi):
    import ctypes

    n = len(ay)
    dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
    ay = np.ascontiguousarray(ay, dtype=np.float64)
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    out = {"selected": np.zeros(n, np.int32), "u": np.zeros(n), "active": np.zeros(n, np.int32), "ltr": np.zeros(n)}
    lib.roll_run.argtypes = [ctypes.c_size_t, dp, dp, ip, dp, ip, dp]
    rc = lib.roll_run(n, ay.ctypes.data_as(dp), phi.ctypes.data_as(dp), out["selected"].ctypes.data_as(ip),
                      out["u"].ctypes.data_as(dp), out["active"].ctypes.data_as(ip), out["ltr"].ctypes.data_as(dp))
    assert rc == 0
    return out


def _roll_python(des, ay, phi, dtype):
    """The float32 (or float64) Python emulation: controllers.FirmwareController (BankRunner +
    controllers.RollLtrActivation, with the selected model's roll rate before this sample's
    advance, and the header's gain) on the firmware's float32 reads."""
    from rolldesign.sim.controllers import FirmwareController

    fw = FirmwareController(des, dtype=dtype)
    rec = {"selected": [], "u": [], "active": [], "ltr": []}
    for a, p in zip(ay, phi):
        o = fw.step(dtype(np.float32(a)), dtype(np.float32(p)))  # the firmware's reads
        for k, v in zip(rec, (o.selected, o.brake_force_n, int(o.active), o.ltr_estimate)):
            rec[k].append(v)
    return {k: np.array(v) for k, v in rec.items()}


@pytest.mark.parametrize("levels", [
    dict(on_level=0.6, off_level=0.4, min_on_time_s=0.2),
    dict(on_level=0.35, off_level=0.35, min_on_time_s=0.0),
    dict(on_level=0.5, off_level=0.1, min_on_time_s=0.05),
], ids=["default", "no_hysteresis", "wide"])
def test_roll_ltr_c_runtime_equals_python_float32(levels, tmp_path):
    """The roll_ltr law in C against the float32 Python emulation, bit for bit: selection, LTR
    estimate, on/off sequence and brake force, on noisy elk traces (one with a roll bias)."""
    des = _roll_design(levels, "roll_v")
    lib, header = _roll_lib(des, tmp_path)
    text = header.read_text()
    assert "#define ROLL_V_ACTIVATION_LAW 1u\n" in text
    assert f"#define ROLL_V_MIN_ON_SAMPLES {des.spec.controller.activation.min_on_samples(des.bank.sample_time_s)}u\n" in text
    switched = 0
    for key in ("h0.62_noise", "h0.85_noise_bias", "h0.90_soft_25mps"):
        ay, phi = _trace(key)
        c = _roll_c_run(lib, ay, phi)
        ref = _roll_python(des, ay, phi, np.float32)
        np.testing.assert_array_equal(c["selected"], ref["selected"])
        np.testing.assert_array_equal(c["ltr"], ref["ltr"].astype(np.float64))
        np.testing.assert_array_equal(c["active"], ref["active"])
        np.testing.assert_array_equal(c["u"], ref["u"].astype(np.float64))
        on = c["active"].astype(bool)
        switched += int(np.count_nonzero(np.diff(c["active"])))
        assert on.any() and not on.all()
        # The law is not the threshold law: it brakes below the threshold somewhere, and its
        # switch-on samples are exactly where |LTR_hat| reached the on level.
        thr = des.spec.controller.activation_threshold_mps2
        assert np.any(on & (np.abs(ay) <= thr))
        ups = np.nonzero(np.diff(on.astype(int)) == 1)[0] + 1
        assert np.all(np.abs(ref["ltr"][ups]) >= np.float32(levels["on_level"]))
        # float64 emulation: the same LTR to float32 rounding where it selects the same model
        # (selection timing may differ by a sample at near-ties of the costs)
        r64 = _roll_python(des, ay, phi, np.float64)
        same = r64["selected"] == c["selected"]
        assert np.mean(same) > 0.95 and np.max(np.abs(r64["ltr"] - c["ltr"])[same]) < 1e-4  # bank-state drift
    assert switched >= 4


def test_roll_ltr_faults_and_config_checks(tmp_path):
    """A non-finite input: RD_ERR_INPUT, u = 0, the law's state untouched. rd_init refuses
    off > on, a non-finite level, m g T <= 0, an unknown law and missing roll tables."""
    import ctypes

    des = _roll_design(dict(on_level=0.6, off_level=0.4, min_on_time_s=0.2), "roll_f")
    lib, _ = _roll_lib(des, tmp_path)
    u = ctypes.c_double()
    ob, oa, hb, ha, st = (ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint(), ctypes.c_int())
    for bad in ((float("nan"), 0.0), (1.0, float("inf"))):
        assert lib.roll_fault(ctypes.c_double(bad[0]), ctypes.c_double(bad[1]), ctypes.byref(u), ctypes.byref(ob),
                              ctypes.byref(oa), ctypes.byref(hb), ctypes.byref(ha), ctypes.byref(st)) == 0
        assert st.value == 5 and u.value == 0.0  # RD_ERR_INPUT
        assert (ob.value, hb.value) == (oa.value, ha.value) == (1, 5)
    lib.roll_init_with.argtypes = [ctypes.c_int, ctypes.c_double]
    assert lib.roll_init_with(9, 0.0) == 0
    assert lib.roll_init_with(1, 0.7) == 4  # off above on
    assert lib.roll_init_with(1, -0.1) == 4
    assert lib.roll_init_with(0, float("nan")) == 4
    assert lib.roll_init_with(2, 0.0) == 4
    assert lib.roll_init_with(3, 2.0) == 4
    assert lib.roll_init_with(4, 0.0) == 1  # RD_ERR_NULL

"""Helpers of the C-runtime tests and of benchmarks/bench_runtime.py (no tests in this module):
designs built from the bundled specs, generated headers written under a caller's directory,
the compilers of the matrix (skipped only outside CI), a ctypes binding of the runtime, and a
fixed-step RK4 plant (single-track model with roll, MMST paper eq. (3)) to produce traces.

Designs: ``bundled_design`` runs the whole design of a committed spec (gain bisection and
sliding mode included, under a second each). Variants of a spec that only change the estimator
reuse the bundled gains (they do not depend on the estimator); other grids get a synthetic gain
table (``synthetic_gains``, real ``rolldesign.design.gains`` types) of the right shape and magnitude.
"""

from __future__ import annotations

import copy
import ctypes
import dataclasses
import functools
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from rolldesign.design.compose import Design, design
from rolldesign.model.vehicle import RollParams, VehicleParams, single_track
from rolldesign.spec.schema import Spec

ROOT = Path(__file__).resolve().parents[1]
RUNTIME = ROOT / "runtime"
RUNTIME_C = RUNTIME / "rolldesign_runtime.c"
EXAMPLES = RUNTIME / "examples"

WARN = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion", "-Wdouble-promotion", "-Wshadow"]
WARN_CXX = ["-x", "c++", "-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wconversion",
            "-Wdouble-promotion", "-Wshadow"]
ARM_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2"]

# Debian packages that provide each tool (what .ci/run installs).
APT = {
    "gcc": "gcc",
    "g++": "g++",
    "clang": "clang",
    "arm-none-eabi-gcc": "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    "arm-none-eabi-size": "binutils-arm-none-eabi (with gcc-arm-none-eabi)",
    "arm-none-eabi-objdump": "binutils-arm-none-eabi (with gcc-arm-none-eabi)",
    "arm-none-eabi-nm": "binutils-arm-none-eabi (with gcc-arm-none-eabi)",
    "valgrind": "valgrind",
}


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_tool(name: str) -> str:
    """The tool's path; a skip with the reason outside CI, a failure in CI (nothing may skip there)."""
    path = shutil.which(name)
    if path:
        return path
    msg = f"{name} not found (apt-get install {APT.get(name, name)})"
    if in_ci():
        pytest.fail(f"{msg}; CI is set, so the C compile matrix may not skip")
    pytest.skip(f"{msg}; skipped because CI is not set")


def run(cmd: list, *, cwd: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run a command; on failure raise with its output (compiler errors in the test report)."""
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise AssertionError(f"command failed ({p.returncode}): {' '.join(map(str, cmd))}\n"
                             f"--- stdout\n{p.stdout}\n--- stderr\n{p.stderr}")
    return p


# --------------------------------------------------------------------------- specs and designs
def _tuples(v):
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    if isinstance(v, dict):
        return {k: _tuples(x) for k, x in v.items()}
    return v


def spec_dict(name: str) -> dict:
    """A bundled spec (specs/<name>.yaml) as plain Python values, to be modified by a test."""
    return yaml.safe_load((ROOT / "specs" / f"{name}.yaml").read_text())


def make_spec(d: dict) -> Spec:
    return Spec.model_validate(_tuples(copy.deepcopy(d)))


@functools.lru_cache(maxsize=None)
def bundled_design(name: str) -> Design:
    """The full design of specs/<name>.yaml, as `rolldesign synth` computes it."""
    from rolldesign.spec.loader import load_spec

    return design(load_spec(ROOT / "specs" / f"{name}.yaml").spec, source_name=f"{name}.yaml")


def with_infeasible(des: Design, infeasible: tuple[int, ...]) -> Design:
    """``des`` with the gains of the given grid points marked infeasible (the header's
    gain_feasible table gets zeros there; the gains themselves are unchanged)."""
    g = des.gains
    entries = tuple(dataclasses.replace(e, feasible=e.feasible and e.point.index not in infeasible) for e in g.entries)
    return dataclasses.replace(des, gains=dataclasses.replace(g, entries=entries))


def synthetic_gains(des: Design):
    """Physical gains (N per m/s^2) growing with the CG height, of the magnitude of the MMST
    paper's table (14) (220 at h = 0.5 m .. 1280 at 0.85 m), as a rolldesign.design.gains schedule."""
    from rolldesign.design.gains import GainEntry, GainSchedule, Scenario

    entries = tuple(
        GainEntry(point=pt, gain=max(50.0, 220.0 + (pt.params.h - 0.5) * 3030.0) + 0.37 * pt.index, feasible=True,
                  peak_ltr=0.99, binding=Scenario("step", 1.0, 34.4), t_peak_s=1.234, peak_ltr_uncontrolled=1.4,
                  certified_peak_ltr=float("inf"), bisection_steps=13)
        for pt in des.points)
    return GainSchedule(entries=entries, criterion="simulation",
                        activation_threshold_mps2=des.spec.controller.activation_threshold_mps2, warnings=())


def make_design(d: dict, *, gains="synthetic") -> Design:
    """The design of a spec dict without the gain and sliding-mode stages; ``gains`` is
    "synthetic", None, or a schedule to reuse (e.g. ``bundled_design(name).gains``)."""
    d = copy.deepcopy(d)
    d.pop("design", None)
    d.setdefault("sliding_mode", {})["enabled"] = False
    spec = make_spec(d)
    des = design(spec, source_name=f"{spec.name}.yaml")
    if gains is None:
        return des
    return dataclasses.replace(des, gains=synthetic_gains(des) if gains == "synthetic" else gains)


# The C layout of the headers the runtime tests write (output.c_layout): the spec's (the default,
# split) unless RD_TEST_C_LAYOUT says otherwise, so that the whole runtime suite can be run with
# either layout (RD_TEST_C_LAYOUT=header_only pytest tests/test_runtime.py ...).
C_LAYOUT_ENV = "RD_TEST_C_LAYOUT"


def with_layout(des: Design, layout: str) -> Design:
    """``des`` with ``output.c_layout`` set to ``layout`` ("split" or "header_only")."""
    out = des.spec.output.model_copy(update={"c_layout": layout})
    return dataclasses.replace(des, spec=des.spec.model_copy(update={"output": out}))


def write_header(des: Design, out_dir: Path, *, layout: str | None = None) -> Path:
    """Emit the C artifacts of ``des`` under ``out_dir`` (a pytest tmp_path): <name>/<name>.h,
    and <name>/<name>.c with the split layout. ``layout`` overrides the spec's (default: the
    environment's RD_TEST_C_LAYOUT, else the spec's). Returns the header's path; compile
    ``c_sources(header)`` with it."""
    from rolldesign.emit.header import emit_c

    layout = layout or os.environ.get(C_LAYOUT_ENV, "").strip() or None
    if layout is not None:
        des = with_layout(des, layout)
    d = out_dir / des.spec.name
    d.mkdir(parents=True, exist_ok=True)
    for rel, text in emit_c(des).items():
        (d / rel).write_text(text)
    stale = d / f"{des.spec.name}.c"
    if des.spec.output.c_layout != "split" and stale.exists():
        stale.unlink()  # a header-only header over a split one: its .c must not be linked
    return d / f"{des.spec.name}.h"


def c_sources(*where: Path) -> list[Path]:
    """The generated C sources (N.c, split layout) that go with each header ``N.h`` or header
    directory ``.../N`` in ``where``: none for a header-only header."""
    out = []
    for w in where:
        w = Path(w)
        c = w.with_suffix(".c") if w.suffix == ".h" else w / f"{w.name}.c"
        if c.exists():
            out.append(c)
    return out


def bank_spec(n_models: int, *, name: str | None = None) -> dict:
    """The MMST Table 2 vehicle with an n-point CG-height axis (0.5 .. 0.85 m)."""
    d = spec_dict("mmst_table2")
    d["name"] = name or f"bank{n_models}"
    hs = [0.85] if n_models == 1 else [round(0.5 + 0.35 * i / (n_models - 1), 9) for i in range(n_models)]
    d["uncertainty"]["cg_height_m"] = hs
    return d


# --------------------------------------------------------------------------- ctypes binding
SHIM = r"""
#include "{name}.h"
#include "rolldesign_runtime.h"
#define RD_CHECK_PREFIX {P}
#include "rolldesign_check.h"
#include <stddef.h>

static const rd_config cfg = {binder}({name}, {P});
static rd_state st;

int shim_init(void) {{ return (int)rd_init(&st, &cfg); }}
int shim_n_models(void) {{ return (int)cfg.n_models; }}
int shim_sizeof_state(void) {{ return (int)sizeof(rd_state); }}

/* One sample; the doubles are rounded to rd_real_t exactly as np.asarray(dtype=float32).
 * Returns the rd_status (the output is written on every status: the safe one on an error). */
int shim_step(double ay, double phi, int *sel, double *u, int *active)
{{
    rd_output o;
    int s = (int)rd_step(&st, (rd_real_t)ay, (rd_real_t)phi, &o);
    *sel = (int)o.selected;
    *u = (double)o.brake_force_n;
    *active = (int)o.active;
    return s;
}}

/* A whole record, with the per-model internals for a bitwise comparison with run_bank and the
 * rd_status of every sample. Returns rd_init's status; *rejected receives the state's count. */
int shim_run(size_t n, const double *ay, const double *phi, int *sel, double *u, int *active,
             double *phi_model, double *cost_j, double *cost_i, int *status, unsigned int *rejected)
{{
    size_t k;
    unsigned int i, m = cfg.n_models;
    int s = (int)rd_init(&st, &cfg);
    if (s != 0) return s;
    for (k = 0; k < n; ++k) {{
        rd_output o;
        for (i = 0; i < m; ++i) phi_model[k * m + i] = (double)st.x[i][0];
        status[k] = (int)rd_step(&st, (rd_real_t)ay[k], (rd_real_t)phi[k], &o);
        sel[k] = (int)o.selected;
        u[k] = (double)o.brake_force_n;
        active[k] = (int)o.active;
        for (i = 0; i < m; ++i) {{
            cost_j[k * m + i] = (double)st.cost_j[i];
            cost_i[k * m + i] = (double)st.cost_i[i];
        }}
    }}
    *rejected = (unsigned int)st.rejected;
    return 0;
}}
"""


@dataclasses.dataclass
class RuntimeLib:
    """The runtime compiled with one generated header into a shared library."""

    lib: ctypes.CDLL
    n_models: int
    path: Path

    def __post_init__(self):
        dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
        self.lib.shim_run.argtypes = [ctypes.c_size_t, dp, dp, ip, dp, ip, dp, dp, dp, ip,
                                      ctypes.POINTER(ctypes.c_uint)]
        self.lib.shim_step.argtypes = [ctypes.c_double, ctypes.c_double, ip, dp, ip]

    def run(self, a_y: np.ndarray, phi: np.ndarray) -> dict[str, np.ndarray]:
        """rd_init, then rd_step on every sample: selection, u, active, the per-model internals
        (phi_model before the step, cost_j and cost_i after it), the status of each sample and
        the state's rejected-sample count."""
        n, m = len(a_y), self.n_models
        a_y = np.ascontiguousarray(a_y, dtype=np.float64)
        phi = np.ascontiguousarray(phi, dtype=np.float64)
        out = {"selected": np.zeros(n, np.int32), "u": np.zeros(n), "active": np.zeros(n, np.int32),
               "phi_model": np.zeros((n, m)), "cost_j": np.zeros((n, m)), "cost_i": np.zeros((n, m)),
               "status": np.zeros(n, np.int32)}
        dp, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
        rejected = ctypes.c_uint()
        rc = self.lib.shim_run(n, a_y.ctypes.data_as(dp), phi.ctypes.data_as(dp),
                               out["selected"].ctypes.data_as(ip), out["u"].ctypes.data_as(dp),
                               out["active"].ctypes.data_as(ip), out["phi_model"].ctypes.data_as(dp),
                               out["cost_j"].ctypes.data_as(dp), out["cost_i"].ctypes.data_as(dp),
                               out["status"].ctypes.data_as(ip), ctypes.byref(rejected))
        assert rc == 0, f"rd_init returned {rc}"
        out["rejected"] = int(rejected.value)
        return out

    def init(self) -> None:
        assert self.lib.shim_init() == 0

    def step(self, a_y: float, phi: float) -> tuple[int, float, int, int]:
        """One rd_step: (selected, u, active, status)."""
        sel, u, act = ctypes.c_int(), ctypes.c_double(), ctypes.c_int()
        rc = self.lib.shim_step(a_y, phi, ctypes.byref(sel), ctypes.byref(u), ctypes.byref(act))
        return sel.value, u.value, act.value, int(rc)


def build_runtime_lib(header: Path, out_dir: Path, *, double: bool = False, extra: tuple = ()) -> RuntimeLib:
    """Compile the runtime + a shim for ``header`` with the host C compiler (strict warnings)."""
    cc = require_tool("gcc")
    name = header.stem
    has_gains = f"#define {name.upper()}_HAS_GAINS 1" in header.read_text()
    shim = out_dir / f"shim_{name}.c"
    shim.write_text(SHIM.format(name=name, P=name.upper(), binder="RD_CONFIG" if has_gains else "RD_CONFIG_NO_GAINS"))
    so = out_dir / f"librd_{name}{'_d' if double else ''}.so"
    defs = ["-DRD_REAL_IS_DOUBLE=1"] if double else []
    run([cc, *WARN, "-O2", "-fPIC", "-shared", *defs, *extra, f"-I{RUNTIME}", f"-I{header.parent}",
         shim, *c_sources(header), RUNTIME_C, "-o", so])
    lib = ctypes.CDLL(str(so))
    return RuntimeLib(lib=lib, n_models=lib.shim_n_models(), path=so)


# --------------------------------------------------------------------------- plant and traces
def elk_steering_wheel_deg(t: np.ndarray, amplitude_deg: float, *, start: float = 0.5) -> np.ndarray:
    """An elk-like (obstacle avoidance) steering-wheel profile: smooth rise to +A in 0.5 s, hold
    0.5 s, swing to -A in 1 s, hold 0.5 s, back to 0 in 0.5 s (cosine-blended segments)."""
    knots_t = np.array([0.0, 0.5, 1.0, 2.0, 2.5, 3.0]) + start
    knots_a = np.array([0.0, 1.0, 1.0, -1.0, -1.0, 0.0]) * amplitude_deg
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(t)
    for i in range(len(knots_t) - 1):
        t0, t1, a0, a1 = knots_t[i], knots_t[i + 1], knots_a[i], knots_a[i + 1]
        inside = (t >= t0) & (t < t1)
        s = (t[inside] - t0) / (t1 - t0)
        out[inside] = a0 + (a1 - a0) * 0.5 * (1.0 - np.cos(np.pi * s))
    return out


@dataclasses.dataclass(frozen=True)
class Plant:
    """The single-track model with roll at a fixed speed, integrated with fixed-step RK4 over one
    sample (road-wheel angle evaluated at the stage times, brake force held)."""

    veh: VehicleParams
    params: RollParams
    speed_mps: float
    ts: float

    def model(self):
        return single_track(self.veh, self.params, self.speed_mps)

    def steer_rad(self, t: float | np.ndarray, amplitude_deg: float):
        return np.deg2rad(elk_steering_wheel_deg(np.atleast_1d(t), amplitude_deg)) / self.veh.steering_ratio

    def step(self, m, x: np.ndarray, t: float, u: float, amplitude_deg: float) -> np.ndarray:
        h = self.ts
        d0, dh, d1 = self.steer_rad(np.array([t, t + 0.5 * h, t + h]), amplitude_deg)

        def f(xx, d):
            return m.a @ xx + m.b_delta * d + m.b_u * u

        k1 = f(x, d0)
        k2 = f(x + 0.5 * h * k1, dh)
        k3 = f(x + 0.5 * h * k2, dh)
        k4 = f(x + h * k3, d1)
        return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def open_loop_trace(veh: VehicleParams, params: RollParams, *, speed_mps: float, ts: float, duration_s: float,
                    amplitude_deg: float, noise_ay: float = 0.0, noise_phi: float = 0.0,
                    bias_phi: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sampled (a_y m/s^2, phi rad) of the uncontrolled plant on the elk profile, with seeded
    Gaussian noise and an optional roll-angle bias: what the sensors would give firmware."""
    plant = Plant(veh, params, speed_mps, ts)
    m = plant.model()
    n = int(round(duration_s / ts))
    x = np.zeros(4)
    ay = np.empty(n)
    phi = np.empty(n)
    for k in range(n):
        t = k * ts
        d = float(plant.steer_rad(t, amplitude_deg)[0])
        ay[k] = m.c_ay @ x + m.d_ay * d
        phi[k] = x[3]
        x = plant.step(m, x, t, 0.0, amplitude_deg)
    rng = np.random.default_rng(seed)
    return ay + noise_ay * rng.standard_normal(n), phi + bias_phi + noise_phi * rng.standard_normal(n)


# --------------------------------------------------------------------------- Python references
def gain_table(des: Design, dtype=np.float64) -> np.ndarray:
    """The header's gain column (sign applied) in ``dtype``."""
    sgn = 1.0 if des.spec.controller.gain_sign == "physical" else -1.0
    return np.array([sgn * e.gain for e in des.gains.entries], dtype=np.float64).astype(dtype)


def proportional_reference(des: Design, selected: np.ndarray, a_y: np.ndarray, dtype,
                           status: np.ndarray | None = None) -> np.ndarray:
    """u = clip(GAIN_SIGN * gain[sel] * a_y) while |a_y| > threshold (strict), computed in ``dtype``
    from the ``dtype``-rounded a_y; with ``float64`` the gain is the design's unrounded value.
    The clip is the header's MAX_BRAKE_FORCE_N (the type's largest value without a limit); u is 0
    where ``status`` (the gate's, one per sample) is not 0."""
    a = np.asarray(a_y, dtype=np.float32).astype(dtype)  # what the firmware reads
    g = gain_table(des, dtype)[np.asarray(selected)]
    thr = np.float32(des.gains.activation_threshold_mps2).astype(dtype)  # the header's literal
    lim = des.spec.controller.max_brake_force_n
    lim = np.finfo(np.float32).max if lim is None else np.float32(lim)
    lim = np.asarray(lim, dtype=np.float32).astype(dtype)
    with np.errstate(invalid="ignore", over="ignore"):
        u = np.where(np.abs(a) > thr, np.clip(g * a, -lim, lim), dtype(0.0))
    if status is not None:
        u = np.where(np.asarray(status) == 0, u, dtype(0.0))
    return u

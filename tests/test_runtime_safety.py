"""The runtime's behaviour on bad inputs and long drives (issue 13, items 1-3), C against Python.

- The plausibility gate: the spec keys (``estimator.plausible``), their checks, their constants in
  the header, the JSON and the A2L; a spike campaign (random spikes of every magnitude, inf and
  NaN, on a_y, phi or both) in which the C runtime and ``controllers.FirmwareController`` in
  float32 agree bit for bit on the status, selection, brake force and costs of every sample, and
  a rejected sample is exactly as if it had not been there; the issue's single absurd sample.
- The renormalisation of the costs: in exact (dyadic) arithmetic the selection and every cost
  difference are those of the paper's cost (9); a 24-hour drive at 1 kHz in C (float and double
  builds: finite, bounded costs, the float build's selection is the double build's, and the
  selection follows a change of the true model after 23 h).
- The brake limit: the header's MAX_BRAKE_FORCE_N, applied as the design's simulation saturates.
- A caller built with another RD_MAX_MODELS or scalar type than the runtime does not link.
(The init stamp and the safe output of every error path: runtime/test/rd_contract_test.c.)
"""

from __future__ import annotations

import functools
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rolldesign.design.estimator import SampleStatus, run_bank
from rolldesign.model.vehicle import RollParams
from rolldesign.sim.controllers import FirmwareController, clip_brake_force

from .test_runtime_support import (
    RUNTIME, RUNTIME_C, WARN, WARN_CXX, build_runtime_lib, c_sources, make_design, open_loop_trace, require_tool, run,
    spec_dict,
    write_header,
)

INF, NAN = float("inf"), float("nan")
FLT_MAX = float(np.finfo(np.float32).max)


# --------------------------------------------------------------------------- designs and traces
def _spec(variant: str) -> dict:
    d = spec_dict("mmst_table2")
    d["name"] = f"s_{variant}"
    if variant == "roll_ltr":
        d["controller"]["activation"] = {"law": "roll_ltr", "on_level": 0.5, "off_level": 0.3, "min_on_time_s": 0.05}
    elif variant == "brake_limit":
        d["controller"]["max_brake_force_n"] = 2500.0
    elif variant == "tie_hysteresis_dwell":
        d["estimator"].update({"error_norm_power": 1, "forgetting_factor_per_s": 0.5, "tie_tolerance": 2.0**-24,
                               "hysteresis": 1e-7, "min_dwell_time_s": 0.01})
    return d


VARIANTS = ("threshold", "roll_ltr", "brake_limit", "tie_hysteresis_dwell")


@pytest.fixture(scope="module")
def variant(tmp_path_factory):
    """(design, C runtime library) of a variant of mmst_table2 (synthetic gains of the paper's
    magnitude: the gain design is not under test here)."""
    cache = {}

    def get(name):
        if name not in cache:
            des = make_design(_spec(name))
            out = tmp_path_factory.mktemp(name)
            cache[name] = (des, build_runtime_lib(write_header(des, out), out))
        return cache[name]

    return get


@functools.lru_cache(maxsize=None)
def _trace(h: float, seed: int, amplitude_deg: float = 70.0):
    des = make_design(_spec("threshold"), gains=None)
    ay, phi = open_loop_trace(des.vehicle, RollParams(h, 36000.0, 5000.0), speed_mps=34.4, ts=des.bank.sample_time_s,
                              duration_s=4.0, amplitude_deg=amplitude_deg, noise_ay=0.05, noise_phi=2e-4, seed=seed)
    return ay, phi


def _spikes(ay, phi, rng, fraction=0.03):
    """The trace with random spikes at ``fraction`` of its samples: on a_y, phi or both, of
    magnitude 10^U(-3, 38.5) (below the float range's end, so that the C cast is exact) with a
    random sign, one in ten non-finite (inf, -inf, NaN)."""
    ay, phi = np.array(ay, dtype=np.float64), np.array(phi, dtype=np.float64)

    def value():
        if rng.random() < 0.1:
            return [INF, -INF, NAN][rng.integers(3)]
        return float(rng.choice([-1.0, 1.0]) * min(10.0 ** rng.uniform(-3.0, 38.5), 3.4e38))

    for k in rng.choice(len(ay), int(fraction * len(ay)), replace=False):
        target = rng.integers(3)
        if target in (0, 2):
            ay[k] = value()
        if target in (1, 2):
            phi[k] = value()
    return ay, phi


def _python_run(des, ay, phi) -> dict[str, np.ndarray]:
    """FirmwareController in float32 over a record, in the shape of RuntimeLib.run."""
    fw = FirmwareController(des, dtype=np.float32)
    rec = {k: [] for k in ("selected", "u", "active", "status", "phi_model", "cost_j", "cost_i")}
    for a, p in zip(ay, phi):
        rec["phi_model"].append(fw.runner.x[:, 0].astype(np.float64))
        o = fw.step(a, p)
        for k, v in (("selected", o.selected), ("u", float(o.brake_force_n)), ("active", int(o.active)),
                     ("status", int(o.status)), ("cost_j", fw.runner.cost_j.astype(np.float64)),
                     ("cost_i", fw.runner.cost_i.astype(np.float64))):
            rec[k].append(v)
    out = {k: np.array(v) for k, v in rec.items()}
    out["rejected"] = fw.runner.rejected
    return out


# --------------------------------------------------------------------------- the spike campaign
@pytest.mark.parametrize("name", VARIANTS)
def test_spike_campaign_c_equals_python_bit_for_bit(name, variant):
    """Random spikes of every magnitude (1e-3 .. 3.4e38, inf, -inf, NaN) on a_y, phi or both, on
    noisy elk traces: the C runtime and FirmwareController (float32) give the same status,
    selection, brake force, law state and costs at every sample, bit for bit; a rejected sample
    commands 0 and is counted; the costs stay finite."""
    des, lib = variant(name)
    rng = np.random.default_rng(13)
    statuses = set()
    for h, seed in ((0.62, 1), (0.85, 4)):
        ay, phi = _spikes(*_trace(h, seed), rng)
        c = lib.run(ay, phi)
        py = _python_run(des, ay, phi)
        for k in ("status", "selected", "u", "active", "phi_model", "cost_j", "cost_i"):
            np.testing.assert_array_equal(c[k], py[k], err_msg=f"{name} h={h}: {k}")
        assert c["rejected"] == py["rejected"] == np.count_nonzero(c["status"])
        rejected = c["status"] != 0
        assert np.all(c["u"][rejected] == 0.0) and not c["active"][rejected].any()
        assert np.all(np.isfinite(c["cost_j"])) and np.all(c["cost_i"] >= 0.0)
        # The gate's verdict is the documented one: |v| <= bound in float32, NaN fails.
        a32, p32 = np.float32(ay), np.float32(phi)
        with np.errstate(invalid="ignore"):
            ok = (np.abs(a32) <= np.float32(30.0)) & (np.abs(p32) <= np.float32(0.6))
        finite = np.isfinite(a32) & np.isfinite(p32)
        want = np.where(ok, 0, np.where(finite, int(SampleStatus.IMPLAUSIBLE), int(SampleStatus.NON_FINITE)))
        np.testing.assert_array_equal(c["status"], want)
        statuses |= set(np.unique(c["status"]).tolist())
        assert np.count_nonzero(c["u"]) > 100  # the law brakes (the campaign is not vacuous)
    assert statuses == {0, 5, 7}
    if name == "brake_limit":
        assert np.max(np.abs(c["u"])) == 2500.0  # the limit binds


@pytest.mark.parametrize("name", ("threshold", "roll_ltr"))
def test_a_rejected_sample_is_as_if_it_were_not_there(name, variant):
    """Running the spiked record equals running it with the rejected samples removed: selection,
    brake force and costs at every accepted sample (the state does not move on a rejection)."""
    _, lib = variant(name)
    ay, phi = _spikes(*_trace(0.7, 3), np.random.default_rng(21), fraction=0.05)
    c = lib.run(ay, phi)
    keep = c["status"] == 0
    assert 100 < np.count_nonzero(~keep) < 400
    k = lib.run(ay[keep], phi[keep])
    for key in ("selected", "u", "active", "cost_j", "cost_i", "phi_model"):
        np.testing.assert_array_equal(c[key][keep], k[key], err_msg=key)


@pytest.mark.parametrize("spike", [("ay", 3.2e3), ("phi", 1e4), ("ay", 1e25), ("phi", -1e25), ("ay", NAN),
                                   ("phi", INF)], ids=str)
def test_one_absurd_sample_no_longer_decides_the_drive(spike, variant):
    """The issue's case: one absurd sample before the maneuver used to pin the bank on model 0
    for good (1e25: every cost +inf, the selection frozen). Now it is rejected: from the
    maneuver on, the selection and the brake force are those of the clean record."""
    _, lib = variant("threshold")
    ay, phi = (np.array(v) for v in _trace(0.7, 3))
    clean = lib.run(ay, phi)
    at = 300  # 0.3 s: straight driving, before the steer starts at 0.5 s
    which, v = spike
    (ay if which == "ay" else phi)[at] = v
    c = lib.run(ay, phi)
    assert c["status"][at] in (5, 7) and c["u"][at] == 0.0 and c["rejected"] == 1
    after = slice(600, None)
    assert np.mean(c["selected"][after] == clean["selected"][after]) > 0.95
    np.testing.assert_array_equal(c["selected"][-500:], clean["selected"][-500:])
    assert clean["selected"][-1] != 0 and np.all(np.isfinite(c["cost_j"]))


# --------------------------------------------------------------------------- renormalisation
class _Dyadic:
    """An exact binary rational n * 2**e (floats are dyadic, and so are their sums and products):
    exact arithmetic without the gcd of Fraction."""

    __slots__ = ("n", "e")

    def __init__(self, n: int, e: int):
        self.n, self.e = n, e

    @classmethod
    def of(cls, x: float) -> "_Dyadic":
        p, q = float(x).as_integer_ratio()
        return cls(p, -(q.bit_length() - 1))

    def _align(self, o):
        if self.e >= o.e:
            return self.n << (self.e - o.e), o.n, o.e
        return self.n, o.n << (o.e - self.e), self.e

    def __add__(self, o):
        a, b, e = self._align(o)
        return _Dyadic(a + b, e)

    def __sub__(self, o):
        a, b, e = self._align(o)
        return _Dyadic(a - b, e)

    def __mul__(self, o):
        return _Dyadic(self.n * o.n, self.e + o.e)

    def __lt__(self, o):
        a, b, _ = self._align(o)
        return a < b

    def __le__(self, o):
        a, b, _ = self._align(o)
        return a <= b

    def __eq__(self, o):
        a, b, _ = self._align(o)
        return a == b

    __hash__ = None


def _exact_bank(bank, ay, phi, *, renormalise: bool):
    """The bank, (8)-(10) as docs/header.md writes them, in exact arithmetic on the float64
    tables and samples: the selection and the costs J of every sample."""
    q = _Dyadic.of
    m = len(bank.models)
    ad = [[q(v) for v in bm.ad.ravel()] for bm in bank.models]
    bd = [[q(v) for v in bm.bd.ravel()] for bm in bank.models]
    decay, ts, alpha, beta = q(bank.decay_per_sample), q(bank.sample_time_s), q(bank.alpha), q(bank.beta)
    tie, hyst = q(bank.tie_tolerance), q(bank.hysteresis)
    x = [[q(0.0), q(0.0)] for _ in range(m)]
    cost_i = [q(0.0)] * m
    shift = q(0.0)
    sel, held = bank.initial_index, 0
    sels, costs = [], []

    def smallest(v):
        lo = v[0]
        for z in v[1:]:
            lo = z if z < lo else lo
        return lo

    for a, p in zip(ay, phi):
        a, p = q(a), q(p)
        e = [p - x[i][0] for i in range(m)]
        ep = [(ei if q(0.0) <= ei else q(0.0) - ei) if bank.error_norm_power == 1 else ei * ei for ei in e]
        if renormalise:
            cost_i = [decay * (cost_i[i] - shift) + ts * ep[i] for i in range(m)]
            shift = smallest(cost_i)
        else:
            cost_i = [decay * cost_i[i] + ts * ep[i] for i in range(m)]
        j = [alpha * ep[i] + beta * cost_i[i] for i in range(m)]
        jmin = smallest(j)
        cand = next(i for i in range(m) if j[i] <= jmin + tie)
        new = cand if cand != sel and held >= bank.min_dwell_samples and j[cand] < j[sel] - hyst else sel
        held = 0 if new != sel else held + 1
        sel = new
        x = [[ad[i][0] * x[i][0] + ad[i][1] * x[i][1] + bd[i][0] * a,
              ad[i][2] * x[i][0] + ad[i][3] * x[i][1] + bd[i][1] * a] for i in range(m)]
        sels.append(sel)
        costs.append(j)
    return np.array(sels), costs


@pytest.mark.parametrize("name", ("threshold", "tie_hysteresis_dwell"))
def test_renormalisation_changes_no_decision_in_exact_arithmetic(name):
    """In exact arithmetic the renormalised bank selects exactly what the paper's cost (9)
    selects, and every cost difference J_i - J_0 is the same at every sample (the shift is common
    to all models: estimator.py's module docstring has the proof). The record switches often
    (noise, a fast sine), so the tie, hysteresis and dwell comparisons are all exercised."""
    bank = make_design(_spec(name), gains=None).bank
    n = 600
    t = np.arange(n) * bank.sample_time_s
    rng = np.random.default_rng(3)
    ay = 6.0 * np.sin(2 * np.pi * 3.0 * t) + 0.05 * rng.standard_normal(n)
    truth = bank.models[3]
    x, phi = np.zeros(2), np.empty(n)
    for k in range(n):
        phi[k] = x[0]
        x = truth.ad @ x + truth.bd[:, 0] * ay[k]
    phi = phi + 2e-4 * rng.standard_normal(n)
    s1, j1 = _exact_bank(bank, ay, phi, renormalise=True)
    s0, j0 = _exact_bank(bank, ay, phi, renormalise=False)
    np.testing.assert_array_equal(s1, s0)
    m = len(bank.models)
    assert all(j1[k][i] - j1[k][0] == j0[k][i] - j0[k][0] for k in range(n) for i in range(1, m))
    assert np.count_nonzero(np.diff(s1)) >= 5 and len(set(s1.tolist())) >= 3
    # And the float64 mirror (BankRunner) selects what exact arithmetic selects on this record.
    np.testing.assert_array_equal(run_bank(bank, ay, phi).selected, s1)


PLANT_A, PLANT_B = 5, 2  # h = 0.75 m until 23 h, then 0.6 m


def _drive(tmp_path: Path, scalar: str, cc: str) -> tuple[list[tuple[float, int]], dict[str, float]]:
    """Build runtime/test/rd_long_drive_test.c against a header of the bundled Table 2 estimator
    in ``scalar`` and run it (24 h at 1 kHz: 86.4 million rd_step)."""
    d = _spec("threshold")
    d["name"] = "drive"
    d["output"] = {"c_scalar": scalar}
    des = make_design(d)
    gen = tmp_path / scalar
    header = write_header(des, gen)
    ms = des.bank.models

    def rows(attr):
        return ",\n".join("    {" + ", ".join(repr(float(v)) for v in getattr(ms[i], attr).ravel()) + "}"
                           for i in (PLANT_A, PLANT_B))

    (gen / "drive_plant.h").write_text(f"static const double plant_ad[2][4] = {{\n{rows('ad')}\n}};\n"
                                       f"static const double plant_bd[2][2] = {{\n{rows('bd')}\n}};\n")
    exe = tmp_path / f"drive_{scalar}"
    run([cc, *WARN, "-O2", *(["-DRD_REAL_IS_DOUBLE=1"] if scalar == "double" else []),
         '-DRD_TEST_HEADER="drive.h"', "-DRD_TEST_P=drive", "-DRD_TEST_PU=DRIVE",
         '-DDRIVE_PLANT_HEADER="drive_plant.h"', f"-I{RUNTIME}", f"-I{header.parent}", f"-I{gen}",
         RUNTIME / "test" / "rd_long_drive_test.c", RUNTIME_C, *c_sources(header), "-lm", "-o", exe])
    out = run([exe], timeout=600).stdout
    maneuvers = [(float(t), int(s)) for t, s in re.findall(r"^maneuver (\S+) (\d+)$", out, re.M)]
    summary = {k: float(v) for k, v in re.findall(r"^(\w+) (\S+)$", out, re.M) if k != "maneuver"}
    return maneuvers, summary


@pytest.mark.slow
def test_24_hour_drive_at_1_khz_keeps_the_costs_bounded_and_the_selection_alive(tmp_path):
    """The C runtime over 24 h at 1 kHz (86.4 million samples, in C: rd_long_drive_test.c) with
    the bundled estimator (p = 2, no forgetting: the issue's case), sensor noise, a maneuver
    every hour, a spike every 10 min, and the true model changed from h = 0.75 m to 0.6 m after
    23 h, one maneuver every 15 s from then on. Float and double builds:

    - every cost stays finite and >= 0 (checked every 1000 samples), the smallest stays at the
      size of one increment (without the renormalisation it would be the day's accumulated noise,
      about 1), and every spike is rejected and counted, nothing else;
    - before the change the selection after each maneuver is the true model; after it the bank
      walks to the new true model within the last hour (the way the paper's lambda = 0 cost
      weighs 23 h of evidence) and stays there;
    - the float build selects what the double build selects (float32 keeps resolving the cost
      increments after a day: without the renormalisation it selects model 0 from the first
      hour on and walks the wrong way after the change)."""
    cc = require_tool("gcc")
    runs = {scalar: _drive(tmp_path, scalar, cc) for scalar in ("float", "double")}
    change = 23 * 3600.0
    for scalar, (man, s) in runs.items():
        assert s["steps"] == 86_400_000 and s["change_step"] == 82_800_000, scalar
        assert s["spikes"] == 143 and s["rejected"] == s["spikes"] and s["not_ok"] == s["spikes"], scalar
        assert s["checks"] == 86_400 and s["bad_checks"] == 0, scalar
        assert math.isfinite(s["max_cost_i"]) and s["max_cost_i"] < 1e3, scalar
        assert math.isfinite(s["max_cost_j"]) and s["max_cost_j"] < 1e3, scalar
        assert s["max_cost_min"] < 1e-4, scalar
        before = [sel for t, sel in man if t < change]
        after = [(t, sel) for t, sel in man if t >= change]
        assert len(before) == 22 and all(sel == PLANT_A for sel in before), (scalar, before)
        assert len(after) == 239
        reached = next(t for t, sel in after if sel == PLANT_B)
        assert reached < change + 50 * 60.0, (scalar, reached)
        assert all(sel == PLANT_B for t, sel in after if t >= reached), scalar
        assert s["final_selected"] == PLANT_B, scalar
    (mf, _), (md, _) = runs["float"], runs["double"]
    agree = np.mean([a[1] == b[1] for a, b in zip(mf, md)])
    assert len(mf) == len(md) and agree >= 0.98, agree


# --------------------------------------------------------------------------- brake limit
def test_brake_limit_is_the_designs_saturation(variant):
    """MAX_BRAKE_FORCE_N is applied as the design's simulation saturates (kernel.py, closedloop:
    limit if u > limit, -limit if u < -limit): the C command equals clip_brake_force of the
    float32 law, with the header's float limit; a header without a limit clips at FLT_MAX, which
    changes no finite command."""
    des, lib = variant("brake_limit")
    header = Path(lib.path).parent / "s_brake_limit" / "s_brake_limit.h"
    text = header.read_text()
    assert "#define S_BRAKE_LIMIT_HAS_BRAKE_LIMIT 1" in text
    assert "#define S_BRAKE_LIMIT_MAX_BRAKE_FORCE_N 2500.0f" in text
    ay, phi = _trace(0.85, 4)
    c = lib.run(ay, phi)
    fw = _python_run(des, ay, phi)
    np.testing.assert_array_equal(c["u"], fw["u"])
    lim = np.float32(2500.0)
    sel, a32 = c["selected"], np.float32(ay)
    k = np.array([e.gain for e in des.gains.entries], dtype=np.float32)[sel]
    unclipped = np.where(c["active"] == 1, k * a32, np.float32(0.0))
    want = np.array([clip_brake_force(u, lim) for u in unclipped], dtype=np.float32)
    np.testing.assert_array_equal(c["u"], want.astype(np.float64))
    assert np.any(c["u"] == 2500.0) and np.any(c["u"] == -2500.0)  # it binds, on both sides
    # kernel.py's select form and numpy's clip agree with it on every command.
    np.testing.assert_array_equal(want, np.clip(unclipped, -lim, lim))
    # Without a limit: FLT_MAX in the header (its shortest literal), no finite command changes.
    plain = Path(variant("threshold")[1].path).parent / "s_threshold" / "s_threshold.h"
    assert "#define S_THRESHOLD_MAX_BRAKE_FORCE_N 3.4028235e+38f" in plain.read_text()
    assert np.float32(3.4028235e38) == np.finfo(np.float32).max


def test_closed_loop_with_the_brake_limit_c_equals_python(variant):
    """The project's closed loop (closedloop.simulate, which saturates the actuator at
    controller.max_brake_force_n) driven by the C controller and by FirmwareController(float32):
    bit for bit the same states, LTR and brake force; the runtime's clip binds, and the
    simulator's own saturation then changes nothing."""
    from rolldesign.sim.closedloop import simulate
    from rolldesign.sim.maneuvers import steering_wheel_deg

    des, lib = variant("brake_limit")
    spec = des.spec
    elk = spec.maneuvers["elk"]
    amp, ratio = spec.limits.max_steering_wheel_angle_deg, spec.vehicle.steering_ratio

    def loop(step):
        rng = np.random.default_rng(11)
        us = []

        def control(t, x, v, a_y):
            u = step(a_y + 0.05 * rng.standard_normal(), x[3] + 2e-4 * rng.standard_normal())
            us.append(u)
            return u

        res = simulate(des.vehicle, RollParams(0.8, 36000.0, 5000.0), speed_mps=34.4,
                       steering=lambda t: float(np.deg2rad(steering_wheel_deg(elk, np.array([t]), amp)[0])) / ratio,
                       controller=control, duration_s=3.0, time_step_s=des.bank.sample_time_s,
                       speed_dynamics="braking", max_brake_force_n=spec.controller.max_brake_force_n)
        return np.array(us), res

    lib.init()
    uc, rc = loop(lambda a, p: lib.step(a, p)[1])
    fw = FirmwareController(des, dtype=np.float32)
    up, rp = loop(lambda a, p: float(fw.step(a, p).brake_force_n))
    np.testing.assert_array_equal(uc, up)
    np.testing.assert_array_equal(rc.x, rp.x)
    np.testing.assert_array_equal(rc.ltr, rp.ltr)
    assert np.max(np.abs(uc)) == 2500.0
    np.testing.assert_array_equal(rc.u, uc)  # the simulator's saturation found nothing to clip


# --------------------------------------------------------------------------- link-time capacity
_CALLER = r"""
#include "{name}.h"
#include "rolldesign_runtime.h"
static const rd_config cfg = RD_CONFIG({name}, {P});
static rd_state st;
int main(void) {{ rd_output o; return rd_init(&st, &cfg) != RD_OK || rd_step(&st, 1.0f, 0.0f, &o) != RD_OK; }}
"""


def test_a_caller_built_with_another_capacity_or_scalar_does_not_link(tmp_path):
    """The runtime built with the defaults (RD_MAX_MODELS 32, float) defines rd_init_float_m32: a
    caller built with RD_MAX_MODELS=16 (which would allocate a smaller rd_state than the runtime
    writes) or with RD_REAL_IS_DOUBLE=1 fails to link, naming the symbol; a matching caller
    links and runs. The same holds for a C++ caller."""
    cc, cxx = require_tool("gcc"), require_tool("g++")
    d = spec_dict("mmst_table2")
    des = make_design(d)
    hdr = write_header(des, tmp_path / "f")
    d["output"] = {"c_scalar": "double"}
    hdr_d = write_header(make_design(d), tmp_path / "d")
    rt = tmp_path / "rt.o"
    run([cc, *WARN, "-O2", f"-I{RUNTIME}", "-c", RUNTIME_C, "-o", rt])
    src = tmp_path / "caller.c"
    src.write_text(_CALLER.format(name="mmst_table2", P="MMST_TABLE2"))

    def link(compiler, flags, header, defs):
        obj = tmp_path / "caller.o"
        run([compiler, *flags, "-O2", *defs, f"-I{RUNTIME}", f"-I{header.parent}", "-c", src, "-o", obj])
        tables = []  # the generated tables (split layout), built as C
        for i, c in enumerate(c_sources(header)):
            tables.append(tmp_path / f"tables{i}.o")
            run([cc, *WARN, "-O2", f"-I{header.parent}", "-c", c, "-o", tables[-1]])
        return subprocess.run([compiler, obj, *tables, rt, "-o", tmp_path / "a.out"], capture_output=True, text=True)

    for compiler, flags in ((cc, WARN), (cxx, WARN_CXX)):
        ok = link(compiler, flags, hdr, [])
        assert ok.returncode == 0, ok.stderr
        assert subprocess.run([tmp_path / "a.out"]).returncode == 0
        small = link(compiler, flags, hdr, ["-DRD_MAX_MODELS=16"])
        assert small.returncode != 0 and "rd_init_float_m16" in small.stderr, small.stderr
        dbl = link(compiler, flags, hdr_d, ["-DRD_REAL_IS_DOUBLE=1"])
        assert dbl.returncode != 0 and "rd_init_double_m32" in dbl.stderr, dbl.stderr


# --------------------------------------------------------------------------- spec, header, JSON, A2L
def _load(overrides: dict):
    from rolldesign.spec.loader import load_spec_text

    from .helpers import spec_text

    return load_spec_text(spec_text("mmst_table2", overrides=overrides, no_design=True), "specs/mmst_table2.yaml")


def _problems(overrides: dict) -> list[str]:
    from rolldesign.errors import SpecError

    with pytest.raises(SpecError) as info:
        _load(overrides)
    return [p.format() for p in info.value.problems]


def test_plausible_keys_defaults_and_checks():
    from rolldesign.spec.schema import plausible_roll_rad

    spec = _load({}).spec
    assert (spec.estimator.plausible.max_abs_ay_mps2, spec.estimator.plausible.max_abs_roll_rad) == (30.0, None)
    assert plausible_roll_rad(spec) == 0.6  # (2 x 0.2657 < 0.6)
    # A soft-rolling vehicle gets twice its roll angle at the LTR limit, not a load-time error.
    soft = _load({"uncertainty": {"roll_stiffness_nm_per_rad": [20000]}}).spec
    assert plausible_roll_rad(soft) == pytest.approx(2 * 1300 * 9.81 * 1.5 / (2 * 20000))
    custom = _load({"estimator": {"plausible": {"max_abs_ay_mps2": 20.0, "max_abs_roll_rad": 0.4}}}).spec
    assert custom.estimator.plausible.max_abs_ay_mps2 == 20.0
    # The bound must let through what the law acts on: above the activation threshold (4.0) ...
    (msg,) = _problems({"estimator": {"plausible": {"max_abs_ay_mps2": 4.0}}})
    assert "estimator.plausible.max_abs_ay_mps2" in msg and "activation_threshold_mps2" in msg
    # ... and above the roll angle of the LTR limit at rest (1300 * 9.81 * 1.5 / (2 * 36000)).
    (msg,) = _problems({"estimator": {"plausible": {"max_abs_roll_rad": 0.25}}})
    assert "estimator.plausible.max_abs_roll_rad" in msg and "0.265688" in msg
    # Schema: positive, finite, physical; no unknown keys.
    for bad in ({"max_abs_ay_mps2": 0.0}, {"max_abs_ay_mps2": -30.0}, {"max_abs_roll_rad": 2.0},
                {"max_abs_roll_rate_radps": 3.0}):
        assert any("estimator.plausible" in p for p in _problems({"estimator": {"plausible": bad}})), bad


def test_plausible_constants_in_header_json_a2l_and_their_noise_class():
    from rolldesign.emit.a2l import emit_a2l
    from rolldesign.emit.jsonout import build_json
    from rolldesign.emit.noise import noise_model

    from rolldesign.emit.header import emit_header

    des = make_design(_spec("brake_limit"), gains=None)  # (the JSON's gain section needs a design: section)
    text = emit_header(des)
    assert "#define S_BRAKE_LIMIT_PLAUSIBLE_MAX_ABS_AY_MPS2 30.0f" in text
    assert "#define S_BRAKE_LIMIT_PLAUSIBLE_MAX_ABS_ROLL_RAD 0.6f" in text
    est = build_json(des)["estimator"]
    assert est["plausible"]["max_abs_ay_mps2"] == 30.0 and est["plausible"]["max_abs_roll_rad"] == 0.6
    nm = noise_model(des)
    for sym in ("plausible_max_abs_ay_mps2", "plausible_max_abs_roll_rad", "max_brake_force_n"):
        assert nm.for_symbol(sym).kind == "exact", sym
    for path in ("estimator.plausible.max_abs_ay_mps2", "estimator.plausible.max_abs_roll_rad"):
        assert nm.for_json(path).kind == "exact", path
    a2l = emit_a2l(des)
    for name, member in (("PLAUSIBLE_MAX_ABS_AY_MPS2", "plausible_max_abs_ay_mps2"),
                         ("PLAUSIBLE_MAX_ABS_ROLL_RAD", "plausible_max_abs_roll_rad"),
                         ("MAX_BRAKE_FORCE_N", "max_brake_force_n")):
        block = re.search(rf"/begin CHARACTERISTIC S_BRAKE_LIMIT_{name} .*?/end CHARACTERISTIC", a2l, re.S).group(0)
        assert f"member {member} of the caller's rd_config" in block, name
    for key in ("characteristic.plausible_max_abs_ay_mps2", "characteristic.plausible_max_abs_roll_rad"):
        assert nm.for_a2l(key).kind == "exact"

"""benchmarks/bench_runtime.py (the footprint and cost report of docs/firmware.md) runs, and its
numbers have the structure the docs state: no static data in the runtime, 41 bytes of flash per
bank model, a 16-byte-per-model state, a cost linear in the bank size. No timing assertions."""

from __future__ import annotations

import importlib.util

import pytest

from .test_runtime_support import ROOT, require_tool


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_runtime", ROOT / "benchmarks" / "bench_runtime.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_bench_runtime_measures_footprint_and_cost(bench):
    for tool in ("gcc", "valgrind", "arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-objdump"):
        require_tool(tool)
    res = bench.measure()
    text, data, bss = res["runtime"]
    assert data == 0 and bss == 0 and 0 < text < 8192
    sizes = res["sizes"]
    flash = {n: t + d for (n, t, d, _) in sizes.values()}
    # Float tables with gains: Ad 16 + Bd 8 + CG 4 + k 4 + c 4 (the roll_ltr law's LTR estimate)
    # + gain 4 + feasible 1 bytes per model.
    assert flash[64] - flash[8] == 41 * 56
    assert all(b == 0 for (_, _, _, b) in sizes.values())  # tables are const: flash only
    # rd_state: x (8) + I (4) + J (4) per model, plus cfg pointer, selected, held, the activation
    # law's on flag and on-sample counter, and (issue 13) the init stamp, the rejected-sample
    # counter and the costs' minimum, the next sample's shift (32-bit target).
    assert res["state"] == {cap: 16 * cap + 32 for cap in (8, 32, 64)}
    ir = [res["cg"][n] for n in bench.BANK_SIZES]
    assert ir == sorted(ir) and 10 < res["ir_per_model"] < 200
    c = res["cycles"]
    assert 2 <= c["loops"] <= 3 and 20 < c["per_model_cycles"] < 300 and not c["calls"]
    assert bench.BEGIN in bench.report(res) and "at most" in bench.report(res)

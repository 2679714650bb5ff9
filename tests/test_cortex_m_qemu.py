"""The reference C runtime on an emulated Cortex-M4F (issue 13, item 9): QEMU's ``mps2-an386``
board runs a bare-metal firmware (runtime/test/cortex_m/: startup, linker script, semihosting)
built with arm-none-eabi-gcc for the Cortex-M4F, on recorded elk traces compiled into it. It
prints per sample the model in force and the brake force as the bits of its IEEE single, and
those lines must equal, bit for bit, (a) the same main.c built with the same runtime on the host
and (b) the Python reference (``run_bank(dtype=float32)`` + the float32 threshold law, and
``BankRunner`` + ``RollLtrActivation`` in float32 for the roll_ltr law).

The firmware also measures each rd_step: its instructions (SysTick under ``-icount``, see
runtime/test/cortex_m/target.c; checked here against QEMU's own per-instruction trace) and its
stack high-water mark (painting; checked against ``-fstack-usage``). ``python -m
tests.test_cortex_m_qemu`` prints those figures for docs/firmware.md ("On an emulated
Cortex-M4").

Outside CI a missing arm-none-eabi-gcc or qemu-system-arm skips, naming the Debian package;
with ``CI`` set it fails (``.ci/run`` installs both). Each QEMU run is bounded by a timeout;
the module takes about 10 s.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rolldesign.design.estimator import run_bank

from .test_runtime import _roll_design, _roll_python, _trace
from .test_runtime_support import (
    ARM_FLAGS, RUNTIME, RUNTIME_C, WARN, bundled_design, c_sources, proportional_reference, require_tool, run,
    write_header,
)

CM = RUNTIME / "test" / "cortex_m"
# One vehicle per activation law: specs/mmst_table2.yaml as `rolldesign synth` designs it
# (accel_threshold), and the same vehicle and gains under the roll_ltr law at the levels of
# specs/mmst_table2_hardened.yaml (built here, so this test does not follow that spec's hardening).
VEHICLES = ("mmst_table2", "mmst_table2_roll_ltr")
ROLL_LTR_LEVELS = dict(on_level=0.5, off_level=0.4, min_on_time_s=0.2)
# Noisy elk tests of tests/test_runtime.py (4 s at 1 kHz), true h 0.62 and 0.70 m: within the
# plausible range of the header (|phi| <= 0.6 rad), so that every sample is an RD_OK step.
TRACES = ("h0.62_noise", "h0.70_noise")
# -icount shift=7: 128 ns of virtual time per instruction, 3.2 SysTick counts at 25 MHz, so a
# count difference gives the instruction count exactly (target.c). Firmware and QEMU must agree.
ICOUNT_SHIFT = 7
QEMU_TIMEOUT_S = 30.0
FP_FLAGS = ["-ffp-contract=off"]  # the runtime's pragma does it too; docs/firmware.md, FMA
TARGET_FLAGS = [*(f for f in ARM_FLAGS if not f.startswith("-O")), *FP_FLAGS, "-ffunction-sections",
                "-fdata-sections"]  # the optimisation level is a parameter


def qemu_command(elf: Path, semihosting_out: Path, *, extra: tuple = ()) -> list:
    """The QEMU command line: the MPS2 board with the AN386 image (Cortex-M4F), no display,
    semihosting on (its console into a file, apart from QEMU's own messages on stderr), the
    instruction-counting clock, the firmware ELF."""
    return ["qemu-system-arm", "-M", "mps2-an386", "-nographic",
            "-chardev", f"file,id=semihost,path={semihosting_out}",
            "-semihosting-config", "enable=on,target=native,chardev=semihost",
            "-icount", f"shift={ICOUNT_SHIFT}", *extra, "-kernel", elf]


# --------------------------------------------------------------------------- inputs and builds
@dataclasses.dataclass(frozen=True)
class Inputs:
    """Generated headers and fw_input.h (vehicles and traces) under one directory."""

    include_dirs: tuple[Path, ...]
    traces: tuple[tuple[np.ndarray, np.ndarray], ...]  # float32 (a_y, phi) per trace


@functools.lru_cache(maxsize=None)
def vehicle_design(name: str):
    if name == "mmst_table2_roll_ltr":
        return _roll_design(ROLL_LTR_LEVELS, name)
    return bundled_design(name)


def _c_float(v: np.float32) -> str:
    return float(v).hex() + "f"  # a hex literal: exact for the float it came from


def write_inputs(out: Path, *, n_samples: int | None = None) -> Inputs:
    """The headers of VEHICLES and fw_input.h with TRACES (their first n_samples samples)."""
    dirs = [write_header(vehicle_design(name), out / "generated").parent for name in VEHICLES]
    traces = []
    for key in TRACES:
        ay, phi = _trace(key)
        traces.append((np.asarray(ay[:n_samples], np.float32), np.asarray(phi[:n_samples], np.float32)))
    start = np.cumsum([0] + [len(a) for a, _ in traces])
    ay = np.concatenate([a for a, _ in traces])
    phi = np.concatenate([p for _, p in traces])
    lines = ["/* fw_input.h - written by tests/test_cortex_m_qemu.py: the vehicles and the traces. */",
             *(f'#include "{name}.h"' for name in VEHICLES),
             "#define FW_VEHICLES(X) " + " ".join(f"X({n}, {n.upper()})" for n in VEHICLES),
             f"#define FW_N_TRACES {len(traces)}u",
             "static const unsigned long fw_trace_start[FW_N_TRACES + 1u] = {"
             + ", ".join(f"{int(s)}ul" for s in start) + "};",
             f"static const float fw_trace_ay[{len(ay)}] = {{" + ", ".join(map(_c_float, ay)) + "};",
             f"static const float fw_trace_phi[{len(phi)}] = {{" + ", ".join(map(_c_float, phi)) + "};"]
    inp = out / "input"
    inp.mkdir(parents=True, exist_ok=True)
    (inp / "fw_input.h").write_text("\n".join(lines) + "\n")
    return Inputs(include_dirs=(*dirs, inp), traces=tuple(traces))


def _includes(inputs: Inputs) -> list[str]:
    return [f"-I{RUNTIME}", f"-I{CM}", *(f"-I{d}" for d in inputs.include_dirs)]


def build_target(inputs: Inputs, out: Path, *, opt: str, defines: tuple[str, ...] = ()) -> Path:
    """fw.elf for the mps2-an386 (startup.c, target.c, main.c, the runtime; link.ld), strict
    warnings, the runtime's stack frames in out/*.su (-fstack-usage)."""
    cc = require_tool("arm-none-eabi-gcc")
    out.mkdir(parents=True, exist_ok=True)
    elf = out / "fw.elf"
    run([cc, *WARN, *TARGET_FLAGS, opt, f"-DFW_ICOUNT_SHIFT={ICOUNT_SHIFT}", *defines, *_includes(inputs),
         "-fstack-usage",
         "-T", CM / "link.ld", "-nostartfiles", "--specs=nano.specs", "-Wl,--gc-sections",
         CM / "startup.c", CM / "target.c", CM / "main.c", RUNTIME_C, *c_sources(*inputs.include_dirs), "-o", elf],
        cwd=out)
    return elf


def build_host(inputs: Inputs, out: Path) -> Path:
    """The same main.c and runtime on the host (host.c: stdio), gcc -O2."""
    cc = require_tool("gcc")
    out.mkdir(parents=True, exist_ok=True)
    exe = out / "fw_host"
    run([cc, *WARN, "-O2", *FP_FLAGS, *_includes(inputs), CM / "host.c", CM / "main.c", RUNTIME_C,
         *c_sources(*inputs.include_dirs), "-o", exe])
    return exe


def run_qemu(elf: Path, out: Path, *, extra: tuple = ()) -> str:
    """Boot elf on the emulated board; the semihosting output, after checking exit status 0."""
    require_tool("qemu-system-arm")
    semi = out / "semihosting.txt"
    semi.unlink(missing_ok=True)
    cmd = [str(c) for c in qemu_command(elf, semi, extra=extra)]
    try:
        p = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=QEMU_TIMEOUT_S)
    except subprocess.TimeoutExpired as exc:
        tail = semi.read_text()[-2000:] if semi.exists() else ""
        raise AssertionError(f"QEMU did not exit within {QEMU_TIMEOUT_S} s: {' '.join(cmd)}\n"
                             f"--- firmware output (tail)\n{tail}") from exc
    text = semi.read_text() if semi.exists() else ""
    assert p.returncode == 0, (f"firmware exit status {p.returncode}: {' '.join(cmd)}\n--- stderr\n{p.stderr}\n"
                               f"--- firmware output (tail)\n{text[-2000:]}")
    return text


def stack_usage(out: Path) -> dict[str, int]:
    """Static frame sizes (bytes) of the runtime's functions from -fstack-usage."""
    su = out / "fw.elf-rolldesign_runtime.su"  # compiled and linked in one step: output-source.su
    return {ln.split("\t")[0].rsplit(":", 1)[-1]: int(ln.split("\t")[1]) for ln in su.read_text().splitlines()}


# --------------------------------------------------------------------------- output
@dataclasses.dataclass
class Output:
    runs: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]  # (vehicle, trace) -> (selected, u bits)
    measures: dict[tuple[str, int], dict[str, int]]
    compared: list[str]  # the lines both platforms print (not dwt/measure)
    dwt_counts: bool | None
    status: int


def parse(text: str) -> Output:
    runs, measures, compared, cur, rows = {}, {}, [], None, []
    dwt, status = None, None

    def close():
        if cur is not None:
            a = np.array(rows, dtype=np.int64).reshape(-1, 2)
            runs[cur] = (a[:, 0], a[:, 1].astype(np.uint32))

    for ln in text.splitlines():
        f = ln.split()
        if f[0] == "dwt":
            dwt = f[1] == "1"
            continue
        if f[0] == "measure":
            measures[(f[1], int(f[2]))] = dict(zip(("n", "sum", "min", "max", "stack"), map(int, f[3:8])))
            continue
        compared.append(ln)
        if f[0] == "run":
            close()
            cur, rows = (f[1], int(f[2])), []
        elif f[0] == "end":
            close()
            cur, status = None, int(f[1])
        else:
            rows.append((int(f[0]), int(f[1], 16)))
    assert status is not None, "the firmware output has no end line"
    return Output(runs=runs, measures=measures, compared=compared, dwt_counts=dwt, status=status)


def python_reference(name: str, ay: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Selected model and brake-force bits of the float32 Python reference of rd_step."""
    des = vehicle_design(name)
    if des.spec.controller.activation.law == "roll_ltr":
        ref = _roll_python(des, ay, phi, np.float32)
        return ref["selected"], np.asarray(ref["u"], np.float32).view(np.uint32)
    sel = run_bank(des.bank, ay, phi, dtype=np.float32).selected
    return sel, proportional_reference(des, sel, ay, np.float32).astype(np.float32).view(np.uint32)


# --------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Inputs:
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    return write_inputs(tmp_path_factory.mktemp("cortex_m_inputs"))


@pytest.fixture(scope="module")
def host_output(inputs, tmp_path_factory) -> str:
    exe = build_host(inputs, tmp_path_factory.mktemp("cortex_m_host"))
    return subprocess.run([exe], capture_output=True, text=True, check=True, timeout=QEMU_TIMEOUT_S).stdout


@pytest.mark.parametrize("opt", ["-O2", "-Os"])
@pytest.mark.slow
def test_cortex_m4_on_qemu_equals_host_and_python(opt, inputs, host_output, tmp_path):
    """Every line of the emulated Cortex-M4F (selection, brake-force bits, statuses) equals the
    host build's, and both equal the float32 Python reference, for both activation laws on two
    noisy elk traces. The per-step figures are there and consistent with -fstack-usage."""
    elf = build_target(inputs, tmp_path, opt=opt)
    target = parse(run_qemu(elf, tmp_path))
    host = parse(host_output)
    assert target.status == 0 and host.status == 0
    assert target.compared == host.compared  # line for line
    assert target.dwt_counts is not None and not host.measures
    for v in VEHICLES:
        for t, (ay, phi) in enumerate(inputs.traces):
            sel, bits = target.runs[(v, t)]
            ref_sel, ref_bits = python_reference(v, ay, phi)
            np.testing.assert_array_equal(sel, ref_sel, err_msg=f"{v} trace {t}: selection")
            np.testing.assert_array_equal(bits, ref_bits, err_msg=f"{v} trace {t}: brake force bits")
            # Not vacuous: the bank switches, the law brakes both ways and is off at times.
            u = bits.view(np.float32)
            assert len(np.unique(sel)) > 1 and (u > 0).any() and (u < 0).any() and (u == 0).any()
            m = target.measures[(v, t)]
            assert m["n"] == len(ay) and 0 < m["min"] <= m["sum"] / m["n"] <= m["max"] < 5000
    # The painted high-water mark is at most rd_step's static frame plus every other runtime
    # frame (no recursion: a call chain holds each function once), and below the painted
    # kilobyte. A path may leave a few words of rd_step's own frame unwritten.
    su = stack_usage(tmp_path)
    bound = sum(su.values())
    for m in target.measures.values():
        assert su["rd_step"] - 16 <= m["stack"] <= bound < 1024, (m, su)


def _exec_trace_counts(elf: Path, log: Path) -> list[int]:
    """Instructions of every rd_step call as QEMU's own trace counts them (one instruction per
    translation block, every block logged): the instructions between the `bl rd_step` of
    target.c's plat_step and its return address."""
    dis = run([require_tool("arm-none-eabi-objdump"), "-d", elf]).stdout
    m = re.search(r"^\s*([0-9a-f]+):\s+(?:[0-9a-f]{4} ?){2}\s+bl\s+[0-9a-f]+ <rd_step>", dis, re.M)
    assert m, "no `bl rd_step` in the image"
    call = int(m.group(1), 16)
    counts, n = [], None
    pc_re = re.compile(rb"\[[0-9a-f]+/([0-9a-f]+)/")
    with log.open("rb") as f:
        for ln in f:
            mm = pc_re.search(ln)
            if not mm:
                continue
            pc = int(mm.group(1), 16)
            if pc == call:
                n = 0
            elif pc == call + 4 and n is not None:
                counts.append(n)
                n = None
            elif n is not None:
                n += 1
    return counts


@pytest.mark.slow
def test_instruction_count_is_qemus_exec_trace(tmp_path):
    """The per-step instruction figures of target.c (SysTick under -icount) are QEMU's own count
    of the instructions rd_step executes, entry to return: on 40 samples of each trace, with
    every instruction its own translation block and every block logged."""
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    short = write_inputs(tmp_path / "in", n_samples=40)
    elf = build_target(short, tmp_path / "fw", opt="-O2")
    log = tmp_path / "exec.log"
    trace = ("-d", "exec,nochain", "-D", log)
    try:
        text = run_qemu(elf, tmp_path, extra=("-accel", "tcg,one-insn-per-tb=on", *trace))
    except AssertionError:  # QEMU before 8.1 has -singlestep instead
        text = run_qemu(elf, tmp_path, extra=("-singlestep", *trace))
    out = parse(text)
    counts = _exec_trace_counts(elf, log)
    keys = [(v, t) for v in VEHICLES for t in range(len(TRACES))]
    assert len(counts) == 40 * len(keys)
    for i, key in enumerate(keys):
        c = counts[40 * i:40 * (i + 1)]
        m = out.measures[key]
        # SysTick under -icount counts 3.2 per instruction: a step's rounded count can be one off
        # where a count falls on a rounding boundary; the exec trace is exact.
        assert abs(m["sum"] - sum(c)) <= len(c) and abs(m["min"] - min(c)) <= 1 and abs(m["max"] - max(c)) <= 1, \
            (key, m, c)


# --------------------------------------------------------------------------- figures
def figures(work: Path) -> str:
    """The figures of docs/firmware.md, "On an emulated Cortex-M4" (markdown)."""
    inputs = write_inputs(work / "in")
    ver = run([require_tool("arm-none-eabi-gcc"), "--version"]).stdout.splitlines()[0]
    qver = run([require_tool("qemu-system-arm"), "--version"]).stdout.splitlines()[0]
    rows, dwt = [], None
    for opt, cap in (("-O2", 32), ("-Os", 32), ("-O2", 8), ("-Os", 8)):
        out = work / f"{opt.lstrip('-')}_{cap}"
        elf = build_target(inputs, out, opt=opt, defines=(f"-DRD_MAX_MODELS={cap}",))
        res = parse(run_qemu(elf, out))
        assert res.status == 0
        dwt = res.dwt_counts
        su = stack_usage(out)
        for v in VEHICLES:
            law = vehicle_design(v).spec.controller.activation.law
            ms = [res.measures[(v, t)] for t in range(len(TRACES))]
            n = sum(m["n"] for m in ms)
            rows.append(f"| `{opt}` | {cap} | `{v}` ({law}, {len(vehicle_design(v).bank.models)} models) "
                        f"| {min(m['min'] for m in ms)} | {sum(m['sum'] for m in ms) / n:.1f} | "
                        f"{max(m['max'] for m in ms)} | {max(m['stack'] for m in ms)} | {su['rd_step']} |")
    head = (f"Measured by `python -m tests.test_cortex_m_qemu` ({ver}; {qver}; `-M mps2-an386 -icount "
            f"shift={ICOUNT_SHIFT}`; {sum(len(a) for a, _ in inputs.traces)} samples per vehicle; "
            f"DWT cycle counter modelled: {'yes' if dwt else 'no'}).\n\n"
            "| build | `RD_MAX_MODELS` | vehicle | instructions per `rd_step`: min | mean | max | "
            "stack (B), painted | `-fstack-usage` of `rd_step` (B) |\n"
            "|---|---:|---|---:|---:|---:|---:|---:|\n")
    return head + "\n".join(rows) + "\n"


if __name__ == "__main__":  # python -m tests.test_cortex_m_qemu
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        sys.stdout.write(figures(Path(d)))

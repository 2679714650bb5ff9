"""Footprint and cost of the reference C runtime (runtime/) on a Cortex-M4F, for docs/firmware.md.

Measures, all in one run:

1. Flash and RAM (``arm-none-eabi-size``, ``-mcpu=cortex-m4 -mthumb -mfloat-abi=hard
   -mfpu=fpv4-sp-d16 -O2``): the runtime object; each vehicle's binding (the generated header's
   tables that RD_CONFIG references plus the const config); the caller's ``rd_state``; a complete
   image (runtime + one vehicle + runtime/examples/firmware_main.c, newlib nano + nosys).
2. Instructions per ``rd_step`` on the host (``valgrind --tool=callgrind --toggle-collect=rd_step``,
   gcc -O2, x86-64) for banks of 1 to 64 models on a simulated elk test, and the least-squares
   split into a fixed part and a part per bank model.
3. A cycle estimate for the Cortex-M4: the -O2 Thumb-2 code of ``rd_step`` is disassembled, its
   loops (back-edges) found, and every instruction weighted with its cycle count from the
   Cortex-M4 Technical Reference Manual (loads/stores 2, taken branches 3, FPU add/mul 1, ...).
   Every instruction of a loop counts once per bank model, every other one once per step (both
   paths of every branch included): an upper estimate, without flash wait states (an STM32F4's
   ART accelerator caches a loop of this size).

Usage:  python benchmarks/bench_runtime.py [--write-docs]
(--write-docs replaces the block between the bench_runtime markers in docs/firmware.md).
Needs gcc, valgrind, gcc-arm-none-eabi and libnewlib-arm-none-eabi (Debian packages).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.test_runtime_support import (  # noqa: E402
    ARM_FLAGS, EXAMPLES, RUNTIME, RUNTIME_C, WARN, bank_spec, bundled_design, make_design, open_loop_trace,
    c_sources, write_header,
)
from rolldesign.model.vehicle import RollParams  # noqa: E402

BANK_SIZES = (1, 8, 16, 32, 64)
F_CPU_HZ = 168e6
RATE_HZ = 1000.0
MAX_MODELS_BENCH = 64
DOCS = ROOT / "docs" / "firmware.md"
BEGIN, END = "<!-- bench_runtime:begin -->", "<!-- bench_runtime:end -->"


def sh(cmd, **kw) -> str:
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if p.returncode != 0:
        raise SystemExit(f"failed: {' '.join(map(str, cmd))}\n{p.stdout}\n{p.stderr}")
    return p.stdout


def arm_size(obj: Path) -> tuple[int, int, int]:
    """(text, data, bss) in bytes; text includes .rodata (flash = text + data, RAM = data + bss)."""
    line = sh(["arm-none-eabi-size", obj]).splitlines()[1].split()
    return int(line[0]), int(line[1]), int(line[2])


BIND = """#include "{name}.h"
#include "rolldesign_runtime.h"
const rd_config {name}_rd_config = RD_CONFIG({name}, {P});
#if {P}_HAS_SLIDING_MODE
const rd_sliding_config {name}_rd_sliding = RD_SLIDING_CONFIG({name}, {P});
#if {P}_SM_HAS_ROBUST
const rd_sliding_config {name}_rd_sliding_robust = RD_SLIDING_CONFIG_ROBUST({name}, {P});
#endif
#endif
"""

STATE = """#include "rolldesign_runtime.h"
rd_state bench_state;
"""

BENCH_MAIN = r"""
#include <stdio.h>
#include "{name}.h"
#include "rolldesign_runtime.h"
static const rd_config cfg = RD_CONFIG({name}, {P});
static double ay[20000], phi[20000];
int main(int argc, char **argv)
{{
    static rd_state st;
    rd_output o;
    int n = 0, k;
    unsigned int sum = 0u;
    FILE *f = fopen(argv[1], "r");
    (void)argc;
    while (n < 20000 && fscanf(f, "%lf %lf", &ay[n], &phi[n]) == 2) ++n;
    fclose(f);
    if (rd_init(&st, &cfg) != RD_OK) return 1;
    for (k = 0; k < n; ++k) {{
        rd_step(&st, (rd_real_t)ay[k], (rd_real_t)phi[k], &o);
        sum += o.selected;
    }}
    printf("%d %u\n", n, sum);
    return 0;
}}
"""

# Cortex-M4 cycle counts (ARM DDI 0439B, tables 3-1 and 7-1); N = registers transferred.
_CYCLES = [
    (r"^v(add|sub|mul|neg|abs|mov|cmp|cmpe|cvt)", 1),
    (r"^vmrs", 1),
    (r"^v(n?ml[as]|fm[as]|fnm[as])", 3),
    (r"^v(div|sqrt)", 14),
    (r"^v(ldr|str)", 2),
    (r"^(ldrd|strd)", 3),
    (r"^(ldr|str)", 2),
    (r"^(udiv|sdiv)", 12),
    (r"^b(l|lx|x)?(eq|ne|cs|cc|hs|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le|al)?(\.[nw])?$", 3),
    (r"^(cbz|cbnz)", 3),
]


def _cycles(mnem: str, ops: str) -> int:
    m = mnem.split(".")[0] if not mnem.startswith("v") else mnem
    if re.match(r"^(push|pop|ldm|stm|vpush|vpop|vldm|vstm)", m):
        regs = re.search(r"\{([^}]*)\}", ops)
        n = 1
        if regs:
            n = 0
            for part in regs.group(1).split(","):
                part = part.strip()
                a = re.match(r"([rsd])(\d+)-[rsd](\d+)", part)
                n += int(a.group(3)) - int(a.group(2)) + 1 if a else 1
        return 1 + n + (2 if m.startswith("pop") and "pc" in ops else 0)
    for pat, c in _CYCLES:
        if re.match(pat, m):
            return c
    return 1  # integer data processing, it, mov, cmp, ...


def disassemble(obj: Path, func: str) -> list[tuple[int, str, str]]:
    text = sh(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", obj])
    out, inside = [], False
    for ln in text.splitlines():
        if re.match(rf"^[0-9a-f]+ <{func}>:", ln):
            inside = True
            continue
        if inside:
            if not ln.strip():
                break
            m = re.match(r"^\s*([0-9a-f]+):\s+(\S+)\s*(.*)$", ln)
            if m:
                out.append((int(m.group(1), 16), m.group(2), m.group(3)))
    return out


_COND = "eq|ne|cs|cc|hs|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le"


def _branch(mnem: str, ops: str) -> tuple[str, int | None]:
    """('cond' | 'jump' | 'ret' | '', target) of one Thumb-2 instruction."""
    m = mnem.split(".")[0]
    tgt = re.search(r"(?:^|\s|,\s*)([0-9a-f]+) <", ops)
    target = int(tgt.group(1), 16) if tgt else None
    if m in ("cbz", "cbnz") or re.fullmatch(rf"b({_COND})", m):
        return "cond", target
    if m == "b":
        return "jump", target
    if (m == "bx" and "lr" in ops) or (m == "pop" and "pc" in ops):
        return "ret", None
    return "", None


def cycle_estimate(obj: Path, func: str = "rd_step") -> dict:
    """Per-iteration (all loops) and fixed cycles of ``func`` from its disassembly (see the
    module docstring).

    The loops are the natural loops of the control-flow graph (a back-edge u -> v where v
    dominates u), not address ranges: GCC places cold blocks after the loop and jumps back."""
    ins = [x for x in disassemble(obj, func) if not x[1].startswith(".")]
    addr = [a for a, _, _ in ins]
    index = {a: i for i, a in enumerate(addr)}
    leaders = {0}
    for i, (a, m, o) in enumerate(ins):
        kind, t = _branch(m, o)
        if kind:
            if i + 1 < len(ins):
                leaders.add(i + 1)
            if t is not None and t in index:
                leaders.add(index[t])
    starts = sorted(leaders)
    blocks = [(s, (starts[k + 1] if k + 1 < len(starts) else len(ins))) for k, s in enumerate(starts)]
    block_of = {s: k for k, (s, _) in enumerate(blocks)}
    succ: list[set[int]] = []
    for s, e in blocks:
        kind, t = _branch(ins[e - 1][1], ins[e - 1][2])
        out = set()
        if kind in ("cond", "jump") and t in index:
            out.add(block_of[index[t]])
        if kind in ("cond", "") and e < len(ins):
            out.add(block_of[e])
        succ.append(out)
    nb = len(blocks)
    pred = [set() for _ in range(nb)]
    for u in range(nb):
        for v in succ[u]:
            pred[v].add(u)
    dom = [set(range(nb)) for _ in range(nb)]
    dom[0] = {0}
    changed = True
    while changed:  # iterative dominators (the graph has a few dozen blocks)
        changed = False
        for v in range(1, nb):
            new = {v} | (set.intersection(*(dom[u] for u in pred[v])) if pred[v] else set())
            if new != dom[v]:
                dom[v], changed = new, True
    loops: dict[int, set[int]] = {}
    for u in range(nb):
        for v in succ[u]:
            if v in dom[u]:  # back-edge u -> v: the natural loop of header v
                body, stack = {v}, []  # the header is never expanded
                if u != v:
                    body.add(u)
                    stack.append(u)
                while stack:
                    w = stack.pop()
                    for x in pred[w]:
                        if x not in body:
                            body.add(x)
                            stack.append(x)
                loops.setdefault(v, set()).update(body)
    merged: list[set[int]] = []  # loops sharing blocks (two back-edges of one loop) are one loop
    for body in loops.values():
        for other in [m for m in merged if m & body]:
            merged.remove(other)
            body = body | other
        merged.append(body)
    in_loop = set().union(*merged) if merged else set()
    cyc = [_cycles(m, o) for _, m, o in ins]
    per_model = sum(cyc[i] for b in in_loop for i in range(*blocks[b]))
    fixed = sum(cyc[i] for b in range(nb) if b not in in_loop for i in range(*blocks[b]))
    loop_ins = sum(blocks[b][1] - blocks[b][0] for b in in_loop)
    calls = [o for _, m, o in ins if m.split(".")[0] == "bl"]
    detail = [(sum(blocks[b][1] - blocks[b][0] for b in body), sum(cyc[i] for b in body for i in range(*blocks[b])))
              for body in sorted(merged, key=min)]
    return {"loops": len(merged), "loop_instructions": loop_ins, "instructions": len(ins), "detail": detail,
            "per_model_cycles": per_model, "fixed_cycles": fixed, "calls": calls}


def callgrind_ir(exe: Path, trace: Path, work: Path) -> tuple[float, int]:
    out = work / f"cg.{exe.name}"
    p = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--toggle-collect=rd_step",
                        str(exe), str(trace)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    n = int(p.stdout.split()[0])
    totals = re.search(r"^(?:summary|totals):\s+(\d+)", out.read_text(), re.M)
    return int(totals.group(1)) / n, n


def measure() -> dict:
    res: dict = {"sizes": {}, "cg": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        gen = work / "gen"
        designs = {"mmst_table2": bundled_design("mmst_table2"), "lmi_bus": bundled_design("lmi_bus")}
        for n in BANK_SIZES:
            designs[f"bank{n}"] = make_design(bank_spec(n))
        gen_ho = work / "gen_header_only"  # the per-vehicle flash: the tables the runtime reads
        for des in designs.values():
            write_header(des, gen)
            write_header(des, gen_ho, layout="header_only")
        arm = ["arm-none-eabi-gcc", *WARN, *ARM_FLAGS, f"-I{RUNTIME}"]
        # 1. flash / RAM
        rt = work / "rolldesign_runtime.o"
        sh([*arm, "-c", RUNTIME_C, "-o", rt])
        res["runtime"] = arm_size(rt)
        res["cycles"] = cycle_estimate(rt)
        res["cycles_sm"] = cycle_estimate(rt, "rd_sliding_command")
        for name, des in designs.items():
            src = work / f"bind_{name}.c"
            src.write_text(BIND.format(name=name, P=name.upper()))
            o = work / f"bind_{name}.o"
            sh([*arm, f"-DRD_MAX_MODELS={MAX_MODELS_BENCH}", f"-I{gen_ho / name}", "-c", src, "-o", o])
            res["sizes"][name] = (len(des.bank.models), *arm_size(o))
            res.setdefault("sliding", {})[name] = des.sliding is not None
        for cap in (8, 32, 64):
            src = work / "state.c"
            src.write_text(STATE)
            o = work / f"state{cap}.o"
            sh([*arm, f"-DRD_MAX_MODELS={cap}", "-c", src, "-o", o])
            res.setdefault("state", {})[cap] = arm_size(o)[2]
        elf = work / "fw.elf"
        sh(["arm-none-eabi-gcc", *ARM_FLAGS, f"-I{RUNTIME}", f"-I{EXAMPLES}", f"-I{gen / 'mmst_table2'}",
            "--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections", "-ffunction-sections", "-fdata-sections",
            RUNTIME_C, EXAMPLES / "rollover_controller.c", EXAMPLES / "firmware_main.c",
            *c_sources(gen / "mmst_table2"), "-o", elf])
        res["image"] = arm_size(elf)
        # 2. host instructions per step
        des = designs["mmst_table2"]
        ay, phi = open_loop_trace(des.vehicle, RollParams(0.62, 36000.0, 5000.0), speed_mps=34.4, ts=0.001,
                                  duration_s=4.0, amplitude_deg=90.0, noise_ay=0.05, noise_phi=2e-4, seed=1)
        trace = work / "trace.txt"
        trace.write_text("".join(f"{float(a)!r} {float(p)!r}\n" for a, p in zip(ay, phi)))
        for n in BANK_SIZES:
            name = f"bank{n}"
            src = work / f"bench_{name}.c"
            src.write_text(BENCH_MAIN.format(name=name, P=name.upper()))
            exe = work / f"bench_{name}"
            sh(["gcc", "-std=c99", "-O2", f"-DRD_MAX_MODELS={MAX_MODELS_BENCH}", f"-I{RUNTIME}", f"-I{gen / name}",
                src, RUNTIME_C, *c_sources(gen / name), "-o", exe])
            res["cg"][n] = callgrind_ir(exe, trace, work)[0]
    ns = np.array(BANK_SIZES, dtype=float)
    ir = np.array([res["cg"][n] for n in BANK_SIZES])
    slope, icpt = np.polyfit(ns, ir, 1)
    res["ir_per_model"], res["ir_fixed"] = float(slope), float(icpt)
    res["compiler"] = sh(["arm-none-eabi-gcc", "--version"]).splitlines()[0]
    res["host_compiler"] = sh(["gcc", "--version"]).splitlines()[0]
    return res


def report(res: dict) -> str:
    c = res["cycles"]
    t, d, b = res["runtime"]
    lo, hi = res["sizes"][f"bank{BANK_SIZES[0]}"], res["sizes"][f"bank{BANK_SIZES[-1]}"]
    per_b = ((hi[1] + hi[2]) - (lo[1] + lo[2])) / (hi[0] - lo[0])
    fix_b = (lo[1] + lo[2]) - per_b * lo[0]
    lines = [
        BEGIN,
        "",
        f"Measured by `python benchmarks/bench_runtime.py` ({res['compiler']}; host {res['host_compiler']}).",
        "",
        "**Flash and RAM on a Cortex-M4F** (`-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2`, "
        "`arm-none-eabi-size`; flash = text + data, RAM = data + bss):",
        "",
        "| object | models | flash (B) | RAM (B) |",
        "|---|---:|---:|---:|",
        f"| runtime (`rolldesign_runtime.o`, all entry points) | - | {t + d} | {d + b} |",
    ]
    for name, (n, st, sd, sb) in res["sizes"].items():
        what = "tables + `rd_config`" + (" + sliding-mode tables and both `rd_sliding_config`"
                                         if res["sliding"][name] else "")
        lines.append(f"| vehicle `{name}`: {what} | {n} | {st + sd} | {sd + sb} |")
    for cap, bss in res["state"].items():
        lines.append(f"| `rd_state` with `RD_MAX_MODELS={cap}` (caller's RAM) | <= {cap} | 0 | {bss} |")
    it, idt, ib = res["image"]
    lines += [
        f"| complete image: runtime + `mmst_table2` + `examples/firmware_main.c` (newlib nano, nosys, "
        f"startup code included) | 8 | {it + idt} | {idt + ib} |",
        "",
        f"A vehicle costs {per_b:.0f} bytes of flash per bank model (Ad 16, Bd 8, CG height 4, roll stiffness 4 "
        f"and damping 4 (the `roll_ltr` activation law's LTR estimate), gain 4, feasible 1) plus {fix_b:.0f} bytes "
        "(its `rd_config` and alignment).",
        "",
        "**Instructions per `rd_step` on the host** (valgrind `--tool=callgrind --toggle-collect=rd_step`, "
        "gcc -O2, x86-64, 4 s elk test at 1 kHz with noise):",
        "",
        "| bank models | instructions per step |",
        "|---:|---:|",
    ]
    for n, v in res["cg"].items():
        lines.append(f"| {n} | {v:.0f} |")
    per_model_c, fixed_c = c["per_model_cycles"], c["fixed_cycles"]
    lines += [
        "",
        f"Least squares: **{res['ir_fixed']:.0f} + {res['ir_per_model']:.1f} per model** host instructions per step.",
        "",
        f"**Cycle estimate, Cortex-M4** (from the Thumb-2 code of `rd_step`: {c['instructions']} instructions, "
        f"{c['loops']} loops (" + ", ".join(f"{i} instructions / {cy} cycles" for i, cy in c["detail"])
        + "), each instruction weighted with its Cortex-M4 cycle count; both sides of every branch counted, "
        "every branch taken, no flash wait states): "
        f"**at most {fixed_c} + {per_model_c} per model cycles per step**.",
        "",
        "| bank models | cycles per step (estimate) | at 1 kHz on a 168 MHz Cortex-M4 |",
        "|---:|---:|---:|",
    ]
    for n in (1, 8, 16, 32, 64):
        cyc = fixed_c + per_model_c * n
        lines.append(f"| {n} | {cyc} | {100 * cyc * RATE_HZ / F_CPU_HZ:.2f} % CPU ({cyc / 168:.1f} us) |")
    sm = res["cycles_sm"]
    sm_cyc = sm["fixed_cycles"] + 4 * sm["per_model_cycles"]
    lines += [
        "",
        f"`rd_sliding_command` (same method, {sm['instructions']} instructions, its {sm['loops']} loop(s) "
        f"counted 4 times: the 4 state components; the speed search runs at most n_speeds - 2 times, so this "
        f"holds up to 6 design speeds): **at most {sm_cyc} cycles** "
        f"per call ({sm_cyc / 168:.1f} us at 168 MHz).",
        "", END]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write-docs", action="store_true", help="update the measured block of docs/firmware.md")
    args = ap.parse_args()
    res = measure()
    text = report(res)
    print(text)
    if args.write_docs:
        doc = DOCS.read_text()
        if BEGIN not in doc or END not in doc:
            raise SystemExit(f"{DOCS}: markers {BEGIN} / {END} not found")
        pre, rest = doc.split(BEGIN, 1)
        post = rest.split(END, 1)[1]
        DOCS.write_text(pre + text + post)
        print(f"updated {DOCS.relative_to(ROOT)}")


if __name__ == "__main__":
    main()

"""Reproduce Table 1 of the LMI paper (docs/reproduction.md, section "LMI paper, Table 1"): RMS of
roll angle, roll rate, LTR, yaw rate and sideslip over its step test, uncontrolled and with the
sliding-mode law, beside the paper's values; and the sensitivity to the choices the text leaves open.

    python docs/lmi_table1.py                       # specs/lmi_bus.yaml
    python docs/lmi_table1.py --sensitivity         # + ratio fit, brake limit, P scale
    python docs/lmi_table1.py path/to/spec.yaml

This is the documented script until `rolldesign simulate` exists; the work is done by the library
function rolldesign.design.slidingmode.paper_step_test.
"""

from __future__ import annotations

import argparse
import copy
import math
from pathlib import Path

import numpy as np
import yaml

from rolldesign.design import slidingmode as sm
from rolldesign.spec.loader import load_spec, load_spec_text

ROOT = Path(__file__).resolve().parents[1]


def table(res: sm.PaperStepTest) -> str:
    paper0, paper1 = np.array(sm.TABLE1_NO_CONTROL), np.array(sm.TABLE1_SLIDING)
    runs = [("scheduled", res.scheduled)] + ([("robust", res.robust)] if res.robust is not None else [])
    head = "| quantity | paper, no control | ours, no control | paper, sliding | " + " | ".join(
        f"ours, sliding ({n})" for n, _ in runs) + " |"
    lines = [head, "|" + "---|" * (4 + len(runs))]
    for i, row in enumerate(sm.TABLE1_ROWS):
        u = res.uncontrolled.rms[i]
        cells = [row, f"{paper0[i]:.4f}", f"{u:.4f} ({100 * (u / paper0[i] - 1):+.1f} %)",
                 f"{paper1[i]:.4f} ({100 * (paper1[i] / paper0[i] - 1):+.1f} %)"]
        cells += [f"{r.rms[i]:.4f} ({100 * (r.rms[i] / u - 1):+.1f} %)" for _, r in runs]
        lines.append("| " + " | ".join(cells) + " |")
    eff = ["", "control effort: " + "; ".join(
        f"{n}: peak |u| = {r.peak_brake_force_n:.0f} N (|M| = {r.peak_yaw_moment_nm:.0f} N m), RMS u = "
        f"{r.rms_brake_force_n:.0f} N" for n, r in runs)]
    return "\n".join(lines + eff)


def _variant(base: dict, **changes) -> sm.PaperStepTest:
    d = copy.deepcopy(base)
    for path, value in changes.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return sm.paper_step_test(load_spec_text(yaml.safe_dump(d, sort_keys=False), "variant.yaml").spec)


def sensitivity(path: Path) -> str:
    base = yaml.safe_load(path.read_text())
    out = []
    # RMS is linear in the step amplitude (the plant is linear, u = 0): one run gives every ratio.
    ratio = base["vehicle"]["steering_ratio"]
    r0 = _variant(base).uncontrolled.rms
    fit = [ratio * r0[i] / sm.TABLE1_NO_CONTROL[i] for i in range(5)]
    out.append("steering ratio that puts each uncontrolled row on the paper's value: " + ", ".join(
        f"{row.split(' (')[0]} {f:.2f}" for row, f in zip(sm.TABLE1_ROWS, fit)))
    out.append("")
    out.append("| variant | roll angle | roll rate | LTR | yaw rate | sideslip | peak u (N) |")
    out.append("|---|---|---|---|---|---|---|")
    paper = np.array(sm.TABLE1_SLIDING) / np.array(sm.TABLE1_NO_CONTROL) - 1
    out.append("| paper | " + " | ".join(f"{100 * x:+.1f} %" for x in paper) + " | ? |")
    variants = [("spec as written", {})]
    variants += [(f"brake limit {f:g} N", {"controller__max_brake_force_n": f}) for f in (500.0, 700.0, 1000.0, 2000.0)]
    variants += [("P scale B^T P B = 1", {"sliding_mode__surface_normalization": "unit_btpb"}),
                 ("decay rate 0 (bare (14))", {"sliding_mode__decay_rate_per_s": 0.0}),
                 ("K, P from (15) (gain_method lmi)", {"sliding_mode__gain_method": "lmi"}),
                 ("speed braking (m v' = -|u|)", {"design__speed_dynamics": "braking"})]
    for name, ch in variants:
        try:
            r = _variant(base, **ch)
        except Exception as exc:  # a variant may be infeasible or diverge; say so in the table
            out.append(f"| {name} | {type(exc).__name__}: {str(exc).splitlines()[0][:80]} |||||")
            continue
        rel = r.scheduled.rms / r.uncontrolled.rms - 1
        out.append(f"| {name} | " + " | ".join(f"{100 * x:+.1f} %" for x in rel) + f" | {r.scheduled.peak_brake_force_n:.0f} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("spec", nargs="?", default=str(ROOT / "specs" / "lmi_bus.yaml"))
    ap.add_argument("--sensitivity", action="store_true")
    args = ap.parse_args()
    spec = load_spec(args.spec).spec
    res = sm.paper_step_test(spec)
    print(f"{spec.name}: {res.speed_mps * 3.6:g} km/h, {res.steering_wheel_deg:g} deg steering-wheel step "
          f"({math.degrees(res.road_wheel_rad):.3f} deg at the road wheels)\n")
    print(table(res))
    if args.sensitivity:
        print()
        print(sensitivity(Path(args.spec)))


if __name__ == "__main__":
    main()

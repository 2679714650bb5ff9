"""The braking cost of four designs of the Table 2 car on the standard maneuvers (docs/robust_design.md,
section "Braking cost on the standard maneuvers"): peak |LTR|, peak brake force, brake impulse and
speed lost on the elk, fishhook, sine with dwell and double lane change, and the time spent braking
in an ordinary drive, for the adaptive and the robust controller, at true CG heights 0.5 and 0.85 m.

    python docs/robust_comparison.py                    # prints markdown
    python docs/robust_comparison.py --heights 0.5 0.7 0.85

The designs, built in memory (nothing is written):

- paper: specs/mmst_table2.yaml as it is (simulation criterion, |a_y| > 4 m/s^2);
- certified: the same with `design.criterion: certified` (the L1 bound of the always-active loop);
- certified, threshold 0: also `controller.activation_threshold_mps2: 0` (always active);
- hardened: specs/mmst_table2_hardened.yaml (roll_ltr law, hardened by `rolldesign harden`).

The work is done by the library function rolldesign.analysis.compare.braking_cost.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import yaml

from rolldesign.analysis.compare import (DRIVE_COLUMNS, MANEUVER_COLUMNS, BrakingCost, braking_cost, drive_rows,
                                         maneuver_rows)
from rolldesign.design.compose import design
from rolldesign.spec.loader import load_spec, load_spec_text

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "specs" / "mmst_table2.yaml"
HARDENED = ROOT / "specs" / "mmst_table2_hardened.yaml"


def _variant(base: dict, name: str, changes: dict[str, object]):
    """A copy of ``base`` with ``changes`` (dotted key paths) applied, loaded and designed."""
    d = copy.deepcopy(base)
    for path, value in changes.items():
        node = d
        keys = path.split(".")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    ls = load_spec_text(yaml.safe_dump(d, sort_keys=False), f"{name}.yaml")
    return design(ls.spec, source_name=ls.source_name)


def designs():
    """(label, Design) of the four designs, in the order of the page."""
    base = yaml.safe_load(BASE.read_text())
    hardened = load_spec(HARDENED)
    return [
        ("paper (simulation criterion, |a_y| > 4 m/s^2)", _variant(base, "mmst_table2", {})),
        ("certified (|a_y| > 4 m/s^2)", _variant(base, "certified", {"design.criterion": "certified"})),
        ("certified, threshold 0 (always active)",
         _variant(base, "certified_thr0", {"design.criterion": "certified", "controller.activation_threshold_mps2": 0.0})),
        ("hardened (roll_ltr, specs/mmst_table2_hardened.yaml)", design(hardened.spec, source_name=hardened.source_name)),
    ]


def markdown(columns, rows) -> str:
    """A markdown table; a "|" inside a cell (|LTR|) is escaped, or it would split the cell."""
    def line(cells):
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    rule = "|" + "|".join("---" if i < 2 else "---:" for i in range(len(columns))) + "|"
    return "\n".join([line(columns), rule] + [line(r) for r in rows])


def section(label: str, cost: BrakingCost) -> str:
    lim = "none" if cost.max_brake_force_n == float("inf") else f"{cost.max_brake_force_n:g} N"
    return "\n".join([
        f"### {label}",
        "",
        f"Activation {cost.activation}; speed law {cost.speed_dynamics}; brake limit {lim}; "
        f"{cost.speed_mps:g} m/s, {cost.amplitude_deg:g} deg at the wheel, {cost.maneuver_duration_s:g} s runs at "
        f"{cost.time_step_s:g} s steps.",
        "",
        markdown(MANEUVER_COLUMNS, maneuver_rows(cost)),
        "",
        f"Ordinary drive ({cost.drive.frequency_hz:g} Hz sine of {cost.drive.amplitude_deg:g} deg at the wheel, "
        f"{cost.drive.duration_s:g} s):",
        "",
        markdown(DRIVE_COLUMNS, drive_rows(cost)),
    ])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--heights", type=float, nargs="+", default=[0.5, 0.85], help="true CG heights, m")
    args = ap.parse_args()
    out = [section(label, braking_cost(d, args.heights)) for label, d in designs()]
    print("\n\n".join(out))


if __name__ == "__main__":
    main()

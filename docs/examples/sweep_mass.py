"""Sweep the vehicle mass of a spec and plot the minimal gain of every grid point against it.

    python docs/examples/sweep_mass.py specs/mmst_table2.yaml build/sweep_mass.png
    python docs/examples/sweep_mass.py SPEC OUT.png --masses 1100 1300 1500 1700

The library API of docs/api.md: ``load_spec``, then per mass ``with_changes`` (the schema and the
physical checks run again: a mass that makes k <= m g h at a grid point is reported and
skipped), ``design`` and its gain table. ``design.on_infeasible: emit`` keeps a mass whose gains
would exceed ``design.bisection.gain_max`` in the sweep, marked x in the plot. Writes only OUT.png.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rolldesign.design.compose import design
from rolldesign.errors import RolldesignError, SpecError
from rolldesign.spec.loader import load_spec, with_changes


def sweep(spec_path: Path, masses: list[float]):
    """Per mass that validates: (mass kg, [(h m, K N per m/s^2, feasible)] per grid point)."""
    ls = load_spec(spec_path)
    if ls.spec.design is None:
        raise SpecError(f"{spec_path}: no `design` section, so no gains to sweep")
    results = []
    for m in masses:
        try:
            spec = with_changes(ls, {"vehicle.mass_kg": m, "design.on_infeasible": "emit"})
        except SpecError as exc:
            print(f"mass {m:g} kg: skipped: {exc.problems[0].path}: {exc.problems[0].message}", file=sys.stderr)
            continue
        d = design(spec, source_name=ls.source_name)
        results.append((m, [(e.point.params.h, e.gain, e.feasible) for e in d.gains.entries]))
    return results


def plot(results, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")  # no display: write the file only
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    n_points = len(results[0][1])
    for i in range(n_points):
        ms = [m for m, pts in results]
        ks = [pts[i][1] for m, pts in results]
        line, = ax.plot(ms, ks, marker="o", label=f"{results[0][1][i][0]:g} m")
        bad = [(m, pts[i][1]) for m, pts in results if not pts[i][2]]
        if bad:
            ax.plot(*zip(*bad), "x", color=line.get_color(), markersize=10)
    ax.set_xlabel("vehicle mass, kg")
    ax.set_ylabel("minimal gain K, N per m/s$^2$")
    infeasible = any(not ok for _, pts in results for _, _, ok in pts)
    ax.set_title(title + ("\n(x: no feasible gain up to design.bisection.gain_max)" if infeasible else ""),
                 fontsize="medium")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", title="CG height")  # off the data
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec", type=Path, help="a spec with a design section")
    parser.add_argument("out", type=Path, help="the PNG to write")
    parser.add_argument("--masses", type=float, nargs="+", default=[1100.0, 1200.0, 1300.0, 1400.0, 1500.0],
                        help="masses to design for, kg")
    args = parser.parse_args(argv)
    try:
        results = sweep(args.spec, args.masses)
    except RolldesignError as exc:
        print(exc.format(), file=sys.stderr)
        return exc.exit_code
    if not results:
        print("no mass gave a valid spec: nothing to plot", file=sys.stderr)
        return 2
    heights = [h for h, _, _ in results[0][1]]
    print("mass kg" + "".join(f"{'h=' + format(h, 'g'):>11}" for h in heights) + "   (K, N per m/s^2; x: infeasible)")
    for m, pts in results:
        print(f"{m:7g}" + "".join(f"{k:10.1f}" + (" " if ok else "x") for _, k, ok in pts).rstrip())
    plot(results, args.out, f"{args.spec.name}: minimal gain per grid point against the mass")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

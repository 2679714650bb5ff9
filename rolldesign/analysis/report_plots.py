"""The report's summary charts (beside ``rolldesign.analysis.plots``, whose figures show one
simulation over time): the gain schedule against CG height, peak |LTR_d| against CG height per
controller with the limit, and the adaptive-against-robust braking cost on the standard maneuvers.

Same rules as ``plots``: matplotlib imported inside the functions, object API only (Agg, no
pyplot), matplotlib's default style, fixed size and dpi, no ``Software`` entry in the PNG, so the
bytes depend on the numbers alone. Every figure is 7 in = 700 px wide, as the simulation panels.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence

__all__ = ["gain_schedule_png", "peak_ltr_png", "braking_cost_png"]

_DPI = 100
_WIDTH_IN = 7.0
# The controller colours of ``plots`` (proportional = the adaptive controller's law on the right
# model), so a reader keeps one key across the page.
_COLOURS = {"none": "#7f7f7f", "robust": "#d62728", "proportional": "#1f77b4", "adaptive": "#1f77b4",
            "sliding": "#2ca02c"}
_CYCLE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
_OVER = "#fde0e0"  # the band above the LTR limit
# Tick labels of the standard maneuvers, short enough for eight groups side by side.
_SHORT = {"sine_with_dwell": "sine w.\ndwell", "double_lane_change": "lane\nchange"}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    return buf.getvalue()


def _figure(height_in: float, rows: int = 1):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(_WIDTH_IN, height_in), dpi=_DPI, layout="constrained")
    axes = fig.subplots(rows, 1, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, linewidth=0.5, alpha=0.5)
    return fig, axes


def _legend(ax) -> None:
    """Beside the axes, never over the data (constrained layout makes the room)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)


def _limit(ax, ltr_limit: float) -> None:
    ax.axhline(ltr_limit, color="black", linestyle="--", linewidth=1.0, label=f"limit {ltr_limit:g}", zorder=1)
    lo, hi = ax.get_ylim()
    hi = max(hi, 1.1 * ltr_limit)  # the limit never at the top edge: the band above it shows
    ax.axhspan(ltr_limit, hi, color=_OVER, zorder=0, linewidth=0)
    ax.set_ylim(lo, hi)


def gain_schedule_png(rows: Sequence, *, robust_gain: float | None, title: str) -> bytes:
    """K against CG height, one line per (k, c) combination of the grid.

    Parameters
    ----------
    rows : sequence of summary.GainRow
        The gain schedule in grid order (``summary.synth_summary(design).rows``).
    robust_gain : float or None
        The worst-case point's gain (the robust controller's), N per m/s^2, drawn dashed.
    title : str

    Returns
    -------
    bytes
        PNG, 700 x 320 px. Physical sign (K >= 0 stabilises); an infeasible point is a red cross.
    """
    import matplotlib.style

    combos: dict[tuple[float, float], list] = {}
    for r in rows:
        combos.setdefault((r.roll_stiffness_nm_per_rad, r.roll_damping_nms_per_rad), []).append(r)
    several = len(combos) > 1
    with matplotlib.style.context("default"):
        fig, (ax,) = _figure(3.2)
        for i, ((k, c), rs) in enumerate(combos.items()):
            rs = sorted(rs, key=lambda r: r.cg_height_m)
            label = f"k={k:g}, c={c:g}" if several else "K per grid point"
            ax.plot([r.cg_height_m for r in rs], [r.gain_physical for r in rs], marker="o", markersize=4,
                    linewidth=1.4, color=_CYCLE[i % len(_CYCLE)], label=label)
        bad = [r for r in rows if not r.feasible]
        if bad:
            ax.plot([r.cg_height_m for r in bad], [r.gain_physical for r in bad], linestyle="none", marker="x",
                    markersize=9, markeredgewidth=2, color="#d62728", label="infeasible (gain_max)", zorder=5)
        if robust_gain is not None:
            ax.axhline(robust_gain, color=_COLOURS["robust"], linestyle="--", linewidth=0.9,
                       label=f"robust K = {robust_gain:.1f}")
        ax.set_xlabel("CG height h [m]")
        ax.set_ylabel("K [N per m/s^2]")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{title}: gain schedule u = K a_y" + (" per (k [N m/rad], c [N m s/rad])" if several else ""))
        _legend(ax)
        return _png(fig)


def _envelope(pairs) -> tuple[list[float], list[float]]:
    """``(h, y)`` pairs -> the largest y per h, h ascending (the worst over k, c and speeds)."""
    worst: dict[float, float] = {}
    for h, y in pairs:
        worst[h] = max(worst.get(h, -math.inf), y)
    hs = sorted(worst)
    return hs, [worst[h] for h in hs]


def peak_ltr_png(rows: Sequence, *, uncontrolled: Sequence[float], ltr_limit: float, verify=None,
                 title: str) -> bytes:
    """Peak |LTR_d| against CG height: the design set at the shipped gains, the uncontrolled car on
    the design set, verify's worst input per controller (if given), and the limit.

    Parameters
    ----------
    rows : sequence of summary.GainRow
    uncontrolled : sequence of float
        Per row, the design set's worst peak with K = 0 (``GainEntry.peak_ltr_uncontrolled``).
    ltr_limit : float
    verify : verify_summary.VerifySummary or None
    title : str

    Returns
    -------
    bytes
        PNG, 700 x 360 px. At each h the worst over the grid's k, c (and verify's speeds); an
        infinite peak (a diverged loop) is left out.
    """
    import matplotlib.style

    with matplotlib.style.context("default"):
        fig, (ax,) = _figure(3.6)
        hs, ys = _envelope((r.cg_height_m, u) for r, u in zip(rows, uncontrolled))
        ax.plot(hs, ys, color=_COLOURS["none"], linewidth=2.4, marker="o", markersize=4,
                label="design set, uncontrolled", zorder=2)
        hs, ys = _envelope((r.cg_height_m, r.peak_ltr) for r in rows)
        ax.plot(hs, ys, color="black", linewidth=1.6, marker="o", markersize=4, label="design set, K", zorder=4)
        if verify is not None:
            for ctl in verify.controllers:
                pairs = [(r.cg_height_m, r.peak_ltr) for r in verify.rows
                         if r.controller == ctl and math.isfinite(r.peak_ltr)]
                if not pairs:
                    continue
                hs, ys = _envelope(pairs)
                ax.plot(hs, ys, color=_COLOURS.get(ctl, "#9467bd"), linestyle="--", linewidth=1.4, marker="s",
                        markersize=4, label=f"verify, {ctl}", zorder=3)
        _limit(ax, ltr_limit)
        ax.set_xlabel("CG height h [m]")
        ax.set_ylabel("peak |LTR_d|")
        ax.set_ylim(bottom=0)
        ax.set_title(f"{title}: peak |LTR_d| per CG height (worst over k, c, speeds)")
        _legend(ax)
        return _png(fig)


def braking_cost_png(cost, *, ltr_limit: float, title: str) -> bytes:
    """Adaptive against robust on the standard maneuvers at each height of ``cost``: peak |LTR_d|
    (with the uncontrolled car and the limit), brake impulse and speed lost, as grouped bars.

    Parameters
    ----------
    cost : compare.BrakingCost
    ltr_limit : float
    title : str

    Returns
    -------
    bytes
        PNG, 700 x 900 px.
    """
    import matplotlib.style
    import numpy as np

    from rolldesign.analysis.compare import STANDARD_MANEUVERS

    groups = [(h, name) for h in cost.heights_m for name, _ in STANDARD_MANEUVERS]
    x = np.arange(len(groups), dtype=float)
    labels = [f"{_SHORT.get(name, name)}\nh={h:g}" for h, name in groups]
    shown = {"none": "none", "proportional": "adaptive", "robust": "robust"}

    def values(controller: str, attr: str) -> list[float]:
        return [float(getattr(cost.maneuver_cost(h, name, controller), attr)) for h, name in groups]

    with matplotlib.style.context("default"):
        fig, axes = _figure(9.0, rows=3)
        panels = ((axes[0], "peak_abs_ltr", "peak |LTR_d|", ("none", "proportional", "robust"), 1.0),
                  (axes[1], "brake_impulse_ns", "brake impulse [kN s]", ("proportional", "robust"), 1e-3),
                  (axes[2], "speed_lost_mps", "speed lost [m/s]", ("proportional", "robust"), 1.0))
        for ax, attr, ylabel, ctls, scale in panels:
            width = 0.8 / len(ctls)
            for i, ctl in enumerate(ctls):
                ax.bar(x + (i - (len(ctls) - 1) / 2) * width, [v * scale for v in values(ctl, attr)], width,
                       color=_COLOURS[ctl], label=shown[ctl], zorder=2)
            ax.set_ylabel(ylabel)
            ax.set_xticks(x, labels, fontsize=7)
            ax.grid(False, axis="x")
            if attr == "peak_abs_ltr":
                _limit(ax, ltr_limit)
                ax.set_ylim(bottom=0)
        _legend(axes[0])  # one key: the colours are the same in every panel
        fig.align_ylabels(axes)
        axes[0].set_title(f"{title}: adaptive (each point's K) against robust (the worst case's K)")
        return _png(fig)

"""PNG plots of closed-loop simulations (after ``rolldesign.analysis.simulate``, before the artifact
writer and the report): one figure per quantity, every controller overlaid, in the manner of the
MMST paper's Fig. 4-7.

matplotlib is imported inside the functions (``rolldesign --help`` must start fast) and only
through its object API (``matplotlib.figure.Figure``, rendered by Agg; no pyplot, no global
figure state). The output is byte-reproducible: matplotlib's default style (a user's
matplotlibrc is ignored), fixed size and dpi, the bundled DejaVu font, and no ``Software``
(version) entry in the PNG metadata.
"""

from __future__ import annotations

import io
import math

import numpy as np

# Fixed colours per controller kind (the paper's figures compare these three); others cycle.
_COLOURS = {"none": "#7f7f7f", "robust": "#d62728", "adaptive": "#1f77b4", "sliding": "#2ca02c"}
_CYCLE = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#ff7f0e")
_SIZE_IN = (7.0, 3.2)
_DPI = 100
_DEG = 180.0 / math.pi


def _colour(label: str, i: int) -> str:
    return _COLOURS.get(label, _CYCLE[i % len(_CYCLE)])


def _png(fig) -> bytes:
    buf = io.BytesIO()
    # metadata: no "Software: matplotlib version ..." chunk, so an upgrade does not change bytes
    # by itself; Agg writes no timestamp.
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    return buf.getvalue()


def _figure(rows: int = 1):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(_SIZE_IN[0], _SIZE_IN[1] * rows), dpi=_DPI, layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, linewidth=0.5, alpha=0.5)
    axes[-1].set_xlabel("time [s]")
    return fig, axes


def _draw_order(sim) -> list[tuple[int, object]]:
    """``(index in sim.runs, run)`` in drawing order: ``none`` (the uncontrolled reference) first,
    so it lies beneath the controllers it is compared with, then the others in their order."""
    runs = list(enumerate(sim.runs))
    return [p for p in runs if p[1].label == "none"] + [p for p in runs if p[1].label != "none"]


def _overlay(ax, sim, signal, ylabel: str) -> None:
    order = _draw_order(sim)
    n = len(order)
    for z, (i, run) in enumerate(order):
        # Drawn first and widest: `none` beneath everything, then each controller over the
        # previous ones, narrower, so that identical curves (every controller's CG estimate,
        # controllers that never brake) stay visible under the later ones.
        width = 1.0 + 1.8 * (n - 1 - z) / max(n - 1, 1)
        ax.plot(run.result.t, signal(run), color=_colour(run.label, i), linewidth=width, label=run.label,
                zorder=2 + z)
    ax.set_ylabel(ylabel)


def _legend(ax, sim) -> None:
    """The legend beside the plot, right of the axes, never over a curve (constrained layout makes
    the room); the controllers in the order they were given, then the reference lines."""
    handles, labels = ax.get_legend_handles_labels()
    rank = {run.label: i for i, run in enumerate(sim.runs)}
    order = sorted(range(len(labels)), key=lambda j: (rank.get(labels[j], len(rank)), j))
    ax.legend([handles[j] for j in order], [labels[j] for j in order], loc="upper left", bbox_to_anchor=(1.01, 1.0),
              borderaxespad=0.0, fontsize=8, frameon=False)


def simulation_plots(sim, *, ltr_limit: float, prefix: str, title: str, progress=None) -> dict[str, bytes]:
    """Every figure of one ``simulate.Simulation``.

    Parameters
    ----------
    sim : simulate.Simulation
    ltr_limit : float
        Drawn as dashed lines at +-limit on the LTR figure.
    prefix : str
        File names are ``<prefix>_<panel>.png``.
    title : str
        The figure title (the case, in a few words).
    progress : callable ``(done, total)`` or None
        Called after each figure.

    Returns
    -------
    dict
        ``{file name: PNG bytes}`` for the panels ``steering``, ``ltr``, ``roll``, ``yaw_rate``,
        ``sideslip``, ``speed``, ``brake``, ``cg_estimate``.
    """
    import matplotlib.style

    out: dict[str, bytes] = {}

    def put(name: str, fig) -> None:
        out[name] = _png(fig)
        if progress is not None:
            progress(len(out), len(PANELS))

    with matplotlib.style.context("default"):
        # Steering input (the same for every controller: the maneuver is open loop).
        fig, (ax,) = _figure()
        run0 = sim.runs[0]
        ax.plot(run0.result.t, run0.steering_wheel_deg, color="black", linewidth=1.1)
        ax.set_ylabel("steering wheel [deg]")
        ax.set_title(f"{title}: steering input")
        put(f"{prefix}_steering.png", fig)

        fig, (ax,) = _figure()
        _overlay(ax, sim, lambda r: r.result.ltr, "LTR_d")
        for s in (1.0, -1.0):
            ax.axhline(s * ltr_limit, color="black", linestyle="--", linewidth=0.8)
        ax.set_title(f"{title}: load transfer ratio (eq. (6)), limit dashed")
        _legend(ax, sim)
        put(f"{prefix}_ltr.png", fig)

        fig, (a1, a2) = _figure(2)
        _overlay(a1, sim, lambda r: r.result.x[:, 3] * _DEG, "roll angle [deg]")
        _overlay(a2, sim, lambda r: r.result.x[:, 2] * _DEG, "roll rate [deg/s]")
        a1.set_title(f"{title}: roll")
        _legend(a1, sim)
        put(f"{prefix}_roll.png", fig)

        for panel, col, what in (("yaw_rate", 1, "yaw rate [deg/s]"), ("sideslip", 0, "sideslip [deg]")):
            fig, (ax,) = _figure()
            _overlay(ax, sim, lambda r, c=col: r.result.x[:, c] * _DEG, what)
            ax.set_title(f"{title}: {what.split(' [')[0]}")
            _legend(ax, sim)
            put(f"{prefix}_{panel}.png", fig)

        fig, (ax,) = _figure()
        _overlay(ax, sim, lambda r: r.result.v, "speed [m/s]")
        ax.set_title(f"{title}: speed")
        _legend(ax, sim)
        put(f"{prefix}_speed.png", fig)

        fig, (ax,) = _figure()
        _overlay(ax, sim, lambda r: r.result.u / 1000.0, "brake force u [kN]")
        ax.set_title(f"{title}: differential brake force (> 0 brakes the right wheels)")
        _legend(ax, sim)
        put(f"{prefix}_brake.png", fig)

        fig, (ax,) = _figure()
        _overlay(ax, sim, lambda r: sim.grid_h[r.selected], "CG height of the selected model [m]")
        ax.axhline(sim.case.truth.h, color="black", linestyle="--", linewidth=0.8, label="true h")
        ax.axvline(sim.maneuver_start_s, color="black", linestyle=":", linewidth=0.8, label="maneuver start")
        lo, hi = float(np.min(sim.grid_h)), float(np.max(sim.grid_h))
        pad = max(0.05 * (hi - lo), 0.02)
        ax.set_ylim(min(lo, sim.case.truth.h) - pad, max(hi, sim.case.truth.h) + pad)
        ax.set_title(f"{title}: CG height estimate (estimator bank, (9)-(10))")
        _legend(ax, sim)
        put(f"{prefix}_cg_estimate.png", fig)
    return out


PANELS = ("steering", "ltr", "roll", "yaw_rate", "sideslip", "speed", "brake", "cg_estimate")

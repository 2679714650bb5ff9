"""The uncertainty grid (between validation and every design stage): the cross product of the
CG-height, roll-stiffness and roll-damping axes, in one fixed order used by every table.
"""

from __future__ import annotations

from dataclasses import dataclass

from rolldesign.model.vehicle import RollParams
from rolldesign.spec.schema import Spec, axis_values


@dataclass(frozen=True)
class GridPoint:
    """One model of the bank. ``index = (i_h * q + i_k) * d + i_c`` (h slowest, c fastest)."""

    index: int
    i_h: int
    i_k: int
    i_c: int
    params: RollParams

    @property
    def label(self) -> str:
        p = self.params
        return f"h={p.h:g} k={p.k:g} c={p.c:g}"


def grid_axes(spec: Spec) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The expanded axes (h, k, c) of the spec's uncertainty grid."""
    u = spec.uncertainty
    return (
        axis_values(u.cg_height_m),
        axis_values(u.roll_stiffness_nm_per_rad),
        axis_values(u.roll_damping_nms_per_rad),
    )


def grid_points(spec: Spec) -> tuple[GridPoint, ...]:
    """All grid points in table order."""
    hs, ks, cs = grid_axes(spec)
    pts = []
    for i_h, h in enumerate(hs):
        for i_k, k in enumerate(ks):
            for i_c, c in enumerate(cs):
                idx = (i_h * len(ks) + i_k) * len(cs) + i_c
                pts.append(GridPoint(idx, i_h, i_k, i_c, RollParams(h=h, k=k, c=c)))
    return tuple(pts)


def worst_case_index(spec: Spec) -> int:
    """The worst-case grid point: highest CG, softest and least damped suspension (the paper's
    initial model and the robust controller's design point)."""
    hs, ks, cs = grid_axes(spec)
    return ((len(hs) - 1) * len(ks) + 0) * len(cs) + 0

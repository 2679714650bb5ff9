"""What a design's gains achieve on its design set, per grid point (after the design, beside the
emitters): the shipped gain, the binding scenario, its peak |LTR_d| and the margin to
``limits.ltr_limit``, the brake force it needs against what the tyres can give, the facts behind
`rolldesign synth`'s table, verdict and warnings.

Pure: a ``Design`` in, a frozen ``SynthSummary`` out; the CLI words and prints it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rolldesign.design.compose import Design
from rolldesign.design.gains import brake_capacity_n
from rolldesign.spec.grid import grid_axes

__all__ = ["ZERO_MARGIN", "BRAKE_RTOL", "GainRow", "SynthSummary", "synth_summary"]

# A margin below this fraction of limits.ltr_limit counts as none: the design set sits at the
# limit. The bisection stops at the smallest gain that holds, so with design.ltr_margin = 0 the
# binding peak lands within the bisection's resolution of the limit (0.0000 .. 0.0003 below it on
# specs/mmst_table2.yaml, design.bisection.tolerance = 0.5 N per m/s^2): 0.1 % is above that
# resolution and far below the 1 % of a deliberate design.ltr_margin.
ZERO_MARGIN = 1e-3
# A peak brake force counts as above the tyres' capacity when it exceeds it by more than this
# fraction: a design saturated at controller.max_brake_force_n = F_max peaks at F_max exactly,
# and floating-point noise must not make that a warning.
BRAKE_RTOL = 1e-9


@dataclass(frozen=True)
class GainRow:
    """One grid point of the gain schedule and its design set's worst case.

    Attributes
    ----------
    index : int
        Grid index (table order: h slowest, c fastest).
    label : str
        ``GridPoint.label``.
    cg_height_m, roll_stiffness_nm_per_rad, roll_damping_nms_per_rad : float
    gain : float
        The shipped gain in the sign the artifacts carry (``controller.gain_sign``: ``physical``
        K >= 0, ``paper`` -K), N per m/s^2; the JSON's ``gain``.
    gain_physical : float
        The same gain in the physical sign, N per m/s^2.
    feasible : bool
        The design criterion holds at the gain (False: emitted under ``design.on_infeasible: emit``).
    maneuver : str
        The binding scenario: maneuver name in ``spec.maneuvers``,
    steering_fraction : float
        its fraction of ``limits.max_steering_wheel_angle_deg``,
    speed_mps : float
        and its entry speed, m/s.
    peak_ltr : float
        Simulated peak |LTR_d| of the binding scenario at the gain (the JSON's ``peak_ltr_simulation``).
    certified_peak_ltr : float
        The certified bound at the gain (``math.inf``: the always-active loop is unstable).
    margin : float
        ``limits.ltr_limit - peak_ltr`` (negative above the limit).
    margin_pct : float
        ``margin`` in % of ``limits.ltr_limit``.
    at_limit : bool
        ``margin < ZERO_MARGIN x limits.ltr_limit``: no margin to speak of (or below the limit).
    peak_brake_force_n : float
        Peak |u| of the binding scenario at the gain, N (the JSON's ``peak_brake_force_n``; nan if
        the gains were built without it).
    over_brake_capacity : bool
        ``peak_brake_force_n`` above ``SynthSummary.brake_capacity_n`` (by more than ``BRAKE_RTOL``).
    diagnosis : tuple of str
        An infeasible point's message with its ranked remedies, one line per item
        (``gains.GainEntry.diagnosis``); empty for a feasible point.
    """

    index: int
    label: str
    cg_height_m: float
    roll_stiffness_nm_per_rad: float
    roll_damping_nms_per_rad: float
    gain: float
    gain_physical: float
    feasible: bool
    maneuver: str
    steering_fraction: float
    speed_mps: float
    peak_ltr: float
    certified_peak_ltr: float
    margin: float
    margin_pct: float
    at_limit: bool
    peak_brake_force_n: float = math.nan
    over_brake_capacity: bool = False
    diagnosis: tuple[str, ...] = ()


@dataclass(frozen=True)
class SynthSummary:
    """The gains of one design against its design set.

    Attributes
    ----------
    spec_name, source_file : str
    ltr_limit : float
        ``limits.ltr_limit``.
    ltr_margin : float
        ``design.ltr_margin`` (0 without a design section).
    gain_sign : str
        ``controller.gain_sign`` (``physical`` or ``paper``): the sign of ``GainRow.gain``.
    criterion : str
        ``design.criterion`` (``simulation`` or ``certified``); empty without a design section.
    gain_max : float
        ``design.bisection.gain_max``, N per m/s^2 (nan without a design section).
    varying_axes : tuple of str
        The grid axes with more than one value among ``"k"`` and ``"c"``, preceded by ``"h"``
        always: the columns a table needs.
    rows : tuple of GainRow
        In grid order; empty when the spec has no ``design`` section (no proportional gains).
    unused_maneuvers : tuple of str
        Maneuvers of ``spec.maneuvers`` not in ``design.maneuvers``, in spec order (the gains are
        not designed for them); empty without a design section.
    brake_capacity_n : float
        F_max = mu m g / 2, N (``gains.brake_capacity_n``): the differential brake force the
        tyres of one side can give.
    tyre_road_friction, mass_kg, gravity_mps2 : float
        mu, m and g of that product (``vehicle.*``).
    max_brake_force_n : float or None
        ``controller.max_brake_force_n`` (None: unlimited).
    """

    spec_name: str
    source_file: str
    ltr_limit: float
    ltr_margin: float
    gain_sign: str
    criterion: str
    gain_max: float
    varying_axes: tuple[str, ...]
    rows: tuple[GainRow, ...]
    unused_maneuvers: tuple[str, ...]
    brake_capacity_n: float = math.nan
    tyre_road_friction: float = math.nan
    mass_kg: float = math.nan
    gravity_mps2: float = math.nan
    max_brake_force_n: float | None = None

    @property
    def infeasible(self) -> tuple[GainRow, ...]:
        """Rows emitted infeasible (``design.on_infeasible: emit``)."""
        return tuple(r for r in self.rows if not r.feasible)

    @property
    def at_limit(self) -> tuple[GainRow, ...]:
        """Feasible rows with no margin (``GainRow.at_limit``)."""
        return tuple(r for r in self.rows if r.feasible and r.at_limit)

    @property
    def over_brake_capacity(self) -> tuple[GainRow, ...]:
        """Rows whose binding scenario brakes harder than the tyres can (``GainRow.over_brake_capacity``)."""
        return tuple(r for r in self.rows if r.over_brake_capacity)

    @property
    def tightest(self) -> GainRow | None:
        """The row with the smallest margin (the first in grid order on a tie), None without rows."""
        return min(self.rows, key=lambda r: r.margin) if self.rows else None


def synth_summary(design: Design) -> SynthSummary:
    """The gain table of ``design`` and what it achieves on the design set.

    Parameters
    ----------
    design : Design
        Any design; without a ``design`` section (``design.gains is None``) the summary has no rows.

    Returns
    -------
    SynthSummary
    """
    spec = design.spec
    limit = float(spec.limits.ltr_limit)
    hs, ks, cs = grid_axes(spec)
    varying = ("h",) + tuple(name for name, axis in (("k", ks), ("c", cs)) if len(axis) > 1)
    sign = 1.0 if spec.controller.gain_sign == "physical" else -1.0  # as emit.jsonout.gain_sign_factor
    rows: list[GainRow] = []
    unused: tuple[str, ...] = ()
    cap = brake_capacity_n(spec)
    if design.gains is not None and spec.design is not None:
        for e in design.gains.entries:
            p = e.point.params
            margin = limit - float(e.peak_ltr)
            rows.append(GainRow(
                index=e.point.index, label=e.point.label, cg_height_m=float(p.h),
                roll_stiffness_nm_per_rad=float(p.k), roll_damping_nms_per_rad=float(p.c),
                gain=sign * float(e.gain), gain_physical=float(e.gain), feasible=bool(e.feasible),
                maneuver=e.binding.maneuver, steering_fraction=float(e.binding.fraction),
                speed_mps=float(e.binding.speed_mps), peak_ltr=float(e.peak_ltr),
                certified_peak_ltr=float(e.certified_peak_ltr), margin=margin,
                margin_pct=100.0 * margin / limit, at_limit=margin < ZERO_MARGIN * limit,
                peak_brake_force_n=float(e.peak_brake_force_n),
                over_brake_capacity=bool(e.peak_brake_force_n > cap * (1.0 + BRAKE_RTOL)),
                diagnosis=tuple(e.diagnosis)))
        designed = set(spec.design.maneuvers)
        unused = tuple(name for name in spec.maneuvers if name not in designed)
    return SynthSummary(
        spec_name=spec.name, source_file=design.source_file, ltr_limit=limit,
        ltr_margin=float(spec.design.ltr_margin) if spec.design is not None else 0.0,
        gain_sign=spec.controller.gain_sign,
        criterion=design.gains.criterion if design.gains is not None else "",
        gain_max=float(spec.design.bisection.gain_max) if spec.design is not None else math.nan,
        varying_axes=varying, rows=tuple(rows), unused_maneuvers=unused, brake_capacity_n=cap,
        tyre_road_friction=float(spec.vehicle.tyre_road_friction), mass_kg=float(spec.vehicle.mass_kg),
        gravity_mps2=float(spec.vehicle.gravity_mps2),
        max_brake_force_n=(None if spec.controller.max_brake_force_n is None
                           else float(spec.controller.max_brake_force_n)))

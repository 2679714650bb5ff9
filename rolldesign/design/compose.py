"""Composition of the pure stages (spec -> models -> bank -> gains -> sliding mode): no file I/O.

The result, ``Design``, is everything the emitters need. Its ``spec_sha256`` is the SHA-256 of
the canonical form of the validated spec (sorted-key JSON of every value, defaults filled in),
so comments, key order and ``1300`` vs ``1300.0`` in the YAML do not change the artifacts, while
any change of meaning does (acados hashes a sorted JSON dump for the same reason).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

import numpy as np

from rolldesign.errors import DesignError
from rolldesign.design.estimator import EstimatorBank, synthesize_bank
from rolldesign.spec.grid import GridPoint, grid_points
from rolldesign.model.vehicle import VehicleParams
from rolldesign.spec.schema import Spec, canonical_spec_json, spec_sha256  # noqa: F401 (re-exported)


@dataclass(frozen=True)
class Design:
    spec: Spec
    source_file: str  # the spec's file name (basename only: artifacts must not depend on paths)
    spec_sha256: str
    vehicle: VehicleParams
    points: tuple[GridPoint, ...]
    bank: EstimatorBank
    gains: Any  # gains.GainSchedule | None (None when the spec has no design section)
    sliding: Any  # slidingmode.SlidingModeDesign | None (None when sliding_mode.enabled is false)


def design(spec: Spec, *, source_name: str) -> Design:
    """Run every design stage for ``spec``. Raises DesignError when a stage cannot produce a
    trustworthy result (the message names the stage and the grid point)."""
    veh = VehicleParams.from_spec(spec.vehicle)
    points = grid_points(spec)
    bank = synthesize_bank(spec, veh, points)
    gains = None
    if spec.design is not None:
        from rolldesign.design.gains import tune_gains

        gains = tune_gains(spec, veh, points)
    sliding = None
    if spec.sliding_mode.enabled:
        from rolldesign.design.slidingmode import design_sliding_mode

        sliding = design_sliding_mode(spec, veh, points)
    d = Design(
        spec=spec,
        source_file=PurePath(source_name).name,
        spec_sha256=spec_sha256(spec),
        vehicle=veh,
        points=points,
        bank=bank,
        gains=gains,
        sliding=sliding,
    )
    check_finite(d)
    return d


def _finite(stage: str, where: str, what: str, value) -> None:
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise DesignError(stage, f"{where}: {what} is not finite ({arr.ravel()[~np.isfinite(arr.ravel())][0]!r}); "
                                 "this is a numerical fault, nothing is emitted (run with --debug and report it)")


def check_finite(d: Design) -> None:
    """Last gate before the emitters: every number that reaches an artifact is finite, or the run
    stops with a DesignError naming the stage and the grid point (never an internal error).
    The certified peak may be +inf by design (the always-active loop is unstable): it is emitted
    as null and is exempt."""
    for m in d.bank.models:
        where = f"grid point {m.point.label}"
        _finite("estimator", where, "the discretized model", np.concatenate([m.ad.ravel(), m.bd.ravel()]))
    _finite("estimator", "bank", "the cost decay", d.bank.decay_per_sample)
    if d.gains is not None:
        for e in d.gains.entries:
            where = f"grid point {e.point.label}"
            _finite("gains", where, "the gain", e.gain)
            _finite("gains", where, "the peak |LTR|", [e.peak_ltr, e.peak_ltr_uncontrolled, e.t_peak_s])
    if d.sliding is not None:
        tables = [d.sliding.scheduled] + ([d.sliding.robust] if d.sliding.robust is not None else [])
        labels = {p.index: p.label for p in d.points}
        for table in tables:
            for pt in table.points:
                where = f"{table.kind} design, grid point {labels.get(pt.grid_index, pt.grid_index)}, v = {pt.speed_mps:g} m/s"
                _finite("lmi", where, "K, P or the surface constants",
                        np.concatenate([np.ravel(pt.k), np.ravel(pt.p), pt.s_row, pt.eq_row, [pt.switching_gain]]))

"""Composition of the pure stages (spec -> models -> bank -> gains -> sliding mode): no file I/O.

The result, ``Design``, is everything the emitters need. Its ``spec_sha256`` is the SHA-256 of
the canonical form of the validated spec (sorted-key JSON of every value, defaults filled in),
so comments, key order and ``1300`` vs ``1300.0`` in the YAML do not change the artifacts, while
any change of meaning does (acados hashes a sorted JSON dump for the same reason).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import PurePath
from collections.abc import Callable
from typing import Any

import numpy as np

from rolldesign.errors import DesignError, Problem, SpecError
from rolldesign.design.estimator import EstimatorBank, synthesize_bank
from rolldesign.spec.grid import GridPoint, grid_points
from rolldesign.model.vehicle import VehicleParams
from rolldesign.spec.schema import Spec, spec_sha256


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


def design(spec: Spec, *, source_name: str, progress: Callable[[str, int, int], None] | None = None) -> Design:
    """Run every design stage for ``spec``. Raises DesignError when a stage cannot produce a
    trustworthy result (the message names the stage and the grid point). ``progress(stage, done,
    total)``: see ``gains.tune_gains`` (the gain design is the long stage of a large grid)."""
    veh = VehicleParams.from_spec(spec.vehicle)
    points = grid_points(spec)
    bank = synthesize_bank(spec, veh, points)
    gains = None
    if spec.design is not None:
        from rolldesign.design.gains import tune_gains

        gains = tune_gains(spec, veh, points, progress=progress)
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
    _check_verification(d)
    return d


def design_fingerprint(spec: Spec, gains) -> str:
    """SHA-256 of what a verify result is of: the vehicle, the grid, the limits, the controller
    (law, levels, threshold, brake limit), the loop's time step, duration, speeds and speed law,
    and the shipped gains (physical, as their shortest round-trip decimal), values at their
    defaults left out. The estimator, the output and the verify settings do not enter: verify's
    closed loop does not depend on them."""
    d = spec.design
    # Values at their defaults are left out, so that a key a newer rolldesign adds with a default
    # (one that keeps the loop as it was) leaves every fingerprint, and so every record, valid.
    dump = {"mode": "json", "by_alias": True, "exclude_defaults": True}
    doc = {
        "vehicle": spec.vehicle.model_dump(**dump),
        "uncertainty": spec.uncertainty.model_dump(**dump),
        "limits": spec.limits.model_dump(**dump),
        "controller": spec.controller.model_dump(**dump),
        "loop": {"speeds_mps": list(d.speeds_mps), "time_step_s": d.time_step_s, "duration_s": d.duration_s,
                 "speed_dynamics": d.speed_dynamics},
        "gains": [repr(float(e.gain)) for e in gains.entries],
    }
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def seed_base(d: Design) -> str:
    """What verify's case seeds derive from (adversary.case_seed): the design fingerprint, so that
    a key verify does not depend on (the estimator, the output, a new key with a default) leaves
    every search, and so a hardened spec's record, reproducible bit for bit; the spec hash for a
    spec without gains."""
    return d.spec_sha256 if d.gains is None else design_fingerprint(d.spec, d.gains)


def _check_verification(d: Design) -> None:
    rec = d.spec.verification
    if rec is None or d.gains is None:
        return
    fp = design_fingerprint(d.spec, d.gains)
    if rec.design_fingerprint != fp:
        raise SpecError([Problem(
            f"the record is of a design with fingerprint {rec.design_fingerprint[:12]}..., this spec designs "
            f"{fp[:12]}...: the vehicle, the grid, the limits, the controller, the loop or the gains changed after "
            "`rolldesign harden` verified it, so its verified peaks no longer apply. To change: run rolldesign "
            "harden on the source spec again, or delete the verification section (the artifacts then claim no "
            "verified peak)", path="verification.design_fingerprint")])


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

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
from typing import Any

from .estimator import EstimatorBank, synthesize_bank
from .grid import GridPoint, grid_points
from .models import VehicleParams
from .spec import Spec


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


def canonical_spec_json(spec: Spec) -> str:
    return json.dumps(spec.model_dump(mode="json", by_alias=True), sort_keys=True,
                      separators=(",", ":"), allow_nan=False)


def spec_sha256(spec: Spec) -> str:
    return hashlib.sha256(canonical_spec_json(spec).encode("utf-8")).hexdigest()


def design(spec: Spec, *, source_name: str) -> Design:
    """Run every design stage for ``spec``. Raises DesignError when a stage cannot produce a
    trustworthy result (the message names the stage and the grid point)."""
    veh = VehicleParams.from_spec(spec.vehicle)
    points = grid_points(spec)
    bank = synthesize_bank(spec, veh, points)
    gains = None
    if spec.design is not None:
        from .gains import tune_gains

        gains = tune_gains(spec, veh, points)
    sliding = None
    if spec.sliding_mode.enabled:
        from .slidingmode import design_sliding_mode

        sliding = design_sliding_mode(spec, veh, points)
    return Design(
        spec=spec,
        source_file=PurePath(source_name).name,
        spec_sha256=spec_sha256(spec),
        vehicle=veh,
        points=points,
        bank=bank,
        gains=gains,
        sliding=sliding,
    )

"""Shared fixtures: the repository root and the bundled specs, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from rolldesign.model.vehicle import RollParams, VehicleParams

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


# The MMST paper's Table 2 vehicle, written out by hand (independent of the spec loader).
TABLE2 = VehicleParams(m=1300.0, jxx=400.0, jzz=1200.0, lv=1.2, lh=1.3, t=1.5, cv=60000.0, ch=90000.0,
                       g=9.81, steering_ratio=18.0)
TABLE2_H05 = RollParams(h=0.5, k=36000.0, c=5000.0)


@pytest.fixture
def table2() -> VehicleParams:
    return TABLE2

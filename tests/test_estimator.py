"""Estimator bank: ZOH against the matrix exponential and python-control, and the MMST switching
on records with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from rolldesign.design.estimator import EstimatorBank, run_bank, switch_decision, zoh
from rolldesign.model.vehicle import RollParams, roll_plane

from .conftest import TABLE2, TABLE2_H05


def test_zoh_against_expm_definition():
    a, b = roll_plane(TABLE2, TABLE2_H05)
    ts = 0.01
    ad, bd = zoh(a, b, ts)
    np.testing.assert_allclose(ad, scipy.linalg.expm(a * ts), rtol=1e-13, atol=1e-15)
    # Bd = int_0^Ts expm(A s) ds B, by quadrature.
    s = np.linspace(0, ts, 2001)
    integrand = np.array([scipy.linalg.expm(a * si) @ b for si in s])[:, :, 0]
    bd_quad = np.trapezoid(integrand, s, axis=0)
    np.testing.assert_allclose(bd[:, 0], bd_quad, rtol=1e-6)


def test_zoh_against_python_control():
    control = pytest.importorskip("control")
    a, b = roll_plane(TABLE2, TABLE2_H05)
    ad, bd = zoh(a, b, 0.001)
    sysd = control.sample_system(control.ss(a, b, [[1, 0]], [[0]]), 0.001, method="zoh")
    np.testing.assert_allclose(ad, sysd.A, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(bd, sysd.B, rtol=1e-12, atol=1e-18)


def _bank(hs, ts=0.001, **kw):
    from rolldesign.design.estimator import BankModel
    from rolldesign.spec.grid import GridPoint

    models = []
    for i, h in enumerate(hs):
        p = RollParams(h=h, k=36000.0, c=5000.0)
        a, b = roll_plane(TABLE2, p)
        ad, bd = zoh(a, b, ts)
        models.append(BankModel(GridPoint(i, i, 0, 0, p), a, b, ad, bd))
    args = dict(sample_time_s=ts, alpha=0.2, beta=0.8, forgetting_factor_per_s=0.0, decay_per_sample=1.0,
                error_norm_power=2, initial_index=len(hs) - 1, tie_tolerance=0.0, hysteresis=0.0,
                min_dwell_samples=0)
    args.update(kw)
    return EstimatorBank(models=tuple(models), **args)


@pytest.mark.parametrize("true_index", [0, 3, 7])
def test_bank_selects_the_model_that_generated_the_data(true_index):
    hs = [0.5 + 0.05 * i for i in range(8)]
    bank = _bank(hs)
    n = 3000
    t = np.arange(n) * bank.sample_time_s
    ay = 6.0 * np.sin(2 * np.pi * 0.5 * t) * (t > 0.2)
    # The "plant" is the discrete model itself: the identification error of the true model is 0.
    m = bank.models[true_index]
    x = np.zeros(2)
    phi = np.empty(n)
    for s in range(n):
        phi[s] = x[0]
        x = m.ad @ x + m.bd[:, 0] * ay[s]
    tr = run_bank(bank, ay, phi)
    assert tr.selected[0] == bank.initial_index  # before excitation: the worst case
    assert np.all(tr.selected[-500:] == true_index)
    assert tr.cost_j[-1, true_index] == pytest.approx(0.0, abs=1e-20)


def test_switch_rule_tie_hysteresis_dwell():
    bank = _bank([0.5, 0.6, 0.7], tie_tolerance=0.1, hysteresis=0.0, min_dwell_samples=0)
    assert switch_decision(np.array([1.0, 1.05, 2.0]), 2, 10, bank) == 0  # tie -> lowest index
    bank = _bank([0.5, 0.6, 0.7], hysteresis=0.5)
    assert switch_decision(np.array([1.0, 1.2, 1.4]), 2, 10, bank) == 2  # within hysteresis
    assert switch_decision(np.array([0.5, 1.2, 1.4]), 2, 10, bank) == 0
    bank = _bank([0.5, 0.6, 0.7], min_dwell_samples=5)
    assert switch_decision(np.array([0.0, 1.0, 2.0]), 2, 4, bank) == 2  # dwell not reached
    assert switch_decision(np.array([0.0, 1.0, 2.0]), 2, 5, bank) == 0


def test_float32_emulation_matches_float64_selection():
    hs = [0.5 + 0.05 * i for i in range(8)]
    bank = _bank(hs)
    n = 2000
    t = np.arange(n) * bank.sample_time_s
    ay = 5.0 * np.sin(2 * np.pi * 0.7 * t)
    m = bank.models[2]
    x, phi = np.zeros(2), np.empty(n)
    for s in range(n):
        phi[s] = x[0]
        x = m.ad @ x + m.bd[:, 0] * ay[s]
    a = run_bank(bank, ay, phi).selected
    b = run_bank(bank, ay, phi, dtype=np.float32).selected
    assert np.all(a[-1000:] == 2) and np.all(b[-1000:] == 2)

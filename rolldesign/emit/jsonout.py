"""JSON gain-table emitter: the same numbers as the C header, plus metadata and conventions.

Sorted keys, 2-space indent, shortest round-trip floats (Python's repr), finite numbers only
(``allow_nan=False``: a NaN reaching here is a bug upstream and raises).
"""

from __future__ import annotations

import decimal
import json
import math
from typing import Any

import numpy as np

from rolldesign import __version__
from rolldesign.design.compose import Design
from rolldesign.model.vehicle import ROLL_STATE_NAMES, STATE_NAMES, STATE_UNITS
from rolldesign.spec.schema import SCHEMA_VERSION


def gain_sign_factor(d: Design) -> float:
    """+1 when artifacts carry physical gains, -1 for the paper's printed sign (table (14))."""
    return 1.0 if d.spec.controller.gain_sign == "physical" else -1.0


def _num(x: float) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite number {x!r} in an artifact")
    return x


def _sample_time(t: float, dt: float) -> float:
    """A sampled time ``k dt`` (s) as the decimal number it is: ``round(t / dt) dt`` rounded to
    the decimal places of ``dt`` as written (``0.001`` has 3), so ``3006 x 0.001`` is written
    ``3.006``, not the product's binary rounding ``3.0060000000000002``. Exact: with ``dt`` a
    decimal of p places, every ``k dt`` is a decimal of p places, and rounding the float product
    to p places gives the double nearest to it. (Noise class ``time`` in emit/noise.py: one step.)"""
    t, dt = _num(t), _num(dt)
    exponent = decimal.Decimal(repr(dt)).as_tuple().exponent
    places = max(0, -exponent) if isinstance(exponent, int) else 0
    return _num(round(round(t / dt) * dt, places))


def _mat(a: np.ndarray) -> list:
    return [[_num(v) for v in row] for row in np.asarray(a, dtype=np.float64)]


def _vec(a: np.ndarray) -> list:
    return [_num(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def _meta(d: Design) -> dict[str, Any]:
    s = d.spec
    return {
        "schema_version": SCHEMA_VERSION,
        "tool": {"name": "rolldesign", "version": __version__},
        "spec": {
            "name": s.name,
            "description": s.description,
            "file": d.source_file,
            "sha256": d.spec_sha256,
            "sha256_of": "canonical sorted-key JSON of the validated spec, defaults filled in",
        },
        "conventions": {
            "state": list(STATE_NAMES),
            "state_units": list(STATE_UNITS),
            "roll_plane_state": list(ROLL_STATE_NAMES),
            "steering": "road-wheel angle delta > 0 steers left; a_y > 0 in a left turn",
            "brake_force": "u > 0 brakes the right wheels; B_u = [0, -T/(2 Jzz), 0, 0]",
            "gain_sign": s.controller.gain_sign,
            "control_law": (
                "u = K a_y while the activation law is on (gains.activation: accel_threshold, |a_y| > "
                "activation threshold; or roll_ltr), else 0 (physical K >= 0); "
                "with gain_sign 'paper' the tables hold -K and u = -K_table a_y"
            ),
            "grid_order": "index = (i_h * q + i_k) * d + i_c (h slowest, c fastest)",
            "matrix_layout": "row-major nested lists",
        },
        "units": {
            "gain": "N per m/s^2",
            "cg_height": "m",
            "roll_stiffness": "N m/rad",
            "roll_damping": "N m s/rad",
            "sample_time": "s",
            "speed": "m/s",
        },
    }


def _vehicle(d: Design) -> dict[str, Any]:
    return {k: _num(v) for k, v in d.spec.vehicle.model_dump().items()}


def _grid(d: Design) -> dict[str, Any]:
    from rolldesign.spec.grid import grid_axes

    hs, ks, cs = grid_axes(d.spec)
    return {
        "cg_height_m": _vec(hs),
        "roll_stiffness_nm_per_rad": _vec(ks),
        "roll_damping_nms_per_rad": _vec(cs),
        "n_models": len(d.points),
    }


def _estimator(d: Design) -> dict[str, Any]:
    b = d.bank
    return {
        "discretization": "zero-order hold: [Ad Bd; 0 1] = expm([A B; 0 0] Ts); x[n+1] = Ad x[n] + Bd a_y[n]",
        "cost": "I[n] = decay I[n-1] + Ts |e[n]|^p; J[n] = alpha |e[n]|^p + beta I[n]; e = phi_meas - x[0]",
        "sample_time_s": _num(b.sample_time_s),
        "alpha": _num(b.alpha),
        "beta": _num(b.beta),
        "forgetting_factor_per_s": _num(b.forgetting_factor_per_s),
        "decay_per_sample": _num(b.decay_per_sample),
        "error_norm_power": int(b.error_norm_power),
        "initial_index": int(b.initial_index),
        "tie_tolerance": _num(b.tie_tolerance),
        "hysteresis": _num(b.hysteresis),
        "min_dwell_samples": int(b.min_dwell_samples),
        "plausible": {
            "rule": ("a sample with |a_y| > max_abs_ay_mps2 or |phi| > max_abs_roll_rad, or not finite, is rejected: "
                     "no state update, brake force 0"),
            "max_abs_ay_mps2": _num(b.max_abs_ay_mps2),
            "max_abs_roll_rad": _num(b.max_abs_roll_rad),
        },
        "renormalisation": ("I[n] = decay (I[n-1] - min_j I_j[n-1]) + Ts |e[n]|^p: a common shift of every cost, "
                            "which changes no switching decision"),
        "models": [
            {
                "index": m.point.index,
                "cg_height_m": _num(m.point.params.h),
                "roll_stiffness_nm_per_rad": _num(m.point.params.k),
                "roll_damping_nms_per_rad": _num(m.point.params.c),
                "a_continuous": _mat(m.a_c),
                "b_continuous": _vec(m.b_c),
                "ad": _mat(m.ad),
                "bd": _vec(m.bd),
            }
            for m in b.models
        ],
    }


def _verified_point(d: Design, index: int) -> dict[str, Any] | None:
    """What verified this grid point's gain (the spec's ``verification`` record, written by
    ``rolldesign harden``; the loader refused it unless it is of this very spec), or None."""
    rec = d.spec.verification
    if rec is None:
        return None
    (point,) = [p for p in rec.points if p.grid_index == index]
    return {
        "peak_ltr": max(c.peak_ltr for c in point.cases),
        "ltr_limit": rec.ltr_limit,
        "holds": all(c.peak_ltr <= rec.ltr_limit for c in point.cases),
        "cases": [{"controller": c.controller, "speed_mps": c.speed_mps, "peak_ltr": c.peak_ltr, "found_by": c.found_by,
                   "search": {"starts": list(c.starts), "evaluations": c.evaluations, "seed": c.seed}}
                  for c in point.cases],
        "corpus_sha256": rec.corpus_sha256,
        "design_fingerprint": rec.design_fingerprint,
        "spec_sha256": rec.spec_sha256,
        "is": "a lower bound of the worst case over the steering limits (an adversarial search, not a certificate)",
    }


def _gains(d: Design) -> dict[str, Any]:
    g = d.gains
    sgn = gain_sign_factor(d)
    entries = []
    for e in g.entries:
        entries.append(
            {
                "index": e.point.index,
                "cg_height_m": _num(e.point.params.h),
                "roll_stiffness_nm_per_rad": _num(e.point.params.k),
                "roll_damping_nms_per_rad": _num(e.point.params.c),
                "gain": _num(sgn * e.gain),
                "gain_physical": _num(e.gain),
                "feasible": bool(e.feasible),
                "peak_ltr_simulation": _num(e.peak_ltr),
                "peak_ltr_certified": None if not math.isfinite(e.certified_peak_ltr) else _num(e.certified_peak_ltr),
                "peak_ltr_certified_speed_mps": (
                    None if not math.isfinite(e.certified_binding_speed_mps) else _num(e.certified_binding_speed_mps)
                ),
                "peak_ltr_uncontrolled": _num(e.peak_ltr_uncontrolled),
                "binding_scenario": {
                    "maneuver": e.binding.maneuver,
                    "steering_fraction": _num(e.binding.fraction),
                    "speed_mps": _num(e.binding.speed_mps),
                    "t_peak_s": _sample_time(e.t_peak_s, d.spec.design.time_step_s),
                },
                "bisection_steps": int(e.bisection_steps),
                # the binding scenario's peak |u| at the gain, N (null: an entry built without it)
                "peak_brake_force_n": _num(e.peak_brake_force_n) if math.isfinite(e.peak_brake_force_n) else None,
                "verification": _verified_point(d, e.point.index),
            }
        )
    act = d.spec.controller.activation
    roll = act.law == "roll_ltr"
    from rolldesign.design.gains import brake_capacity_n
    from rolldesign.sim.controllers import ltr_weight_n

    activation: dict[str, Any] = {"law": act.law}
    if roll:
        activation.update({
            "rule": ("ltr = -2 (c[sel] phi_dot + k[sel] phi) / (m g T), phi measured, phi_dot = x_sel[1] predicted "
                     "from the samples before; on when |ltr| >= on_level; off when |ltr| < off_level and on for "
                     ">= min_on_samples samples"),
            "on_level": _num(act.on_level),
            "off_level": _num(act.off_level),
            "min_on_time_s": _num(act.min_on_time_s),
            "min_on_samples": int(act.min_on_samples(d.bank.sample_time_s)),
            "ltr_mgt_n": _num(ltr_weight_n(d.vehicle)),
        })
    return {
        "criterion": g.criterion,
        "activation": activation,
        "activation_threshold_mps2": _num(g.activation_threshold_mps2),
        "ltr_limit": _num(d.spec.limits.ltr_limit),
        "ltr_margin": _num(d.spec.design.ltr_margin),
        "max_brake_force_n": None if d.spec.controller.max_brake_force_n is None else _num(d.spec.controller.max_brake_force_n),
        # F_max = mu m g / 2, what the tyres of one side can give (design.gains.brake_capacity_n)
        "brake_capacity_n": _num(brake_capacity_n(d.spec)),
        "peak_ltr_certified_null_means": "the always-active linear loop is unstable at some design speed",
        "warnings": list(g.warnings),
        "entries": entries,
    }


def build_json(d: Design) -> dict[str, Any]:
    out = _meta(d)
    out["vehicle"] = _vehicle(d)
    out["grid"] = _grid(d)
    out["estimator"] = _estimator(d)
    if d.gains is not None:
        out["gains"] = _gains(d)
    if d.sliding is not None:
        from rolldesign.emit.sliding import sliding_json

        out["sliding_mode"] = sliding_json(d)
    return out


def emit_json(d: Design) -> str:
    return json.dumps(build_json(d), sort_keys=True, indent=2, allow_nan=False, ensure_ascii=True) + "\n"

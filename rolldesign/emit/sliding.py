"""Sliding-mode section of the artifacts (LMI paper eq. (8)-(16)): the speed-scheduled surface
constants per grid point for the header, and the full design (P, K, margins) for the JSON.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rolldesign.design.compose import Design
from rolldesign.emit.cformat import Naming, c_comment_text, c_count, c_float
from rolldesign.emit.jsonout import _mat, _num, _vec


def _row(v, scalar: str) -> str:
    return ", ".join(c_float(x, scalar) for x in np.asarray(v, dtype=np.float64).ravel())


def _table_ctx(table, d: Design, scalar: str) -> list[dict]:
    """Rows in [model][speed] order, as the C arrays are declared."""
    speeds = d.sliding.speeds_mps
    out = []
    for gp in d.points:
        per_speed = []
        for j, v in enumerate(speeds):
            pt = table.point(gp.index, j)
            per_speed.append({
                "s_row": _row(pt.s_row, scalar),
                "eq_row": _row(pt.eq_row, scalar),
                "k": _row(pt.k, scalar),
                "switching_gain": c_float(pt.switching_gain, scalar),
                "comment": c_comment_text(f"[{gp.index}] {gp.label}, v={float(v):g} m/s"),
            })
        out.append({"label": c_comment_text(f"[{gp.index}] {gp.label}"), "speeds": per_speed})
    return out


def sliding_header_context(d: Design, nm: Naming, scalar: str) -> dict:
    sm = d.sliding
    ctx = {
        "n_speeds": c_count(len(sm.speeds_mps)),
        "speeds": _row(sm.speeds_mps, scalar),
        "inverse_speeds": _row(1.0 / np.asarray(sm.speeds_mps, dtype=np.float64), scalar),
        "input": sm.input,
        "input_unit": sm.input_unit,
        "input_is_yaw_moment": 1 if sm.input == "yaw_moment" else 0,
        "brake_force_per_input": c_float(sm.brake_force_per_input, scalar),
        "boundary_layer": c_float(sm.boundary_layer, scalar),
        # compared with the runtime's RD_SM_LINEAR_IN_SPEED 0u / RD_SM_LINEAR_IN_INVERSE_SPEED 1u
        "interp_inverse": c_count(1 if sm.speed_interpolation == "linear_in_inverse_speed" else 0),
        "interp": sm.speed_interpolation,
        "surface_unit": sm.surface_unit,
        "normalization": sm.surface_normalization,
        "gain_method": sm.gain_method,
        "scheduled": _table_ctx(sm.scheduled, d, scalar),
        "robust": None,
    }
    if sm.robust is not None:
        first = sm.robust.points[0]
        ctx["robust"] = {
            "s_row": _row(first.s_row, scalar),
            "switching_gain": c_float(first.switching_gain, scalar),
            "rows": _table_ctx(sm.robust, d, scalar),
        }
    return ctx


def _cert(c) -> dict[str, Any] | None:
    if c is None:
        return None
    return {
        "min_eig_p": _num(c.min_eig_p),
        "max_eig_lyapunov": _num(c.max_eig_lyap),
        "decay_rate_per_s": _num(c.decay_rate_per_s),
        "condition_number": _num(c.condition_number),
    }


def _table_json(table, d: Design) -> dict[str, Any]:
    speeds = d.sliding.speeds_mps
    pts = []
    for gp in d.points:
        for j, v in enumerate(speeds):
            pt = table.point(gp.index, j)
            pts.append({
                "grid_index": int(gp.index),
                "speed_mps": _num(v),
                "k": _vec(pt.k),
                "p": _mat(pt.p),
                "s_row": _vec(pt.s_row),
                "eq_row": _vec(pt.eq_row),
                "switching_gain": _num(pt.switching_gain),
                "verified_min_eig_p": _num(pt.min_eig_p),
                "verified_max_eig_lyapunov": _num(pt.max_eig_lyap),
                "sliding_poles": [[_num(a), _num(b)] for a, b in np.asarray(pt.sliding_poles)],
                # < 1: the switching gain dominates the steering's push off the surface (the law
                # can hold s = 0); >= 1: it cannot (docs/sliding_mode.md).
                "reaching_ratio": _num(pt.reaching_ratio),
                "certificate_balanced": _cert(pt.certificate),
            })
    return {
        "kind": table.kind,
        "certificate_common_p": _cert(table.certificate),
        "vertex_grid_index": [int(i) for i in np.asarray(table.vertex_grid_index).ravel()],
        "vertex_inverse_speed": [[_num(a), _num(b)] for a, b in np.asarray(table.vertex_inverse_speed).reshape(-1, 2)],
        "points": pts,
    }


def sliding_json(d: Design) -> dict[str, Any]:
    sm = d.sliding
    return {
        "law": (
            "s = s_row . x; u_in = eq_row . x - switching_gain * sat(s / boundary_layer); "
            "brake force u = brake_force_per_input * u_in (u > 0 brakes the right wheels)"
        ),
        "input": sm.input,
        "input_unit": sm.input_unit,
        "b": _vec(sm.b),
        "brake_force_per_input": _num(sm.brake_force_per_input),
        "surface_normalization": sm.surface_normalization,
        "surface_unit": sm.surface_unit,
        "gain_method": sm.gain_method,
        "speeds_mps": _vec(sm.speeds_mps),
        "speed_interpolation": sm.speed_interpolation,
        "f_bar": _num(sm.f_bar),
        "eps0": _num(sm.eps0),
        "boundary_layer": _num(sm.boundary_layer),
        "decay_rate_per_s": _num(sm.decay_rate_per_s),
        "lmi_margin": _num(sm.lmi_margin),
        "scaling": {"state_scale": _vec(sm.scaling.d), "input_scale": _num(sm.scaling.sigma),
                    "meaning": "x = diag(state_scale) x_b, u = input_scale u_b in every LMI"},
        "scheduled": _table_json(sm.scheduled, d),
        "robust": None if sm.robust is None else _table_json(sm.robust, d),
    }

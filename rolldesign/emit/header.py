"""C header emitter: builds the template context (every identifier and literal precomputed
here) and renders ``templates/header.h.j2``; the template only loops and substitutes.

Tables are ``static const`` in the header (header-only: they live in flash, no .c to add to the
build, no link-time symbol clashes between vehicles since every name carries the prefix). Include
the header in the one translation unit that runs the controller; including it in several TUs
would duplicate the tables in flash.
"""

from __future__ import annotations

import functools

import jinja2

from rolldesign import __version__
from rolldesign.design.compose import Design
from rolldesign.spec.schema import SCHEMA_VERSION
from rolldesign.emit.cformat import Naming, c_comment_text, c_count, c_float, c_string
from rolldesign.emit.jsonout import gain_sign_factor


# The largest finite value of each table type (FLT_MAX, DBL_MAX): the brake limit of a header
# without one.
_LARGEST_FINITE = {"float": 3.4028234663852886e38, "double": 1.7976931348623157e308}


@functools.lru_cache(maxsize=1)
def _env() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("rolldesign.emit", "templates"),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )
    # Macro values that are negative numbers are parenthesised: `x-MACRO` must not become `x--1f`.
    env.filters["paren"] = lambda text: f"({text})" if str(text).startswith("-") else str(text)
    return env


def _bank_context(d: Design, nm: Naming, scalar: str) -> dict:
    b = d.bank
    models = []
    for m in b.models:
        p = m.point.params
        models.append(
            {
                "comment": f"[{m.point.index}] {m.point.label}",
                "ad": ", ".join(c_float(v, scalar) for v in m.ad.ravel()),
                "bd": ", ".join(c_float(v, scalar) for v in m.bd.ravel()),
                "h": c_float(p.h, scalar),
                "k": c_float(p.k, scalar),
                "c": c_float(p.c, scalar),
            }
        )
    return {
        "models": models,
        "ts": c_float(b.sample_time_s, scalar),
        "alpha": c_float(b.alpha, scalar),
        "beta": c_float(b.beta, scalar),
        "lambda_": c_float(b.forgetting_factor_per_s, scalar),
        "decay": c_float(b.decay_per_sample, scalar),
        "p": c_count(b.error_norm_power),
        "initial_index": c_count(b.initial_index),
        "tie_tolerance": c_float(b.tie_tolerance, scalar),
        "hysteresis": c_float(b.hysteresis, scalar),
        "min_dwell_samples": c_count(b.min_dwell_samples),
        "plausible_ay": c_float(b.max_abs_ay_mps2, scalar),
        "plausible_roll": c_float(b.max_abs_roll_rad, scalar),
    }


def _gains_context(d: Design, nm: Naming, scalar: str) -> dict | None:
    g = d.gains
    if g is None:
        return None
    sgn = gain_sign_factor(d)
    rows = []
    for e in g.entries:
        b = e.binding
        rows.append(
            {
                "gain": c_float(sgn * e.gain, scalar),
                "peak": c_float(e.peak_ltr, scalar),
                "feasible": 1 if e.feasible else 0,
                "comment": c_comment_text(
                    f"[{e.point.index}] {e.point.label}: peak |LTR| {e.peak_ltr:.4f}"
                    f" ({b.maneuver} x{b.fraction:g} at {b.speed_mps:g} m/s, t={e.t_peak_s:.3f} s)"
                    + ("" if e.feasible else " INFEASIBLE")
                ),
            }
        )
    act = d.spec.controller.activation
    roll = act.law == "roll_ltr"
    from rolldesign.sim.controllers import ltr_weight_n

    return {
        "rows": rows,
        "criterion": g.criterion,
        "law": act.law,
        "law_code": 1 if roll else 0,
        # roll_ltr constants (0 for the threshold law, which does not read them)
        "on_level": c_float(act.on_level if roll else 0.0, scalar),
        "off_level": c_float(act.off_level if roll else 0.0, scalar),
        "min_on_samples": c_count(act.min_on_samples(d.bank.sample_time_s) if roll else 0),
        "mgt": c_float(ltr_weight_n(d.vehicle), scalar),
        "threshold": c_float(g.activation_threshold_mps2, scalar),
        "sign": "1" if sgn > 0 else "-1",
        "all_feasible": all(e.feasible for e in g.entries),
    }


def build_context(d: Design) -> dict:
    s = d.spec
    nm = Naming(s.name)
    scalar = s.output.c_scalar
    ctx = {
        "nm": nm,
        "scalar": scalar,
        "real_t": nm.typ("real"),
        "tool_version": __version__,
        "tool_version_str": c_string(__version__),
        "schema_version": SCHEMA_VERSION,
        "spec_file": c_comment_text(d.source_file),
        "spec_file_str": c_string(d.source_file),
        "spec_sha256": d.spec_sha256,
        "spec_sha256_str": c_string(d.spec_sha256),
        "description": c_comment_text(s.description),
        "n_models": c_count(len(d.points)),
        "n_h": len({p.params.h for p in d.points}),
        "n_k": len({p.params.k for p in d.points}),
        "n_c": len({p.params.c for p in d.points}),
        "ltr_limit": c_float(s.limits.ltr_limit, scalar),
        "max_brake_force": None if s.controller.max_brake_force_n is None else c_float(s.controller.max_brake_force_n, scalar),
        # No limit: the largest finite value of the table type (FLT_MAX, DBL_MAX), exact as a literal.
        "max_brake_force_unlimited": c_float(_LARGEST_FINITE[scalar], scalar),
        "bank": _bank_context(d, nm, scalar),
        "gains": _gains_context(d, nm, scalar),
        "sliding": None,
    }
    if d.sliding is not None:
        from rolldesign.emit.sliding import sliding_header_context

        ctx["sliding"] = sliding_header_context(d, nm, scalar)
    return ctx


def emit_header(d: Design) -> str:
    return _env().get_template("header.h.j2").render(**build_context(d))


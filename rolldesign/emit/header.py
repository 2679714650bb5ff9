"""C header and C source emitter: builds the template context (every identifier and literal
precomputed here) and renders ``templates/header.h.j2`` (``N.h``) and, for the split layout,
``templates/source.c.j2`` (``N.c``); the templates only loop and substitute.

``output.c_layout`` picks the layout (docs/header.md, "How to include it"):

- ``split`` (the default): ``N.h`` holds every macro and ``extern const`` declarations, ``N.c``
  the definitions, once in the image, each with the section hook ``N_CALIB_SECTION``; the
  symbols are external, as the A2L's address update and the linker map expect.
- ``header_only``: the tables are ``static const`` in ``N.h``; include it in the one unit that
  runs the controller (in several units the tables would be in flash several times).

Either way ``N.h`` carries the CRC-32 of the tables (``rolldesign.emit.tablecrc``).
"""

from __future__ import annotations

import functools

import jinja2

from rolldesign import __version__
from rolldesign.design.compose import Design
from rolldesign.spec.schema import SCHEMA_VERSION
from rolldesign.emit.cformat import Naming, c_comment_text, c_count, c_float, c_string
from rolldesign.emit.jsonout import gain_sign_factor
from rolldesign.emit.tablecrc import GROUPS, c_hex32, design_tables, group_crcs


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


def _controller_context(d: Design, scalar: str) -> dict:
    """The activation law's constants, from the spec: emitted with and without a gain table, so
    that every macro a consumer reads under ``if (P_HAS_GAINS)`` exists either way."""
    from rolldesign.sim.controllers import ltr_weight_n

    c = d.spec.controller
    act = c.activation
    roll = act.law == "roll_ltr"
    # (the gain stage designs at the spec's threshold: d.gains.activation_threshold_mps2 is it)
    threshold = c.activation_threshold_mps2 if d.gains is None else d.gains.activation_threshold_mps2
    return {
        "law": act.law,
        "law_code": c_count(1 if roll else 0),
        # roll_ltr constants (0 for the threshold law, which does not read them)
        "on_level": c_float(act.on_level if roll else 0.0, scalar),
        "off_level": c_float(act.off_level if roll else 0.0, scalar),
        "min_on_samples": c_count(act.min_on_samples(d.bank.sample_time_s) if roll else 0),
        "mgt": c_float(ltr_weight_n(d.vehicle), scalar),
        "threshold": c_float(threshold, scalar),
        "sign": "1" if gain_sign_factor(d) > 0 else "-1",
        # 0 without a gain table: nothing is protected
        "all_feasible": d.gains is not None and all(e.feasible for e in d.gains.entries),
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
    return {"rows": rows, "criterion": g.criterion}


def _declarators(nm: Naming, real_t: str) -> dict[str, str]:
    """``T name[dims]`` of every table, as declared and defined (``tables.j2``)."""
    n = nm.macro("N_MODELS")
    ns = nm.macro("SM_N_SPEEDS")
    shapes = {
        "bank_ad": f"[{n}][4]", "bank_bd": f"[{n}][2]", "bank_cg_height_m": f"[{n}]",
        "bank_roll_stiffness": f"[{n}]", "bank_roll_damping": f"[{n}]",
        "gain": f"[{n}]", "gain_peak_ltr": f"[{n}]", "gain_feasible": f"[{n}]",
        "sm_speed_mps": f"[{ns}]", "sm_inverse_speed": f"[{ns}]", "sm_s_row": f"[{n}][{ns}][4]",
        "sm_eq_row": f"[{n}][{ns}][4]", "sm_switching_gain_table": f"[{n}][{ns}]", "sm_k": f"[{n}][{ns}][4]",
        "sm_robust_s_row": "[4]", "sm_robust_eq_row": f"[{n}][{ns}][4]",
    }
    return {key: f"{'unsigned char' if key == 'gain_feasible' else real_t} {nm.obj(key)}{dims}"
            for key, dims in shapes.items()}


def _layout_context(d: Design, nm: Naming, real_t: str) -> dict:
    split = d.spec.output.c_layout == "split"
    crcs = group_crcs(design_tables(d))
    return {
        "split": split,
        # how the header writes its tables (tables.j2): declarations, or the definitions
        "mode": "declare" if split else "static",
        "decl": _declarators(nm, real_t),
        "section": nm.macro("CALIB_SECTION"),
        "crc": {g.macro: c_hex32(crcs[g.macro]) for g in GROUPS},
        # the .c's check that it was generated with its header: every CRC of a group it defines
        "crc_guards": [(nm.macro(g.macro), c_hex32(crcs[g.macro])) for g in GROUPS if crcs[g.macro] != 0],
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
        "n_h": c_count(len({p.params.h for p in d.points})),
        "n_k": c_count(len({p.params.k for p in d.points})),
        "n_c": c_count(len({p.params.c for p in d.points})),
        "ltr_limit": c_float(s.limits.ltr_limit, scalar),
        "max_brake_force": None if s.controller.max_brake_force_n is None else c_float(s.controller.max_brake_force_n, scalar),
        # No limit: the largest finite value of the table type (FLT_MAX, DBL_MAX), exact as a literal.
        "max_brake_force_unlimited": c_float(_LARGEST_FINITE[scalar], scalar),
        "bank": _bank_context(d, nm, scalar),
        "controller": _controller_context(d, scalar),
        "gains": _gains_context(d, nm, scalar),
        "sliding": None,
        "zero": c_float(0.0, scalar),
    }
    ctx.update(_layout_context(d, nm, ctx["real_t"]))
    if d.sliding is not None:
        from rolldesign.emit.sliding import sliding_header_context

        ctx["sliding"] = sliding_header_context(d, nm, scalar)
    return ctx


def emit_header(d: Design) -> str:
    """``N.h``: the macros, and the tables (header_only) or their extern declarations (split)."""
    return _env().get_template("header.h.j2").render(**build_context(d))


def emit_c_source(d: Design) -> str | None:
    """``N.c``: the table definitions of the split layout; None for ``c_layout: header_only``."""
    if d.spec.output.c_layout != "split":
        return None
    return _env().get_template("source.c.j2").render(**build_context(d))


def emit_c(d: Design) -> dict[str, str]:
    """The C artifacts of ``d`` by file name: ``{"N.h": ..}``, plus ``"N.c"`` when split."""
    name = d.spec.name
    out = {f"{name}.h": emit_header(d)}
    src = emit_c_source(d)
    if src is not None:
        out[f"{name}.c"] = src
    return out


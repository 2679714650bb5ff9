"""Two gain schedules side by side (after the design, behind `rolldesign diff`): per grid point,
matched by its (h, k, c), the gain, the design set's peak |LTR_d| and the margin to
``limits.ltr_limit`` of A and of B, and the change.

A side comes from a ``Design`` (``side_from_design``) or from the JSON artifact a `synth` wrote
(``side_from_json``: its ``gains`` section); both give the same numbers for the same design. Pure:
values in, a frozen ``DesignDiff`` and its text out; the CLI reads the files and prints.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from rolldesign.errors import Problem, SpecError

__all__ = ["CHANGE_RTOL", "PointValues", "Side", "DiffRow", "DesignDiff", "side_from_design", "side_from_json",
           "diff_sides", "diff_lines"]

# Two numbers differ when they are further apart than this, relative to the larger: far above the
# floating-point noise of these quantities on another machine (a gain is exact to a few ulps, a
# peak to N eps of its N-step simulation, docs/golden.md) and far below any change of meaning (a
# bisection step of a gain is about 1e-4 of it).
CHANGE_RTOL = 1e-9

# The JSON artifact's schema_version this module reads (rolldesign.emit.jsonout).
_ARTIFACT_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class PointValues:
    """One grid point of one side.

    Attributes
    ----------
    cg_height_m, roll_stiffness_nm_per_rad, roll_damping_nms_per_rad : float
    gain : float
        K, physical sign (u = K a_y, K >= 0 stabilises), N per m/s^2: compared in one sign
        whatever ``controller.gain_sign`` each side's artifacts carry.
    peak_ltr : float
        Simulated peak |LTR_d| of the design set's binding scenario at the gain.
    margin : float
        ``limits.ltr_limit - peak_ltr`` of that side.
    feasible : bool
    """

    cg_height_m: float
    roll_stiffness_nm_per_rad: float
    roll_damping_nms_per_rad: float
    gain: float
    peak_ltr: float
    margin: float
    feasible: bool

    @property
    def key(self) -> tuple[float, float, float]:
        """(h, k, c) to 12 significant digits (as grid ranges are expanded, spec.schema.axis_values):
        the same point written as a list or as a range matches."""
        return tuple(float(f"{v:.12g}") for v in (self.cg_height_m, self.roll_stiffness_nm_per_rad,
                                                  self.roll_damping_nms_per_rad))  # type: ignore[return-value]


@dataclass(frozen=True)
class Side:
    """The gain schedule of one design, from a spec or an artifact.

    Attributes
    ----------
    source : str
        The file it came from, as given.
    spec_name : str
    kind : str
        ``"spec"`` (designed here) or ``"artifact"`` (read from a JSON).
    ltr_limit : float
    points : tuple of PointValues
        In grid order.
    """

    source: str
    spec_name: str
    kind: str
    ltr_limit: float
    points: tuple[PointValues, ...]


@dataclass(frozen=True)
class DiffRow:
    """One grid point: its values in A and in B (None where the point is only on the other side)."""

    key: tuple[float, float, float]
    a: PointValues | None
    b: PointValues | None

    @property
    def changed(self) -> tuple[str, ...]:
        """Which of ``gain``, ``peak_ltr``, ``margin``, ``feasible`` differ (empty: the same, or
        the point is on one side only)."""
        if self.a is None or self.b is None:
            return ()
        out = tuple(n for n in ("gain", "peak_ltr", "margin") if _differs(getattr(self.a, n), getattr(self.b, n)))
        return out + (("feasible",) if self.a.feasible != self.b.feasible else ())


@dataclass(frozen=True)
class DesignDiff:
    """A against B, per grid point: A's points in A's grid order, then those only in B in B's."""

    a: Side
    b: Side
    rows: tuple[DiffRow, ...]
    varying_axes: tuple[str, ...]  # "h" and those of "k", "c" with several values on either side

    @property
    def only_a(self) -> tuple[DiffRow, ...]:
        return tuple(r for r in self.rows if r.b is None)

    @property
    def only_b(self) -> tuple[DiffRow, ...]:
        return tuple(r for r in self.rows if r.a is None)

    @property
    def changed(self) -> tuple[DiffRow, ...]:
        return tuple(r for r in self.rows if r.changed)

    @property
    def same(self) -> bool:
        """Every grid point on both sides, with the same gain, peak and margin."""
        return not (self.only_a or self.only_b or self.changed)


def _differs(x: float, y: float) -> bool:
    return abs(x - y) > CHANGE_RTOL * max(abs(x), abs(y))


def side_from_design(design, *, source: str) -> Side:
    """The gain schedule of ``design`` (a ``design.compose.Design``); SpecError without gains."""
    from rolldesign.analysis.summary import synth_summary

    s = synth_summary(design)
    if not s.rows:
        raise SpecError([Problem("the spec has no `design` section, so no gains to compare; add one (docs/spec.md)",
                                 file=source)])
    return Side(source=source, spec_name=s.spec_name, kind="spec", ltr_limit=s.ltr_limit, points=tuple(
        PointValues(cg_height_m=r.cg_height_m, roll_stiffness_nm_per_rad=r.roll_stiffness_nm_per_rad,
                    roll_damping_nms_per_rad=r.roll_damping_nms_per_rad, gain=r.gain_physical,
                    peak_ltr=r.peak_ltr, margin=r.margin, feasible=r.feasible)
        for r in s.rows))


def side_from_json(doc: object, *, source: str) -> Side:
    """The gain schedule of a JSON artifact (``generated/N/N.json``, parsed), checked to be one.

    Raises
    ------
    SpecError
        ``doc`` is not a rolldesign artifact (or one of another artifact schema version), has no
        gains table, or a number of it is missing or not a number (the key path named).
    """
    def bad(message: str, path: str = "") -> SpecError:
        return SpecError([Problem(message, path=path, file=source)])

    tool = doc.get("tool") if isinstance(doc, Mapping) else None
    if not (isinstance(tool, Mapping) and tool.get("name") == "rolldesign"):
        return_what = "a JSON object" if isinstance(doc, Mapping) else f"a JSON {_json_kind(doc)}"
        raise bad(f"not a rolldesign artifact ({return_what} without tool.name 'rolldesign'); give a spec "
                  "(.yaml) or the N/N.json that `rolldesign synth` writes")
    version = doc.get("schema_version")
    if version != _ARTIFACT_SCHEMA_VERSION:
        raise bad(f"an artifact of schema_version {version!r}; this rolldesign reads schema_version "
                  f"{_ARTIFACT_SCHEMA_VERSION}: regenerate it with this rolldesign's `synth`", "schema_version")
    spec = doc.get("spec")
    name = spec.get("name") if isinstance(spec, Mapping) else None
    if not isinstance(name, str):
        raise bad("missing or not a string: is this a rolldesign artifact?", "spec.name")
    gains = doc.get("gains")
    if gains is None:
        raise bad("the artifact has no gains table (its spec has no `design` section): nothing to compare", "gains")
    if not isinstance(gains, Mapping):
        raise bad(f"must be a mapping, got a JSON {_json_kind(gains)}", "gains")
    limit = _number(gains, "ltr_limit", "gains", bad)
    entries = gains.get("entries")
    if not isinstance(entries, list) or not entries:
        raise bad("missing, empty or not a list", "gains.entries")
    points = []
    for i, e in enumerate(entries):
        where = f"gains.entries[{i}]"
        if not isinstance(e, Mapping):
            raise bad(f"must be a mapping, got a JSON {_json_kind(e)}", where)
        feasible = e.get("feasible")
        if not isinstance(feasible, bool):
            raise bad("missing or not a boolean", f"{where}.feasible")
        peak = _number(e, "peak_ltr_simulation", where, bad)
        points.append(PointValues(
            cg_height_m=_number(e, "cg_height_m", where, bad),
            roll_stiffness_nm_per_rad=_number(e, "roll_stiffness_nm_per_rad", where, bad),
            roll_damping_nms_per_rad=_number(e, "roll_damping_nms_per_rad", where, bad),
            gain=_number(e, "gain_physical", where, bad), peak_ltr=peak, margin=limit - peak, feasible=feasible))
    keys = [p.key for p in points]
    if len(set(keys)) != len(keys):
        raise bad("two entries have the same (h, k, c): not a gain table rolldesign wrote", "gains.entries")
    return Side(source=source, spec_name=name, kind="artifact", ltr_limit=limit, points=tuple(points))


def _json_kind(v: object) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "boolean"
    if isinstance(v, (int, float)):
        return "number"
    if isinstance(v, str):
        return "string"
    return "array" if isinstance(v, list) else "object"


def _number(m: Mapping, key: str, where: str, bad) -> float:
    v = m.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise bad(f"missing or not a finite number{'' if v is None else f', got {_json_kind(v)}'}", f"{where}.{key}")
    return float(v)


def diff_sides(a: Side, b: Side) -> DesignDiff:
    """A against B, point by point, matched by (h, k, c)."""
    b_by_key = {p.key: p for p in b.points}
    a_keys = {p.key for p in a.points}
    rows = [DiffRow(p.key, p, b_by_key.get(p.key)) for p in a.points]
    rows += [DiffRow(p.key, None, p) for p in b.points if p.key not in a_keys]
    both = a.points + b.points
    varying = ("h",) + tuple(n for i, n in ((1, "k"), (2, "c")) if len({p.key[i] for p in both}) > 1)
    return DesignDiff(a=a, b=b, rows=tuple(rows), varying_axes=varying)


# --------------------------------------------------------------------------- text
_QUANTITIES = (("gain", "K", ".1f"), ("peak_ltr", "peak |LTR|", ".4f"), ("margin", "margin", ".4f"))


def _signed(v: float, fmt: str) -> str:
    """``v`` with a sign in ``fmt``; a change too small for it in two significant digits instead
    (``+4.2e-06``), never a ``-0.0000`` that hides a change."""
    text = format(v, "+" + fmt)
    return text if v == 0 or text.strip("+-0.") else f"{v:+.1e}"


def _pct(x: float, y: float) -> str:
    if x == 0:
        return "-"
    return _signed(100.0 * (y - x) / abs(x), ".1f") + " %"


def _point(key: tuple[float, float, float], varying: tuple[str, ...]) -> str:
    return " ".join(f"{n}={v:g}" for n, v in zip(("h", "k", "c"), key) if n in varying)


def diff_lines(d: DesignDiff) -> list[str]:
    """``d`` as text lines of at most 100 columns: a header naming A and B, then per grid point one
    line per quantity (A, B, change, change in % of A; ``=`` where it did not change), a line for a
    point on one side only, and a closing verdict."""
    import textwrap

    a, b = d.a, d.b
    limits = f"A {a.ltr_limit:g}, B {b.ltr_limit:g}" if a.ltr_limit != b.ltr_limit else f"{a.ltr_limit:g}"
    out = [f"{tag}: {s.source} ({s.spec_name}, {'designed now' if s.kind == 'spec' else 'artifact'})"
           for tag, s in (("A", a), ("B", b))]
    out += textwrap.wrap("K in N per m/s^2 (physical sign); peak |LTR| of the design set's binding scenario; "
                         f"margin = limits.ltr_limit ({limits}) - peak; % of A's value", 100)
    rows: list[tuple[str, ...]] = []  # 7 table cells, or (point, text) of a point on one side only
    for r in d.rows:
        pt = _point(r.key, d.varying_axes)
        if r.a is None or r.b is None:
            have, side = (r.a, "A") if r.b is None else (r.b, "B")
            rows.append((pt, f"only in {side}: K {have.gain:.1f}, peak {have.peak_ltr:.4f}, margin "
                             f"{have.margin:.4f}" + ("" if have.feasible else ", INFEASIBLE")))
            continue
        changed = r.changed
        for i, (attr, label, fmt) in enumerate(_QUANTITIES):
            x, y = getattr(r.a, attr), getattr(r.b, attr)
            moved = attr in changed
            note = ""
            if i == 0 and "feasible" in changed:
                note = f"feasible: {'yes' if r.a.feasible else 'NO'} -> {'yes' if r.b.feasible else 'NO'}"
            rows.append((pt if i == 0 else "", label, format(x, fmt), format(y, fmt),
                         _signed(y - x, fmt) if moved else "=", _pct(x, y) if moved else "", note))
    head = ("point", "", "A", "B", "change", "%", "")
    table = [c for c in rows if len(c) == 7]
    widths = [max(len(c[j]) for c in [head, *table]) for j in range(7)]
    widths[0] = max(len(c[0]) for c in [head, *rows])

    def line(c: tuple[str, ...]) -> str:
        if len(c) == 2:
            return f"{c[0]:<{widths[0]}}  {c[1]}"
        return "  ".join([f"{c[0]:<{widths[0]}}", f"{c[1]:<{widths[1]}}"]
                         + [f"{v:>{w}}" for v, w in zip(c[2:6], widths[2:6])] + [c[6]]).rstrip()

    if table:
        out += [line(head), "-" * (sum(widths[:6]) + 2 * 5)]
    out += [line(c) for c in rows]
    n_a, n_b = len(a.points), len(b.points)
    if d.same:
        out.append(f"no changes: the same gain, peak |LTR| and margin at all {n_a} grid point(s)")
    else:
        common = len(d.rows) - len(d.only_a) - len(d.only_b)
        parts = [f"{label} changed at {sum(q in r.changed for r in d.rows)} of {common} common point(s)"
                 for q, label in (("gain", "K"), ("peak_ltr", "peak |LTR|"), ("margin", "margin"))]
        if not common:
            parts = ["no grid point in common"]
        elif any("feasible" in r.changed for r in d.rows):
            parts.append(f"feasibility changed at {sum('feasible' in r.changed for r in d.rows)}")
        if d.only_a:
            parts.append(f"{len(d.only_a)} of A's {n_a} point(s) only in A")
        if d.only_b:
            parts.append(f"{len(d.only_b)} of B's {n_b} point(s) only in B")
        out += textwrap.wrap("changes: " + "; ".join(parts), 100, subsequent_indent="  ")
    return out

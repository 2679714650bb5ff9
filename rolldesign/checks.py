"""Physical and cross-field checks of a schema-valid spec (the last step of loading, after
``rolldesign.spec`` has validated types and ranges and before any design stage runs).

Everything the schema cannot say alone lives here: C-safe names, ordered grid axes, exact ranges,
caps on the bank size computed from axis lengths before anything is expanded, static roll
stability ``k > m g h`` at every grid point, and references between sections. Pure: a spec and
its key-path -> line map in, a list of problems out (the loader adds the file name).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping

from .errors import Problem
from . import spec as spec_mod
from .spec import MAX_AXIS_VALUES, MAX_BANK_SIZE, SCHEMA_VERSION, AxisRange, Spec, axis_range_is_exact, axis_values

# C99 + C11 + C23 keywords and C++ (through C++20) keywords and alternative tokens: the name
# prefixes every identifier of a header that is compiled as C and as C++.
C_KEYWORDS = frozenset(
    """
    auto break case char const continue default do double else enum extern float for goto if
    inline int long register restrict return short signed sizeof static struct switch typedef
    union unsigned void volatile while _Bool _Complex _Imaginary
    _Alignas _Alignof _Atomic _Generic _Noreturn _Static_assert _Thread_local
    alignas alignof bool constexpr false nullptr static_assert thread_local true typeof
    typeof_unqual _BitInt _Decimal32 _Decimal64 _Decimal128
    and and_eq asm bitand bitor catch char8_t char16_t char32_t class compl concept const_cast
    consteval constinit co_await co_return co_yield decltype delete dynamic_cast explicit export
    friend mutable namespace new noexcept not not_eq operator or or_eq private protected public
    reinterpret_cast requires static_cast template this throw try typeid typename using virtual
    wchar_t xor xor_eq
    """.split()
)

# Macro-name prefixes the C standard reserves for its headers (C11 7.31 "future library
# directions"). Every generated macro is ``NAME.upper() + "_" + SUFFIX``, so the name, upper-cased
# and followed by "_X", must not match one of these (e.g. "lc" -> LC_N_MODELS, reserved by
# <locale.h>; "sig" -> SIG_..., <signal.h>).
# Prefixes the C library reserves for its own macros and that a vehicle name could plausibly
# hit. <errno.h>'s E[A-Z0-9], <signal.h>'s SIG[A-Z] and <time.h>'s TIME_ are deliberately not
# here: every generated macro carries a suffix (ESTATE_N_MODELS), so no real errno/signal macro
# can collide, and rejecting names like 'estate' or 'sigma_car' would only annoy.
_RESERVED_MACRO_PREFIXES = (
    (re.compile(r"LC_[A-Z]"), "<locale.h> reserves macros starting with LC_"),
    (re.compile(r"FE_[A-Z]"), "<fenv.h> reserves macros starting with FE_"),
    (re.compile(r"FP_[A-Z]"), "<math.h> reserves macros starting with FP_"),
    (re.compile(r"(PRI|SCN)X"), "<inttypes.h> reserves macros starting with PRIX and SCNX"),
    (re.compile(r"ATOMIC_[A-Z]"), "<stdatomic.h> reserves macros starting with ATOMIC_"),
)

# The name is also a directory and file name (N/N.h): Windows cannot create these, with any case.
_WINDOWS_DEVICES = frozenset(["con", "prn", "aux", "nul", *(f"com{i}" for i in range(1, 10)),
                              *(f"lpt{i}" for i in range(1, 10))])

# Static roll stability is reported per (h, k) pair (c does not enter k > m g h); a grid of
# hundreds of unstable pairs gets the first few and a count, not a wall of text.
_MAX_UNSTABLE_REPORTED = 10


def line_of(lines: Mapping[str, int], path: str) -> int | None:
    """The line of ``path`` or of its deepest recorded prefix (``vehicle.x`` -> ``vehicle``).

    Parameters
    ----------
    lines : Mapping[str, int]
        Key path -> 1-based line, as recorded by the loader.
    path : str
        Dotted key path, e.g. ``design.maneuvers[2]``.

    Returns
    -------
    int or None
        None if no prefix of ``path`` was recorded (a missing top-level key).
    """
    while path:
        if path in lines:
            return lines[path]
        # Drop the last segment: "[i]" / "['key']", or ".key".
        cut = path.rfind("[") if path.endswith("]") else path.rfind(".")
        path = path[:cut] if cut > 0 else ""
    return None


def physical_checks(spec: Spec, lines: Mapping[str, int]) -> list[Problem]:
    """Every physical and cross-field problem of a schema-valid spec.

    Parameters
    ----------
    spec : Spec
        Validated by the schema (types and per-key ranges already hold).
    lines : Mapping[str, int]
        Key path -> 1-based line, for locating problems.

    Returns
    -------
    list[Problem]
        Empty if the spec is sound. ``Problem.file`` is None (the caller knows the file).
    """
    out: list[Problem] = []

    def add(path: str, message: str) -> None:
        out.append(Problem(message, path=path, line=line_of(lines, path)))

    if spec.schema_version != SCHEMA_VERSION:
        add("schema_version", f"unsupported schema version {spec.schema_version}; this rolldesign reads "
                              f"schema_version {SCHEMA_VERSION}")
    _check_name(spec.name, add)
    lengths = _check_axes(spec, add)
    bank = _check_bank(lengths, add)
    if bank is not None:
        _check_roll_stability(spec, add)
    _check_estimator(spec, bank, add)
    _check_design(spec, add)
    _check_float_range(spec, add)
    return out


# --------------------------------------------------------------------------- name
def name_problems(name: str) -> list[str]:
    """Why ``name`` cannot be a spec name (empty if it can): the rules of ``name`` at load time."""
    out: list[str] = []
    if not 1 <= len(name) <= 48:
        out.append("must have 1 to 48 characters")
    _check_name(name, lambda _path, msg: out.append(msg))
    return out


def _check_name(name: str, add) -> None:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        add("name", f"must be a C identifier (letters, digits and '_', not starting with a digit), got {name!r}: "
                    "it prefixes every identifier in the generated header")
        return
    if name in C_KEYWORDS or name.lower() in C_KEYWORDS:
        add("name", f"{name!r} is a C or C++ keyword; choose another name (it prefixes every generated identifier)")
        return
    if name.lower() in _WINDOWS_DEVICES:
        add("name", f"{name!r} is a reserved device name on Windows: the artifacts {name}/{name}.h could not be "
                    "created or checked out there; choose another name")
        return
    if name.startswith("__") or re.match(r"_[A-Z]", name):
        add("name", f"{name!r} is reserved: C reserves identifiers starting with '__' or '_' and an "
                    "uppercase letter")
        return
    if "__" in name or name.endswith("_"):
        # The generated identifiers are NAME_SUFFIX: a trailing '_' makes NAME__SUFFIX.
        add("name", f"{name!r} would make identifiers containing '__', which C++ reserves; "
                    "use single underscores and no trailing '_'")
        return
    macro = f"{name.upper()}_X"
    for pattern, why in _RESERVED_MACRO_PREFIXES:
        if pattern.match(macro):
            add("name", f"{name!r} makes macros like {name.upper()}_N_MODELS, and {why}; "
                        f"choose another name (e.g. 'v_{name}')")
            return


# --------------------------------------------------------------------------- grid
def _fmt(v: float) -> str:
    """A spec value as the user wrote it: ``1000000`` (not ``1e+06``), ``0.85``."""
    if v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(v)


def _axis_bound_problem(key: str, v: float) -> str | None:
    """Why a value is physically impossible on axis ``key``, or None."""
    if key == "cg_height_m":
        if not v > 0:
            return f"must be > 0 m (the CG height above the ground-level roll axis), got {_fmt(v)}"
        if not v < 5:
            return f"must be < 5 m (no road vehicle has its CG that high), got {_fmt(v)}"
    elif key == "roll_stiffness_nm_per_rad":
        if not v > 0:
            return f"must be > 0, got {_fmt(v)}"
    elif not v >= 0:
        return f"must be >= 0, got {_fmt(v)}"
    return None


def _check_axes(spec: Spec, add) -> tuple[int, int, int] | None:
    """Check each axis; return the axis lengths if every axis is usable, else None.

    Lengths come from the list length or from ``(to - from) / step``: nothing is expanded, so a
    range with 1e12 points costs no more than one with 8.
    """
    lengths: list[int] = []
    ok = True
    for key in ("cg_height_m", "roll_stiffness_nm_per_rad", "roll_damping_nms_per_rad"):
        axis = getattr(spec.uncertainty, key)
        base = f"uncertainty.{key}"
        check = _check_range if isinstance(axis, AxisRange) else _check_list
        n, axis_ok = check(axis, key, base, add)
        if n is not None and n > MAX_AXIS_VALUES:
            add(base, f"has {n} values, more than the cap of {MAX_AXIS_VALUES} per axis; use a coarser grid")
            axis_ok = False
        ok = ok and axis_ok
        lengths.append(n or 0)
    return tuple(lengths) if ok else None  # type: ignore[return-value]


def _check_list(values: tuple[float, ...], key: str, base: str, add) -> tuple[int | None, bool]:
    """(number of values, whether the axis is sound)."""
    if not values:
        add(base, "must not be empty: list at least one value")
        return None, False
    ok = True
    seen: dict[float, int] = {}
    for i, v in enumerate(values):
        why = _axis_bound_problem(key, v)
        if why:
            add(f"{base}[{i}]", why)
            ok = False
        if v in seen:
            add(f"{base}[{i}]", f"duplicate value {_fmt(v)} (also at [{seen[v]}]); grid values must be unique")
            ok = False
        elif i > 0 and not v > values[i - 1]:
            add(f"{base}[{i}]", f"values must be strictly increasing, got {_fmt(v)} after {_fmt(values[i - 1])}")
            ok = False
        seen.setdefault(v, i)
    return len(values), ok


def _check_range(axis: AxisRange, key: str, base: str, add) -> tuple[int | None, bool]:
    """(number of values or None if there is no sensible count, whether the axis is sound)."""
    if axis.to < axis.from_:
        add(f"{base}.to", f"must be >= from = {_fmt(axis.from_)}, got {_fmt(axis.to)}")
        return None, False
    ok = True
    for end, v in (("from", axis.from_), ("to", axis.to)):
        why = _axis_bound_problem(key, v)
        if why:
            add(f"{base}.{end}", why)
            ok = False
    steps = (axis.to - axis.from_) / axis.step
    if not math.isfinite(steps) or steps > 1e15:
        # A step so small the count overflows: certainly over the cap; no exactness test needed.
        add(base, f"has about {steps:.3g} values, more than the cap of {MAX_AXIS_VALUES} per axis; "
                  "use a larger step")
        return None, False
    if not axis_range_is_exact(axis):
        n = math.floor(steps + 1e-9)
        last = float(f"{axis.from_ + n * axis.step:.12g}")
        add(f"{base}.step", f"(to - from) / step = ({_fmt(axis.to)} - {_fmt(axis.from_)}) / {_fmt(axis.step)} "
                            f"= {steps:.12g} is not an integer: the range would stop at {_fmt(last)}, not at "
                            f"to = {_fmt(axis.to)}; adjust to or step")
        ok = False
    return round(steps) + 1, ok


def _check_bank(lengths: tuple[int, int, int] | None, add) -> int | None:
    if lengths is None:
        return None
    p, q, d = lengths
    n = p * q * d
    if n > MAX_BANK_SIZE:
        add("uncertainty", f"the estimator bank would have {p} x {q} x {d} = {n} models (CG height x roll "
                           f"stiffness x roll damping), more than the cap of {MAX_BANK_SIZE}; use a coarser grid")
        return None
    return n


def _check_roll_stability(spec: Spec, add) -> None:
    # Roll-plane model (MMST paper eq. (1)): Jxeq phi'' = -c phi' - (k - m g h) phi + m h a_y is
    # statically stable only if k > m g h; the bank (7) and every design stage assume it.
    veh = spec.vehicle
    u = spec.uncertainty
    hs = axis_values(u.cg_height_m)
    ks = axis_values(u.roll_stiffness_nm_per_rad)
    k_is_list = not isinstance(u.roll_stiffness_nm_per_rad, AxisRange)
    unstable = [(h, i_k, k) for h in hs for i_k, k in enumerate(ks) if not k > veh.mass_kg * veh.gravity_mps2 * h]
    for h, i_k, k in unstable[:_MAX_UNSTABLE_REPORTED]:
        mgh = veh.mass_kg * veh.gravity_mps2 * h
        path = f"uncertainty.roll_stiffness_nm_per_rad[{i_k}]" if k_is_list else "uncertainty.roll_stiffness_nm_per_rad"
        add(path, f"at grid point h={h:g} k={k:g} (every c): k={_fmt(k)} <= m g h = "
                  f"{_fmt(veh.mass_kg)}*{_fmt(veh.gravity_mps2)}*{_fmt(h)} = {mgh:g} N m/rad: the model is statically "
                  f"roll-unstable at this point; raise the roll stiffness or lower the CG height")
    if len(unstable) > _MAX_UNSTABLE_REPORTED:
        add("uncertainty", f"... and {len(unstable) - _MAX_UNSTABLE_REPORTED} more statically roll-unstable "
                           "(h, k) pairs (k <= m g h)")


# --------------------------------------------------------------------------- estimator
def _check_estimator(spec: Spec, bank: int | None, add) -> None:
    init = spec.estimator.initial_model
    base = "estimator.initial_model"
    if init.policy == "index":
        if init.index is None:
            add(f"{base}.index", "required key missing: policy 'index' needs the index of the initial grid point")
        elif bank is not None and init.index >= bank:
            add(f"{base}.index", f"must be < the bank size {bank} (indices 0..{bank - 1}), got {init.index}")
    elif init.index is not None:
        add(f"{base}.index", f"only allowed with policy 'index' (policy is {init.policy!r}); remove it or "
                             "set policy: index")


# --------------------------------------------------------------------------- C float range
_FLT_MAX = 3.4028234663852886e38  # the largest finite IEEE single


def _spec_path(segs: tuple) -> str:
    # The loader's spelling of a key path (user-named maneuvers may need quoting).
    out = ""
    for s in segs:
        if isinstance(s, int):
            out += f"[{s}]"
        elif re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", s):
            out += f".{s}" if out else s
        else:
            out += f"[{s!r}]"
    return out


def _check_float_range(spec: Spec, add) -> None:
    """With ``output.c_scalar: float`` every number must fit a C float: the header stores the
    spec's numbers (and what is computed from them) as float literals, and 1e39 has none."""
    if spec.output.c_scalar != "float":
        return

    def walk(v, segs: tuple) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, segs + (k,))
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(x, segs + (i,))
        elif isinstance(v, float) and abs(v) > _FLT_MAX:
            add(_spec_path(segs), f"must be at most {_FLT_MAX:.8g} in magnitude (the largest C float; "
                                  f"output.c_scalar is 'float'), got {v!r}; or set output.c_scalar: double")

    walk(spec.model_dump(mode="python", by_alias=True), ())


# --------------------------------------------------------------------------- design
def _check_design(spec: Spec, add) -> None:
    vmax = spec.limits.max_speed_mps
    design = spec.design
    if design is not None:
        defined = list(spec.maneuvers)
        for i, name in enumerate(design.maneuvers):
            if name in spec.maneuvers:
                continue
            if defined:
                match = difflib.get_close_matches(name, defined, n=1, cutoff=0.6)
                hint = f" (did you mean {match[0]!r}?)" if match else ""
                where = "; defined maneuvers: " + ", ".join(repr(m) for m in defined)
            else:
                hint, where = "", "; no maneuvers are defined (add a `maneuvers:` section)"
            add(f"design.maneuvers[{i}]", f"unknown maneuver {name!r}{hint}{where}")
        for i, v in enumerate(design.speeds_mps):
            if v > vmax:
                add(f"design.speeds_mps[{i}]", f"must be <= limits.max_speed_mps = {_fmt(vmax)}, got {_fmt(v)}")
            elif not v > spec_mod.MIN_SPEED_MPS:
                add(f"design.speeds_mps[{i}]", f"must exceed {_fmt(spec_mod.MIN_SPEED_MPS)} m/s (the single-track "
                                               f"model (3) is singular at standstill), got {_fmt(v)}")
    for i, v in enumerate(spec.sliding_mode.speeds_mps):
        if v > vmax:
            add(f"sliding_mode.speeds_mps[{i}]", f"must be <= limits.max_speed_mps = {_fmt(vmax)}, got {_fmt(v)}")

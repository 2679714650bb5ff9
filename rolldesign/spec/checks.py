"""Physical and cross-field checks of a schema-valid spec (the last step of loading, after
``rolldesign.spec.schema`` has validated types and ranges and before any design stage runs).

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

from rolldesign.errors import Problem, clip
from rolldesign.spec import schema as spec_mod
from rolldesign.spec.schema import (MAX_AXIS_VALUES, MAX_BANK_SIZE, MAX_BISECTION_STEPS, MAX_C_COUNT, MAX_ROLL_TIME_CONSTANT_S,
                   MAX_SIM_STEPS, MIN_SAMPLE_TIME_S, SCHEMA_VERSION, AxisRange, Spec, axis_range_is_exact, axis_values)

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

# The header is N/N.h and firmware builds put N/ on the include path (-I): a name that is the base
# name of a C standard header (C99..C23) or of the runtime's own headers would shadow it
# ("stdint" makes a stdint.h that every `#include <stdint.h>` of the build then finds).
C_HEADER_NAMES = frozenset(
    """
    assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal stdalign
    stdarg stdatomic stdbit stdbool stdckdint stddef stdint stdio stdlib stdnoreturn string tgmath
    threads time uchar wchar wctype
    rolldesign_runtime rolldesign_check
    """.split()
)

# Macros (and macro-like identifiers) of the C standard library, compared case-insensitively: the
# runtime passes the name to its macros (RD_CONFIG(P)), where a name that is itself a macro
# (NULL, errno, assert) is expanded before it is pasted into identifiers; and "null", "Eof" are
# one upper-casing away from it in the generated macros' prefix.
C_STANDARD_MACROS = {
    name.lower(): name for name in
    """
    NULL EOF BUFSIZ FILENAME_MAX FOPEN_MAX L_tmpnam TMP_MAX SEEK_SET SEEK_CUR SEEK_END stdin stdout
    stderr errno EDOM ERANGE EILSEQ assert static_assert offsetof CHAR_BIT CHAR_MAX CHAR_MIN
    SCHAR_MAX SCHAR_MIN UCHAR_MAX SHRT_MAX SHRT_MIN USHRT_MAX INT_MAX INT_MIN UINT_MAX LONG_MAX
    LONG_MIN ULONG_MAX LLONG_MAX LLONG_MIN ULLONG_MAX MB_LEN_MAX MB_CUR_MAX EXIT_SUCCESS
    EXIT_FAILURE RAND_MAX CLOCKS_PER_SEC HUGE_VAL HUGE_VALF HUGE_VALL INFINITY NAN FLT_MAX FLT_MIN
    FLT_EPSILON DBL_MAX DBL_MIN DBL_EPSILON FLT_RADIX math_errhandling MATH_ERRNO MATH_ERREXCEPT
    complex imaginary I setjmp va_arg va_start va_end va_copy SIG_DFL SIG_ERR SIG_IGN SIGABRT SIGFPE
    SIGILL SIGINT SIGSEGV SIGTERM SIZE_MAX PTRDIFF_MAX PTRDIFF_MIN WCHAR_MAX WCHAR_MIN WEOF
    alignas alignof noreturn thread_local bool true false __bool_true_false_are_defined
    """.split()
}

# The runtime's namespace: rd_real_t, rd_state, RD_CONFIG, RD_ERR_... (runtime/rolldesign_runtime.h).
# A vehicle named "rd" would make rd_real_t a second time; "rd_config" would make RD_CONFIG_...
RUNTIME_PREFIX = "rd"
# rolldesign's own namespace: the generated include guards ROLLDESIGN_VEHICLE_<NAME>_H and the
# runtime's rolldesign_runtime.h / ROLLDESIGN_RUNTIME_H (a vehicle "rolldesign_vehicle_x" would
# make macros in the guards' space).
TOOL_PREFIX = "rolldesign"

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
    _check_vehicle(spec, add)
    lengths = _check_axes(spec, add)
    bank = _check_bank(lengths, add)
    if bank is not None:
        _check_roll_stability(spec, add)
    _check_estimator(spec, bank, add)
    _check_design(spec, add)
    _check_verification(spec, bank, add)
    # The C range is the most generic rule: a value already reported (mass_kg: 5e-324 is below
    # the mass bound) gets the specific message only.
    reported = {p.path for p in out}

    def add_unreported(path: str, msg: str) -> None:
        # (uncertainty.cg_height_m.step under a reported uncertainty.cg_height_m, too)
        if not any(path == r or path.startswith(r + ".") or path.startswith(r + "[") for r in reported):
            add(path, msg)

    _check_float_range(spec, add_unreported)
    return out


# --------------------------------------------------------------------------- verification record
def _check_verification(spec: Spec, n_points: int | None, add) -> None:
    """The ``verification`` record (written by ``rolldesign harden``) must be consistent with this
    spec: a record that no longer applies is refused, not shipped as a guarantee."""
    rec = spec.verification
    if rec is None:
        return
    if spec.design is None:
        add("verification", "a verification record needs the design section it verified (there are no gains)")
        return
    # (whether the record is of this design's loop is checked where the gains exist: design.compose)
    corpus = spec_mod.corpus_sha256(spec)
    if rec.corpus_sha256 != corpus:
        add("verification.corpus_sha256", f"is {rec.corpus_sha256[:12]}..., the design set's recorded inputs hash to "
                                          f"{corpus[:12]}...; the record was edited: run rolldesign harden again")
    if rec.ltr_limit != spec.limits.ltr_limit:
        add("verification.ltr_limit", f"is {rec.ltr_limit:g}, limits.ltr_limit is {spec.limits.ltr_limit:g}; "
                                      "the record was edited: run rolldesign harden again")
    indices = [p.grid_index for p in rec.points]
    if n_points is not None and sorted(indices) != list(range(n_points)):
        add("verification.points", f"must hold each of the {n_points} grid points once (grid_index 0 .. "
                                   f"{n_points - 1}), got {sorted(indices)}; the record was edited: run rolldesign harden again")


# --------------------------------------------------------------------------- name
def name_problems(name: str) -> list[str]:
    """Why ``name`` cannot be a spec name (empty if it can): the rules of ``name`` at load time."""
    out: list[str] = []
    if not 1 <= len(name) <= spec_mod.MAX_NAME_LENGTH:
        out.append(f"must have 1 to {spec_mod.MAX_NAME_LENGTH} characters")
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
    low = name.lower()
    if low in C_HEADER_NAMES:
        add("name", f"{name!r} is the base name of a C standard or rolldesign runtime header: the generated "
                    f"{name}/{name}.h would shadow <{low}.h> for every file of a build that puts {name}/ on its "
                    f"include path; choose another name (e.g. 'v_{name}')")
        return
    if low in C_STANDARD_MACROS:
        std = C_STANDARD_MACROS[low]
        add("name", f"{name!r} is the C standard library's {std} (compared in any case): passed to the runtime's "
                    f"macros as the vehicle prefix, a macro is expanded before it names anything, and the generated "
                    f"macros would start with {name.upper()}; choose another name (e.g. 'v_{name}')")
        return
    if low == RUNTIME_PREFIX or low.startswith(RUNTIME_PREFIX + "_"):
        add("name", f"{name!r} is in the runtime's namespace (rd_real_t, rd_state, RD_CONFIG, RD_ERR_...: "
                    f"identifiers starting with 'rd_' in any case); choose another name (e.g. 'v_{name}')")
        return
    if low == TOOL_PREFIX or low.startswith(TOOL_PREFIX + "_"):
        add("name", f"{name!r} is in rolldesign's own namespace (the include guards ROLLDESIGN_VEHICLE_..._H, "
                    f"the runtime's rolldesign_runtime.h and ROLLDESIGN_RUNTIME_H: identifiers starting with "
                    f"'rolldesign_' in any case); choose another name (e.g. 'v_{name}')")
        return
    if low in _WINDOWS_DEVICES:
        add("name", f"{name!r} is a reserved device name on Windows: the artifacts {name}/{name}.h could not be "
                    "created or checked out there; choose another name")
        return
    if name.startswith("__") or re.match(r"_[A-Z]", name):
        add("name", f"{name!r} is reserved: C reserves identifiers starting with '__' or '_' and an "
                    "uppercase letter")
        return
    if name.startswith("_"):
        add("name", f"{name!r} is reserved: C reserves identifiers starting with '_' at file scope, where the "
                    "generated tables are; start with a letter")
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
    if not re.fullmatch(r"[a-z0-9_]+", name):
        # Macros are the name upper-cased, objects the name as it is: only on lower-case names is
        # that one-to-one ('Car' and 'car' would both make CAR_N_MODELS and the include guard
        # ROLLDESIGN_VEHICLE_CAR_H, and Car/ and car/ are one directory on Windows and macOS).
        add("name", f"must be lower case (a-z, 0-9 and '_'), got {name!r}: its macros are upper-cased "
                    f"({name.upper()}_N_MODELS) and its objects are not, so names that differ only in case "
                    f"would collide in one firmware build; use e.g. {low!r}")


# --------------------------------------------------------------------------- vehicle
# Smallest physically meaningful vehicle parameters: a 1:10 scale model car is about 1 kg with a
# 0.1 m wheelbase. Below them the model matrices (entries in 1/m, 1/Jxx, 1/Jzz) overflow or lose
# every digit (mass_kg: 5e-324 made single_track() divide by a subnormal).
_VEHICLE_MINIMA = {
    "mass_kg": (1.0, "kg"),
    "roll_inertia_kgm2": (1e-3, "kg m^2"),
    "yaw_inertia_kgm2": (1e-3, "kg m^2"),
    "cg_to_front_axle_m": (0.01, "m"),
    "cg_to_rear_axle_m": (0.01, "m"),
    "track_width_m": (0.01, "m"),
    "cornering_stiffness_front_n_per_rad": (1.0, "N/rad"),
    "cornering_stiffness_rear_n_per_rad": (1.0, "N/rad"),
    "gravity_mps2": (0.1, "m/s^2"),
    "steering_ratio": (0.1, ""),
}


def _check_vehicle(spec: Spec, add) -> None:
    for key, (low, unit) in _VEHICLE_MINIMA.items():
        v = getattr(spec.vehicle, key)
        if v < low:
            add(f"vehicle.{key}", f"must be at least {_fmt(low)}{' ' + unit if unit else ''} (smaller than any "
                                  f"vehicle, even a scale model; the model's matrices would overflow), got {v!r}")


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
    # Reported per roll stiffness: the heights where one k fails share the cause (k is too soft, or
    # in the wrong unit: [90] for 90 kN m/rad fails at every height), so they are one message.
    veh = spec.vehicle
    u = spec.uncertainty
    hs = axis_values(u.cg_height_m)
    ks = axis_values(u.roll_stiffness_nm_per_rad)
    k_is_list = not isinstance(u.roll_stiffness_nm_per_rad, AxisRange)
    mg = veh.mass_kg * veh.gravity_mps2

    def path(i_k: int) -> str:
        return f"uncertainty.roll_stiffness_nm_per_rad[{i_k}]" if k_is_list else "uncertainty.roll_stiffness_nm_per_rad"

    # k <= m g h is monotone in h: the heights that fail for one k are the highest ones.
    unstable = [(i_k, k, [h for h in hs if not k > mg * h]) for i_k, k in enumerate(ks)]
    unstable = [(i_k, k, bad) for i_k, k, bad in unstable if bad]
    for i_k, k, bad in unstable[:_MAX_UNSTABLE_REPORTED]:
        h0 = bad[0]
        if len(bad) == 1:
            where = f"at grid point h={h0:g} k={k:g} (every c)"
            mgh = f"{_fmt(veh.mass_kg)}*{_fmt(veh.gravity_mps2)}*{_fmt(h0)} = {mg * h0:g}"
            at = "at this point"
        else:
            where = f"at grid point h={h0:g} k={k:g} (every c) and {_more_heights(bad[1:], len(bad) == len(hs))}"
            mgh = f"{_fmt(veh.mass_kg)}*{_fmt(veh.gravity_mps2)}*h = {mg * h0:g} .. {mg * bad[-1]:g}"
            at = f"at these {len(bad)} CG heights"
        add(path(i_k), f"{where}: k={_fmt(k)} <= m g h = {mgh} N m/rad: the model is statically roll-unstable "
                       f"{at}; raise the roll stiffness or lower the CG height{_stiffness_unit_hint(k, mg, hs)}")
    if len(unstable) > _MAX_UNSTABLE_REPORTED:
        rest = unstable[_MAX_UNSTABLE_REPORTED:]
        add("uncertainty", f"... and {len(rest)} more roll stiffnesses statically roll-unstable at some CG height "
                           f"({sum(len(b) for _, _, b in rest)} more (h, k) pairs, k <= m g h)")
    # A barely stable point (k just above m g h) returns upright with the time constant
    # c / (k - m g h) of the slow root of Jxeq s^2 + c s + (k - m g h) (overdamped): 5e7 s for a
    # margin of 1e-4 N m/rad. No car does that, and the certified L1 norm integrates the impulse
    # response over many such time constants (memory and time grow as 1 / margin). The worst c
    # of the grid is the binding one. Per roll stiffness, as above.
    cmax = max(axis_values(u.roll_damping_nms_per_rad))
    need = cmax / MAX_ROLL_TIME_CONSTANT_S
    slow = []
    for i_k, k in enumerate(ks):
        bad = [h for h in hs if 0 < k - mg * h and cmax > MAX_ROLL_TIME_CONSTANT_S * (k - mg * h)]
        if bad:
            slow.append((i_k, k, bad))
    for i_k, k, bad in slow[:_MAX_UNSTABLE_REPORTED]:
        h0, h1 = bad[0], bad[-1]
        m0, m1 = k - mg * h0, k - mg * h1  # the margin shrinks as h grows
        tail = (f"need a margin of at least c / {_fmt(MAX_ROLL_TIME_CONSTANT_S)} s = {need:.4g} N m/rad "
                f"(k >= {mg * h1 + need:.10g}): raise the roll stiffness, lower the CG height or the roll damping")
        if len(bad) == 1:
            add(path(i_k), f"at grid point h={_fmt(h0)} k={_fmt(k)} c={_fmt(cmax)}: k - m g h = {m0:.3g} N m/rad "
                           f"(m g h = {mg * h0:.10g}): the roll mode's time constant would be c / (k - m g h) = "
                           f"{cmax / m0:.3g} s, more than {_fmt(MAX_ROLL_TIME_CONSTANT_S)} s; {tail}")
        else:
            add(path(i_k), f"at grid point h={_fmt(h0)} k={_fmt(k)} c={_fmt(cmax)} and "
                           f"{_more_heights(bad[1:], len(bad) == len(hs))}: k - m g h = {m0:.3g} .. {m1:.3g} N m/rad "
                           f"(m g h = {mg * h0:.10g} .. {mg * h1:.10g}): the roll mode's time constant would be "
                           f"c / (k - m g h) = {cmax / m0:.3g} .. {cmax / m1:.3g} s, more than "
                           f"{_fmt(MAX_ROLL_TIME_CONSTANT_S)} s; {tail}")
    if len(slow) > _MAX_UNSTABLE_REPORTED:
        rest = slow[_MAX_UNSTABLE_REPORTED:]
        add("uncertainty", f"... and {len(rest)} more roll stiffnesses barely stable at some CG height "
                           f"({sum(len(b) for _, _, b in rest)} more (h, k) pairs, c / (k - m g h) > "
                           f"{_fmt(MAX_ROLL_TIME_CONSTANT_S)} s)")


def _more_heights(more: list[float], every: bool) -> str:
    """The other failing CG heights of one roll stiffness (the higher ones), for a collapsed
    message: ``at h=0.8, 0.85``, ``at the 5 higher CG heights up to h=0.85``, ``every other CG
    height of the grid (7, up to h=0.85)``."""
    if len(more) <= 3:
        listed = "h=" + ", ".join(f"{h:g}" for h in more)
        return f"every other CG height of the grid ({listed})" if every else f"at {listed}"
    if every:
        return f"every other CG height of the grid ({len(more)}, up to h={more[-1]:g})"
    return f"at the {len(more)} higher CG heights up to h={more[-1]:g}"


def _stiffness_unit_hint(k: float, mg: float, hs: tuple[float, ...]) -> str:
    """A unit hint for a roll stiffness far below m g h (at the lowest CG height by a factor 5):
    the value read in kN m/rad (x 1000) or N m/deg (x 180/pi) that would be a plausible stiffness
    (``_roll_stiffness_plausible``), or ``""``."""
    if not k < 0.2 * mg * hs[0]:
        return ""  # just too soft: no unit explains it
    hints = [f"if k is in {unit}, write {_round_hint(k * f)}" for f, unit in ((1000.0, "kN m/rad"),
                                                                             (180.0 / math.pi, "N m/deg"))
             if _roll_stiffness_plausible(k * f, mg, hs)]
    return "".join(f"; {h}" for h in hints)


def _round_hint(v: float) -> str:
    """A suggested value, rounded as a person would write it (4 significant digits)."""
    return _fmt(float(f"{v:.4g}"))


# --------------------------------------------------------------------------- plausibility (warnings)
# Valid but unlikely values, most often a unit mistake (tonnes for kg, kN for N). They are warned
# about, never refused: a spec may describe a vehicle nobody has built. Each range is stated
# relative to the vehicle's own size, so that a 1:10 scale model (1.3 kg, 0.15 m track) passes as
# a full-size car does. The bundled specs and the init template sit well inside every range
# (docs/spec.md#plausibility-warnings gives their values).
#
# Mass per footprint area, m / (T (lv + lh)), kg/m^2: road vehicles about 150 .. 2000 (the bundled cars
# 347 and 376, a loaded truck about 1600), a 1:10 scale model about 35 (mass ~ L^3, area ~ L^2).
PLAUSIBLE_MASS_PER_FOOTPRINT_KG_M2 = (10.0, 5000.0)
# Roll radius of gyration about the CG, sqrt(Jxx / m), over the track width T: the bundled specs
# 0.37 and 0.35 (r = 0.55 m for the MMST car; a uniform box as wide as the track and half as high
# would give 0.32).
PLAUSIBLE_ROLL_GYRATION_PER_TRACK = (0.1, 1.0)
# Yaw radius of gyration sqrt(Jzz / m) over sqrt(lv lh) (its square is the yaw "dynamic index",
# near 1 for cars): the bundled specs 0.77 and 0.84 (r = 0.96 m for the MMST car).
PLAUSIBLE_YAW_GYRATION_PER_AXLES = (0.5, 2.0)
# Roll stiffness over the largest m g h of the grid (the static roll gradient is m g h / (k - m g h)
# rad per g): the bundled specs 3.3 .. 7.5 (8.8 .. 25 deg/g); a road car's 4 .. 7 deg/g is 9 .. 15,
# a race car's 0.5 deg/g about 100.
# Above it k is warned of as too stiff (N mm/rad?); below 1, k <= m g h is an error.
PLAUSIBLE_ROLL_STIFFNESS_PER_MGH_MAX = 300.0
# Roll damping ratio c / (2 sqrt((k - m g h) Jxeq)) over the grid: the bundled specs 0.4 .. 0.6.
# c = 0 (undamped, on purpose) is not warned of.
PLAUSIBLE_ROLL_DAMPING_RATIO = (0.01, 10.0)
# Axle cornering stiffness over the axle's static load (m g lh / L front, m g lv / L rear), 1/rad:
# tyres 5 .. 30 per rad (the bundled specs 9.0 .. 30.2).
PLAUSIBLE_CORNERING_PER_AXLE_LOAD = (1.0, 100.0)
# limits.max_speed_mps above this (252 km/h) is warned of: most likely km/h.
PLAUSIBLE_MAX_SPEED_MPS = 70.0


def kmh(v_mps: float) -> str:
    """A speed in km/h as printed beside m/s: ``34.4`` -> ``123.8``."""
    return f"{v_mps * 3.6:.4g}"


def speed_hint(v_mps: float, v_max_mps: float, *, v_min_mps: float = spec_mod.MIN_SPEED_MPS) -> str:
    """``"; if it is in km/h, write 34.4"`` when ``v_mps`` read as km/h (rounded to 3 significant
    digits, as a person would write it) lies in ``(v_min_mps, v_max_mps]``, else ``""``. A design
    speed a little above the envelope (40 against 34.4) is just above it: its callers pass
    ``v_min_mps = v_max_mps / 2``, so the hint needs a value about 2 .. 3.6 x too large."""
    meant = float(f"{v_mps / 3.6:.3g}")
    if max(v_min_mps, spec_mod.MIN_SPEED_MPS) < meant <= v_max_mps:
        return f"; if it is in km/h, write {_fmt(meant)}"
    return ""


def _roll_stiffness_plausible(k: float, mg: float, hs: tuple[float, ...]) -> bool:
    ratio = k / (mg * hs[-1])
    return 1.2 <= ratio <= PLAUSIBLE_ROLL_STIFFNESS_PER_MGH_MAX


def plausibility_warnings(spec: Spec, lines: Mapping[str, int]) -> list[Problem]:
    """Valid values that are unlikely for the vehicle they describe, each with a unit hint: the
    mass against the footprint, the inertias through their radii of gyration, the roll stiffness
    against m g h, the roll damping ratio, the cornering stiffnesses against the axle loads, the
    highest speed (km/h?). Run after ``physical_checks`` found nothing.

    Parameters
    ----------
    spec : Spec
        A spec without problems.
    lines : Mapping[str, int]
        Key path -> 1-based line.

    Returns
    -------
    list[Problem]
        Warnings (``Problem.file`` None); empty for the bundled specs. When the mass is
        implausible, the checks judged against it are skipped: they would repeat its mistake.
    """
    out: list[Problem] = []

    def add(path: str, message: str) -> None:
        out.append(Problem(message, path=path, line=line_of(lines, path)))

    veh = spec.vehicle
    m = veh.mass_kg
    lv, lh, t = veh.cg_to_front_axle_m, veh.cg_to_rear_axle_m, veh.track_width_m
    wheelbase = lv + lh
    rho = m / (t * wheelbase)
    lo, hi = PLAUSIBLE_MASS_PER_FOOTPRINT_KG_M2
    size = f"{_fmt(t)} m track and {wheelbase:g} m wheelbase"
    if not lo <= rho <= hi:
        light = rho < lo
        hint = (f"; if this is tonnes, write {_round_hint(m * 1000.0)}" if light and lo <= rho * 1000.0 <= hi
                else "")
        add("vehicle.mass_kg", f"a vehicle of {_fmt(m)} kg? With a {size} that is {rho:.3g} kg per m^2 of "
                               f"footprint m / (T (lv + lh)), {'below' if light else 'above'} the plausible "
                               f"{_fmt(lo)} .. {_fmt(hi)} (road vehicles about 150 .. 2000, a 1:10 scale model "
                               f"about 35){hint}. The inertia and stiffness checks, judged against the mass, are "
                               "skipped")
    else:
        _plausible_inertias(spec, add)
        _plausible_roll(spec, add)
        _plausible_cornering(spec, add)
    vmax = spec.limits.max_speed_mps
    if vmax > PLAUSIBLE_MAX_SPEED_MPS:
        meant = float(f"{vmax / 3.6:.3g}")
        add("limits.max_speed_mps", f"{_fmt(vmax)} m/s is {kmh(vmax)} km/h, above the plausible "
                                    f"{_fmt(PLAUSIBLE_MAX_SPEED_MPS)} m/s ({kmh(PLAUSIBLE_MAX_SPEED_MPS)} km/h) "
                                    f"for a rollover design; if it is in km/h, write {_fmt(meant)}")
    return out


def _plausible_inertias(spec: Spec, add) -> None:
    veh = spec.vehicle
    m = veh.mass_kg
    checks = (
        ("roll_inertia_kgm2", "roll", veh.track_width_m, "the track width T", PLAUSIBLE_ROLL_GYRATION_PER_TRACK,
         "the bundled cars 0.35, 0.37"),
        ("yaw_inertia_kgm2", "yaw", math.sqrt(veh.cg_to_front_axle_m * veh.cg_to_rear_axle_m), "sqrt(lv lh)",
         PLAUSIBLE_YAW_GYRATION_PER_AXLES, "the bundled cars 0.77, 0.84"),
    )
    for key, what, length, length_name, (lo, hi), typical in checks:
        j = getattr(veh, key)
        r = math.sqrt(j / m)
        ratio = r / length
        if lo <= ratio <= hi:
            continue
        # A unit slip scales J by 1000 (t m^2, or g m^2), so r by 31.6: the hint is the value in range.
        hint = ""
        for f, unit in ((1000.0, "t m^2"), (0.001, "g m^2")):
            if lo <= ratio * math.sqrt(f) <= hi:
                hint = f"; if this is {unit}, write {_round_hint(j * f)}"
        add(f"vehicle.{key}", f"{_fmt(j)} kg m^2 gives a {what} radius of gyration sqrt(J / m) = {r:.3g} m, "
                              f"{ratio:.3g} x {length_name} ({length:.3g} m), outside the plausible {_fmt(lo)} .. "
                              f"{_fmt(hi)} ({typical}){hint}")


def _plausible_roll(spec: Spec, add) -> None:
    veh = spec.vehicle
    u = spec.uncertainty
    mg = veh.mass_kg * veh.gravity_mps2
    hs, ks, cs = (axis_values(u.cg_height_m), axis_values(u.roll_stiffness_nm_per_rad),
                  axis_values(u.roll_damping_nms_per_rad))
    k_is_list = not isinstance(u.roll_stiffness_nm_per_rad, AxisRange)
    # The stiffest k against the highest m g h: too stiff everywhere on the grid is one warning.
    top = PLAUSIBLE_ROLL_STIFFNESS_PER_MGH_MAX
    stiff = [(i, k) for i, k in enumerate(ks) if k / (mg * hs[-1]) > top]
    if stiff:
        i, k = stiff[0]
        path = f"uncertainty.roll_stiffness_nm_per_rad[{i}]" if k_is_list else "uncertainty.roll_stiffness_nm_per_rad"
        also = f" (and {len(stiff) - 1} more value(s) of the axis)" if len(stiff) > 1 else ""
        hint = (f"; if this is N mm/rad, write {_round_hint(k / 1000.0)}"
                if _roll_stiffness_plausible(k / 1000.0, mg, hs) else "")
        add(path, f"k={_fmt(k)}{also} is {k / (mg * hs[-1]):.4g} x m g h at the highest CG height (m g h = "
                  f"{mg * hs[-1]:g} N m/rad): a roll gradient of {math.degrees(mg * hs[-1] / (k - mg * hs[-1])):.2g} "
                  f"deg/g, stiffer than the plausible {_fmt(top)} x (a road car's 4 .. 7 deg/g: 9 .. 15 x){hint}")
    # The damping ratio of the roll mode, c / (2 sqrt((k - m g h) Jxeq)), Jxeq = Jxx + m h^2 (eq. (2)).
    def zeta(h: float, k: float, c: float) -> float:
        crit = 2.0 * math.sqrt((k - mg * h) * (veh.roll_inertia_kgm2 + veh.mass_kg * h * h))
        return c / crit if crit > 0 else math.inf  # (k > m g h holds; crit underflows only for absurd values)

    lo, hi = PLAUSIBLE_ROLL_DAMPING_RATIO
    c_is_list = not isinstance(u.roll_damping_nms_per_rad, AxisRange)
    cmax, cmin = max(cs), min(c for c in cs if c > 0) if any(c > 0 for c in cs) else 0.0
    if cmax > 0:
        # The largest ratio the largest c reaches on the grid (softest margin, lightest inertia)...
        z_top = max(zeta(h, k, cmax) for h in hs for k in ks)
        # ...and the smallest the smallest non-zero c reaches.
        z_low = min(zeta(h, k, cmin) for h in hs for k in ks)
        if z_top < lo:
            i = cs.index(cmax)
            path = f"uncertainty.roll_damping_nms_per_rad[{i}]" if c_is_list else "uncertainty.roll_damping_nms_per_rad"
            hint = f"; if this is kN m s/rad, write {_round_hint(cmax * 1000.0)}" if lo <= z_top * 1000.0 <= hi else ""
            add(path, f"c={_fmt(cmax)} gives a roll damping ratio c / (2 sqrt((k - m g h) Jxeq)) of at most "
                      f"{z_top:.2g} on the grid, below the plausible {_fmt(lo)} .. {_fmt(hi)} (cars 0.2 .. 0.8){hint}")
        elif z_low > hi:
            i = cs.index(cmin)
            path = f"uncertainty.roll_damping_nms_per_rad[{i}]" if c_is_list else "uncertainty.roll_damping_nms_per_rad"
            add(path, f"c={_fmt(cmin)} gives a roll damping ratio c / (2 sqrt((k - m g h) Jxeq)) of at least "
                      f"{z_low:.3g} on the grid, above the plausible {_fmt(lo)} .. {_fmt(hi)} (cars 0.2 .. 0.8)")


def _plausible_cornering(spec: Spec, add) -> None:
    veh = spec.vehicle
    mg = veh.mass_kg * veh.gravity_mps2
    wheelbase = veh.cg_to_front_axle_m + veh.cg_to_rear_axle_m
    lo, hi = PLAUSIBLE_CORNERING_PER_AXLE_LOAD
    for key, axle, load in (("cornering_stiffness_front_n_per_rad", "front", mg * veh.cg_to_rear_axle_m / wheelbase),
                            ("cornering_stiffness_rear_n_per_rad", "rear", mg * veh.cg_to_front_axle_m / wheelbase)):
        cs = getattr(veh, key)
        ratio = cs / load
        if lo <= ratio <= hi:
            continue
        hint = f"; if this is kN/rad, write {_round_hint(cs * 1000.0)}" if lo <= ratio * 1000.0 <= hi else ""
        add(f"vehicle.{key}", f"{_fmt(cs)} N/rad is {ratio:.3g} per rad of the {axle} axle's static load "
                              f"m g l / L = {load:.0f} N, outside the plausible {_fmt(lo)} .. {_fmt(hi)} "
                              f"(tyres 5 .. 30; this is the whole axle's stiffness){hint}")


# --------------------------------------------------------------------------- estimator
def _check_estimator(spec: Spec, bank: int | None, add) -> None:
    est = spec.estimator
    ts = est.sample_time_s
    if ts < MIN_SAMPLE_TIME_S:
        add("estimator.sample_time_s", f"must be at least {MIN_SAMPLE_TIME_S:g} s (a 1 MHz estimator; below it "
                                       f"the bank's input matrix Bd ~ Ts^2 vanishes in the tables), got {ts!r}")
    else:
        counts = [("estimator.min_dwell_time_s", est.min_dwell_time_s, "MMST_MIN_DWELL_SAMPLES")]
        act = spec.controller.activation
        if act.law == "roll_ltr":
            counts.append(("controller.activation.min_on_time_s", act.min_on_time_s, "MIN_ON_SAMPLES"))
        for path, t, macro in counts:
            n = t / ts
            if n > MAX_C_COUNT:
                add(path, f"is {n:.3g} samples of estimator.sample_time_s = {ts:g} s, more than {MAX_C_COUNT} "
                          f"(the header's {spec.name.upper()}_{macro} must fit a 32-bit int; the runtime holds it "
                          f"in an unsigned int), got {t!r}")
    init = spec.estimator.initial_model
    base = "estimator.initial_model"
    if init.policy == "index":
        if init.index is None:
            add(f"{base}.index", "required key missing: policy 'index' needs the index of the initial grid point")
        elif bank is not None and init.index >= bank:
            add(f"{base}.index", f"must be < the bank size {bank} (indices 0..{bank - 1}), got {clip(str(init.index))}")
    elif init.index is not None:
        add(f"{base}.index", f"only allowed with policy 'index' (policy is {init.policy!r}); remove it or "
                             "set policy: index")
    _check_plausible(spec, bank, add)


def _check_plausible(spec: Spec, bank: int | None, add) -> None:
    """The plausibility gate must let through every sample the design acts on: a bound below it
    would reject exactly the samples the controller exists for (with a zero brake force)."""
    pl = spec.estimator.plausible
    base = "estimator.plausible"
    ctl = spec.controller
    if ctl.activation.law == "accel_threshold" and not pl.max_abs_ay_mps2 > ctl.activation_threshold_mps2:
        add(f"{base}.max_abs_ay_mps2",
            f"must be > controller.activation_threshold_mps2 = {_fmt(ctl.activation_threshold_mps2)} (the law acts "
            f"only above the threshold, and the gate rejects every sample above this bound), got "
            f"{_fmt(pl.max_abs_ay_mps2)}")
    if bank is None or pl.max_abs_roll_rad is None:
        return  # (the grid is reported already; unset, the bound is derived above the angle)
    k_min = min(axis_values(spec.uncertainty.roll_stiffness_nm_per_rad))
    phi_lim = spec_mod.roll_at_ltr_limit_rad(spec)
    if not pl.max_abs_roll_rad > phi_lim:
        add(f"{base}.max_abs_roll_rad",
            f"must be > {phi_lim:.6g} rad, the roll angle at which eq. (6) reaches limits.ltr_limit = "
            f"{_fmt(spec.limits.ltr_limit)} at rest on the softest grid point (ltr_limit m g T / (2 k_min), "
            f"k_min = {_fmt(k_min)} N m/rad): below it the gate rejects the samples the design brakes on; got "
            f"{_fmt(pl.max_abs_roll_rad)} (or remove the key: the bound is then derived)")


# --------------------------------------------------------------------------- C float range
_FLT_MAX = 3.4028234663852886e38  # the largest finite IEEE single
_FLT_MIN = 1.1754943508222875e-38  # the smallest normal IEEE single
_DBL_MIN = 2.2250738585072014e-308  # the smallest normal IEEE double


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
    spec's numbers (and what is computed from them) as float literals, and 1e39 has none; and
    every non-zero number must be a normal number of the C scalar (1e-50 has no float literal
    but 0)."""

    def walk(v, segs: tuple) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, segs + (k,))
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                walk(x, segs + (i,))
        elif isinstance(v, float) and is_float and abs(v) > _FLT_MAX:
            add(_spec_path(segs), f"must be at most {_FLT_MAX:.8g} in magnitude (the largest C float; "
                                  f"output.c_scalar is 'float'), got {v!r}; or set output.c_scalar: double")
        elif isinstance(v, float) and v != 0 and abs(v) < tiny:
            # The mirror of FLT_MAX: 1e-50 would be written as 0.0f (or a subnormal, which
            # firmware built with flush-to-zero reads as 0) while the JSON keeps 1e-50.
            add(_spec_path(segs), f"is non-zero but below {tiny:.8g} in magnitude, the smallest normal C "
                                  f"{spec.output.c_scalar} (output.c_scalar is {spec.output.c_scalar!r}): the header "
                                  f"would hold 0 or a subnormal while the JSON keeps the value; got {v!r}")

    is_float = spec.output.c_scalar == "float"
    tiny = _FLT_MIN if is_float else _DBL_MIN
    walk(spec.model_dump(mode="python", by_alias=True), ())


# --------------------------------------------------------------------------- design
def _above_max_speed(v: float, vmax: float) -> str:
    """A design speed above the envelope, with km/h beside m/s (and the km/h reading if it fits)."""
    return (f"must be <= limits.max_speed_mps = {_fmt(vmax)} m/s ({kmh(vmax)} km/h), got {_fmt(v)} m/s "
            f"({kmh(v)} km/h){speed_hint(v, vmax, v_min_mps=vmax / 2.0)}")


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
                add(f"design.speeds_mps[{i}]", _above_max_speed(v, vmax))
            elif not v > spec_mod.MIN_SPEED_MPS:
                add(f"design.speeds_mps[{i}]", f"must exceed {_fmt(spec_mod.MIN_SPEED_MPS)} m/s (the single-track "
                                               f"model (3) is singular at standstill), got {_fmt(v)}")
    for i, v in enumerate(spec.sliding_mode.speeds_mps):
        if v > vmax:
            add(f"sliding_mode.speeds_mps[{i}]", _above_max_speed(v, vmax))
        elif not v > spec_mod.MIN_SPEED_MPS:
            add(f"sliding_mode.speeds_mps[{i}]", f"must exceed {_fmt(spec_mod.MIN_SPEED_MPS)} m/s (the single-track "
                                                 f"model (3) is singular at standstill), got {_fmt(v)}")
    if design is not None:
        steps = design.duration_s / design.time_step_s
        if steps > MAX_SIM_STEPS:
            add("design.time_step_s", f"design.duration_s / design.time_step_s = {_fmt(design.duration_s)} / "
                                      f"{design.time_step_s!r} = {steps:.3g} RK4 steps per simulated run, more than "
                                      f"the cap of {MAX_SIM_STEPS}; need time_step_s >= duration_s / {MAX_SIM_STEPS} "
                                      f"= {design.duration_s / MAX_SIM_STEPS:g} s, or a shorter duration_s")
        b = design.bisection
        floor = b.gain_max / 2.0**MAX_BISECTION_STEPS
        if b.tolerance < floor:
            add("design.bisection.tolerance", f"must be at least gain_max / 2^{MAX_BISECTION_STEPS} = "
                                              f"{_fmt(b.gain_max)} / 2^{MAX_BISECTION_STEPS} = {floor:.6g} N/(m/s^2) "
                                              f"(at most {MAX_BISECTION_STEPS} halvings of the bracket [0, gain_max]; "
                                              f"finer steps move the gain by less than 1e-12 of gain_max, below the "
                                              f"precision of the simulated peak), got {b.tolerance!r}")

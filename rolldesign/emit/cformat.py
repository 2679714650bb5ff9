"""C text helpers for the emitters: one naming helper decides every C identifier, and float
literals are written so that they read back exactly in the declared type.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np


# A vehicle name as the spec checks accept it (rolldesign.spec.checks): lower case, a letter first,
# single underscores, none at the end. On these the upper-casing of the macros is injective.
_NAME_RE = re.compile(r"[a-z][a-z0-9]*(?:_[a-z0-9]+)*")


@dataclass(frozen=True)
class Naming:
    """Every generated C identifier (and every A2L name) of a vehicle, decided here.

    macro("N_MODELS") -> ``MMST_TABLE2_N_MODELS``; obj("bank_ad") -> ``mmst_table2_bank_ad``;
    typ("real") -> ``mmst_table2_real_t``; guard -> ``ROLLDESIGN_VEHICLE_MMST_TABLE2_H``.

    Why two vehicles of one build cannot share a name (docs/header.md, "Names"):

    - The prefix is the spec ``name``, which the spec checks hold to lower case (``Car`` is
      refused: it and ``car`` would make the same ``CAR_...`` macros and include guard). On
      lower-case names ``upper()`` is injective, so two vehicles have two prefixes in each case.
    - ``A_s == B_t`` for vehicles ``A != B`` and suffixes ``s``, ``t`` needs ``B = A_u`` and
      ``s = u_t``: a suffix that ends in ``_`` + another suffix (a table ``sm_switching_gain``
      would be, for vehicle ``x``, vehicle ``x_sm_switching``'s ``gain``; it is
      ``sm_switching_gain_table``). The emitters use no such pair (``underscore_tail_clashes``;
      tests/test_c_names.py checks the header and A2L of every section), so no identifier of
      one vehicle is an identifier of another.
    - Macros are upper case and objects lower case: they never meet.
    - The guard lives in rolldesign's own namespace, which no vehicle may enter (names
      ``rolldesign``/``rolldesign_*`` and the runtime's ``rd``/``rd_*`` are refused), and has a
      fixed frame around the injective ``PREFIX``: it cannot be ``ADC_H`` of a firmware's adc.h
      nor another vehicle's guard, nor the runtime's ``ROLLDESIGN_RUNTIME_H``.
    """

    prefix: str

    def __post_init__(self) -> None:
        # The spec checks refuse such names with file, line and key; this guards the emitter.
        if not _NAME_RE.fullmatch(self.prefix):
            raise ValueError(f"vehicle name {self.prefix!r} is not a lower-case C identifier with single '_'")

    def macro(self, name: str) -> str:
        return f"{self.prefix.upper()}_{name.upper()}"

    def obj(self, name: str) -> str:
        return f"{self.prefix}_{name.lower()}"

    def typ(self, name: str) -> str:
        return f"{self.prefix}_{name.lower()}_t"

    @property
    def guard(self) -> str:
        return f"ROLLDESIGN_VEHICLE_{self.prefix.upper()}_H"


def underscore_tail_clashes(suffixes) -> list[tuple[str, str]]:
    """Pairs ``(s, t)`` of suffixes where ``s`` ends in ``"_" + t``: the only way two vehicles'
    identifiers can coincide (``Naming``). Empty for the emitters' vocabulary."""
    names = set(suffixes)
    return sorted((s, t) for s in names for t in names if s != t and s.endswith("_" + t))


def c_float(x: float, scalar: str) -> str:
    """A C literal exact for ``scalar`` ('float' or 'double').

    float: the value rounded to float32, printed as the shortest decimal that reads back as the
    same float32, with an ``f`` suffix; double: Python's shortest round-trip repr.
    Never a fixed-point format (which would print 1e-25 as zero). Non-finite values are a bug
    upstream: raise.
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"non-finite value {x!r} cannot be emitted")
    if scalar == "float":
        f32 = np.float32(x)
        if not math.isfinite(float(f32)):
            raise ValueError(f"value {x!r} overflows float")
        if x != 0 and abs(float(f32)) < _FLT_MIN:
            # 1e-50 would read back as 0.0f (or a subnormal, 0 under flush-to-zero) while the JSON
            # keeps 1e-50: the spec's numbers are checked at load time, this guards computed ones.
            raise ValueError(f"value {x!r} underflows float (rounds to {float(f32)!r})")
        # Shortest decimal that reads back as the same float32 (Dragon4 'unique'): exact for
        # the declared type and readable (0.001f, not 0.00100000005f).
        if f32 == 0 or 1e-4 <= abs(float(f32)) < 1e7:
            text = np.format_float_positional(f32, unique=True, trim="0")
        else:
            text = np.format_float_scientific(f32, unique=True, trim="-", exp_digits=2)
        suffix = "f"
    elif scalar == "double":
        text = repr(x)
        suffix = ""
    else:  # pragma: no cover - validated by the schema
        raise ValueError(scalar)
    if "e" not in text and "." not in text and "inf" not in text and "nan" not in text:
        text += ".0"
    return text + suffix


# The smallest normal float32; the largest count an integer macro may hold (it must fit the
# runtime's unsigned int on a 32-bit target, and an int).
_FLT_MIN = 1.1754943508222875e-38
C_COUNT_MAX = 2**31 - 1


def c_int(n: int) -> str:
    return str(int(n))


def c_count(n: int) -> str:
    """A count or index macro value: unsigned (``8u``), as the runtime stores counts and as a
    consumer compares them with its unsigned indices (MISRA C:2012 10.4); at most 2^31 - 1, so it
    also fits an ``int`` of a 32-bit target. The spec is checked at load time; this guards the
    emitter."""
    n = int(n)
    if not 0 <= n <= C_COUNT_MAX:
        raise ValueError(f"integer {n} does not fit a 32-bit int (0..{C_COUNT_MAX})")
    return f"{n}u"


def c_string(s: str) -> str:
    """A C string literal for plain ASCII metadata (file names, hashes, versions)."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= ord(ch) < 127:
            out.append(ch)
        else:
            out.append(f"\\{ord(ch) & 0xFF:03o}" if ord(ch) < 256 else "?")
    return '"' + "".join(out) + '"'


def c_comment_text(s: str) -> str:
    """Text safe inside a /* */ comment, ASCII only (descriptions are user text)."""
    s = s.replace("*/", "* /").replace("/*", "/ *")
    return "".join(ch if 32 <= ord(ch) < 127 else "?" for ch in s)


def c_array(values, scalar: str, *, per_line: int = 4, indent: str = "    ") -> str:
    """An initializer body for a 1-D sequence of floats, wrapped ``per_line`` per line."""
    lits = [c_float(v, scalar) for v in np.asarray(values, dtype=np.float64).ravel()]
    lines = []
    for i in range(0, len(lits), per_line):
        lines.append(indent + ", ".join(lits[i : i + per_line]))
    return ",\n".join(lines)

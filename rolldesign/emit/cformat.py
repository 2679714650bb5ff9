"""C text helpers for the emitters: one naming helper decides every C identifier, and float
literals are written so that they read back exactly in the declared type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Naming:
    """Every generated C identifier carries the vehicle's prefix (the spec ``name``).

    macro("N_MODELS") -> ``MMST_TABLE2_N_MODELS``; obj("bank_ad") -> ``mmst_table2_bank_ad``;
    typ("real") -> ``mmst_table2_real_t``.
    """

    prefix: str

    def macro(self, name: str) -> str:
        return f"{self.prefix.upper()}_{name.upper()}"

    def obj(self, name: str) -> str:
        return f"{self.prefix.lower()}_{name.lower()}"

    def typ(self, name: str) -> str:
        return f"{self.prefix.lower()}_{name.lower()}_t"

    @property
    def guard(self) -> str:
        return f"{self.prefix.upper()}_H"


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
    """A non-negative integer macro value that fits a 32-bit int (the runtime casts counts to
    ``unsigned int``). The spec is checked at load time; this guards the emitter."""
    n = int(n)
    if not 0 <= n <= C_COUNT_MAX:
        raise ValueError(f"integer {n} does not fit a 32-bit int (0..{C_COUNT_MAX})")
    return str(n)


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

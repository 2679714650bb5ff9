"""Golden-file comparison by meaning (``rolldesign check`` and ``synth``, after the emitters; pure):
two versions of an artifact are the same when their structure is identical and every number is
within its noise allowance (``rolldesign.emit.noise``).

Structure is everything but numbers: keys, strings, integers, booleans, list lengths, C text,
symbols, comments. A JSON float is compared with the allowance of its path; a C literal with the
allowance of the symbol it belongs to (``#define NAME value`` or ``static const T NAME[..] = {..}``)
plus one ulp of its declared type (a noisy value near a rounding boundary rounds either way).
Numbers inside comments and JSON strings are printed rounded: they may differ by one unit of
their last printed digit. Scales: an allowance is relative to the largest magnitude of the array
holding the number (the innermost JSON list of numbers, the innermost C brace group).
An A2L number (a limit) is compared with the allowance of the object holding it (``/begin
CHARACTERISTIC name``, ``/begin AXIS_PTS name``, and the ``AXIS_DESCR`` inside one); keywords,
names, strings and integers (dimensions, addresses) are structure.

The C source ``N.c`` (``output.c_layout: split``) is compared as the header is. The tables'
CRC-32 (``P_TABLE_CRC32`` ..., in ``N.h`` and in ``N.c``'s guard) is derived from the table
bytes, so noise in a table moves it: it is not compared with the fresh build's, but checked
against the tables of the file on disk (``rolldesign.emit.tablecrc``; a header-only ``N.h`` and
``N.c`` hold both). A split ``N.h`` has no tables: its CRC is checked against ``N.c`` by the C
compiler (``N.c``'s ``#error`` guard) and by ``unit_within_noise``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

from rolldesign.emit.noise import Allowance, NoiseModel
from rolldesign.emit.tablecrc import c_hex32, group_crcs

# A number token of C or JSON text: not glued to an identifier or another number (so the digits
# of MMST_TABLE2_H or of a hex hash are not numbers), with an optional C float suffix.
NUM_RE = re.compile(r"(?<![\w.])[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?[fF]?(?![\w.])")
_COMMENT_RE = re.compile(r"/\*.*?\*/", re.DOTALL)
_DEFINE_RE = re.compile(r"#define\s+(\w+)")
_TABLE_RE = re.compile(r"\bconst\s+[\w\s]+?\b(\w+)\s*\[")
# A CRC-32 macro's value (hex, not a number of NUM_RE) where N.h defines it or N.c's guard tests it.
_CRC_RE = re.compile(r"^#(?:define|if)\s+(\w+_CRC32)\s+(?:!=\s+)?(0x[0-9a-fA-F]{8}u)\b", re.M)
# A table definition (not an extern declaration), its C type, name and initializer.
_TABLE_DEF_RE = re.compile(r"(?<!extern )\bconst\s+([\w ]+?)\s+(\w+)\s*(?:\[\w+\])+[^=;{}]*=\s*\{(.*?)\};", re.S)


@dataclass(frozen=True)
class Moved:
    """A number that moved beyond its allowance."""

    where: str  # JSON path (with indices) or "line N: symbol"
    old: str  # on disk
    new: str  # from the spec
    delta: float
    allowed: float
    kind: str  # the allowance class, or "rtol" / "printed"

    def text(self) -> str:
        ratio = "inf" if self.allowed == 0 else f"{self.delta / self.allowed:.3g}"
        return (f"{self.where}: {self.old} -> {self.new}, moved {self.delta:.3g} = {ratio} x its allowance "
                f"{self.allowed:.3g} ({self.kind})")


@dataclass(frozen=True)
class Comparison:
    """``structure``: the first structural difference (None if the structure is the same);
    ``moved``: numbers beyond their allowance; ``within``: numbers that differ within it."""

    structure: str | None
    moved: tuple[Moved, ...]
    within: int

    @property
    def same(self) -> bool:
        return self.structure is None and not self.moved


class _Acc:
    def __init__(self):
        self.structure: str | None = None
        self.moved: list[Moved] = []
        self.within = 0

    def struct(self, what: str) -> None:
        if self.structure is None:
            self.structure = what

    def number(self, where: str, old: str, new: str, a: float, b: float, allowed: float, kind: str) -> None:
        delta = abs(a - b)
        if delta <= allowed:
            self.within += 1
        else:
            self.moved.append(Moved(where, old, new, delta, allowed, kind))

    def result(self) -> Comparison:
        return Comparison(self.structure, tuple(self.moved), self.within)


def _limit(allowance: Allowance | None, rtol: float | None, x: float, y: float, scale: float) -> tuple[float, str]:
    """(allowed |x - y|, class name): the override ``rtol`` relative to the values themselves, or
    the allowance of the quantity (unclassified numbers are exact)."""
    if rtol is not None:
        return rtol * max(abs(x), abs(y)), "rtol"
    if allowance is None:
        return 0.0, "unclassified"
    return allowance.limit(scale), allowance.kind


def _printed_step(tok: str) -> float:
    """One unit of the last printed digit of a decimal token ('0.9993' -> 1e-4, '1.5e-3' -> 1e-4)."""
    mant, _, exp = tok.rstrip("fF").lower().partition("e")
    digits = len(mant.partition(".")[2])
    return 10.0 ** (int(exp or 0) - digits)


def _printed_numbers(acc: _Acc, where: str, a: str, b: str) -> None:
    """Text with numbers printed rounded (comments, messages): identical but for the numbers,
    integers equal, decimals within one unit of their last digit."""
    if NUM_RE.sub("#", a) != NUM_RE.sub("#", b):
        acc.struct(f"{where}: text differs: {a[:120]!r} vs {b[:120]!r}")
        return
    for m, n in zip(NUM_RE.finditer(a), NUM_RE.finditer(b)):
        x, y = m.group(), n.group()
        if x == y:
            continue
        if _is_int(x) or _is_int(y):
            acc.struct(f"{where}: {x} vs {y} (an integer)")
            continue
        step = max(_printed_step(x), _printed_step(y))
        acc.number(where, x, y, float(x.rstrip("fF")), float(y.rstrip("fF")), step * (1 + 1e-9), "printed")


def _is_int(tok: str) -> bool:
    return re.fullmatch(r"[-+]?\d+", tok) is not None


# --------------------------------------------------------------------------- JSON
def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numeric_array(v) -> list[float] | None:
    """The flattened floats of a list of numbers or of lists of numbers, else None."""
    if not isinstance(v, list) or not v:
        return None
    if all(_is_num(x) for x in v):
        return [float(x) for x in v]
    if all(isinstance(x, list) and x and all(_is_num(y) for y in x) for x in v):
        return [float(y) for x in v for y in x]
    return None


def _json(acc: _Acc, a, b, path: str, cls: str, model: NoiseModel | None, rtol: float | None, scale: float | None):
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        if not (type(a) is type(b) and a == b):
            acc.struct(f"{path or '(top)'}: {json.dumps(a)} vs {json.dumps(b)}")
        return
    if _is_num(a) and _is_num(b):
        if isinstance(a, int) != isinstance(b, int):
            acc.struct(f"{path}: {a!r} vs {b!r} (an integer and a float)")
        elif isinstance(a, int):
            if a != b:
                acc.struct(f"{path}: {a} vs {b} (an integer)")
        elif a != b:
            s = scale if scale is not None else max(abs(a), abs(b))
            allowed, kind = _limit(None if model is None else model.for_json(cls), rtol, a, b, s)
            acc.number(path, repr(a), repr(b), a, b, allowed, kind)
        return
    if isinstance(a, str) and isinstance(b, str):
        if a != b:
            _printed_numbers(acc, path, a, b)
        return
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            acc.struct(f"{path or '(top)'}: keys {sorted(set(a) ^ set(b))} only on one side")
            return
        for k in sorted(a):
            sub = f"{path}.{k}" if path else k
            _json(acc, a[k], b[k], sub, f"{cls}.{k}" if cls else k, model, rtol, None)
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            acc.struct(f"{path}: {len(a)} vs {len(b)} items")
            return
        if scale is None:
            fa, fb = _numeric_array(a), _numeric_array(b)
            if fa is not None and fb is not None:
                scale = max(max(abs(x) for x in fa), max(abs(x) for x in fb))
        for i, (x, y) in enumerate(zip(a, b)):
            _json(acc, x, y, f"{path}[{i}]", f"{cls}[]", model, rtol, scale)
        return
    acc.struct(f"{path or '(top)'}: {type(a).__name__} vs {type(b).__name__}")


# --------------------------------------------------------------------------- C header
def _ulp(tok: str, x: float) -> float:
    """One ulp of the literal's declared type at |x| (float with an f suffix, else double)."""
    if tok[-1] in "fF":
        return float(np.spacing(np.float32(abs(x))))
    return float(np.spacing(abs(x)))


def _literal_value(tok: str) -> float | None:
    """The value a C compiler gives the literal (float32 for an f suffix), None for an integer."""
    if _is_int(tok):
        return None
    if tok[-1] in "fF":
        return float(np.float32(tok[:-1]))
    return float(tok)


@dataclass
class _Lit:
    tok: str
    value: float | None  # None for an integer literal
    line: int
    symbol: str
    group: int  # innermost brace group (scale), or -1


def _code_literals(code: str) -> list[_Lit]:
    """The number literals of C code (comments blanked), with their symbol and brace group."""
    out: list[_Lit] = []
    symbol, groups, next_group = "", [], 0
    for lineno, line in enumerate(code.split("\n"), start=1):
        m = _DEFINE_RE.search(line)
        if m:
            symbol = m.group(1)
        else:
            t = _TABLE_RE.search(line)
            if t:
                symbol = t.group(1)
        tokens = [(mm.start(), "num", mm.group()) for mm in NUM_RE.finditer(line)]
        tokens += [(i, ch, ch) for i, ch in enumerate(line) if ch in "{}"]
        for _, kind, tok in sorted(tokens):
            if kind == "{":
                groups.append(next_group)
                next_group += 1
            elif kind == "}":
                if groups:
                    groups.pop()
            else:
                out.append(_Lit(tok, _literal_value(tok), lineno, symbol, groups[-1] if groups else -1))
    return out


def _strip_prefix(symbol: str, prefix: str) -> str:
    s = symbol.lower()
    p = prefix.lower() + "_"
    return s[len(p):] if s.startswith(p) else s


def code_tables(code: str, prefix: str) -> dict[str, np.ndarray]:
    """The tables C ``code`` (comments blanked) defines, ``{suffix: values}`` in the type the
    literals give (float32 for an ``f`` suffix, else float64; uint8 for ``unsigned char``)."""
    out = {}
    for m in _TABLE_DEF_RE.finditer(code):
        ctype, name, body = m.groups()
        toks = NUM_RE.findall(body)
        if ctype.strip() == "unsigned char":
            values = np.array([int(float(t)) & 0xFF for t in toks], dtype=np.uint8)
        else:  # (a table whose literals mix types is a structural difference of its own)
            vals = [float(np.float32(t[:-1])) if t[-1] in "fF" else float(t) for t in toks]
            values = np.array(vals, dtype=np.float32 if toks and toks[0][-1] in "fF" else np.float64)
        out[_strip_prefix(name, prefix)] = values
    return out


def code_crcs(code: str) -> dict[str, tuple[int, str]]:
    """``{macro: (line, value)}`` of the CRC-32 values C ``code`` states (``#define`` in N.h,
    the ``#if`` guard in N.c)."""
    return {m.group(1): (code.count("\n", 0, m.start()) + 1, m.group(2)) for m in _CRC_RE.finditer(code)}


def _crc_consistency(acc: _Acc, code: str, prefix: str, side: str) -> None:
    """Every CRC the file states is the CRC-32 of the tables it defines (a file without tables,
    the split N.h, states CRCs of another file: not checked here)."""
    tables = code_tables(code, prefix)
    if not tables:
        return
    computed = group_crcs(tables)
    head = prefix.upper() + "_"
    for macro, (line, value) in sorted(code_crcs(code).items()):
        want = computed.get(macro[len(head):] if macro.startswith(head) else macro)
        if want is None or c_hex32(want) != value:
            acc.struct(f"line {line}: {macro} {value} ({side}) is not the CRC-32 of the tables of the file "
                       f"({'unknown' if want is None else c_hex32(want)})")


def _header(acc: _Acc, a: str, b: str, model: NoiseModel | None, rtol: float | None, prefix: str) -> None:
    ca, cb = _COMMENT_RE.findall(a), _COMMENT_RE.findall(b)
    code_a = _COMMENT_RE.sub(lambda m: "/**/" + "\n" * m.group().count("\n"), a)
    code_b = _COMMENT_RE.sub(lambda m: "/**/" + "\n" * m.group().count("\n"), b)

    def masked(code: str) -> str:  # the CRC values are derived from the tables: checked below
        return NUM_RE.sub("#", _CRC_RE.sub(lambda m: m.group().replace(m.group(2), "0x#u"), code))

    if len(ca) != len(cb) or masked(code_a) != masked(code_b):
        acc.struct("C text other than numbers differs")
        return
    _crc_consistency(acc, code_a, prefix, "on disk")
    _crc_consistency(acc, code_b, prefix, "from the spec")
    for i, (x, y) in enumerate(zip(ca, cb)):
        if x != y:
            line = a.count("\n", 0, a.find(x)) + 1
            _printed_numbers(acc, f"line {line}: comment", x, y)
    la, lb = _code_literals(code_a), _code_literals(code_b)
    scales: dict[int, float] = {}
    for x, y in zip(la, lb):
        if x.value is not None and y.value is not None and x.group >= 0:
            scales[x.group] = max(scales.get(x.group, 0.0), abs(x.value), abs(y.value))
    for x, y in zip(la, lb):
        if x.tok == y.tok:
            continue
        where = f"line {x.line}: {x.symbol or '(no symbol)'}"
        if x.value is None or y.value is None:
            acc.struct(f"{where}: {x.tok} vs {y.tok} (an integer)")
            continue
        if (x.tok[-1] in "fF") != (y.tok[-1] in "fF"):
            acc.struct(f"{where}: {x.tok} vs {y.tok} (the literal's type)")
            continue
        scale = scales.get(x.group, max(abs(x.value), abs(y.value)))
        allowance = None if model is None else model.for_symbol(_strip_prefix(x.symbol, prefix))
        allowed, kind = _limit(allowance, rtol, x.value, y.value, scale)
        if rtol is None and allowed > 0:  # (an exact quantity rounds the same way everywhere)
            allowed += _ulp(x.tok, max(abs(x.value), abs(y.value)))
        acc.number(where, x.tok, y.tok, x.value, y.value, allowed, kind)


# --------------------------------------------------------------------------- A2L (ASAP2)
# Comments and quoted strings of ASAP2 text, in one left-to-right scan (a quote inside a comment
# or a comment delimiter inside a string is not one).
_A2L_TEXT_RE = re.compile(r'/\*.*?\*/|//[^\n]*|"(?:[^"\\]|\\.)*"', re.DOTALL)
_A2L_WORD_RE = re.compile(r"/begin|/end|(?<![\w.])[A-Za-z_][\w.\[\]]*")
# Blocks whose first parameter is the name of the object the numbers inside belong to.
_A2L_OBJECTS = ("CHARACTERISTIC", "AXIS_PTS", "MEASUREMENT", "COMPU_METHOD", "RECORD_LAYOUT", "GROUP")


def _a2l_literals(code: str, prefix: str) -> list[tuple[str, int, str]]:
    """(number token, line, object key) of ASAP2 code (comments and strings blanked); the key is
    ``characteristic.gain`` (kind and name lower-cased, prefix removed), with ``.axis_descr``
    inside an AXIS_DESCR, or the innermost block's keyword outside an object."""
    out = []
    stack: list[str] = []  # keys of the open blocks
    pending: str | None = None  # a /begin seen, its keyword not yet
    naming: str | None = None  # an object block seen, its name not yet
    for lineno, line in enumerate(code.split("\n"), start=1):
        tokens = [(m.start(), "num", m.group()) for m in NUM_RE.finditer(line)]
        tokens += [(m.start(), "word", m.group()) for m in _A2L_WORD_RE.finditer(line)]
        for _, kind, tok in sorted(tokens):
            if kind == "num":
                out.append((tok, lineno, stack[-1] if stack else "(top)"))
            elif tok == "/begin":
                pending = ""
            elif tok == "/end":
                if stack:
                    stack.pop()
                naming = None
            elif pending == "":
                pending = None
                if tok in _A2L_OBJECTS:
                    naming = tok.lower()
                    stack.append(naming)
                elif tok == "AXIS_DESCR" and stack:
                    stack.append(stack[-1] + ".axis_descr")
                else:
                    stack.append(tok.lower())
            elif naming is not None:
                stack[-1] = f"{naming}.{_strip_prefix(tok, prefix)}"
                naming = None
    return out


def _a2l(acc: _Acc, a: str, b: str, model: NoiseModel | None, rtol: float | None, prefix: str) -> None:
    ta, tb = _A2L_TEXT_RE.findall(a), _A2L_TEXT_RE.findall(b)

    def blank(m):
        return ("/**/" if m.group().startswith("/") else '""') + "\n" * m.group().count("\n")

    code_a, code_b = _A2L_TEXT_RE.sub(blank, a), _A2L_TEXT_RE.sub(blank, b)
    if len(ta) != len(tb) or NUM_RE.sub("#", code_a) != NUM_RE.sub("#", code_b):
        acc.struct("A2L text other than numbers differs")
        return
    for x, y in zip(ta, tb):
        if x != y:
            line = a.count("\n", 0, a.find(x)) + 1
            _printed_numbers(acc, f"line {line}: {'comment' if x.startswith('/') else 'string'}", x, y)
    for (x, line, key), (y, _, _) in zip(_a2l_literals(code_a, prefix), _a2l_literals(code_b, prefix)):
        if x == y:
            continue
        where = f"line {line}: {key}"
        if _is_int(x) or _is_int(y):
            acc.struct(f"{where}: {x} vs {y} (an integer)")
            continue
        u, v = float(x), float(y)
        allowance = None if model is None else model.for_a2l(key)
        allowed, kind = _limit(allowance, rtol, u, v, max(abs(u), abs(v)))
        acc.number(where, x, y, u, v, allowed, kind)


# --------------------------------------------------------------------------- entry point
def compare(rel: str, actual: str, expected: str, model: NoiseModel | None, *, rtol: float | None = None) -> Comparison:
    """Compare an artifact on disk (``actual``) with the one the spec gives (``expected``).

    Parameters
    ----------
    rel : str
        ``N/N.h``, ``N/N.c``, ``N/N.json`` or ``N/N.a2l`` (the suffix picks the parser; N is the
        C prefix).
    model : NoiseModel or None
        The allowances (``emit.noise.noise_model`` of the fresh design); None with ``rtol``.
    rtol : float, optional
        Override: every float may differ by this fraction of its own magnitude (the old
        ``--rtol``), whatever its class.
    """
    acc = _Acc()
    if actual == expected:
        return acc.result()
    if rel.endswith(".json"):
        try:
            ja, jb = json.loads(actual), json.loads(expected)
        except ValueError as exc:
            acc.struct(f"not valid JSON ({exc})")
            return acc.result()
        _json(acc, ja, jb, "", "", model, rtol, None)
    elif rel.endswith((".h", ".c")):
        _header(acc, actual, expected, model, rtol, rel.split("/")[0])
    elif rel.endswith(".a2l"):
        _a2l(acc, actual, expected, model, rtol, rel.split("/")[0])
    else:
        acc.struct("differs (a file compared byte for byte)")
    return acc.result()


def unit_within_noise(files: dict[str, str], on_disk: dict[str, str | None], model_of) -> list[str]:
    """The units (``N`` of ``N/...``) whose every file is on disk and the same within noise.

    ``model_of(unit)`` gives the unit's NoiseModel. A unit is kept or rewritten whole, so the
    header and the JSON on disk always come from one run.
    """
    units: dict[str, list[str]] = {}
    for rel in files:
        units.setdefault(rel.split("/")[0], []).append(rel)
    keep = []
    for unit, rels in sorted(units.items()):
        olds = [on_disk.get(r) for r in rels]
        if any(o is None for o in olds) or all(o == files[r] for o, r in zip(olds, rels)):
            continue  # missing (a real change) or byte-identical (nothing to keep)
        if (all(compare(r, o, files[r], model_of(unit)).same for o, r in zip(olds, rels))
                and not crc_mismatches({r: o for r, o in zip(rels, olds)})):
            keep.append(unit)
    return keep


def crc_mismatches(unit_files: dict[str, str]) -> list[str]:
    """The CRC-32 macros that two C files of one unit (``N/N.h`` and ``N/N.c``) state with
    different values, as messages; empty when they agree (or the unit has one C file)."""
    seen: dict[str, tuple[str, str]] = {}
    out = []
    for rel in sorted(r for r in unit_files if r.endswith((".h", ".c"))):
        code = _COMMENT_RE.sub("", unit_files[rel])
        for macro, (_, value) in code_crcs(code).items():
            if macro in seen and seen[macro][1] != value:
                out.append(f"{macro}: {seen[macro][1]} in {seen[macro][0]}, {value} in {rel}")
            seen.setdefault(macro, (rel, value))
    return out


__all__ = ["Comparison", "Moved", "compare", "code_crcs", "code_tables", "crc_mismatches", "unit_within_noise",
           "NUM_RE"]

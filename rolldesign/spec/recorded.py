"""Recorded steering files (part of loading, beside ``rolldesign.spec.loader``): the bytes of a ``.csv``
or ``.json`` file that a ``recorded`` maneuver names -> samples with the line and column of each,
and the checks of those samples against the spec's steering limits.

Pure: the loader opens the file and passes its bytes in; problems come back as
``rolldesign.errors.Problem`` values naming the data file, its line (and column) and the spec's key
path (``maneuvers.worst1.file``). The formats are a contract with `rolldesign verify --save-worst`,
which writes ``rolldesign.spec.schema.recorded_csv_text``:

CSV
    The header line ``t_s,steering_wheel_deg``, then one ``t,angle`` row per sample; decimal
    numbers (``0.25``, ``-1.5e-3``), no blank lines, no spaces, LF or CRLF line ends.
JSON
    One object with exactly the keys ``t_s`` and ``steering_wheel_deg``, each a list of numbers
    with one value per sample.

Samples (both formats): at least 2 and at most ``MAX_SAMPLES``, finite, times >= 0 and strictly
increasing, the first angle 0 (docs/spec.md says why), and, once the spec is known, every angle
and every rate between neighbouring samples within the limits (relative tolerance ``LIMIT_RTOL``).
"""

from __future__ import annotations

import bisect
import difflib
import json
import json.decoder
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

from rolldesign.errors import Problem
from rolldesign.spec.schema import RECORDED_COLUMNS, recorded_csv_text

__all__ = ["MAX_BYTES", "MAX_SAMPLES", "LIMIT_RTOL", "RecordedData", "parse_recorded", "limit_problems",
           "recorded_csv_text"]

# design.duration_s is at most 120 s (spec.py); sampled at 1 kHz (the default design.time_step_s)
# that is 120,000 samples, and the simulator reads the record only at its half steps, so a finer
# record adds nothing. `verify` writes at most verify.intervals + 1 = 5001 samples.
MAX_SAMPLES = 200_000
# MAX_SAMPLES rows of shortest round-trip doubles (at most 24 characters each: 51 bytes per CSV
# row with CRLF, about 60 per sample in indented JSON) fit; the cap also bounds what a wrong path
# (a log file) costs to read.
MAX_BYTES = 16 << 20
# A file written from a rate-limited optimizer (verify's road-wheel radians times the steering
# ratio, in degrees) meets the limits only up to rounding, a few ulps; 1e-9 relative admits that
# and nothing a driver or a test rig could tell apart.
LIMIT_RTOL = 1e-9
# A file of 200,000 bad rows gets the first few problems and a count, not a wall of text.
_MAX_REPORTED = 10

_NUMBER = re.compile(r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")
_INTEGER = re.compile(r"-?[0-9]*")
_NON_FINITE = re.compile(r"[-+]?(?:inf|infinity|nan)", re.IGNORECASE)
_HEADER = ",".join(RECORDED_COLUMNS)


@dataclass(frozen=True)
class RecordedData:
    """The samples of one recorded steering file and where each value is in it.

    Attributes
    ----------
    t_s, steering_wheel_deg : tuple of float, length n
        Sample times (s) and steering-wheel angles (deg).
    t_where, angle_where : tuple of (line, column), length n
        1-based position of each time and each angle in the file.
    """

    t_s: tuple[float, ...]
    steering_wheel_deg: tuple[float, ...]
    t_where: tuple[tuple[int, int], ...]
    angle_where: tuple[tuple[int, int], ...]


class _Problems:
    """The problems of one file, capped at _MAX_REPORTED (the rest are counted)."""

    def __init__(self, file: str, key_path: str):
        self.file, self.key_path = file, key_path
        self.items: list[Problem] = []
        self.more = 0

    def add(self, message: str, where: tuple[int, int | None] | None = None) -> None:
        if len(self.items) >= _MAX_REPORTED:
            self.more += 1
            return
        line, column = where if where is not None else (None, None)
        self.items.append(Problem(message, path=self.key_path, file=self.file, line=line, column=column))

    def done(self) -> list[Problem]:
        if self.more:
            self.items.append(Problem(f"... and {self.more} more problems in this file", path=self.key_path,
                                      file=self.file))
        return self.items


# --------------------------------------------------------------------------- parsing
def parse_recorded(data: bytes, *, kind: str, file: str, key_path: str) -> RecordedData | list[Problem]:
    """Parse and check the bytes of a recorded steering file.

    Parameters
    ----------
    data : bytes
        The file's content (at most ``MAX_BYTES + 1`` bytes: one more says it is too large).
    kind : "csv" or "json"
        The format, chosen by the caller from the file's extension.
    file : str
        The file's path as shown in messages.
    key_path : str
        The spec key that names the file (``maneuvers.worst1.file``), shown in messages.

    Returns
    -------
    RecordedData, or the list of problems (never empty) if the file is not a valid record. The
    limits are not checked here (``limit_problems``): they belong to the spec, which is validated
    after its files are read.
    """
    out = _Problems(file, key_path)
    text = _decode(data, out)
    if text is not None:
        parsed = (_parse_csv if kind == "csv" else _parse_json)(text, out)
        if parsed is not None and not out.items:
            _check_sequence(parsed, out)
            if not out.items:
                return parsed
    return out.done()


def _decode(data: bytes, out: _Problems) -> str | None:
    if len(data) > MAX_BYTES:
        out.add(f"the file is larger than {MAX_BYTES} bytes ({MAX_BYTES >> 20} MiB), the cap for a recorded "
                f"steering file ({MAX_SAMPLES} samples fit); resample it more coarsely or shorten it")
        return None
    if b"\x00" in data:
        out.add("binary data (NUL bytes), not a CSV or JSON text file (if it is UTF-16 text, save it as UTF-8)")
        return None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        out.add(f"not UTF-8 text: invalid byte 0x{data[e.start]:02x}; save the file as UTF-8", (line, None))
        return None
    # A BOM is what spreadsheet programs put before "UTF-8 CSV"; it is not part of the header.
    return text.removeprefix("\ufeff")


def _number(field: str) -> float | str:
    """A decimal number -> float, or why it is not a finite one."""
    if _NUMBER.fullmatch(field):
        v = float(field)
        return v if math.isfinite(v) else f"must be finite, got {field!r} (it overflows a double)"
    if _NON_FINITE.fullmatch(field):
        return f"must be finite, got {field!r}"
    shown = field if len(field) <= 40 else field[:37] + "..."
    return f"must be a decimal number (such as 0.25 or -1.5e-3), got {shown!r}"


def _parse_csv(text: str, out: _Problems) -> RecordedData | None:
    rows = text.split("\n")
    if rows and rows[-1] == "":
        rows.pop()  # the final newline ends the last row; it does not start an empty one
    rows = [r[:-1] if r.endswith("\r") else r for r in rows]
    if not rows:
        out.add(f"the file is empty; a recorded steering CSV starts with the header line {_HEADER!r}, then one "
                "row 't,angle' per sample (at least 2)")
        return None
    if rows[0] != _HEADER:
        shown = rows[0] if len(rows[0]) <= 60 else rows[0][:57] + "..."
        out.add(f"the first line must be exactly {_HEADER!r} (time in s, steering-wheel angle in deg), got "
                f"{shown!r}", (1, 1))
        return None
    n = len(rows) - 1
    if not _count_ok(n, out):
        return None
    ts, angles, t_where, a_where = [], [], [], []
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if row == "":
            out.add("empty line: one sample per line ('t,angle'), no blank lines", (line, 1))
            continue
        fields = row.split(",")
        if len(fields) != 2:
            out.add(f"expected 2 comma-separated values (t_s, steering_wheel_deg), got {len(fields)}", (line, 1))
            continue
        col_a = len(fields[0]) + 2
        for name, field, col, dest in (("t_s", fields[0], 1, ts), ("steering_wheel_deg", fields[1], col_a, angles)):
            v = _number(field)
            if isinstance(v, str):
                out.add(f"{name} {v}", (line, col))
            else:
                dest.append(v)
        t_where.append((line, 1))
        a_where.append((line, col_a))
    if out.items:
        return None
    return RecordedData(tuple(ts), tuple(angles), tuple(t_where), tuple(a_where))


def _count_ok(n: int, out: _Problems, where: tuple[int, int] | None = None) -> bool:
    if n > MAX_SAMPLES:
        out.add(f"has {n} samples, more than the cap of {MAX_SAMPLES} (design.duration_s <= 120 s at 1 kHz is "
                "120,000); resample it more coarsely", where)
        return False
    if n < 2:
        out.add(f"needs at least 2 samples (between samples the angle is interpolated), got {n}", where)
        return False
    return True


class _Constant:
    """JSON's NaN / Infinity / -Infinity, which Python's json accepts and JSON does not."""

    def __init__(self, name: str):
        self.name = name


_DECODER = json.JSONDecoder(parse_constant=_Constant)
_WS = json.decoder.WHITESPACE


def _parse_json(text: str, out: _Problems) -> RecordedData | None:
    """A small walk of the one shape allowed, ``{"t_s": [...], "steering_wheel_deg": [...]}``, that
    keeps the position of every value (Python's json module gives none); values themselves are
    decoded by json's own scanner."""
    newlines = [m.start() for m in re.finditer("\n", text)]

    def where(pos: int) -> tuple[int, int]:
        k = bisect.bisect_left(newlines, pos)
        return k + 1, pos - (newlines[k - 1] + 1 if k else 0) + 1

    def ws(pos: int) -> int:
        return _WS.match(text, pos).end()

    def syntax(pos: int, expected: str) -> None:
        got = repr(text[pos]) if pos < len(text) else "the end of the file"
        out.add(f"invalid JSON: expected {expected}, got {got}", where(pos))

    pos = ws(0)
    if pos >= len(text):
        out.add('the file is empty; a recorded steering JSON file is one object '
                '{"t_s": [...], "steering_wheel_deg": [...]}')
        return None
    if text[pos] != "{":
        out.add('the file must hold one JSON object {"t_s": [...], "steering_wheel_deg": [...]}', where(pos))
        return None
    start = pos
    arrays: dict[str, tuple[list, list[tuple[int, int]], tuple[int, int]]] = {}
    pos = ws(pos + 1)
    if pos < len(text) and text[pos] == "}":
        pos += 1
    else:
        while True:
            if pos >= len(text) or text[pos] != '"':
                syntax(pos, "a key in double quotes")
                return None
            key_at = pos
            try:
                key, pos = json.decoder.scanstring(text, pos + 1)
            except json.JSONDecodeError as e:
                out.add(f"invalid JSON: {e.msg}", where(e.pos))
                return None
            pos = ws(pos)
            if pos >= len(text) or text[pos] != ":":
                syntax(pos, "':' after the key")
                return None
            pos = ws(pos + 1)
            if key in arrays or key not in RECORDED_COLUMNS:
                if key in arrays:
                    out.add(f"duplicate key {key!r} (first at line {arrays[key][2][0]}); each key may appear once",
                            where(key_at))
                else:
                    match = difflib.get_close_matches(key, RECORDED_COLUMNS, n=1, cutoff=0.6)
                    hint = (f"did you mean {match[0]!r}?" if match
                            else "the object has exactly the keys 't_s' and 'steering_wheel_deg'")
                    out.add(f"unknown key {key!r} ({hint})", where(key_at))
                try:  # skip its value, whatever it is
                    _, pos = _DECODER.raw_decode(text, pos)
                except (json.JSONDecodeError, ValueError, RecursionError):
                    out.add("invalid JSON: expected a value", where(pos))
                    return None
            else:
                got = _array(text, pos, key, out, where)
                if got is None:
                    return None
                values, positions, pos = got
                arrays[key] = (values, positions, where(key_at))
            pos = ws(pos)
            if pos < len(text) and text[pos] == ",":
                pos = ws(pos + 1)
                continue
            if pos < len(text) and text[pos] == "}":
                pos += 1
                break
            syntax(pos, "',' or '}'")
            return None
    end = ws(pos)
    if end < len(text):
        out.add("invalid JSON: extra data after the object (the file holds one object)", where(end))
        return None
    for key in RECORDED_COLUMNS:
        if key not in arrays:
            out.add(f"required key {key!r} missing (a list of numbers, one per sample)", where(start))
    if out.items:
        return None
    (ts, t_where, _), (angles, a_where, a_key) = arrays["t_s"], arrays["steering_wheel_deg"]
    if len(ts) != len(angles):
        out.add(f"t_s has {len(ts)} values and steering_wheel_deg {len(angles)}; give one of each per sample",
                a_key)
        return None
    if not _count_ok(len(ts), out, where(start)):
        return None
    return RecordedData(tuple(ts), tuple(angles), tuple(t_where), tuple(a_where))


def _array(text: str, pos: int, key: str, out: _Problems, where: Callable[[int], tuple[int, int]]):
    """The list of numbers at ``pos``: (values, their positions, the position after ``]``), or
    None after adding a problem that stops the walk. Bad items are added as problems and skipped."""
    if pos >= len(text) or text[pos] != "[":
        try:
            value, _ = _DECODER.raw_decode(text, pos)
        except (json.JSONDecodeError, ValueError, RecursionError):
            out.add("invalid JSON: expected a value", where(pos))
            return None
        out.add(f"{key} must be a list of numbers, got {_kind(value)}", where(pos))
        return None
    values: list[float] = []
    positions: list[tuple[int, int]] = []
    pos = _WS.match(text, pos + 1).end()
    if pos < len(text) and text[pos] == "]":
        return values, positions, pos + 1
    while True:
        at = pos
        try:
            value, pos = _DECODER.raw_decode(text, pos)
        except json.JSONDecodeError as e:
            out.add(f"invalid JSON: {e.msg}", where(e.pos))
            return None
        except ValueError:  # an integer longer than int() converts (Python's 4300-digit limit)
            out.add(f"{key}[{len(positions)}] must be a number of a sensible length, got one with "
                    f"{len(_INTEGER.match(text, at).group())} digits", where(at))
            return None
        except RecursionError:
            out.add("invalid JSON: nested too deeply", where(at))
            return None
        if len(values) >= MAX_SAMPLES:
            out.add(f"{key} has more than {MAX_SAMPLES} values, the cap (design.duration_s <= 120 s at 1 kHz is "
                    "120,000); resample it more coarsely", where(at))
            return None
        i = len(positions)
        positions.append(where(at))
        if isinstance(value, bool) or not isinstance(value, (int, float, _Constant)):
            out.add(f"{key}[{i}] must be a number, got {_kind(value)}", positions[-1])
        elif isinstance(value, _Constant):
            out.add(f"{key}[{i}] must be finite, got {value.name}", positions[-1])
        else:
            try:
                v = float(value)
            except OverflowError:
                v = math.inf
            if math.isfinite(v):
                values.append(v)
            else:
                out.add(f"{key}[{i}] must be finite, got {text[at:pos][:40]!r} (it overflows a double)",
                        positions[-1])
        pos = _WS.match(text, pos).end()
        if pos < len(text) and text[pos] == ",":
            pos = _WS.match(text, pos + 1).end()
            continue
        if pos < len(text) and text[pos] == "]":
            return values, positions, pos + 1
        got = repr(text[pos]) if pos < len(text) else "the end of the file"
        out.add(f"invalid JSON: expected ',' or ']' in the list {key}, got {got}", where(pos))
        return None


def _kind(v: object) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, dict):
        return "an object"
    if isinstance(v, list):
        return "a list"
    return repr(v)  # pragma: no cover - json decodes nothing else


# --------------------------------------------------------------------------- the samples
def _check_sequence(rec: RecordedData, out: _Problems) -> None:
    """What a record must be whatever the spec: times >= 0 and increasing, the first angle 0."""
    t, a = rec.t_s, rec.steering_wheel_deg
    if not t[0] >= 0:
        out.add(f"t_s must be >= 0 (s since the start of the run, which starts at 0), got {t[0]!r}; shift the "
                "record's times", rec.t_where[0])
    for i in range(1, len(t)):
        if not t[i] > t[i - 1]:
            out.add(f"t_s must be strictly increasing, got {t[i]!r} after {t[i - 1]!r} (line "
                    f"{rec.t_where[i - 1][0]}); sort the rows or drop the repeated time", rec.t_where[i])
    if a[0] != 0:
        # The run starts from straight driving (x = 0, delta = 0, as verify's search does): a first
        # angle other than 0 would be a step of the wheel at the first sample that no rate limit
        # allows and that the record does not show.
        out.add(f"the first steering_wheel_deg must be 0 (the run starts from straight driving), got {a[0]!r}; "
                "start the record with the wheel centered (prepend a sample with angle 0, e.g. at t_s = 0)",
                rec.angle_where[0])


def limit_problems(rec: RecordedData, *, max_angle_deg: float, max_rate_degps: float, file: str,
                   key_path: str) -> list[Problem]:
    """Every angle and every rate between neighbouring samples of ``rec`` against the limits.

    Parameters
    ----------
    rec : RecordedData
    max_angle_deg, max_rate_degps : float
        ``limits.max_steering_wheel_angle_deg`` and ``limits.max_steering_wheel_rate_degps``.
    file, key_path : str
        As for ``parse_recorded``.

    Returns
    -------
    list of Problem
        Empty if every |angle| <= max_angle_deg (1 + LIMIT_RTOL) and every
        |angle_i - angle_i-1| <= max_rate_degps (t_i - t_i-1) (1 + LIMIT_RTOL). The steering
        fractions of the design set are <= 1, so the scaled record stays within them too.
    """
    out = _Problems(file, key_path)
    t, a = rec.t_s, rec.steering_wheel_deg
    angle_cap = max_angle_deg * (1.0 + LIMIT_RTOL)
    for i, x in enumerate(a):
        if abs(x) > angle_cap:
            out.add(f"steering_wheel_deg {x!r} at t_s = {t[i]!r} is beyond limits.max_steering_wheel_angle_deg = "
                    f"{max_angle_deg:g}; scale the record down or raise the limit", rec.angle_where[i])
    for i in range(1, len(t)):
        dt, da = t[i] - t[i - 1], abs(a[i] - a[i - 1])
        # Compared as a product: da / dt overflows for times a few ulps apart.
        if da > max_rate_degps * dt * (1.0 + LIMIT_RTOL):
            out.add(f"the steering-wheel rate from t_s = {t[i - 1]!r} to {t[i]!r} is {da / dt:.6g} deg/s, above "
                    f"limits.max_steering_wheel_rate_degps = {max_rate_degps:g}; slow the record down, smooth it "
                    "or raise the limit", rec.angle_where[i])
    return out.done()

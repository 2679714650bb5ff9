"""Reading a spec (the first stage of the pipeline): file bytes -> safe YAML -> Python values with a
key-path -> line map -> the pydantic schema of ``rolldesign.spec.schema`` -> the physical checks of
``rolldesign.spec.checks`` -> a ``LoadedSpec`` the rest of the compiler trusts.

Every input problem becomes a ``rolldesign.errors.Problem`` carrying the file, the line and the
dotted key path, and all problems of a stage are raised together in one ``SpecError``. The stages
are: the file itself (missing, too large, not UTF-8 text), YAML (syntax, duplicate keys, tags,
alias expansion), the recorded steering files that ``recorded`` maneuvers name (read here,
parsed by ``rolldesign.spec.recorded``; their samples are put into the values the schema validates, so
the ``Spec`` carries them and no later stage reads a file), the schema (types, ranges, unknown and
missing keys) and physical sense (with the recorded samples against the steering limits). A
later stage runs only when the earlier ones found nothing, because its messages would be noise
about values that are already known to be wrong.

The YAML is only *composed* (parsed into a node tree), never constructed: no tag can make PyYAML
build a Python object, and aliases are expanded by our own walk, which counts nodes and stops.
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import difflib
import hashlib
import os
import posixpath
import re
import stat
import sys
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import yaml
from pydantic import BaseModel, ValidationError

from rolldesign.spec import checks
from rolldesign.spec import recorded
from rolldesign.errors import Problem, SpecError, clip
from rolldesign.spec.schema import LOADER_FILLED, Recorded, Spec, spec_sha256

# A spec is a few kB; the cap bounds what we read from a wrong path (a log file, /dev/zero).
MAX_FILE_BYTES = 1 << 20
# Nodes visited while expanding aliases. The largest sensible spec has a few thousand values
# (a 1000-value axis written out); "billion laughs" (nested aliases multiplying at every level)
# reaches the cap after 100,000 nodes, in milliseconds and bounded memory.
MAX_NODES = 100_000
# The schema is at most 4 levels deep (sliding_mode.poles[i][j]); libyaml stops at 1000 levels,
# which would already be close to Python's recursion limit in our walk.
MAX_DEPTH = 32

_TAG_PREFIX = "tag:yaml.org,2002:"
_STR, _INT, _FLOAT, _BOOL, _NULL = (_TAG_PREFIX + t for t in ("str", "int", "float", "bool", "null"))
_MAP, _SEQ = _TAG_PREFIX + "map", _TAG_PREFIX + "seq"
# No date field exists in the schema; an implicitly resolved date stays the text it was.
_TIMESTAMP = _TAG_PREFIX + "timestamp"
_MERGE = _TAG_PREFIX + "merge"

_BaseLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_BaseLoader):  # type: ignore[misc, valid-type]
    """Safe loader used only to compose node trees (never to construct objects).

    PyYAML resolves plain scalars by YAML 1.1 rules, under which ``1e-3``, ``1.0e3`` and ``.5e3``
    are *strings* (1.1 wants a dot and a signed exponent). Units in this schema invite exactly that
    notation (``lmi_margin: 1e-6``), so YAML 1.2 exponent floats are resolved as floats too.
    YAML 1.1's other number forms (hex, octal, binary, ``_`` separators, base 60) still resolve
    as numbers here; ``_Builder`` refuses them (``_number_form_problem``).
    """


_Loader.add_implicit_resolver(
    _FLOAT,
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"),
)

# The number forms a spec accepts (docs/spec.md, "How a spec is read"): plain decimal, with an
# optional fraction and exponent: 1300, -2, 0.85, .5, 1., 1.5e-3, 1e6. ``.inf`` and ``.nan`` pass
# here and are refused by the schema (must be finite).
_DECIMAL = re.compile(r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")
_INF_NAN = re.compile(r"[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN)")
# YAML 1.1 reads an integer with a leading zero as octal (0130 is 88).
_OCTAL = re.compile(r"[-+]?0[0-9_]+")


@dataclass(frozen=True)
class LoadedSpec:
    """A validated spec and where it came from.

    Attributes
    ----------
    spec : Spec
        The validated, physically checked spec.
    source_name : str
        The path as the user gave it (used in messages and recorded in the artifacts).
    sha256 : str
        Hex SHA-256 of the file's bytes (of the UTF-8 encoding for text input).
    lines : Mapping[str, int]
        Dotted key path (``vehicle.mass_kg``, ``design.maneuvers[0]``, ``maneuvers.step.type``)
        -> 1-based line of the key (of the item, for sequence items). Read-only.
    warnings : tuple of Problem
        Valid but implausible values, most often a unit mistake (``checks.plausibility_warnings``:
        a 2.2 kg car, 5 N m s/rad of roll damping), located like errors; the CLI prints them as
        ``warning: FILE:LINE: KEY: ...``. Empty for the bundled specs.
    """

    spec: Spec
    source_name: str
    sha256: str
    lines: Mapping[str, int]
    warnings: tuple[Problem, ...] = ()


# --------------------------------------------------------------------------- public API
def load_spec(path: str | os.PathLike[str]) -> LoadedSpec:
    """Read, validate and check the spec file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        The spec file; kept as given (not resolved) for messages.

    Returns
    -------
    LoadedSpec

    Raises
    ------
    SpecError
        With every problem of the first failing stage (file, YAML, schema, physical checks).
    """
    source = os.fspath(path)
    _check_file_name(source)
    p = Path(source)
    if p.is_dir():
        _fail(source, "is a directory, not a spec file")
    try:
        mode = os.stat(p).st_mode
    except OSError:
        mode = None  # open() below says why (no such file, permission denied)
    if mode is not None and (stat.S_ISFIFO(mode) or stat.S_ISSOCK(mode) or stat.S_ISBLK(mode)):
        # open() of a FIFO with no writer blocks forever (issue 16); a spec is a regular file.
        _fail(source, "is not a regular file (a FIFO, socket or block device); name a .yaml file")
    try:
        with p.open("rb") as f:
            # Read one byte past the cap so "too large" needs no trust in stat() (pipes, /dev/zero).
            data = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        _fail(source, "no such file")
    except IsADirectoryError:
        _fail(source, "is a directory, not a spec file")
    except PermissionError:
        _fail(source, "cannot read the file: permission denied")
    except OSError as e:
        _fail(source, f"cannot read the file: {e.strerror or e}")
    return _load_bytes(data, source)


def load_spec_text(text: str | bytes, source_name: str) -> LoadedSpec:
    """Validate and check a spec given as text (or as the bytes of a file).

    Parameters
    ----------
    text : str or bytes
        The YAML document. ``bytes`` must be UTF-8; ``str`` is hashed as its UTF-8 encoding.
    source_name : str
        Name used in messages and recorded as ``LoadedSpec.source_name``.

    Returns
    -------
    LoadedSpec

    Raises
    ------
    SpecError
        As ``load_spec``.
    """
    _check_file_name(source_name)
    if isinstance(text, str):
        try:
            data = text.encode("utf-8")
        except UnicodeEncodeError as e:
            _fail(source_name, f"the text cannot be encoded as UTF-8 ({e.reason})")
    else:
        data = bytes(text)
    return _load_bytes(data, source_name)


def init_spec_text() -> str:
    """The fully commented example spec that ``rolldesign init`` writes (``data/init_spec.yaml``)."""
    return resources.files("rolldesign").joinpath("data", "init_spec.yaml").read_text(encoding="utf-8")


def with_changes(base: LoadedSpec | Spec, changes: Mapping[str, object]) -> Spec:
    """``base`` with the values at dotted key paths replaced, validated again as a spec file is:
    the schema (types, ranges, unknown keys) and the physical checks (k > m g h at every grid
    point, references between sections, ...). For parameter sweeps: ``spec.model_copy(update=...)``
    checks nothing.

    Parameters
    ----------
    base : LoadedSpec or Spec
        A loaded (so valid) spec.
    changes : mapping of str to value
        Key path (as in the messages: ``vehicle.mass_kg``, ``design.speeds_mps[0]``,
        ``maneuvers['my.name'].type``) -> new value, in YAML terms: numbers, strings, booleans,
        None, lists (or tuples) and dicts (a whole section: ``{"design.bisection": {"gain_max":
        8000.0}}``, unnamed keys taking their defaults). numpy scalars and arrays are taken as
        the Python numbers and lists they hold. Missing mappings on the way are created. Applied
        in order.

    Returns
    -------
    Spec
        The changed spec. Its ``verification`` record (``rolldesign harden``) is kept only if the
        spec hash did not change (the changes changed nothing); otherwise it is dropped, unless
        ``changes`` sets ``verification`` itself: a changed spec claims no verified peak until
        it is verified again.

    Raises
    ------
    SpecError
        Every problem of the changed spec, each with its key path (no file and no line: the
        values are not in a file). Also for a path that does not parse or does not fit the
        spec's shape, and for a new or changed ``recorded`` maneuver (no file is read here:
        edit the YAML and load it again).
    """
    spec = base.spec if isinstance(base, LoadedSpec) else base
    if not isinstance(spec, Spec):
        raise TypeError(f"with_changes needs a LoadedSpec or a Spec, got {type(spec).__name__}")
    values = _plain_values(spec)
    recorded_before = copy.deepcopy(_recorded_values(values))
    problems: list[Problem] = []
    for path, value in changes.items():
        problem = _set_path(values, spec, path, _yaml_value(value))
        if problem is not None:
            problems.append(problem)
    if problems:
        raise SpecError(problems)
    for name, m in _recorded_values(values).items():
        if recorded_before.get(name) != m:
            path = _join("maneuvers", name)
            raise SpecError([Problem("with_changes reads no file, so it cannot add or change a recorded maneuver; "
                                     "edit the YAML and load it with load_spec", path=path)])
        # The full scale follows the steering limit, as the loader fills it in.
        limits = values.get("limits")
        if isinstance(limits, dict) and "max_steering_wheel_angle_deg" in limits:
            m["full_scale_deg"] = limits["max_steering_wheel_angle_deg"]
    record = spec.verification
    keep_record = record is not None and not any(_path_head(p) == "verification" for p in changes)
    if keep_record:
        values["verification"] = None  # kept below only if it still applies
    out = _checked(values)
    if keep_record and spec_sha256(out) == spec_sha256(spec):  # the changes changed nothing
        values["verification"] = _plain_values(record)
        out = _checked(values)  # the record's own checks (corpus, limit, points) run again
    return out


def _checked(values: dict) -> Spec:
    """``values`` through the schema and the physical checks (and the recorded samples against the
    steering limits), as ``_load_bytes`` does; problems without a file or line."""
    try:
        spec = _validate(values, {}, "")
    except SpecError as exc:
        raise SpecError([dataclasses.replace(p, file=None, line=None) for p in exc.problems]) from None
    problems = [dataclasses.replace(p, file=None, line=None) for p in checks.physical_checks(spec, {})]
    for name, m in spec.maneuvers.items():
        if isinstance(m, Recorded):
            n = len(m.t_s)
            data = recorded.RecordedData(t_s=m.t_s, steering_wheel_deg=m.steering_wheel_deg,
                                         t_where=((None, None),) * n, angle_where=((None, None),) * n)
            problems += recorded.limit_problems(data, max_angle_deg=spec.limits.max_steering_wheel_angle_deg,
                                                max_rate_degps=spec.limits.max_steering_wheel_rate_degps,
                                                file=m.file, key_path=_join(_join("maneuvers", name), "file"))
    if problems:
        raise SpecError(problems)
    return spec


def _plain(v: object) -> object:
    """A model's values as the YAML builder makes them (dicts by spec key, tuples for sequences):
    the fields that were set (so that a default stays a default: ``verify.controllers`` not set
    means "and ``sliding`` when the sliding mode is enabled"), the loader-filled and dump-excluded
    ones among them, computed fields not."""
    if isinstance(v, BaseModel):
        return {(f.alias or name): _plain(getattr(v, name))
                for name, f in type(v).model_fields.items() if name in v.model_fields_set}
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (tuple, list)):
        return tuple(_plain(x) for x in v)
    return v


def _plain_values(model: BaseModel) -> dict:
    out = _plain(model)
    assert isinstance(out, dict)
    return out


def _child(obj: object, key: str | int) -> object:
    """The value at ``key`` of a spec object (a model field by its spec key, a dict or tuple item),
    None if it has none."""
    if isinstance(obj, BaseModel):
        for name, f in type(obj).model_fields.items():
            if (f.alias or name) == key:
                return getattr(obj, name)
        return None
    if isinstance(obj, dict):
        return obj.get(key)
    if isinstance(obj, tuple) and isinstance(key, int) and key < len(obj):
        return obj[key]
    return None


def _recorded_values(values: dict) -> dict[str, dict]:
    maneuvers = values.get("maneuvers")
    if not isinstance(maneuvers, dict):
        return {}
    return {n: m for n, m in maneuvers.items() if isinstance(m, dict) and m.get("type") == "recorded"}


def _yaml_value(v: object) -> object:
    """A change's value as the YAML builder would give it: tuples for sequences, Python numbers."""
    if hasattr(v, "tolist") and type(v).__module__ == "numpy":  # a numpy scalar or array
        v = v.tolist()
    if isinstance(v, dict):
        return {k: _yaml_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return tuple(_yaml_value(x) for x in v)
    return v


# One segment of a key path: `.key` (or `key` first), `[3]`, `['any key']`.
_SEGMENT = re.compile(r"""(?P<dot>\.)?(?P<key>[A-Za-z_][A-Za-z0-9_\-]*)|\[(?P<index>[0-9]+)\]|\[(?P<quoted>'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*")\]""")


def _path_segments(path: str) -> list[str | int] | None:
    """``design.speeds_mps[0]`` -> ``["design", "speeds_mps", 0]``; None if ``path`` does not parse."""
    segs: list[str | int] = []
    pos = 0
    while pos < len(path):
        m = _SEGMENT.match(path, pos)
        if m is None or (m.group("key") is not None and bool(m.group("dot")) != (pos > 0)):
            return None
        if m.group("key") is not None:
            segs.append(m.group("key"))
        elif m.group("index") is not None:
            if not segs:
                return None
            segs.append(int(m.group("index")))
        else:
            segs.append(ast.literal_eval(m.group("quoted")))
        pos = m.end()
    return segs or None


def _path_head(path: str) -> str | int | None:
    segs = _path_segments(path) if isinstance(path, str) else None
    return segs[0] if segs else None


def _set_path(values: dict, spec: Spec, path: object, value: object) -> Problem | None:
    """Set ``values`` (those of ``spec``) at ``path`` to ``value``; the Problem if the path is
    malformed or does not fit. A key left at its default on the way is filled in from ``spec``."""
    segs = _path_segments(path) if isinstance(path, str) else None
    if segs is None:
        return Problem(f"not a key path: {clip(str(path), quoted=True)} (write e.g. 'vehicle.mass_kg', "
                       "'design.speeds_mps[0]', \"maneuvers['my maneuver'].type\")")
    node: object = values
    obj: object = spec
    where = ""
    for i, seg in enumerate(segs):
        last = i == len(segs) - 1
        if isinstance(seg, int):
            if not isinstance(node, tuple):
                return Problem(f"holds {_show_typed(node)}, not a list, so it has no item [{seg}]", path=where)
            if seg >= len(node):
                return Problem(f"has {len(node)} item(s), so no item [{seg}]", path=where)
            if last:
                _setter(values, segs[:i])(node[:seg] + (value,) + node[seg + 1:])
                return None
        else:
            if not isinstance(node, dict):
                return Problem(f"holds {_show_typed(node)}, not a mapping, so it has no key {seg!r}", path=where)
            if last:
                node[seg] = value
                return None
            if node.get(seg) is None:
                # At its default (or a missing section): its value, or an empty mapping for the
                # schema to ask for the required keys.
                current = _child(obj, seg)
                node[seg] = {} if current is None else _plain(current)
        node = node[seg]  # type: ignore[index]
        obj = _child(obj, seg)
        where = _join(where, seg)
    return None


def _setter(values: dict, segs: list[str | int]):
    """A function setting the value at ``segs`` (an existing path) of ``values``: sequences are
    tuples, so an item is changed by replacing the whole tuple in its parent."""
    def set_(new: object) -> None:
        if not segs:
            raise AssertionError("the root is a mapping")
        parent: object = values
        for s in segs[:-1]:
            parent = parent[s]  # type: ignore[index]
        last = segs[-1]
        if isinstance(parent, dict):
            parent[last] = new
        else:  # a tuple inside a tuple (sliding_mode.poles[i][j])
            items = list(parent)  # type: ignore[arg-type]
            items[last] = new  # type: ignore[index]
            _setter(values, segs[:-1])(tuple(items))
    return set_


# --------------------------------------------------------------------------- the stages
def _fail(source: str, message: str, *, line: int | None = None, column: int | None = None) -> typing.NoReturn:
    raise SpecError([Problem(message, file=source, line=line, column=column)])


def _check_file_name(source: str) -> None:
    """Refuse a spec whose file name (the last component, which the artifacts record: the JSON's
    ``spec.file``, a comment and a string of the header) is not UTF-8.

    On POSIX a file name is bytes; Python hands a non-UTF-8 one over with lone surrogates
    (``b"\\xff.yaml"`` arrives as ``"\\udcff.yaml"``), which would end up in a JSON and a C file
    that must be UTF-8 text. An escaped spelling (``\\xff.yaml``) would record a name that is not
    the file's, so the spec is refused and the user renames it. Directories are not recorded:
    any directory name is fine.
    """
    name = os.path.basename(source)
    try:
        name.encode("utf-8")
        return
    except UnicodeEncodeError:
        pass
    try:
        os.fsencode(name).decode("utf-8")
        why = "it holds a lone surrogate"  # pragma: no cover - a UTF-8 name encodes above
    except UnicodeDecodeError as e:
        why = f"invalid byte 0x{e.object[e.start]:02x}"
    except UnicodeEncodeError:  # surrogates that no file system made (a str from code)
        why = "it holds a lone surrogate"
    _fail(_escaped(source), f"the file name '{_escaped(name)}' is not UTF-8 ({why}): the artifacts record it "
                            "(the JSON's spec.file, the header's comment) and they are UTF-8 text; rename the file "
                            "(e.g. letters, digits, '_', '-' and '.yaml')")


def _escaped(name: str) -> str:
    """A file name as text, its non-UTF-8 bytes as ``\\xff`` (lone surrogates as ``\\udcff``)."""
    try:
        return os.fsencode(name).decode("utf-8", "backslashreplace")
    except UnicodeEncodeError:
        return name.encode("utf-8", "backslashreplace").decode("ascii")


def _load_bytes(data: bytes, source: str) -> LoadedSpec:
    sha256 = hashlib.sha256(data).hexdigest()
    text = _decode(data, source)
    root = _compose(text, source)
    values, lines = _Builder(source).build(root)
    records = _read_recorded(values, lines, source)
    spec = _validate(_with_records(values, records), lines, source)
    problems = _sorted([dataclasses.replace(p, file=source) for p in checks.physical_checks(spec, lines)])
    for r in records:  # after the spec's own problems: these are located in the data files
        problems += recorded.limit_problems(r.data, max_angle_deg=spec.limits.max_steering_wheel_angle_deg,
                                            max_rate_degps=spec.limits.max_steering_wheel_rate_degps,
                                            file=r.file, key_path=r.key_path)
    if problems:
        raise SpecError(problems)
    warnings = tuple(dataclasses.replace(p, file=source) for p in checks.plausibility_warnings(spec, lines))
    return LoadedSpec(spec=spec, source_name=source, sha256=sha256, lines=types.MappingProxyType(lines),
                      warnings=warnings)


def _decode(data: bytes, source: str) -> str:
    if len(data) > MAX_FILE_BYTES:
        _fail(source, f"the file is larger than {MAX_FILE_BYTES} bytes (1 MiB); a spec is a few kB: is this the right file?")
    if b"\x00" in data:
        # UTF-16/32 text also lands here; YAML allows it, but we read UTF-8 only.
        _fail(source, "binary data (NUL bytes), not a YAML text file (if it is UTF-16 text, save it as UTF-8)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        _fail(source, f"not UTF-8 text: invalid byte 0x{data[e.start]:02x}", line=line)
    return text.removeprefix("\ufeff")


def _compose(text: str, source: str) -> yaml.Node:
    try:
        root = yaml.compose(text, Loader=_Loader)
    except yaml.MarkedYAMLError as e:
        _fail(source, _syntax_message(e, text), line=_mark_line(e.problem_mark), column=_mark_column(e.problem_mark))
    except yaml.reader.ReaderError as e:
        # Control characters; ``position`` is a character index into ``text``.
        pos = e.position
        line = text.count("\n", 0, pos) + 1
        column = pos - (text.rfind("\n", 0, pos) + 1) + 1
        _fail(source, f"invalid YAML: unacceptable character #x{e.character:04x} (control characters are not allowed)",
              line=line, column=column)
    except yaml.YAMLError as e:  # pragma: no cover - every PyYAML error is one of the above
        _fail(source, f"invalid YAML: {e}")
    except RecursionError:  # pure-Python composer without libyaml on absurd nesting
        _fail(source, "invalid YAML: nested too deeply")
    if root is None:
        _fail(source, "the file is empty (a spec is a mapping: schema_version, name, vehicle, ...; "
                      "`rolldesign init` writes a commented example)")
    if not isinstance(root, yaml.MappingNode) or root.tag != _MAP:
        kind = _node_kind(root)
        if root.tag not in (_MAP, _SEQ, _STR, _INT, _FLOAT, _BOOL, _NULL, _TIMESTAMP):
            # `!!python/object/apply:os.system {...}` is a mapping too: say why it is not one of ours.
            kind += f" tagged {_show_tag(root.tag)!r} (YAML tags are not allowed; they are never executed)"
        _fail(source, f"the top level must be a mapping of keys (schema_version, name, vehicle, ...), "
                      f"got {kind}", line=_mark_line(root.start_mark))
    return root


def _syntax_message(e: yaml.MarkedYAMLError, text: str) -> str:
    msg = f"YAML syntax error: {e.problem}"
    if e.context:
        where = ""
        if e.context_mark is not None and (e.context_mark.line, e.context_mark.column) != (
            getattr(e.problem_mark, "line", None), getattr(e.problem_mark, "column", None)
        ):
            where = f" at line {e.context_mark.line + 1}, column {e.context_mark.column + 1}"
        msg += f" ({e.context}{where})"
    mark = e.problem_mark
    if mark is not None and 0 <= mark.index < len(text) and text[mark.index] == "\t":
        msg += "; tabs cannot indent YAML, use spaces"
    return msg


def _mark_line(mark: yaml.Mark | None) -> int | None:
    return None if mark is None else mark.line + 1


def _mark_column(mark: yaml.Mark | None) -> int | None:
    return None if mark is None else mark.column + 1


def _node_kind(node: yaml.Node) -> str:
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    return f"a scalar ({clip(node.value, quoted=True)})"


def _show_tag(tag: str) -> str:
    return "!!" + tag[len(_TAG_PREFIX):] if tag.startswith(_TAG_PREFIX) else tag


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    # Keys that read as identifiers join with a dot; anything else is quoted so paths stay
    # unambiguous (a maneuver named "a.b" must not look like two keys).
    seg = key if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_\-]*", key) else f"[{key!r}]"
    if not path:
        return seg
    return f"{path}{seg}" if seg.startswith("[") else f"{path}.{seg}"


class _Builder:
    """Walks a composed node tree into dicts, tuples and scalars, recording lines and problems."""

    def __init__(self, source: str):
        self.source = source
        self.lines: dict[str, int] = {}
        self.problems: list[Problem] = []
        self.count = 0
        self._scalars = _Loader("")  # a SafeConstructor, used only for its scalar converters

    def build(self, root: yaml.MappingNode) -> tuple[dict, dict[str, int]]:
        values = self._value(root, "", 0, set())
        if self.problems:
            raise SpecError(_sorted(self.problems))
        return values, self.lines

    def _problem(self, message: str, path: str, node: yaml.Node) -> None:
        self.problems.append(Problem(message, path=path, file=self.source, line=node.start_mark.line + 1))

    def _value(self, node: yaml.Node, path: str, depth: int, active: set[int]) -> object:
        self.count += 1
        if self.count > MAX_NODES:
            # Stop at once: continuing an alias bomb is what we must not do.
            raise SpecError([Problem(
                f"the document expands to more than {MAX_NODES} values (after expanding aliases); "
                f"a spec has at most a few thousand: are aliases nested to blow it up?",
                path=path, file=self.source, line=node.start_mark.line + 1)])
        if depth > MAX_DEPTH:
            raise SpecError([Problem(f"nested more than {MAX_DEPTH} levels deep; the schema has at most 4",
                                     path=path, file=self.source, line=node.start_mark.line + 1)])
        if id(node) in active:
            # An anchor used inside itself (`a: &x [*x]`): the expansion would never end.
            raise SpecError([Problem("recursive alias: an anchor is used inside its own value",
                                     path=path, file=self.source, line=node.start_mark.line + 1)])
        if isinstance(node, yaml.ScalarNode):
            return self._scalar(node, path)
        active.add(id(node))
        try:
            if isinstance(node, yaml.SequenceNode):
                if node.tag != _SEQ:
                    self._bad_tag(node, path)
                    return None
                items = []
                for i, item in enumerate(node.value):
                    p = _join(path, i)
                    self.lines.setdefault(p, item.start_mark.line + 1)
                    items.append(self._value(item, p, depth + 1, active))
                return tuple(items)
            if node.tag != _MAP:
                self._bad_tag(node, path)
                return None
            return self._mapping(node, path, depth, active)
        finally:
            active.discard(id(node))

    def _mapping(self, node: yaml.MappingNode, path: str, depth: int, active: set[int]) -> dict:
        out: dict[str, object] = {}
        first_line: dict[str, int] = {}
        for key_node, value_node in node.value:
            key = self._key(key_node, path)
            if key is None:
                continue
            line = key_node.start_mark.line + 1
            p = _join(path, key)
            if key in first_line:
                self._problem(f"duplicate key {clip(key, quoted=True)} (first at line {first_line[key]}, "
                              f"again at line {line}); each key may appear once", p, key_node)
                continue
            first_line[key] = line
            # setdefault: through an alias the same path may be walked again; the first
            # (outermost) occurrence is the one to point at.
            self.lines.setdefault(p, line)
            out[key] = self._value(value_node, p, depth + 1, active)
        return out

    def _key(self, node: yaml.Node, path: str) -> str | None:
        if not isinstance(node, yaml.ScalarNode):
            self._problem(f"keys must be plain strings, got {_node_kind(node)} as a key", path, node)
            return None
        if node.tag == _MERGE:
            self._problem("merge keys ('<<') are not supported; write the keys out", path, node)
            return None
        if node.tag == _STR:
            return node.value
        if node.tag in (_INT, _FLOAT, _BOOL, _NULL, _TIMESTAMP):
            try:
                value = node.value if node.tag == _TIMESTAMP else self._construct(node)
            except (ValueError, yaml.YAMLError):
                value = node.value
            self._problem(f"keys must be strings, got {_show_typed(value)} as a key (from "
                          f"{clip(node.value, quoted=True)}); quote it if it is meant as text: '{clip(node.value)}'",
                          _join(path, node.value), node)
            return None
        self._bad_tag(node, path)
        return None

    def _construct(self, node: yaml.ScalarNode) -> object:
        """The value of a null, bool, int or float scalar, by the SafeConstructor's converters for
        the standard scalar tags only (they read node.value; nothing else of PyYAML's construction
        machinery is reached). Raises ValueError (or a YAMLError) on text that does not parse."""
        tag = node.tag
        if tag == _NULL:
            return None
        if tag == _BOOL:
            return self._scalars.construct_yaml_bool(node)
        if tag == _INT:
            return self._scalars.construct_yaml_int(node)
        return self._scalars.construct_yaml_float(node)

    def _scalar(self, node: yaml.ScalarNode, path: str) -> object:
        tag = node.tag
        if tag in (_STR, _TIMESTAMP):
            return node.value
        if tag not in (_NULL, _BOOL, _INT, _FLOAT):
            self._bad_tag(node, path)
            return None
        if tag in (_INT, _FLOAT):
            why = self._number_form_problem(node)
            if why is None and tag == _INT and len(node.value.lstrip("+-")) > _MAX_DOUBLE_DIGITS:
                # Before int(): Python refuses to parse more than 4300 digits (and so does the range).
                why = _out_of_range(node.value)
            if why is not None:
                self._problem(why, path, node)
                return None
        try:
            value = self._construct(node)
        except (ValueError, yaml.YAMLError):
            # An explicit tag on text that does not parse (`!!int abc`).
            self._problem(f"{clip(node.value, quoted=True)} is not a valid {_show_tag(tag)}", path, node)
            return None
        if tag == _INT and abs(value) > sys.float_info.max:
            self._problem(_out_of_range(node.value), path, node)
            return None
        return value

    def _number_form_problem(self, node: yaml.ScalarNode) -> str | None:
        """Why a number is written in a form a spec does not take, and what to write; or None.

        A spec takes plain decimal numbers and scientific notation (``_DECIMAL``). YAML 1.1 (what
        PyYAML implements) also reads hex ``0x514``, binary ``0b...``, octal ``02424``, ``_``
        separators ``1_300`` and base 60 ``21:40`` as numbers, all of them 1300: in a physical spec
        each is far more likely a typo or a surprise than meant (YAML 1.2 reads most as text, and
        a leading zero silently changes the value), so each is refused with its decimal spelling.
        """
        text = node.value
        octal = node.tag == _INT and _OCTAL.fullmatch(text) is not None
        if not octal and (_DECIMAL.fullmatch(text) or (node.tag == _FLOAT and _INF_NAN.fullmatch(text))):
            return None
        shown = clip(text)
        rule = "a spec takes plain decimal numbers and scientific notation (1300, 0.85, 1.5e-3)"
        reading = self._reading(node)
        if octal:
            sign = "-" if text.startswith("-") else ""
            decimal = clip(sign + (text.lstrip("+-").replace("_", "").lstrip("0") or "0"))
            v12 = "" if "_" in text else f", while YAML 1.2 reads {decimal}"
            read = f" ({shown} = {reading}{v12})" if reading is not None else ""
            alt = f" (or {reading} if octal was meant)" if reading is not None and reading != decimal else ""
            return f"a leading zero makes YAML 1.1 read an integer as octal{read}; {rule}: write {decimal}{alt}"
        body = text.lstrip("+-").lower()
        value = f" ({reading})" if reading is not None else ""
        write = f"write {reading}" if reading is not None else "write it in decimal"
        if body.startswith("0x"):
            return f"{shown} is a hexadecimal number{value}; {rule}: {write}"
        if body.startswith("0b"):
            return f"{shown} is a binary number{value}; {rule}: {write}"
        if ":" in text:
            read = f"YAML 1.1 reads it as {reading}" if reading is not None else "YAML 1.1 reads it as a number"
            return (f"{shown} is a base-60 (sexagesimal) number like a time of day: {read}, YAML 1.2 as text; "
                    f"{rule}: {write} if that is what you meant (a time or a ratio must be converted to the key's unit)")
        if "_" in text:
            plain = text.replace("_", "")
            if _DECIMAL.fullmatch(plain):
                write = f"write {clip(plain)}"
            return (f"{shown} has '_' digit separators, which YAML 1.1 drops and YAML 1.2 reads as text; "
                    f"{rule}: {write}")
        return f"{shown} is not a plain decimal number; {rule}: {write}"  # pragma: no cover - YAML 1.1 has no other

    def _reading(self, node: yaml.ScalarNode) -> str | None:
        """The value YAML 1.1 gives a number, as decimal text (clipped); None if it does not parse."""
        try:
            value = self._construct(node)
            return clip(repr(value) if isinstance(value, float) else str(value))
        except (ValueError, yaml.YAMLError):  # text that does not parse, or an int beyond 4300 digits
            return None

    def _bad_tag(self, node: yaml.Node, path: str) -> None:
        self._problem(f"YAML tag {_show_tag(node.tag)!r} is not allowed (a spec holds plain mappings, lists, "
                      f"strings, numbers, booleans and null; tags are never executed)", path, node)


# The largest double, 1.797...e308, has 309 digits: an integer with more cannot be a spec's number.
_MAX_DOUBLE_DIGITS = len(str(int(sys.float_info.max)))


def _out_of_range(text: str) -> str:
    return (f"must be at most {sys.float_info.max!r} in magnitude (the largest double; rolldesign computes "
            f"in doubles), got {clip(text)}")


# --------------------------------------------------------------------------- recorded steering files
def _filled_keys(model: type[BaseModel]) -> tuple[str, ...]:
    return tuple(name for name, f in model.model_fields.items() if (f.json_schema_extra or {}).get(LOADER_FILLED))


_RECORDED_FILLED = _filled_keys(Recorded)


@dataclass(frozen=True)
class _Record:
    """One recorded maneuver's samples, and where they came from (for messages)."""

    name: str  # the maneuver's key in `maneuvers`
    key_path: str  # maneuvers.<name>.file
    file: str  # the data file's path as shown: the spec's directory joined with `file`
    data: recorded.RecordedData


def _read_recorded(values: dict, lines: Mapping[str, int], source: str) -> list[_Record]:
    """Read and parse the file of every ``recorded`` maneuver; every problem of every file at once.

    A maneuver whose ``file`` is missing or not a string is skipped: the schema reports it.
    """
    maneuvers = values.get("maneuvers")
    if not isinstance(maneuvers, dict):
        return []
    out: list[_Record] = []
    problems: list[Problem] = []
    for name, m in maneuvers.items():
        if not isinstance(m, dict) or m.get("type") != "recorded":
            continue
        base = _join("maneuvers", name)
        for key in _RECORDED_FILLED:
            if key in m:
                path = _join(base, key)
                problems.append(Problem(f"{key!r} is not written in a spec: rolldesign fills it in (the samples "
                                        f"from `file`, the full scale from limits.max_steering_wheel_angle_deg); "
                                        f"remove {key!r}", path=path, file=source, line=lines.get(path)))
        rel = m.get("file")
        if isinstance(rel, str) and rel:
            got = _read_one(name, rel, _join(base, "file"), lines, source)
            if isinstance(got, _Record):
                out.append(got)
            else:
                problems.extend(got)
    if problems:
        raise SpecError(problems)
    return out


def _read_one(name: str, rel: str, key_path: str, lines: Mapping[str, int], source: str) -> _Record | list[Problem]:
    """The record of maneuver ``name``, whose ``file`` (at ``key_path``) is ``rel``; or its problems.
    Problems with the reference are located in the spec, problems inside the file in the file."""

    def bad(message: str) -> list[Problem]:
        return [Problem(message, path=key_path, file=source, line=lines.get(key_path))]

    if posixpath.isabs(rel) or re.match(r"[A-Za-z]:", rel) or rel.startswith("\\"):
        return bad(f"must be a path relative to the spec's directory (a spec and its recorded files move "
                   f"together), got {rel!r}")
    if "\\" in rel:
        return bad(f"separate directories with '/' (the spec must read the same on every system), got {rel!r}")
    if "\x00" in rel:
        return bad("the path contains a NUL character")
    kind = posixpath.splitext(rel)[1].lower()
    if kind not in (".csv", ".json"):
        return bad(f"must name a .csv or .json file (the extension chooses the format), got {rel!r}")
    spec_dir = os.path.dirname(source)
    shown = os.path.join(spec_dir, rel) if spec_dir else rel
    data = _read_data_file(shown)
    if isinstance(data, str):
        if data == "no such file":
            where = f"the spec's directory {spec_dir!r}" if spec_dir else "the spec's directory, here '.'"
            data += f" (the path is relative to {where})"
        return bad(f"{shown}: {data}")
    got = recorded.parse_recorded(data, kind=kind[1:], file=shown, key_path=key_path)
    return got if isinstance(got, list) else _Record(name=name, key_path=key_path, file=shown, data=got)


def _read_data_file(path: str) -> bytes | str:
    """The bytes of a recorded steering file (at most ``recorded.MAX_BYTES + 1``), or why not.

    Opened non-blocking and checked with fstat before anything is read: a FIFO with no writer, a
    terminal or a device named by mistake is refused at once instead of blocking the run or
    streaming without end (/dev/zero).
    """
    flags = os.O_RDONLY
    for extra in ("O_NONBLOCK", "O_NOCTTY", "O_CLOEXEC", "O_BINARY"):
        flags |= getattr(os, extra, 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        return "no such file"
    except IsADirectoryError:
        return "is a directory, not a recorded steering file"
    except PermissionError:
        return "cannot read the file: permission denied"
    except OSError as e:
        return f"cannot read the file: {e.strerror or e}"
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            return "is a directory, not a recorded steering file"
        if not stat.S_ISREG(mode):
            return "is not a regular file (a FIFO, device or socket); name a .csv or .json file"
        chunks: list[bytes] = []
        left = recorded.MAX_BYTES + 1  # one byte past the cap says "too large" without trusting st_size
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError as e:
        return f"cannot read the file: {e.strerror or e}"
    finally:
        os.close(fd)


def _with_records(values: dict, records: list[_Record]) -> dict:
    """``values`` with each recorded maneuver's samples (and the amplitude they play at as
    recorded, ``limits.max_steering_wheel_angle_deg``) filled in; the input is not changed."""
    if not records:
        return values
    out = dict(values)
    maneuvers = out["maneuvers"] = dict(out["maneuvers"])
    limits = values.get("limits")
    full_scale = limits.get("max_steering_wheel_angle_deg") if isinstance(limits, dict) else None
    for r in records:
        m = maneuvers[r.name] = dict(maneuvers[r.name])
        m["t_s"], m["steering_wheel_deg"] = r.data.t_s, r.data.steering_wheel_deg
        # Only a number: anything else is a schema error of `limits`, and the missing key here is
        # then dropped as its echo (_is_loader_filled).
        if isinstance(full_scale, (int, float)) and not isinstance(full_scale, bool):
            m["full_scale_deg"] = full_scale
    return out


# --------------------------------------------------------------------------- schema errors
def _validate(values: dict, lines: Mapping[str, int], source: str) -> Spec:
    found: dict[str, Problem] = {}
    _field_name_keys(values, Spec, "", lines, source, found)
    try:
        spec = Spec.model_validate(values)
    except ValidationError as exc:
        errs = exc.errors(include_url=False)
        # Keys the loader fills in fail only as an echo of another problem (their file or the
        # steering limit is wrong, and that is reported); never drop every error, though.
        kept = [e for e in errs if not _is_echo(e) and not _is_loader_filled(e)] or list(errs)
        problems = [_translate(err, values, lines, source) for err in kept]
        problems += [p for path, p in found.items() if path not in {q.path for q in problems}]
        raise SpecError(_sorted(problems)) from None
    if found:
        raise SpecError(_sorted(list(found.values())))
    return spec


def _field_name_keys(value: object, tp: object, path: str, lines: Mapping[str, int], source: str,
                     out: dict[str, Problem]) -> None:
    """Keys written as a field's Python name where the spec's key is its alias (``from_`` for
    ``from``), into ``out`` by key path. The model accepts both (``populate_by_name``, so code can
    write ``AxisRange(from_=...)``); a spec file takes only the documented key."""
    tp = _unwrap(tp)
    origin = typing.get_origin(tp)
    if _is_leaf(tp):
        return
    if _is_union(tp):
        for member in typing.get_args(tp):
            if member is not type(None):
                _field_name_keys(value, member, path, lines, source, out)
        return
    if _is_model(tp) and isinstance(value, dict):
        fields = {(f.alias or name): f for name, f in tp.model_fields.items()}
        for key, v in value.items():
            p = _join(path, key)
            field = fields.get(key)
            if field is None and key in tp.model_fields and tp.model_fields[key].alias:
                alias = tp.model_fields[key].alias
                out.setdefault(p, Problem(
                    f"unknown key {key!r}: write {alias!r} ({key!r} is this key's name inside rolldesign's Python "
                    f"code, not a spec key)", path=p, file=source, line=lines.get(p)))
                field = tp.model_fields[key]
            if field is not None:
                _field_name_keys(v, field.annotation, p, lines, source, out)
        return
    if origin is dict and isinstance(value, dict):
        for key, v in value.items():
            _field_name_keys(v, typing.get_args(tp)[1], _join(path, key), lines, source, out)
    elif origin is tuple and isinstance(value, tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and _is_leaf(args[0]):
            return  # numbers (200000 recorded samples, say): nothing inside
        for i, v in enumerate(value):
            item = args[0] if len(args) == 2 and args[1] is Ellipsis else (args[i] if i < len(args) else None)
            if item is not None:
                _field_name_keys(v, item, _join(path, i), lines, source, out)


def _is_leaf(tp: object) -> bool:
    """The type holds no keys: a number, a string, a literal (not a model, union, dict or tuple)."""
    tp = _unwrap(tp)
    return not (_is_union(tp) or _is_model(tp) or typing.get_origin(tp) in (dict, tuple))


def _is_echo(err: Mapping) -> bool:
    """A length error that only echoes failed items (pydantic counts items *after* validation:
    four poles with one bad item are "at least 4 items, not 0"); the item errors say it all."""
    value = err.get("input")
    ctx = err.get("ctx") or {}
    if err["type"] == "too_short" and isinstance(value, tuple):
        return len(value) >= ctx.get("min_length", 0)
    if err["type"] == "too_long" and isinstance(value, tuple):
        return len(value) <= ctx.get("max_length", len(value))
    return False


def _is_loader_filled(err: Mapping) -> bool:
    """The error is at (or inside) a key that the loader fills in (``spec.LOADER_FILLED``)."""
    tp: object | None = Spec
    for seg in err["loc"]:
        inner = _unwrap(tp)
        if _is_model(inner) and isinstance(seg, str) and seg in inner.model_fields and \
                (inner.model_fields[seg].json_schema_extra or {}).get(LOADER_FILLED):
            return True
        tp = _step(tp, seg)
        if tp is None:
            return False
    return False


def _translate(err: Mapping, values: dict, lines: Mapping[str, int], source: str) -> Problem:
    """One pydantic error -> one Problem with our key path, line and message."""
    kind = err["type"]
    raw = tuple(err["loc"])
    segs = _clean_loc(raw, values, kind)
    value = err.get("input")
    ctx = err.get("ctx") or {}
    message = _message(kind, raw, segs, value, ctx, err.get("msg", ""))
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        # Point at the discriminator key (`maneuvers.step.type`), not at the whole mapping.
        segs = segs + [ctx.get("discriminator", "'type'").strip("'")]
    path = ""
    for s in segs:
        path = _join(path, s)
    return Problem(message, path=path, file=source, line=checks.line_of(lines, path))


def _clean_loc(loc: tuple, values: object, kind: str) -> list[str | int]:
    """Drop pydantic's union tags (``list``/``range`` of an axis, ``elk`` of a maneuver) from a loc.

    A segment is kept only if it is a key (index) of the value actually at that place in the
    input, or the name of a missing key; anything else is a tag pydantic inserted. Following
    the data is exact where a list of known tag names would guess.
    """
    out: list[str | int] = []
    cur = values
    for i, seg in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(cur, dict) and isinstance(seg, str) and seg in cur:
            out.append(seg)
            cur = cur[seg]
        elif isinstance(cur, tuple) and isinstance(seg, int) and 0 <= seg < len(cur):
            out.append(seg)
            cur = cur[seg]
        elif last and kind == "missing" and isinstance(cur, dict):
            out.append(seg)
        # (a missing item of a fixed-length tuple keeps the tuple's path: the message names it)
        # else: a tag; stay on the same value
    return out


# -- the schema types, followed along a raw loc (tags included) to learn the allowed keys,
#    literal values and discriminator tags at a place.
def _unwrap(tp: object) -> object:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _is_union(tp: object) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _is_model(tp: object) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _member_tags(member: object) -> tuple[str, ...]:
    if typing.get_origin(member) is typing.Annotated:
        tags = tuple(m.tag for m in typing.get_args(member)[1:] if hasattr(m, "tag"))
        if tags:
            return tags
    inner = _unwrap(member)
    if _is_model(inner) and "type" in inner.model_fields:
        tp = _unwrap(inner.model_fields["type"].annotation)
        if typing.get_origin(tp) is typing.Literal:
            return tuple(str(a) for a in typing.get_args(tp))
    return ()


def _step(tp: object, seg: str | int) -> object | None:
    tp = _unwrap(tp)
    if _is_union(tp):
        members = [m for m in typing.get_args(tp) if m is not type(None)]
        for m in members:
            if seg in _member_tags(m):
                return m  # the segment was this member's tag: consumed
        return _step(members[0], seg) if len(members) == 1 else None
    if _is_model(tp):
        for name, field in tp.model_fields.items():
            if seg in (name, field.alias):
                return field.annotation
        return None
    origin = typing.get_origin(tp)
    if origin is dict and isinstance(seg, str):
        return typing.get_args(tp)[1]
    if origin is tuple and isinstance(seg, int):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        return args[seg] if seg < len(args) else None
    return None


def _type_at(loc: tuple) -> object | None:
    tp: object | None = Spec
    for seg in loc:
        tp = _step(tp, seg)
        if tp is None:
            return None
    tp = _unwrap(tp)
    if _is_union(tp):
        members = [m for m in typing.get_args(tp) if m is not type(None)]
        if len(members) == 1:
            tp = _unwrap(members[0])
    return tp


def _allowed_keys(loc: tuple) -> list[str]:
    tp = _type_at(loc)
    if _is_model(tp):
        return [field.alias or name for name, field in tp.model_fields.items()
                if not (field.json_schema_extra or {}).get(LOADER_FILLED)]
    return []


def _choices(values: typing.Iterable[object]) -> str:
    return ", ".join(_show(v) for v in values)


def _suggest(word: str, options: typing.Sequence[str]) -> str:
    match = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


# -- value rendering: YAML spelling, so the user recognises what they wrote.
def _show(v: object) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return clip(v, quoted=True)
    if isinstance(v, (int, float)):
        # As written: 2.0 stays 2.0 (it matters for "must be an integer"); a long integer is clipped
        # (the builder keeps integers within the range of a double, at most 309 digits).
        return clip(repr(v))
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, (tuple, list)):
        return "a list"
    return repr(v)  # pragma: no cover - the builder makes nothing else


def _show_typed(v: object) -> str:
    """A value with its YAML kind, for type errors: ``'abc' (a string)``, ``true (a boolean)``."""
    if v is None:
        return "null (an empty value)"
    if isinstance(v, bool):
        return f"{_show(v)} (a boolean)"
    if isinstance(v, str):
        return f"{_show(v)} (a string)"
    if isinstance(v, int):
        return f"{_show(v)} (an integer)"
    if isinstance(v, float):
        return f"{_show(v)} (a number)"
    return _show(v)


def _num(x: object) -> str:
    """A number as the user would write it: ``100000`` not ``100000.0`` for a bound, ``inf``."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


_BOUNDS = {
    "greater_than": (">", "gt"),
    "greater_than_equal": (">=", "ge"),
    "less_than": ("<", "lt"),
    "less_than_equal": ("<=", "le"),
}

_TYPE_NAMES = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "bool_type": "true or false",
    "bool_parsing": "true or false",
    "string_type": "a string",
    "tuple_type": "a list",
    "list_type": "a list",
    "dict_type": "a mapping",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
}


def _message(kind: str, raw: tuple, segs: list, value: object, ctx: Mapping, fallback: str) -> str:
    if kind in _BOUNDS:
        op, key = _BOUNDS[kind]
        name = next((s for s in reversed(segs) if isinstance(s, str)), "")
        bound = ctx.get(key)
        if name.endswith("_mps") and op in ("<", "<=") and isinstance(value, (int, float)) \
                and isinstance(bound, (int, float)) and abs(value) < 1e300:  # a speed above its cap: km/h too
            return (f"must be {op} {_num(bound)} m/s ({checks.kmh(bound)} km/h), got {_show(value)} m/s "
                    f"({checks.kmh(value)} km/h){checks.speed_hint(value, bound)}")
        return f"must be {op} {_num(bound)}, got {_show(value)}"
    if kind == "finite_number":
        return f"must be finite, got {_show(value)}"
    if kind == "missing":
        if raw and isinstance(raw[-1], int):
            # A fixed-length list (a [re, im] pole) with too few items.
            return f"too few items: item [{raw[-1]}] is missing"
        return "required key missing"
    if kind == "extra_forbidden":
        key = str(raw[-1])
        allowed = _allowed_keys(raw[:-1])
        hint = _suggest(key, allowed)
        if not hint and allowed:
            hint = f" (allowed here: {_choices(allowed)})"
        return f"unknown key {clip(key, quoted=True)}{hint}"
    if kind == "literal_error":
        if segs == ["schema_version"]:
            return f"unsupported schema version {_show(value)}; this rolldesign reads schema_version 1"
        tp = _type_at(raw)
        options = typing.get_args(tp) if typing.get_origin(tp) is typing.Literal else ()
        if len(options) == 1:
            return f"must be {_show(options[0])}, got {_show(value)}"
        if options:
            hint = _suggest(value, [str(o) for o in options]) if isinstance(value, str) else ""
            return f"must be one of {_choices(options)}, got {_show(value)}{hint}"
        return f"must be {ctx.get('expected', '?')}, got {_show(value)}"
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tp = _type_at(raw)
        tags = [t for m in typing.get_args(tp) for t in _member_tags(m)] if _is_union(tp) else []
        expected = _choices(tags) if tags else ctx.get("expected_tags", "?")
        if kind == "union_tag_not_found":
            return f"required key missing (one of {expected})"
        tag = ctx.get("tag", "")
        return f"must be one of {expected}, got {_show(tag)}{_suggest(tag, tags)}"
    if kind == "tuple_type" and raw and raw[-1] == "list" and len(segs) == 2 and segs[0] == "uncertainty":
        # The axis union sends everything that is not a mapping to its list branch.
        return f"must be a list of values or a {{from, to, step}} range, got {_show_typed(value)}"
    if kind in _TYPE_NAMES:
        return f"must be {_TYPE_NAMES[kind]}, got {_show_typed(value)}"
    if kind in ("too_short", "too_long"):
        # The count the user wrote, not pydantic's count of items that validated.
        got = len(value) if isinstance(value, (tuple, dict)) else ctx.get("actual_length")
        if kind == "too_short":
            n = ctx.get("min_length")
            return f"must have at least {n} item{'s' if n != 1 else ''}, got {got}"
        return f"must have at most {ctx.get('max_length')} items, got {got}"
    if kind == "string_too_short":
        n = ctx.get("min_length")
        return "must not be empty" if n == 1 else f"must have at least {n} characters, got {len(str(value))}"
    if kind == "string_too_long":
        return f"must have at most {ctx.get('max_length')} characters, got {len(str(value))}"
    return f"{fallback}, got {_show(value)}"


def _sorted(problems: list[Problem]) -> list[Problem]:
    # File order reads best; problems without a line (a missing top-level key) come first.
    return sorted(problems, key=lambda p: (p.line is not None, p.line or 0))

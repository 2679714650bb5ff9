"""The only module that writes files: atomic writes of emitted artifacts, and the golden check.

Writes: every file of a run is first rendered in memory (nothing is written if any stage fails),
then each is written to a temporary file in its final directory, flushed and fsynced, and only
then are all renamed into place (``os.replace`` is atomic on POSIX). Temporary files are named
``.<file>.tmp-<random>``; ones left by a killed run are removed by the next write of that
folder. Nothing is ever written outside the output directory.
"""

from __future__ import annotations

import difflib
import json
import math
import os
import re
import secrets
from dataclasses import dataclass
from pathlib import Path

from .errors import SpecError

_TMP_RE = re.compile(r"^\..+\.tmp-[0-9a-f]{16}$")


def _target(out_dir: Path, rel: str) -> Path:
    """Resolve ``rel`` under ``out_dir``, refusing anything that would land outside it."""
    base = out_dir.resolve()
    p = (base / rel).resolve()
    if base != p and base not in p.parents:
        raise SpecError(f"refusing to write {rel!r}: it resolves outside the output directory {out_dir}")
    return p


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def clean_stale_temps(folder: Path) -> None:
    """Remove temporary files a killed run left in ``folder``."""
    if folder.is_dir():
        for f in folder.iterdir():
            if _TMP_RE.match(f.name) and f.is_file():
                f.unlink(missing_ok=True)


def write_artifacts(files: dict[str, str], out_dir: Path) -> list[Path]:
    """Write ``{relative path: text}`` under ``out_dir`` atomically; returns the paths written.

    Files whose content is already identical are left untouched (their mtime too).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SpecError(f"--out {out_dir}: exists and is not a directory")
    plan = [(_target(out_dir, rel), text.encode("utf-8")) for rel, text in sorted(files.items())]
    temps: list[tuple[Path, Path]] = []
    try:
        for dest, data in plan:
            dest.parent.mkdir(parents=True, exist_ok=True)
            clean_stale_temps(dest.parent)
            if dest.is_file() and dest.read_bytes() == data:
                continue
            tmp = dest.parent / f".{dest.name}.tmp-{secrets.token_hex(8)}"
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            temps.append((tmp, dest))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        for tmp, dest in temps:
            os.replace(tmp, dest)
        for d in sorted({dest.parent for _, dest in temps}):
            _fsync_dir(d)
    except OSError as exc:
        for tmp, _ in temps:
            try:
                tmp.unlink()
            except OSError:
                pass
        raise SpecError(f"cannot write artifacts under {out_dir}: {exc.strerror or exc}") from exc
    return [dest for _, dest in temps]


# --------------------------------------------------------------------------- golden check
@dataclass(frozen=True)
class Stale:
    """A generated file that does not match what the spec produces."""

    rel: str
    reason: str  # "missing" | "differs"
    diff: str  # unified diff, truncated


_NUM_RE = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?f?")


def _json_close(a, b, rtol: float) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=rtol, abs_tol=0.0) or a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_json_close(a[k], b[k], rtol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_json_close(x, y, rtol) for x, y in zip(a, b))
    return a == b


def _text_close(a: str, b: str, rtol: float) -> bool:
    """Equal up to numbers within ``rtol`` (C header); the non-numeric text must be identical."""
    if _NUM_RE.sub("#", a) != _NUM_RE.sub("#", b):
        return False
    na, nb = _NUM_RE.findall(a), _NUM_RE.findall(b)
    for x, y in zip(na, nb):
        if x == y:
            continue
        fx, fy = float(x.rstrip("f")), float(y.rstrip("f"))
        if not math.isclose(fx, fy, rel_tol=rtol, abs_tol=0.0):
            return False
    return True


def _same(rel: str, expected: str, actual: str, rtol: float) -> bool:
    if expected == actual:
        return True
    if rtol <= 0:
        return False
    if rel.endswith(".json"):
        try:
            return _json_close(json.loads(expected), json.loads(actual), rtol)
        except ValueError:
            return False
    return _text_close(expected, actual, rtol)


def check_artifacts(files: dict[str, str], out_dir: Path, *, rtol: float = 0.0, max_diff_lines: int = 40) -> list[Stale]:
    """Compare ``files`` with what is on disk under ``out_dir``; read-only."""
    stale = []
    for rel, expected in sorted(files.items()):
        p = _target(Path(out_dir), rel)
        if not p.is_file():
            stale.append(Stale(rel, "missing", ""))
            continue
        try:
            actual = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            stale.append(Stale(rel, "differs", f"(unreadable: {exc})"))
            continue
        if _same(rel, expected, actual, rtol):
            continue
        diff = list(
            difflib.unified_diff(
                actual.splitlines(), expected.splitlines(),
                fromfile=f"{rel} (on disk)", tofile=f"{rel} (from spec)", lineterm="", n=1,
            )
        )
        if len(diff) > max_diff_lines:
            diff = diff[:max_diff_lines] + [f"... ({len(diff) - max_diff_lines} more diff lines)"]
        stale.append(Stale(rel, "differs", "\n".join(diff)))
    return stale

"""The only module that writes files (the last stage of the pipeline): all-or-nothing writes of the
emitted artifacts under ``--out``, and the read-only golden-file comparison of ``rolldesign check``.

What a write guarantees
-----------------------
The emitters give ``{"N/N.h": text, "N/N.c": text, "N/N.json": text, "N/N.a2l": text}`` (no ``N/N.c``
with ``output.c_layout: header_only``). The files of a spec form a *unit*, the
directory ``OUT/N``; a reader (firmware build, ``check``, a person) sees either the previous unit
or the new one, all files from the same run, never one new and one old, and never a half-written
file. A SIGKILL at any instant leaves the previous artifacts intact, and everything a killed run
wrote is unnamed and vanishes with it, except inside one short window of about ten syscalls (below).

How (Linux; the choice and the alternatives)
--------------------------------------------
1. Prepare, outside any name: every changed file is written to an ``O_TMPFILE`` in ``OUT``,
   an inode with no directory entry, and fsynced. A process killed here leaves nothing behind.
   This is the slow part (rendering is already done; this is I/O and fsync).
2. Commit, per unit (the window): ``mkdir OUT/.N.new-<random>``; link the prepared inodes into
   it (``linkat`` of ``/proc/self/fd/<fd>``), hard-link the files of the old ``OUT/N`` whose
   content is unchanged (they keep their inode and mtime) and any other file a user put there;
   fsync it; then swap it with ``OUT/N`` in one ``renameat2(RENAME_EXCHANGE)``: that single
   syscall is the switch from the old pair to the new pair. The old directory, now named
   ``.N.new-<random>``, is emptied and removed.
   A run of several units stages every unit (the mkdir, links and fsyncs: what can fail) before
   it swaps the first, so a failure while staging changes no unit; if a swap still fails, the
   units already swapped are swapped back (one more exchange each), and only if that fails too
   does the error list which units are new and which old (issue 16). A SIGINT handler can ask
   ``defer_interrupt`` to hold Ctrl-C from the first swap to the last.

Why a swapped directory and not the alternatives: two ``rename`` calls (header, then JSON) are
each atomic, but a kill between them leaves a new header beside an old JSON; a manifest naming
the current pair would need every reader (a C build) to go through it; a symlink flipped between
versioned directories would put symlinks and version directories into a committed
``generated/``. Exchanging the directory keeps the layout plain and makes the pair switch one
syscall. ``linkat`` cannot replace an existing name and ``rename`` cannot take an unnamed inode,
so no scheme on POSIX can publish new content without it having a name for a moment: here that
name is the staging directory, it exists only for the ~10 syscalls of step 2 (no data is written
or fsynced inside it except the directory itself), and a run killed inside it leaves
``.N.new-<random>`` (part of the new pair being linked, or of the old one being removed) while
``OUT/N`` holds a complete pair, old or new.
The next write of ``OUT`` removes such leftovers (``.N.new-*``, ``.N.old-*``, ``.F.tmp-*``).

Fallbacks (each keeps "never a half-written or mixed pair"): without ``O_TMPFILE`` (other
kernels, file systems without it, ``/proc`` not mounted) the files are written as named files
directly into the staging directory, which then exists for the whole write; without
``RENAME_EXCHANGE`` (macOS uses ``renameatx_np(RENAME_SWAP)``; elsewhere) the old directory is
renamed to ``.N.old-<random>`` and the staging directory to ``N``: a kill between the two leaves
no ``N`` but a complete ``.N.old-*``, which the next write renames back before anything else.
A unit that is a single file (``rolldesign init``) is an ``O_TMPFILE`` linked as
``.F.tmp-<random>`` and renamed over ``F`` (the window is those two syscalls). Platforms without
directory file descriptors (Windows) write named temporaries and ``os.replace`` them per file:
each file is atomic, the pair is not.

Paths
-----
``--out`` may be anywhere (it is created if missing; if it is a symlink, the user named it and
it is followed). Below it, nothing is followed: every operation is relative to a descriptor of
``OUT`` (``*at`` syscalls), a unit directory that is a symlink is refused, an artifact that is a
symlink is replaced (not written through), and relative paths are one or two plain name
components. Nothing is ever written outside ``OUT``. Two runs writing the same ``OUT`` at the
same time are not supported (the later one may remove the earlier one's staging directory; the
earlier then fails with an error, leaving a complete pair).
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import functools
import os
import re
import secrets
import signal
import stat
from dataclasses import dataclass, field
from pathlib import Path

from rolldesign.errors import SpecError

# Names this module gives its staging entries: ".N.new-<16 hex>", ".N.old-<16 hex>", ".F.tmp-<16 hex>".
_LEFTOVER_RE = re.compile(r"^\.(?P<unit>.+)\.(?P<kind>new|old|tmp)-[0-9a-f]{16}$", re.DOTALL)
_RENAME_EXCHANGE = 2  # linux/fs.h
_RENAME_SWAP = 2  # macOS sys/stdio.h, for renameatx_np
_O_TMPFILE = getattr(os, "O_TMPFILE", 0)
_DIR_FDS = {os.open, os.mkdir, os.rename, os.link, os.unlink, os.rmdir, os.stat} <= os.supports_dir_fd and hasattr(
    os, "O_DIRECTORY")


def _checkpoint(event: str, name: str) -> None:
    """A no-op seam between the steps of a write. The kill tests replace it (in a subprocess) to
    pause and to record how far a run got; production code never changes it.

    Events: ``cleaned`` (what earlier killed runs left in OUT is removed), ``prepare`` (before
    the data of file ``name`` is written), ``prepared`` (every unit's
    data is written, nothing named yet), ``commit`` (unit ``name`` enters its named window),
    ``swap`` (inside the window, before the exchange), ``committed`` (the window is closed).
    """


# --------------------------------------------------------------------------- Ctrl-C
# A SIGINT handler (the CLI's) must not stop a multi-unit write between its first and last swap:
# that would leave some units new and some old. ``defer_interrupt`` tells it whether a write is
# there; if so the signal is raised again as soon as the last swap is done (issue 16).
_swapping = False
_deferred = False
_committed: list[Path] = []  # the unit paths this process has committed, in order


def defer_interrupt() -> bool:
    """For a SIGINT handler: True if a write is between its first and last swap; the signal is
    then delivered again (``signal.raise_signal``) when the swaps are done, and the handler
    should return at once."""
    global _deferred
    if _swapping:
        _deferred = True
        return True
    return False


def committed_units() -> tuple[Path, ...]:
    """Every unit (``OUT/N``, or a single file) this process has committed, in order: what an
    interrupted run can say it wrote."""
    return tuple(_committed)


@contextlib.contextmanager
def _swap_phase():
    global _swapping, _deferred
    _swapping = True
    try:
        yield
    finally:
        _swapping = False
        if _deferred:
            _deferred = False
            signal.raise_signal(signal.SIGINT)


# --------------------------------------------------------------------------- planning
@dataclass
class _File:
    name: str
    data: bytes
    fd: int | None = None  # an O_TMPFILE holding ``data`` (fsynced), or None: write by name


@dataclass
class _Unit:
    """One top-level entry of OUT: a directory N holding files, or a single file."""

    name: str
    is_dir: bool
    files: list[tuple[str, bytes]]
    changed: list[_File] = field(default_factory=list)
    keep: list[str] = field(default_factory=list)  # entries of the old directory to hard-link over
    old_fd: int | None = None  # the old directory, if any
    old_mode: int = 0o755


def _check_component(rel: str, part: str) -> None:
    if part in ("", ".", "..") or "/" in part or "\\" in part or "\0" in part or _LEFTOVER_RE.match(part):
        raise SpecError(f"refusing to write {rel!r}: {part!r} is not a plain file or directory name "
                        "(artifact paths are NAME or DIR/NAME under the output directory)")


def _plan(files: dict[str, str | bytes]) -> list[_Unit]:
    units: dict[str, _Unit] = {}
    for rel in sorted(files):
        parts = rel.split("/")
        if len(parts) > 2:
            raise SpecError(f"refusing to write {rel!r}: artifact paths are NAME or DIR/NAME")
        for part in parts:
            _check_component(rel, part)
        unit = units.setdefault(parts[0], _Unit(parts[0], len(parts) == 2, []))
        if unit.is_dir != (len(parts) == 2):
            raise SpecError(f"refusing to write {rel!r}: {parts[0]!r} would be both a file and a directory")
        # Text is written as UTF-8; bytes (PNG plots of `simulate`) as they are.
        data = files[rel]
        unit.files.append((parts[-1], data if isinstance(data, bytes) else data.encode("utf-8")))
    return list(units.values())


# --------------------------------------------------------------------------- low-level helpers
def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]
    os.fsync(fd)


def _read_nofollow(name: str, dir_fd: int) -> bytes | None:
    """Content of regular file ``name`` in ``dir_fd``, or None if it is anything else."""
    try:
        # O_NONBLOCK: a FIFO someone left there must not hang the run (it is not a regular file).
        fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=dir_fd)
    except OSError as e:
        if e.errno in (errno.ELOOP, errno.ENOENT, errno.EMLINK):  # ELOOP (EMLINK on FreeBSD): a symlink
            return None
        raise
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        chunks = []
        while chunk := os.read(fd, 1 << 16):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _lstat(name: str, dir_fd: int) -> os.stat_result | None:
    try:
        return os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
    except FileNotFoundError:
        return None


def _tmpfile(dir_fd: int, data: bytes) -> int | None:
    """An unnamed, fsynced file holding ``data`` on OUT's file system, or None if unsupported."""
    if not _O_TMPFILE:
        return None
    try:
        fd = os.open(".", _O_TMPFILE | os.O_WRONLY | os.O_CLOEXEC, 0o644, dir_fd=dir_fd)
    except OSError as e:
        if e.errno in (errno.EOPNOTSUPP, errno.EISDIR, errno.EINVAL, errno.ENOENT):
            return None
        raise
    try:
        _write_all(fd, data)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _materialize(f: _File, name: str, dir_fd: int) -> None:
    """Give ``f`` the name ``name`` in ``dir_fd``: link its O_TMPFILE, or write a new file."""
    if f.fd is not None:
        try:
            # With dst_dir_fd, CPython calls linkat(AT_SYMLINK_FOLLOW), which resolves the magic link
            # to the unnamed inode (plain link() would try to link the /proc symlink itself: EXDEV).
            os.link(f"/proc/self/fd/{f.fd}", name, dst_dir_fd=dir_fd, follow_symlinks=True)
            return
        except OSError as e:
            if e.errno not in (errno.ENOENT, errno.EXDEV, errno.EPERM, errno.EOPNOTSUPP):
                raise
            # /proc not mounted, or linking refused: write the data by name instead.
    fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644, dir_fd=dir_fd)
    try:
        _write_all(fd, f.data)
    except BaseException:
        os.unlink(name, dir_fd=dir_fd)
        raise
    finally:
        os.close(fd)


@functools.lru_cache(maxsize=1)
def _swap_syscall():
    """(function, flag) swapping two names atomically: Linux renameat2, macOS renameatx_np."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
    except (OSError, TypeError):  # pragma: no cover - no C library to load (Windows)
        return None
    for symbol, flag in (("renameat2", _RENAME_EXCHANGE), ("renameatx_np", _RENAME_SWAP)):
        fn = getattr(libc, symbol, None)
        if fn is not None:
            fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            fn.restype = ctypes.c_int
            return fn, flag, ctypes.get_errno
    return None  # pragma: no cover - old C library


def _exchange(dir_fd: int, a: str, b: str) -> bool:
    """Swap the entries ``a`` and ``b`` of ``dir_fd`` in one syscall; False if unsupported."""
    sc = _swap_syscall()
    if sc is None:
        return False
    fn, flag, get_errno = sc
    if fn(dir_fd, os.fsencode(a), dir_fd, os.fsencode(b), flag) == 0:
        return True
    err = get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False  # the kernel or the file system cannot exchange
    raise OSError(err, os.strerror(err), b)


def _empty_and_remove(name: str, dir_fd: int) -> None:
    """Remove directory ``name`` of ``dir_fd`` and its files, following no symlink."""
    fd = os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dir_fd)
    try:
        try:
            for entry in os.listdir(fd):
                os.unlink(entry, dir_fd=fd)  # only files and symlinks: units never hold directories
        except PermissionError:
            # A read-only unit directory (mode 0555) keeps its mode through the swap, so the old
            # pair swapped out of it sits in a read-only directory: make it writable (it is ours:
            # _prepare checked) rather than leave one more .N.new-* behind per run (issue 16).
            os.chmod(fd, stat.S_IMODE(os.fstat(fd).st_mode) | stat.S_IRWXU)
            for entry in os.listdir(fd):
                os.unlink(entry, dir_fd=fd)
    finally:
        os.close(fd)
    os.rmdir(name, dir_fd=dir_fd)


def _fresh(unit: str, kind: str) -> str:
    return f".{unit}.{kind}-{secrets.token_hex(8)}"


def _fsync_fd(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - directories that cannot be fsynced
        pass


def clean_leftovers(out_dir: Path) -> list[str]:
    """Remove what killed runs left in ``out_dir`` (see the module docstring); returns the names.

    A ``.N.old-*`` directory whose ``N`` is missing (a run killed between the two renames of the
    fallback swap) is renamed back to ``N`` first: it holds the previous complete pair.
    """
    dfd = os.open(out_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        return _clean_leftovers(dfd)
    finally:
        os.close(dfd)


def _clean_leftovers(dfd: int) -> list[str]:
    done = []
    for name in sorted(os.listdir(dfd)):
        m = _LEFTOVER_RE.match(name)
        if not m:
            continue
        try:
            st = _lstat(name, dfd)
            if st is None:
                continue
            if m["kind"] == "old" and stat.S_ISDIR(st.st_mode) and _lstat(m["unit"], dfd) is None:
                os.rename(name, m["unit"], src_dir_fd=dfd, dst_dir_fd=dfd)
            elif stat.S_ISDIR(st.st_mode):
                _empty_and_remove(name, dfd)
            else:
                os.unlink(name, dir_fd=dfd)
        except OSError:  # not ours after all (it holds a directory), or not ours to remove
            continue
        done.append(name)
    if done:
        _fsync_fd(dfd)
    return done


# --------------------------------------------------------------------------- the two phases
def _prepare(dfd: int, unit: _Unit, out_dir: Path) -> None:
    """Find what changed in ``unit`` and write it to unnamed files (nothing named is created)."""
    where = out_dir / unit.name
    st = _lstat(unit.name, dfd)
    old: dict[str, bytes | None] = {}
    if st is not None:
        if unit.is_dir and stat.S_ISLNK(st.st_mode):  # (a symlinked single file is replaced, below)
            raise SpecError(f"refusing to write {where}: it is a symbolic link (nothing under --out is "
                            "followed); remove it, or point --out at the real directory")
        if unit.is_dir and not stat.S_ISDIR(st.st_mode):
            raise SpecError(f"cannot write {where}/: {where} exists and is not a directory")
        if not unit.is_dir and stat.S_ISDIR(st.st_mode):
            raise SpecError(f"cannot write {where}: it is a directory")
        if unit.is_dir and not os.access(unit.name, os.W_OK, dir_fd=dfd) and st.st_uid != os.geteuid():
            # The swap would work (same parent), but the old pair could then not be removed
            # from the swapped-out directory: refuse now rather than leave it behind every run.
            raise SpecError(f"cannot write {where}/: it is read-only (mode {stat.S_IMODE(st.st_mode):04o}) and "
                            "not yours, so the previous files could not be removed after the swap; make it "
                            "writable or remove it")
        if unit.is_dir:
            unit.old_fd = os.open(unit.name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dfd)
            unit.old_mode = stat.S_IMODE(st.st_mode)
            for entry in sorted(os.listdir(unit.old_fd)):
                est = os.stat(entry, dir_fd=unit.old_fd, follow_symlinks=False)
                if stat.S_ISDIR(est.st_mode):
                    raise SpecError(f"refusing to write {where}/: it holds a directory {entry!r}; a generated "
                                    "folder holds only the files rolldesign writes (move it elsewhere)")
                old[entry] = _read_nofollow(entry, unit.old_fd) if stat.S_ISREG(est.st_mode) else None
        else:
            old[unit.name] = _read_nofollow(unit.name, dfd)
    wanted = {name for name, _ in unit.files}
    for name, data in unit.files:
        if old.get(name) == data:
            unit.keep.append(name)  # identical: keeps its inode and mtime
            continue
        _checkpoint("prepare", f"{unit.name}/{name}" if unit.is_dir else name)
        unit.changed.append(_File(name, data, _tmpfile(dfd, data)))
    # A user's own files stay; a C source that this write of the unit's header does not produce
    # was written by rolldesign for another output.c_layout and goes with the old unit.
    stale = _stale_sources(unit.name, wanted) if unit.is_dir else set()
    unit.keep += [name for name in old if name not in wanted and name not in stale]


def _stale_sources(unit: str, wanted) -> set[str]:
    """``{"N.c"}`` when a write of unit ``N`` has its header ``N.h`` but no ``N.c`` (a header-only
    unit: an ``N.c`` left from a split one would define the tables a second time), else empty."""
    return {f"{unit}.c"} if f"{unit}.h" in wanted and f"{unit}.c" not in wanted else set()


@dataclass
class _Staged:
    """A prepared unit given a hidden name, ready to be swapped in (``stage``), and after the swap
    how (``how``) and which hidden name holds what it replaced (``garbage``, "" if nothing)."""

    unit: _Unit
    stage: str
    how: str = ""  # "" (not swapped), "rename" (nothing was there), "exchange", "fallback"
    garbage: str = ""


def _stage(dfd: int, unit: _Unit) -> _Staged:
    """Name a prepared unit's new content under a hidden name of OUT (the named window opens)."""
    _checkpoint("commit", unit.name)
    if not unit.is_dir:
        (f,) = unit.changed
        tmp = _fresh(unit.name, "tmp")
        _materialize(f, tmp, dfd)
        return _Staged(unit, tmp)
    stage = _fresh(unit.name, "new")
    os.mkdir(stage, 0o777, dir_fd=dfd)  # the umask applies, as for a directory made by mkdir(1)
    try:
        sfd = os.open(stage, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dfd)
        try:
            for f in unit.changed:
                _materialize(f, f.name, sfd)
            for name in unit.keep:
                os.link(name, name, src_dir_fd=unit.old_fd, dst_dir_fd=sfd, follow_symlinks=False)
            if unit.old_fd is not None:
                os.chmod(sfd, unit.old_mode)  # the swapped-in directory keeps the old one's mode
            _fsync_fd(sfd)
        finally:
            os.close(sfd)
    except BaseException:
        _discard(dfd, stage)
        raise
    return _Staged(unit, stage)


def _discard(dfd: int, name: str) -> None:
    """Remove a hidden entry of this run (a staging directory or file); the next write removes
    it if this fails."""
    try:
        st = _lstat(name, dfd)
        if st is not None and stat.S_ISDIR(st.st_mode):
            _empty_and_remove(name, dfd)
        elif st is not None:
            os.unlink(name, dir_fd=dfd)
    except OSError:
        pass


def _swap(dfd: int, st: _Staged) -> None:
    """Put a staged unit in place: the one syscall that switches its old content for the new."""
    unit = st.unit
    _checkpoint("swap", unit.name)
    if not unit.is_dir or unit.old_fd is None:
        os.rename(st.stage, unit.name, src_dir_fd=dfd, dst_dir_fd=dfd)
        st.how = "rename"
    elif _exchange(dfd, st.stage, unit.name):  # (after an exchange, `stage` names the old pair)
        st.how, st.garbage = "exchange", st.stage
    else:
        old = _fresh(unit.name, "old")
        os.rename(unit.name, old, src_dir_fd=dfd, dst_dir_fd=dfd)
        try:
            os.rename(st.stage, unit.name, src_dir_fd=dfd, dst_dir_fd=dfd)
        except BaseException:
            os.rename(old, unit.name, src_dir_fd=dfd, dst_dir_fd=dfd)
            raise
        st.how, st.garbage = "fallback", old


def _unswap(dfd: int, st: _Staged) -> bool:
    """Undo ``_swap`` (another unit of the run failed): the old content back in place, the new
    one under a hidden name (``st.stage``). False where it cannot be undone: a single file
    renamed over its old version, which no longer exists."""
    unit = st.unit
    if st.how == "exchange":
        if not _exchange(dfd, st.stage, unit.name):  # pragma: no cover - it exchanged a moment ago
            return False
    elif st.how == "fallback":
        os.rename(unit.name, st.stage, src_dir_fd=dfd, dst_dir_fd=dfd)
        os.rename(st.garbage, unit.name, src_dir_fd=dfd, dst_dir_fd=dfd)
    elif unit.is_dir and unit.old_fd is None:  # a new unit: take it away again
        os.rename(unit.name, st.stage, src_dir_fd=dfd, dst_dir_fd=dfd)
    else:
        return False
    st.how, st.garbage = "", ""
    return True


def _finish(dfd: int, st: _Staged) -> None:
    """Remove what the swap replaced (the window closes)."""
    if st.garbage:
        _discard(dfd, st.garbage)  # (the new pair is in place; on failure the next write removes it)
    _checkpoint("committed", st.unit.name)
    _fsync_fd(dfd)  # the swap (and the removal) made durable, outside the window


def _commit_all(dfd: int, units: list[_Unit], out_dir: Path) -> None:
    """Publish every prepared unit, all or nothing (issue 16).

    Every unit is first staged under a hidden name (the failure-prone part: directories, links,
    fsyncs), and only then swapped in, one syscall per unit. A failure while staging removes the
    stages: no unit changed. A failure of a swap swaps the units already swapped back (one more
    exchange each), so again no unit changed; only where that is impossible (a single file
    renamed over its old version) or fails too, the error says which units are new and which old.
    """
    staged: list[_Staged] = []
    try:
        for unit in units:
            staged.append(_stage(dfd, unit))
    except BaseException:
        for st in staged:
            _discard(dfd, st.stage)
        raise
    # Directory units first: a swapped directory can be swapped back, a renamed file cannot.
    order = sorted(staged, key=lambda st: not st.unit.is_dir)
    done: list[_Staged] = []
    with _swap_phase():
        try:
            for st in order:
                _swap(dfd, st)
                done.append(st)
        except BaseException as exc:
            _undo(dfd, staged, done, exc, out_dir)
            raise
        for st in order:
            _finish(dfd, st)
        _committed.extend(out_dir / st.unit.name for st in order)


def _undo(dfd: int, staged: list[_Staged], done: list[_Staged], exc: BaseException, out_dir: Path) -> None:
    """A swap failed: swap back the units already swapped, drop every stage."""
    stuck = []
    for st in reversed(done):
        try:
            if not _unswap(dfd, st):
                stuck.append(st.unit.name)
        except OSError:
            stuck.append(st.unit.name)
    for st in staged:
        if st.unit.name not in stuck:
            _discard(dfd, st.stage)
    if stuck and isinstance(exc, OSError):
        new = ", ".join(sorted(stuck))
        old = ", ".join(sorted(st.unit.name for st in staged if st.unit.name not in stuck))
        where = f" ({exc.filename})" if isinstance(exc.filename, str) else ""
        raise SpecError(f"cannot write artifacts under {out_dir}{where}: {exc.strerror or exc}; the write is "
                        f"half done and could not be undone: new: {new}; previous (unchanged): {old}; run "
                        "synth again") from exc


def _close(units: list[_Unit]) -> None:
    for u in units:
        for f in u.changed:
            if f.fd is not None:
                os.close(f.fd)
                f.fd = None
        if u.old_fd is not None:
            os.close(u.old_fd)
            u.old_fd = None


def write_artifacts(files: dict[str, str | bytes], out_dir: Path) -> list[Path]:
    """Write ``{relative path: text}`` under ``out_dir``, one unit (``N/...``) at a time, atomically.

    Parameters
    ----------
    files : dict[str, str | bytes]
        Relative paths ``NAME`` or ``DIR/NAME`` (plain components) -> text (written as UTF-8)
        or bytes (written as they are).
    out_dir : Path
        The output directory; created if missing.

    Returns
    -------
    list[Path]
        ``out_dir / rel`` of the files whose content changed. Identical files are left untouched
        (their mtime too); a unit with no change is not rewritten at all.

    Raises
    ------
    SpecError
        A path that would leave ``out_dir``, a symlink or a foreign directory in the way, or an
        OS error (disk full, permissions); the previous artifacts are then intact.
    """
    out_dir = Path(out_dir)
    units = _plan(files)
    created = _make_out_dir(out_dir)
    try:
        return _write_units(units, out_dir)
    except BaseException:
        _remove_created(created)  # a failed run leaves no empty --out behind (issue 16)
        raise


def _make_out_dir(out_dir: Path) -> list[Path]:
    """Create ``out_dir`` and its missing parents; return the directories created, outermost first."""
    missing = []
    p = out_dir
    while p != p.parent:
        try:
            os.lstat(p)
            break
        except FileNotFoundError:
            missing.append(p)
            p = p.parent
        except OSError:  # (not searchable: mkdir below says so)
            break
    created = []
    try:
        for d in reversed(missing):
            try:
                d.mkdir()
            except FileExistsError:
                if not d.is_dir():
                    raise
                continue  # made by someone else meanwhile: not ours to remove
            created.append(d)
    except FileExistsError:
        _remove_created(created)
        raise SpecError(f"--out {out_dir}: exists and is not a directory") from None
    except OSError as exc:
        _remove_created(created)
        raise SpecError(f"cannot create the output directory {out_dir}: {exc.strerror or exc}") from exc
    if not out_dir.is_dir():
        raise SpecError(f"--out {out_dir}: exists and is not a directory")
    return created


def _remove_created(created: list[Path]) -> None:
    """Remove the directories this run created, innermost first, where they are still empty."""
    for d in reversed(created):
        try:
            d.rmdir()
        except OSError:
            return


def _write_units(units: list[_Unit], out_dir: Path) -> list[Path]:
    if not _DIR_FDS:  # pragma: no cover - exercised by a test that monkeypatches _DIR_FDS
        return _write_by_path(units, out_dir)
    try:
        dfd = os.open(out_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise SpecError(f"cannot open the output directory {out_dir}: {exc.strerror or exc}") from exc
    try:
        _clean_leftovers(dfd)
        _checkpoint("cleaned", "")
        for unit in units:
            _prepare(dfd, unit, out_dir)
        _checkpoint("prepared", "")
        changed = [unit for unit in units if unit.changed]
        _commit_all(dfd, changed, out_dir)
        return [out_dir / unit.name / f.name if unit.is_dir else out_dir / f.name
                for unit in changed for f in unit.changed]
    except OSError as exc:
        where = f" ({exc.filename})" if isinstance(exc.filename, str) else ""
        raise SpecError(f"cannot write artifacts under {out_dir}{where}: {exc.strerror or exc}") from exc
    finally:
        _close(units)
        os.close(dfd)


def remove_units(out_dir: Path, names: list[str]) -> list[str]:
    """Remove the unit directories ``names`` of ``out_dir`` (plain names; files only inside, no
    symlink followed), e.g. a hardened spec's previous corpus once the new spec names another.
    Returns the names removed; a missing one is skipped."""
    done = []
    dfd = os.open(out_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for name in names:
            _check_component(name, name)
            st = _lstat(name, dfd)
            if st is None or not stat.S_ISDIR(st.st_mode):
                continue
            try:
                _empty_and_remove(name, dfd)
            except OSError as exc:
                raise SpecError(f"cannot remove {Path(out_dir) / name}: {exc.strerror or exc}") from exc
            done.append(name)
        if done:
            _fsync_fd(dfd)
    finally:
        os.close(dfd)
    return done


def _write_by_path(units: list[_Unit], out_dir: Path) -> list[Path]:
    """Platforms without directory descriptors: named temporaries, ``os.replace`` per file."""
    written = []
    for unit in units:
        folder = out_dir / unit.name if unit.is_dir else out_dir
        if folder.is_symlink() or (unit.is_dir and folder.exists() and not folder.is_dir()):
            raise SpecError(f"refusing to write {folder}: a symbolic link or not a directory")
        folder.mkdir(exist_ok=True)
        temps = []
        try:
            for name, data in unit.files:
                dest = folder / name
                if dest.is_file() and not dest.is_symlink() and dest.read_bytes() == data:
                    continue
                tmp = folder / _fresh(name, "tmp")
                with open(tmp, "xb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
                temps.append((tmp, dest))
            for tmp, dest in temps:
                os.replace(tmp, dest)
        except OSError as exc:
            for tmp, _ in temps:
                tmp.unlink(missing_ok=True)
            raise SpecError(f"cannot write artifacts under {out_dir}: {exc.strerror or exc}") from exc
        written += [dest for _, dest in temps]
    return written


# --------------------------------------------------------------------------- golden check
@dataclass(frozen=True)
class Stale:
    """A generated file that does not match what the spec produces."""

    rel: str
    reason: str  # "missing" | "differs" | "not a regular file" | "not generated"
    diff: str  # unified diff (on disk -> from spec), truncated; or a note


def read_existing(rels, out_dir: Path) -> dict[str, str | None]:
    """The text of each artifact ``rel`` under ``out_dir`` as it is on disk, or None where it is
    missing, not a regular file, behind a symlink, or unreadable (``synth`` then writes it)."""
    out_dir = Path(out_dir)
    got: dict[str, str | None] = {}
    for rel in rels:
        got[rel] = None
        parts = rel.split("/")
        if any((out_dir / "/".join(parts[: i + 1])).is_symlink() for i in range(len(parts))):
            continue
        p = out_dir / rel
        try:
            if p.is_file():
                got[rel] = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            pass
    return got


def check_artifacts(files: dict[str, str], out_dir: Path, *, judge=None, max_diff_lines: int = 40) -> list[Stale]:
    """Compare ``files`` with what is on disk under ``out_dir``; read-only.

    Parameters
    ----------
    files : dict[str, str]
        ``{relative path: expected text}``, as given to ``write_artifacts``.
    out_dir : Path
    judge : callable, optional
        ``judge(rel, on_disk, expected) -> None | str``: None when the two mean the same (the
        comparison by meaning of ``rolldesign.emit.golden``), else the reason, one or more lines.
        Default: byte-exact.
    max_diff_lines : int
        The unified diff of a stale file is cut after this many lines.

    Returns
    -------
    list[Stale]
        Empty if every file is up to date. A file that is a symlink is stale (``synth`` would
        replace it with a regular file), and so is an ``N/N.c`` beside a header-only ``N/N.h``
        ("not generated": ``synth`` removes it).
    """
    stale = []
    out_dir = Path(out_dir)
    units: dict[str, set[str]] = {}
    for rel in files:
        if rel.count("/") == 1:
            units.setdefault(rel.split("/")[0], set()).add(rel.split("/")[1])
    for unit, names in sorted(units.items()):
        for name in sorted(_stale_sources(unit, names)):
            p = out_dir / unit / name
            if p.is_file() or p.is_symlink():
                stale.append(Stale(f"{unit}/{name}", "not generated",
                                   "(left from output.c_layout: split, the spec is header_only now; synth removes it)"))
    for rel in sorted(files):
        expected = files[rel]
        p = out_dir / rel
        linked = any((out_dir / "/".join(rel.split("/")[: i + 1])).is_symlink() for i in range(rel.count("/") + 1))
        if not linked and not p.exists():
            stale.append(Stale(rel, "missing", ""))
            continue
        if linked or not p.is_file():
            stale.append(Stale(rel, "not a regular file", "(a symbolic link or a special file; "
                                                          "synth writes a regular file here)"))
            continue
        try:
            actual = p.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            stale.append(Stale(rel, "differs", f"(unreadable: {exc})"))
            continue
        if actual == expected:
            continue
        why = "differs" if judge is None else judge(rel, actual, expected)
        if why is None:
            continue
        diff = list(
            difflib.unified_diff(
                actual.splitlines(), expected.splitlines(),
                fromfile=f"{rel} (on disk)", tofile=f"{rel} (from spec)", lineterm="", n=1,
            )
        )
        if len(diff) > max_diff_lines:
            diff = diff[:max_diff_lines] + [f"... ({len(diff) - max_diff_lines} more diff lines)"]
        reason = "differs" if why == "differs" else "differs:" + (why if why.startswith("\n") else " " + why)
        stale.append(Stale(rel, reason, "\n".join(diff)))
    return stale

"""A caching front end to the C compiler, for verify's JIT-compiled NLP (`verify._nlp`).

casadi's ``shell`` compiler runs ``COMPILER FLAGS -fPIC -c SOURCE -o OBJECT`` and then links the
object. verify names the compiler ``python jitcc.py CACHE_DIR REAL_CC``: a compile step whose
object is in ``CACHE_DIR`` under the SHA-256 of (the compiler's path and ``--version``, the
arguments, the source) is copied from there; any other is compiled by REAL_CC and stored (written
to a temporary file, then renamed: a concurrent or killed run never leaves half an object). The
source is the same for every grid point and for the cold- and warm-start solvers (the plant is
a parameter, and verify gives both the same name), so a process compiles it at most once, and a
later process not at all. Links and anything else run REAL_CC as given. A cache that cannot be
written is skipped: the compile runs as without it.

Run as a script (``python jitcc.py ...``), not imported by rolldesign.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile

# Bump to drop every cached object (a change of the key's recipe).
_KEY_VERSION = b"rolldesign-jitcc-1"


def _compile_step(args: list[str]) -> tuple[int, int] | None:
    """(index of the source, index of the object) of ``-c SOURCE.c ... -o OBJECT``, else None."""
    if "-c" not in args or "-o" not in args:
        return None
    src = [i for i, a in enumerate(args) if a.endswith(".c")]
    out = args.index("-o") + 1
    if len(src) != 1 or out >= len(args):
        return None
    return src[0], out


def _key(cc: str, args: list[str], src: int, out: int) -> str:
    h = hashlib.sha256(_KEY_VERSION)
    version = subprocess.run([cc, "--version"], capture_output=True, check=False).stdout
    h.update(os.path.realpath(cc).encode() + b"\0" + version + b"\0")
    for i, a in enumerate(args):
        h.update(b"<src>" if i == src else b"<out>" if i == out else a.encode())
        h.update(b"\0")
    with open(args[src], "rb") as f:
        h.update(f.read())
    return h.hexdigest()


def main(argv: list[str]) -> int:
    cache_dir, cc, args = argv[0], argv[1], argv[2:]
    step = _compile_step(args)
    if step is None:
        return subprocess.run([cc, *args], check=False).returncode
    src, out = step
    key = _key(cc, args, src, out)
    cached = os.path.join(cache_dir, key + ".o")
    if os.path.isfile(cached):
        shutil.copyfile(cached, args[out])
        return 0
    rc = subprocess.run([cc, *args], check=False).returncode
    if rc == 0:
        tmp = None
        try:
            os.makedirs(cache_dir, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=cache_dir, suffix=".tmp")
            os.close(fd)
            shutil.copyfile(args[out], tmp)
            os.replace(tmp, cached)
            tmp = None
        except OSError:  # a read-only or full cache: compiled without it
            pass
        finally:
            if tmp is not None and os.path.exists(tmp):
                os.unlink(tmp)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

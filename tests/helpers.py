"""Test helpers: load a bundled spec (optionally modified) and design it, cached per session.

Designing the bundled specs runs the gain bisection and the LMI; the cache keeps the suite fast.
"""

from __future__ import annotations

import copy
import functools
import json
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def spec_dict(name: str) -> dict:
    return yaml.safe_load((ROOT / "specs" / f"{name}.yaml").read_text())


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def spec_text(name: str, *, overrides: dict | None = None, no_design: bool = False, no_sliding: bool = False) -> str:
    d = spec_dict(name)
    if overrides:
        d = _merge(d, overrides)
    if no_design:
        d.pop("design", None)
    if no_sliding:
        d.pop("sliding_mode", None)
    return yaml.safe_dump(d, sort_keys=False)


@functools.lru_cache(maxsize=None)
def _design_cached(name: str, overrides_json: str, no_design: bool, no_sliding: bool):
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec_text

    text = spec_text(name, overrides=json.loads(overrides_json), no_design=no_design, no_sliding=no_sliding)
    ls = load_spec_text(text, f"specs/{name}.yaml")
    return design(ls.spec, source_name=ls.source_name)


def design_for(name: str, *, artifacts: bool = False, overrides: dict | None = None, no_design: bool = False, no_sliding: bool = False):
    """The Design (or, with artifacts=True, the emitted files) of a bundled spec."""
    d = _design_cached(name, json.dumps(overrides or {}, sort_keys=True), no_design, no_sliding)
    if artifacts:
        from rolldesign.emit import emit_all

        return emit_all(d)
    return d


def assert_fast_matches_reference(fast, ref, settle_tolerance: float) -> None:
    """The numba kernel's SimResult ``fast`` against the numpy reference's ``ref`` of the same
    scenarios: the same violations; peaks never below the full-horizon peak and at most the
    settle exit's slack above it; identical peaks, peak times and end speeds where both ran to
    the same stop."""
    import numpy as np

    assert np.array_equal(fast.violated, ref.violated)
    diff = fast.peak_ltr - ref.peak_ltr
    assert np.all(diff >= -1e-12) and np.all(diff <= settle_tolerance + 1e-12)
    full = fast.t_stop_s == ref.t_stop_s
    assert np.allclose(fast.peak_ltr[full], ref.peak_ltr[full], rtol=0, atol=1e-12)
    assert np.array_equal(fast.t_peak_s[full], ref.t_peak_s[full])
    assert np.allclose(fast.speed_end_mps[full], ref.speed_end_mps[full], rtol=1e-12)


# --------------------------------------------------------------------------- CLI attack helpers
# (the reliability tests: one-line edits of a bundled spec, through the CLI, never a traceback)
def cli(*args):
    """``rolldesign ARGS`` through typer's CliRunner; never a traceback, never an exception other
    than the exit."""
    from typer.testing import CliRunner

    from rolldesign.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    return r


def sed(tmp_path: Path, spec: str, old: str, new: str, *, name: str = "x.yaml") -> Path:
    """The bundled spec with one line edited (``old`` must occur exactly once)."""
    text = (ROOT / "specs" / f"{spec}.yaml").read_text()
    assert text.count(old) == 1, old
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


def load_errors(p: Path) -> list[str]:
    """The formatted problems of loading ``p``, which must fail with exit code 2."""
    import pytest

    from rolldesign.errors import SpecError
    from rolldesign.spec.loader import load_spec

    with pytest.raises(SpecError) as ei:
        load_spec(p)
    assert ei.value.exit_code == 2
    return [q.format() for q in ei.value.problems]


def restamp_crcs(files: dict[str, str], prefix: str) -> dict[str, str]:
    """``files`` (C artifacts of one unit, ``{rel: text}``) with every CRC-32 they state (the
    ``#define`` in N.h, the guard in N.c) recomputed from the unit's tables (N.c, or N.h when
    header-only): a table value moved as another machine's noise moves it, with the CRC that
    such a run writes. Other files are returned as they are."""
    from rolldesign.emit.golden import _COMMENT_RE, code_crcs, code_tables
    from rolldesign.emit.tablecrc import c_hex32, group_crcs

    c_files = [r for r in files if r.endswith((".h", ".c"))]
    if not c_files:
        return dict(files)
    holder = next((r for r in c_files if r.endswith(".c")), None) or next(r for r in c_files if r.endswith(".h"))
    crcs = group_crcs(code_tables(_COMMENT_RE.sub("", files[holder]), prefix))
    out = dict(files)
    for rel in c_files:
        text = out[rel]
        for macro, (_, value) in code_crcs(_COMMENT_RE.sub("", text)).items():
            new = c_hex32(crcs[macro[len(prefix) + 1:]])
            text = text.replace(f"{macro} {value}", f"{macro} {new}")
            text = text.replace(f"{macro} != {value}", f"{macro} != {new}")
        out[rel] = text
    return out

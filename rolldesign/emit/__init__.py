"""Emitters (stage 6): a Design becomes deterministic text, ``{relative path: text}``.

Nothing here writes files (artifacts.py does); the same Design always gives the same bytes.
"""

from __future__ import annotations

from rolldesign.design.compose import Design
from rolldesign.emit.a2l import emit_a2l
from rolldesign.emit.header import emit_c
from rolldesign.emit.jsonout import emit_json


def emit_all(d: Design) -> dict[str, str]:
    """All artifacts of one spec, keyed by path relative to the output directory
    (``N/N.h``; ``N/N.c``, the tables, with ``output.c_layout: split``; ``N/N.json``;
    ``N/N.a2l``, the calibration description of the tables)."""
    name = d.spec.name
    files = {f"{name}/{rel}": text for rel, text in emit_c(d).items()}
    files[f"{name}/{name}.json"] = emit_json(d)
    files[f"{name}/{name}.a2l"] = emit_a2l(d)
    return files

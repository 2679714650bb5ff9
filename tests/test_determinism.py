"""Determinism: the artifacts are byte-identical whatever the working directory, the hash seed,
the key order of the YAML and the rest of the environment. Each factor is varied alone, in a
fresh `rolldesign synth` subprocess, against one baseline run; the bundled specs are designed in
full (gain bisection on the parallel simulator, LMI sliding mode), the parts most likely to drift.
Writes only under tmp_path."""

from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .helpers import ROOT

SPECS = ("mmst_table2", "lmi_bus")
BASE_ENV = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHONHASHSEED", "NUMBA_NUM_THREADS"))}


def synth(cwd: Path, specs: list[str], out: str, **env: str) -> None:
    """`rolldesign synth SPECS --out OUT` in a new interpreter, from ``cwd``."""
    r = subprocess.run(
        [sys.executable, "-c", "from rolldesign.cli import main; main()", "synth", *specs, "--out", out],
        cwd=cwd, env={**BASE_ENV, "PYTHONHASHSEED": "0", **env}, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr


def artifacts(out: Path) -> dict[str, bytes]:
    files = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    assert sorted(files) == sorted(f"{n}/{n}.{ext}" for n in SPECS for ext in ("h", "c", "json", "a2l"))
    return files


def copy_specs(d: Path) -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    return [Path(shutil.copy(ROOT / "specs" / f"{n}.yaml", d / f"{n}.yaml")) for n in SPECS]


@pytest.fixture(scope="module")
def baseline(tmp_path_factory) -> dict[str, bytes]:
    work = tmp_path_factory.mktemp("baseline")
    copy_specs(work / "specs")
    synth(work, [f"specs/{n}.yaml" for n in SPECS], "out")
    return artifacts(work / "out")


def test_same_bytes_from_another_working_directory(tmp_path, baseline):
    """Absolute paths from a deep, unrelated directory (the baseline used relative ones)."""
    specs = copy_specs(tmp_path / "elsewhere" / "my specs")
    deep = tmp_path / "a" / "b" / "c"
    deep.mkdir(parents=True)
    synth(deep, [str(p) for p in specs], str(tmp_path / "other out"))
    assert artifacts(tmp_path / "other out") == baseline


@pytest.mark.parametrize("seed", ["4294967295", "random"])
def test_same_bytes_with_another_hash_seed(tmp_path, baseline, seed):
    copy_specs(tmp_path / "specs")
    synth(tmp_path, [f"specs/{n}.yaml" for n in SPECS], "out", PYTHONHASHSEED=seed)
    assert artifacts(tmp_path / "out") == baseline


def shuffled(value, rng: random.Random):
    """The same document with the keys of every mapping, at every level, in a random order."""
    if isinstance(value, dict):
        keys = list(value)
        rng.shuffle(keys)
        return {k: shuffled(value[k], rng) for k in keys}
    if isinstance(value, list):
        return [shuffled(v, rng) for v in value]
    return value


def test_same_bytes_with_shuffled_keys(tmp_path, baseline):
    """Every mapping shuffled (and the comments, quoting and number spelling of the original
    gone: `1300` is dumped as `1300`, `{from, to, step}` in block style)."""
    rng = random.Random(2024)
    d = tmp_path / "specs"
    d.mkdir()
    for n in SPECS:
        doc = yaml.safe_load((ROOT / "specs" / f"{n}.yaml").read_text())
        for _ in range(20):  # a permutation that really moves the top-level keys
            new = shuffled(doc, rng)
            if list(new) != list(doc):
                break
        (d / f"{n}.yaml").write_text(yaml.safe_dump(new, sort_keys=False))
        assert (d / f"{n}.yaml").read_text() != (ROOT / "specs" / f"{n}.yaml").read_text()
    synth(tmp_path, [f"specs/{n}.yaml" for n in SPECS], "out")
    assert artifacts(tmp_path / "out") == baseline


def test_same_bytes_in_another_environment(tmp_path, baseline):
    """One simulator thread instead of the default, another time zone and locale, a umask, and
    the specs listed in the other order."""
    copy_specs(tmp_path / "specs")
    old = os.umask(0o077)
    try:
        synth(tmp_path, [f"specs/{n}.yaml" for n in reversed(SPECS)], "out",
              NUMBA_NUM_THREADS="1", TZ="Pacific/Kiritimati", LC_ALL="C", LANG="C")
    finally:
        os.umask(old)
    assert artifacts(tmp_path / "out") == baseline


def test_shuffled_keys_in_process(tmp_path):
    """Many permutations, in process (no design stage: the estimator bank only, so it is cheap)."""
    from rolldesign.design.compose import design
    from rolldesign.emit import emit_all
    from rolldesign.spec.loader import load_spec_text

    doc = yaml.safe_load((ROOT / "specs" / "mmst_table2.yaml").read_text())
    doc.pop("design")
    rng = random.Random(7)

    def build(text: str) -> dict[str, str]:
        ls = load_spec_text(text, "specs/mmst_table2.yaml")
        return emit_all(design(ls.spec, source_name=ls.source_name))

    ref = build(yaml.safe_dump(doc, sort_keys=False))
    for _ in range(25):
        assert build(yaml.safe_dump(shuffled(doc, rng), sort_keys=False, default_flow_style=rng.random() < 0.5)) == ref

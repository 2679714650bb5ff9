"""The documentation stays true: every spec key is in docs/spec.md, and the README's commands
name the real CLI commands."""

from __future__ import annotations

import re
import typing

from pydantic import BaseModel

from rolldesign.spec import schema as spec_mod

from .helpers import ROOT


def _models_in(annotation):
    """Every pydantic model class inside a (possibly nested/Annotated/Union) annotation."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
        return
    for arg in typing.get_args(annotation):
        yield from _models_in(arg)


def _keys(model, seen=None):
    seen = set() if seen is None else seen
    if model in seen:
        return set()
    seen.add(model)
    keys = set()
    for name, field in model.model_fields.items():
        keys.add(field.alias or name)
        for sub in _models_in(field.annotation):
            keys |= _keys(sub, seen)
    return keys


def test_every_spec_key_is_documented():
    doc = (ROOT / "docs" / "spec.md").read_text()
    missing = sorted(k for k in _keys(spec_mod.Spec) if not re.search(rf"`{re.escape(k)}\b", doc))
    assert not missing, f"keys not documented in docs/spec.md: {missing}"


def test_readme_commands_exist():
    from rolldesign.cli import app

    names = {c.name or c.callback.__name__ for c in app.registered_commands}
    readme = (ROOT / "README.md").read_text()
    for used in set(re.findall(r"^rolldesign (\w+)", readme, re.M)):
        assert used in names, used
    for name in names:
        assert f"rolldesign {name}" in readme, f"README does not mention `rolldesign {name}`"


def test_readme_firmware_snippet_compiles(tmp_path):
    import shutil
    import subprocess

    import pytest

    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```c\n(.*?)```", readme, re.S).group(1)
    src = tmp_path / "snippet.c"
    # The one function the snippet leaves to the integrator.
    src.write_text("static void apply_differential_brake(float u_n) { (void)u_n; }\n" + code)
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wno-unused-function",
                    "-I", str(ROOT / "runtime"), "-I", str(ROOT / "generated" / "mmst_table2"),
                    "-c", str(src), "-o", str(tmp_path / "snippet.o")], check=True, capture_output=True, text=True)

"""Error types shared by every stage; the CLI maps them to messages and exit codes.

Exit codes (documented in docs/errors.md):
  2  SpecError    - the input is invalid (file, YAML, schema, physical sense).
  3  DesignError  - the input is valid but no trustworthy design exists for it
                    (infeasible gain, solver failure, unstable model, NaN in a result).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

# Messages quote the value they complain about, but never at length: a 5000-digit integer or a
# 3000-character string would bury the message (issue 16). Every quoted value goes through clip().
MAX_QUOTED_CHARS = 40
# A key path is shown whole up to this length (the schema's longest are about 60 characters); a
# longer one holds a key nobody would write (a 3000-character maneuver name).
MAX_PATH_CHARS = 120


def clip(text: str, *, quoted: bool = False, limit: int = MAX_QUOTED_CHARS) -> str:
    """``text`` as a message quotes it: whole if it has at most ``limit`` characters, else its first
    ``limit`` and its length: ``1000000000000000000000000000000000000000... (5001 digits)``,
    ``'aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa'... (3000 characters)``.

    Parameters
    ----------
    text : str
        The value's text (a number's digits, a string, a key).
    quoted : bool
        Show it as a Python/YAML string literal (``repr``), the length note outside the quotes.
    limit : int
        Characters shown at most.
    """
    if len(text) <= limit:
        return repr(text) if quoted else text
    head = text[:limit]
    digits = text.lstrip("+-")
    size = f"{len(digits)} digits" if digits.isascii() and digits.isdigit() else f"{len(text)} characters"
    return f"{repr(head) if quoted else head}... ({size})"


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the input, located as precisely as we can.

    ``path`` is the dotted key path (``vehicle.mass_kg``, ``design.maneuvers[2].type``),
    empty for problems with the file as a whole; ``line`` is 1-based.
    """

    message: str
    path: str = ""
    file: str | None = None
    line: int | None = None
    column: int | None = None

    def format(self) -> str:
        where = ""
        if self.file is not None:
            where = self.file
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
            where += ": "
        key = f"{clip(self.path, limit=MAX_PATH_CHARS)}: " if self.path else ""
        return f"error: {where}{key}{self.message}"


class RolldesignError(Exception):
    """Base class: an expected failure with a message meant for the user (no traceback)."""

    exit_code = 2

    def __init__(self, problems: list[Problem] | tuple[Problem, ...] | str):
        if isinstance(problems, str):
            problems = (Problem(problems),)
        self.problems = tuple(problems)
        super().__init__("\n".join(p.format() for p in self.problems))

    def format(self) -> str:
        return "\n".join(p.format() for p in self.problems)


class SpecError(RolldesignError):
    """The spec (or the file holding it) is invalid. Exit code 2."""

    exit_code = 2


class DesignError(RolldesignError):
    """The spec is valid but a design stage cannot produce a trustworthy result. Exit code 3.

    The message must name the stage and the grid point (``h=0.85 k=36000 c=5000``). Several
    messages (one per failing grid point) make one Problem each, so that each is printed with
    its own ``error: FILE:`` prefix; a message of several lines keeps them (continuation lines
    indented by its author).
    """

    exit_code = 3

    def __init__(self, stage: str, message: str | Sequence[str], *, file: str | None = None):
        self.stage = stage
        messages = (message,) if isinstance(message, str) else tuple(message)
        super().__init__(tuple(Problem(f"[{stage}] {m}", file=file) for m in messages))

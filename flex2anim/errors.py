"""The error type for bad user input, reported by the CLI as one line without a traceback."""

from __future__ import annotations

import re
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Sequence

#: Numbers with more significant digits than this are shortened in messages.
MAX_DIGITS = 12
_LONG_NUMBER = re.compile(r"(?<![\w.])-?\d{%d,}(?:\.\d+)?(?:[eE][-+]?\d+)?|(?<![\w.])-?\d+\.\d{%d,}(?:[eE][-+]?\d+)?" % (MAX_DIGITS + 1, MAX_DIGITS + 1))


def compact_number(text: str) -> str:
    """A decimal number written with at most 4 significant digits (``1.000e+300`` style)."""
    try:
        return f"{Decimal(text):.4g}"
    except InvalidOperation:
        return text


def compact_numbers(message: str) -> str:
    """``message`` with every number of more than :data:`MAX_DIGITS` digits shortened."""
    return _LONG_NUMBER.sub(lambda match: compact_number(match.group(0)), message)


def files_label(paths: Sequence[str | Path]) -> str:
    """How messages name the files of one input: the path of a single file; files in one folder as
    ``folder/{a.mp4,b.mp4}`` (a shell brace list, not every folder repeated on every line); else
    the paths, comma-separated."""
    paths = [Path(p) for p in paths]
    if len(paths) == 1:
        return str(paths[0])
    parents = {p.parent for p in paths}
    if len(parents) == 1 and all("," not in p.name for p in paths):
        return str(paths[0].parent / ("{" + ",".join(p.name for p in paths) + "}"))
    return ", ".join(map(str, paths))


class InputError(ValueError):
    """Bad input (file, argument or data) that the user can fix.

    The message names the file (when there is one) and the problem, e.g.
    ``clip.json: view 'cam1' has 120 frames, expected 240``. Numbers of more than
    :data:`MAX_DIGITS` digits in ``problem`` are shortened (a 300-digit JSON integer stays readable).
    """

    def __init__(self, problem: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else str(path)
        self.problem = compact_numbers(problem)
        super().__init__(self.problem if path is None else f"{path}: {self.problem}")

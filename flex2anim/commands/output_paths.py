"""Output paths of a command, checked before any work, and SIGTERM turned into a clean exit.

:func:`check_output_paths` refuses an output that would destroy or mix with an input (the same
file after following symlinks and ``..``, or a file inside an input folder), an output that is
a folder, and an output whose folder cannot exist (a file in the way). Whether a folder is
writable is found out by creating the staging folders early (``run``'s ``_Staging.prepare``).
"""

from __future__ import annotations

import contextlib
import signal
from pathlib import Path
from typing import Iterable, Iterator

from flex2anim.errors import InputError

#: Exit status after SIGTERM (128 + 15, as a shell reports it).
SIGTERM_EXIT = 143


def companions(path: Path) -> list[Path]:
    """The files written with ``path``: itself, and the ``.bin`` buffer of a ``.gltf``."""
    return [path, path.with_suffix(".bin")] if path.suffix.lower() == ".gltf" else [path]


def check_output_paths(outputs: Iterable[Path], inputs: Iterable[Path]) -> None:
    """Raise :class:`InputError` for the first output that must not be written (module docstring)."""
    input_files, input_folders = set(), set()
    for path in inputs:
        resolved = Path(path).resolve()
        (input_folders if resolved.is_dir() else input_files).add(resolved)
    for given in outputs:
        for path in companions(Path(given)):
            resolved = path.resolve()
            if resolved in input_files:
                raise InputError(f"the output is the input file {resolved}: it would be overwritten", given)
            folder = next((f for f in input_folders if resolved == f or f in resolved.parents), None)
            if folder is not None:
                raise InputError(f"the output lies inside the input folder {folder}: it would mix with the input", given)
            if path.is_dir():
                raise InputError("the output is a folder: give a file name", given)
            blocker = next((p for p in resolved.parents if p.exists() and not p.is_dir()), None)
            if blocker is not None:
                raise InputError(f"cannot create the output: {blocker} is a file, not a folder", given)


class Terminated(SystemExit):
    """Raised in the main thread on SIGTERM, so that ``finally``/``except`` clean-up runs."""


@contextlib.contextmanager
def sigterm_as_exit() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (exit status :data:`SIGTERM_EXIT`).

    Outside the main thread (where handlers cannot be set) the block runs unchanged.
    """

    def handler(signum: int, frame: object) -> None:
        raise Terminated(SIGTERM_EXIT)

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)

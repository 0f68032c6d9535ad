"""Frame numbers from file names and image ids, and telling one video's frames from photos or from
the frames of several videos mixed together.

A name's frame number is its last group of digits (``cam01.0042`` -> 42,
``video_000000000042_keypoints`` -> 42); its *sequence* is the name with that group replaced by
``*`` (``video_*_keypoints``). Names of several sequences are the frames of several videos (or
photos): the user picks one with ``sequence``. Numbers that fill less than :data:`MIN_FILL` of
their range are photos or a sparse subset, not a video.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence

import numpy as np

from flex2anim.errors import InputError

_LAST_DIGITS = re.compile(r"(\d+)(?!.*\d)")
#: Numbered names must fill at least this fraction of their number range to be a video's frames.
MIN_FILL = 0.2
#: The fill check applies from this many names on.
MIN_NAMES_FOR_FILL = 3
#: More sequences than this (or sequences of fewer than :data:`MIN_SEQUENCE_LENGTH` names on
#: average) are photos rather than videos.
MAX_SEQUENCES = 8
MIN_SEQUENCE_LENGTH = 3
#: Largest frame number (a 1000 fps video of 11 days), and the most digits read as one.
MAX_FRAME_NUMBER = 10**9
MAX_DIGITS = 18
#: Example names quoted in messages.
EXAMPLES = 3


def split_name(name: str) -> tuple[str, int | None]:
    """``"cam01.0042"`` -> ``("cam01.*", 42)``; a name without digits (or with more than
    :data:`MAX_DIGITS` in a row, not a frame number) -> ``(name, None)``."""
    match = _LAST_DIGITS.search(name)
    if match is None or len(match.group(1)) > MAX_DIGITS:
        return name, None
    return name[: match.start()] + "*" + name[match.end():], int(match.group(1))


def frame_numbers(
    names: Sequence[str], path: str | Path, sequence: str | None = None, what: str = "files"
) -> tuple[list[int], np.ndarray]:
    """Which of ``names`` are the frames of one video, and their frame numbers.

    Args:
        names: file stems or image ids, one per entry.
        path: the file or folder, for messages.
        sequence: text that picks one sequence when the names hold several (matched against the
            sequence patterns, e.g. ``video2`` for ``video2_*_keypoints``).
        what: what the names are, for messages (``"files"``, ``"image ids"``).

    Returns:
        The indices into ``names`` that are kept and ``(len(kept),)`` int frame numbers. Names
        without any digit are numbered in their given order.

    Raises:
        InputError: several sequences and no (or an ambiguous) ``sequence``; photos (many
            sequences or sparse numbers); two names with the same number.
    """
    parts = [split_name(name) for name in names]
    if all(number is None for _, number in parts):
        return list(range(len(names))), np.arange(len(names))
    groups: dict[str, list[int]] = {}
    for index, (pattern, _number) in enumerate(parts):
        groups.setdefault(pattern, []).append(index)
    kept = _choose_sequence(groups, parts, names, path, sequence, what)
    numbers = np.array([parts[i][1] if parts[i][1] is not None else -1 for i in kept], dtype=np.int64)
    if np.any(numbers < 0):
        odd = next(names[i] for i, n in zip(kept, numbers) if n < 0)
        raise InputError(f"{what}: {odd!r} has no frame number while the others have", path)
    unique, counts = np.unique(numbers, return_counts=True)
    if np.any(counts > 1):
        twice = int(unique[np.argmax(counts > 1)])
        same = [names[i] for i, n in zip(kept, numbers) if n == twice][:2]
        raise InputError(f"{what} {same[0]!r} and {same[1]!r} have the same frame number {twice}", path)
    if _sparse(numbers):
        span = int(numbers.max() - numbers.min()) + 1
        raise InputError(
            f"{len(numbers)} {what} numbered {numbers.min()} to {numbers.max()} ({100 * len(numbers) / span:.1f} % of "
            f"that range, e.g. {_examples([names[i] for i in kept])}) look like separate photos, not the frames of "
            "one video: flex2anim needs the consecutive frames of a video",
            path,
        )
    return kept, numbers


def _sparse(numbers: np.ndarray) -> bool:
    """Whether frame numbers fill too little of their range to be a video's frames."""
    span = int(numbers.max() - numbers.min()) + 1 if len(numbers) else 0
    return len(numbers) >= MIN_NAMES_FOR_FILL and len(numbers) < MIN_FILL * span


def _choose_sequence(
    groups: dict[str, list[int]], parts: list[tuple[str, int | None]], names: Sequence[str], path: str | Path,
    sequence: str | None, what: str,
) -> list[int]:
    if len(groups) == 1:
        return next(iter(groups.values()))
    sparse = all(_sparse(np.array([parts[i][1] or 0 for i in indices])) for indices in groups.values())
    if sparse or len(groups) > MAX_SEQUENCES or len(names) < MIN_SEQUENCE_LENGTH * len(groups):
        raise InputError(
            f"{len(names)} {what} of {len(groups)} different name patterns (e.g. {_examples(list(names))}) look like "
            "separate photos, not the frames of one video: flex2anim needs the consecutive frames of a video",
            path,
        )
    listing = ", ".join(f"{pattern!r} ({len(indices)} {what})" for pattern, indices in groups.items())
    if sequence is None:
        raise InputError(
            f"the {what} belong to {len(groups)} sequences: {listing}; choose one with --sequence "
            f"(e.g. --sequence {_hint(next(iter(groups)))!r})",
            path,
        )
    matches = [pattern for pattern in groups if sequence in pattern]
    if len(matches) != 1:
        found = "no" if not matches else "more than one"
        raise InputError(f"--sequence {sequence!r} matches {found} sequence of {listing}", path)
    return groups[matches[0]]


def _hint(pattern: str) -> str:
    """The part of a sequence pattern before its number: what a user would type for it."""
    return pattern.split("*")[0].rstrip("._- ") or pattern


def _examples(names: list[str]) -> str:
    return ", ".join(repr(name) for name in names[:EXAMPLES]) + (", ..." if len(names) > EXAMPLES else "")

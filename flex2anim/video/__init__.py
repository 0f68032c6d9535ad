"""Videos in: decoding (:mod:`.decode`), 2D detection behind a small seam (:mod:`.detect`), the
main subject chosen per view (:mod:`.subject`), and previews drawn on the real frames
(:mod:`.overlay`). Everything here needs the optional ``video`` extra
(``pip install 'flex2anim[video]'``); :func:`require_extra` says so in one line."""

from __future__ import annotations

from pathlib import Path

from flex2anim.errors import InputError

#: File suffixes treated as videos (lower case).
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".mpg", ".mpeg")
#: The pip command that installs what videos need.
EXTRA_INSTALL = "pip install 'flex2anim[video]'"


def is_video_path(path: str | Path) -> bool:
    """Whether ``path`` names a video file by its suffix (the content is checked on opening)."""
    return Path(path).suffix.lower() in VIDEO_SUFFIXES


def require_extra(module: str, path: str | Path | None = None) -> None:
    """Import ``module`` (``cv2`` or ``mediapipe``) or raise the one-line :class:`InputError` naming
    the pip install that brings it."""
    import importlib
    import os
    import warnings

    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    warnings.filterwarnings("ignore", message="SymbolDatabase.GetPrototype", category=UserWarning)
    try:
        importlib.import_module(module)
    except ImportError:
        raise InputError(f"videos need the optional video extra ({module} is not installed): {EXTRA_INSTALL}", path) from None

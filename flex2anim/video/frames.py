"""The video frame behind a frame of a synchronised clip (for previews on the real footage)."""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from flex2anim.sync import SyncResult
from flex2anim.video.decode import VideoInfo, read_frame_at


def video_frame_index(info: VideoInfo, result: SyncResult, view: int, frame: int) -> int:
    """Frame of video ``view`` shown at clip frame ``frame``: clip time ``start + frame / fps`` is
    video time ``start + frame / fps - offset`` (:mod:`flex2anim.sync`), rounded to a frame."""
    seconds = result.start + frame / result.fps - result.offsets[view]
    return int(np.clip(round(seconds * info.fps), 0, info.frame_count - 1))


def frame_lookup(infos: Sequence[VideoInfo], result: SyncResult) -> Callable[[int, int], np.ndarray]:
    """``(view, clip frame) -> RGB image`` for :func:`flex2anim.preview.render_contact_sheet`."""
    return lambda view, frame: read_frame_at(infos[view], video_frame_index(infos[view], result, view, frame))

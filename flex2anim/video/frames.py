"""The video frame behind a frame of a synchronised clip (for previews on the real footage)."""

from __future__ import annotations

from typing import Iterator, Sequence

import numpy as np

from flex2anim.sync import SyncResult
from flex2anim.video.decode import VideoInfo, read_frames


def video_frame_index(info: VideoInfo, result: SyncResult, view: int, frame: int) -> int:
    """Frame of video ``view`` shown at clip frame ``frame``: clip time ``start + frame / fps`` is
    video time ``start + frame / fps - offset`` (:mod:`flex2anim.sync`), rounded to a frame."""
    seconds = result.start + frame / result.fps - result.offsets[view]
    return int(np.clip(round(seconds * info.fps), 0, info.frame_count - 1))


class VideoFrames:
    """``(view, clip frame) -> RGB image`` of the synchronised videos.

    Each video is read forward from an open decoder, so asking for frames in increasing order
    (contact sheets, animations) decodes every video once; an earlier frame reopens the file.
    """

    def __init__(self, infos: Sequence[VideoInfo], result: SyncResult) -> None:
        self.infos, self.result = tuple(infos), result
        self._readers: dict[int, tuple[Iterator[np.ndarray], int, np.ndarray | None]] = {}

    def __call__(self, view: int, frame: int) -> np.ndarray:
        wanted = video_frame_index(self.infos[view], self.result, view, frame)
        reader, position, image = self._readers.get(view, (None, -1, None))
        if reader is None or wanted < position:
            reader, position, image = read_frames(self.infos[view]), -1, None
        while position < wanted:
            next_image = next(reader, None)
            if next_image is None:
                break
            image, position = next_image, position + 1
        self._readers[view] = (reader, position, image)
        assert image is not None
        return image

"""Video decoding with OpenCV: size, frame rate, frame count and the container's rotation.

Phones store portrait footage as landscape frames plus a rotation in the container (an MP4
display matrix). :func:`probe_video` reads it and :func:`read_frames` returns frames turned
upright, so keypoints are in the pixels a viewer sees: origin top-left, x right, y down, size
``VideoInfo.width x VideoInfo.height``. OpenCV's own auto-rotation is switched off and the turn
is done here, so that the reported size and the frames always agree.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from flex2anim.errors import InputError
from flex2anim.video import require_extra

#: Rotations (degrees clockwise to turn a stored frame upright) -> the OpenCV rotate code name.
_ROTATE_CODES = {90: "ROTATE_90_CLOCKWISE", 180: "ROTATE_180", 270: "ROTATE_90_COUNTERCLOCKWISE"}


@dataclass(frozen=True)
class VideoInfo:
    """What a video file holds.

    Attributes:
        path: the file.
        width, height: upright frame size in pixels (after ``rotation``).
        fps: frames per second (the container's average rate).
        frame_count: number of frames decoded (counted when the container's figure is missing).
        rotation: degrees clockwise (0, 90, 180, 270) by which stored frames are turned upright.
    """

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int
    rotation: int = 0

    @property
    def duration(self) -> float:
        """Length in seconds."""
        return self.frame_count / self.fps


def _open(path: Path):
    require_extra("cv2", path)
    import cv2

    if not path.is_file():
        raise InputError("no such video file", path)
    capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not capture.isOpened():
        raise InputError("cannot open as a video (not a video file, or a codec OpenCV lacks)", path)
    capture.set(cv2.CAP_PROP_ORIENTATION_AUTO, 0)
    return capture


def probe_video(path: str | Path) -> VideoInfo:
    """Read the size, rate, frame count and rotation of ``path``; :class:`InputError` if it is no video.

    A file whose first frame cannot be decoded, or without a positive frame rate, is rejected.
    """
    path = Path(path)
    capture = _open(path)
    import cv2

    try:
        ok, frame = capture.read()
        if not ok or frame is None:
            raise InputError("cannot decode any frame (not a video, or an empty one)", path)
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        if not np.isfinite(fps) or fps <= 0:
            raise InputError("the video has no frame rate", path)
        count = int(round(capture.get(cv2.CAP_PROP_FRAME_COUNT)))
        rotation = int(round(capture.get(cv2.CAP_PROP_ORIENTATION_META))) % 360
        if count <= 0:
            count = 1
            while capture.grab():
                count += 1
    finally:
        capture.release()
    if rotation not in (0, 90, 180, 270):
        raise InputError(f"unsupported rotation {rotation} degrees in the container", path)
    height, width = frame.shape[:2]
    if rotation in (90, 270):
        width, height = height, width
    return VideoInfo(path, int(width), int(height), fps, count, rotation)


def read_frames(info: VideoInfo, frames: int | None = None) -> Iterator[np.ndarray]:
    """Yield the upright frames of a probed video as RGB ``(height, width, 3)`` uint8 arrays.

    Args:
        info: from :func:`probe_video`.
        frames: stop after this many (default: all).

    Raises:
        InputError: when a frame's size differs from the probed one (a corrupt file).
    """
    import cv2

    capture = _open(info.path)
    code = getattr(cv2, _ROTATE_CODES[info.rotation]) if info.rotation else None
    try:
        done = 0
        while frames is None or done < frames:
            ok, frame = capture.read()
            if not ok:
                return
            if code is not None:
                frame = cv2.rotate(frame, code)
            if frame.shape[:2] != (info.height, info.width):
                raise InputError(f"frame {done} is {frame.shape[1]}x{frame.shape[0]}, expected {info.width}x{info.height}", info.path)
            yield cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            done += 1
    finally:
        capture.release()


def read_ahead(frames: Iterator[np.ndarray], depth: int = 4) -> Iterator[np.ndarray]:
    """The same frames, decoded up to ``depth`` ahead in a background thread (OpenCV releases the
    GIL while it decodes, so decoding overlaps the detector's work on the previous frames).

    An error raised while decoding is raised here, at the frame where it happened; closing the
    returned generator early stops the thread.
    """
    if depth < 1:
        raise ValueError(f"depth must be at least 1, got {depth}")
    slots: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def offer(item: object) -> bool:
        """Queue ``item`` once there is room; ``False`` if the consumer stopped first."""
        while not stop.is_set():
            try:
                slots.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for frame in frames:
                if not offer(frame):
                    return
            item: object = done
        except BaseException as error:  # handed to the consumer, raised there
            item = error
        offer(item)

    worker = threading.Thread(target=produce, name="flex2anim-decode", daemon=True)
    worker.start()
    try:
        while True:
            item = slots.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        worker.join()
        close = getattr(frames, "close", None)
        if close is not None:
            close()


def read_frame_at(info: VideoInfo, index: int) -> np.ndarray:
    """One upright RGB frame by its index (seeking; for previews)."""
    import cv2

    capture = _open(info.path)
    try:
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = capture.read()
    finally:
        capture.release()
    if not ok:
        raise InputError(f"cannot decode frame {index}", info.path)
    if info.rotation:
        frame = cv2.rotate(frame, getattr(cv2, _ROTATE_CODES[info.rotation]))
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

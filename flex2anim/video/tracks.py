"""Videos to per-view keypoint tracks (:class:`flex2anim.sync.Track`), one detector pass each."""

from __future__ import annotations

import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Sequence

import numpy as np

from flex2anim.errors import InputError
from flex2anim.sync import Track
from flex2anim.video.decode import VideoInfo, probe_video, read_ahead, read_frames
from flex2anim.video.detect import Detector, make_detector
from flex2anim.video.native_log import native_stderr_filtered

#: A view counts as showing a person when it has keypoints in at least this fraction of frames.
MIN_DETECTED_FRACTION = 0.1


def view_name(path: Path, taken: set[str]) -> str:
    """The file name without its extension, made unique with ``-2``, ``-3``... when needed."""
    name, number = path.stem, 2
    while name in taken:
        name, number = f"{path.stem}-{number}", number + 1
    taken.add(name)
    return name


def detect_videos(paths: Sequence[Path], detector: Detector | str = "mediapipe", progress: bool | None = None,
                  fix_swaps: bool = True, workers: int | None = None) -> tuple[list[Track], list[VideoInfo]]:
    """Probe every video first (so a bad file fails before any detection), then detect them, up to
    ``workers`` at once (default: one per CPU core; the detector's model runs on one core per video),
    each decoded ahead in its own thread, with a progress bar per video (shown when stderr is a
    terminal, or when ``progress`` is True). ``fix_swaps`` is passed to a detector given by name
    (:func:`flex2anim.video.detect.make_detector`).

    Raises:
        InputError: for a file that is not a video, or a video without a detected person (the
            first such video in the order given).
    """
    infos = [probe_video(path) for path in paths]
    from tqdm import tqdm

    workers = max(1, min(len(infos), os.cpu_count() or 1) if workers is None else workers)
    # The detector's native start-up notes (MediaPipe, TensorFlow Lite) are kept off the terminal.
    with native_stderr_filtered():
        if isinstance(detector, str):
            detector = make_detector(detector, fix_swaps=fix_swaps)
        show = sys.stderr.isatty() if progress is None else progress

        def detect(position: int, info: VideoInfo) -> np.ndarray:
            with tqdm(total=info.frame_count, desc=f"detect {info.path.name}", unit="frame", disable=not show,
                      file=sys.stderr, position=position) as bar:
                return detector.detect(read_ahead(read_frames(info)), info.width, info.height, progress=bar.update)

        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="flex2anim-detect") as pool:
            detections = list(pool.map(detect, range(len(infos)), infos))
    tracks, taken = [], set()
    for info, keypoints in zip(infos, detections):
        seen = np.any(keypoints[..., 2] > 0, axis=1) if len(keypoints) else np.zeros(0, dtype=bool)
        if not len(keypoints) or seen.mean() < MIN_DETECTED_FRACTION:
            raise InputError(f"no person detected ({int(seen.sum())} of {len(keypoints)} frames)", info.path)
        tracks.append(Track(view_name(info.path, taken), keypoints, info.fps, info.width, info.height))
    return tracks, infos

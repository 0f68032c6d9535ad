"""2D person detection on video frames, behind one small seam.

A :class:`Detector` turns the upright RGB frames of one video into ``(T, N, 3)`` pixel
keypoints (``x, y`` top-left origin, y down; confidence ``c`` in ``[0, 1]``, ``c = 0`` missing)
in one of the project's layouts (:data:`flex2anim.keypoints.layouts.LAYOUTS`), one person per
frame. Everything downstream (subject checks, project JSON, ``run``) sees only that array, so
another detector (e.g. RTMPose through rtmlib with a model file the user has) is one more class
registered in :data:`DETECTORS`.

The shipped detector is MediaPipe Pose (BlazePose "full", 33 landmarks, layout ``mediapipe33``)
through mediapipe 0.10.14's legacy ``solutions.pose`` API, whose wheel carries the pose
detection and landmark models: nothing is downloaded. In video mode it detects the person once
and then tracks it from frame to frame (the previous frame's landmarks give the next region of
interest), which keeps it on one person; :mod:`flex2anim.video.subject` makes sure that person
is the main subject. MediaPipe sometimes labels a person the wrong way round (seen from behind);
its left/right swaps are undone by default (:func:`flex2anim.keypoints.swaps.fix_left_right_swaps`).
"""

from __future__ import annotations

from typing import Callable, Iterable, Protocol

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.swaps import fix_left_right_swaps
from flex2anim.video import require_extra
from flex2anim.video.subject import continues, crop_box, torso

#: Landmarks further than this fraction of the image size outside the frame are marked missing
#: (MediaPipe extrapolates off-image joints; the project rejects keypoints far outside).
OFF_IMAGE_MARGIN = 0.05


class Detector(Protocol):
    """Frames of one video -> one person's keypoints per frame.

    :func:`flex2anim.video.tracks.detect_videos` calls ``detect`` for several videos at once from
    different threads, so a detector keeps each call's state (models, tracks) inside the call.
    """

    name: str
    layout: str

    def detect(self, frames: Iterable[np.ndarray], width: int, height: int,
               progress: Callable[[int], None] | None = None) -> np.ndarray:
        """``(T, N, 3)`` pixel keypoints of the RGB ``(height, width, 3)`` uint8 ``frames``;
        ``progress`` is called with 1 after each frame."""
        ...


class MediaPipePose:
    """MediaPipe Pose (legacy ``solutions.pose``), model complexity 1 (the shipped "full" model),
    without its landmark smoothing: the project smooths in 3D, where all views count, and on the
    Pose2Sim demo's videos the unsmoothed landmarks are closer to OpenPose's joints in every camera
    and reconstruct closer to the reference (``benchmarks/video_detection.py``; docs/video.md).

    Args:
        min_detection_confidence: person detector threshold.
        min_tracking_confidence: below this landmark-tracking score the person is detected anew.
        fix_swaps: undo left/right label swaps (:func:`flex2anim.keypoints.swaps.fix_left_right_swaps`).
    """

    name = "mediapipe"
    layout = "mediapipe33"

    def __init__(self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5,
                 fix_swaps: bool = True) -> None:
        require_extra("mediapipe")
        self.min_detection_confidence = min_detection_confidence
        self.min_tracking_confidence = min_tracking_confidence
        self.fix_swaps = fix_swaps

    def detect(self, frames: Iterable[np.ndarray], width: int, height: int,
               progress: Callable[[int], None] | None = None) -> np.ndarray:
        """See :class:`Detector`; the track is kept on the main subject (:mod:`flex2anim.video.subject`)
        and, with ``fix_swaps``, its left/right swaps are undone."""
        from mediapipe.python.solutions import pose as mp_pose

        settings = dict(model_complexity=1, min_detection_confidence=self.min_detection_confidence)
        with mp_pose.Pose(static_image_mode=False, smooth_landmarks=False,
                          min_tracking_confidence=self.min_tracking_confidence, **settings) as tracker, \
                mp_pose.Pose(static_image_mode=True, **settings) as single:
            keypoints = follow_subject(
                frames, lambda image: tracker.process(image).pose_landmarks,
                lambda image: single.process(image).pose_landmarks, width, height, self.layout, progress,
            )
        return fix_left_right_swaps(keypoints, self.layout).keypoints if self.fix_swaps else keypoints


Landmarks = Callable[[np.ndarray], object]


def follow_subject(frames: Iterable[np.ndarray], track: Landmarks, redetect: Landmarks, width: int, height: int,
                   layout: str, progress: Callable[[int], None] | None = None) -> np.ndarray:
    """``(T, 33, 3)`` pixel keypoints of the main subject (:mod:`flex2anim.video.subject`).

    Args:
        frames: RGB ``(height, width, 3)`` images.
        track: the video-mode model, image -> MediaPipe landmark list or ``None``.
        redetect: the single-image model, used on a crop when ``track`` jumps off the subject.
    """
    out: list[np.ndarray] = []
    last: np.ndarray | None = None
    gap = 0
    for image in frames:
        pose = landmarks_to_pixels(track(image), width, height)
        if last is not None and np.any(pose[:, 2] > 0) and not continues(last, pose, layout, gap):
            x0, y0, x1, y1 = crop_box(last, width, height)
            pose = landmarks_to_pixels(redetect(np.ascontiguousarray(image[y0:y1, x0:x1])), x1 - x0, y1 - y0)
            pose[pose[:, 2] > 0, :2] += (x0, y0)
            if not continues(last, pose, layout, gap):
                pose = np.zeros_like(pose)
        if torso(pose, layout) is not None:
            last, gap = pose, 0
        else:
            gap += 1
        out.append(pose)
        if progress is not None:
            progress(1)
    return np.stack(out) if out else np.zeros((0, 33, 3))


def landmarks_to_pixels(landmarks, width: int, height: int) -> np.ndarray:
    """``(33, 3)`` pixels and confidence (``visibility``) of a MediaPipe landmark list (all 0 for
    ``None``); landmarks beyond :data:`OFF_IMAGE_MARGIN` outside the image are missing."""
    out = np.zeros((33, 3))
    if landmarks is None:
        return out
    for j, mark in enumerate(landmarks.landmark):
        out[j] = (mark.x * width, mark.y * height, min(max(mark.visibility, 0.0), 1.0))
    outside = ((out[:, 0] < -OFF_IMAGE_MARGIN * width) | (out[:, 0] > (1 + OFF_IMAGE_MARGIN) * width)
               | (out[:, 1] < -OFF_IMAGE_MARGIN * height) | (out[:, 1] > (1 + OFF_IMAGE_MARGIN) * height))
    out[outside | (out[:, 2] <= 0)] = 0.0
    return out


#: Detector name -> factory (keyword options: ``fix_swaps``).
DETECTORS: dict[str, Callable[..., Detector]] = {"mediapipe": MediaPipePose}


def make_detector(name: str, fix_swaps: bool = True) -> Detector:
    """A detector by its name in :data:`DETECTORS`; ``fix_swaps``: undo its left/right swaps."""
    if name not in DETECTORS:
        raise InputError(f"unknown detector {name!r} (known: {', '.join(DETECTORS)})")
    return DETECTORS[name](fix_swaps=fix_swaps)

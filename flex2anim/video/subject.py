"""Keeping one detector track on the main subject when others are in view.

A single-person detector in video mode follows whoever it found first and, when it loses that
person, takes the most confident person it sees next: possibly a bystander. The rule here,
for any layout with shoulders and hips:

* the subject is the person found in the first frame with a detection (the detector's most
  confident person; for MediaPipe the largest, clearest one in practice);
* a later detection *continues* the track when its torso centre (mean of the detected
  shoulders and hips: unchanged by a left/right label swap) lies within ``JUMP`` torso lengths
  of the last kept frame's, plus ``GAP_ALLOWANCE`` per frame in between;
* a detection that does not continue it is looked for again inside a crop around the last kept
  pose (:func:`crop_box`); if that still fails, the frame is left without keypoints.
"""

from __future__ import annotations

import numpy as np

from flex2anim.keypoints.layouts import layout_names

#: Largest torso-centre move between consecutive kept frames, in torso lengths.
JUMP = 0.5
#: Extra allowed move per frame without a kept detection, in torso lengths.
GAP_ALLOWANCE = 0.1
#: Margin around the last kept pose's bounding box for the crop, as a fraction of its longer side.
CROP_MARGIN = 0.6
_TORSO = ("left_shoulder", "right_shoulder", "left_hip", "right_hip")


def torso(pose: np.ndarray, layout: str) -> tuple[np.ndarray, float] | None:
    """Torso centre ``(2,)`` pixels and length (shoulder midpoint to hip midpoint, pixels) of an
    ``(N, 3)`` pose, or ``None`` when a shoulder pair or hip pair is not detected."""
    names = layout_names(layout)
    points = pose[[names.index(n) for n in _TORSO]]
    if np.any(points[:, 2] <= 0):
        return None
    shoulders, hips = points[:2, :2].mean(axis=0), points[2:, :2].mean(axis=0)
    return points[:, :2].mean(axis=0), max(float(np.linalg.norm(shoulders - hips)), 1.0)


def continues(previous: np.ndarray, current: np.ndarray, layout: str, gap: int = 0) -> bool:
    """Whether ``current`` is the person of ``previous`` (the last kept pose, ``gap`` frames
    between them); see the module docstring. A pose without a torso never continues a track."""
    before, now = torso(previous, layout), torso(current, layout)
    if before is None or now is None:
        return False
    return float(np.linalg.norm(now[0] - before[0])) <= (JUMP + GAP_ALLOWANCE * gap) * before[1]


def crop_box(pose: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` integer pixels: the bounding box of the detected keypoints of an
    ``(N, 3)`` pose grown by :data:`CROP_MARGIN` of its longer side, within the image."""
    xy = pose[pose[:, 2] > 0, :2]
    low, high = xy.min(axis=0), xy.max(axis=0)
    margin = CROP_MARGIN * float((high - low).max())
    x0, y0 = np.floor(low - margin).astype(int)
    x1, y1 = np.ceil(high + margin).astype(int)
    return max(int(x0), 0), max(int(y0), 0), min(int(x1), width), min(int(y1), height)

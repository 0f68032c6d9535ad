"""AlphaPose results JSON (``alphapose-results.json``, its default COCO-like output).

A list of detections ``{"image_id": "12.jpg", "category_id": 1, "keypoints": [x, y, c, ...],
"score": s, "box": [x, y, w, h], "idx": track id}`` (``box`` and ``idx`` only with some options:
``idx`` with ``--pose_track``/``--pose_flow``). The frame number is the last group of digits of
``image_id`` (first-seen order when ids have no digits); an image folder of photos, or of several
videos' frames, is told apart (:mod:`flex2anim.keypoints.frames`). 17 keypoints are
``coco17``, 26 ``halpe26``. AlphaPose keypoint scores can exceed 1 (its COCO models report up
to about 6), so confidences are clipped to ``[0, 1]``; the person score is the tracker's quality.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flex2anim.keypoints.assemble import RawView
from flex2anim.keypoints.coco import detections_to_view, is_coco_results


def is_alphapose(data: Any) -> bool:
    """COCO-like results with AlphaPose's extra keys (``idx``/``box``) or file-name image ids."""
    if not is_coco_results(data):
        return False
    first = data[0]
    return "idx" in first or "box" in first or isinstance(first.get("image_id"), str)


def read_alphapose(path: Path, data: list, sequence: str | None = None) -> RawView:
    """One view from AlphaPose results (see the module docstring)."""
    return detections_to_view(path, data, sequence=sequence, flags="no", clip_confidence=True)

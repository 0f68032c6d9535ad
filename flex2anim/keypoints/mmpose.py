"""MMPose / RTMPose predictions JSON (``MMPoseInferencer(..., pred_out_dir=...)`` and the demos).

Accepted shapes, where an *instance* is ``{"keypoints": [[x, y], ...], "keypoint_scores": [s, ...],
"bbox": [[x1, y1, x2, y2]], "bbox_score": s}``:

* a video's predictions: ``[{"frame_id": 0, "instances": [instance, ...]}, ...]``;
* the demo scripts' ``{"meta_info": {...}, "instance_info": [that list]}``;
* the inferencer's returned ``{"predictions": [[instance, ...], ...]}`` (one list per frame);
* one image's predictions: ``[instance, ...]`` (a one-frame clip).

Several instances in a frame: the person tracker, with ``bbox_score`` (else the mean keypoint
score) as the quality. The layout follows from the keypoint count (17 ``coco17``, 26 ``halpe26``,
133 ``wholebody133`` for the ``wholebody``/RTMW/DWPose models).

3-D output (the ``body3d_pose_lifter_demo`` and the 3-D inferencer: ``keypoints`` as
``[x, y, z]`` in metres, ``meta_info.dataset_name`` ``h36m``) is refused: it is not image keypoints.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.assemble import RawView
from flex2anim.keypoints.clip import finite_number
from flex2anim.keypoints.frames import MAX_FRAME_NUMBER
from flex2anim.keypoints.tracker import select_person


def is_mmpose(data: Any) -> bool:
    """Whether parsed JSON has one of the shapes of the module docstring."""
    if isinstance(data, dict):
        return isinstance(data.get("instance_info"), list) or isinstance(data.get("predictions"), list)
    if isinstance(data, list) and data and isinstance(data[0], dict):
        return "instances" in data[0] or ("keypoints" in data[0] and "keypoint_scores" in data[0])
    return False


def read_mmpose(path: Path, data: Any) -> RawView:
    """One view from MMPose predictions (see the module docstring)."""
    frames = _frames(data, path)
    meta = data.get("meta_info") if isinstance(data, dict) else None
    dataset = meta.get("dataset_name") if isinstance(meta, dict) else None
    dataset = dataset if isinstance(dataset, str) else None
    numbers = np.array([number for number, _ in frames], dtype=int)
    if len(set(numbers.tolist())) != len(numbers):
        raise InputError("two entries have the same frame_id", path)
    candidates: list[list[np.ndarray]] = []
    qualities: list[list[float]] = []
    count: int | None = None
    for number, instances in frames:
        people, scores = [], []
        for i, instance in enumerate(instances):
            keypoints, score = _instance(instance, f"frame {number} instance {i}", path, dataset)
            if count is None:
                count = keypoints.shape[0]
            elif keypoints.shape[0] != count:
                raise InputError(f"frame {number} instance {i}: {keypoints.shape[0]} keypoints, others have {count}", path)
            if np.any(keypoints[:, 2] > 0):
                people.append(keypoints)
                scores.append(score if score is not None else float(keypoints[:, 2].mean()))
        candidates.append(people)
        qualities.append(scores)
    if count is None:
        raise InputError("no predicted instances", path)
    return RawView(path.stem, select_person(candidates, qualities), path, frames=numbers)


def _frames(data: Any, path: Path) -> list[tuple[int, list]]:
    if isinstance(data, dict) and "instance_info" in data:
        data = _list(data["instance_info"], "instance_info", path)
    if isinstance(data, dict):
        predictions = _list(data["predictions"], "predictions", path)
        return [(t, _list(frame, f"predictions[{t}]", path)) for t, frame in enumerate(predictions)]
    if data and isinstance(data[0], dict) and "instances" in data[0]:
        out = []
        for t, frame in enumerate(data):
            if not isinstance(frame, dict):
                raise InputError(f"entry {t} must be an object with frame_id and instances", path)
            number = frame.get("frame_id", t)
            if isinstance(number, bool) or not isinstance(number, int) or abs(number) > MAX_FRAME_NUMBER:
                raise InputError(f"entry {t}: frame_id must be an integer from 0 to {MAX_FRAME_NUMBER}", path)
            out.append((number, _list(frame.get("instances"), f"entry {t} instances", path)))
        return out
    return [(0, data)]


def _list(value: Any, what: str, path: Path) -> list:
    if not isinstance(value, list):
        raise InputError(f"{what} must be a list", path)
    return value


def _instance(instance: Any, what: str, path: Path, dataset: str | None) -> tuple[np.ndarray, float | None]:
    if not isinstance(instance, dict) or "keypoints" not in instance:
        raise InputError(f"{what}: needs keypoints and keypoint_scores", path)
    try:
        xy = np.array(instance["keypoints"], dtype=np.float64)
        scores = np.array(instance.get("keypoint_scores", np.ones(len(xy))), dtype=np.float64)
    except (OverflowError, TypeError, ValueError):
        raise InputError(f"{what}: keypoints must be [[x, y], ...] numbers", path) from None
    if xy.ndim == 2 and xy.shape[1] == 3:
        source = f" (dataset {dataset})" if dataset else ""
        raise InputError(
            f"{what}: keypoints are [x, y, z]: this is MMPose 3-D output{source}, not image keypoints; "
            "pass the 2-D predictions (MMPoseInferencer with a 2-D model, or the 2-D demo's --save-predictions)",
            path,
        )
    if xy.ndim != 2 or xy.shape[1] != 2 or scores.shape != (xy.shape[0],):
        raise InputError(f"{what}: keypoints must be [[x, y], ...] with one keypoint_score each", path)
    keypoints = np.concatenate([xy[:, :2], scores[:, None]], axis=1)
    if not np.all(np.isfinite(keypoints)):
        raise InputError(f"{what}: NaN or infinite value", path)
    keypoints[:, 2] = np.clip(keypoints[:, 2], 0.0, 1.0)
    score = instance.get("bbox_score")
    if isinstance(score, list) and score:
        score = score[0]
    score = finite_number(score)
    quality = float(np.clip(score, 0.0, 1.0)) if score is not None else None
    return keypoints, quality

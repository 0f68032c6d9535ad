"""COCO keypoint JSON: detection results and dataset-style annotation files.

Results (the format of COCO evaluation and of many detectors): a list of detections
``{"image_id": int, "category_id": 1, "keypoints": [x, y, c, ...], "score": s}``, any number per
image. Annotations (the COCO dataset's own files, and annotation tools' exports):
``{"images": [{"id", "file_name", "width", "height"}, ...], "annotations": [{"image_id",
"category_id", "keypoints": [x, y, v, ...], "num_keypoints", "bbox", ...}], "categories": [...]}``;
the image size comes from ``images``.

The third value of a keypoint is a confidence in ``[0, 1]``, or, when every one is 0, 1 or 2
(always in annotations), the COCO *visibility flag*: 0 not labelled (missing), 1 labelled but
not visible (confidence :data:`OCCLUDED_CONFIDENCE`), 2 labelled and visible (1).

Frame numbers: integer ``image_id``\\ s, else the last group of digits of file-name ids (or of
``file_name`` in annotations), else first-seen order; ids of several sequences or of photos are
told apart by :mod:`flex2anim.keypoints.frames`. Several detections of one frame: the person
tracker, with ``score`` as the quality. The layout follows from the keypoint count (17
``coco17``, 133 ``wholebody133``, ...).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.assemble import RawView
from flex2anim.keypoints.clip import MAX_IMAGE_SIDE, finite_number
from flex2anim.keypoints.frames import frame_numbers
from flex2anim.keypoints.tracker import select_person

#: Confidence given to COCO visibility flag 1 (labelled, not visible: an annotator's guess).
OCCLUDED_CONFIDENCE = 0.5
_FLAG_CONFIDENCE = np.array([0.0, OCCLUDED_CONFIDENCE, 1.0])


def is_coco_results(data: Any) -> bool:
    """A non-empty list of objects with ``image_id`` and ``keypoints``."""
    return (
        isinstance(data, list) and bool(data) and isinstance(data[0], dict)
        and "image_id" in data[0] and "keypoints" in data[0]
    )


def is_coco_annotations(data: Any) -> bool:
    """An object with ``images`` and ``annotations`` lists."""
    return isinstance(data, dict) and isinstance(data.get("annotations"), list) and isinstance(data.get("images"), list)


def read_coco_results(path: Path, data: list, sequence: str | None = None) -> RawView:
    """One view from COCO keypoint results (see the module docstring)."""
    return detections_to_view(path, data, sequence=sequence, flags="auto")


def read_coco_annotations(path: Path, data: dict, sequence: str | None = None) -> RawView:
    """One view from a COCO annotation file (see the module docstring)."""
    images: dict[Any, dict] = {}
    for i, image in enumerate(data["images"]):
        if not isinstance(image, dict) or "id" not in image:
            raise InputError(f"images[{i}] must be an object with an id", path)
        images[_hashable(image["id"])] = image
    detections = []
    for i, item in enumerate(data["annotations"]):
        if not isinstance(item, dict) or "keypoints" not in item or "image_id" not in item:
            raise InputError(f"annotations[{i}]: needs image_id and keypoints", path)
        image = images.get(_hashable(item["image_id"]))
        if image is None:
            raise InputError(f"annotations[{i}]: image_id {item['image_id']!r} is not in images", path)
        name = Path(str(image.get("file_name", image["id"]))).stem
        detections.append({**item, "image_id": name})
    view, kept = _detections(path, detections, sequence, flags="yes", clip_confidence=False)
    sizes = [
        (image.get("width"), image.get("height")) for image in images.values()
        if Path(str(image.get("file_name", image["id"]))).stem in kept
    ]
    width, height = _common_size(sizes, path)
    return RawView(view.name, view.keypoints, path, frames=view.frames, width=width, height=height)


def detections_to_view(
    path: Path, data: list, sequence: str | None = None, flags: str = "auto", clip_confidence: bool = False
) -> RawView:
    """Group ``image_id``/``keypoints``/``score`` detections by frame and pick one person per frame.

    ``flags``: ``"auto"`` reads the third values as COCO visibility flags when all are 0, 1 or 2,
    ``"yes"`` always, ``"no"`` never. Confidences above 1 are an error unless ``clip_confidence``
    (then clipped to ``[0, 1]``).
    """
    return _detections(path, data, sequence, flags, clip_confidence)[0]


def _detections(
    path: Path, data: list, sequence: str | None, flags: str, clip_confidence: bool
) -> tuple[RawView, set[str]]:
    """The view and the image ids (as strings) of the frames kept."""
    arrays = []
    count: int | None = None
    for i, item in enumerate(data):
        if not isinstance(item, dict) or "keypoints" not in item or "image_id" not in item:
            raise InputError(f"detection {i}: needs image_id and keypoints", path)
        keypoints = flat_triples(item["keypoints"], f"detection {i}", path)
        if count is None:
            count = keypoints.shape[0]
        elif keypoints.shape[0] != count:
            raise InputError(f"detection {i}: {keypoints.shape[0]} keypoints, earlier ones have {count}", path)
        arrays.append(keypoints)
    if count is None:
        raise InputError("no detections", path)
    third = np.concatenate([a[:, 2] for a in arrays])
    if flags == "yes" or (flags == "auto" and np.all(np.isin(third, (0.0, 1.0, 2.0))) and np.any(third == 2.0)):
        if not np.all(np.isin(third, (0.0, 1.0, 2.0))):
            raise InputError("keypoint visibility flags must be 0, 1 or 2", path)
        for keypoints in arrays:
            keypoints[:, 2] = _FLAG_CONFIDENCE[keypoints[:, 2].astype(int)]
    elif clip_confidence:
        for keypoints in arrays:
            keypoints[:, 2] = np.clip(keypoints[:, 2], 0.0, 1.0)
    elif np.any(third > 1) or np.any(third < 0):
        i = next(i for i, a in enumerate(arrays) if np.any(a[:, 2] > 1) or np.any(a[:, 2] < 0))
        raise InputError(f"detection {i}: keypoint confidence outside [0, 1]", path)
    ids = [str(item["image_id"]) for item in data]
    unique = list(dict.fromkeys(ids))
    kept, numbers = frame_numbers(unique, path, sequence, "image ids")
    frame_of = {unique[k]: int(n) for k, n in zip(kept, numbers)}
    people: dict[int, list[tuple[np.ndarray, float | None]]] = {}
    for item, image_id, keypoints in zip(data, ids, arrays):
        if image_id not in frame_of or not np.any(keypoints[:, 2] > 0):
            continue
        people.setdefault(frame_of[image_id], []).append((keypoints, finite_number(item.get("score"))))
    if not people:
        raise InputError("no detections with a keypoint", path)
    frames = np.arange(min(people), max(people) + 1)
    candidates = [[p for p, _ in people.get(int(t), [])] for t in frames]
    qualities = [[_quality(p, q) for p, q in people.get(int(t), [])] for t in frames]
    view = RawView(path.stem, select_person(candidates, qualities), path, frames=frames)
    return view, set(frame_of)


def _quality(keypoints: np.ndarray, score: float | None) -> float:
    return float(keypoints[:, 2].mean()) if score is None else float(np.clip(score, 0.0, 1.0))


def flat_triples(values: Any, what: str, path: Path) -> np.ndarray:
    """``[x0, y0, c0, x1, ...]`` as an ``(N, 3)`` float array; :class:`InputError` when malformed."""
    if not isinstance(values, list) or not values or len(values) % 3:
        raise InputError(f"{what}: keypoints must be a non-empty list of x, y, c triples", path)
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise InputError(f"{what}: keypoints hold non-numbers", path)
    try:
        array = np.array(values, dtype=np.float64).reshape(-1, 3)
    except (OverflowError, TypeError, ValueError):
        raise InputError(f"{what}: keypoints hold non-numbers or numbers too large", path) from None
    if not np.all(np.isfinite(array)):
        raise InputError(f"{what}: NaN or infinite keypoint value", path)
    return array


def _hashable(value: Any) -> Any:
    return value if isinstance(value, (int, str)) and not isinstance(value, bool) else repr(value)


def _common_size(sizes: list[tuple[Any, Any]], path: Path) -> tuple[int | None, int | None]:
    valid = {
        (int(w), int(h)) for w, h in sizes
        if all(finite_number(v) is not None and 1 <= v <= MAX_IMAGE_SIDE for v in (w, h))
    }
    if len(valid) > 1:
        listing = ", ".join(f"{w}x{h}" for w, h in sorted(valid))
        raise InputError(f"the images have different sizes ({listing}): one view needs one image size", path)
    return next(iter(valid)) if valid else (None, None)

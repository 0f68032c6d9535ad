"""2D keypoint layouts: the keypoint order of every supported detector output.

Each layout is a tuple of keypoint names in the detector's own order, spelt in one shared
vocabulary (``left_shoulder``, ``neck``, ``head_top``, ...), so that the joint mapping
(:mod:`flex2anim.keypoints.mapping`) can look keypoints up by name in any layout.

Sources of the orders (checked against the projects' documentation):

* ``h36m17``: Human3.6M 17 joints, :data:`flex2anim.skeleton.H36M_NAMES`.
* ``coco17``: COCO person keypoints (also MMPose/RTMPose ``coco``, AlphaPose ``coco``, YOLO pose).
* ``coco18``: OpenPose ``COCO`` model (``POSE_COCO_BODY_PARTS``): COCO plus a neck, OpenPose order.
* ``body25``: OpenPose ``BODY_25`` (``POSE_BODY_25_BODY_PARTS``).
* ``body25b``: OpenPose experimental ``BODY_25B`` (the Pose2Sim demo's model): COCO order, then
  neck, head top and the six foot keypoints.
* ``halpe26``: Halpe full-body 26 body keypoints (AlphaPose ``halpe26``, RTMPose ``body8-halpe26``).
* ``mediapipe33``: MediaPipe Pose / BlazePose 33 landmarks.
* ``wholebody133``: COCO-WholeBody 133 keypoints (MMPose ``coco_wholebody``, RTMW, DWPose): the
  17 COCO body keypoints, 6 foot keypoints (big toe, small toe, heel; left then right), 68 face,
  21 left-hand and 21 right-hand keypoints.
"""

from __future__ import annotations

import numpy as np

from flex2anim.skeleton import H36M_NAMES

_COCO17: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
_FEET: tuple[str, ...] = (
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
)

#: Layout name -> keypoint names in the detector's order.
LAYOUTS: dict[str, tuple[str, ...]] = {
    "h36m17": H36M_NAMES,
    "coco17": _COCO17,
    "coco18": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
        "left_shoulder", "left_elbow", "left_wrist", "right_hip", "right_knee", "right_ankle",
        "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    ),
    "body25": (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
        "left_shoulder", "left_elbow", "left_wrist", "mid_hip",
        "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
        "right_eye", "left_eye", "right_ear", "left_ear",
    ) + _FEET,
    "body25b": _COCO17 + ("neck", "head_top") + _FEET,
    "halpe26": _COCO17 + (
        "head_top", "neck", "mid_hip",
        "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel", "right_heel",
    ),
    "mediapipe33": (
        "nose", "left_eye_inner", "left_eye", "left_eye_outer",
        "right_eye_inner", "right_eye", "right_eye_outer", "left_ear", "right_ear",
        "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
        "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
        "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee",
        "left_ankle", "right_ankle", "left_heel", "right_heel", "left_foot_index", "right_foot_index",
    ),
    "wholebody133": _COCO17 + _FEET + tuple(f"face_{i}" for i in range(68))
    + tuple(f"left_hand_{i}" for i in range(21)) + tuple(f"right_hand_{i}" for i in range(21)),
}

#: Keypoint count -> the layout assumed for it when none is given (25 is ambiguous: see
#: :func:`guess_body25_variant`).
LAYOUT_BY_COUNT: dict[int, str] = {17: "coco17", 18: "coco18", 25: "body25b", 26: "halpe26", 33: "mediapipe33", 133: "wholebody133"}


def layout_names(layout: str) -> tuple[str, ...]:
    """Keypoint names of ``layout``; ``ValueError`` for an unknown layout."""
    try:
        return LAYOUTS[layout]
    except KeyError:
        raise ValueError(f"unknown layout {layout!r} (known: {', '.join(LAYOUTS)})") from None


def mirror_name(name: str) -> str:
    """The keypoint name of the other side: ``left`` <-> ``right`` as an underscore-separated word
    (``left_shoulder`` -> ``right_shoulder``, ``mouth_left`` -> ``mouth_right``); central names unchanged."""
    other = {"left": "right", "right": "left"}
    return "_".join(other.get(word, word) for word in name.split("_"))


def mirror_indices(layout: str) -> np.ndarray:
    """``(N,)`` int: for each keypoint of ``layout``, the index of its other-side counterpart
    (itself for central keypoints, and for keypoints whose names do not say their side, such as
    ``wholebody133``'s ``face_*``)."""
    names = layout_names(layout)
    return np.array([names.index(mirror_name(n)) if mirror_name(n) in names else i for i, n in enumerate(names)])


#: First words of the face keypoints' names (``left_eye_inner``, ``mouth_left``, ``face_12``, ...).
_FACE_WORDS = ("nose", "eye", "ear", "mouth", "face")


def face_indices(layout: str) -> np.ndarray:
    """``(F,)`` int: the keypoints of ``layout`` on the face (nose, eyes, ears, mouth, face contour);
    empty for ``h36m17``, whose ``neck_nose`` is a head joint."""
    words = [name.split("_") for name in layout_names(layout)]
    return np.array([i for i, w in enumerate(words) if w[0] in _FACE_WORDS or (w[0] in ("left", "right") and w[1] in _FACE_WORDS)],
                    dtype=np.int64)


def is_prefix_layout(layout: str, of: str) -> bool:
    """Whether ``layout``'s keypoints are the first keypoints of layout ``of`` (``coco17`` of
    ``wholebody133``, ``body25b`` or ``halpe26``), so that ``of`` data can be read as ``layout``."""
    names, longer = layout_names(layout), layout_names(of)
    return len(names) < len(longer) and longer[: len(names)] == names


def guess_body25_variant(keypoints: np.ndarray) -> str:
    """``body25`` or ``body25b`` for ``(T, 25, 3)`` keypoints, from where the neck lies.

    In ``body25`` keypoint 1 (neck) lies midway between 2 and 5 (the shoulders); in ``body25b``
    keypoint 17 (neck) lies midway between 5 and 6. The variant whose neck is closer to its
    shoulders' midpoint (median over frames, relative to the shoulder distance) wins;
    ``body25b`` when nothing tells.
    """

    def residual(neck: int, left: int, right: int) -> float:
        pts = keypoints[:, [neck, left, right]]
        ok = np.all(pts[..., 2] > 0, axis=1)
        if not np.any(ok):
            return np.inf
        mid = (pts[ok, 1, :2] + pts[ok, 2, :2]) / 2
        span = np.linalg.norm(pts[ok, 1, :2] - pts[ok, 2, :2], axis=1)
        return float(np.median(np.linalg.norm(pts[ok, 0, :2] - mid, axis=1) / np.maximum(span, 1e-6)))

    return "body25" if residual(1, 5, 2) < residual(17, 5, 6) else "body25b"

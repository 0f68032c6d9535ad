"""Accuracy and plausibility metrics of 3D motion, batch-first numpy.

Positions are in **metres** on input; errors are reported in **millimetres** (or cm/frame,
degrees where said).  Arrays of joints are ``(..., P, 3)`` with any leading batch axes
(views, frames); arrays of motions are ``(..., T, P, 3)`` with time on the third-to-last axis.
Every function returns the mean over all batch entries, points and frames as a ``float``;
entries that are not finite (missing joints) are left out of the mean.

The evaluation point set is :data:`EVAL_POINTS`: the 17 Human3.6M joints then the left and
right big toes (the model's 19 input joints), indices into ``skeleton.POINT_NAMES``.
"""

from __future__ import annotations

import numpy as np

from flex2anim.rotations import procrustes_align, rotation_angle_deg
from flex2anim.skeleton import INPUT_INDICES, INPUT_JOINT_NAMES

#: Points evaluated, as indices into ``skeleton.POINT_NAMES`` (H36M 17, then the big toes).
EVAL_POINTS: tuple[int, ...] = INPUT_INDICES
#: The first 17 evaluation points are the Human3.6M joints used by MPJPE protocols #1/#2.
NUM_H36M = 17
ROOT = INPUT_JOINT_NAMES.index("pelvis")
#: Pairs of evaluation points that span exactly one rigid bone of the canonical skeleton (the
#: thorax-shoulder, thorax-nose and ankle-toe spans bend with the pose and are left out).
_BONE_NAMES: tuple[tuple[str, str], ...] = (
    ("right_hip", "pelvis"), ("right_knee", "right_hip"), ("right_ankle", "right_knee"),
    ("left_hip", "pelvis"), ("left_knee", "left_hip"), ("left_ankle", "left_knee"),
    ("spine", "pelvis"), ("thorax", "spine"), ("head_top", "neck_nose"),
    ("left_elbow", "left_shoulder"), ("left_wrist", "left_elbow"),
    ("right_elbow", "right_shoulder"), ("right_wrist", "right_elbow"),
)
#: ``(child, parent)`` pairs of evaluation points that form the bones measured by the length metrics.
EVAL_BONES: tuple[tuple[int, int], ...] = tuple(
    (INPUT_JOINT_NAMES.index(c), INPUT_JOINT_NAMES.index(p)) for c, p in _BONE_NAMES
)
#: ``(left bone, right bone)`` indices into :data:`EVAL_BONES` of mirrored bones.
EVAL_BONE_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, [c for c, _ in _BONE_NAMES].index("right_" + child[5:]))
    for i, (child, _) in enumerate(_BONE_NAMES)
    if child.startswith("left_")
)
#: The big toes among the evaluation points, (left, right): the feet of the skate metric.
EVAL_FEET: tuple[int, int] = (INPUT_JOINT_NAMES.index("left_big_toe"), INPUT_JOINT_NAMES.index("right_big_toe"))

_MM = 1000.0


def _check_points(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim < 2 or pred.shape[-1] != 3:
        raise ValueError(f"pred and gt must both be (..., P, 3), got {pred.shape} and {gt.shape}")
    return pred, gt


def _mean_norm(diff: np.ndarray) -> float:
    """Mean Euclidean norm over the last axis, ignoring non-finite entries; NaN if none is finite."""
    norms = np.linalg.norm(diff, axis=-1)
    finite = np.isfinite(norms)
    return float(norms[finite].mean()) if finite.any() else float("nan")


def root_relative(points: np.ndarray, root: int = ROOT) -> np.ndarray:
    """``(..., P, 3)`` points minus the root point ``points[..., root, :]``."""
    return points - points[..., root : root + 1, :]


def mpjpe(pred: np.ndarray, gt: np.ndarray, root: int | None = ROOT) -> float:
    """Mean per-joint position error (protocol #1), mm.

    Args:
        pred, gt: ``(..., P, 3)`` positions in metres, same frame.
        root: point subtracted from both before comparing (root-relative), or ``None`` for absolute.
    """
    pred, gt = _check_points(pred, gt)
    if root is not None:
        pred, gt = root_relative(pred, root), root_relative(gt, root)
    return _mean_norm(pred - gt) * _MM


def pa_mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Procrustes-aligned MPJPE (protocol #2), mm: per-pose similarity alignment, then MPJPE.

    Args:
        pred, gt: ``(..., P, 3)`` positions in metres.
    """
    pred, gt = _check_points(pred, gt)
    return _mean_norm(procrustes_align(pred, gt) - gt) * _MM


def n_mpjpe(pred: np.ndarray, gt: np.ndarray, root: int = ROOT) -> float:
    """Scale-normalised MPJPE, mm: root-relative, ``pred`` scaled per pose by the least-squares
    factor ``<pred, gt> / <pred, pred>``, then MPJPE.

    Args:
        pred, gt: ``(..., P, 3)`` positions in metres.
    """
    pred, gt = _check_points(pred, gt)
    p, g = root_relative(pred, root), root_relative(gt, root)
    valid = np.all(np.isfinite(p) & np.isfinite(g), axis=-1, keepdims=True)
    p0, g0 = np.where(valid, p, 0.0), np.where(valid, g, 0.0)
    scale = (p0 * g0).sum((-1, -2)) / np.maximum((p0 * p0).sum((-1, -2)), 1e-18)
    return _mean_norm(scale[..., None, None] * p - g) * _MM


def acceleration_error(pred: np.ndarray, gt: np.ndarray, root: int | None = ROOT) -> float:
    """Acceleration error, mm/frame²: mean norm of the difference of the second temporal
    differences ``x[t+1] - 2 x[t] + x[t-1]`` of ``pred`` and ``gt``.

    Args:
        pred, gt: ``(..., T, P, 3)`` motions in metres, ``T >= 3``.
        root: made root-relative first (as protocol #1), or ``None`` for absolute positions.
    """
    pred, gt = _check_points(pred, gt)
    if pred.ndim < 3 or pred.shape[-3] < 3:
        raise ValueError(f"acceleration needs (..., T >= 3, P, 3), got {pred.shape}")
    if root is not None:
        pred, gt = root_relative(pred, root), root_relative(gt, root)

    def accel(x: np.ndarray) -> np.ndarray:
        return x[..., 2:, :, :] - 2.0 * x[..., 1:-1, :, :] + x[..., :-2, :, :]

    return _mean_norm(accel(pred) - accel(gt)) * _MM


def bone_lengths_of(points: np.ndarray) -> np.ndarray:
    """``(..., B)`` lengths (units of ``points``) of :data:`EVAL_BONES` from ``(..., 19, 3)`` points."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[-2:] != (len(EVAL_POINTS), 3):
        raise ValueError(f"expected (..., {len(EVAL_POINTS)}, 3) evaluation points, got {points.shape}")
    child = [c for c, _ in EVAL_BONES]
    parent = [p for _, p in EVAL_BONES]
    return np.linalg.norm(points[..., child, :] - points[..., parent, :], axis=-1)


def _nanmean(values: np.ndarray) -> float:
    finite = np.isfinite(values)
    return float(values[finite].mean()) if finite.any() else float("nan")


def bone_length_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """Bone-length error, mm: mean ``|l_pred - l_gt|`` over :data:`EVAL_BONES` and poses.

    Args:
        pred, gt: ``(..., 19, 3)`` evaluation points in metres (:data:`EVAL_POINTS` order); the
            ground-truth lengths are measured on ``gt`` pose by pose.
    """
    pred, gt = _check_points(pred, gt)
    return _nanmean(np.abs(bone_lengths_of(pred) - bone_lengths_of(gt))) * _MM


def left_right_asymmetry(points: np.ndarray) -> float:
    """Left/right asymmetry, mm: mean ``|l_left - l_right|`` over :data:`EVAL_BONE_PAIRS` and poses.

    Args:
        points: ``(..., 19, 3)`` evaluation points in metres.
    """
    lengths = bone_lengths_of(points)
    left = [a for a, _ in EVAL_BONE_PAIRS]
    right = [b for _, b in EVAL_BONE_PAIRS]
    return _nanmean(np.abs(lengths[..., left] - lengths[..., right])) * _MM


def foot_skate(points: np.ndarray, contacts: np.ndarray, up: np.ndarray) -> float:
    """Foot skate, **cm/frame**: mean horizontal speed of the feet during ground-truth contact.

    The speed of a foot between frames ``t`` and ``t + 1`` counts when the foot is in contact in
    both frames; "horizontal" removes the component along ``up``.

    Args:
        points: ``(..., T, 19, 3)`` absolute evaluation points in metres (feet: :data:`EVAL_FEET`).
        contacts: ``(..., T, 2)`` ground-truth (left, right) contact, boolean or ``[0, 1]`` (> 0.5).
        up: ``(..., 3)`` or ``(..., T, 3)`` unit up direction in the frame of ``points``.

    Returns:
        The mean speed, or NaN when no foot is in contact for two consecutive frames.
    """
    points = np.asarray(points, dtype=np.float64)
    contacts = np.asarray(contacts) > 0.5
    if points.ndim < 3 or contacts.shape != points.shape[:-2][:-1] + (points.shape[-3], 2):
        raise ValueError(f"points (..., T, P, 3) and contacts (..., T, 2) disagree: {points.shape}, {contacts.shape}")
    up = np.asarray(up, dtype=np.float64)
    if up.ndim == points.ndim - 2:
        up = up[..., None, :]
    feet = points[..., list(EVAL_FEET), :]  # (..., T, 2, 3)
    velocity = feet[..., 1:, :, :] - feet[..., :-1, :, :]
    up_t = np.broadcast_to(up, feet.shape[:-2] + (3,))[..., 1:, None, :]
    horizontal = velocity - (velocity * up_t).sum(-1, keepdims=True) * up_t
    speed = np.linalg.norm(horizontal, axis=-1)
    both = contacts[..., 1:, :] & contacts[..., :-1, :]
    chosen = speed[both]
    chosen = chosen[np.isfinite(chosen)]
    return float(chosen.mean() * 100.0) if chosen.size else float("nan")


def contact_f1(pred: np.ndarray, gt: np.ndarray, threshold: float = 0.5) -> float:
    """F1 score of binary foot contacts (in ``[0, 1]``, unitless).

    Args:
        pred: ``(..., 2)`` predicted contact probabilities, positive when ``> threshold``.
        gt: ``(..., 2)`` ground-truth contacts, boolean or ``[0, 1]`` (positive when ``> 0.5``).

    Returns:
        ``2 TP / (2 TP + FP + FN)``; 1 when neither has a positive.
    """
    pred = np.asarray(pred) > threshold
    gt = np.asarray(gt) > 0.5
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt contacts differ in shape: {pred.shape}, {gt.shape}")
    tp = float(np.sum(pred & gt))
    wrong = float(np.sum(pred ^ gt))
    return 1.0 if tp + wrong == 0 else 2.0 * tp / (2.0 * tp + wrong)


def relative_rotations(cam_from_world: np.ndarray) -> np.ndarray:
    """``(K, K, ..., 3, 3)`` rotations ``R_i R_j^T`` (camera ``i`` from camera ``j``) from
    ``(K, ..., 3, 3)`` camera-from-world rotations (or any per-camera rotations that share the
    world factor, e.g. the root's rotation in each camera frame)."""
    r = np.asarray(cam_from_world, dtype=np.float64)
    return r[:, None] @ np.swapaxes(r[None, :], -1, -2)


def relative_rotation_error(pred_cam_from_world: np.ndarray, gt_cam_from_world: np.ndarray) -> float:
    """Relative camera rotation error, degrees: mean angle between estimated and true
    ``R_i R_j^T`` over all camera pairs ``i < j`` (and frames).

    Args:
        pred_cam_from_world, gt_cam_from_world: ``(K, ..., 3, 3)`` camera-from-world rotations
            (each with its own, possibly different, world frame; only relative rotations count).

    Returns:
        The mean angle, or NaN when ``K < 2``.
    """
    pred = relative_rotations(pred_cam_from_world)
    gt = relative_rotations(gt_cam_from_world)
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt camera rotations differ in shape: {pred.shape}, {gt.shape}")
    k = pred.shape[0]
    if k < 2:
        return float("nan")
    i, j = np.triu_indices(k, 1)
    return _nanmean(rotation_angle_deg(pred[i, j], gt[i, j]))

"""Triangulate-then-IK baseline: fit the canonical skeleton to 3D points with scipy least squares.

Unknowns: per frame the root position and the 21 local joint rotations (rotation vectors applied
on the right of a per-frame initial guess), and one set of ``NUM_BONES`` bone lengths for the
whole clip.  Residuals: confidence-weighted distances of the skeleton's evaluation points to the
target points (metres), plus a small pull of every rotation towards its initial guess (which fixes
the unobservable twists).

Solved by alternation: bone lengths measured on the points (medians); then every frame's pose by
``scipy.optimize.least_squares`` (trust region, analytic sparse Jacobian; the frames' problems
are independent and solved together); then the bone lengths
by linear least squares with the poses fixed (the points are linear in the lengths); then the
poses again, warm-started.

The initial guess turns each joint so that its child bone points along the target direction
(the shortest rotation), parent to child, from the T-pose; the root from the hips and the thorax.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from flex2anim.evaluation.metrics import EVAL_POINTS
from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.skeleton import (
    DEFAULT_BONE_LENGTHS, END_SITE_PARENTS, NUM_BONES, NUM_JOINTS, PARENTS, POINT_BONES,
    POINT_DIRECTIONS, POINT_NAMES, POINT_PARENTS, bone_lengths_to_offsets,
)

#: The hips among the evaluation points (Human3.6M order: right, left).
_HIPS = (1, 4)
#: For each joint, the evaluation point whose direction from the joint sets its initial rotation.
_AIM: dict[str, str] = {
    "LeftUpLeg": "LeftLeg", "LeftLeg": "LeftFoot", "LeftFoot": "LeftToeEnd",
    "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "RightFoot": "RightToeEnd",
    "Spine": "Spine1", "Spine1": "Head", "Head": "HeadTop",
    "LeftArm": "LeftForeArm", "LeftForeArm": "LeftHand",
    "RightArm": "RightForeArm", "RightForeArm": "RightHand",
}


@dataclass(frozen=True)
class IKResult:
    """A skeleton fitted to a clip of 3D points.

    Attributes:
        local_rotations: ``(T, 21, 3, 3)`` local joint rotations (root: in the points' frame).
        root_positions: ``(T, 3)`` root positions, metres, in the points' frame.
        bone_lengths: ``(NUM_BONES,)`` fitted lengths, metres.
        points: ``(T, 26, 3)`` all skeleton points of the fit.
        cost: final least-squares cost (half the sum of squared residuals).
    """

    local_rotations: np.ndarray
    root_positions: np.ndarray
    bone_lengths: np.ndarray
    points: np.ndarray
    cost: float


def _measured_lengths(targets: np.ndarray) -> np.ndarray:
    """``(NUM_BONES,)`` bone lengths measured as median target distances, default where unobserved."""
    lengths = DEFAULT_BONE_LENGTHS.copy()
    full = np.full(targets.shape[:1] + (len(POINT_NAMES), 3), np.nan)
    full[:, list(EVAL_POINTS)] = targets
    for bone in range(NUM_BONES):
        spans = [
            np.linalg.norm(full[:, i] - full[:, POINT_PARENTS[i]], axis=-1)
            for i, b in enumerate(POINT_BONES) if b == bone and i > 0
        ]
        values = np.concatenate(spans)
        values = values[np.isfinite(values)]
        if values.size:
            lengths[bone] = np.median(values)
    scale = np.nanmedian(lengths / DEFAULT_BONE_LENGTHS)
    return np.where(np.isfinite(lengths) & (lengths > 0), lengths, DEFAULT_BONE_LENGTHS * scale)


def _initial_rotations(targets: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``(T, 21, 3, 3)`` local rotations aiming each bone at its target, root from the hips and spine."""
    frames = targets.shape[0]
    full = np.full((frames, len(POINT_NAMES), 3), np.nan)
    full[:, list(EVAL_POINTS)] = targets
    name = {n: i for i, n in enumerate(POINT_NAMES)}
    left_right = full[:, name["LeftUpLeg"]] - full[:, name["RightUpLeg"]]
    up = full[:, name["Spine1"]] - full[:, name["Hips"]]
    x = left_right / np.linalg.norm(left_right, axis=-1, keepdims=True)
    z = np.cross(x, up)
    z /= np.linalg.norm(z, axis=-1, keepdims=True)
    root = np.stack([x, np.cross(z, x), z], axis=-1)
    global_rot = np.tile(np.eye(3), (frames, NUM_JOINTS, 1, 1))
    known = np.isfinite(root).all(axis=(-1, -2))
    global_rot[known, 0] = root[known]
    offsets = bone_lengths_to_offsets(lengths)
    for j in range(1, NUM_JOINTS):
        global_rot[:, j] = global_rot[:, PARENTS[j]]
        aim = _AIM.get(POINT_NAMES[j])
        if aim is None:
            continue
        rest = global_rot[:, j] @ _rest_span(name[aim], j, offsets)
        wanted = full[:, name[aim]] - full[:, j]
        valid = np.isfinite(wanted).all(-1)
        if valid.any():
            global_rot[valid, j] = _shortest_rotation(rest[valid], wanted[valid]) @ global_rot[valid, j]
    local = global_rot.copy()
    for j in range(1, NUM_JOINTS):
        local[:, j] = np.swapaxes(global_rot[:, PARENTS[j]], -1, -2) @ global_rot[:, j]
    return local


def _rest_span(point: int, joint: int, offsets: np.ndarray) -> np.ndarray:
    """``(3,)`` rest-pose vector from ``joint`` to its descendant ``point``."""
    span = np.zeros(3)
    while point != joint:
        span += offsets[point]
        point = POINT_PARENTS[point]
    return span


def _shortest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` shortest rotations turning directions ``a`` onto ``b`` (``(N, 3)``)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(sin, (a * b).sum(-1, keepdims=True))
    return Rotation.from_rotvec(axis / np.maximum(sin, 1e-12) * angle).as_matrix()


def _skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices of ``(..., 3)`` vectors."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return out - np.swapaxes(out, -1, -2)


def _right_jacobian(rotvec: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` right Jacobians of SO(3): ``exp(d + e) ~ exp(d) exp(J_r(d) e)``."""
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    k = _skew(rotvec)
    small = theta < 1e-6
    t = np.where(small, 1.0, theta)
    a = np.where(small, 0.5, (1.0 - np.cos(t)) / t**2)
    b = np.where(small, 1.0 / 6.0, (t - np.sin(t)) / t**3)
    return np.eye(3) - a * k + b * (k @ k)


def _ancestors(point: int) -> list[int]:
    """Joints strictly above ``point`` (an index into ``POINT_NAMES``), nearest first."""
    chain = []
    while point > 0:
        point = POINT_PARENTS[point]
        chain.append(point)
    return chain


_PAIRS = np.array([(e, j) for e, q in enumerate(EVAL_POINTS) for j in _ancestors(q)])
_PER_FRAME = 3 + 3 * NUM_JOINTS


def _pose(init: np.ndarray, params: np.ndarray, offsets: np.ndarray, root_init: np.ndarray):
    """Points ``(T, 26, 3)``, joint positions ``(T, 21, 3)``, global rotations ``(T, 21, 3, 3)`` and
    local rotations of the pose parameters ``(T, 66)`` (root offset, rotation vectors)."""
    frames = params.shape[0]
    rotvecs = params[:, 3:].reshape(-1, 3)
    local = init @ Rotation.from_rotvec(rotvecs).as_matrix().reshape(frames, NUM_JOINTS, 3, 3)
    joints, global_rot = forward_kinematics(local, offsets[:NUM_JOINTS], PARENTS, root_init + params[:, :3])
    ends = end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[NUM_JOINTS:])
    return np.concatenate([joints, ends], axis=1), joints, global_rot, local


def _jacobian_pattern(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the non-zeros of the pose Jacobian, in the order
    :func:`_fit_poses` fills them: root-translation blocks, rotation blocks, regulariser."""
    points, rows_per_frame = len(EVAL_POINTS), len(EVAL_POINTS) * 3 + 3 * NUM_JOINTS
    t = np.arange(frames)[:, None, None, None]
    r = np.arange(3)[None, None, :, None]
    c = np.arange(3)[None, None, None, :]
    e = np.arange(points)[None, :, None, None]
    root_rows = t * rows_per_frame + 3 * e + r + 0 * c
    root_cols = t * _PER_FRAME + c + 0 * (e + r)
    pe, pj = _PAIRS[:, 0][None, :, None, None], _PAIRS[:, 1][None, :, None, None]
    rot_rows = t * rows_per_frame + 3 * pe + r + 0 * c
    rot_cols = t * _PER_FRAME + 3 + 3 * pj + c + 0 * r
    i = np.arange(3 * NUM_JOINTS)[None]
    reg_rows = np.arange(frames)[:, None] * rows_per_frame + 3 * points + i
    reg_cols = np.arange(frames)[:, None] * _PER_FRAME + 3 + i
    rows = np.concatenate([root_rows.ravel(), rot_rows.ravel(), reg_rows.ravel()])
    cols = np.concatenate([root_cols.ravel(), rot_cols.ravel(), reg_cols.ravel()])
    return rows, cols


def _fit_poses(
    init: np.ndarray, start: np.ndarray, target: np.ndarray, sqrt_w: np.ndarray,
    offsets: np.ndarray, root_init: np.ndarray, rotation_weight: float,
) -> np.ndarray:
    """Least-squares pose parameters ``(T, 66)`` of all frames (independent problems solved
    together, block-diagonal sparse Jacobian)."""
    frames = start.shape[0]
    eval_index = np.asarray(EVAL_POINTS)
    rows, cols = _jacobian_pattern(frames)
    shape = (frames * (len(EVAL_POINTS) * 3 + 3 * NUM_JOINTS), frames * _PER_FRAME)
    e, j = _PAIRS[:, 0], _PAIRS[:, 1]

    def residuals(flat: np.ndarray) -> np.ndarray:
        params = flat.reshape(frames, _PER_FRAME)
        points = _pose(init, params, offsets, root_init)[0][:, eval_index]
        fit = (sqrt_w * (points - target)).reshape(frames, -1)
        return np.concatenate([fit, rotation_weight * params[:, 3:]], axis=1).ravel()

    def jacobian(flat: np.ndarray) -> csr_matrix:
        params = flat.reshape(frames, _PER_FRAME)
        points, joints, global_rot, _ = _pose(init, params, offsets, root_init)
        jr = _right_jacobian(params[:, 3:].reshape(frames, NUM_JOINTS, 3))
        blocks = -_skew(points[:, eval_index[e]] - joints[:, j]) @ global_rot[:, j] @ jr[:, j]
        root = np.broadcast_to(np.eye(3), (frames, len(EVAL_POINTS), 3, 3)) * sqrt_w[..., None]
        values = np.concatenate([
            root.ravel(), (blocks * sqrt_w[:, e, :, None]).ravel(), np.full(frames * 3 * NUM_JOINTS, rotation_weight),
        ])
        return csr_matrix((values, (rows, cols)), shape=shape)

    fit = least_squares(residuals, start.ravel(), jac=jacobian, method="trf", tr_solver="lsmr", xtol=1e-4, ftol=1e-3)
    return fit.x.reshape(frames, _PER_FRAME)


def _fit_lengths(
    global_rot: np.ndarray, target: np.ndarray, roots: np.ndarray, weights: np.ndarray, prior: np.ndarray
) -> np.ndarray:
    """Linear least-squares bone lengths with the global rotations ``(T, 21, 3, 3)`` and roots fixed.

    ``p_q = root + sum_k G_parent(k) d_k l_bone(k)`` over the chain ``k`` of each point; a small
    ridge towards ``prior`` keeps the lengths of bones no point measures.
    """
    frames = global_rot.shape[0]
    design = np.zeros((frames, len(EVAL_POINTS), 3, NUM_BONES))
    for e, q in enumerate(EVAL_POINTS):
        k = q
        while k > 0:
            design[:, e, :, POINT_BONES[k]] += global_rot[:, POINT_PARENTS[k]] @ POINT_DIRECTIONS[k]
            k = POINT_PARENTS[k]
    sqrt_w = np.sqrt(weights)[:, :, None, None]
    a = (sqrt_w * design).reshape(-1, NUM_BONES)
    b = (sqrt_w[..., 0] * (np.nan_to_num(target) - roots[:, None])).ravel()
    ridge = 0.01 * np.sqrt(frames)
    a = np.concatenate([a, ridge * np.eye(NUM_BONES)])
    b = np.concatenate([b, ridge * prior])
    lengths = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.where(lengths > 1e-3, lengths, prior)


def _root_start(targets: np.ndarray) -> np.ndarray:
    """``(T, 3)`` the root's starting positions: the pelvis point where seen, else the midpoint of
    the hips (a marker set without a pelvis), else the median of those over the clip (zero when
    the clip has none)."""
    pelvis, hips = targets[:, 0], targets[:, list(_HIPS)]
    start = np.where(np.isfinite(pelvis).all(-1, keepdims=True), pelvis, hips.mean(1))
    known = np.isfinite(start).all(-1)
    fill = np.median(start[known], axis=0) if known.any() else np.zeros(3)
    return np.where(known[:, None], start, fill)


def fit_skeleton(
    targets: np.ndarray, weights: np.ndarray | None = None, rotation_weight: float = 0.01, rounds: int = 2
) -> IKResult:
    """Fit the canonical skeleton to a clip of 3D evaluation points.

    Args:
        targets: ``(T, 19, 3)`` points in ``metrics.EVAL_POINTS`` order, metres; NaN = missing.
        weights: ``(T, 19)`` confidences (default 1); 0 for missing points.
        rotation_weight: metres of residual per radian of rotation away from the initial guess.
        rounds: pose fits (bone lengths refitted in between).
    """
    targets = np.asarray(targets, dtype=np.float64)
    frames = targets.shape[0]
    if targets.shape[1:] != (len(EVAL_POINTS), 3):
        raise ValueError(f"targets must be (T, {len(EVAL_POINTS)}, 3), got {targets.shape}")
    weights = np.ones(targets.shape[:2]) if weights is None else np.asarray(weights, dtype=np.float64)
    weights = np.where(np.isfinite(targets).all(-1), weights, 0.0)
    goal = np.nan_to_num(targets)
    lengths = _measured_lengths(targets)
    prior = lengths.copy()
    init = _initial_rotations(targets, lengths)
    root_init = _root_start(targets)
    params = np.zeros((frames, _PER_FRAME))
    sqrt_w = np.sqrt(weights)[..., None]
    for round_ in range(rounds):
        offsets = bone_lengths_to_offsets(lengths)
        params = _fit_poses(init, params, goal, sqrt_w, offsets, root_init, rotation_weight)
        if round_ + 1 < rounds:
            global_rot = _pose(init, params, offsets, root_init)[2]
            lengths = _fit_lengths(global_rot, targets, root_init + params[:, :3], weights, prior)
    points, _, _, local = _pose(init, params, bone_lengths_to_offsets(lengths), root_init)
    residual = np.sqrt(weights)[..., None] * (points[:, list(EVAL_POINTS)] - goal)
    return IKResult(
        local_rotations=local,
        root_positions=root_init + params[:, :3],
        bone_lengths=lengths,
        points=points,
        cost=float(0.5 * np.sum(residual**2)),
    )

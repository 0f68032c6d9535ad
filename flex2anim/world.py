"""World-frame alignment of a reconstruction.

The network predicts the root in each camera's frame (x right, y down, z forward, metres).  The
world frame is built from one *reference view*: the character's trajectory in that camera, turned
so that gravity points down -Y (the up direction is the normal of the floor plane fitted to the
feet in contact, and the mean direction of the spine where the feet give too little), with the
floor at ``y = 0``, and yawed and shifted so that at frame 0 the root is at ``x = z = 0`` and the character faces +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from flex2anim.camera import CAMERA_UP, WORLD_UP
from flex2anim.floor import MIN_FLOOR_POINTS, FloorPlane, fit_floor_plane, sole_heights, spine_up
from flex2anim.kinematics import skeleton_points_chunked
from flex2anim.errors import InputError
from flex2anim.motion import Motion
from flex2anim.rotations import matrix_to_quat, rotation_between
from flex2anim.skeleton import FOOT_JOINTS, JOINT_NAMES, Skeleton

_HIPS, _NECK = JOINT_NAMES.index("Hips"), JOINT_NAMES.index("Neck")


@dataclass(frozen=True)
class WorldAlignment:
    """A rigid map from the reference camera's frame to the world: ``x_w = rotation @ x_c + translation``.

    Attributes:
        rotation: ``(3, 3)`` world-from-camera rotation.
        translation: ``(3,)`` metres.
        floor: the floor plane fitted in the camera frame, or ``None`` when there was none.
        up_from: what gave the up direction: ``"floor"`` (the plane), ``"floor and body"`` (feet
            along a line: the body's up made perpendicular to it), ``"body"`` (the mean body up,
            :func:`body_up`) or ``"camera"`` (the camera's ``-y``, without floor fitting).
    """

    rotation: np.ndarray
    translation: np.ndarray
    floor: FloorPlane | None
    up_from: str


def reference_view_index(names: tuple[str, ...], confidences: np.ndarray, choice: str | int | None) -> int:
    """The reference view: by name, by index (an int or a string of digits), or by default the view
    with the highest mean confidence.

    Args:
        names: ``K`` view names.
        confidences: ``(K, T, N)`` keypoint confidences.
        choice: a name, an index, or ``None``.

    Raises:
        InputError: an unknown name or an index out of range.
    """
    if choice is None:
        return int(np.argmax(np.nan_to_num(confidences).reshape(len(names), -1).mean(axis=1)))
    if isinstance(choice, str) and choice in names:
        return names.index(choice)
    if isinstance(choice, int) or choice.isdigit():
        index = int(choice)
        if 0 <= index < len(names):
            return index
    raise InputError(f"reference view {choice!r} is neither a view name ({', '.join(names)}) nor an index below {len(names)}")


def body_up(points: np.ndarray, standing: np.ndarray | None = None) -> np.ndarray:
    """``(3,)`` unit mean direction from the hips to the neck of ``(T, J + E, 3)`` points
    (:func:`flex2anim.floor.spine_up`, over the ``standing`` frames where there are 10 of them); the
    camera's up when the mean is degenerate."""
    up = spine_up(points[:, _HIPS], points[:, _NECK], standing)
    return CAMERA_UP.copy() if up is None else up


def _yaw_to_face_z(forward: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation about +Y taking the horizontal part of ``forward`` to +Z (identity if vertical)."""
    horizontal = np.array([forward[0], 0.0, forward[2]])
    if np.linalg.norm(horizontal) < 1e-6:
        return np.eye(3)
    angle = np.arctan2(horizontal[0], horizontal[2])
    cos, sin = np.cos(-angle), np.sin(-angle)
    return np.array([[cos, 0.0, sin], [0.0, 1.0, 0.0], [-sin, 0.0, cos]])


def fit_world_alignment(
    skeleton: Skeleton,
    local_rotations: np.ndarray,
    root_rotations: np.ndarray,
    root_positions: np.ndarray,
    contacts: np.ndarray,
    use_floor: bool = True,
    points: np.ndarray | None = None,
) -> WorldAlignment:
    """The world frame from the reference camera's view of the character.

    Args:
        skeleton: the reconstructed skeleton.
        local_rotations: ``(T, J, 3, 3)``; joint 0 is ignored (replaced by ``root_rotations``).
        root_rotations: ``(T, 3, 3)`` root rotation in the reference camera frame.
        root_positions: ``(T, 3)`` root position in the reference camera frame, metres.
        contacts: ``(T, 2)`` bool foot contact labels (left, right).
        use_floor: fit the floor plane to the toe-base joints during contacts (with fewer than 10
            such points, or in the directions they do not span, up is :func:`body_up`);
            ``False``: up is the camera's ``-y``.
        points: the ``(T, J + E, 3)`` camera-frame points these arguments give, when already
            computed (:func:`flex2anim.kinematics.skeleton_points_chunked`).

    Returns:
        the alignment; the floor is at ``y = 0`` (the median sole height during contacts on the
        fitted plane's normal, or else the 2nd percentile of the per-frame lowest sole point; see
        :func:`flex2anim.floor.sole_heights`), the root at ``x = z = 0`` at frame 0, facing +Z.
    """
    if points is None:
        points = skeleton_points_chunked(skeleton, local_rotations, root_positions, root_rotations=root_rotations)
    feet = points[:, list(FOOT_JOINTS)]
    planted = np.asarray(contacts, dtype=bool)
    floor = None
    if use_floor:
        hint = body_up(points, planted.all(axis=1))
        if planted.sum() >= MIN_FLOOR_POINTS:
            floor = fit_floor_plane(feet[planted], hint)
        up, up_from = (hint, "body") if floor is None else (floor.normal, ("floor", "floor and body", "body")[2 - floor.constrained_axes])
    else:
        up, up_from = CAMERA_UP, "camera"
    level = rotation_between(up, WORLD_UP)
    forward = level @ np.asarray(root_rotations[0], dtype=np.float64) @ np.array([0.0, 0.0, 1.0])
    rotation = _yaw_to_face_z(forward) @ level
    soles = sole_heights(points, skeleton, up)
    if floor is not None:
        floor_y = float(np.median(soles[planted]))
    else:
        floor_y = float(np.percentile(soles.min(axis=1), 2.0))
    start = rotation @ root_positions[0]
    translation = np.array([-start[0], -floor_y, -start[2]])
    return WorldAlignment(rotation=rotation, translation=translation, floor=floor, up_from=up_from)


def camera_to_world(alignment: WorldAlignment, root_rotations: np.ndarray, root_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World root track ``((T, 4) XYZW, (T, 3) metres)`` from ``(T, 3, 3)`` rotations and ``(T, 3)``
    positions in the reference camera frame."""
    rotations = alignment.rotation @ np.asarray(root_rotations, dtype=np.float64)
    positions = np.asarray(root_positions, dtype=np.float64) @ alignment.rotation.T + alignment.translation
    return matrix_to_quat(rotations), positions


def remove_horizontal_root_motion(motion: Motion) -> Motion:
    """In-place motion: the root's x and z set to 0 in every frame, its height kept."""
    positions = motion.root_positions.copy()
    positions[:, [0, 2]] = 0.0
    return replace(motion, root_positions=positions)

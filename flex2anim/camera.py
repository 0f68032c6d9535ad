"""The one pinhole camera model of the project.

Conventions
-----------
* Camera frame: OpenCV-like, x right, y down, z forward, metres.
* A camera's pose is its **world-from-camera** rotation ``R`` (columns = the camera's axes in world
  coordinates) and its centre ``C`` in the world: ``X_cam = R^T (X_world - C)``.
* Image units: pixel coordinates relative to the image centre, divided by the long side
  ``F0 = max(width, height)`` (:func:`flex2anim.normalize.pixels_to_image_units`); a focal length in
  image units is ``f' = f_px / F0`` (about 1 for a normal lens) and a point projects to
  ``(u, v) = f' (x / z, y / z)``.

Every function here works on numpy arrays and on torch tensors alike (same type out as in), with
leading batch axes broadcast, so data synthesis, refinement and evaluation share one definition.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from flex2anim.arrays import is_tensor

if TYPE_CHECKING:
    import torch

#: Points nearer than this (metres, along the optical axis) count as behind the camera.
MIN_DEPTH = 0.05
#: World up (Y up).
WORLD_UP = np.array([0.0, 1.0, 0.0])
#: Up in a camera frame (y points down).
CAMERA_UP = np.array([0.0, -1.0, 0.0])
#: A camera's Y-up frame (glTF's camera convention): camera coordinates rotated by pi about x
#: (y down -> up, z forward -> back).
CAMERA_TO_Y_UP = np.diag([1.0, -1.0, -1.0])
#: Focal length in image units assumed when the user gives none (about 53 degrees across the long side).
DEFAULT_FOCAL = 1.0

Array = TypeVar("Array", np.ndarray, "torch.Tensor")


# numpy arrays are rotated with numpy.einsum, tensors with matmul: each gives the same bits as the
# code this module replaced (numpy: data synthesis, evaluation, glTF cameras; torch: refinement).


def _rotate_points(rotations: Any, points: Any, inverse: bool = False) -> Any:
    """``R p`` (``R^T p`` when ``inverse``) for ``(..., 3, 3)`` rotations and ``(..., P, 3)`` points."""
    if is_tensor(points) or is_tensor(rotations):
        return points @ (rotations if inverse else rotations.swapaxes(-1, -2))
    return np.einsum("...ji,...pj->...pi" if inverse else "...ij,...pj->...pi", rotations, points)


def _rotate(rotations: Any, vectors: Any) -> Any:
    """``R v`` for ``(..., 3, 3)`` rotations and ``(..., 3)`` vectors."""
    if is_tensor(vectors) or is_tensor(rotations):
        return (rotations @ vectors[..., None])[..., 0]
    return np.einsum("...ij,...j->...i", rotations, vectors)


def world_to_camera(points: Array, world_from_camera: Array, centres: Array) -> Array:
    """World points in camera frames: ``R^T (X - C)``.

    Args:
        points: ``(..., P, 3)`` world points, metres.
        world_from_camera: ``(..., 3, 3)`` camera orientations ``R``.
        centres: ``(..., 3)`` camera centres ``C``, metres.

    Returns:
        ``(..., P, 3)`` camera-frame points (x right, y down, z forward); the leading axes broadcast.
    """
    return _rotate_points(world_from_camera, points - centres[..., None, :], inverse=True)


def camera_to_world(points: Array, world_from_camera: Array, centres: Array) -> Array:
    """Inverse of :func:`world_to_camera`: ``R x + C`` for ``(..., P, 3)`` camera-frame points."""
    return _rotate_points(world_from_camera, points) + centres[..., None, :]


def project(points: Array, focal: Array | float) -> Array:
    """Perspective projection of camera-frame points to image units.

    Args:
        points: ``(..., P, 3)`` camera-frame points, metres.
        focal: focal length(s) in image units, broadcast against ``(...)``.

    Returns:
        ``(..., P, 2)`` ``f' (x, y) / z``; points nearer than :data:`MIN_DEPTH` are projected as if at
        that depth (finite but meaningless: test them with :func:`in_front`).
    """
    depth = points[..., 2:].clip(min=MIN_DEPTH)
    if not isinstance(focal, (int, float)):
        focal = focal[..., None, None]
    return focal * points[..., :2] / depth


def in_front(points: Array) -> Array:
    """``(..., P)`` bool: camera-frame points ``(..., P, 3)`` in front of the camera."""
    return points[..., 2] > MIN_DEPTH


def look_at(centres: np.ndarray, targets: np.ndarray, up: np.ndarray = WORLD_UP) -> np.ndarray:
    """``(..., 3, 3)`` world-from-camera rotations of cameras at ``centres`` ``(..., 3)`` looking at
    ``targets`` ``(..., 3)`` with no roll (camera x perpendicular to ``up``, camera y pointing away
    from it).

    Raises:
        ValueError: a camera looks along ``up`` (its roll is undefined).
    """
    forward = np.asarray(targets, dtype=np.float64) - np.asarray(centres, dtype=np.float64)
    forward = forward / np.linalg.norm(forward, axis=-1, keepdims=True)
    right = np.cross(forward, up)
    norm = np.linalg.norm(right, axis=-1, keepdims=True)
    if np.any(norm < 1e-6):
        raise ValueError("a camera looks straight up or down; its roll is undefined")
    right = right / norm
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=-1)


def root_tracks_to_cameras(
    world_root_rotations: Array, world_root_positions: Array, camera_root_rotations: Array, camera_root_positions: Array
) -> tuple[Array, Array]:
    """Camera poses implied by the root seen in the world and in each camera.

    ``R_world_from_cam = R_root_world R_root_cam^T`` and ``C = p_root_world - R_world_from_cam p_root_cam``.

    Args:
        world_root_rotations: ``(..., 3, 3)`` the root's rotation in the world.
        world_root_positions: ``(..., 3)`` the root's position in the world, metres.
        camera_root_rotations: ``(..., 3, 3)`` the root's rotation in the camera frame.
        camera_root_positions: ``(..., 3)`` the root's position in the camera frame, metres.

    Returns:
        ``(world-from-camera rotations (..., 3, 3), centres (..., 3))``.
    """
    world_from_camera = world_root_rotations @ camera_root_rotations.swapaxes(-1, -2)
    centres = world_root_positions - _rotate(world_from_camera, camera_root_positions)
    return world_from_camera, centres


def cameras_to_root_tracks(
    world_from_camera: Array, centres: Array, world_root_rotations: Array, world_root_positions: Array
) -> tuple[Array, Array]:
    """Inverse of :func:`root_tracks_to_cameras`: the root as each camera sees it.

    Returns:
        ``(root rotations in the camera frame (..., 3, 3), root positions in the camera frame (..., 3))``.
    """
    camera_from_world = world_from_camera.swapaxes(-1, -2)
    rotations = camera_from_world @ world_root_rotations
    positions = _rotate(camera_from_world, world_root_positions - centres)
    return rotations, positions

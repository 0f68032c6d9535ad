"""Pinhole projection in the OpenCV convention.

Camera frame: x right, y down, z forward (metres).  A camera pose is its world-from-camera
rotation ``R`` (columns = camera axes in world coordinates, world Y up) and its centre ``C``:
``X_cam = R^T (X_world - C)``.  Pixels: ``x = f X / Z + c_x``, ``y = f Y / Z + c_y`` with the
origin at the top-left corner of the image.
"""

from __future__ import annotations

import numpy as np

#: Points nearer than this (metres, along the optical axis) count as behind the camera.
MIN_DEPTH = 0.05


def world_to_camera(points: np.ndarray, rotations: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """World points into camera frames.

    Args:
        points: ``(T, P, 3)`` world points, metres.
        rotations: ``(K, T, 3, 3)`` world-from-camera rotations.
        centres: ``(K, T, 3)`` camera centres in the world, metres.

    Returns:
        ``(K, T, P, 3)`` points in each camera frame (x right, y down, z forward).
    """
    if points.ndim != 3 or rotations.shape[-2:] != (3, 3) or centres.shape != rotations.shape[:-1]:
        raise ValueError(f"bad shapes: points {points.shape}, rotations {rotations.shape}, centres {centres.shape}")
    relative = points[None] - centres[:, :, None, :]
    return np.einsum("ktji,ktpj->ktpi", rotations, relative)


def camera_to_pixels(points: np.ndarray, focal_px: np.ndarray, principal_px: np.ndarray) -> np.ndarray:
    """Perspective projection of camera-frame points.

    Args:
        points: ``(K, T, P, 3)`` camera-frame points, metres.
        focal_px: ``(K, T)`` focal lengths in pixels (square pixels).
        principal_px: ``(K, 2)`` principal points in pixels.

    Returns:
        ``(K, T, P, 2)`` pixel coordinates; points at depth below :data:`MIN_DEPTH` get
        meaningless (but finite) values: test them with :func:`in_front`.
    """
    depth = np.maximum(points[..., 2:], MIN_DEPTH)
    return focal_px[:, :, None, None] * points[..., :2] / depth + principal_px[:, None, None, :]


def in_front(points: np.ndarray) -> np.ndarray:
    """``(..., P)`` bool: camera-frame points ``(..., P, 3)`` in front of the camera."""
    return points[..., 2] > MIN_DEPTH

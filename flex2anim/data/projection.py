"""Pixels of camera-frame points for the synthetic training samples (:mod:`flex2anim.camera` projection).

Pixels: ``x = f X / Z + c_x``, ``y = f Y / Z + c_y`` with the origin at the top-left corner of the image
(camera frame x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np

from flex2anim.camera import project


def camera_to_pixels(points: np.ndarray, focal_px: np.ndarray, principal_px: np.ndarray) -> np.ndarray:
    """Perspective projection of camera-frame points to pixels.

    Args:
        points: ``(K, T, P, 3)`` camera-frame points, metres.
        focal_px: ``(K, T)`` focal lengths in pixels (square pixels).
        principal_px: ``(K, 2)`` principal points in pixels.

    Returns:
        ``(K, T, P, 2)`` pixel coordinates; points nearer than :data:`flex2anim.camera.MIN_DEPTH` get
        meaningless (but finite) values: test them with :func:`flex2anim.camera.in_front`.
    """
    return project(points, focal_px) + principal_px[:, None, None, :]

"""Pixel projection matrices and confidence-weighted DLT triangulation, batch-first numpy.

The camera model is :mod:`flex2anim.camera`'s: camera frames are OpenCV-like: x right, y down, z forward.  A camera is given by its
world-from-camera rotation ``R`` (``(..., 3, 3)``), its centre ``c`` in the world (metres), its
focal length ``f`` and principal point ``(cx, cy)`` in pixels; a world point ``X`` is seen at
``x_cam = R^T (X - c)`` and the pixel ``(f x/z + cx, f y/z + cy)``.
"""

from __future__ import annotations

import numpy as np


def intrinsics_matrix(focal_px: np.ndarray, principal_px: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` intrinsic matrices from ``(...)`` focal lengths and ``(..., 2)`` principal points, pixels."""
    focal = np.asarray(focal_px, dtype=np.float64)
    principal = np.asarray(principal_px, dtype=np.float64)
    shape = np.broadcast_shapes(focal.shape, principal.shape[:-1])
    k = np.zeros(shape + (3, 3))
    k[..., 0, 0] = focal
    k[..., 1, 1] = focal
    k[..., :2, 2] = principal
    k[..., 2, 2] = 1.0
    return k


def projection_matrices(
    world_from_camera: np.ndarray, centres: np.ndarray, focal_px: np.ndarray, principal_px: np.ndarray
) -> np.ndarray:
    """``(..., 3, 4)`` pixel projection matrices ``K [R^T | -R^T c]``.

    Args:
        world_from_camera: ``(..., 3, 3)`` camera orientations in the world.
        centres: ``(..., 3)`` camera centres, metres, world.
        focal_px: ``(...)`` focal lengths, pixels.
        principal_px: ``(..., 2)`` principal points, pixels.
    """
    cam_from_world = np.swapaxes(np.asarray(world_from_camera, dtype=np.float64), -1, -2)
    t = -(cam_from_world @ np.asarray(centres, dtype=np.float64)[..., None])
    return intrinsics_matrix(focal_px, principal_px) @ np.concatenate([cam_from_world, t], axis=-1)


def project(points: np.ndarray, projections: np.ndarray) -> np.ndarray:
    """``(..., P, 2)`` pixels of ``(..., P, 3)`` points through ``(..., 3, 4)`` projections."""
    homogeneous = np.einsum("...ij,...pj->...pi", projections[..., :3], points) + projections[..., None, :, 3]
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def _midpoints(pixels: np.ndarray, weights: np.ndarray, projections: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares points nearest to the viewing rays, and their mean distance to the
    camera centres: ``((..., N, 3), (..., N))``.  Arguments as :func:`triangulate`, ``weights``
    already zero for missing observations."""
    m = projections[..., :3]
    centres = -np.linalg.solve(m, projections[..., 3:])[..., 0]  # (K, ..., 1, 3)
    homogeneous = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    rays = np.linalg.solve(m, homogeneous[..., None])[..., 0]
    rays = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    perp = np.eye(3) - rays[..., :, None] * rays[..., None, :]  # (K, ..., N, 3, 3)
    w = weights[..., None, None]
    lhs = (w * perp).sum(0) + 1e-9 * np.eye(3)
    rhs = (w * perp @ centres[..., None]).sum(0)
    points = np.linalg.solve(lhs, rhs)[..., 0]
    distance = (weights * np.linalg.norm(centres - points, axis=-1)).sum(0) / np.maximum(weights.sum(0), 1e-12)
    return points, np.maximum(distance, 1e-6)


def triangulate(pixels: np.ndarray, weights: np.ndarray, projections: np.ndarray) -> np.ndarray:
    """Confidence-weighted linear (DLT) triangulation.

    Each view contributes the two rows ``w (x P_3 - P_1)`` and ``w (y P_3 - P_2)``, each row
    normalised to unit length first so that ``w`` alone sets a view's influence; the point is the
    right singular vector of the smallest singular value.  For conditioning the system is solved
    in a frame centred on the point nearest to the rays and scaled by its distance to the cameras
    (without it, inconsistent rays can send the algebraic solution towards infinity).

    Args:
        pixels: ``(K, ..., N, 2)`` observations of ``N`` points in ``K`` views, pixels.
        weights: ``(K, ..., N)`` confidences; 0 (or a non-finite pixel) means missing.
        projections: ``(K, ..., 3, 4)`` projection matrices, broadcast over the points.

    Returns:
        ``(..., N, 3)`` points in the world frame of the projections; NaN where fewer than two
        views see a point or where the solution lies behind a camera that sees it.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if pixels.shape[-1] != 2 or weights.shape != pixels.shape[:-1]:
        raise ValueError(f"pixels (K, ..., N, 2) and weights (K, ..., N) disagree: {pixels.shape}, {weights.shape}")
    projections = np.asarray(projections, dtype=np.float64)[..., None, :, :]
    seen = np.isfinite(pixels).all(-1) & (weights > 0)
    weights = np.where(seen, weights, 0.0)
    xy = np.where(seen[..., None], pixels, 0.0)
    centre, scale = _midpoints(xy, weights, projections)
    frame = np.zeros(centre.shape[:-1] + (4, 4))
    frame[..., :3, :3] = scale[..., None, None] * np.eye(3)
    frame[..., :3, 3] = centre
    frame[..., 3, 3] = 1.0
    local = projections @ frame  # (K, ..., N, 3, 4): X = centre + scale * X_local
    rows = np.stack(
        [xy[..., 0:1] * local[..., 2, :] - local[..., 0, :], xy[..., 1:2] * local[..., 2, :] - local[..., 1, :]],
        axis=-2,
    )  # (K, ..., N, 2, 4)
    rows = rows / np.maximum(np.linalg.norm(rows, axis=-1, keepdims=True), 1e-12)
    rows = rows * weights[..., None, None]
    system = np.moveaxis(rows, 0, -3)  # (..., N, K, 2, 4)
    system = system.reshape(system.shape[:-3] + (-1, 4))
    # The right singular vector of the smallest singular value, as the eigenvector of the smallest
    # eigenvalue of the 4 x 4 normal matrix (about 2.5x faster than the SVD; the system is conditioned).
    _, vectors = np.linalg.eigh(np.swapaxes(system, -1, -2) @ system)
    homogeneous = vectors[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        points = centre + scale[..., None] * homogeneous[..., :3] / homogeneous[..., 3:4]
    depth = np.einsum("...j,...j->...", projections[..., 2, :3], points) + projections[..., 2, 3]
    valid = (seen.sum(0) >= 2) & np.all((depth > 0) | ~seen, axis=0)
    return np.where(valid[..., None], points, np.nan)

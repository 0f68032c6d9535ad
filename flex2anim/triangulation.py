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


def _homogeneous(points: np.ndarray, projections: np.ndarray) -> np.ndarray:
    """``(..., P, 3)`` homogeneous pixels (the last one the depth) of ``(..., P, 3)`` points through
    ``(..., 3, 4)`` projections (the leading axes broadcast)."""
    return np.einsum("...ij,...pj->...pi", projections[..., :3], points) + projections[..., None, :, 3]


def project(points: np.ndarray, projections: np.ndarray) -> np.ndarray:
    """``(..., P, 2)`` pixels of ``(..., P, 3)`` points through ``(..., 3, 4)`` projections."""
    homogeneous = _homogeneous(points, projections)
    return homogeneous[..., :2] / homogeneous[..., 2:3]


def _rays(pixels: np.ndarray, projections: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``((K, ..., 1, 3) camera centres, (K, ..., N, 3) unit viewing rays)`` of ``(K, ..., N, 2)``
    pixels through ``(K, ..., 1, 3, 4)`` projections."""
    m = projections[..., :3]
    centres = -np.linalg.solve(m, projections[..., 3:])[..., 0]
    homogeneous = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    rays = np.linalg.solve(m, homogeneous[..., None])[..., 0]
    return centres, rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def _midpoints(centres: np.ndarray, rays: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares points nearest to the viewing rays (:func:`_rays`), and their mean
    distance to the camera centres: ``((..., N, 3), (..., N))``; ``weights`` ``(K, ..., N)`` already
    zero for missing observations."""
    perp = np.eye(3) - rays[..., :, None] * rays[..., None, :]  # (K, ..., N, 3, 3)
    w = weights[..., None, None]
    lhs = (w * perp).sum(0) + 1e-9 * np.eye(3)
    rhs = (w * perp @ centres[..., None]).sum(0)
    points = np.linalg.solve(lhs, rhs)[..., 0]
    distance = (weights * np.linalg.norm(centres - points, axis=-1)).sum(0) / np.maximum(weights.sum(0), 1e-12)
    return points, np.maximum(distance, 1e-6)


def triangulate(pixels: np.ndarray, weights: np.ndarray, projections: np.ndarray, min_parallax_deg: float = 0.0) -> np.ndarray:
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
        min_parallax_deg: a point is left undetermined where no two views that see it look at it
            from directions this many degrees apart (their rays fix no depth: cameras side by side).

    Returns:
        ``(..., N, 3)`` points in the world frame of the projections; NaN where fewer than two
        views see a point, where the solution lies behind a camera that sees it, or where the views'
        rays are nearer parallel than ``min_parallax_deg``.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if pixels.shape[-1] != 2 or weights.shape != pixels.shape[:-1]:
        raise ValueError(f"pixels (K, ..., N, 2) and weights (K, ..., N) disagree: {pixels.shape}, {weights.shape}")
    projections = np.asarray(projections, dtype=np.float64)[..., None, :, :]
    seen = np.isfinite(pixels).all(-1) & (weights > 0)
    weights = np.where(seen, weights, 0.0)
    xy = np.where(seen[..., None], pixels, 0.0)
    centres, rays = _rays(xy, projections)
    centre, scale = _midpoints(centres, rays, weights)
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
    if min_parallax_deg > 0:
        cosines = np.einsum("a...i,b...i->ab...", rays, rays)
        both = seen[:, None] & seen[None]
        valid &= np.where(both, cosines, 1.0).min(axis=(0, 1)) <= np.cos(np.radians(min_parallax_deg))
    return np.where(valid[..., None], points, np.nan)


def reprojection_errors(points: np.ndarray, pixels: np.ndarray, projections: np.ndarray) -> np.ndarray:
    """``(K, ..., N)`` distances between ``(..., N, 3)`` points projected through ``(K, ..., 3, 4)``
    projections and ``(K, ..., N, 2)`` observations (pixel units; infinite behind a camera, NaN
    where a point or an observation is missing)."""
    homogeneous = _homogeneous(np.asarray(points, dtype=np.float64)[None], np.asarray(projections, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = np.linalg.norm(homogeneous[..., :2] / homogeneous[..., 2:3] - pixels, axis=-1)
    return np.where(homogeneous[..., 2] > 0, distance, np.inf)


def consensus_triangulation(pixels: np.ndarray, weights: np.ndarray, projections: np.ndarray, threshold: float,
                            expected: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Triangulation by the largest set of views that agree (RANSAC over the pairs of views).

    Every pair of views that sees a point gives a candidate (:func:`triangulate` of the pair); its
    inliers are the views that see the point within ``threshold`` of the candidate's projection.
    The candidate with the most inliers wins; between candidates with as many, the one nearest to
    ``expected`` (where a point should be, e.g. a body model's joint), else the one whose inliers
    fit best.  The point is then the triangulation of its inliers.  Two outliers can agree with each
    other; with three views and one outlier, a pair with the outlier can explain two views as well as
    the right pair does: ``expected`` decides such ties.

    Args:
        pixels, weights, projections: as :func:`triangulate`.
        threshold: largest reprojection error of an inlier, pixel units.
        expected: ``(..., N, 3)`` points that break ties, or ``None``.

    Returns:
        ``(..., N, 3)`` points (NaN where no two views agree) and ``(K, ..., N)`` bool inliers.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    seen = np.isfinite(pixels).all(-1) & (weights > 0)
    views = len(pixels)
    best_count = np.zeros(seen.shape[1:], dtype=np.int64)
    best_tie = np.full(seen.shape[1:], np.inf)
    best_inliers = np.zeros_like(seen)
    for i in range(views):
        for j in range(i + 1, views):
            candidate = triangulate(pixels[[i, j]], weights[[i, j]], projections[[i, j]])
            errors = reprojection_errors(candidate, pixels, projections)
            inliers = seen & (errors <= threshold)
            count = inliers.sum(0)
            if expected is not None:
                tie = np.linalg.norm(candidate - expected, axis=-1)
            else:
                tie = np.where(inliers, errors, 0.0).sum(0)
            better = np.isfinite(candidate).all(-1) & inliers[i] & inliers[j] & (
                (count > best_count) | ((count == best_count) & (tie < best_tie)))
            best_count = np.where(better, count, best_count)
            best_tie = np.where(better, tie, best_tie)
            best_inliers = np.where(better[None], inliers, best_inliers)
    points = triangulate(pixels, np.where(best_inliers, weights, 0.0), projections)
    return points, best_inliers & np.isfinite(points).all(-1)[None]

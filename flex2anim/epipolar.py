"""Cameras from 2D keypoints alone (known intrinsics): the refinement's second start and the "estimated cameras" baseline.

For every camera ``k > 0`` the essential matrix between view 0 and view ``k`` is fitted to the
keypoint correspondences (all joints of all frames of a window) with the normalised eight-point
algorithm inside RANSAC (Sampson distance), decomposed into the rotation and the direction of
the translation (keeping the one of the four solutions that puts the most points in front of both
cameras), and refined by minimising the robust (Huber) Sampson distance over all correspondences.
The pairwise baselines are then brought to one scale by comparing the depths in camera 0
of the points each pair triangulates.  The result is up to one global scale: camera 0 is the
reference (identity, origin) and ``|t_1| = 1``.

Convention: a point ``X`` in camera 0's frame is ``R_k X + t_k`` in camera ``k``'s frame, and the
essential matrix satisfies ``x_k^T E x_0 = 0`` for normalised image points ``x = K^-1 (u, v, 1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from flex2anim.triangulation import triangulate

_SAMPLE = 8
#: Correspondences on which RANSAC scores its hypotheses (a random subset of larger sets).
_SCORED = 1000


@dataclass(frozen=True)
class EstimatedCameras:
    """Cameras relative to camera 0, up to one scale.

    Attributes:
        cam_from_ref: ``(K, ..., 3, 3)`` rotation from camera 0's frame to camera ``k``'s
            (``...``: frames for moving cameras, none for static ones); ``cam_from_ref[0] = I``.
        translations: ``(K, ..., 3)`` camera ``k``'s translation ``t_k`` (unit of the scale).
        inlier_ratio: ``(K,)`` fraction of correspondences RANSAC kept per camera (1 for camera 0).
    """

    cam_from_ref: np.ndarray
    translations: np.ndarray
    inlier_ratio: np.ndarray

    def projections(self) -> np.ndarray:
        """``(K, ..., 3, 4)`` normalised-coordinate projections ``[R_k | t_k]``."""
        return np.concatenate([self.cam_from_ref, self.translations[..., None]], axis=-1)


def normalised_points(pixels: np.ndarray, focal_px: np.ndarray, principal_px: np.ndarray) -> np.ndarray:
    """``(..., N, 2)`` normalised image coordinates ``((u - cx) / f, (v - cy) / f)`` of pixels;
    ``focal_px`` ``(...)`` and ``principal_px`` ``(..., 2)`` broadcast against the leading axes."""
    focal = np.asarray(focal_px, dtype=np.float64)[..., None, None]
    principal = np.asarray(principal_px, dtype=np.float64)[..., None, :]
    return (np.asarray(pixels, dtype=np.float64) - principal) / focal


def _hartley(points: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` similarity moving ``(..., N, 2)`` points to zero mean and mean norm sqrt(2)."""
    mean = points.mean(-2)
    spread = np.linalg.norm(points - mean[..., None, :], axis=-1).mean(-1)
    s = np.sqrt(2.0) / np.maximum(spread, 1e-12)
    t = np.zeros(points.shape[:-2] + (3, 3))
    t[..., 0, 0] = s
    t[..., 1, 1] = s
    t[..., :2, 2] = -s[..., None] * mean
    t[..., 2, 2] = 1.0
    return t


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)


def eight_point(x0: np.ndarray, xk: np.ndarray) -> np.ndarray:
    """Essential matrices from ``(..., N >= 8, 2)`` normalised correspondences, Hartley-normalised
    eight-point algorithm with the singular values forced to ``(1, 1, 0)``; ``(..., 3, 3)``."""
    t0, tk = _hartley(x0), _hartley(xk)
    h0 = np.einsum("...ij,...nj->...ni", t0, _homogeneous(x0))
    hk = np.einsum("...ij,...nj->...ni", tk, _homogeneous(xk))
    system = (hk[..., :, :, None] * h0[..., :, None, :]).reshape(h0.shape[:-1] + (9,))
    # The least-squares null vector: the 9 x 9 normal matrix's eigenvector of the smallest eigenvalue
    # (an SVD of the N x 9 system also builds its N x N left factor).
    _, vectors = np.linalg.eigh(np.swapaxes(system, -1, -2) @ system)
    e = vectors[..., 0].reshape(system.shape[:-2] + (3, 3))
    e = np.swapaxes(tk, -1, -2) @ e @ t0
    u, _, vt = np.linalg.svd(e)
    return u @ np.diag([1.0, 1.0, 0.0]) @ vt


def sampson_distance(essential: np.ndarray, x0: np.ndarray, xk: np.ndarray) -> np.ndarray:
    """``(..., N)`` first-order geometric error (normalised units) of correspondences under
    ``(..., 3, 3)`` essential matrices."""
    h0, hk = _homogeneous(x0), _homogeneous(xk)
    e_x0 = np.einsum("...ij,...nj->...ni", essential, h0)
    et_xk = np.einsum("...ji,...nj->...ni", essential, hk)
    numerator = (hk * e_x0).sum(-1) ** 2
    denominator = e_x0[..., 0] ** 2 + e_x0[..., 1] ** 2 + et_xk[..., 0] ** 2 + et_xk[..., 1] ** 2
    return np.sqrt(numerator / np.maximum(denominator, 1e-18))


def ransac_essential(
    x0: np.ndarray, xk: np.ndarray, threshold: float, rng: np.random.Generator, iterations: int = 256
) -> tuple[np.ndarray, np.ndarray]:
    """Robust essential matrix from ``(N, 2)`` normalised correspondences.

    Args:
        threshold: inlier Sampson distance, normalised units (pixels / focal length).

    Returns:
        ``(E (3, 3), inliers (N,) bool)``; ``E`` is refitted to all inliers of the best sample.
    """
    n = x0.shape[0]
    if n < _SAMPLE:
        raise ValueError(f"an essential matrix needs at least {_SAMPLE} correspondences, got {n}")
    samples = np.argpartition(rng.random((iterations, n)), _SAMPLE, axis=1)[:, :_SAMPLE]
    hypotheses = eight_point(x0[samples], xk[samples])
    # The hypotheses are scored on at most _SCORED correspondences; the best one's inliers on all.
    scored = rng.choice(n, _SCORED, replace=False) if n > _SCORED else np.arange(n)
    votes = (sampson_distance(hypotheses, x0[None, scored], xk[None, scored]) < threshold).sum(1)
    best = sampson_distance(hypotheses[np.argmax(votes)], x0, xk) < threshold
    if best.sum() < _SAMPLE:
        best = np.ones(n, dtype=bool)
    essential = eight_point(x0[best], xk[best])
    return essential, sampson_distance(essential, x0, xk) < threshold


def decompose_essential(essential: np.ndarray, x0: np.ndarray, xk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation and unit translation of an essential matrix that pass the cheirality check.

    Of the four ``(R, t)`` solutions, the one that triangulates the most of the ``(N, 2)``
    normalised correspondences in front of both cameras.

    Returns:
        ``(R (3, 3), t (3,))`` with ``X_k = R X_0 + t`` and ``|t| = 1``.
    """
    u, _, vt = np.linalg.svd(essential)
    if np.linalg.det(u) < 0:
        u = -u
    if np.linalg.det(vt) < 0:
        vt = -vt
    w = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    reference = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1)
    best, best_count = None, -1
    for rot in (u @ w @ vt, u @ w.T @ vt):
        for t in (u[:, 2], -u[:, 2]):
            projections = np.stack([reference, np.concatenate([rot, t[:, None]], axis=1)])
            points = triangulate(np.stack([x0, xk]), np.ones((2, len(x0))), projections)
            depth_k = points @ rot[2] + t[2]
            count = int(np.sum((points[:, 2] > 0) & (depth_k > 0)))
            if count > best_count:
                best, best_count = (rot, t), count
    return best


def essential_from_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` essential matrices ``[t]_x R`` of ``(..., 3, 3)`` rotations and ``(..., 3)`` translations."""
    t = np.asarray(translation, dtype=np.float64)
    cross = np.zeros(t.shape[:-1] + (3, 3))
    cross[..., 0, 1], cross[..., 0, 2], cross[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    cross = cross - np.swapaxes(cross, -1, -2)
    return cross @ rotation


def refine_pose(
    rotation: np.ndarray, translation: np.ndarray, x0: np.ndarray, xk: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose minimising the robust (Huber, ``scale``) Sampson distance of ``(N, 2)``
    correspondences, from an initial ``(R (3, 3), t (3,))``; returns ``(R, t)`` with ``|t| = 1``."""

    def residuals(params: np.ndarray) -> np.ndarray:
        rot = Rotation.from_rotvec(params[:3]).as_matrix() @ rotation
        return sampson_distance(essential_from_pose(rot, params[3:]), x0, xk)

    start = np.concatenate([np.zeros(3), translation / np.linalg.norm(translation)])
    fit = least_squares(residuals, start, loss="huber", f_scale=scale, method="trf")
    t = fit.x[3:]
    return Rotation.from_rotvec(fit.x[:3]).as_matrix() @ rotation, t / np.linalg.norm(t)


def _relative_pose(x0: np.ndarray, xk: np.ndarray, threshold: float, rng: np.random.Generator):
    essential, inliers = ransac_essential(x0, xk, threshold, rng)
    if inliers.sum() < _SAMPLE:
        inliers = np.ones(len(x0), dtype=bool)
    rot, t = decompose_essential(essential, x0[inliers], xk[inliers])
    rot, t = refine_pose(rot, t, x0, xk, threshold)
    inliers = sampson_distance(essential_from_pose(rot, t), x0, xk) < threshold
    rot, t = decompose_essential(essential_from_pose(rot, t), x0[inliers], xk[inliers]) if inliers.sum() >= _SAMPLE else (rot, t)
    return rot, t, inliers


def _pair_scale(points: np.ndarray, seen: np.ndarray, rotations: np.ndarray, translations: np.ndarray, cam: int) -> float:
    """Factor bringing pair ``(0, cam)``'s baseline to pair ``(0, 1)``'s scale: the median ratio of
    the camera-0 depths that the two pairs triangulate for the points all three views see."""
    common = seen[0] & seen[1] & seen[cam]
    if not common.any():
        return 1.0

    def depth(other: int) -> np.ndarray:
        projections = np.concatenate([rotations[[0, other]], translations[[0, other], :, None]], axis=-1)
        obs = points[[0, other]][:, common]
        return triangulate(obs, np.ones(obs.shape[:-1]), projections)[:, 2]

    ratio = depth(1) / depth(cam)
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    return float(np.median(ratio)) if ratio.size else 1.0


def estimate_cameras(
    keypoints_px: np.ndarray,
    focal_px: np.ndarray,
    principal_px: np.ndarray,
    rng: np.random.Generator,
    window: int | None = None,
    threshold_px: float = 4.0,
) -> EstimatedCameras:
    """Relative cameras of ``K >= 2`` views from their keypoints of one person.

    Args:
        keypoints_px: ``(K, T, N, 3)`` pixel ``x, y`` and confidence (0 = missing).
        focal_px: ``(K,)`` or ``(K, T)`` focal lengths, pixels (the known intrinsics).
        principal_px: ``(K, 2)`` principal points, pixels.
        rng: random generator for RANSAC (seeded by the caller).
        window: ``None`` for static cameras (one estimate from all frames), or the number of
            frames per independent estimate for moving cameras (cameras assumed still within it).
        threshold_px: RANSAC inlier threshold, pixels.

    Returns:
        Static: ``cam_from_ref (K, 3, 3)``; moving: ``(K, T, 3, 3)`` (and translations alike).
    """
    keypoints_px = np.asarray(keypoints_px, dtype=np.float64)
    k, frames = keypoints_px.shape[:2]
    if k < 2:
        raise ValueError("estimating cameras needs at least two views")
    focal = np.broadcast_to(np.asarray(focal_px, dtype=np.float64).reshape(k, -1), (k, frames))
    principal = np.asarray(principal_px, dtype=np.float64)[:, None, :]
    points = normalised_points(keypoints_px[..., :2], focal, principal)  # (K, T, N, 2)
    seen = (keypoints_px[..., 2] > 0) & np.isfinite(points).all(-1)
    span = frames if window is None else int(window)
    starts = range(0, frames, span)
    rotations = np.tile(np.eye(3), (k, len(starts), 1, 1))
    translations = np.zeros((k, len(starts), 3))
    inlier_counts = np.zeros(k)
    totals = np.zeros(k)
    for w, start in enumerate(starts):
        sl = slice(start, start + span)
        for cam in range(1, k):
            both = seen[0, sl] & seen[cam, sl]
            if both.sum() < _SAMPLE:
                raise ValueError(f"views 0 and {cam} share fewer than {_SAMPLE} keypoints in frames {start}+")
            rot, t, inliers = _relative_pose(points[0, sl][both], points[cam, sl][both], threshold_px / focal[cam, sl].mean(), rng)
            inlier_counts[cam] += inliers.sum()
            totals[cam] += len(inliers)
            rotations[cam, w], translations[cam, w] = rot, t
            if cam > 1:
                translations[cam, w] *= _pair_scale(points[:, sl], seen[:, sl], rotations[:, w], translations[:, w], cam)
    inlier_ratio = np.where(totals > 0, inlier_counts / np.maximum(totals, 1), 1.0)
    if window is None:
        return EstimatedCameras(rotations[:, 0], translations[:, 0], inlier_ratio)
    index = np.minimum(np.arange(frames) // span, len(starts) - 1)
    return EstimatedCameras(rotations[:, index], translations[:, index], inlier_ratio)

"""The floor: a plane fitted to the feet in contact, the soles' heights above it, lifting a motion out of it.

Heights are along an up direction (the world's +Y unless given), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from flex2anim.camera import WORLD_UP
from flex2anim.skeleton import ANKLE_JOINTS, FOOT_JOINTS, Skeleton

#: End sites at the tips of the toes (left, right).
TOE_END_NAMES = ("LeftToeEnd", "RightToeEnd")
#: Least still points a floor is fitted to (and standing frames a body's up is averaged over).
MIN_FLOOR_POINTS = 10


@dataclass(frozen=True)
class FloorPlane:
    """A plane ``normal . x = height`` (``normal`` unit, pointing up, out of the floor).

    Attributes:
        normal: ``(3,)`` unit normal in the frame of the fitted points.
        height: signed distance of the plane from the origin along ``normal``, metres.
        inliers: number of points that supported the fit.
        constrained_axes: how many directions of the normal the points fixed: 2 for a real
            plane, 1 when the points lie along a line (the normal is the hint made perpendicular
            to it), 0 when they were all in one spot (the normal is the hint).
    """

    normal: np.ndarray
    height: float
    inliers: int
    constrained_axes: int


def sole_heights(points: np.ndarray, skeleton: Skeleton, up: np.ndarray = WORLD_UP) -> np.ndarray:
    """``(T, 2)`` height along ``up`` of the lowest point of each foot's sole (left, right).

    The sole is the toe base, the toe end and a virtual heel below the ankle (at the toe base's
    rest height, the T-pose's foot-flat level).

    Args:
        points: ``(T, J + E, 3)`` joints then end sites (:meth:`Motion.world_points` order), metres.
        skeleton: the canonical-topology skeleton of ``points``.
        up: ``(3,)`` unit up direction.
    """
    heel_drop = -skeleton.offsets[list(FOOT_JOINTS), 1]
    heights = points @ np.asarray(up, dtype=np.float64)
    toe_ends = [skeleton.num_joints + skeleton.end_site_names.index(name) for name in TOE_END_NAMES]
    heel = heights[:, list(ANKLE_JOINTS)] - heel_drop
    return np.minimum(np.minimum(heel, heights[:, list(FOOT_JOINTS)]), heights[:, toe_ends])


def spine_up(lower: np.ndarray, upper: np.ndarray, standing: np.ndarray | None = None,
             min_frames: int = MIN_FLOOR_POINTS) -> np.ndarray | None:
    """``(3,)`` unit mean direction from ``(T, 3)`` ``lower`` points (the hips) to ``upper`` ones
    (the neck): the up of a body standing roughly upright.

    Averaged over the ``standing`` frames (``(T,)`` bool, e.g. both feet in contact) when there are
    at least ``min_frames`` of them, else over all frames; ``None`` where the directions disagree
    too much to have a mean (its length under 0.3: a body lying, turning over).
    """
    spine = np.asarray(upper, dtype=np.float64) - np.asarray(lower, dtype=np.float64)
    spine = spine / np.maximum(np.linalg.norm(spine, axis=-1, keepdims=True), 1e-9)
    if standing is not None and np.sum(standing) >= min_frames:
        spine = spine[np.asarray(standing, dtype=bool)]
    spine = spine[np.all(np.isfinite(spine), axis=-1)]
    mean = spine.mean(axis=0) if len(spine) else np.zeros(3)
    norm = np.linalg.norm(mean)
    return None if norm < 0.3 else mean / norm


def fit_floor_plane(
    points: np.ndarray,
    up_hint: np.ndarray,
    min_extent: float = 0.15,
    iterations: int = 4,
    max_tilt_degrees: float = 15.0,
) -> FloorPlane | None:
    """Robust plane fit to foot positions on the floor (iteratively re-weighted least squares).

    Outliers beyond ``max(3 * 1.4826 * MAD, 1 cm)`` of the residuals are dropped and the plane
    refitted.  Only the directions in which the points spread by more than ``min_extent``
    (standard deviation, metres) constrain the normal; the others come from ``up_hint``.  A normal
    more than ``max_tilt_degrees`` away from the hint is not believed (the spread then comes from
    noise, e.g. depth jitter along the camera's rays) and the hint is used instead.

    Args:
        points: ``(N, 3)`` positions, metres.
        up_hint: ``(3,)`` rough up direction, orients the normal and fills unconstrained directions.

    Returns:
        the plane, or ``None`` when there are fewer than 3 finite points.
    """
    points = np.asarray(points, dtype=np.float64)
    points = points[np.all(np.isfinite(points), axis=1)]
    hint = np.asarray(up_hint, dtype=np.float64)
    hint = hint / np.linalg.norm(hint)
    if len(points) < 3:
        return None
    inliers = np.ones(len(points), dtype=bool)
    for _ in range(iterations):
        centre = points[inliers].mean(axis=0)
        _, singular, axes = np.linalg.svd(points[inliers] - centre, full_matrices=False)
        spread = singular / np.sqrt(max(inliers.sum(), 1))
        constrained = int(np.sum(spread[:2] > min_extent))
        if constrained == 2:
            normal = axes[2]
        elif constrained == 1:
            normal = hint - axes[0] * (axes[0] @ hint)
        else:
            normal = hint
        normal = normal / np.linalg.norm(normal)
        residual = (points - centre) @ normal
        median = np.median(residual[inliers])
        mad = np.median(np.abs(residual[inliers] - median))
        keep = np.abs(residual - median) <= max(3.0 * 1.4826 * mad, 0.01)
        if keep.sum() < 3 or np.array_equal(keep, inliers):
            break
        inliers = keep
    if normal @ hint < 0:
        normal = -normal
    if normal @ hint < np.cos(np.radians(max_tilt_degrees)):
        normal, constrained = hint, 0
    height = float(np.median(points[inliers] @ normal))
    return FloorPlane(normal=normal, height=height, inliers=int(inliers.sum()), constrained_axes=constrained)


def floor_lift(lowest: np.ndarray, frames: int = 3) -> np.ndarray:
    """``(T,)`` smooth upward root offsets that bring ``(T,)`` lowest-point heights to ``y >= 0``.

    The needed lift ``max(0, -lowest)`` is spread by a running maximum over ``2 * frames + 1``
    frames and then a Gaussian (sigma ``frames / 2``), so it fades in and out instead of jumping.
    """
    need = np.maximum(-np.asarray(lowest, dtype=np.float64), 0.0)
    if frames <= 0 or not np.any(need > 0):
        return need
    return gaussian_filter1d(maximum_filter1d(need, size=2 * frames + 1, mode="nearest"), frames / 2.0, mode="nearest")


#: Still points this far (metres, along the plane's normal) above the lowest ones are not taken for
#: the floor (a foot held still in the air).
_FLOOR_BAND = 0.05
#: Rounds of the floor fit, each on the band along the plane found before.
_FLOOR_ROUNDS = 3


def heights_above_floor(points: np.ndarray, still: np.ndarray, up_hint: np.ndarray,
                        min_points: int = MIN_FLOOR_POINTS) -> np.ndarray | None:
    """Heights of points (e.g. the big toes) above the floor they rest on, metres.

    The floor is the plane (:func:`fit_floor_plane`) through the ``still`` points, refitted
    :data:`_FLOOR_ROUNDS` times to those within :data:`_FLOOR_BAND` of the lowest of them along its
    normal (the 10th percentile: a foot held still in the air is not the floor); where they do not
    spread in two directions (a person standing in one spot), its tilt is the hint's.

    Args:
        points: ``(..., 3)`` positions, metres; NaN where unknown.
        still: ``(...)`` bool, where a point is measured still.
        up_hint: ``(3,)`` rough up direction.

    Returns:
        ``(...)`` heights (negative below the floor; NaN where a point is unknown), or ``None`` when
        fewer than ``min_points`` still points fix a floor.
    """
    points = np.asarray(points, dtype=np.float64)
    still = np.asarray(still, dtype=bool)
    if points.shape[-1:] != (3,) or still.shape != points.shape[:-1]:
        raise ValueError(f"points must be (..., 3) and still (...), got {points.shape}, {still.shape}")
    hint = np.asarray(up_hint, dtype=np.float64)
    hint = hint / np.linalg.norm(hint)
    resting = points[still & np.all(np.isfinite(points), axis=-1)]
    if len(resting) < min_points:
        return None
    plane = fit_floor_plane(resting, hint)
    for _ in range(_FLOOR_ROUNDS):  # refitted to the band along the plane found so far
        along = resting @ plane.normal
        band = resting[along <= np.percentile(along, 10) + _FLOOR_BAND]
        if len(band) < min_points:
            break
        plane = fit_floor_plane(band, hint)
    return points @ plane.normal - plane.height

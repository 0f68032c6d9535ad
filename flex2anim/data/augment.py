"""Motion augmentation: time resampling, symmetric bone-length variation and mirroring.

Rotations are ``(T, J, 4)`` XYZW local quaternions of the canonical skeleton (joint 0 = root
in the world), root positions ``(T, 3)`` metres in the world (Y up, floor at ``y = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flex2anim.skeleton import (
    BONE_NAMES,
    DEFAULT_BONE_LENGTHS,
    JOINT_MIRROR,
    JOINT_NAMES,
    POINT_PARENTS,
    TRAINING_HEIGHT_RANGE,
    bone_lengths_to_offsets,
)

#: Bones varied together (one shared factor per group); left and right always share lengths.
BONE_GROUPS: dict[str, tuple[str, ...]] = {
    "legs": ("hip", "thigh", "shin", "foot", "toe"),
    "torso": ("spine", "chest", "neck"),
    "head": ("head", "head_top"),
    "arms": ("collar_root", "collar", "upper_arm", "forearm", "hand"),
}
_LEG_CHAIN = tuple(JOINT_NAMES.index(n) for n in ("LeftLeg", "LeftFoot", "LeftToeBase"))


@dataclass(frozen=True)
class BoneLengthConfig:
    """Distribution of random skeletons.

    Attributes:
        height_range: uniform range of the T-pose height in metres.
        group_sigma: std of the log factor shared by a bone group (``BONE_GROUPS``).
        bone_sigma: std of each bone's own log factor.
        max_deviation: per-bone factors are clipped to ``1 +- max_deviation``.
    """

    height_range: tuple[float, float] = TRAINING_HEIGHT_RANGE
    group_sigma: float = 0.05
    bone_sigma: float = 0.04
    max_deviation: float = 0.12


def random_bone_lengths(rng: np.random.Generator, config: BoneLengthConfig = BoneLengthConfig()) -> np.ndarray:
    """``(NUM_BONES,)`` symmetric bone lengths in metres: default proportions times correlated
    per-group and per-bone factors, then scaled to a uniform random T-pose height."""
    factors = np.ones(len(BONE_NAMES))
    for bones in BONE_GROUPS.values():
        index = [BONE_NAMES.index(b) for b in bones]
        factors[index] *= np.exp(rng.normal(0.0, config.group_sigma))
    factors *= np.exp(rng.normal(0.0, config.bone_sigma, len(BONE_NAMES)))
    factors = np.clip(factors, 1.0 - config.max_deviation, 1.0 + config.max_deviation)
    lengths = DEFAULT_BONE_LENGTHS * factors
    height = rng.uniform(*config.height_range)
    return lengths * (height / rest_height(lengths))


def rest_height(lengths: np.ndarray) -> float:
    """T-pose height in metres (lowest to highest point) of the canonical skeleton with
    ``(NUM_BONES,)`` lengths; equals ``kinematics.rest_height(Skeleton.from_bone_lengths(lengths))``."""
    offsets = bone_lengths_to_offsets(np.asarray(lengths, dtype=np.float64))
    heights = np.zeros(len(offsets))
    for point in range(1, len(offsets)):
        heights[point] = heights[POINT_PARENTS[point]] + offsets[point, 1]
    return float(heights.max() - heights.min())


def leg_height(lengths: np.ndarray) -> float:
    """Rest height in metres of the hip joints above the toe base (the standing leg length)."""
    offsets = bone_lengths_to_offsets(np.asarray(lengths, dtype=np.float64))
    return float(-offsets[list(_LEG_CHAIN), 1].sum())


def resample_indices(num_frames: int, source_fps: float, target_fps: float, window: int, start: float) -> np.ndarray:
    """``(window,)`` fractional source-frame indices of a window at ``target_fps`` starting at
    source frame ``start``, clamped to ``[0, num_frames - 1]`` (short clips hold their last frame)."""
    if source_fps <= 0 or target_fps <= 0:
        raise ValueError(f"fps must be positive, got {source_fps} and {target_fps}")
    times = start + np.arange(window) * (source_fps / target_fps)
    return np.clip(times, 0.0, num_frames - 1)


def mirror_motion(rotations: np.ndarray, root_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a motion through the world plane ``x = 0`` (the character's left becomes right).

    A reflection ``M = diag(-1, 1, 1)`` maps a rotation ``R`` to ``M R M``, i.e. the XYZW
    quaternion ``(x, y, z, w)`` to ``(x, -y, -z, w)``; joints swap with ``JOINT_MIRROR``.  With
    symmetric bone lengths, FK of the result is ``M`` applied to the FK points with
    ``POINT_MIRROR`` swapped.

    Args:
        rotations: ``(T, J, 4)`` local XYZW quaternions of the canonical skeleton.
        root_positions: ``(T, 3)`` world root positions.

    Returns:
        ``(rotations (T, J, 4), root_positions (T, 3))`` of the mirrored motion.
    """
    mirrored = rotations[:, list(JOINT_MIRROR)] * np.array([1.0, -1.0, -1.0, 1.0], dtype=rotations.dtype)
    return mirrored, root_positions * np.array([-1.0, 1.0, 1.0], dtype=root_positions.dtype)


def yaw_quat(angle: float) -> np.ndarray:
    """``(4,)`` XYZW quaternion of a rotation by ``angle`` radians about the world Y axis."""
    return np.array([0.0, np.sin(angle / 2.0), 0.0, np.cos(angle / 2.0)])

"""A small self-contained synthetic scene: canonical-skeleton motion seen by pinhole cameras.

Used to test the baselines on noise-free data where the answer is known, and by the evaluation
when no mocap is at hand.  A sample is a dict with the keys of the training data's validation
samples (shapes for ``K`` views, ``T`` frames)::

    keypoints_px (K, T, 19, 3)   pixels x, y (origin top-left, y down) and confidence
    inputs (K, T, 60)            flex2anim.normalize.model_inputs of keypoints_px
    view_mask (K,)               True for real views
    points_camera (K, T, 26, 3)  all points, root-relative, camera frame, metres
    root_camera (K, T, 3)        root position in the camera frame, metres
    camera_rotations (K, T, 3, 3) world-from-camera; camera_centres (K, T, 3) metres
    focal_px (K, T); principal_px (K, 2); image_size (K, 2) width, height in pixels
    bone_lengths (15,) metres; contacts (T, 2) bool; local_rotations (T, 21, 3, 3)
    points_world (T, 26, 3) metres, Y up
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.camera import look_at, world_to_camera
from flex2anim.triangulation import project, projection_matrices
from flex2anim.kinematics import skeleton_points
from flex2anim.normalize import model_inputs
from flex2anim.skeleton import (
    DEFAULT_BONE_LENGTHS, FOOT_JOINTS, INPUT_INDICES, NUM_JOINTS, Skeleton,
)

_IMAGE = (1280.0, 720.0)


def synthetic_motion(rng: np.random.Generator, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Smooth random motion: ``(local rotations (T, 21, 3, 3), root positions (T, 3))``, metres."""
    t = np.arange(frames)[:, None, None]
    amplitude = rng.uniform(0.1, 0.5, size=(1, NUM_JOINTS, 3))
    frequency = rng.uniform(0.02, 0.08, size=(1, NUM_JOINTS, 3))
    phase = rng.uniform(0, 2 * np.pi, size=(1, NUM_JOINTS, 3))
    rotvec = amplitude * np.sin(2 * np.pi * frequency * t + phase)
    rotvec[:, 0] *= 0.3
    rotvec[:, 0, 1] += np.linspace(0.0, rng.uniform(-1.0, 1.0), frames)
    local = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(frames, NUM_JOINTS, 3, 3)
    root = np.zeros((frames, 3))
    root[:, 0] = np.linspace(0.0, rng.uniform(-0.5, 0.5), frames)
    root[:, 1] = 0.95
    root[:, 2] = np.linspace(0.0, rng.uniform(-0.5, 0.5), frames)
    return local, root


def synthetic_sample(
    rng: np.random.Generator, views: int, frames: int, moving: bool = False, noise_px: float = 0.0
) -> dict[str, np.ndarray]:
    """One synthetic sample (see the module docstring) with ``views`` cameras 3.5-5 m away.

    Args:
        moving: cameras orbit the subject (up to about 20 degrees over the clip) when true.
        noise_px: standard deviation of Gaussian keypoint noise, pixels.
    """
    skeleton = Skeleton.from_bone_lengths(DEFAULT_BONE_LENGTHS * rng.uniform(0.9, 1.1))
    local, root = synthetic_motion(rng, frames)
    world = skeleton_points(skeleton, local, root)
    azimuth = rng.uniform(0, 2 * np.pi) + np.arange(views) * 2 * np.pi / max(views, 1) + rng.normal(0, 0.2, views)
    sweep = np.linspace(0.0, rng.uniform(-0.35, 0.35), frames) if moving else np.zeros(frames)
    angle = azimuth[:, None] + sweep[None]
    radius = rng.uniform(3.5, 5.0, size=(views, 1))
    height = rng.uniform(0.8, 2.0, size=(views, 1))
    centres = np.stack([radius * np.sin(angle), np.broadcast_to(height, angle.shape), radius * np.cos(angle)], -1)
    target = root.mean(0) + np.array([0.0, -0.1, 0.0])
    rotations = look_at(centres, target)
    focal = np.broadcast_to(rng.uniform(900.0, 1300.0, size=(views, 1)), (views, frames)).copy()
    principal = np.tile(np.array(_IMAGE) / 2.0, (views, 1))
    projections = projection_matrices(rotations, centres, focal, principal[:, None])
    pixels = project(np.broadcast_to(world[:, list(INPUT_INDICES)], (views,) + world[:, list(INPUT_INDICES)].shape), projections)
    pixels = pixels + rng.normal(0.0, noise_px, size=pixels.shape) if noise_px > 0 else pixels
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    camera_points = world_to_camera(np.broadcast_to(world, (views,) + world.shape), rotations, centres)
    toes = world[:, list(FOOT_JOINTS)]
    speed = np.linalg.norm(np.diff(toes, axis=0, prepend=toes[:1]), axis=-1)
    contacts = (toes[..., 1] < np.percentile(toes[..., 1], 40)) & (speed < 0.01)
    size = np.tile(np.array(_IMAGE), (views, 1))
    return {
        "keypoints_px": keypoints,
        "inputs": model_inputs(keypoints, size[:, 0], size[:, 1]),
        "view_mask": np.ones(views, dtype=bool),
        "points_camera": camera_points - camera_points[..., :1, :],
        "root_camera": camera_points[..., 0, :],
        "camera_rotations": rotations,
        "camera_centres": centres,
        "focal_px": focal,
        "principal_px": principal,
        "image_size": size,
        "bone_lengths": skeleton.bone_lengths(),
        "contacts": contacts,
        "local_rotations": local,
        "points_world": world,
    }


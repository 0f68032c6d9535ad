"""A small deterministic clip with moving cameras, shared by the exporter and preview tests."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.camera import cameras_to_root_tracks
from flex2anim.motion import CameraTracks, Motion
from flex2anim.skeleton import NUM_JOINTS, Skeleton


def camera_rigs(frames: int, views: int, moving: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(world-from-camera (K, T, 3, 3), centres (K, T, 3))`` of OpenCV cameras 4 m around the origin, 1.5 m up."""
    rotations, centres = [], []
    for k in range(views):
        yaw = 2.0 * np.pi * k / views + (0.03 * np.arange(frames) if moving else np.zeros(frames))
        world_from_cam = Rotation.from_euler("y", yaw[:, None]) * Rotation.from_rotvec([0.0, 0.0, np.pi])
        rotations.append(world_from_cam.as_matrix())
        centres.append(np.stack([-4.0 * np.sin(yaw), np.full(frames, 1.5), -4.0 * np.cos(yaw)], axis=-1))
    return np.stack(rotations), np.stack(centres)


def synthetic_motion(frames: int = 12, views: int = 2, moving: bool = True, seed: int = 0) -> Motion:
    """A walking-ish clip: smooth random joint rotations, a drifting root and ``views`` cameras."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None]
    rotvec = 0.4 * np.sin(0.3 * t + rng.uniform(0, 6, (1, NUM_JOINTS, 3))) * rng.uniform(0.2, 1.0, (1, NUM_JOINTS, 3))
    rotations = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(frames, NUM_JOINTS, 4)
    steps = np.arange(frames, dtype=np.float64)
    root = np.stack([0.05 * steps, 0.95 + 0.02 * np.sin(steps), 0.03 * steps], axis=-1)
    world_from_cam, centres = camera_rigs(frames, views, moving)
    root_cam, root_positions_cam = cameras_to_root_tracks(
        world_from_cam, centres, Rotation.from_quat(rotations[:, 0]).as_matrix()[None], root[None])
    cameras = CameraTracks(
        names=tuple(f"cam{k}" for k in range(views)),
        root_rotations=Rotation.from_matrix(root_cam.reshape(-1, 3, 3)).as_quat().reshape(views, frames, 4),
        root_positions=root_positions_cam,
    )
    contacts = rng.uniform(0.0, 1.0, (frames, 2))
    return Motion(Skeleton.from_bone_lengths(), rotations, root, 30.0, contacts, cameras)

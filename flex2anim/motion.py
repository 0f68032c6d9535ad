"""`Motion`: the one data type between the model and the exporters.

A motion is a skeleton (rest offsets, metres), per-frame local joint rotations, a world root
track, optional foot contacts and optional per-camera root tracks.  The world frame is Y up,
floor at ``y = 0``; camera frames are OpenCV-like (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from flex2anim.camera import CAMERA_TO_Y_UP, root_tracks_to_cameras
from flex2anim.kinematics import skeleton_points
from flex2anim.rotations import matrix_to_quat, quat_to_matrix
from flex2anim.skeleton import Skeleton


@dataclass(frozen=True)
class CameraTracks:
    """The root as each camera sees it.

    Attributes:
        names: ``K`` view names.
        root_rotations: ``(K, T, 4)`` root rotation in each camera frame, XYZW.
        root_positions: ``(K, T, 3)`` root position in each camera frame, metres
            (x right, y down, z forward).
        focal: ``(K,)`` focal lengths in image units (``f_px / max(width, height)``), or ``None``.
        principal: ``(K, 2)`` principal points, image units from the image centre (x right, y down),
            when the cameras were estimated, else ``None``.
        rig: ``K`` of ``"static"``/``"moving"`` when the cameras were estimated, else ``None``.
        reprojection_px: ``(K,)`` median reprojection error of the result in each view, pixels, or ``None``.
    """

    names: tuple[str, ...]
    root_rotations: np.ndarray
    root_positions: np.ndarray
    focal: np.ndarray | None = None
    rig: tuple[str, ...] | None = None
    reprojection_px: np.ndarray | None = None
    principal: np.ndarray | None = None

    def __post_init__(self) -> None:
        k = len(self.names)
        if self.root_rotations.ndim != 3 or self.root_rotations.shape[0] != k or self.root_rotations.shape[2] != 4:
            raise ValueError(f"root_rotations must be ({k}, T, 4), got {self.root_rotations.shape}")
        if self.root_positions.shape != self.root_rotations.shape[:2] + (3,):
            raise ValueError(f"root_positions must be ({k}, T, 3), got {self.root_positions.shape}")
        for name in ("focal", "reprojection_px"):
            value = getattr(self, name)
            if value is not None and np.shape(value) != (k,):
                raise ValueError(f"{name} must be ({k},), got {np.shape(value)}")
        if self.principal is not None and np.shape(self.principal) != (k, 2):
            raise ValueError(f"principal must be ({k}, 2), got {np.shape(self.principal)}")
        if self.rig is not None and len(self.rig) != k:
            raise ValueError(f"rig must name {k} views, got {len(self.rig)}")


@dataclass(frozen=True)
class Motion:
    """One reconstructed clip.

    Attributes:
        skeleton: the kinematic tree and its rest offsets (metres, T-pose frame).
        rotations: ``(T, J, 4)`` local rotations XYZW; joint 0 (root) is relative to the world.
        root_positions: ``(T, 3)`` root position in the world, metres, Y up.
        fps: frames per second.
        contacts: ``(T, 2)`` left/right foot contact in ``[0, 1]``, or ``None``.
        cameras: the root as seen from each camera, or ``None``.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    root_positions: np.ndarray
    fps: float
    contacts: np.ndarray | None = None
    cameras: CameraTracks | None = None

    def __post_init__(self) -> None:
        num_joints = self.skeleton.num_joints
        if self.rotations.ndim != 3 or self.rotations.shape[1:] != (num_joints, 4):
            raise ValueError(f"rotations must be (T, {num_joints}, 4), got {self.rotations.shape}")
        frames = self.rotations.shape[0]
        if frames < 1:
            raise ValueError("a motion needs at least one frame")
        if self.root_positions.shape != (frames, 3):
            raise ValueError(f"root_positions must be ({frames}, 3), got {self.root_positions.shape}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be positive, got {self.fps}")
        if self.contacts is not None and self.contacts.shape != (frames, 2):
            raise ValueError(f"contacts must be ({frames}, 2), got {self.contacts.shape}")
        if self.cameras is not None and self.cameras.root_rotations.shape[1] != frames:
            raise ValueError("camera tracks must have as many frames as the motion")

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    def local_matrices(self) -> np.ndarray:
        """``(T, J, 3, 3)`` local rotation matrices."""
        return quat_to_matrix(self.rotations)

    def world_points(self) -> np.ndarray:
        """``(T, J + E, 3)`` world positions of all joints then all end sites, metres."""
        return skeleton_points(self.skeleton, self.local_matrices(), self.root_positions)


def camera_poses(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World poses of the cameras implied by the world root and the per-camera roots.

    (:func:`flex2anim.camera.root_tracks_to_cameras`).

    Returns:
        ``(rotations (K, T, 3, 3) world-from-camera, centres (K, T, 3) metres in the world)``.
        The camera frame is x right, y down, z forward.
    """
    if motion.cameras is None:
        raise ValueError("the motion has no per-camera root tracks")
    return root_tracks_to_cameras(quat_to_matrix(motion.rotations[:, 0])[None], motion.root_positions[None],
                                  quat_to_matrix(motion.cameras.root_rotations), motion.cameras.root_positions)


def camera_frame_points(motion: Motion) -> np.ndarray:
    """``(K, T, J + E, 3)`` root-relative skeleton points in each camera frame, metres.

    ``R_cam_from_world @ (p_world - root_world)`` with ``R_cam_from_world = R_root_cam @ R_root_world^T``.
    """
    if motion.cameras is None:
        raise ValueError("the motion has no per-camera root tracks")
    cam_from_world = quat_to_matrix(motion.cameras.root_rotations) @ np.swapaxes(motion.local_matrices()[None, :, 0], -1, -2)
    relative = motion.world_points() - motion.root_positions[:, None]
    return np.einsum("ktij,tpj->ktpi", cam_from_world, relative)


def camera_view_motion(motion: Motion, view: int) -> Motion:
    """The motion as seen from camera ``view``, in that camera's Y-up frame.

    The root track is replaced by the camera's: camera coordinates (x right, y down, z forward)
    rotated by pi about x (:data:`CAMERA_TO_Y_UP`), so +Y is the camera's up, +X its right and the
    camera looks along -Z from the origin.  Joint rotations, skeleton and contacts are unchanged.
    """
    if motion.cameras is None:
        raise ValueError("the motion has no per-camera root tracks")
    if not 0 <= view < len(motion.cameras.names):
        raise ValueError(f"view {view} out of range for {len(motion.cameras.names)} cameras")
    root = CAMERA_TO_Y_UP @ quat_to_matrix(motion.cameras.root_rotations[view])
    rotations = motion.rotations.copy()
    rotations[:, 0] = matrix_to_quat(root)
    positions = motion.cameras.root_positions[view] @ CAMERA_TO_Y_UP.T
    return replace(motion, rotations=rotations, root_positions=positions, cameras=None)

"""A hand-made walking `Motion` with moving cameras, for the client import checks.

The clip is deterministic and smooth: the canonical adult skeleton walks along +Z (its facing
direction) at about 1 m/s, swinging legs and arms, with a slight yaw of the hips; in every frame
the lowest point of the feet touches the floor ``y = 0``.  Two cameras move during the clip
(one orbits, one tracks the character sideways), and `CameraTracks` holds the root as each one
sees it (x right, y down, z forward), consistent with `flex2anim.motion.camera_poses`.
"""

from __future__ import annotations

import numpy as np

from flex2anim.camera import cameras_to_root_tracks, look_at
from flex2anim.kinematics import skeleton_points
from flex2anim.motion import CameraTracks, Motion
from flex2anim.rotations import euler_to_quat, matrix_to_quat, quat_to_matrix
from flex2anim.skeleton import (
    ANKLE_JOINTS,
    JOINT_NAMES,
    NUM_JOINTS,
    POINT_NAMES,
    Skeleton,
)

#: Points that may touch the floor: ankles, toe bases and toe tips.
_FOOT_POINTS = list(ANKLE_JOINTS) + [POINT_NAMES.index(n) for n in
                                     ("LeftToeBase", "RightToeBase", "LeftToeEnd", "RightToeEnd")]


def walking_motion(num_frames: int = 48, fps: float = 30.0, cameras: bool = True) -> Motion:
    """A grounded walk along +Z, ``num_frames`` long at ``fps``, optionally seen by two moving cameras."""
    skeleton = Skeleton.from_bone_lengths()
    t = np.arange(num_frames) / fps
    phase = 2.0 * np.pi * 0.9 * t
    angles = np.zeros((num_frames, NUM_JOINTS, 3))  # intrinsic ZXY Euler angles, radians

    def set_angle(joint: str, axis: str, value: np.ndarray) -> None:
        angles[:, JOINT_NAMES.index(joint), "ZXY".index(axis)] = value

    set_angle("Hips", "Y", 0.15 * np.sin(phase))
    set_angle("Hips", "X", 0.05 + 0.02 * np.sin(2 * phase))
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        swing = sign * np.sin(phase)
        set_angle(f"{side}UpLeg", "X", -0.45 * swing)
        set_angle(f"{side}Leg", "X", 0.35 + 0.3 * np.sin(phase + sign * 0.5 * np.pi))
        set_angle(f"{side}Foot", "X", -0.1 * swing)
        set_angle(f"{side}Arm", "Z", -sign * 1.2)
        set_angle(f"{side}Arm", "X", 0.35 * swing)
        set_angle(f"{side}ForeArm", "Y", sign * (0.3 + 0.15 * np.sin(phase)))
    set_angle("Spine", "Y", -0.1 * np.sin(phase))
    set_angle("Spine1", "X", 0.05)
    set_angle("Neck", "Z", 0.05 * np.sin(2 * phase))
    set_angle("Head", "X", -0.05)
    rotations = euler_to_quat(angles, "ZXY")

    points = skeleton_points(skeleton, quat_to_matrix(rotations))  # root at the origin
    root_positions = np.stack([0.05 * np.sin(phase), -points[:, _FOOT_POINTS, 1].min(axis=1), 1.0 * t], axis=-1)
    tracks = None
    if cameras:
        root_world = quat_to_matrix(rotations[:, 0])
        orbit = 0.3 + 0.6 * t / max(t[-1], 1e-9)
        centres = [
            np.stack([3.5 * np.sin(orbit), np.full_like(t, 1.6), root_positions[:, 2] + 3.5 * np.cos(orbit)], axis=-1),
            np.stack([np.full_like(t, -3.0), np.full_like(t, 1.2), root_positions[:, 2] + 0.5], axis=-1),
        ]
        rotations_cam, positions_cam = [], []
        for centre in centres:
            rotation, position = cameras_to_root_tracks(look_at(centre, root_positions), centre, root_world, root_positions)
            rotations_cam.append(matrix_to_quat(rotation))
            positions_cam.append(position)
        tracks = CameraTracks(("cam0", "cam1"), np.stack(rotations_cam), np.stack(positions_cam))
    return Motion(skeleton, rotations, root_positions, fps, cameras=tracks)

"""The synthetic motions of the tests, deterministic, on the canonical skeleton.

* :func:`synthetic_motion`: smooth random joint swings of a chosen size (0 = the T-pose), a root
  track (default: a drifting walk, optionally spinning about Y) and cameras around it (or given tracks).
* :func:`walking_motion`: a hand-made grounded walk with moving cameras, for the client import checks:
  the skeleton walks along +Z (its facing direction) at about 1 m/s, swinging legs and arms, with a
  slight yaw of the hips; in every frame the lowest point of the feet touches the floor ``y = 0``.  One
  camera orbits, one tracks the character sideways.

Camera tracks hold the root as each camera sees it (x right, y down, z forward), consistent with
`flex2anim.motion.camera_poses`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.camera import cameras_to_root_tracks, look_at
from flex2anim.kinematics import skeleton_points
from flex2anim.motion import CameraTracks, Motion
from flex2anim.rotations import euler_to_quat, matrix_to_quat, quat_to_matrix
from flex2anim.skeleton import ANKLE_JOINTS, JOINT_NAMES, NUM_JOINTS, POINT_NAMES, Skeleton


def camera_rigs(frames: int, views: int, moving: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(world-from-camera (K, T, 3, 3), centres (K, T, 3))`` of OpenCV cameras 4 m around the origin, 1.5 m up."""
    rotations, centres = [], []
    for k in range(views):
        yaw = 2.0 * np.pi * k / views + (0.03 * np.arange(frames) if moving else np.zeros(frames))
        world_from_cam = Rotation.from_euler("y", yaw[:, None]) * Rotation.from_rotvec([0.0, 0.0, np.pi])
        rotations.append(world_from_cam.as_matrix())
        centres.append(np.stack([-4.0 * np.sin(yaw), np.full(frames, 1.5), -4.0 * np.cos(yaw)], axis=-1))
    return np.stack(rotations), np.stack(centres)


def synthetic_motion(
    frames: int = 12,
    views: int = 2,
    moving: bool = True,
    seed: int = 0,
    *,
    amplitude: float | np.ndarray = 0.4,
    frequency: float = 0.3,
    spin_turns: float = 0.0,
    root: np.ndarray | None = None,
    cameras: CameraTracks | None = None,
    fps: float = 30.0,
) -> Motion:
    """A clip of ``frames`` frames at ``fps``.

    Args:
        views, moving: that many cameras of :func:`camera_rigs` (moving ones when ``moving``), unless
            ``cameras`` gives the tracks; ``views=0``: no cameras.
        seed: of the joint swings and the contacts (uniform in ``[0, 1]``).
        amplitude: rotation-vector size of each joint's swing, radians, one or ``(J,)``; ``0`` = T-pose.
        frequency: of the swings, radians per frame.
        spin_turns: turns of the root about the world Y axis over the clip, on top of its swing.
        root: ``(T, 3)`` root track, metres (default: a walk drifting 5 cm and 3 cm per frame at 0.95 m).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None]
    size = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), (NUM_JOINTS,))[None, :, None]
    rotvec = size * np.sin(frequency * t + rng.uniform(0, 6, (1, NUM_JOINTS, 3))) * rng.uniform(0.2, 1.0, (1, NUM_JOINTS, 3))
    rotations = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(frames, NUM_JOINTS, 4)
    if spin_turns:
        yaw = Rotation.from_euler("y", 2.0 * np.pi * spin_turns * np.arange(frames)[:, None] / max(frames - 1, 1))
        rotations[:, 0] = (yaw * Rotation.from_quat(rotations[:, 0])).as_quat()
    if root is None:
        steps = np.arange(frames, dtype=np.float64)
        root = np.stack([0.05 * steps, 0.95 + 0.02 * np.sin(steps), 0.03 * steps], axis=-1)
    if cameras is None and views > 0:
        world_from_cam, centres = camera_rigs(frames, views, moving)
        root_cam, root_positions_cam = cameras_to_root_tracks(
            world_from_cam, centres, Rotation.from_quat(rotations[:, 0]).as_matrix()[None], root[None])
        cameras = CameraTracks(
            names=tuple(f"cam{k}" for k in range(views)),
            root_rotations=Rotation.from_matrix(root_cam.reshape(-1, 3, 3)).as_quat().reshape(views, frames, 4),
            root_positions=root_positions_cam,
        )
    contacts = rng.uniform(0.0, 1.0, (frames, 2))
    return Motion(Skeleton.from_bone_lengths(), rotations, root, fps, contacts, cameras)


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

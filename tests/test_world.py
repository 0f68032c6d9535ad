"""World alignment from a reference camera, reference-view choice and per-camera views."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _synthetic_motion import synthetic_motion

from flex2anim.camera import CAMERA_TO_Y_UP
from flex2anim.errors import InputError
from flex2anim.kinematics import rest_positions, skeleton_points
from flex2anim.motion import CameraTracks, Motion, camera_view_motion
from flex2anim.skeleton import FOOT_JOINTS, NUM_JOINTS, Skeleton
from flex2anim.world import (
    camera_to_world,
    fit_world_alignment,
    reference_view_index,
    remove_horizontal_root_motion,
)

FRAMES = 90


def _circle_walk_in_camera(camera_from_world: np.ndarray, camera_centre: np.ndarray):
    """A T-posed character sliding round a 1.5 m circle on the floor, seen by one camera.

    Returns (skeleton, local rotations (T,J,3,3), camera-frame root rotations, root positions,
    world root rotations, world root positions).
    """
    skeleton = Skeleton.from_bone_lengths()
    toe_height = rest_positions(skeleton)[FOOT_JOINTS[0], 1]
    phase = np.linspace(0, 1.5 * np.pi, FRAMES)
    world_pos = np.column_stack([1.5 * np.cos(phase) + 4.0, np.full(FRAMES, -toe_height), 1.5 * np.sin(phase) - 2.0])
    heading = Rotation.from_euler("y", (0.3 - phase)[:, None])  # facing changes along the path
    world_rot = heading.as_matrix()
    cam_rot = camera_from_world @ world_rot
    cam_pos = (world_pos - camera_centre) @ camera_from_world.T
    local = np.broadcast_to(np.eye(3), (FRAMES, NUM_JOINTS, 3, 3)).copy()
    return skeleton, local, cam_rot, cam_pos, world_rot, world_pos


def _camera() -> tuple[np.ndarray, np.ndarray]:
    """A camera 2 m high looking down 25 degrees with a 4 degree roll (OpenCV axes)."""
    y_up_to_cv = np.diag([1.0, -1.0, -1.0])
    world_from_camera_y_up = Rotation.from_euler("YXZ", [40.0, -25.0, 4.0], degrees=True).as_matrix()
    return y_up_to_cv @ world_from_camera_y_up.T, np.array([0.0, 2.0, 0.0])


def _world_points(skeleton: Skeleton, local: np.ndarray, root_rot: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    rotations = local.copy()
    rotations[:, 0] = root_rot
    return skeleton_points(skeleton, rotations, root_pos)


def test_alignment_puts_floor_at_zero_up_y_origin_and_facing_z() -> None:
    camera_from_world, centre = _camera()
    skeleton, local, cam_rot, cam_pos, _, _ = _circle_walk_in_camera(camera_from_world, centre)
    contacts = np.zeros((FRAMES, 2), dtype=bool)
    contacts[::2, 0] = True
    contacts[1::2, 1] = True
    alignment = fit_world_alignment(skeleton, local, cam_rot, cam_pos, contacts)
    assert alignment.floor is not None and alignment.floor.constrained_axes == 2 and alignment.up_from == "floor"
    root_quat, root_pos = camera_to_world(alignment, cam_rot, cam_pos)
    root_rot = Rotation.from_quat(root_quat).as_matrix()
    points = _world_points(skeleton, local, root_rot, root_pos)
    # Floor at y = 0 within a millimetre, body up = +Y.
    assert np.abs(points[:, list(FOOT_JOINTS), 1]).max() < 1e-3
    np.testing.assert_allclose(root_rot[:, :, 1], np.broadcast_to([0.0, 1.0, 0.0], (FRAMES, 3)), atol=1e-6)
    # Starts at the origin, facing +Z.
    np.testing.assert_allclose(root_pos[0, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(root_rot[0] @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-6)


def test_alignment_without_contacts_uses_the_body_up() -> None:
    camera_from_world, centre = _camera()  # tilted and rolled: its -y is not the world up
    skeleton, local, cam_rot, cam_pos, _, _ = _circle_walk_in_camera(camera_from_world, centre)
    alignment = fit_world_alignment(skeleton, local, cam_rot, cam_pos, np.zeros((FRAMES, 2), dtype=bool))
    assert alignment.floor is None and alignment.up_from == "body"
    root_quat, root_pos = camera_to_world(alignment, cam_rot, cam_pos)
    points = _world_points(skeleton, local, Rotation.from_quat(root_quat).as_matrix(), root_pos)
    assert np.abs(points[:, list(FOOT_JOINTS), 1]).max() < 1e-6


def test_no_floor_uses_the_camera_up() -> None:
    level_camera = np.diag([1.0, -1.0, -1.0])
    skeleton, local, cam_rot, cam_pos, _, _ = _circle_walk_in_camera(level_camera, np.array([0.0, 1.5, 6.0]))
    contacts = np.ones((FRAMES, 2), dtype=bool)
    alignment = fit_world_alignment(skeleton, local, cam_rot, cam_pos, contacts, use_floor=False)
    assert alignment.up_from == "camera"
    np.testing.assert_allclose(alignment.rotation @ [0.0, -1.0, 0.0], [0.0, 1.0, 0.0], atol=1e-9)


def test_reference_view_choice() -> None:
    names = ("front", "side", "back")
    conf = np.stack([np.full((5, 19), 0.5), np.full((5, 19), 0.9), np.full((5, 19), 0.2)])
    assert reference_view_index(names, conf, None) == 1
    assert reference_view_index(names, conf, "back") == 2
    assert reference_view_index(names, conf, "0") == 0
    assert reference_view_index(names, conf, 2) == 2
    for bad in ("top", "3", 5):
        with pytest.raises(InputError):
            reference_view_index(names, conf, bad)


def _motion_with_cameras() -> Motion:
    """T-pose walking diagonally, seen by two cameras with fixed views of its root."""
    cam_rot = np.stack([Rotation.from_euler("x", [[180.0]] * 4, degrees=True).as_quat(),
                        Rotation.from_euler("xy", [[180.0, 90.0]] * 4, degrees=True).as_quat()])
    cam_pos = np.broadcast_to([0.5, -0.1, 3.0], (2, 4, 3)).copy()
    cameras = CameraTracks(names=("a", "b"), root_rotations=cam_rot, root_positions=cam_pos)
    root = np.column_stack([np.arange(4.0), np.full(4, 0.9), np.arange(4.0)])
    return synthetic_motion(4, amplitude=0.0, root=root, cameras=cameras)


def test_camera_view_motion_is_the_camera_frame_turned_y_up() -> None:
    motion = _motion_with_cameras()
    view = camera_view_motion(motion, 0)
    # Camera "a" sees the upright character (rotated by pi about x in OpenCV axes): Y-up again.
    np.testing.assert_allclose(Rotation.from_quat(view.rotations[:, 0]).as_matrix(), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(view.root_positions, np.broadcast_to(CAMERA_TO_Y_UP @ [0.5, -0.1, 3.0], (4, 3)))
    np.testing.assert_array_equal(view.rotations[:, 1:], motion.rotations[:, 1:])
    assert view.cameras is None
    with pytest.raises(ValueError):
        camera_view_motion(motion, 2)


def test_in_place_keeps_height_only() -> None:
    motion = remove_horizontal_root_motion(_motion_with_cameras())
    np.testing.assert_array_equal(motion.root_positions[:, [0, 2]], 0.0)
    np.testing.assert_array_equal(motion.root_positions[:, 1], 0.9)

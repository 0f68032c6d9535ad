"""The camera model: numpy and torch agree, round trips, look-at and root-track conversions."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from flex2anim.camera import (
    camera_to_world, cameras_to_root_tracks, in_front, look_at, project, root_tracks_to_cameras, world_to_camera,
)


def _pose(rng):
    return Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3)


def test_world_camera_round_trip_numpy_and_torch():
    rng = np.random.default_rng(0)
    rot, centre = _pose(rng)
    points = rng.normal(size=(5, 3))
    cam = world_to_camera(points, rot, centre)
    np.testing.assert_allclose(cam, (rot.T @ (points - centre).T).T, atol=1e-12)
    np.testing.assert_allclose(camera_to_world(cam, rot, centre), points, atol=1e-12)
    cam_t = world_to_camera(torch.as_tensor(points), torch.as_tensor(rot), torch.as_tensor(centre))
    np.testing.assert_allclose(cam_t.numpy(), cam, atol=1e-12)


def test_project_image_units_and_in_front():
    points = np.array([[0.2, -0.1, 2.0], [0.0, 0.0, -1.0]])
    uv = project(points, 0.9)
    np.testing.assert_allclose(uv[0], [0.09, -0.045])
    assert in_front(points).tolist() == [True, False]
    per_view = project(np.stack([points, points]), np.array([1.0, 2.0]))
    np.testing.assert_allclose(per_view[1, 0], [0.2, -0.1])


def test_look_at_points_the_optical_axis_at_the_target_without_roll():
    rot = look_at(np.array([3.0, 1.5, 0.0]), np.array([0.0, 1.0, 0.0]))
    cam = world_to_camera(np.array([[0.0, 1.0, 0.0]]), rot, np.array([3.0, 1.5, 0.0]))
    np.testing.assert_allclose(cam[0, :2], 0.0, atol=1e-12)
    assert abs(rot[1, 0]) < 1e-12  # camera x stays horizontal
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)


def test_root_tracks_and_cameras_are_inverse():
    rng = np.random.default_rng(1)
    cam_rot, centre = _pose(rng)
    root_rot, root_pos = _pose(rng)
    in_cam = cameras_to_root_tracks(cam_rot, centre, root_rot, root_pos)
    back_rot, back_centre = root_tracks_to_cameras(root_rot, root_pos, *in_cam)
    np.testing.assert_allclose(back_rot, cam_rot, atol=1e-12)
    np.testing.assert_allclose(back_centre, centre, atol=1e-12)

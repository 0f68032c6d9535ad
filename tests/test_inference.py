"""Inference: chunked prediction, camera-frame roots, and the assembled Motion (stand-in network)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _standin_flex import StandInFlex
from flex2anim.errors import InputError
from flex2anim.inference import (
    RunOptions,
    camera_root_positions,
    pelvis_image_units,
    predict,
    reconstruct_joints,
    reliable_frames,
    resolve_device,
)
from flex2anim.kinematics import rest_height, rest_positions
from flex2anim.motion import camera_poses
from flex2anim.normalize import model_inputs, pixels_to_image_units
from flex2anim.refine import Refinement, scaled
from flex2anim.skeleton import DEFAULT_BONE_LENGTHS, FOOT_JOINTS, INPUT_INDICES, NUM_JOINTS, Skeleton

WIDTH, HEIGHT, FOCAL_PX = 1080.0, 1920.0, 1500.0


def _projected_joints(views: int, frames: int) -> np.ndarray:
    """``(K, T, 19, 3)`` pixels of a T-pose walking past ``views`` cameras 4 m away."""
    points = rest_positions(Skeleton.from_bone_lengths())[list(INPUT_INDICES)]
    points = points - points[0] + [0.0, 0.95, 0.0]
    out = np.zeros((views, frames, len(INPUT_INDICES), 3))
    walk = np.column_stack([np.linspace(-1, 1, frames), np.zeros(frames), np.zeros(frames)])
    for k in range(views):
        yaw = Rotation.from_euler("y", 360.0 * k / views, degrees=True).as_matrix()
        world = points[None] + walk[:, None]
        cam = (world @ yaw.T) * [1, -1, -1] + [0.0, 1.2, 4.0]
        out[k, ..., 0] = FOCAL_PX * cam[..., 0] / cam[..., 2] + WIDTH / 2
        out[k, ..., 1] = FOCAL_PX * cam[..., 1] / cam[..., 2] + HEIGHT / 2
        out[k, ..., 2] = 0.9 - 0.1 * k
    return out


def test_camera_root_positions_invert_the_projection() -> None:
    point = np.array([0.3, -0.2, 3.5])
    focal = FOCAL_PX / max(WIDTH, HEIGHT)
    pixel = FOCAL_PX * point[:2] / point[2] + [WIDTH / 2, HEIGHT / 2]
    uv = pixels_to_image_units(pixel, WIDTH, HEIGHT)
    recovered = camera_root_positions(uv[None, None], np.array([[point[2] / focal]]), focal)
    np.testing.assert_allclose(recovered[0, 0], point, atol=1e-12)


def test_pelvis_fills_frames_without_detections() -> None:
    joints = _projected_joints(1, 5)
    joints[0, 2, :, 2] = 0.0
    joints[0, 2, :, :2] = 0.0
    inputs = model_inputs(joints, WIDTH, HEIGHT)
    pelvis = pelvis_image_units(inputs, joints[..., 2].sum(-1) > 0)
    np.testing.assert_allclose(pelvis[0, 2], (pelvis[0, 1] + pelvis[0, 3]) / 2, atol=1e-6)


def test_frames_with_too_few_detections_are_interpolated() -> None:
    joints = _projected_joints(2, 30)
    hidden = [i for i in range(joints.shape[2]) if i not in (0, 1, 4)]
    joints[1, 10:13, hidden, :] = 0.0  # view 1 sees only the pelvis and the hips for 3 frames
    focal = FOCAL_PX / max(WIDTH, HEIGHT)
    sizes = np.full(2, WIDTH), np.full(2, HEIGHT)
    reliable = reliable_frames(joints[..., 2])
    assert reliable.sum() == 57 and not reliable[1, 10:13].any()
    # The stand-in's depth explodes there (body size ~ 0), as an untrained network's can.
    inputs = np.stack([model_inputs(joints[k], WIDTH, HEIGHT) for k in range(2)])
    raw = predict(StandInFlex(), inputs, np.ones(2, dtype=bool))
    assert raw.root_depth[1, 11] > 3 * raw.root_depth[1, 5]
    assert not reliable_frames(np.ones((1, 30, 19)), np.where(np.arange(30) == 7, 50.0, 4.0)[None])[0, 7]
    result = reconstruct_joints(StandInFlex(), joints, *sizes, ("a", "b"), 30.0, RunOptions(focal=focal, refine=None))
    depth = result.motion.cameras.root_positions[1, :, 2]
    assert np.abs(depth[10:13] - depth[9]).max() < 0.1 * depth[9]


def test_chunked_prediction_equals_a_whole_clip_pass() -> None:
    rng = np.random.default_rng(0)
    inputs = rng.normal(0, 0.3, (2, 130, 60)).astype(np.float32)
    mask = np.array([True, True])
    model = StandInFlex()
    whole = predict(model, inputs, mask, chunk_frames=1000)
    chunked = predict(model, inputs, mask, chunk_frames=40)
    assert [shape[2] for shape in model.calls] == [130, 38, 43, 43, 36]  # 4 cores of <= 40 frames, 5 of context
    for name in ("local_rotations", "root_rotations", "root_depth", "contacts"):
        np.testing.assert_allclose(getattr(chunked, name), getattr(whole, name), atol=1e-6, err_msg=name)
    np.testing.assert_allclose(chunked.bone_lengths, whole.bone_lengths, rtol=0.02)


def test_reconstruction_has_world_frame_cameras_and_contacts() -> None:
    joints = _projected_joints(3, 60)
    focal = FOCAL_PX / max(WIDTH, HEIGHT)
    sizes = np.full(3, WIDTH), np.full(3, HEIGHT)
    result = reconstruct_joints(StandInFlex(), joints, *sizes, ("a", "b", "c"), 60.0, RunOptions(focal=focal, refine=None))
    motion = result.motion
    assert result.reference_view == 0  # the most confident view
    assert motion.num_frames == 60 and motion.fps == 60.0
    assert motion.cameras.names == ("a", "b", "c")
    assert set(np.unique(motion.contacts)) <= {0.0, 1.0}
    # Camera-frame roots: depth recovered from the 2D size, x/y from the pelvis pixel.
    depth = motion.cameras.root_positions[..., 2]
    assert np.all((depth > 1.0) & (depth < 20.0))
    # World: upright, starting at the origin facing +Z, feet on the floor.
    np.testing.assert_allclose(motion.root_positions[0, [0, 2]], 0.0, atol=1e-9)
    up = Rotation.from_quat(motion.rotations[:, 0]).apply([0.0, 1.0, 0.0])
    assert np.all(up[:, 1] > 0.999)
    feet = motion.world_points()[:, list(FOOT_JOINTS), 1]
    assert abs(np.percentile(feet.min(axis=1), 2.0)) < 0.01
    # The reference camera's pose is static in the world (the stand-in sees a static camera).
    rotations, _ = camera_poses(motion)
    np.testing.assert_allclose(rotations[0], np.broadcast_to(rotations[0, 0], rotations[0].shape), atol=1e-6)


def test_body_height_scales_every_length_and_keeps_the_projections() -> None:
    joints = _projected_joints(2, 30)
    sizes = np.full(2, WIDTH), np.full(2, HEIGHT)
    focal = FOCAL_PX / max(WIDTH, HEIGHT)
    own, tall = (reconstruct_joints(StandInFlex(), joints, *sizes, ("a", "b"), 30.0,
                                    RunOptions(focal=focal, refine=None, body_height=height)).motion
                 for height in (None, 1.93))
    assert rest_height(tall.skeleton) == pytest.approx(1.93)
    scale = 1.93 / rest_height(own.skeleton)
    assert abs(scale - 1.0) > 0.05  # the stand-in's body is not 1.93 m tall: the check can fail
    np.testing.assert_allclose(tall.skeleton.offsets, own.skeleton.offsets * scale, atol=1e-9)
    np.testing.assert_allclose(tall.cameras.root_positions, own.cameras.root_positions * scale, atol=1e-9)
    np.testing.assert_allclose(tall.rotations, own.rotations, atol=1e-9)
    # Each view sees the same image: camera-frame points scale about the camera centre.
    before, after = own.cameras.root_positions, tall.cameras.root_positions
    np.testing.assert_allclose(after[..., :2] / after[..., 2:], before[..., :2] / before[..., 2:], atol=1e-9)


def test_scaling_a_refinement_keeps_its_reprojection() -> None:
    rng = np.random.default_rng(0)
    views, frames = 2, 5
    rotations = Rotation.random(views * frames, random_state=1).as_matrix().reshape(views, frames, 3, 3)
    refinement = Refinement(
        local_rotations=np.broadcast_to(np.eye(3), (frames, NUM_JOINTS, 3, 3)).copy(),
        bone_lengths=DEFAULT_BONE_LENGTHS.copy(), root_rotations=rotations,
        root_positions=rng.normal(size=(views, frames, 3)) + [0.0, 0.0, 5.0], camera_rotations=rotations,
        camera_positions=rng.normal(size=(views, frames, 3)), focal=np.ones(views), principal=np.zeros((views, 2)), rig=("static", "moving"),
        reprojection_px=np.ones(views), raw_reprojection_px=np.ones(views), flagged=(), contacts=np.zeros((frames, 2)),
        refined=True, seconds=0.0,
    )
    bigger = scaled(refinement, 1.2)
    np.testing.assert_allclose(bigger.camera_positions, refinement.camera_positions * 1.2)
    before, after = refinement.camera_points(), bigger.camera_points()
    np.testing.assert_allclose(after, before * 1.2, atol=1e-9)
    np.testing.assert_allclose(after[..., :2] / after[..., 2:], before[..., :2] / before[..., 2:], atol=1e-9)


def test_options_and_devices_are_checked() -> None:
    with pytest.raises(InputError, match="body height"):
        RunOptions(body_height=175.0)
    with pytest.raises(InputError):
        RunOptions(focal=-1.0)
    with pytest.raises(InputError):
        RunOptions(root_motion="sideways")
    with pytest.raises(InputError):
        resolve_device("tpu")
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type in ("cpu", "cuda")


def test_files_of_one_input_are_named_compactly_in_messages() -> None:
    from flex2anim.errors import files_label

    assert files_label(["clip.json"]) == "clip.json"
    assert files_label(["v/cam01.mp4", "v/cam02.mp4"]) == "v/{cam01.mp4,cam02.mp4}"
    assert files_label(["a/cam01.mp4", "b/cam02.mp4"]) == "a/cam01.mp4, b/cam02.mp4"
    assert files_label(["v/a,b.mp4", "v/c.mp4"]) == "v/a,b.mp4, v/c.mp4"  # a comma in a name: no brace list

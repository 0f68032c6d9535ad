"""The camera-based baselines on noise-free synthetic scenes, where the answers are known."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from flex2anim.evaluation import metrics
from flex2anim.evaluation.camera_perturbation import perturb_cameras
from flex2anim.epipolar import estimate_cameras
from flex2anim.evaluation.ik_baseline import fit_skeleton
from flex2anim.evaluation.suite import (
    MethodOutput, default_methods, evaluate_setting, made_worse, true_body_height, with_true_height,
)
from flex2anim.refine import Refinement, scaled
from flex2anim.skeleton import DEFAULT_BONE_LENGTHS, NUM_JOINTS
from flex2anim.evaluation.synthetic import synthetic_sample
from flex2anim.triangulation import projection_matrices, triangulate
from flex2anim.model import FlexNet, ModelConfig
from flex2anim.skeleton import INPUT_INDICES


def _projections(sample):
    return projection_matrices(
        sample["camera_rotations"], sample["camera_centres"], sample["focal_px"], sample["principal_px"][:, None]
    )


@pytest.mark.parametrize("moving", [False, True])
def test_triangulation_with_exact_cameras_is_exact(moving):
    sample = synthetic_sample(np.random.default_rng(0), views=4, frames=16, moving=moving)
    keypoints = sample["keypoints_px"]
    points = triangulate(keypoints[..., :2], keypoints[..., 2], _projections(sample))
    truth = sample["points_world"][:, list(INPUT_INDICES)]
    assert np.abs(points - truth).max() < 1e-6


def test_triangulation_ignores_missing_and_zero_weight_views():
    sample = synthetic_sample(np.random.default_rng(1), views=3, frames=4)
    keypoints = sample["keypoints_px"].copy()
    keypoints[0, :, 5, :2] = [1e4, -1e4]  # garbage, but with zero confidence
    keypoints[0, :, 5, 2] = 0.0
    keypoints[1, :, 7, :2] = np.nan  # not detected
    keypoints[:2, :, 9, 2] = 0.0  # seen by one view only
    points = triangulate(keypoints[..., :2], keypoints[..., 2], _projections(sample))
    truth = sample["points_world"][:, list(INPUT_INDICES)]
    assert np.abs(np.delete(points, 9, axis=1) - np.delete(truth, 9, axis=1)).max() < 1e-6
    assert np.isnan(points[:, 9]).all()


def test_perturbation_has_the_asked_statistics():
    rng = np.random.default_rng(2)
    cams = 4000
    rotations = np.tile(np.eye(3), (cams, 1, 1))
    centres = np.tile([0.0, 0.0, -5.0], (cams, 1))
    sigma = 0.03
    out = perturb_cameras(rotations, centres, np.zeros(3), sigma, rng)
    angles = metrics.rotation_angle_deg(out.world_from_camera, rotations)
    assert np.radians(angles) == pytest.approx(np.abs(out.angles), abs=1e-9)
    assert np.std(out.angles) == pytest.approx(sigma, rel=0.05)
    assert np.mean(out.angles) == pytest.approx(0.0, abs=4 * sigma / np.sqrt(cams))
    offsets = out.centres - centres
    assert offsets.std(axis=0) == pytest.approx([sigma * 5.0] * 3, rel=0.06)


def test_perturbation_is_constant_over_the_frames_of_a_moving_camera():
    sample = synthetic_sample(np.random.default_rng(3), views=2, frames=6, moving=True)
    out = perturb_cameras(sample["camera_rotations"], sample["camera_centres"], np.zeros(3), 0.04, np.random.default_rng(4))
    offsets = out.centres - sample["camera_centres"]
    assert np.allclose(offsets, offsets[:, :1])
    turn = out.world_from_camera @ np.swapaxes(sample["camera_rotations"], -1, -2)
    assert np.allclose(turn, turn[:, :1])


def test_essential_matrix_cameras_recover_the_relative_rotation():
    sample = synthetic_sample(np.random.default_rng(5), views=3, frames=24)
    cams = estimate_cameras(sample["keypoints_px"], sample["focal_px"], sample["principal_px"], np.random.default_rng(6))
    truth = np.swapaxes(sample["camera_rotations"][:, 0], -1, -2)
    assert metrics.relative_rotation_error(cams.cam_from_ref, truth) < 0.1
    assert cams.inlier_ratio.min() > 0.99
    # translation direction of camera 1 in camera 0's frame
    r1 = truth[1]
    c0, c1 = sample["camera_centres"][0, 0], sample["camera_centres"][1, 0]
    t = r1 @ (c0 - c1)
    assert np.dot(cams.translations[1], t / np.linalg.norm(t)) > 0.9999


def test_ik_recovers_a_known_pose_within_millimetres():
    sample = synthetic_sample(np.random.default_rng(7), views=1, frames=16)
    truth = sample["points_world"][:, list(INPUT_INDICES)]
    fit = fit_skeleton(truth)
    error = np.linalg.norm(fit.points[:, list(INPUT_INDICES)] - truth, axis=-1)
    assert error.mean() < 1e-3
    assert error.max() < 5e-3
    assert np.abs(fit.bone_lengths - sample["bone_lengths"])[[1, 2, 12, 13]].max() < 2e-3  # thigh, shin, arms


def test_suite_runs_every_method_side_by_side():
    torch.manual_seed(0)
    model = FlexNet(ModelConfig(channels=16, skeleton_channels=8, heads=2, encoder_blocks=1)).eval()
    rng = np.random.default_rng(8)
    samples = [synthetic_sample(rng, views=2, frames=12) for _ in range(2)]
    rows = evaluate_setting(samples, default_methods(model), views=2, noise=False, moving=False, seed=0)
    by_name = {r.method: r.values for r in rows}
    assert set(by_name) == {
        "FLEX", "FLEX, view 0 only", "FLEX + refinement", "DLT, exact cameras", "DLT, cameras ±3 %", "DLT, cameras ±4 %",
        "DLT, estimated cameras", "DLT + IK, exact cameras", "FLEX + refinement, height given",
    }
    assert 0.0 <= by_name["FLEX + refinement"]["focal"] < 100.0  # the focal error (%) is reported
    # The height-given row is the refined outputs rescaled: the same up to scale.
    refined, given = by_name["FLEX + refinement"], by_name["FLEX + refinement, height given"]
    assert given["pa_mpjpe"] == pytest.approx(refined["pa_mpjpe"], rel=1e-6)
    assert given["cam_rot"] == refined["cam_rot"] and given["mpjpe"] != refined["mpjpe"]
    assert by_name["DLT, exact cameras"]["mpjpe"] < 1e-3
    assert by_name["DLT, exact cameras"]["cam_rot"] < 1e-6
    assert by_name["DLT, cameras ±3 %"]["cam_rot"] < by_name["DLT, cameras ±4 %"]["cam_rot"]
    assert 0.0 <= by_name["FLEX"]["contact_f1"] <= 1.0
    mono = [synthetic_sample(rng, views=1, frames=12)]
    single = evaluate_setting(mono, default_methods(model), views=1, noise=False, moving=False, seed=0)
    assert [r.method for r in single] == ["FLEX"]


def test_a_sample_is_made_worse_only_beyond_the_margin():
    assert made_worse([50.0, 50.0, 50.0, 50.0], [50.9, 51.5, 40.0, 80.0]) == 2


def test_the_true_height_scales_the_points_as_body_height_scales_a_refinement():
    rng = np.random.default_rng(3)
    sample = synthetic_sample(rng, views=2, frames=6)
    truth = true_body_height(sample)
    points = rng.normal(size=(2, 6, 19, 3))
    output = MethodOutput(points, None, None, 0.0, body_height=2.0 * truth)
    assert np.allclose(with_true_height(output, sample).points, points / 2.0)
    assert with_true_height(replace(output, body_height=truth), sample).points == pytest.approx(points)
    with pytest.raises(ValueError, match="body height"):
        with_true_height(replace(output, body_height=None), sample)
    # What `run --body-height` does to a refinement (refine.scaled) scales its camera-frame points alike.
    views, frames = 2, 6
    rotations = Rotation.random(views * frames * NUM_JOINTS, random_state=1).as_matrix().reshape(frames, views, NUM_JOINTS, 3, 3)
    refinement = Refinement(
        rotations[:, 0], DEFAULT_BONE_LENGTHS.copy(), rotations[:, :, 0].swapaxes(0, 1), rng.normal(size=(views, frames, 3)),
        rotations[:, :, 1].swapaxes(0, 1), rng.normal(size=(views, frames, 3)), np.ones(views), np.zeros((views, 2)),
        ("static",) * views, np.ones(views), np.ones(views), (), np.zeros((frames, 2)), True, 0.0, ())
    assert np.allclose(scaled(refinement, 1.3).camera_points(), 1.3 * refinement.camera_points())


def test_essential_matrix_cameras_follow_moving_cameras_window_by_window():
    sample = synthetic_sample(np.random.default_rng(9), views=3, frames=32, moving=True)
    cams = estimate_cameras(
        sample["keypoints_px"], sample["focal_px"], sample["principal_px"], np.random.default_rng(10), window=8
    )
    assert cams.cam_from_ref.shape == (3, 32, 3, 3)
    truth = np.swapaxes(sample["camera_rotations"], -1, -2)
    assert metrics.relative_rotation_error(cams.cam_from_ref, truth) < 1.0  # cameras turn ~2 degrees per window


def _pinhole_sample(focal: np.ndarray, principal: np.ndarray) -> tuple[dict, np.ndarray]:
    """Keypoints of random camera-frame points 2-4 m ahead through ``(K, T)`` focal lengths and
    ``(K, 2)`` principal points (pixels), one joint missing; and the points."""
    rng = np.random.default_rng(0)
    points = np.concatenate([rng.uniform(-0.5, 0.5, focal.shape + (19, 2)), rng.uniform(2.0, 4.0, focal.shape + (19, 1))], -1)
    pixels = focal[..., None, None] * points[..., :2] / points[..., 2:] + principal[:, None, None]
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    keypoints[:, :, 3] = 0.0  # missing
    size = np.tile([1920.0, 1080.0], (len(focal), 1))
    return {"keypoints_px": keypoints, "focal_px": focal, "principal_px": principal, "image_size": size,
            "inputs": np.zeros(1)}, points


def test_sample_variants_change_the_cameras_exactly_through_the_2d():
    from flex2anim.evaluation.mocap_eval import with_centred_principal_points, without_zoom

    focal = np.array([np.linspace(1000.0, 1500.0, 5), np.full(5, 800.0)])  # view 0 zooms
    principal = np.array([[980.0, 520.0], [950.0, 560.0]])
    sample, points = _pinhole_sample(focal, principal)
    unzoomed = without_zoom(sample)
    expected = focal[:, :1, None, None] * points[..., :2] / points[..., 2:] + principal[:, None, None]
    seen = unzoomed["keypoints_px"][..., 2] > 0
    assert np.allclose(unzoomed["keypoints_px"][..., :2][seen], expected[seen])
    assert np.all(unzoomed["focal_px"] == focal[:, :1]) and "inputs" not in unzoomed
    centred = with_centred_principal_points(sample)
    expected = focal[..., None, None] * points[..., :2] / points[..., 2:] + np.array([960.0, 540.0])
    assert np.allclose(centred["keypoints_px"][..., :2][seen], expected[seen])
    assert np.all(centred["keypoints_px"][:, :, 3, :2] == 0.0) and "inputs" not in centred

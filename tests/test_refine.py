"""The multi-view refinement on synthetic clips with known answers (exact 2D, known cameras)."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from flex2anim.bundle import BundleProblem
from flex2anim.camera import look_at, project, world_to_camera
from flex2anim.evaluation.synthetic import synthetic_sample
from flex2anim.inference import RunOptions, image_unit_keypoints, reconstruct_joints
from flex2anim.contact_evidence import FLOOR_HEIGHT_NOISE, contacts_given_measurements
from flex2anim.refine import NetworkAnswer, RefineOptions, body_points, refine
from flex2anim.refine.body_fit import _hat_basis, _smoothed_output
from flex2anim.refine.calibration import _agreed_points, _point_tie, _up_hint
from flex2anim.refine.checks import _facing_doubt, _pair_doubt, _pose_change_mm
from flex2anim.refine.rig import _same_cameras
from flex2anim.rotations import rotvec_to_matrix
from flex2anim.cleanup import foot_speeds
from flex2anim.floor import heights_above_floor
from flex2anim.kinematics import rest_height
from flex2anim.skeleton import BONE_NAMES, INPUT_INDICES, INPUT_JOINT_NAMES, POINT_NAMES, TYPICAL_BODY_HEIGHT, Skeleton

from _standin_flex import StandInFlex

FRAMES = 24
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pose2sim_balancing.json"


def _truth(seed: int, views: int = 3, orbit: dict[int, float] | None = None) -> tuple[dict, NetworkAnswer, np.ndarray]:
    """A synthetic sample, its exact network answer and focal lengths; the views in ``orbit`` circle
    the subject by that many degrees over the clip (the others stand still)."""
    sample = synthetic_sample(np.random.default_rng(seed), views, FRAMES)
    if orbit:
        sample = _orbiting(sample, orbit)
    return sample, *_exact_answer(sample, np.zeros((FRAMES, 2)))


def _exact_answer(sample: dict, contacts: np.ndarray) -> tuple[NetworkAnswer, np.ndarray]:
    """The sample's exact network answer (with these ``(T, 2)`` contacts) and its focal lengths."""
    views = len(sample["keypoints_px"])
    answer = NetworkAnswer(
        local_rotations=sample["local_rotations"], bone_lengths=sample["bone_lengths"],
        root_rotations=np.swapaxes(sample["camera_rotations"], -1, -2) @ sample["local_rotations"][None, :, 0],
        root_positions=sample["root_camera"], contacts=contacts, reliable=np.ones((views, FRAMES), dtype=bool),
    )
    return answer, sample["focal_px"][:, 0] / sample["image_size"].astype(np.float64).max(-1)


def _refined_from_perturbed(sample: dict, truth: NetworkAnswer, focal: np.ndarray, options: RefineOptions):
    """The refinement of ``truth`` turned by 6 degrees (:func:`_perturbed`, seed 1) against the sample's exact 2D."""
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    return refine(_perturbed(truth, np.random.default_rng(1), degrees=6.0), keypoints, size.max(-1), 30.0, focal, 0,
                  options)


def _orbiting(sample: dict, orbit: dict[int, float]) -> dict:
    """The sample re-filmed with each view ``k`` of ``orbit`` turned about the vertical through the
    subject's mean root by ``orbit[k]`` degrees over the clip, steadily (exact 2D)."""
    sample = dict(sample)
    world = sample["points_world"]
    rotations, centres = sample["camera_rotations"].copy(), sample["camera_centres"].copy()
    middle = world[:, 0].mean(0)
    for k, degrees in orbit.items():
        turn = Rotation.from_rotvec(np.outer(np.linspace(0.0, np.radians(degrees), FRAMES), [0.0, 1.0, 0.0])).as_matrix()
        rotations[k] = turn @ rotations[k]
        centres[k] = np.einsum("tij,tj->ti", turn, centres[k] - middle) + middle
    camera = np.einsum("ktji,ktnj->ktni", rotations, world[None] - centres[:, :, None])  # R^T (X - C)
    pixels = sample["focal_px"][..., None, None] * camera[..., :2] / camera[..., 2:] + sample["principal_px"][:, None, None]
    sample["keypoints_px"] = np.concatenate([pixels[:, :, list(INPUT_INDICES)], np.ones(pixels.shape[:2] + (len(INPUT_INDICES), 1))], -1)
    sample.update(camera_rotations=rotations, camera_centres=centres, root_camera=camera[:, :, 0],
                  points_camera=camera - camera[:, :, :1])
    return sample


def _perturbed(answer: NetworkAnswer, rng: np.random.Generator, degrees: float) -> NetworkAnswer:
    """The answer with every rotation off by ``degrees`` (random axes), root positions off by 5 cm and
    bone lengths off by 5 % (their geometric mean kept: the scale is the network's)."""
    def turn(matrices: np.ndarray) -> np.ndarray:
        noise = Rotation.from_rotvec(rng.normal(size=matrices.shape[:-2] + (3,)) * np.radians(degrees) / np.sqrt(3))
        return matrices @ noise.as_matrix().reshape(matrices.shape)

    bones = np.log(answer.bone_lengths) + rng.normal(0, 0.05, answer.bone_lengths.shape)
    bones = np.exp(bones - bones.mean() + np.log(answer.bone_lengths).mean())
    return NetworkAnswer(turn(answer.local_rotations), bones, turn(answer.root_rotations),
                         answer.root_positions + rng.normal(0, 0.05, answer.root_positions.shape), answer.contacts,
                         answer.reliable)


def _camera_points(result) -> np.ndarray:
    body = body_points(torch.as_tensor(result.local_rotations, dtype=torch.float64),
                       torch.as_tensor(result.bone_lengths, dtype=torch.float64)).numpy()[:, list(INPUT_INDICES)]
    return np.einsum("ktij,tpj->ktpi", result.root_rotations, body) + result.root_positions[:, :, None]


def _scaled_error(points: np.ndarray, truth: np.ndarray) -> float:
    """Mean joint error (m) of camera-frame points after one scale for the whole clip (the absolute
    scale is not observable without calibration: the refinement keeps the network's)."""
    scale = float((points * truth).sum() / (points * points).sum())
    return float(np.linalg.norm(scale * points - truth, axis=-1).mean())


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))))


def test_rotvec_to_matrix_matches_scipy_and_is_smooth_at_zero() -> None:
    vectors = np.array([[0.0, 0.0, 0.0], [1e-6, -2e-6, 0.0], [0.3, -1.2, 0.4], [3.0, 0.1, 0.0]])
    out = rotvec_to_matrix(torch.as_tensor(vectors)).numpy()
    np.testing.assert_allclose(out, Rotation.from_rotvec(vectors).as_matrix(), atol=1e-9)
    zero = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    rotvec_to_matrix(zero)[0, 1].backward()
    assert torch.isfinite(zero.grad).all()


def test_refinement_from_a_perturbed_truth_converges_back() -> None:
    sample, truth, focal = _truth(0)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    start = _perturbed(truth, np.random.default_rng(1), degrees=6.0)
    options = RefineOptions(rig="static", focal_fixed=True, noise_px=0.002)
    result = refine(start, keypoints, size.max(-1), 30.0, focal, 0, options)
    assert result.refined and result.rig == ("static",) * 3
    true_points = np.asarray(sample["points_camera"])[:, :, list(INPUT_INDICES)] + sample["root_camera"][:, :, None]
    start_error = _scaled_error(_camera_points(start), true_points)
    error = _scaled_error(_camera_points(result), true_points)
    assert error < 0.01 < start_error  # back within a centimetre (from ~10 cm)
    assert np.all(result.reprojection_px < 2.0)
    world_from_cam = sample["camera_rotations"][:, 0]
    for k in (1, 2):  # relative camera rotations within a fraction of a degree
        true_relative = world_from_cam[0].T @ world_from_cam[k]
        relative = result.camera_rotations[0, 0].T @ result.camera_rotations[k, 0]
        assert _angle(true_relative, relative) < 0.75


def test_off_centre_principal_points_are_estimated_and_bring_the_cameras_closer() -> None:
    """Exact 2D of four static views whose images are off their axes by 0.4-1.5 % of the long side:
    with the principal points estimated every relative camera rotation is nearer the truth than with
    them held at the centre, and the offsets found point the true way (the views tell an offset from
    a turn only by perspective, so they are found in part)."""
    sample, truth, focal = _truth(0, views=4)
    size = sample["image_size"].astype(np.float64)
    offsets = np.array([[0.012, -0.008], [-0.010, 0.006], [0.004, 0.015], [-0.007, -0.012]])
    pixels = sample["keypoints_px"].copy()
    pixels[..., :2] += (offsets * size.max(-1, keepdims=True))[:, None, None]
    keypoints = image_unit_keypoints(pixels, size[:, 0], size[:, 1])
    start = _perturbed(truth, np.random.default_rng(1), degrees=6.0)
    world_from_cam = sample["camera_rotations"][:, 0]
    errors = {}
    for sigma in (0.0, 0.01):
        result = refine(start, keypoints, size.max(-1), 30.0, focal, 0,
                        RefineOptions(rig="static", focal_fixed=True, principal_sigma=sigma))
        assert result.refined
        errors[sigma] = np.array([_angle(world_from_cam[0].T @ world_from_cam[k],
                                         result.camera_rotations[0, 0].T @ result.camera_rotations[k, 0]) for k in (1, 2, 3)])
    assert np.all(errors[0.01] < errors[0.0])
    assert np.all(np.sign(result.principal) == np.sign(offsets))
    held = refine(start, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(rig="static", principal_sigma=0.0))
    assert np.all(held.principal == 0.0)


def test_the_output_smoother_takes_the_jitter_out_of_the_fitted_joints() -> None:
    """A slow arm swing with every joint and the root jittered by ~2 degrees per frame: the output
    smoother brings the limbs' joints nearer the smooth motion, with under a third of the accelerations,
    the root turns with under half its angular accelerations, the head top is smoothed too, a planted
    foot stays nearer where it was fitted (its knee is still smoothed), smooth fitted joints over
    jittering rotations come out where they were, head top and toes included; off, it changes nothing."""
    from flex2anim.skeleton import DEFAULT_BONE_LENGTHS, JOINT_NAMES

    frames = 60
    rng = np.random.default_rng(0)
    swing = 0.5 * np.sin(2 * np.pi * np.arange(frames) / frames)
    smooth = np.broadcast_to(np.eye(3), (frames, len(JOINT_NAMES), 3, 3)).copy()
    smooth[:, JOINT_NAMES.index("LeftArm")] = Rotation.from_rotvec(swing[:, None] * [0.0, 0.0, 1.0]).as_matrix()
    jittered = smooth @ Rotation.from_rotvec(rng.normal(0, 0.035, (frames * len(JOINT_NAMES), 3))).as_matrix().reshape(smooth.shape)
    bones = torch.as_tensor(DEFAULT_BONE_LENGTHS, dtype=torch.float64)
    root_rot = torch.as_tensor(Rotation.from_rotvec(rng.normal(0, 0.035, (frames, 3))).as_matrix())
    root_pos = torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64).expand(frames, 3)

    def inputs(local: torch.Tensor, rot: torch.Tensor = root_rot, pos: torch.Tensor = root_pos) -> np.ndarray:
        return (body_points(local, bones)[:, list(INPUT_INDICES)] @ rot.transpose(-1, -2) + pos[:, None]).numpy()

    def root_accel(rot: torch.Tensor) -> float:
        turns = Rotation.from_matrix(rot[1:].numpy()) * Rotation.from_matrix(rot[:-1].numpy()).inv()
        return float(np.linalg.norm(np.diff(turns.as_rotvec(), axis=0), axis=-1).mean())

    local = torch.as_tensor(jittered)
    state = {"local": local, "bones": bones, "root_rot": root_rot, "root_pos": root_pos, "inputs": torch.as_tensor(inputs(local))}
    problem = SimpleNamespace(point_tie=torch.eye(3, dtype=torch.float64).expand(frames, len(INPUT_INDICES), 3, 3) / 0.01**2, fps=30.0,
                              moving=torch.zeros(1, dtype=torch.bool), contacts=torch.zeros(frames, 2, dtype=torch.float64))
    smoothed = _smoothed_output(state, problem, RefineOptions())
    out = inputs(*smoothed)
    truth, before = inputs(torch.as_tensor(smooth), torch.eye(3, dtype=torch.float64).expand(frames, 3, 3)), inputs(local)
    limbs = [INPUT_JOINT_NAMES.index(f"{side}_{joint}") for side in ("left", "right") for joint in ("elbow", "wrist", "knee", "ankle")]
    error = lambda points: float(np.linalg.norm(points[:, limbs] - truth[:, limbs], axis=-1).mean())  # noqa: E731
    accel = lambda points: float(np.linalg.norm(np.diff(points[:, limbs], n=2, axis=0), axis=-1).mean())  # noqa: E731
    assert error(out) < 0.6 * error(before)
    assert accel(out) < 0.3 * accel(before)
    top = INPUT_JOINT_NAMES.index("head_top")
    top_accel = lambda points: float(np.linalg.norm(np.diff(points[:, top], n=2, axis=0), axis=-1).mean())  # noqa: E731
    assert top_accel(out) < 0.13 * top_accel(before)  # 0.10 (0.15 with the head unswung)
    assert root_accel(smoothed[1]) < 0.5 * root_accel(root_rot)
    assert float((smoothed[2] - root_pos).norm(dim=-1).max()) < 0.01  # the root stays put
    assert all(a is b for a, b in zip(_smoothed_output(state, problem, RefineOptions(output_acceleration_sigma=0.0)),
                                      (local, root_rot, root_pos)))
    # A planted foot (the left, in contact throughout) keeps the body fit's placement.
    planted = SimpleNamespace(**{**vars(problem), "contacts": torch.tensor([[1.0, 0.0]], dtype=torch.float64).expand(frames, 2)})
    feet = [INPUT_JOINT_NAMES.index(n) for n in ("left_ankle", "left_big_toe")]
    moved = lambda points: float(np.linalg.norm(points[:, feet] - before[:, feet], axis=-1).mean())  # noqa: E731
    held = inputs(*_smoothed_output(state, planted, RefineOptions()))
    assert moved(held) < 0.8 * moved(out)  # the knee is smoothed
    # Where the fitted joints are smooth but the rotations under them are not, the output follows the
    # joints: the head and the feet swung at their ends too (within 2 mm; 29 mm with the feet unswung).
    steady = {**state, "inputs": torch.as_tensor(truth)}
    ends = [INPUT_JOINT_NAMES.index(n) for n in ("left_big_toe", "right_big_toe", "head_top")]
    assert np.linalg.norm(inputs(*_smoothed_output(steady, problem, RefineOptions()))[:, ends] - truth[:, ends], axis=-1).max() < 0.005


def test_a_static_rig_comes_out_static() -> None:
    sample, truth, focal = _truth(2)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    result = refine(_perturbed(truth, np.random.default_rng(3), 4.0), keypoints, size.max(-1), 30.0, focal, 0,
                    RefineOptions(focal_fixed=True))
    assert result.rig == ("static",) * 3  # auto decided static
    spread = np.linalg.norm(result.camera_positions - result.camera_positions.mean(axis=1, keepdims=True), axis=-1)
    assert spread.max() < 0.01


@pytest.mark.parametrize("failure", ["solve", "non-finite"])
def test_a_numerical_failure_gives_the_network_answer_with_a_note(monkeypatch, failure: str) -> None:
    """A solve that breaks down (a degenerate rig) or cameras with NaNs in them (which the checks on
    the body's fit do not see): the network's own answer comes back, not refined, finite, with a note
    saying so."""
    import flex2anim.refine as refine_module

    sample, truth, focal = _truth(0)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    solve = refine_module._solve_window

    def broken(*args, **kwargs):
        if failure == "solve":
            raise torch.linalg.LinAlgError("linalg.svd: the input matrix contained non-finite values")
        result = solve(*args, **kwargs)
        return {**result, "cam_pos": result["cam_pos"] * np.nan}

    start = _perturbed(truth, np.random.default_rng(1), degrees=6.0)
    assert refine(start, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(rig="static")).refined
    monkeypatch.setattr(refine_module, "_solve_window", broken)
    result = refine(start, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(rig="static"))
    assert not result.refined and result.notes[-1].startswith("refinement failed: ")
    assert ("a solve failed" if failure == "solve" else "non-finite") in result.notes[-1]
    np.testing.assert_array_equal(result.local_rotations, start.local_rotations)
    assert result.rig == ("static",) * 3 and np.isfinite(result.reprojection_px).all()
    assert np.isfinite(result.camera_rotations).all() and np.isfinite(result.camera_positions).all()


def test_a_view_the_network_reads_back_to_front_is_calibrated_from_the_2d_alone(monkeypatch) -> None:
    """The network's start explains every view within the noise: the 2D's start is not computed. With
    one view's reading turned 180 degrees the network's start cannot explain it, and the start from the
    essential matrices is computed and kept."""
    import flex2anim.refine as refine_module

    sample, truth, focal = _truth(4)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    options = RefineOptions(rig="static", focal_fixed=True)
    calls: list[int] = []
    epipolar = refine_module._epipolar_cameras
    monkeypatch.setattr(refine_module, "_epipolar_cameras", lambda *a, **k: calls.append(1) or epipolar(*a, **k))
    start = _perturbed(truth, np.random.default_rng(5), 4.0)
    kept = refine(start, keypoints, size.max(-1), 30.0, focal, 0, options)
    assert kept.refined and not calls and not any("2D alone" in note for note in kept.notes)
    misread = replace(start, root_rotations=start.root_rotations.copy())
    misread.root_rotations[2] = Rotation.from_rotvec([0.0, np.pi, 0.0]).as_matrix() @ misread.root_rotations[2]
    result = refine(misread, keypoints, size.max(-1), 30.0, focal, 0, options)
    assert calls and any("the start from the 2D alone" in note for note in result.notes)
    assert result.refined and np.all(result.reprojection_px < 2.0)
    world_from_cam = sample["camera_rotations"][:, 0]
    relative = result.camera_rotations[0, 0].T @ result.camera_rotations[2, 0]
    assert _angle(world_from_cam[0].T @ world_from_cam[2], relative) < 0.5


def test_a_view_of_the_wrong_person_is_flagged() -> None:
    sample, truth, focal = _truth(4, views=4)
    other = synthetic_sample(np.random.default_rng(99), 4, FRAMES)
    keypoints_px = sample["keypoints_px"].copy()
    keypoints_px[2] = other["keypoints_px"][2]  # view 2 films somebody else
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(keypoints_px, size[:, 0], size[:, 1])
    result = refine(_perturbed(truth, np.random.default_rng(5), 4.0), keypoints, size.max(-1), 30.0, focal, 0,
                    RefineOptions(rig="static", focal_fixed=True))
    assert 2 in result.flagged
    assert any("view 2 fits much worse" in note for note in result.notes)


def test_a_fit_facing_away_from_the_networks_reading_is_rejected() -> None:
    """The 2D of a body seen from one side fits its mirror image about as well; the network's per-view
    root rotations say which it is, so a fit turned far from them falls back to the network's answer."""
    sample, truth, focal = _truth(7)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    turned = Rotation.from_rotvec([0.0, np.radians(60.0), 0.0]).as_matrix()
    network = NetworkAnswer(truth.local_rotations, truth.bone_lengths, turned @ truth.root_rotations, truth.root_positions,
                            truth.contacts, truth.reliable)
    options = RefineOptions(rig="static", focal_fixed=True)
    rejected = refine(network, keypoints, size.max(-1), 30.0, focal, 0, options)
    assert not rejected.refined
    assert any("degrees away from the network's reading" in note for note in rejected.notes)
    np.testing.assert_array_equal(rejected.root_rotations, network.root_rotations)
    # The network's proportions, at the typical height (RefineOptions.body_height).
    np.testing.assert_allclose(rejected.bone_lengths / network.bone_lengths, rejected.bone_lengths[0] / network.bone_lengths[0])
    assert rest_height(Skeleton.from_bone_lengths(rejected.bone_lengths)) == pytest.approx(TYPICAL_BODY_HEIGHT)
    np.testing.assert_array_equal(refine(network, keypoints, size.max(-1), 30.0, focal, 0,
                                         replace(options, body_height=None)).bone_lengths, network.bone_lengths)
    np.testing.assert_array_equal(rejected.focal, focal)  # the focal lengths the network's answer assumed
    kept = refine(network, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(
        rig="static", focal_fixed=True, max_root_deviation_deg=180.0))
    assert kept.refined


def test_one_view_the_network_misread_does_not_reject_a_fit_the_views_agree_on() -> None:
    """The network a few degrees off everywhere and turned 60 degrees more in view 1: the fit follows
    the views, and is kept."""
    sample, truth, focal = _truth(7)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    network = _perturbed(truth, np.random.default_rng(3), 4.0)
    roots = network.root_rotations.copy()
    roots[1] = Rotation.from_rotvec([0.0, np.radians(60.0), 0.0]).as_matrix() @ roots[1]
    network = replace(network, root_rotations=roots)
    result = refine(network, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(rig="static", focal_fixed=True))
    assert result.refined, result.notes
    # Degrees: the network is 64 off in view 1; the fit ends within 2.2 in every frame (about 1 in most:
    # the 4-degree errors of the network's other rotations are a prior the exact 2D mostly overrules).
    errors = [_angle(a, b) for a, b in zip(result.root_rotations[1], truth.root_rotations[1])]
    assert max(errors) < 2.5 and np.median(errors) < 1.2


def test_one_view_may_be_turned_past_the_limit_only_through_a_focal_length_near_its_start() -> None:
    options, start = RefineOptions(), np.ones(4)
    refined, raw = np.full(4, 8.0), np.full(4, 30.0)  # pixels: the fit explains every view far better
    turned = np.array([12.0, 50.0, 9.0, 15.0])
    assert _facing_doubt(turned, np.array([0.8, 1.3, 1.1, 0.9]), start, refined, raw, options) is None
    far = _facing_doubt(turned, np.array([0.8, 2.1, 1.1, 0.9]), start, refined, raw, options)
    assert far is not None and "view 1 50 degrees" in far
    assert _facing_doubt(np.array([12.0, 30.0, 9.0, 15.0]), np.array([0.8, 2.1, 1.1, 0.9]), start, refined, raw,
                         options) is None
    mirrored = _facing_doubt(np.array([70.0, 50.0, 60.0, 15.0]), np.ones(4), start, refined, raw, options)
    assert mirrored is not None and "faces the cameras 55 degrees" in mirrored
    assert _facing_doubt(np.array([np.nan, 50.0, 9.0, 15.0]), np.array([9.0, 1.0, 1.0, 1.0]), start, refined, raw,
                         options) is None


def test_two_views_are_held_closer_to_the_networks_facing() -> None:
    """A body turned 33 degrees (median over the views) from the network's reading passes with four
    views (limit 40) and is refused with two (limit 30: two views' 2D fits a wrong pair of cameras more easily)."""
    options = RefineOptions()
    four = _facing_doubt(np.array([36.0, 30.0, 36.0, 30.0]), np.ones(4), np.ones(4), np.full(4, 8.0), np.full(4, 30.0), options)
    assert four is None
    two = _facing_doubt(np.array([36.0, 30.0]), np.ones(2), np.ones(2), np.full(2, 8.0), np.full(2, 30.0), options)
    assert two is not None and "faces the cameras 33 degrees" in two
    assert _facing_doubt(np.array([24.0, 18.0]), np.ones(2), np.ones(2), np.full(2, 8.0), np.full(2, 30.0), options) is None


def test_a_moving_camera_turned_from_the_networks_reading_of_the_pair_is_a_wrong_solution() -> None:
    """Refined cameras whose relative rotation is 50 degrees from the network's reading of a pair with a
    moving view are refused; 30 degrees, a pair of static views, a flagged view, or a view read back to
    front (160 degrees, judged by the facing test) pass."""
    rng = np.random.default_rng(3)
    roots = rotvec_to_matrix(torch.as_tensor(rng.normal(0, 0.8, (3, FRAMES, 3)))).numpy()
    answer = NetworkAnswer(np.tile(np.eye(3), (FRAMES, 22, 1, 1)), np.full(15, 0.3), roots, np.zeros((3, FRAMES, 3)),
                           np.zeros((FRAMES, 2)), np.ones((3, FRAMES), dtype=bool))

    def turned(view: int, degrees: float) -> np.ndarray:
        out = roots.copy()
        out[view] = rotvec_to_matrix(torch.tensor([0.0, np.radians(degrees), 0.0], dtype=torch.float64)).numpy() @ roots[view]
        return out

    options, moving = RefineOptions(), np.array([False, True, False])
    doubt = _pair_doubt(turned(1, 50.0), answer, moving, [], options)
    assert doubt is not None and "turned 50 degrees" in doubt
    assert _pair_doubt(turned(1, 30.0), answer, moving, [], options) is None
    assert _pair_doubt(turned(1, 50.0), answer, np.zeros(3, dtype=bool), [], options) is None
    assert _pair_doubt(turned(1, 50.0), answer, moving, [1], options) is None
    assert _pair_doubt(turned(1, 160.0), answer, moving, [], options) is None


def test_one_view_turned_far_from_a_reading_that_fits_it_as_well_is_a_wrong_solution() -> None:
    """A view turned 107 degrees from the network's reading: kept where the refined camera explains its
    2D clearly better (the network read it back to front), refused where the reading fits it about as well."""
    options, start, turned = RefineOptions(), np.ones(4), np.array([13.0, 6.0, 107.0, 26.0])
    assert _facing_doubt(turned, np.ones(4), start, np.array([14.0, 15.0, 9.0, 35.0]), np.array([29.0, 56.0, 40.0, 80.0]),
                         options) is None
    doubt = _facing_doubt(turned, np.ones(4), start, np.array([14.0, 15.0, 15.0, 35.0]), np.array([29.0, 56.0, 16.0, 80.0]),
                          options)
    assert doubt is not None and "view 2 107 degrees" in doubt and "16 px against 15" in doubt
    assert _facing_doubt(np.array([13.0, 6.0, 80.0, 26.0]), np.ones(4), start, np.array([14.0, 15.0, 15.0, 35.0]),
                         np.array([29.0, 56.0, 16.0, 80.0]), options) is None


def test_two_calibrations_one_rigid_motion_apart_are_the_same_cameras() -> None:
    """The world frame is a gauge: a rig moved and turned as a whole is the same calibration (its second
    probe is skipped); one view turned 2 degrees, moved 30 cm or zoomed 5 % is another."""
    rot = Rotation.random(4, random_state=1).as_matrix()
    angles = np.radians([0.0, 80.0, 170.0, 260.0])
    pos = 3.0 * np.stack([np.sin(angles), np.zeros(4), -np.cos(angles)], -1)  # a ring 6 m across
    focal = np.array([0.9, 1.0, 1.1, 0.8])
    turn = Rotation.from_rotvec([0.05, 0.12, -0.03]).as_matrix()  # 7.6 degrees
    moved = (turn @ rot, pos @ turn.T + np.array([0.4, -0.2, 1.0]), focal)
    assert _same_cameras((rot, pos, focal), moved)
    one_turned = moved[0].copy()
    one_turned[2] = one_turned[2] @ Rotation.from_rotvec([0.0, np.radians(2.0), 0.0]).as_matrix()
    assert not _same_cameras((rot, pos, focal), (one_turned, moved[1], focal))
    one_moved = moved[1].copy()
    one_moved[3] += np.array([0.3, 0.0, 0.0])
    assert not _same_cameras((rot, pos, focal), (moved[0], one_moved, focal))
    assert not _same_cameras((rot, pos, focal), (moved[0], moved[1], focal * np.array([1.0, 1.0, 1.05, 1.0])))


def test_the_pose_change_ignores_scale_and_facing_and_rejects_a_fit_far_from_the_network() -> None:
    sample, truth, focal = _truth(7)
    turned = truth.local_rotations.copy()
    turned[:, 0] = Rotation.from_rotvec([0.0, 1.0, 0.0]).as_matrix()  # the root's rotation is no part of the pose
    assert _pose_change_mm(turned, 1.1 * truth.bone_lengths, truth) < 1e-6
    network = _perturbed(truth, np.random.default_rng(3), 10.0)
    assert 5.0 < _pose_change_mm(truth.local_rotations, truth.bone_lengths, network) < 100.0
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    strict = refine(network, keypoints, size.max(-1), 30.0, focal, 0,
                    RefineOptions(rig="static", focal_fixed=True, max_pose_change_mm=2.0, pose_change_gain=0.0))
    assert not strict.refined and any("its pose differs from the network's" in note for note in strict.notes)


def test_toes_one_view_sees_do_not_turn_the_feet_away() -> None:
    """Toes only view 0 sees (15 px noise; the others' layout has none): their depth along view 0's
    rays is open, and the feet must not be swung at points placed there (toes 0.21-0.23 m off on
    average when they were; the ankles are within 2 cm)."""
    sample, truth, focal = _truth(8)
    keypoints = sample["keypoints_px"].copy()
    toes = [INPUT_JOINT_NAMES.index(n) for n in ("left_big_toe", "right_big_toe")]
    for k in (1, 2):
        keypoints[k][:, toes, 2] = 0.0
    keypoints[0][:, toes, :2] += np.random.default_rng(8).normal(0, 15, (FRAMES, 2, 2))
    size = sample["image_size"].astype(np.float64)
    result = refine(_perturbed(truth, np.random.default_rng(1), 6.0), image_unit_keypoints(keypoints, size[:, 0], size[:, 1]),
                    size.max(-1), 30.0, focal, 0, RefineOptions(rig="static", focal_fixed=True))
    assert result.refined
    toe_points = [POINT_NAMES.index(n) for n in ("LeftToeEnd", "RightToeEnd")]
    error = np.linalg.norm(result.camera_points(relative=True)[0][:, toe_points] - sample["points_camera"][0][:, toe_points], axis=-1)
    assert error.mean(0).max() < 0.1  # metres


def test_a_moving_view_is_found_and_followed() -> None:
    """``auto``: of a rig whose view 2 circles the subject by 25 degrees while the others stand still,
    view 2 alone comes out moving, its camera followed frame by frame."""
    sample, truth, focal = _truth(8, orbit={2: 25.0})
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    result = refine(_perturbed(truth, np.random.default_rng(9), 4.0), keypoints, size.max(-1), 30.0, focal, 0,
                    RefineOptions(focal_fixed=True))
    assert result.refined and result.rig == ("static", "static", "moving")
    assert any(note.startswith("view 2: moving") for note in result.notes)
    world_from_cam = sample["camera_rotations"]
    errors = [_angle(world_from_cam[0, t].T @ world_from_cam[2, t], result.camera_rotations[0, t].T @ result.camera_rotations[2, t])
              for t in range(FRAMES)]
    assert max(errors) < 1.0  # degrees, in every frame (the view turns 25)
    assert np.all(result.reprojection_px < 3.0)


def test_two_views_with_a_moving_one_are_refined_only_where_the_2d_pins_them() -> None:
    """Two views, view 1 circling the subject: with exact 2D the fit is kept (it explains the views far
    within the expected noise); with detector-like noise it is refused, however well it fits (a camera
    posed per frame fits such 2D from a wrong pair of cameras as well as from the right one)."""
    sample, truth, focal = _truth(8, views=2, orbit={1: 25.0})
    size = sample["image_size"].astype(np.float64)
    start = _perturbed(truth, np.random.default_rng(9), 4.0)
    options = RefineOptions(rig=("static", "moving"), focal_fixed=True)
    exact = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    kept = refine(start, exact, size.max(-1), 30.0, focal, 0, options)
    assert kept.refined, kept.notes
    noisy_px = sample["keypoints_px"].copy()
    noisy_px[..., :2] += np.random.default_rng(2).normal(0.0, 8.0, noisy_px[..., :2].shape)  # pixels, at 1920
    noisy = image_unit_keypoints(noisy_px, size[:, 0], size[:, 1])
    refused = refine(start, noisy, size.max(-1), 30.0, focal, 0, options)
    assert not refused.refined
    assert any("two views with one moving fit only to" in note for note in refused.notes), refused.notes
    looser = refine(start, noisy, size.max(-1), 30.0, focal, 0, replace(options, two_view_moving_fit=10.0))
    assert looser.refined, looser.notes  # the same fit, kept without the rule


def test_one_view_is_not_refined_and_no_refine_is_the_raw_pipeline() -> None:
    sample, _, focal = _truth(6, views=1)
    size = sample["image_size"].astype(np.float64)
    args = (StandInFlex(), sample["keypoints_px"], size[:, 0], size[:, 1], ("a",), 30.0)
    refined = reconstruct_joints(*args, RunOptions(focal=float(focal[0])))
    raw = reconstruct_joints(*args, RunOptions(focal=float(focal[0]), refine=None))
    assert refined.refinement is None  # one view: nothing to refine with
    np.testing.assert_array_equal(refined.motion.rotations, raw.motion.rotations)
    np.testing.assert_array_equal(refined.motion.root_positions, raw.motion.root_positions)


def test_refine_options_are_checked() -> None:
    from flex2anim.errors import InputError

    with pytest.raises(InputError, match="principal point"):
        RefineOptions(principal_sigma=-0.01)
    with pytest.raises(InputError, match="output acceleration"):
        RefineOptions(output_acceleration_sigma=-1.0)
    with pytest.raises(InputError):
        RefineOptions(rig="wobbly")
    with pytest.raises(InputError):
        RefineOptions(rig=("static", "moving")).rigs_for(3)
    with pytest.raises(InputError):
        RefineOptions(time_budget=0.0)
    with pytest.raises(InputError, match="body height"):
        RefineOptions(body_height=0.0)



def test_given_cameras_that_fit_worse_change_nothing_and_bad_shapes_are_refused() -> None:
    sample, truth, focal = _truth(5)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    start = _perturbed(truth, np.random.default_rng(6), degrees=4.0)
    options = RefineOptions(rig="static", focal_fixed=True)
    plain = refine(start, keypoints, size.max(-1), 30.0, focal, 0, options)
    # Cameras half a turn off about the vertical (in the reference camera's frame): they explain the
    # 2D far worse than the starts from the network and from the 2D, so the result is unchanged.
    wrong = (np.stack([np.eye(3), *Rotation.from_euler("y", [[170.0], [-160.0]], degrees=True).as_matrix()]),
             np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 8.0], [3.0, 0.0, 6.0]]))
    given = refine(start, keypoints, size.max(-1), 30.0, focal, 0, options, cameras=wrong)
    assert not any("cameras given" in note for note in given.notes)
    np.testing.assert_array_equal(given.camera_rotations, plain.camera_rotations)
    np.testing.assert_array_equal(given.local_rotations, plain.local_rotations)
    with pytest.raises(ValueError, match="cameras must be"):
        refine(start, keypoints, size.max(-1), 30.0, focal, 0, options, cameras=(wrong[0][:2], wrong[1][:2]))


#: The shipped example's BVH from the network alone (`--no-refine --device cpu`, shipped model v2),
#: written on an AMD EPYC by the code whose output on an Intel Xeon had SHA-256 f0f23dc2... (BVH) and
#: af8cae24... (GLB): the same code, bit for bit, gives other float32 roundings on another CPU, so the
#: file is compared to within :data:`CHANNEL_TOLERANCE` rather than by hash. (Before the refinement
#: existed, 9cee518, `run` wrote 1dfa1186...; `--no-refine` gave exactly that until the network learnt
#: to run at its training frame rate, issue 16.)
NO_REFINE_BVH = Path(__file__).parent / "fixtures" / "no_refine_example.bvh.gz"
#: Largest difference allowed in any BVH channel (centimetres, degrees).
CHANNEL_TOLERANCE = 0.01


@pytest.mark.slow
def test_no_refine_reproduces_the_output_from_before_the_refinement(tmp_path) -> None:
    import gzip

    from exporters.bvh import read_bvh

    bvh, glb = tmp_path / "clip.bvh", tmp_path / "clip.glb"
    command = [sys.executable, "-m", "flex2anim", "run", str(EXAMPLE), "--no-refine", "--device", "cpu", "-o", str(bvh), "-o", str(glb)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "refined in" not in done.stderr  # the refinement never ran
    before = tmp_path / "before.bvh"
    before.write_bytes(gzip.decompress(NO_REFINE_BVH.read_bytes()))
    ours, theirs = read_bvh(bvh), read_bvh(before)
    assert (ours.joint_names, ours.parents, ours.channels, ours.frame_time) == \
        (theirs.joint_names, theirs.parents, theirs.channels, theirs.frame_time)
    np.testing.assert_allclose(ours.offsets, theirs.offsets, atol=1e-6)
    assert ours.frames.shape == theirs.frames.shape
    assert np.abs(ours.frames - theirs.frames).max() <= CHANNEL_TOLERANCE
    import pygltflib

    document = pygltflib.GLTF2.load(str(glb))  # the GLB of the same motion: one keyframe per BVH frame
    times = document.accessors[document.animations[0].samplers[0].input]
    assert times.count == len(ours.frames)


def test_the_tie_to_the_calibrated_joints_is_loose_only_where_the_views_leave_a_direction_open() -> None:

    options = RefineOptions()
    rotation = torch.as_tensor(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix())
    # One joint seen well in two directions and hardly in the third (a rotated frame), by views of
    # mean confidence 0.5.
    information = rotation @ torch.diag(torch.tensor([1e9, 1e9, 10.0], dtype=torch.float64)) @ rotation.T
    weight = torch.tensor([[[1.0]], [[0.0]]], dtype=torch.float64)  # (K = 2, T = 1, N = 1)
    tie = _point_tie(information[None, None], weight, options)[0, 0]
    strength = 0.5 / (options.point_tie_depth * options.noise_px) ** 2
    expected = rotation @ torch.diag(torch.tensor([strength, strength, options.point_tie_gain * 10.0], dtype=torch.float64)) @ rotation.T
    np.testing.assert_allclose(tie.numpy(), expected.numpy(), rtol=1e-6, atol=1e-6 * strength)


#: Three cameras around the origin looking at (0, 1.2, 0): centres (3, 3), world-from-camera rotations (3, 3, 3).
_AGREEMENT_CENTRES = np.array([[4.0, 1.5, 0.0], [0.0, 1.6, 4.0], [-3.0, 1.4, 3.0]])
_AGREEMENT_ROTATIONS = look_at(_AGREEMENT_CENTRES, np.broadcast_to([0.0, 1.2, 0.0], (3, 3)))


def _seen_from_three_views(points: np.ndarray) -> np.ndarray:
    """``(3, T, N, 2)`` image-unit projections (focal 1) of ``(T, N, 3)`` points in the three cameras."""
    return project(world_to_camera(points[None], _AGREEMENT_ROTATIONS[:, None], _AGREEMENT_CENTRES[:, None]), np.ones((3, 1)))


def _solved_three_views(uv: np.ndarray, points: np.ndarray) -> BundleProblem:
    """A solved bundle adjustment: the three known static cameras, the observations ``uv`` and the
    bundle's ``points``."""
    views, frames = uv.shape[:2]
    rotations = _AGREEMENT_ROTATIONS
    t = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float64)  # noqa: E731
    return BundleProblem(
        uv=t(uv), weight=t(np.ones((views, frames, 1))), points=t(points), prior_points=t(points),
        cam_rot=t(np.broadcast_to(rotations[:, None], (views, frames, 3, 3))),
        cam_pos=t(np.broadcast_to(_AGREEMENT_CENTRES[:, None], (views, frames, 3))), focal=t(np.ones(views)),
        lengths=t(np.zeros(0)), prior_lengths=t(np.zeros(0)), prior_focal=t(np.ones(views)),
        pairs=torch.zeros((0, 3), dtype=torch.long), moving=torch.zeros(views, dtype=torch.bool), rate=30.0,
    )


#: A joint moving along x over 20 frames, ``(T, 1, 3)`` metres.
_AGREEMENT_TRACK = np.column_stack([np.linspace(-0.3, 0.3, 20), np.full(20, 1.2), np.zeros(20)])[:, None]


def test_a_joint_caught_by_an_outlier_view_returns_to_the_views_that_agree() -> None:
    """Three views of a moving joint; for three frames view 1 sees it where a wrong point on view
    2's ray projects, and the bundle's joint sits at that wrong point (views 1 and 2 fit it, view 3
    does not): the consensus moves it back, the other frames stay as they were."""

    track = _AGREEMENT_TRACK
    uv = _seen_from_three_views(track)
    wrong = track.copy()
    ray = track[8:11] - _AGREEMENT_CENTRES[2]
    wrong[8:11] = track[8:11] + 0.5 * ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    uv[1, 8:11] = _seen_from_three_views(wrong)[1, 8:11]  # view 1's outlier lies on view 2's ray
    solved = _solved_three_views(uv, wrong)
    agreed = _agreed_points(solved, RefineOptions()).numpy()
    np.testing.assert_allclose(agreed, track, atol=1e-6)
    # Where the bundle's joint is the one the views agree on, nothing moves.
    kept = _agreed_points(replace(solved, points=torch.as_tensor(track)), RefineOptions()).numpy()
    np.testing.assert_array_equal(kept, track)


@pytest.mark.parametrize("frames", [slice(8, 11), slice(19, 20), slice(0, 1)], ids=["middle", "last", "first"])
def test_a_joint_left_fitting_one_view_moves_to_the_two_that_agree_near_its_track(frames: slice) -> None:
    """Three views of a moving joint; in some frames (a few in the middle, or the clip's last or
    first one) view 2 sees it 0.5 m off and the bundle's joint sits where view 2 sees it, fitting
    that view alone, while views 0 and 1 agree on the track: the consensus of those two moves it
    back (a pair agreeing, nearer the track: at the clip's ends the track is its neighbours', not
    the frame's own), the other frames stay, and the bundle's points are left as they were."""

    track = _AGREEMENT_TRACK
    wrong = track.copy()
    wrong[frames] += [0.0, 0.5, 0.0]
    uv = _seen_from_three_views(track)
    uv[2, frames] = _seen_from_three_views(wrong)[2, frames]  # view 2's outlier; the others still see the track
    solved = _solved_three_views(uv, wrong)
    agreed = _agreed_points(solved, RefineOptions()).numpy()
    np.testing.assert_allclose(agreed, track, atol=1e-6)
    np.testing.assert_array_equal(solved.points.numpy(), wrong)


@pytest.mark.parametrize("frames", [1, 2, 8, 9, 24, 101])
def test_coarse_corrections_interpolate_their_knots_linearly(frames: int) -> None:
    """The body fit's coarse basis: every frame a convex mix of at most two neighbouring knots, each
    knot (every 8th frame and the last) itself, values linear in between."""
    basis = _hat_basis(frames, 8, torch.float64, torch.device("cpu")).numpy()
    knots = sorted(set(range(0, frames, 8)) | {frames - 1})
    assert basis.shape == (frames, len(knots))
    assert np.allclose(basis.sum(1), 1.0) and (basis >= 0).all() and ((basis > 0).sum(1) <= 2).all()
    assert np.allclose(basis[knots], np.eye(len(knots)))
    values = np.random.default_rng(0).normal(size=len(knots))
    assert np.allclose(basis @ values, np.interp(np.arange(frames), knots, values))


def test_contact_probabilities_only_fall_where_the_foot_is_measured_moving() -> None:
    """Speeds alone (no floor found): a contact is only taken away."""
    prior = np.tile([0.9, 0.2], (6, 1))
    speeds = np.repeat(np.array([0.0, 0.3, 0.7, 2.0, np.nan, 2.0])[:, None, None], 2, axis=1)  # (6, 2, 1)
    noise = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 3.0])[:, None, None]
    posterior = contacts_given_measurements(prior, speeds, noise, contact_sigma=0.1)
    np.testing.assert_allclose(posterior[[0, 1, 4, 5]], prior[[0, 1, 4, 5]])  # still, unmeasured, or no evidence
    assert posterior[2, 0] < 0.1 and posterior[3].max() < 1e-6  # a moving foot loses its contact
    ramp = contacts_given_measurements(np.full((50, 1), 0.9), np.linspace(0, 3, 50)[:, None, None], 0.1, 0.1)
    assert np.all(np.diff(ramp, axis=0) <= 0)
    # One still point of a foot is enough; more noise, less evidence.
    both = contacts_given_measurements(prior[:1], np.array([[[2.0, 0.0], [2.0, np.nan]]]), 0.1, 0.1)
    assert both[0, 0] == pytest.approx(0.9) and both[0, 1] < 1e-6
    assert (contacts_given_measurements(prior, speeds, 0.3, 0.1)[2] > posterior[2]).all()
    with pytest.raises(ValueError, match="positive"):
        contacts_given_measurements(prior, speeds, -1.0, contact_sigma=0.1)
    with pytest.raises(ValueError, match="speeds must be"):
        contacts_given_measurements(prior, speeds[..., 0], 0.1, contact_sigma=0.1)
    with pytest.raises(ValueError, match="heights must be"):
        contacts_given_measurements(prior, speeds, 0.1, 0.1, heights=np.zeros((6, 2)))


def test_a_foot_measured_at_rest_on_the_floor_gains_the_contact() -> None:
    """With heights above the floor: still and at its resting level, a foot is planted whatever the
    network read; still but well above it, or moving at the level, it is not; a height measured no
    better than a foot in the air spreads tells next to nothing."""
    prior = np.array([[0.1], [0.9], [0.1], [0.9], [0.1]])
    speeds = np.array([0.05, 0.05, 2.0, 0.05, 0.05])[:, None, None]
    heights = np.array([0.01, 0.25, 0.0, np.nan, 0.01])[:, None, None]
    height_noise = np.array([0.01, 0.01, 0.01, 0.01, 2.0])[:, None, None]
    posterior = contacts_given_measurements(prior, speeds, 0.05, 0.1, heights=heights, height_noise=height_noise)[:, 0]
    assert posterior[0] > 0.5  # resting on the floor: the network's miss is undone (prior 0.1)
    assert posterior[1] < 0.01  # held still in the air
    assert posterior[2] < 1e-6  # sliding fast at floor level
    assert posterior[3] == pytest.approx(0.9)  # no height: speed alone cannot add a contact
    assert prior[4, 0] <= posterior[4] < 0.12  # a vague height: next to no evidence (speed alone adds none)


def _frozen_from(sample: dict, frame: int) -> dict:
    """The sample with its subject still from ``frame`` on (that frame held)."""
    sample = dict(sample)
    for key, axis in (("keypoints_px", 1), ("points_camera", 1), ("root_camera", 1), ("local_rotations", 0),
                      ("points_world", 0)):
        values = np.moveaxis(np.array(sample[key]), axis, 0)
        values[frame:] = values[frame]
        sample[key] = np.moveaxis(values, 0, axis)
    return sample


def test_a_foot_the_views_show_moving_loses_the_contact_the_network_gave_it() -> None:
    """The network reads both feet as planted (0.8) all along; the subject moves in the first half
    (feet at 1-5 m/s) and stands still in the second: the refined contacts drop where a foot swings
    and stay where it stands."""
    sample = _frozen_from(synthetic_sample(np.random.default_rng(0), 3, FRAMES), FRAMES // 2)
    answer, focal = _exact_answer(sample, np.full((FRAMES, 2), 0.8))
    result = _refined_from_perturbed(sample, answer, focal, RefineOptions(rig="static", focal_fixed=True))
    assert result.refined
    feet = [POINT_NAMES.index(n) for n in ("LeftFoot", "LeftToeEnd", "RightFoot", "RightToeEnd")]
    speeds = foot_speeds(sample["points_world"][:, feet], 30.0)
    true_speed = np.minimum(speeds[:, [0, 2]], speeds[:, [1, 3]])
    moving, still = true_speed > 1.5, true_speed < 0.01
    moving[[0, -1]] = False  # the end frames' speeds are one-sided
    assert moving.sum() >= 10 and still.sum() >= 10
    assert result.contacts[moving].max() < 0.1
    assert result.contacts[still].min() >= 0.78  # kept (and surer where the views show the toes resting on the floor)


def test_a_foot_the_views_show_resting_on_the_floor_gains_the_contact_the_network_missed() -> None:
    """The subject holds one pose (seed 1: the right big toe on the floor, the left one 9 cm up) and
    the network reads both feet as lifted (0.1): the refined contacts put the right foot on the floor
    and leave the left one lifted."""
    sample = _frozen_from(synthetic_sample(np.random.default_rng(1), 3, FRAMES), 0)
    answer, focal = _exact_answer(sample, np.full((FRAMES, 2), 0.1))
    result = _refined_from_perturbed(sample, answer, focal, RefineOptions(rig="static", focal_fixed=True))
    assert result.refined
    toe_heights = sample["points_world"][0, [POINT_NAMES.index("LeftToeEnd"), POINT_NAMES.index("RightToeEnd")], 1]
    assert toe_heights[1] < 0.01 and toe_heights[0] > 0.08  # the pose this test is about
    assert result.contacts[:, 1].min() > 0.5 and result.contacts[:, 0].max() < 0.2
    assert any("right foot resting on the floor" in note for note in result.notes)


def test_the_floor_is_hinted_by_the_cameras_and_the_standing_body_together() -> None:
    """Two cameras 90 degrees apart, both pitched 15 degrees down at the subject (their mean up leans
    11 degrees), the body upright but for a 3-degree lean the other way, both big toes resting on a
    level floor 25 cm apart along the lean: through the cameras' up alone one toe measures more than
    a contact's 3 cm above the other; through the hint, under 2 cm."""
    up, pitch = np.array([0.0, 1.0, 0.0]), np.radians(15.0)
    cameras = []
    for facing in (np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, -1.0])):
        ahead = np.cos(pitch) * facing / np.linalg.norm(facing) - np.sin(pitch) * up  # optical axis
        down = np.cross(ahead, np.cross(up, ahead))  # image y: the camera's up is -y
        down = -down / np.linalg.norm(down)
        cameras.append(np.stack([np.cross(down, ahead), down, ahead], axis=1))  # world-from-camera columns x, y, z
    frames = 20
    points = np.zeros((frames, len(INPUT_JOINT_NAMES), 3))
    points[:, INPUT_JOINT_NAMES.index("pelvis")] = [0.0, 1.0, 0.0]
    points[:, INPUT_JOINT_NAMES.index("thorax")] = [-0.5 * np.sin(np.radians(3.0)), 1.0 + 0.5 * np.cos(np.radians(3.0)), 0.0]
    problem = SimpleNamespace(cam_rot0=torch.as_tensor(np.stack(cameras)[:, None]), points=torch.as_tensor(points),
                              contacts=torch.ones(frames, 2))
    toes = np.broadcast_to(np.array([[-0.125, 0.0, 0.0], [0.125, 0.0, 0.0]]), (frames, 2, 3))
    still = np.ones((frames, 2), dtype=bool)
    camera_up = -np.stack(cameras)[:, :, 1].mean(0)
    through_cameras = heights_above_floor(toes, still, camera_up)
    through_hint = heights_above_floor(toes, still, _up_hint(problem))
    assert abs(through_cameras[0, 1] - through_cameras[0, 0]) > FLOOR_HEIGHT_NOISE
    assert abs(through_hint[0, 1] - through_hint[0, 0]) < 0.02


def test_a_clip_longer_than_a_window_is_refined_window_by_window() -> None:
    """Windows shorter than the calibration's frames (the whole clip calibrated at once): each window
    is fitted on its own frames and blended, like one window over the clip."""
    sample, truth, focal = _truth(0)
    options = RefineOptions(rig="static", focal_fixed=True, noise_px=0.002)
    whole = _refined_from_perturbed(sample, truth, focal, options)
    parts = _refined_from_perturbed(sample, truth, focal, replace(options, chunk_frames=14, overlap_frames=4))
    assert parts.refined and parts.local_rotations.shape == whole.local_rotations.shape
    assert parts.contacts.shape == (FRAMES, 2) and parts.camera_positions.shape == whole.camera_positions.shape
    true_points = np.asarray(sample["points_camera"])[:, :, list(INPUT_INDICES)] + sample["root_camera"][:, :, None]
    assert _scaled_error(_camera_points(parts), true_points) < 0.02


def test_the_views_correct_the_bodys_proportions_without_trading_short_bones_for_long_ones() -> None:
    """The network's long bones 10 % short and its short ones 30 % long (their geometric mean the
    truth's): every bone the views see ends at one common ratio to the truth (the scale is the
    network's). Holding the bones' plain geometric mean let the short bones pay for the long ones
    (collar 0.78, collar root 1.55 here; on a benchmark clip hips and head top halved and the body
    came out 25 % too large): the body's size is their length-weighted mean."""
    sample, truth, focal = _truth(0)
    size = sample["image_size"].astype(np.float64)
    keypoints = image_unit_keypoints(sample["keypoints_px"], size[:, 0], size[:, 1])
    factor = np.where(truth.bone_lengths > 0.2, 0.9, 1.3)
    start = replace(truth, bone_lengths=truth.bone_lengths * factor / np.exp(np.log(factor).mean()))
    result = refine(start, keypoints, size.max(-1), 30.0, focal, 0, RefineOptions(rig="static", focal_fixed=True, noise_px=0.002))
    assert result.refined
    seen = [b for b, name in enumerate(BONE_NAMES) if name != "hand"]  # the hand's end is no input joint
    ratio = result.bone_lengths[seen] / truth.bone_lengths[seen]
    assert np.ptp(ratio) < 0.08


def test_bones_the_views_see_only_together_keep_the_networks_split() -> None:
    """No input joint lies between the foot and the toe, the neck and the head, or the collar root
    and the collar: the views fix each pair's chain, not how it splits, so the split stays the
    network's (with a correction per bone, the collar root came out 6 % long and the collar 2 %
    short on this clip; on a benchmark sample the toe 88 % long and the foot 26 % short)."""
    sample, truth, focal = _truth(8)
    keypoints = sample["keypoints_px"].copy()
    toes = [INPUT_JOINT_NAMES.index(n) for n in ("left_big_toe", "right_big_toe")]
    keypoints[0][:, toes, :2] += np.random.default_rng(8).normal(0, 15, (FRAMES, 2, 2))
    size = sample["image_size"].astype(np.float64)
    start = _perturbed(truth, np.random.default_rng(1), 6.0)
    result = refine(start, image_unit_keypoints(keypoints, size[:, 0], size[:, 1]), size.max(-1), 30.0, focal, 0,
                    RefineOptions(rig="static", focal_fixed=True))
    assert result.refined
    ratio = result.bone_lengths / start.bone_lengths
    for first, second in (("foot", "toe"), ("neck", "head"), ("collar_root", "collar")):
        assert ratio[BONE_NAMES.index(first)] == pytest.approx(ratio[BONE_NAMES.index(second)], rel=1e-5)

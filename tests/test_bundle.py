"""The Levenberg-Marquardt bundle adjustment (flex2anim.bundle) on a rigid synthetic person."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from flex2anim.bundle import (
    CAMERA_PARAMETERS, POSE_PARAMETERS, BundleProblem, BundleSettings, _normal_equations, adjust, cost, gradient, parameter_layout, size_weights, smooth_points,
    squared_errors, view_information,
)
from flex2anim.camera import look_at, project, world_to_camera
from flex2anim.rotations import rotvec_to_matrix

VIEWS, FRAMES = 4, 30
#: A small stick figure: (child, parent, bone) with symmetric bones 0..2.
PAIRS = torch.tensor([[1, 0, 0], [2, 0, 0], [3, 1, 1], [4, 2, 1], [5, 3, 2], [6, 4, 2], [7, 0, 3]])
SETTINGS = BundleSettings(noise=0.005, robust_start=0.06, robust_end=0.01, rigid_sigma=0.002, point_sigma=1.0,
                          bone_sigma=0.15, focal_sigma=0.3)


def _person(rng: np.random.Generator) -> torch.Tensor:
    """``(T, 8, 3)`` a rigid figure (so every pair keeps its length) turning and walking about, metres."""
    template = np.array([[0, 0, 0], [0.15, 0.1, 0], [-0.15, 0.1, 0], [0.2, 0.5, 0.05], [-0.2, 0.5, 0.05],
                         [0.25, 0.9, 0.1], [-0.25, 0.9, 0.1], [0, -0.6, 0]])
    # Left and right mirror each other: the bones 0..2 have one length each.
    yaw = np.linspace(0, 2.5, FRAMES) + rng.normal(0, 0.05, FRAMES)
    turn = rotvec_to_matrix(torch.as_tensor(np.stack([0.3 * np.sin(yaw), yaw, np.zeros(FRAMES)], -1))).numpy()
    walk = np.stack([np.linspace(-0.5, 0.5, FRAMES), np.zeros(FRAMES), np.linspace(0, 0.4, FRAMES)], -1)
    return torch.as_tensor(np.einsum("tij,nj->tni", turn, template) + walk[:, None])


def _problem(seed: int = 0, noise: float = 0.0, moving: tuple[int, ...] = ()
             ) -> tuple[BundleProblem, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A perturbed start and the truth: ``(problem, points, rotations (K, T, 3, 3), focal)``; the
    views in ``moving`` orbit the person (40 degrees a second, steadily) and rise."""
    rng = np.random.default_rng(seed)
    points = _person(rng)
    angles = np.array([0.3, 1.9, 3.5, 4.9])[:, None] + np.zeros(FRAMES)
    heights = 0.4 + rng.normal(0, 0.3, VIEWS)[:, None] + np.zeros(FRAMES)
    for k in moving:
        angles[k] += np.radians(40.0) * np.arange(FRAMES) / 30.0
        heights[k] += 0.3 * np.linspace(0, 1, FRAMES)
    centres = np.stack([3.5 * np.sin(angles), heights, 3.5 * np.cos(angles)], -1)
    rotations = torch.as_tensor(look_at(centres.reshape(-1, 3), np.zeros((VIEWS * FRAMES, 3)))).reshape(VIEWS, FRAMES, 3, 3)
    focal = torch.tensor([0.7, 1.0, 1.2, 0.9], dtype=torch.float64)
    uv = project(world_to_camera(points[None], rotations, torch.as_tensor(centres)), focal[:, None])
    uv = uv + noise * torch.as_tensor(rng.normal(size=uv.shape))
    lengths = torch.stack([(points[:, PAIRS[PAIRS[:, 2] == b, 0]] - points[:, PAIRS[PAIRS[:, 2] == b, 1]]).norm(dim=-1).mean()
                           for b in range(4)])
    start_points = points + 0.03 * torch.as_tensor(rng.normal(size=points.shape))
    # Every camera starts where it was at the start of the clip, a little off.
    start_rot = rotations[:, :1] @ rotvec_to_matrix(torch.as_tensor(rng.normal(0, 0.05, (VIEWS, 1, 3))))
    start_pos = torch.as_tensor(centres[:, :1] + rng.normal(0, 0.1, (VIEWS, 1, 3)))
    problem = BundleProblem(
        uv=uv, weight=torch.ones(uv.shape[:-1], dtype=torch.float64), points=start_points, prior_points=start_points,
        cam_rot=start_rot.expand(VIEWS, FRAMES, 3, 3), cam_pos=start_pos.expand(VIEWS, FRAMES, 3),
        focal=torch.full((VIEWS,), 1.0, dtype=torch.float64), lengths=lengths * 1.05, prior_lengths=lengths * 1.05,
        prior_focal=torch.full((VIEWS,), 1.0, dtype=torch.float64), pairs=PAIRS,
        moving=torch.tensor([k in moving for k in range(VIEWS)]), rate=30.0,
    )
    return problem, points, rotations, focal


def _relative_angles_deg(rot: torch.Tensor, truth: torch.Tensor) -> np.ndarray:
    """``(K, T)`` angles between each camera's rotation relative to view 0 and the truth's, degrees."""
    relative = (rot[:1].transpose(-1, -2) @ rot) @ (truth[:1].transpose(-1, -2) @ truth).transpose(-1, -2)
    cos = (torch.diagonal(relative, dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos.numpy(), -1, 1)))


def _with_pairs(problem: BundleProblem, seed: int = 5) -> BundleProblem:
    """The problem with every pair of views pulled towards random relative rotations, random weights."""
    rng = np.random.default_rng(seed)
    pairs = torch.tensor([(a, b) for a in range(VIEWS) for b in range(a + 1, VIEWS)])
    targets = rotvec_to_matrix(torch.as_tensor(rng.normal(0, 0.6, (len(pairs), FRAMES, 3))))
    return replace(problem, view_pairs=pairs, pair_rotations=targets, pair_weight=torch.as_tensor(rng.uniform(size=(len(pairs), FRAMES))))


@pytest.mark.parametrize("paired", [False, True])
@pytest.mark.parametrize("principal", [False, True])
@pytest.mark.parametrize("moving", [(), (1, 3)])
def test_normal_equations_gradient_matches_autograd(moving: tuple[int, ...], principal: bool, paired: bool) -> None:
    problem, *_ = _problem(1, noise=0.004, moving=moving)
    if paired:
        problem = _with_pairs(problem)
    # Moving views start off their smooth path (the acceleration terms count).
    wobble = torch.as_tensor(np.random.default_rng(9).normal(0, 0.02, (VIEWS, FRAMES, 3)))
    still = ~problem.moving[:, None, None]
    problem = replace(problem, lengths=problem.prior_lengths, cam_rot=problem.cam_rot @ rotvec_to_matrix(wobble.where(~still, 0.0)),
                      cam_pos=problem.cam_pos + wobble.where(~still, 0.0),
                      principal=torch.as_tensor(np.random.default_rng(4).normal(0, 0.01, (VIEWS, 2))) if principal else None)
    points = problem.points.clone().requires_grad_(True)
    poses = torch.zeros(VIEWS, FRAMES, POSE_PARAMETERS, dtype=torch.float64, requires_grad=True)
    log_focal = torch.zeros(VIEWS, dtype=torch.float64, requires_grad=True)
    offsets = torch.zeros(VIEWS, 2, dtype=torch.float64, requires_grad=True)
    bones = torch.zeros(4, dtype=torch.float64, requires_grad=True)
    moved = replace(problem, points=points, cam_rot=problem.cam_rot @ rotvec_to_matrix(poses[..., :3]),
                    cam_pos=problem.cam_pos + poses[..., 3:], focal=problem.focal * torch.exp(log_focal),
                    lengths=problem.lengths * torch.exp(bones), principal=problem.principal + offsets if principal else None)
    cost(moved, SETTINGS, 0.03).backward()
    system = _normal_equations(problem, SETTINGS, 0.03)
    gp, g = gradient(system)
    layout, size = parameter_layout(problem.moving.numpy(), FRAMES, 4)
    # The autograd gradient in the solver's unknowns: a static view's frames share theirs.
    expected = np.zeros(size)
    shared = torch.cat([log_focal.grad[:, None], offsets.grad if principal else torch.zeros(VIEWS, 2, dtype=torch.float64)], -1)
    cams = torch.cat([poses.grad, shared[:, None].expand(VIEWS, FRAMES, 3) / FRAMES], -1)  # (K, T, 9)
    width = VIEWS * CAMERA_PARAMETERS
    np.add.at(expected, layout[:, :width].reshape(FRAMES, VIEWS, CAMERA_PARAMETERS).transpose(1, 0, 2), cams.numpy())
    np.add.at(expected, layout[0, width:], bones.grad.numpy())
    # cost is a sum of squares r^2, the normal equations carry J^T r: half its gradient.
    np.testing.assert_allclose(gp.numpy(), points.grad.reshape(FRAMES, -1).numpy() / 2, rtol=1e-6, atol=1e-6 * gp.abs().max().item())
    np.testing.assert_allclose(g, expected / 2, rtol=1e-6, atol=1e-6 * np.abs(g).max())


def test_points_block_is_the_points_hessian() -> None:
    """At the truth (every residual zero) the Gauss-Newton points' matrix is the cost's Hessian in the
    points: each frame's block holds all of it (no term couples two frames' points)."""
    problem, truth, *_ = _problem(3)
    frames, points = 2, truth.shape[1]
    truth, cam_rot, cam_pos = truth[:frames], problem.cam_rot[:, :frames], problem.cam_pos[:, :frames]
    exact = problem.lengths / 1.05  # the rigid figure's own bone lengths
    problem = replace(problem, uv=project(world_to_camera(truth[None], cam_rot, cam_pos), problem.focal[:, None]),
                      weight=problem.weight[:, :frames], points=truth, prior_points=truth, cam_rot=cam_rot,
                      cam_pos=cam_pos, lengths=exact, prior_lengths=exact)
    hessian = torch.autograd.functional.hessian(
        lambda x: cost(replace(problem, points=x.reshape(frames, points, 3)), SETTINGS, 0.03), truth.reshape(-1))
    hessian = hessian.reshape(frames, 3 * points, frames, 3 * points) / 2  # cost is a sum of squares
    blocks = _normal_equations(problem, SETTINGS, 0.03).hpp
    for t in range(frames):
        np.testing.assert_allclose(hessian[t, :, t].numpy(), blocks[t].numpy(), rtol=1e-7, atol=1e-9 * float(blocks.abs().max()))
        assert float(hessian[t, :, 1 - t].abs().max()) == 0.0


def test_exact_2d_recovers_cameras_and_focal_lengths() -> None:
    problem, truth_points, truth_rot, truth_focal = _problem(2)
    solved = adjust(problem, SETTINGS)
    residual = project(world_to_camera(solved.points[None], solved.cam_rot, solved.cam_pos), solved.focal[:, None]) - problem.uv
    assert float(residual.norm(dim=-1).max()) < 2e-4  # ~0.4 px at 1920
    assert _relative_angles_deg(solved.cam_rot, truth_rot).max() < 0.1
    np.testing.assert_allclose(solved.focal.numpy(), truth_focal.numpy(), rtol=5e-3)
    # The body's size (the bones' log ratios weighted by length and use) is held: the scale is not
    # observable. Their ratios are found.
    weights = size_weights(problem.prior_lengths, torch.bincount(problem.pairs[:, 2], minlength=len(problem.lengths)))
    assert float((weights * torch.log(solved.lengths / problem.prior_lengths)).sum().abs()) < 1e-9
    ratio = solved.lengths / solved.lengths[0]
    truth = torch.stack([(truth_points[:, PAIRS[PAIRS[:, 2] == b, 0]] - truth_points[:, PAIRS[PAIRS[:, 2] == b, 1]]).norm(dim=-1).mean()
                         for b in range(4)])
    np.testing.assert_allclose(ratio.numpy(), (truth / truth[0]).numpy(), rtol=2e-3)


def test_off_centre_principal_points_are_estimated() -> None:
    """Images not centred on their cameras' axes (by 0.4-1.5 % of the long side): held at the centre,
    the cameras turn to take the offsets; estimated, the 2D fits better, the cameras turn less and the
    offsets found point the true way. (A rotation nearly mimics an offset: the two are told apart
    only by perspective, so the offsets are found only in part.)"""
    problem, _, truth_rot, _ = _problem(2)
    offsets = torch.tensor([[0.012, -0.008], [-0.010, 0.006], [0.004, 0.015], [-0.007, -0.012]], dtype=torch.float64)
    shifted = replace(problem, uv=problem.uv + offsets[:, None, None])
    settings = replace(SETTINGS, principal_sigma=0.03)
    centred = adjust(shifted, settings)
    solved = adjust(replace(shifted, principal=torch.zeros(VIEWS, 2, dtype=torch.float64)), settings)
    assert centred.principal is None
    assert float(squared_errors(solved).max()) < 0.25 * float(squared_errors(centred).max())
    assert _relative_angles_deg(solved.cam_rot, truth_rot).max() < 0.7 * _relative_angles_deg(centred.cam_rot, truth_rot).max()
    assert np.all(np.sign(solved.principal.numpy()) == np.sign(offsets.numpy()))
    assert np.corrcoef(solved.principal.numpy().ravel(), offsets.numpy().ravel())[0, 1] > 0.8


def test_principal_points_must_be_one_per_view() -> None:
    problem, *_ = _problem(0)
    with pytest.raises(ValueError, match="principal points"):
        replace(problem, principal=torch.zeros(VIEWS + 1, 2, dtype=torch.float64))


def test_moving_cameras_are_followed_frame_by_frame() -> None:
    problem, _, truth_rot, truth_focal = _problem(6, moving=(1, 3))
    settings = replace(SETTINGS, camera_acceleration_sigma=30.0)  # an orbit accelerates its centre by 1.7 m/s^2
    static_fit = adjust(replace(problem, moving=torch.zeros(VIEWS, dtype=torch.bool)), settings)
    solved = adjust(problem, settings)
    residual = project(world_to_camera(solved.points[None], solved.cam_rot, solved.cam_pos), solved.focal[:, None]) - problem.uv
    assert float(residual.norm(dim=-1).max()) < 5e-4  # ~1 px at 1920
    # The moving views turn 40 degrees; each frame's camera is found to a fraction of a degree.
    assert _relative_angles_deg(solved.cam_rot, truth_rot).max() < 0.5
    assert _relative_angles_deg(static_fit.cam_rot, truth_rot).max() > 5.0
    np.testing.assert_allclose(solved.focal.numpy(), truth_focal.numpy(), rtol=2e-2)
    # The static views keep one pose.
    assert torch.equal(solved.cam_rot[0], solved.cam_rot[0, :1].expand(FRAMES, 3, 3))


def test_the_view_pair_prior_holds_moving_cameras_to_the_relative_rotations_it_is_given() -> None:
    problem, _, truth_rot, _ = _problem(6, noise=0.01, moving=(1, 3))  # ~19 px at 1920
    settings = replace(SETTINGS, camera_acceleration_sigma=30.0)
    pairs = torch.tensor([(0, 1), (0, 3), (1, 2), (2, 3)])
    truth = truth_rot[pairs[:, 0]].transpose(-1, -2) @ truth_rot[pairs[:, 1]]
    told = replace(problem, view_pairs=pairs, pair_rotations=truth, pair_weight=torch.ones(len(pairs), FRAMES, dtype=torch.float64))
    alone = _relative_angles_deg(adjust(problem, settings).cam_rot, truth_rot)[[1, 3]]
    held = _relative_angles_deg(adjust(told, replace(settings, pair_rotation_sigma=0.02)).cam_rot, truth_rot)[[1, 3]]
    # Told the truth within about a degree per frame, the moving views follow it more closely than the noisy 2D alone.
    assert held.mean() < 0.5 * alone.mean(), (held.mean(), alone.mean())
    # Told view 1 is turned 20 degrees from where it is (relative to view 0), firmly, it follows.
    off = rotvec_to_matrix(torch.tensor([0.0, np.radians(20.0), 0.0], dtype=torch.float64))
    misled = adjust(replace(told, view_pairs=pairs[:1], pair_rotations=truth[:1] @ off, pair_weight=told.pair_weight[:1]),
                    replace(settings, pair_rotation_sigma=1e-3))
    assert abs(_relative_angles_deg(misled.cam_rot, truth_rot)[1].mean() - 20.0) < 2.0


def test_held_parameters_do_not_move() -> None:
    problem, *_ = _problem(3, noise=0.003)
    fixed_focal = adjust(problem, replace(SETTINGS, free_focal=False))
    assert torch.equal(fixed_focal.focal, problem.focal)
    points_only = adjust(problem, replace(SETTINGS, free_cameras=False))
    assert torch.equal(points_only.cam_rot, problem.cam_rot) and torch.equal(points_only.cam_pos, problem.cam_pos)
    assert torch.equal(points_only.lengths, problem.lengths)
    assert cost(points_only, SETTINGS, SETTINGS.robust_end) < cost(problem, SETTINGS, SETTINGS.robust_end)


def test_a_wrong_detection_is_ignored() -> None:
    problem, _, truth_rot, truth_focal = _problem(4)
    uv = problem.uv.clone()
    uv[1, 5:9, 3] += 0.3  # a limb 600 px off in four frames of one view
    solved = adjust(replace(problem, uv=uv), SETTINGS)
    assert _relative_angles_deg(solved.cam_rot, truth_rot).max() < 0.1
    np.testing.assert_allclose(solved.focal.numpy(), truth_focal.numpy(), rtol=5e-3)


def test_smoothing_keeps_uniform_motion_and_removes_jitter() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(60)[:, None, None] / 30.0
    line = np.concatenate([t * [1.0, 0.0, 0.5], 1.0 + t * [0.0, -0.3, 0.0]], axis=1)  # (T, 2, 3): zero acceleration
    information = np.broadcast_to(np.eye(3) / 0.01**2, (60, 2, 3, 3))
    np.testing.assert_allclose(smooth_points(line, information, 30.0, 3.0), line, atol=1e-9)
    noisy = line + rng.normal(0, 0.01, line.shape)
    smoothed = smooth_points(noisy, information, 30.0, 3.0)
    assert np.abs(smoothed - line).mean() < 0.5 * np.abs(noisy - line).mean()


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        replace(SETTINGS, noise=0.0)
    with pytest.raises(ValueError, match="stage"):
        replace(SETTINGS, stages=0)


def test_view_information_is_small_only_along_the_depth_two_facing_cameras_share() -> None:
    # Two cameras on the z axis facing each other see a point's x and y, but hardly its z; two at a
    # right angle see all three.
    points = torch.zeros(1, 1, 3, dtype=torch.float64)

    def information(centres: np.ndarray) -> torch.Tensor:
        rotations = torch.as_tensor(look_at(centres, np.zeros((2, 3))))[:, None]
        uv = project(world_to_camera(points[None], rotations, torch.as_tensor(centres)[:, None]), torch.ones(2, 1, dtype=torch.float64))
        problem = BundleProblem(
            uv=uv, weight=torch.ones(2, 1, 1, dtype=torch.float64), points=points, prior_points=points, cam_rot=rotations,
            cam_pos=torch.as_tensor(centres)[:, None], focal=torch.ones(2, dtype=torch.float64), lengths=torch.ones(1, dtype=torch.float64),
            prior_lengths=torch.ones(1, dtype=torch.float64), prior_focal=torch.ones(2, dtype=torch.float64),
            pairs=torch.zeros(0, 3, dtype=torch.long), moving=torch.zeros(2, dtype=torch.bool),
        )
        return view_information(problem, SETTINGS, SETTINGS.robust_end)[0, 0]

    facing = information(np.array([[0.0, 0.0, -4.0], [0.0, 0.0, 4.0]]))
    # Each view: (f / z)^2 / noise^2 = (1 / 4)^2 / 0.005^2 = 2500 per image axis, two views.
    np.testing.assert_allclose(torch.diagonal(facing).numpy(), [5000.0, 5000.0, 0.0], atol=1e-6)
    square = torch.linalg.eigvalsh(information(np.array([[0.0, 0.0, -4.0], [4.0, 0.0, 0.0]]))).numpy()
    np.testing.assert_allclose(square, [2500.0, 2500.0, 5000.0], rtol=1e-9)


def test_the_bodys_size_weighs_each_bone_by_its_length_and_use() -> None:
    weights = size_weights(torch.tensor([0.1, 0.4, 0.2], dtype=torch.float64), torch.tensor([2, 2, 1]))
    np.testing.assert_allclose(weights.numpy(), [0.2 / 1.2, 0.8 / 1.2, 0.2 / 1.2])
    with pytest.raises(ValueError, match="both be"):
        size_weights(torch.ones(3), torch.ones(2))
    with pytest.raises(ValueError, match="non-negative"):
        size_weights(torch.ones(2), torch.zeros(2))

"""The calibration stage: the cameras, focal lengths and bone lengths estimated with the person as the
calibration object (a bundle adjustment, :mod:`flex2anim.bundle`), the calibrated joints checked against
the views' consensus and smoothed in time, the foot contacts checked against them, and the start
from the 2D alone (:mod:`flex2anim.epipolar`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np
import torch
from scipy.ndimage import median_filter

from flex2anim.arrays import tensor_to_numpy
from flex2anim.bundle import (
    BundleProblem, BundleSettings, adjust, geman_mcclure, pair_cost, point_information, smooth_points, squared_errors, view_information,
)
from flex2anim.camera import project, world_to_camera
from flex2anim.cleanup import foot_speeds
from flex2anim.contact_evidence import FOOT_SPEED_NOISE, RESTING_SPEED, contacts_given_measurements, speed_noise_gain
from flex2anim.epipolar import estimate_cameras
from flex2anim.floor import heights_above_floor, spine_up
from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.rotations import nearest_rotation, rotation_between
from flex2anim.triangulation import consensus_triangulation, projection_matrices, reprojection_errors, triangulate
from flex2anim.skeleton import (
    BONE_NAMES, END_SITE_PARENTS, INPUT_INDICES, INPUT_JOINT_NAMES, INPUT_POINTS, JOINT_NAMES, NUM_JOINTS, PARENTS, POINT_NAMES, bone_lengths_to_offsets,
)
from flex2anim.refine.body import body_points, root_frame_rotations
from flex2anim.refine.options import RefineOptions
from flex2anim.refine.problem import _medians_px, _Problem


#: Pairs of input joints a single rigid bone apart, and the bone (``BONE_NAMES`` index) between them.
_RIGID_PAIRS: tuple[tuple[int, int, int], ...] = tuple(
    (INPUT_POINTS.index(child), INPUT_POINTS.index(parent), BONE_NAMES.index(bone))
    for child, parent, bone in (
        ("LeftUpLeg", "Hips", "hip"), ("RightUpLeg", "Hips", "hip"), ("LeftLeg", "LeftUpLeg", "thigh"),
        ("RightLeg", "RightUpLeg", "thigh"), ("LeftFoot", "LeftLeg", "shin"), ("RightFoot", "RightLeg", "shin"),
        ("LeftForeArm", "LeftArm", "upper_arm"), ("RightForeArm", "RightArm", "upper_arm"),
        ("LeftHand", "LeftForeArm", "forearm"), ("RightHand", "RightForeArm", "forearm"),
        ("HeadTop", "Head", "head_top"),
    )
)

#: Spread of a rigid bone's length around its clip value in the calibration stage, metres.
_RIGID_SIGMA = 0.002

#: Spread of the free points around the network's body in the calibration stage, metres.
_POINT_SIGMA = 1.0

_RIGID_BONES = sorted({b for _, _, b in _RIGID_PAIRS})


def _calibrated(problem: _Problem, options: RefineOptions, deadline: float | None, free_cameras: bool = True,
                recalibrate: bool = False, principal: bool = False) -> _Problem:
    """The cameras and focal lengths estimated with the person as the calibration object.

    The body is relaxed to free 3D input joints per frame (near the network's body, rigid bones
    of one symmetric length each), which makes the cameras' problem well conditioned; the cameras,
    focal lengths and bone lengths found replace the problem's initial ones.  With
    ``free_cameras=False`` only the joints move; with ``recalibrate`` the problem's cameras come
    from an earlier calibration (on other frames, or static where a view moves), so the joints start
    from their triangulation through them rather than from the network's body.  Solved by
    Levenberg-Marquardt (:mod:`flex2anim.bundle`; a moving view has a pose per frame, smooth in time).
    With ``principal`` (a refit of an earlier calibration, with ``recalibrate``: a short schedule at
    small robust scales, :data:`_PRINCIPAL_STAGES`) each view's principal point is estimated too, and
    the returned problem's observations are re-centred on it (its ``principal``).
    """
    with torch.no_grad():
        body = body_points(problem.local0, problem.bones0)
        start = (body @ problem.root_rot0.transpose(-1, -2) + problem.root_pos0[:, None])[:, list(INPUT_INDICES)]
    cam_rot, cam_pos, focal, bones, points, precision, tie, centre = _bundle_adjusted(
        problem, start, options, deadline, free_cameras, recalibrate or not free_cameras, principal)
    with torch.no_grad():
        # The world root follows: each frame's network body aligned with the calibrated points.
        root_rot, root_pos = _align_bodies(body[:, list(INPUT_INDICES)], points, problem.weight.sum(0))
        local = _swing_to_points(problem.local0, bones, root_rot, root_pos, points)
    global0 = torch.as_tensor(root_frame_rotations(tensor_to_numpy(local)), dtype=local.dtype, device=local.device)
    calibrated = replace(problem, cam_rot0=cam_rot, cam_pos0=cam_pos, focal0=focal, bones0=bones, root_rot0=root_rot,
                         root_pos0=root_pos, points=points, point_tie=tie, precision=precision, local0=local,
                         global0=global0)
    if centre is not None:
        calibrated = replace(calibrated, uv=problem.uv - centre[:, None, None], principal=centre)
    return replace(calibrated, contacts=_measured_contacts(calibrated, options))


#: The input joints whose speeds tell whether each foot (left, right) is planted: the ankle (a heel
#: on the floor) and the big toe (the ball of the foot); either one still is enough.
FOOT_INPUTS: tuple[tuple[int, int], tuple[int, int]] = (
    (INPUT_JOINT_NAMES.index("left_ankle"), INPUT_JOINT_NAMES.index("left_big_toe")),
    (INPUT_JOINT_NAMES.index("right_ankle"), INPUT_JOINT_NAMES.index("right_big_toe")),
)

_PELVIS, _THORAX = INPUT_JOINT_NAMES.index("pelvis"), INPUT_JOINT_NAMES.index("thorax")


def _up_hint(problem: _Problem) -> np.ndarray:
    """``(3,)`` rough world up of a static rig: the bisector of the cameras' mean up (cameras stand
    roughly upright, but tilt towards the subject, and two views' tilts do not cancel) and the
    calibration-stage body's mean up while both feet are planted (:func:`flex2anim.floor.spine_up`;
    a standing body leans: a balance, a bow); the cameras' alone where the body gives none."""
    cameras = -tensor_to_numpy(problem.cam_rot0[:, 0, :, 1]).astype(np.float64).mean(0)
    cameras = cameras / np.linalg.norm(cameras)
    points = tensor_to_numpy(problem.points).astype(np.float64)
    body = spine_up(points[:, _PELVIS], points[:, _THORAX], tensor_to_numpy(problem.contacts).min(-1) >= 0.5)
    return cameras if body is None else (cameras + body) / np.linalg.norm(cameras + body)


def _measured_contacts(problem: _Problem, options: RefineOptions) -> torch.Tensor:
    """``(T, 2)`` the problem's contacts given the speeds and heights of its calibration-stage joints
    (:func:`flex2anim.contact_evidence.contacts_given_measurements`); each joint is as uncertain as the views leave its position
    (its tie's weakest direction, :func:`_point_tie`; its speed through the speed's smoothing); a
    foot's height is its big toe's above the floor through the resting toes
    (:func:`flex2anim.floor.heights_above_floor`, up hinted by :func:`_up_hint`; no heights where no
    floor is found).  Unchanged where a view moves (the world's drift is then not fixed well enough
    to tell a foot's speed)."""
    if problem.points is None or problem.point_tie is None or bool(problem.moving.any()) or problem.uv.shape[1] < 2:
        return problem.contacts
    feet = [i for foot in FOOT_INPUTS for i in foot]
    shape = (-1, len(FOOT_INPUTS), 2)
    points = tensor_to_numpy(problem.points[:, feet]).astype(np.float64)  # (T, 4, 3)
    weakest = tensor_to_numpy(torch.linalg.eigvalsh(problem.point_tie[:, feet].double())[..., 0])  # (T, 4), m^-2
    with np.errstate(divide="ignore", invalid="ignore"):
        spread = np.sqrt(options.point_tie_gain / np.maximum(weakest, 0.0))  # m, where the tie is the views'
    spread = np.where(np.isnan(spread), np.inf, spread).reshape(shape)  # a tie with no finite direction: no evidence
    speeds = foot_speeds(points, problem.fps)
    seen = (tensor_to_numpy(problem.weight[:, :, feet]) > 0).sum(0) >= 2
    speeds = np.where(seen, speeds, np.nan).reshape(shape)
    # Heights of the big toes (the ball of a planted foot is on the floor; an ankle's resting height
    # varies with how the foot is pitched) above the floor through the resting ones.
    toes = heights_above_floor(points.reshape(shape + (3,))[:, :, 1], (speeds[:, :, 1] < RESTING_SPEED)
                               & np.isfinite(spread[:, :, 1]), _up_hint(problem))
    heights = None if toes is None else np.stack([toes, toes], axis=-1)
    contacts = contacts_given_measurements(tensor_to_numpy(problem.contacts), speeds, speed_noise_gain(problem.fps) * spread,
                                           np.hypot(options.contact_sigma, FOOT_SPEED_NOISE), heights, spread)
    return torch.as_tensor(contacts, dtype=problem.contacts.dtype, device=problem.contacts.device)


#: Levenberg-Marquardt schedule of the calibration: robust scales, and steps per scale.
_BUNDLE_STAGES = 8

_BUNDLE_STEPS = 4

#: The static rig's refit with its principal points: stages, from this many times ``robust_end``.
_PRINCIPAL_STAGES = 2

_PRINCIPAL_ROBUST_START = 2.0

#: The same for the joints alone through calibrated cameras (a robust triangulation).
_TRIANGULATION_STAGES = 3

_TRIANGULATION_STEPS = 3


def _bundle_adjusted(problem: _Problem, start: torch.Tensor, options: RefineOptions, deadline: float | None,
                     free_cameras: bool, triangulate_start: bool, principal: bool = False
                     ) -> tuple[torch.Tensor, ...]:
    """Cameras and free joints by bundle adjustment: ``(cam_rot (K, 1 or T, 3, 3), cam_pos (K, 1 or T, 3),
    focal (K,), bones (NUM_BONES,), points (T, N, 3), each view's precision (K,) (:func:`_view_precision`),
    the body fit's tie to the points (T, N, 3, 3) (:func:`_point_tie`), the principal points (K, 2) or
    None)`` in the problem's dtype (a pose per frame where some view moves); with ``principal`` the
    principal points are estimated (offsets of ``problem.uv``'s centre)."""
    f64 = lambda x: x.detach().to(torch.float64)  # noqa: E731
    rigid = torch.tensor([(c, p, _RIGID_BONES.index(b)) for c, p, b in _RIGID_PAIRS], device=start.device)
    lengths = f64(problem.bones0[_RIGID_BONES])
    if triangulate_start:
        # Through calibrated cameras the joints start from their linear triangulation (the network's
        # body can be far off where its cameras were), where two views see them.
        start = torch.where(torch.isfinite(triangulated := _triangulated(problem)), triangulated, f64(start))
    views, frames = problem.uv.shape[:2]
    bundle = BundleProblem(
        uv=f64(problem.uv), weight=f64(problem.weight), points=f64(start), prior_points=f64(start),
        cam_rot=f64(problem.cam_rot0).expand(views, frames, 3, 3), cam_pos=f64(problem.cam_pos0).expand(views, frames, 3),
        focal=f64(problem.focal0), lengths=lengths, prior_lengths=lengths, prior_focal=f64(problem.focal0), pairs=rigid,
        moving=problem.moving.clone(), rate=problem.fps, **_pair_prior(problem, options),
        principal=torch.zeros(views, 2, dtype=torch.float64, device=start.device) if principal and free_cameras else None,
    )
    # A refit with the principal points starts from a calibration: a short schedule at small robust scales.
    refit = principal and free_cameras
    settings = BundleSettings(
        noise=options.noise_px, robust_start=_PRINCIPAL_ROBUST_START * options.robust_end if refit else options.robust_start,
        robust_end=options.robust_end,
        rigid_sigma=_RIGID_SIGMA, point_sigma=_POINT_SIGMA, bone_sigma=options.bone_sigma,
        # (The principal points' spread counts only where they are estimated; the settings want it positive.)
        focal_sigma=options.focal_prior_sigma, principal_sigma=options.principal_sigma or 1.0,
        camera_acceleration_sigma=options.camera_acceleration_sigma,
        pair_rotation_sigma=options.pair_rotation_sigma or 1.0,
        free_cameras=free_cameras, free_focal=not options.focal_fixed,
        stages=_PRINCIPAL_STAGES if refit else _BUNDLE_STAGES if free_cameras else _TRIANGULATION_STAGES,
        iterations=_BUNDLE_STEPS if free_cameras else _TRIANGULATION_STEPS,
    )
    solved = adjust(bundle, settings, deadline)
    solved = replace(solved, points=_agreed_points(solved, options))
    # The joints smoothed in time, each frame weighted by how well the views fix it, each view's
    # detections by the noise they showed (:func:`_view_precision`).
    noise_weight = _view_precision(squared_errors(solved).cpu().numpy(), solved.weight.cpu().numpy(), options)
    weighed = replace(solved, weight=solved.weight * torch.as_tensor(noise_weight, dtype=solved.weight.dtype,
                                                                     device=solved.weight.device)[:, None, None])
    information = point_information(weighed, settings, options.robust_end).cpu().numpy()
    spread = options.moving_point_acceleration_sigma if bool(problem.moving.any()) else options.point_acceleration_sigma
    smoothed = smooth_points(solved.points.cpu().numpy(), information, problem.fps, spread)
    solved = replace(solved, points=torch.as_tensor(smoothed, device=solved.points.device))
    dtype = problem.uv.dtype
    bones = problem.bones0.clone()
    bones[_RIGID_BONES] = solved.lengths.to(dtype)
    moving = problem.moving
    cam_rot = torch.where(moving[:, None, None, None], solved.cam_rot, solved.cam_rot[:, :1])
    cam_pos = torch.where(moving[:, None, None], solved.cam_pos, solved.cam_pos[:, :1])
    if not bool(moving.any()):
        cam_rot, cam_pos = cam_rot[:, :1], cam_pos[:, :1]
    # Each view's detections weighed by the noise they showed here (in the body fit too, and in the
    # tie's cap: a view that fits within little noise holds the joints more firmly), and what the
    # views then tell of each joint: how firmly the body fit is held to it.
    precision = torch.as_tensor(_view_precision(squared_errors(solved).cpu().numpy(), solved.weight.cpu().numpy(), options),
                                dtype=solved.weight.dtype, device=solved.weight.device)
    information = view_information(replace(solved, weight=solved.weight * precision[:, None, None]), settings, options.robust_end)
    tie = _point_tie(information, solved.weight * precision[:, None, None], options)
    centre = None if solved.principal is None else solved.principal.to(dtype)
    return (cam_rot.to(dtype), cam_pos.to(dtype), solved.focal.to(dtype), bones, solved.points.to(dtype), precision.to(dtype),
            tie.to(dtype), centre)


def _pair_prior(problem: _Problem, options: RefineOptions) -> dict[str, torch.Tensor]:
    """The bundle's view-pair rotation prior where some view moves: every pair with a moving view
    pulled towards the network's reading of their relative rotation in each frame (``Q_a Q_b^T``
    of the roots ``Q`` in the two cameras), weighted by both frames' reliability; empty where no
    view moves or the prior is off (``options.pair_rotation_sigma`` 0)."""
    pairs = _moving_pairs(tensor_to_numpy(problem.moving).astype(bool))
    if not options.pair_rotation_sigma or not pairs:
        return {}
    index = torch.as_tensor(pairs, device=problem.uv.device)
    a, b = index.unbind(-1)
    reliable = problem.net_reliable.double()
    return {"view_pairs": index, "pair_rotations": _relative_rotations(problem.net_root_cam.double(), index),
            "pair_weight": reliable[a] * reliable[b]}


def _moving_pairs(moving: np.ndarray, left_out: Sequence[int] = ()) -> list[tuple[int, int]]:
    """The pairs ``(a, b)``, ``a < b``, of views with at least one of ``(K,)`` ``moving``, neither in ``left_out``."""
    views = [k for k in range(len(moving)) if k not in left_out]
    return [(a, b) for i, a in enumerate(views) for b in views[i + 1:] if moving[a] or moving[b]]


def _relative_rotations(root_rotations: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """``(P, T, 3, 3)`` camera ``b`` in camera ``a``'s frame, ``Q_a Q_b^T``, from ``(K, T, 3, 3)`` roots
    ``Q`` in the cameras, for ``(P, 2)`` pairs."""
    a, b = pairs.unbind(-1)
    return root_rotations[a] @ root_rotations[b].transpose(-1, -2)


#: A view agrees with a joint's position when it sees it within this many noise spreads.
_AGREEMENT_NOISES = 4.0

#: A joint is moved to its consensus only this far away, metres (another solution, not a nudge)...
_AGREEMENT_JUMP = 0.15

#: ... and, where as many views agree on either, when the consensus is this much nearer its track.
_AGREEMENT_MARGIN = 0.05

#: Frames of the running median a joint's candidate positions are compared with (mirrored at the
#: clip's ends: repeating the end frame would make a wrong first or last frame its own track).
_AGREEMENT_WINDOW = 9


def _agreed_points(solved: BundleProblem, options: RefineOptions) -> torch.Tensor:
    """The bundle's ``(T, N, 3)`` joints, each replaced by its consensus triangulation
    (:func:`flex2anim.triangulation.consensus_triangulation` through the solved cameras) where more
    views agree on another position, or as many (two at least) on one nearer to the joint's track
    (its running median over :data:`_AGREEMENT_WINDOW` frames).

    A robust fit keeps the views it started nearest to: a detection far off in one view, whose ray
    happens to pass near another view's, can win over the right pair of views (a wrist 0.4 m off
    for a few frames, fitting two views while the third is rejected), or leave the joint fitting
    one view alone, held by its bones, where the two others agree elsewhere; the smoother then slides
    such a joint along that view's ray towards its neighbours, and the body fit follows it (a hand
    0.34 m off for one frame in a benchmark sample, ``benchmarks/refine_options.py --per-sample``)."""
    points = tensor_to_numpy(solved.points).copy()
    track = median_filter(points, size=(_AGREEMENT_WINDOW, 1, 1), mode="mirror")
    projections = _projections(solved.cam_rot, solved.cam_pos, solved.focal)
    uv, weight = tensor_to_numpy(solved.uv), tensor_to_numpy(solved.weight)
    threshold = _AGREEMENT_NOISES * options.noise_px
    seen = weight > 0
    fitted = seen & (reprojection_errors(points, uv, projections) <= threshold)
    # Only a joint that some view seeing it disagrees with, among three or more, has an alternative.
    frame, joint = np.nonzero((seen & ~fitted).any(0) & (seen.sum(0) >= 3))
    if not len(frame):
        return solved.points
    agreed, inliers = consensus_triangulation(uv[:, frame, joint, None], weight[:, frame, joint, None],
                                              projections[:, frame], threshold, track[frame, joint, None])
    agreed, inliers, fitted, there = agreed[:, 0], inliers[..., 0], fitted[:, frame, joint], points[frame, joint]
    count, fitted_count = inliers.sum(0), fitted.sum(0)
    nearer = (np.linalg.norm(agreed - track[frame, joint], axis=-1) + _AGREEMENT_MARGIN
              < np.linalg.norm(there - track[frame, joint], axis=-1))
    # More views agreeing (three at least: a pair's triangulation can be ill-conditioned where the
    # bundle's joint is held by its bones), or as many or more, two at least, and nearer to the track.
    switch = (np.isfinite(agreed).all(-1) & (inliers != fitted).any(0) & (np.linalg.norm(agreed - there, axis=-1) > _AGREEMENT_JUMP)
              & (((count >= 3) & (count > fitted_count)) | ((count >= 2) & (count >= fitted_count) & nearer)))
    points[frame[switch], joint[switch]] = agreed[switch]
    return torch.as_tensor(points, dtype=solved.points.dtype, device=solved.points.device)


def _point_tie(information: torch.Tensor, weight: torch.Tensor, options: RefineOptions) -> torch.Tensor:
    """``(T, N, 3, 3)`` how strongly the body fit is held to the calibration stage's joints, metres^-2:
    ``c / (point_tie_depth * noise_px)^2`` in every direction (``c`` the joint's mean over the views of
    the ``(K, T, N)`` ``weight``: confidence times the view's precision, ``(noise_px / s)^2`` with ``s``
    the noise it showed, :func:`_view_precision`), but
    at most ``point_tie_gain`` times what the views tell of the joint in that direction (the
    eigenvalues of its ``(T, N, 3, 3)`` view ``information``), so that where the views leave a
    direction open (two cameras facing each other: the depth between them), the network's body
    decides it, not a triangulation there is no evidence for."""
    eigenvalues, vectors = torch.linalg.eigh(information)
    cap = (weight.mean(0) / (options.point_tie_depth * options.noise_px) ** 2)[..., None]
    eigenvalues = torch.minimum(eigenvalues.clamp_min(0.0) * options.point_tie_gain, cap)
    return (vectors * eigenvalues[..., None, :]) @ vectors.transpose(-1, -2)


def _projections(cam_rot: torch.Tensor, cam_pos: torch.Tensor, focal: torch.Tensor) -> np.ndarray:
    """``(K, P, 3, 4)`` float64 projection matrices in image units (principal point at 0) of ``K``
    cameras with ``P`` poses each (``(K, P, 3, 3)`` world-from-camera, ``(K, P, 3)`` centres, ``(K,)`` focal)."""
    views, poses = cam_rot.shape[:2]
    return projection_matrices(tensor_to_numpy(cam_rot), tensor_to_numpy(cam_pos), np.repeat(tensor_to_numpy(focal)[:, None], poses, axis=1),
                               np.zeros((views, poses, 2)))


#: A joint's triangulation counts only where two views that see it look at it from directions this
#: many degrees apart: rays nearer parallel put it anywhere along them (the same video given twice
#: as two views: rays that meet at 10^11 m), and the network's body is the better start there.
_START_PARALLAX_DEG = 1.0


def _triangulated(problem: _Problem) -> torch.Tensor:
    """``(T, N, 3)`` float64 linear triangulation of the input joints through the problem's
    cameras (image units: the principal point at 0; NaN where fewer than two views see a joint or
    their rays meet at less than :data:`_START_PARALLAX_DEG`)."""
    points = triangulate(tensor_to_numpy(problem.uv), tensor_to_numpy(problem.weight),
                         _projections(problem.cam_rot0, problem.cam_pos0, problem.focal0), _START_PARALLAX_DEG)
    return torch.as_tensor(points, device=problem.uv.device)


#: Joints whose rotation is swung so that the named input point below them lies where the
#: calibration stage put it (parent-first).  Not the feet and the head: the toes and the head top are
#: the points layouts most often lack (COCO-17 has neither; BODY_25, MediaPipe and COCO-WholeBody no
#: head top), so one view may see them alone, which leaves their depth along its ray open, and a foot
#: swung at such a point put its toe 0.2-0.4 m off for a whole benchmark sample
#: (``benchmarks/refine_options.py --per-sample``); the body fit turns them from the network's reading.
_SWINGS: tuple[tuple[int, int], ...] = tuple(
    (JOINT_NAMES.index(joint), POINT_NAMES.index(target))
    for joint, target in (
        ("Spine", "Spine1"), ("Spine1", "Head"), ("Neck", "Head"),
        ("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot"),
        ("RightUpLeg", "RightLeg"), ("RightLeg", "RightFoot"),
        ("LeftShoulder", "LeftArm"), ("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
        ("RightShoulder", "RightArm"), ("RightArm", "RightForeArm"), ("RightForeArm", "RightHand"),
    )
)


def _swing_to_points(local: torch.Tensor, bones: torch.Tensor, root_rot: torch.Tensor, root_pos: torch.Tensor,
                     points: torch.Tensor, swings: tuple[tuple[int, int], ...] = _SWINGS) -> torch.Tensor:
    """The network's local rotations with each joint of ``swings`` swung by the smallest rotation
    that points it at its target among ``(T, N, 3)`` world input points (twist kept).

    Args:
        local: ``(T, J, 3, 3)``; bones: ``(NUM_BONES,)``; root_rot, root_pos: ``(T, 3, 3)``, ``(T, 3)``
            the world root; points: ``(T, N, 3)`` input joints in the world; swings: ``(joint, point)``
            pairs, parent-first.
    """
    network = local
    local = torch.cat([root_rot[:, None], local[:, 1:]], dim=1)
    offsets = bone_lengths_to_offsets(bones)
    targets = {point: i for i, point in enumerate(INPUT_INDICES)}
    for joint, target in swings:
        joints, global_rot = forward_kinematics(local, offsets[:NUM_JOINTS], PARENTS, root_pos)
        ends = end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[NUM_JOINTS:])
        position = torch.cat([joints + 0.0, ends], dim=1)
        swing = rotation_between(position[:, target] - position[:, joint], points[:, targets[target]] - position[:, joint])
        parent = PARENTS[joint]
        new = global_rot[:, parent].transpose(-1, -2) @ swing @ global_rot[:, joint]
        local = torch.cat([local[:, :joint], new[:, None], local[:, joint + 1:]], dim=1)
    return torch.cat([network[:, :1], local[:, 1:]], dim=1)


def _align_bodies(body: torch.Tensor, points: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per frame the rotation and translation taking root-frame ``(T, N, 3)`` body points onto
    ``(T, N, 3)`` points with ``(T, N)`` weights (Kabsch; the root sits at the body's origin)."""
    w = weight[..., None] + 1e-6
    mb = (w * body).sum(1) / w.sum(1)
    mp = (w * points).sum(1) / w.sum(1)
    cov = ((points - mp[:, None]) * w).transpose(1, 2) @ (body - mb[:, None])
    rotation = nearest_rotation(cov)
    return rotation, mp - (rotation @ mb[..., None])[..., 0]


def _epipolar_cameras(uv: np.ndarray, confidence: np.ndarray, focal: np.ndarray, reference: int, bones: np.ndarray,
                      threshold: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Static cameras from the 2D alone: each view's essential matrix with the reference view at the
    given focal lengths (:func:`flex2anim.epipolar.estimate_cameras`), scaled so that the limbs
    they triangulate have the network's lengths.

    Args:
        uv: ``(K, T, N, 2)`` image units; confidence: ``(K, T, N)``; focal: ``(K,)`` image units;
            bones: ``(NUM_BONES,)`` metres; threshold: RANSAC inlier distance, image units.

    Returns:
        ``((K, 3, 3) world-from-camera, (K, 3) centres)`` in the reference camera's frame, or
        ``None`` where the views share too few keypoints or the scale is undefined.
    """
    views = len(uv)
    order = [reference] + [k for k in range(views) if k != reference]
    keypoints = np.concatenate([uv, confidence[..., None]], axis=-1)[order]
    try:
        cams = estimate_cameras(keypoints, focal[order], np.zeros((views, 2)), np.random.default_rng(0),
                                threshold_px=threshold)
    except ValueError:
        return None
    normalised = uv[order] / focal[order][:, None, None, None]
    points = triangulate(normalised, confidence[order], cams.projections()[:, None])
    child, parent, bone = (list(column) for column in zip(*_RIGID_PAIRS))
    lengths = np.linalg.norm(points[:, child] - points[:, parent], axis=-1)
    ratio = np.asarray(bones, dtype=np.float64)[bone] / lengths
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    if ratio.size == 0:
        return None
    scale = float(np.median(ratio))
    rotations = np.empty((views, 3, 3))
    centres = np.empty((views, 3))
    rotations[order] = np.swapaxes(cams.cam_from_ref, -1, -2)
    centres[order] = -(rotations[order] @ cams.translations[..., None])[..., 0] * scale
    return rotations, centres


def _calibration_cost(problem: _Problem, options: RefineOptions) -> float:
    """The robust reprojection cost of a calibration stage's joints at the final robust scale, plus
    (where a view moves) the view pairs' rotation prior in the same units (:func:`_pair_prior`)."""
    squared = torch.as_tensor(_point_residuals(problem))
    total = float((problem.weight.double().cpu() * geman_mcclure(squared, options.robust_end)).sum())
    pairs = _pair_prior(problem, options)
    if pairs:
        rotations = problem.cam_rot0.double().expand(-1, problem.uv.shape[1], 3, 3)
        total += float(pair_cost(rotations, **pairs)) * (options.noise_px / options.pair_rotation_sigma) ** 2
    return total


def _point_residuals(problem: _Problem) -> np.ndarray:
    """``(K, T, N)`` squared reprojection errors (image units) of the calibration stage's joints."""
    with torch.no_grad():
        uv = project(world_to_camera(problem.points[None], problem.cam_rot0, problem.cam_pos0), problem.focal0[:, None])
        return tensor_to_numpy(((uv - problem.uv) ** 2).sum(-1))


#: Least per-view noise the body fit assumes, as a share of ``noise_px`` (exact 2D is not weighed infinitely).
_NOISE_FLOOR = 0.5


def _view_precision(squared: np.ndarray, weight: np.ndarray, options: RefineOptions) -> np.ndarray:
    """``(K,)`` each view's data weight: ``(noise_px / s_k)^2`` with ``s_k`` the view's median
    reprojection error (image units, at least :data:`_NOISE_FLOOR` ``noise_px``) of ``(K, T, N)``
    ``squared`` errors where the ``(K, T, N)`` ``weight`` is positive, so that a noisy view counts less
    against the priors and the other views."""
    spread = _medians_px(squared, weight, np.ones(len(squared)))
    spread = np.maximum(np.nan_to_num(spread, nan=options.noise_px), _NOISE_FLOOR * options.noise_px)
    return (options.noise_px / spread) ** 2

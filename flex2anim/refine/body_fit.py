"""The body fit: the shared rotations, the bone lengths and the world root fitted through the
calibrated cameras by Adam, and the smoothing of its output.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np
import torch

from flex2anim.arrays import tensor_to_numpy
from flex2anim.bundle import geman_mcclure, smooth_points
from flex2anim.camera import cameras_to_root_tracks, project, world_to_camera
from flex2anim.kinematics import end_site_positions, global_rotations_to_positions
from flex2anim.rotations import rotvec_to_matrix
from flex2anim.skeleton import (
    BONE_NAMES, END_SITE_PARENTS, FOOT_JOINTS, INPUT_INDICES, INPUT_POINTS, JOINT_NAMES, NUM_BONES, NUM_JOINTS, PARENTS, POINT_NAMES, bone_lengths_to_offsets,
)
from flex2anim.refine.body import body_points
from flex2anim.refine.options import NetworkAnswer, RefineOptions
from flex2anim.refine.problem import _medians_px, _Problem
from flex2anim.refine.calibration import FOOT_INPUTS, _align_bodies, _swing_to_points, _SWINGS


#: Knot spacing of the body fit's coarse corrections, frames, and the share of a knot's value they
#: add (:class:`_Parameters`).
COARSE_STRIDE = 8

COARSE_SCALE = 0.25

#: Bones whose lengths the input joints fix only together (no input joint between them: the toe
#: base, the neck, the shoulder): the body fit gives each such chain one length correction, so the
#: views set the chain's length and the network's answer keeps the split.
_JOINTLY_SEEN_BONES = (("foot", "toe"), ("neck", "head"), ("collar_root", "collar"))

#: For each bone, the bone whose length correction it takes (its own, or its chain's first).
_BONE_CORRECTION = torch.as_tensor([next((BONE_NAMES.index(g[0]) for g in _JOINTLY_SEEN_BONES if name in g), b)
                                    for b, name in enumerate(BONE_NAMES)])


def _hat_basis(frames: int, stride: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """``(frames, C)`` linear interpolation in time from ``C`` knots every ``stride`` frames (the last
    frame a knot too): column ``c`` is the hat function of knot ``c``."""
    knots = np.unique(np.r_[np.arange(0, frames, stride), frames - 1])
    basis = np.stack([np.interp(np.arange(frames), knots, unit) for unit in np.eye(len(knots))], axis=1)
    return torch.as_tensor(basis, dtype=dtype, device=device)


class _Parameters(torch.nn.Module):
    """The free variables: corrections of every initial value.

    Each per-frame correction (joint rotations, root rotation and position) is its own value plus a
    linear interpolation of values at knots every :data:`COARSE_STRIDE` frames, times
    :data:`COARSE_SCALE`. The objective is the same, but first-order steps then move its slow, smooth
    modes (neighbouring frames are coupled by the acceleration prior, and plain per-frame steps
    diffuse a correction along the clip a frame at a time) far faster: on the shipped example 120
    Adam steps reach the objective about 220 plain ones do. At full scale (a knot's step as large as
    a frame's) they reach a little more, but the smooth modes then take double steps and overshoot:
    in the 24-frame clip of ``test_one_view_the_network_misread_does_not_reject_a_fit_the_views_agree_on``
    a root rotation was 3.2 degrees off in one frame after 120 steps (1.5 converged).
    """

    def __init__(self, problem: _Problem) -> None:
        super().__init__()
        frames, joints = problem.local0.shape[:2]
        dtype, device = problem.uv.dtype, problem.uv.device
        zeros = lambda *shape: torch.nn.Parameter(torch.zeros(*shape, dtype=dtype, device=device))  # noqa: E731
        self.local_fine = zeros(frames, joints - 1, 3)
        self.bones = zeros(NUM_BONES)
        self.root_rot_fine = zeros(frames, 3)
        self.root_pos_fine = zeros(frames, 3)
        self.basis = _hat_basis(frames, COARSE_STRIDE, dtype, device)
        self.coarse = zeros(self.basis.shape[1], 3 * joints + 3)
        self.bone_correction = _BONE_CORRECTION.to(device)

    def corrections(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(local (T, J - 1, 3), root rotation (T, 3), root position (T, 3))`` axis-angle and metre
        corrections, fine plus coarse."""
        smooth = self.basis @ self.coarse * COARSE_SCALE
        frames = smooth.shape[0]
        return (self.local_fine + smooth[:, :-6].reshape(frames, -1, 3), self.root_rot_fine + smooth[:, -6:-3],
                self.root_pos_fine + smooth[:, -3:])

    def bone_corrections(self) -> torch.Tensor:
        """``(NUM_BONES,)`` log length corrections (a chain the views see only together shares one,
        :data:`_JOINTLY_SEEN_BONES`)."""
        return self.bones[self.bone_correction]


def _state(params: _Parameters, problem: _Problem) -> dict[str, torch.Tensor]:
    """The current rotations, lengths and points, and the (calibrated, fixed) cameras."""
    # Corrections of each joint's rotation in the root frame (better conditioned than local corrections,
    # which swing a whole limb); the local rotations follow as parent^T @ joint.
    local_fix, root_rot_fix, root_pos_fix = params.corrections()
    eye = torch.eye(3, dtype=problem.uv.dtype, device=problem.uv.device).expand(problem.global0.shape[0], 1, 3, 3)
    global_rot = torch.cat([eye, problem.global0[:, 1:] @ rotvec_to_matrix(local_fix)], dim=1)
    parents = global_rot.index_select(1, torch.as_tensor(PARENTS[1:], device=global_rot.device))
    local = torch.cat([problem.local0[:, :1], parents.transpose(-1, -2) @ global_rot[:, 1:]], dim=1)
    # No gauge on the lengths: the calibrated cameras fix the scale (the calibration stage kept the
    # body's size), and a bone the views do not see keeps its start through the prior.
    bones = problem.bones0 * torch.exp(params.bone_corrections())
    root_rot = problem.root_rot0 @ rotvec_to_matrix(root_rot_fix)
    root_pos = problem.root_pos0 + root_pos_fix
    # The root-frame points straight from the root-frame rotations (what body_points(local, bones) gives).
    offsets = bone_lengths_to_offsets(bones)
    joints = global_rotations_to_positions(global_rot, offsets[:NUM_JOINTS], PARENTS)
    body = torch.cat([joints, end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[NUM_JOINTS:])], dim=-2)
    world = body @ root_rot.transpose(-1, -2) + root_pos[:, None]
    inputs = world.index_select(1, torch.as_tensor(INPUT_INDICES, device=world.device))
    return {"local": local, "bones": bones, "root_rot": root_rot, "root_pos": root_pos, "cam_rot": problem.cam_rot0,
            "cam_pos": problem.cam_pos0, "focal": problem.focal0, "world": world, "inputs": inputs,
            "root_rot_fix": root_rot_fix, "root_pos_fix": root_pos_fix}


def _reprojection(state: dict[str, torch.Tensor], problem: _Problem) -> torch.Tensor:
    """``(K, T, N)`` squared reprojection errors, image units squared."""
    inputs, cam_rot, cam_pos = state["inputs"], state["cam_rot"], state["cam_pos"]
    if cam_rot.shape[1] == 1:
        # Static cameras: every frame's joints as one point set per view (one product per view, not
        # one per view and frame).
        in_cam = world_to_camera(inputs.reshape(1, -1, 3), cam_rot, cam_pos).reshape((len(cam_rot),) + inputs.shape)
    else:
        in_cam = world_to_camera(inputs[None], cam_rot, cam_pos)
    uv = project(in_cam, state["focal"][:, None])
    return ((uv - problem.uv) ** 2).sum(-1)


def _objective(params: _Parameters, problem: _Problem, options: RefineOptions, robust: float) -> torch.Tensor:
    """The MAP objective per frame (squared normalised errors, and the Cauchy acceleration penalty,
    summed and divided by ``T``)."""
    frames = problem.uv.shape[1]
    state = _state(params, problem)
    noise2 = options.noise_px**2
    weight = problem.weight if problem.precision is None else problem.weight * problem.precision[:, None, None]
    data = (weight * geman_mcclure(_reprojection(state, problem), robust)).sum() / noise2
    # The network's answer as the prior.
    root_cam = state["cam_rot"].transpose(-1, -2) @ state["root_rot"][None]
    root_dev = ((root_cam - problem.net_root_cam) ** 2).sum((-1, -2)) / 2.0  # ~ angle^2
    prior = (problem.net_reliable * root_dev).sum() / options.root_rotation_sigma**2
    prior = prior + ((state["local"][:, 1:] - problem.local0[:, 1:]) ** 2).sum() / 2.0 / options.rotation_sigma**2
    prior = prior + (params.bone_corrections() ** 2).sum() / options.bone_sigma**2
    # Smoothness (accelerations in units per second^2).
    rate2 = problem.fps**2
    accel = state["world"].diff(n=2, dim=0) * rate2
    # A Cauchy penalty: quadratic for small accelerations (jitter), logarithmic for large ones (a
    # swing or an impact is not smoothed away).
    prior = prior + torch.log1p((accel**2).sum(-1) / options.acceleration_sigma**2).sum()
    if not bool(problem.moving.any()):
        feet = state["world"][:, list(FOOT_JOINTS)]
        speed2 = ((feet[1:] - feet[:-1]) ** 2).sum(-1) * rate2
        contact = torch.minimum(problem.contacts[1:], problem.contacts[:-1])
        prior = prior + (contact * speed2).sum() / options.contact_sigma**2
    if problem.points is not None:
        # Stay near the calibration stage's joints (a triangulation through the estimated cameras),
        # as far as the views fixed them (:func:`_point_tie`).
        near = state["inputs"] - problem.points
        prior = prior + torch.einsum("tni,tnij,tnj->", near, problem.point_tie, near)
    # The gauge: the world root on average where it started.
    gauge = (state["root_rot_fix"].mean(0) ** 2).sum() + (state["root_pos_fix"].mean(0) ** 2).sum()
    return (data + prior) / frames + 1e3 * gauge


def _adam(params: _Parameters, names: Sequence[str], steps: int, loss_at: Callable[[float], torch.Tensor],
          learning_rate: float, deadline: float | None) -> None:
    """``steps`` Adam steps (Kingma & Ba 2015: betas 0.9, 0.999, eps 1e-8, bias-corrected) on the
    named parameters of ``loss_at(fraction done)``; the step size is constant for the first 70 % and
    falls linearly to 5 % of it by the end (Adam jitters at its step size around a minimum).

    Written out rather than ``torch.optim.Adam``: that one loads ``torch._dynamo`` on its first
    step, about a second of every ``run``.
    """
    tensors = [getattr(params, n) for n in names]
    first = [torch.zeros_like(t) for t in tensors]
    second = [torch.zeros_like(t) for t in tensors]
    beta1, beta2 = 0.9, 0.999
    for step in range(steps):
        if deadline is not None and time.perf_counter() > deadline:
            return
        fraction = step / max(steps - 1, 1)
        rate = learning_rate * (1.0 if fraction < 0.7 else 1.0 - 0.95 * (fraction - 0.7) / 0.3)
        for t in tensors:
            t.grad = None
        loss_at(fraction).backward()
        with torch.no_grad():
            for t, m, v in zip(tensors, first, second):
                m.mul_(beta1).add_(t.grad, alpha=1.0 - beta1)
                v.mul_(beta2).addcmul_(t.grad, t.grad, value=1.0 - beta2)
                denom = (v / (1.0 - beta2 ** (step + 1))).sqrt_().add_(1e-8)
                t.addcdiv_(m, denom, value=-rate / (1.0 - beta1 ** (step + 1)))


def _optimise(problem: _Problem, options: RefineOptions, deadline: float | None, free_bones: bool = True) -> _Parameters:
    """Adam through the calibrated cameras on the body (its bones when ``free_bones``) and the root,
    with the robust scale annealed geometrically from ``robust_start`` to ``robust_end`` (the swing
    to the calibrated joints has already put the root in place: a root-only warm-up changed nothing)."""
    params = _Parameters(problem)
    free = [n for n, _ in params.named_parameters() if free_bones or n != "bones"]
    start, end = options.robust_start, options.robust_end
    _adam(params, free, options.iterations, lambda f: _objective(params, problem, options, start * (end / start) ** f),
          options.learning_rate, deadline)
    return params


def _fit_body(problem: _Problem, options: RefineOptions, deadline: float | None, moving: np.ndarray,
              free_bones: bool) -> dict[str, np.ndarray]:
    """The body fitted through the calibrated cameras (bones too when ``free_bones``: one window per
    clip); the window's results as numpy arrays."""
    frames = problem.uv.shape[1]
    # The cameras and focal lengths come from the calibration stage (or an earlier pass), and each
    # view's precision: its detections are weighed by the noise they showed there.
    params = _optimise(problem, options, deadline, free_bones=free_bones)
    with torch.no_grad():
        state = _state(params, problem)
        squared = tensor_to_numpy(_reprojection(state, problem))
        state["local"], state["root_rot"], state["root_pos"] = _smoothed_output(state, problem, options)
        cam_rot_out = tensor_to_numpy(state["cam_rot"])
        cam_pos_out = tensor_to_numpy(state["cam_pos"])
        root_rot = tensor_to_numpy(state["root_rot"])
        root_pos = tensor_to_numpy(state["root_pos"])
    full_rot = np.broadcast_to(cam_rot_out, (len(moving), frames, 3, 3))
    full_pos = np.broadcast_to(cam_pos_out, (len(moving), frames, 3))
    root_rot_cam, root_pos_cam = cameras_to_root_tracks(full_rot, full_pos, root_rot[None], root_pos[None])
    return {
        "local": tensor_to_numpy(state["local"]), "bones": tensor_to_numpy(state["bones"]),
        "focal": tensor_to_numpy(state["focal"]), "cam_rot": cam_rot_out, "cam_pos": cam_pos_out,
        "root_rot_cam": root_rot_cam, "root_pos_cam": root_pos_cam, "squared": squared,
        "contacts": tensor_to_numpy(problem.contacts),
    }


#: The output smoother's swings: :data:`_SWINGS`, the head at its top and the feet at their big toes.
#: Its targets are the body fit's own joints smoothed, not a triangulation, so points one view alone
#: sees are safe to follow. Unswung, the head top kept its jitter (acceleration error 2.58 -> 2.51 noisy
#: static, 3.25 -> 3.15 noisy moving, seed 0), and a planted toe turned about its ankle with every change
#: the smoother made above it (foot skate 0.28 -> 0.24 and 0.31 -> 0.26 cm/frame, noisy static seeds 0, 1;
#: toe error +0.2 and 0.0 mm).
_OUTPUT_SWINGS: tuple[tuple[int, int], ...] = _SWINGS + tuple(
    (JOINT_NAMES.index(joint), POINT_NAMES.index(target))
    for joint, target in (("Head", "HeadTop"), ("LeftFoot", "LeftToeEnd"), ("RightFoot", "RightToeEnd"))
)

#: The input joints rigid with the root (their root-frame places depend on the bone lengths alone):
#: the hips, both hip joints and the spine's base, not on one line; indices into ``INPUT_POINTS``.
_ROOT_RIGID: tuple[int, ...] = tuple(INPUT_POINTS.index(n) for n in ("Hips", "RightUpLeg", "LeftUpLeg", "Spine"))

#: Spread of a fitted joint around itself in the output smoother where the views tell nothing of it, metres.
_OUTPUT_KEEP_SIGMA = 0.05

#: ... and of a foot's ankle and big toe, times the foot's contact probability, metres (static rigs).
_OUTPUT_CONTACT_SIGMA = 0.005


def _smoothed_output(state: dict[str, torch.Tensor], problem: _Problem,
                     options: RefineOptions) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(local (T, J, 3, 3), root rotation (T, 3, 3), root position (T, 3))``: the body fit's answer
    with its input joints smoothed in time.

    The body fit reads the 2D again beside its tie to the calibration stage's smoothed joints, and
    lets their noise back in: on noisy 2D a Gaussian filter of its joints lowered both the joint and
    the acceleration errors. So the fitted input joints go through the calibration stage's smoother
    (:func:`flex2anim.bundle.smooth_points`) once more, each held by its tie to the views
    (:func:`_point_tie`; at least ``1 / _OUTPUT_KEEP_SIGMA^2`` in every direction; a static rig's
    planted feet ``contact / _OUTPUT_CONTACT_SIGMA^2`` more, so the smoother does not undo the body
    fit's no-slide prior: foot skate 0.28 -> 0.26 cm/frame on noisy static samples) against
    accelerations of spread ``options.output_acceleration_sigma``. The root follows the smoothed
    joints rigid with it (:data:`_ROOT_RIGID`, Kabsch): kept, its rotation's jitter turned the whole
    body in the camera frames (acceleration error 3.02 -> 2.58 mm/frame^2 noisy static, 3.87 -> 3.25
    noisy moving, seed 0). Then the limbs, the head and the feet are swung onto the smoothed joints
    (:func:`_swing_to_points`, :data:`_OUTPUT_SWINGS`; twists and bones kept). Unchanged when the
    spread is 0, the window has fewer than 3 frames or no tie.
    """
    local, root_rot, root_pos = state["local"], state["root_rot"], state["root_pos"]
    if options.output_acceleration_sigma <= 0 or problem.point_tie is None or local.shape[0] < 3:
        return local, root_rot, root_pos
    inputs = tensor_to_numpy(state["inputs"]).astype(np.float64)
    hold = tensor_to_numpy(problem.point_tie).astype(np.float64) + np.eye(3) / _OUTPUT_KEEP_SIGMA**2
    if not bool(problem.moving.any()):
        # A planted foot stays where the body fit's contact prior put it (a static rig's only).
        contacts = tensor_to_numpy(problem.contacts).astype(np.float64)
        for foot, joints in enumerate(FOOT_INPUTS):
            hold[:, list(joints)] += contacts[:, foot, None, None, None] * np.eye(3) / _OUTPUT_CONTACT_SIGMA**2
    smoothed = smooth_points(inputs, hold, problem.fps, options.output_acceleration_sigma)
    targets = torch.as_tensor(smoothed, dtype=local.dtype, device=local.device)
    rigid = targets[:, list(_ROOT_RIGID)]
    # Rigid with the root: their root-frame places are the same in every frame.
    body = body_points(local[:1], state["bones"])[:, [INPUT_INDICES[i] for i in _ROOT_RIGID]].expand_as(rigid)
    root_rot, root_pos = _align_bodies(body, rigid, torch.ones(rigid.shape[:2], dtype=rigid.dtype, device=rigid.device))
    return _swing_to_points(local, state["bones"], root_rot, root_pos, targets, _OUTPUT_SWINGS), root_rot, root_pos


def _squared_from_tracks(local: np.ndarray, bones: np.ndarray, root_rot_cam: np.ndarray, root_pos_cam: np.ndarray,
                         focal: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """``(K, T, N)`` squared reprojection errors of a body seen through per-view root tracks (in chunks
    of :data:`_CHUNK` frames: bounded memory on long clips)."""
    out = np.empty(uv.shape[:-1])
    focal = np.asarray(focal, dtype=np.float64)[:, None]
    for start in range(0, uv.shape[1], _CHUNK):
        part = slice(start, start + _CHUNK)
        with torch.no_grad():
            body = body_points(torch.as_tensor(local[part], dtype=torch.float64),
                               torch.as_tensor(bones, dtype=torch.float64)).numpy()[:, list(INPUT_INDICES)]
        in_cam = np.einsum("ktij,tpj->ktpi", root_rot_cam[:, part], body) + root_pos_cam[:, part, None]
        out[:, part] = ((project(in_cam, focal) - uv[:, part]) ** 2).sum(-1)
    return out


#: Frames per chunk of the whole-clip reprojection errors.
_CHUNK = 4096


def _raw_reprojection(answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray,
                      focal: np.ndarray) -> np.ndarray:
    """``(K,)`` median reprojection error of the network's answer, each view through its own root track, pixels."""
    squared = _squared_from_tracks(answer.local_rotations.astype(np.float64), answer.bone_lengths.astype(np.float64),
                                   answer.root_rotations.astype(np.float64), answer.root_positions.astype(np.float64),
                                   focal, uv)
    return _medians_px(squared, confidence, pixel_scale)

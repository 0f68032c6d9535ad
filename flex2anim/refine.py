"""Self-calibrating multi-view refinement: the network's answer as the start, every view's 2D keypoints
as the evidence.

The network predicts a body shared by all views (local joint rotations, one symmetric set of bone
lengths) and, per view, the root as that camera sees it.  From these, this module builds a small
bundle adjustment in which the person is the calibration object:

* **Parameters**: the shared local joint rotations of every frame; the symmetric bone lengths (one
  set per clip; the calibration stage holds the measured bones' length-weighted mean: absolute
  scale is not observable without calibration, so the network's body size is kept); the world root
  trajectory (rotation, position); per view a camera (world-from-camera rotation and centre; one
  pose for a *static* view, one per frame for a *moving* view), a focal length in image units
  (fixed when given) and, where every view is static, a principal point.  Rotations are parametrised as
  axis-angle corrections ``R = R_0 exp([delta])`` of their initial values.
* **Objective** (a MAP estimate; every term is a squared error divided by its expected spread,
  but for the joints' accelerations, which have a Cauchy penalty so that a real swing is not
  smoothed away): confidence-weighted robust (Geman-McClure) reprojection error of all input joints
  in all views, perspective projection in image units; priors keeping the joint rotations, the
  per-view root rotations and the bone lengths near the network's; the focal lengths near their
  prior; joint and camera accelerations small; feet with a high contact probability not sliding
  (static rigs only; the contacts are first checked against the calibration stage's joints: a foot
  they show moving loses its contact, so a network that reads a swinging foot as planted does not pin
  it, and one they show resting on the floor gains the contact the network missed:
  :func:`flex2anim.contact_evidence.contacts_given_measurements`).
* **Stages**: the cameras are calibrated first with the body relaxed to free joints held together by
  rigid bones (Levenberg-Marquardt, :mod:`flex2anim.bundle`; a moving view has a pose per frame), from
  two starts — the network's relative cameras, and the essential matrices of the 2D alone
  (:mod:`flex2anim.epipolar`) — keeping the one that explains the 2D better (where views may move,
  with them moving, on a probe window); the joints are smoothed in time; ``auto`` views are let move
  where per-frame cameras explain them clearly better on the probe window; a static rig is refitted
  with its principal points; then the body (rotations, bones, root) is fitted through the calibrated
  cameras by Adam, and its joints are smoothed in time once more (the body fit's own 2D term lets
  the noise back in).
* **Robustness**: the robust scale is annealed from large to small (graduated non-convexity); a view
  whose residual stays far above the others' is flagged and down-weighted; the result is kept only if
  it explains the 2D better than the network's own answer and its body faces the cameras roughly as
  the network read them (a mirror-image fit explains the 2D as well), else the network's answer is returned.

World frame of the result: the reference view's camera frame as the network saw it at the start
(x right, y down, z forward, metres); :mod:`flex2anim.world` levels it afterwards.  The refined body
and the refined cameras come back as per-view root tracks, the network's output format, so the rest of
the pipeline is the same with or without refinement.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence, TypeVar

import numpy as np
import torch
from scipy.ndimage import median_filter
from threadpoolctl import threadpool_limits

from flex2anim.arrays import tensor_to_numpy
from flex2anim.bundle import (
    BundleProblem, BundleSettings, adjust, geman_mcclure, pair_cost, point_information, smooth_points, squared_errors,
    view_information,
)
from flex2anim.camera import cameras_to_root_tracks, project, root_tracks_to_cameras, world_to_camera
from flex2anim.cleanup import foot_speeds
from flex2anim.contact_evidence import (
    FOOT_SPEED_NOISE, RESTING_SPEED, contacts_given_measurements, speed_noise_gain,
)
from flex2anim.epipolar import estimate_cameras
from flex2anim.errors import InputError
from flex2anim.floor import heights_above_floor, spine_up
from flex2anim.kinematics import end_site_positions, forward_kinematics, global_rotations_to_positions, rest_height
from flex2anim.rotations import procrustes_align, rotation_angle_deg, rotation_between, rotvec_to_matrix
from flex2anim.triangulation import consensus_triangulation, projection_matrices, reprojection_errors, triangulate
from flex2anim.skeleton import (
    BONE_NAMES, END_SITE_PARENTS, FOOT_JOINTS, INPUT_INDICES, INPUT_JOINT_NAMES, INPUT_POINTS, JOINT_NAMES, NUM_BONES,
    NUM_JOINTS, PARENTS, POINT_NAMES, TYPICAL_BODY_HEIGHT, Skeleton, bone_lengths_to_offsets,
)

RIGS = ("auto", "static", "moving")


@dataclass(frozen=True)
class RefineOptions:
    """Settings of :func:`refine`.

    Attributes:
        rig: ``"auto"``, ``"static"`` or ``"moving"``, one for all views or one per view.
        iterations: Adam steps of the body fit.
        calibration_frames: static rigs are calibrated on at most this many frames spread over the clip.
        time_budget: stop early after this many seconds (``None``: no limit).
        focal_fixed: focal lengths are held at their initial value (the user gave them).
        focal_prior_sigma: spread of the focal prior, in log units.
        principal_sigma: spread of each view's principal point around the image centre, image units
            (0.01 = ~19 px at 1920); 0 holds them at the centre. They are estimated where every view
            comes out static (a static fit of a moving view would take its motion for an offset, and
            the other views' with it) and there are :data:`MIN_PRINCIPAL_VIEWS` views or more, by
            calibrating the rig once more with them.
        noise_px: expected 2D detection noise, in image units of the long side (0.005 = ~10 px at 1920).
        robust_start, robust_end: the Geman-McClure scale at the start and the end of the annealing,
            image units.
        rotation_sigma: spread of the joint rotations around the network's, radians.
        root_rotation_sigma: spread of each view's root rotation around the network's, radians.
        bone_sigma: spread of the bone lengths around the network's, log units.
        acceleration_sigma: scale of the body fit's Cauchy penalty ``log(1 + |a|^2 / sigma^2)`` on
            each joint's acceleration ``a``, metres / s^2.
        output_acceleration_sigma: joint acceleration spread of the Gaussian smoother the body fit's
            joints go through at the end, metres / s^2 (0: none; see :func:`_smoothed_output`).
        point_acceleration_sigma: joint acceleration spread of the Gaussian smoother of the
            calibration stage's joints (which the body fit is then drawn to), metres / s^2, where no
            view moves.
        moving_point_acceleration_sigma: the same where a view moves (the joints then carry the
            jitter of the cameras' per-frame poses as well as the detections').
        camera_acceleration_sigma: moving cameras' centre acceleration spread, metres / s^2 (rotation:
            the same number in radians / s^2).
        pair_rotation_sigma: where a view moves, the calibration holds each pair of views with a moving
            one near the network's reading of their relative rotation, frame by frame, with this spread
            in radians (0: not held). A camera posed per frame can fit noisy 2D as well from a wrong
            basin as from the right one; the network's reading (10-30 degrees off) tells them apart.
        contact_sigma: foot speed spread in contact, metres / s.
        point_tie_depth: the fitted body's joints are held to the calibration stage's as far as each
            view's 2D noise places a point this far (metres) from a camera of focal length 1 (image
            units): a spread of ``point_tie_depth * s`` metres for a joint a view sees with full
            confidence, ``s`` the median reprojection error the view showed in the calibration (at least
            half of ``noise_px``, :func:`_view_precision`: 6.25 mm at the defaults). Less confident
            joints, and noisier views, hold more loosely.
        point_tie_gain: that tie is at most this many times what the views tell of the joint in each
            direction (their information matrix): looser along a direction they hardly see.
        bad_view_ratio: a view whose median residual is this many times the other views' is flagged.
        max_root_deviation_deg: the result is rejected when its body, seen from the cameras, is turned
            by more than this from the network's reading of the views (median over frames, then over
            views; the network's own error per view is 10-30 degrees, 50 in a hard view): a mirror-image
            or depth-reversed fit can explain the 2D as well as the right one, and turns the body away
            from the network's reading in every view, not in one.
        two_view_root_deviation_deg: the same limit where the clip has two views: their 2D fixes their
            relative geometry only up to a fundamental matrix, so a wrong pair of cameras fits them both
            more easily and the network's reading weighs more; the top of the network's own error
            (2 noisy moving views, seeds 0-2: 68.2, 69.9, 92.5 -> 68.2, 69.9, 80.1 mm; an exact 2-view
            fit that helps turned 25-30 degrees; the real trial's pairs at most 15).
        two_view_moving_fit: where the clip has two views and one of them moves, the result is kept only
            if its median reprojection error is at most this share of the expected noise (``noise_px``):
            one camera posed per frame against one other view fits noisy 2D within its noise from a
            wrong pair of cameras as well as from the right one (52 noisy moving synthetic samples: the
            11 such fits kept lost 11.7 mm on average against the network, 8 of them worse, all at 0.7
            noise or more), while precise 2D pins them (exact 2D: 22 of 27 better, all but 5 within half
            the noise).
        max_pair_deviation_deg: where a view moves, the result is rejected when a pair of views (one
            moving) is turned relative to each other by more than this from the network's reading
            (median over frames): a camera posed per frame lets a wrong solution fit the 2D within its
            noise (over 52 + 31 synthetic samples, seed 0, every fit 45 degrees or more from the reading
            relative to view 0 was worse than the network's answer; with ``pair_rotation_sigma`` 0 it
            refused one good fit of the page's samples, where the network was 115 mm off).
        max_pose_change_mm: the result is rejected when its body's pose differs from the network's
            by more than this (mean joint distance, each frame aligned by a similarity), or by more
            than ``pose_change_gain`` times the network's own 2D misfit at the body where that is
            larger: the fits that help move the pose 20-90 mm (most on real footage, where the
            network is worst); one that moves it much further has more likely found a wrong set of
            cameras than the right pose.
        pose_change_gain: see ``max_pose_change_mm``.
        accept_ratio: the result is kept only if its median reprojection error is at most this share
            of the network's own (or within ``noise_px``).
        chunk_frames: longest window optimised at once; longer clips go in overlapping windows.
        overlap_frames: frames shared by neighbouring windows (blended).
        learning_rate: Adam step size (radians, metres, log units).
        body_height: the T-pose height (toes to head top, metres) the result is scaled to, its
            bones, root tracks and cameras together (``None``: the network's size is kept). Views
            without calibration cannot measure a body's size (a body twice as large twice as far
            away looks the same), and the network's guess of it does not follow the true size
            either (benchmark samples: no correlation, 5-7 % short with exact 2D), so the middle of
            the heights it was trained on (:data:`~flex2anim.skeleton.TYPICAL_BODY_HEIGHT`) is the
            better guess; ``flex2anim run --body-height`` gives the true one.
    """

    rig: str | tuple[str, ...] = "auto"
    iterations: int = 120
    calibration_frames: int = 240
    time_budget: float | None = None
    focal_fixed: bool = False
    focal_prior_sigma: float = 0.3
    principal_sigma: float = 0.01
    noise_px: float = 0.005
    robust_start: float = 0.06
    robust_end: float = 0.01
    rotation_sigma: float = 0.35
    root_rotation_sigma: float = 0.5
    bone_sigma: float = 0.15
    acceleration_sigma: float = 6.0
    point_acceleration_sigma: float = 12.0
    moving_point_acceleration_sigma: float = 6.0
    output_acceleration_sigma: float = 8.0
    camera_acceleration_sigma: float = 6.0
    pair_rotation_sigma: float = 0.5
    max_pair_deviation_deg: float = 45.0
    contact_sigma: float = 0.1
    point_tie_depth: float = 2.5
    point_tie_gain: float = 5.0
    bad_view_ratio: float = 3.0
    max_root_deviation_deg: float = 40.0
    two_view_root_deviation_deg: float = 30.0
    two_view_moving_fit: float = 0.5
    max_pose_change_mm: float = 100.0
    pose_change_gain: float = 1.5
    accept_ratio: float = 0.8
    chunk_frames: int = 1500
    overlap_frames: int = 60
    learning_rate: float = 0.03
    body_height: float | None = TYPICAL_BODY_HEIGHT

    def __post_init__(self) -> None:
        rigs = (self.rig,) if isinstance(self.rig, str) else tuple(self.rig)
        bad = [r for r in rigs if r not in RIGS]
        if bad or not rigs:
            raise InputError(f"rig must be one of {', '.join(RIGS)} (one, or one per view), got {self.rig!r}")
        if self.iterations < 0:
            raise InputError(f"refinement iterations must not be negative, got {self.iterations}")
        if self.time_budget is not None and not self.time_budget > 0:
            raise InputError(f"refinement time budget must be positive, got {self.time_budget}")
        if not self.output_acceleration_sigma >= 0:
            raise InputError(f"output acceleration spread must not be negative, got {self.output_acceleration_sigma}")
        if not self.point_tie_depth > 0:
            raise InputError(f"point tie depth must be positive, got {self.point_tie_depth}")
        if not min(self.point_acceleration_sigma, self.moving_point_acceleration_sigma) > 0:
            raise InputError("the calibration stage's joint acceleration spreads must be positive, got "
                             f"{self.point_acceleration_sigma} and {self.moving_point_acceleration_sigma}")
        if not self.principal_sigma >= 0:
            raise InputError(f"principal point spread must not be negative, got {self.principal_sigma}")
        if self.body_height is not None and not self.body_height > 0:
            raise InputError(f"body height must be positive, got {self.body_height}")
        if self.chunk_frames < 2 * self.overlap_frames + 2:
            raise ValueError("chunk_frames must exceed twice overlap_frames")

    def rigs_for(self, views: int) -> tuple[str, ...]:
        """The rig setting of each of ``views`` views."""
        rigs = (self.rig,) * views if isinstance(self.rig, str) else tuple(self.rig)
        if len(rigs) != views:
            raise InputError(f"{len(rigs)} rig settings given for {views} views")
        return rigs


@dataclass(frozen=True)
class NetworkAnswer:
    """What the refinement starts from: the network's answer for ``K`` views and ``T`` frames.

    Attributes:
        local_rotations: ``(T, J, 3, 3)`` shared local rotations (joint 0 ignored).
        bone_lengths: ``(NUM_BONES,)`` metres.
        root_rotations: ``(K, T, 3, 3)`` the root's rotation in each camera frame.
        root_positions: ``(K, T, 3)`` the root's position in each camera frame, metres.
        contacts: ``(T, 2)`` foot contact probabilities (left, right).
        reliable: ``(K, T)`` bool, the frames whose per-view outputs can be trusted.
    """

    local_rotations: np.ndarray
    bone_lengths: np.ndarray
    root_rotations: np.ndarray
    root_positions: np.ndarray
    contacts: np.ndarray
    reliable: np.ndarray


@dataclass(frozen=True)
class Refinement:
    """The refined clip, in the network's output format plus the cameras.

    Attributes:
        local_rotations: ``(T, J, 3, 3)``.
        bone_lengths: ``(NUM_BONES,)`` metres.
        root_rotations: ``(K, T, 3, 3)`` root rotation in each camera frame.
        root_positions: ``(K, T, 3)`` root position in each camera frame, metres.
        camera_rotations: ``(K, T, 3, 3)`` world-from-camera, in the refinement's world (the
            reference camera's initial frame).
        camera_positions: ``(K, T, 3)`` camera centres in that world, metres.
        focal: ``(K,)`` focal lengths in image units.
        principal: ``(K, 2)`` principal points, image units from the image centre (x right, y down).
        rig: ``K`` of ``"static"``/``"moving"``.
        reprojection_px: ``(K,)`` median reprojection error of the result, pixels.
        raw_reprojection_px: ``(K,)`` the same for the network's own answer (each view with its own root).
        flagged: views that fitted much worse than the others (down-weighted).
        contacts: ``(T, 2)`` foot contact probabilities (left, right): the network's, checked against
            what the calibrated views show of the feet's speeds and heights above the floor
            (:func:`flex2anim.contact_evidence.contacts_given_measurements`; static rigs).
        refined: ``False`` when the fit was rejected and the network's answer is returned.
        seconds: time taken.
        notes: one line per decision worth telling the user.
    """

    local_rotations: np.ndarray
    bone_lengths: np.ndarray
    root_rotations: np.ndarray
    root_positions: np.ndarray
    camera_rotations: np.ndarray
    camera_positions: np.ndarray
    focal: np.ndarray
    principal: np.ndarray
    rig: tuple[str, ...]
    reprojection_px: np.ndarray
    raw_reprojection_px: np.ndarray
    flagged: tuple[int, ...]
    contacts: np.ndarray
    refined: bool
    seconds: float
    notes: tuple[str, ...] = field(default_factory=tuple)

    def camera_points(self, relative: bool = False) -> np.ndarray:
        """``(K, T, J + E, 3)`` all skeleton points in each camera frame, metres (x right, y down,
        z forward); root-relative with ``relative``."""
        with torch.no_grad():
            body = body_points(torch.as_tensor(self.local_rotations, dtype=torch.float64),
                               torch.as_tensor(self.bone_lengths, dtype=torch.float64)).numpy()
        points = np.einsum("ktij,tpj->ktpi", np.asarray(self.root_rotations, dtype=np.float64), body)
        return points if relative else points + np.asarray(self.root_positions, dtype=np.float64)[:, :, None]


# ----------------------------------------------------------------------------------------------
# Small pure-torch pieces.


def body_points(local_rotations: torch.Tensor, bone_lengths: torch.Tensor) -> torch.Tensor:
    """``(T, J + E, 3)`` root-frame positions of the joints then end sites (root rotation ignored).

    Args:
        local_rotations: ``(T, J, 3, 3)``.
        bone_lengths: ``(NUM_BONES,)`` metres.
    """
    offsets = bone_lengths_to_offsets(bone_lengths)
    eye = torch.eye(3, dtype=local_rotations.dtype, device=local_rotations.device)
    rotations = torch.cat([eye.expand_as(local_rotations[:, :1]), local_rotations[:, 1:]], dim=1)
    joints, global_rot = forward_kinematics(rotations, offsets[:NUM_JOINTS], PARENTS)
    ends = end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[NUM_JOINTS:])
    return torch.cat([joints, ends], dim=-2)


def root_frame_rotations(local_rotations: np.ndarray) -> np.ndarray:
    """``(T, J, 3, 3)`` each joint's rotation relative to the root from ``(T, J, 3, 3)`` local rotations
    (the root's own is the identity)."""
    rotations = np.array(local_rotations, dtype=np.float64)
    rotations[:, 0] = np.eye(3)
    _, global_rot = forward_kinematics(rotations, np.zeros((NUM_JOINTS, 3)), PARENTS)
    return global_rot


def chordal_mean(rotations: np.ndarray, weights: np.ndarray | None = None, axis: int = 0) -> np.ndarray:
    """Rotation average (the rotation nearest to the weighted mean matrix) along ``axis``.

    Args:
        rotations: ``(..., 3, 3)`` with the averaged axis at ``axis``.
        weights: weights along that axis (broadcast), or ``None``.
    """
    rotations = np.moveaxis(np.asarray(rotations, dtype=np.float64), axis, 0)
    w = np.ones(rotations.shape[0]) if weights is None else np.moveaxis(np.asarray(weights, dtype=np.float64), axis, 0)
    w = w.reshape(w.shape + (1,) * (rotations.ndim - w.ndim))
    mean = (rotations * w).sum(0)
    u, _, vt = np.linalg.svd(mean)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None]
    return u @ vt


# ----------------------------------------------------------------------------------------------
# Initialisation.


def implied_cameras(answer: NetworkAnswer, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame camera poses in the reference camera's frame implied by the per-view root tracks:
    ``((K, T, 3, 3) world-from-camera, (K, T, 3) centres)``."""
    ref_rot = answer.root_rotations[reference][None].astype(np.float64)
    ref_pos = answer.root_positions[reference][None].astype(np.float64)
    return root_tracks_to_cameras(ref_rot, ref_pos, answer.root_rotations.astype(np.float64), answer.root_positions.astype(np.float64))


# ----------------------------------------------------------------------------------------------
# The objective.


@dataclass
class _Problem:
    """Tensors of one optimisation window (float32 on ``device``)."""

    uv: torch.Tensor  # (K, T, N, 2) observations, image units
    weight: torch.Tensor  # (K, T, N) confidences x view weights
    pixel_scale: torch.Tensor  # (K,) long side in pixels
    local0: torch.Tensor  # (T, J, 3, 3)
    global0: torch.Tensor  # (T, J, 3, 3) the same as rotations in the root frame
    bones0: torch.Tensor  # (NUM_BONES,)
    root_rot0: torch.Tensor  # (T, 3, 3) world root
    root_pos0: torch.Tensor  # (T, 3)
    cam_rot0: torch.Tensor  # (K, T or 1, 3, 3)
    cam_pos0: torch.Tensor  # (K, T or 1, 3)
    net_root_cam: torch.Tensor  # (K, T, 3, 3) the network's root rotation in each camera
    net_reliable: torch.Tensor  # (K, T) float
    contacts: torch.Tensor  # (T, 2)
    moving: torch.Tensor  # (K,) bool
    focal0: torch.Tensor  # (K,)
    fps: float
    points: torch.Tensor | None = None  # (T, N, 3) input joints from the calibration stage, world
    point_tie: torch.Tensor | None = None  # (T, N, 3, 3) the body fit's pull towards them, metres^-2
    precision: torch.Tensor | None = None  # (K,) data weight of each view in the body fit (1: the expected noise)
    principal: torch.Tensor | None = None  # (K, 2) principal points ``uv`` was re-centred on, image units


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


# ----------------------------------------------------------------------------------------------
# One window.


def _medians_px(squared: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray) -> np.ndarray:
    """``(K,)`` median reprojection error of the observed joints, pixels."""
    out = np.full(len(squared), np.nan)
    for k in range(len(squared)):
        seen = confidence[k] > 0
        if seen.any():
            out[k] = float(np.median(np.sqrt(squared[k][seen]))) * pixel_scale[k]
    return out


def _to_tensor(x: np.ndarray, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float32), device=device)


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
    u, _, vt = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(u @ vt))
    u = torch.cat([u[..., :2], u[..., 2:] * d[:, None, None]], dim=-1)
    rotation = u @ vt
    return rotation, mp - (rotation @ mb[..., None])[..., 0]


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


def _problem(
    uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray, answer: NetworkAnswer,
    root_rot0: np.ndarray, root_pos0: np.ndarray, cam_rot0: np.ndarray, cam_pos0: np.ndarray,
    focal0: np.ndarray, moving: np.ndarray, fps: float, device: torch.device,
) -> _Problem:
    t = lambda x: _to_tensor(x, device)  # noqa: E731
    return _Problem(
        uv=t(uv), weight=t(confidence), pixel_scale=t(pixel_scale), local0=t(answer.local_rotations),
        global0=t(root_frame_rotations(answer.local_rotations)),
        bones0=t(answer.bone_lengths), root_rot0=t(root_rot0), root_pos0=t(root_pos0), cam_rot0=t(cam_rot0),
        cam_pos0=t(cam_pos0), net_root_cam=t(answer.root_rotations), net_reliable=t(answer.reliable),
        contacts=t(answer.contacts), moving=torch.as_tensor(moving, device=device), focal0=t(focal0), fps=float(fps),
    )


def _slice_answer(answer: NetworkAnswer, frames: slice) -> NetworkAnswer:
    return NetworkAnswer(
        answer.local_rotations[frames], answer.bone_lengths, answer.root_rotations[:, frames],
        answer.root_positions[:, frames], answer.contacts[frames], answer.reliable[:, frames],
    )


def _initial_world(answer: NetworkAnswer, cam_rot: np.ndarray, cam_pos: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World root per frame averaged over the views through their initial cameras: ``((T, 3, 3), (T, 3))``."""
    rot = cam_rot @ answer.root_rotations.astype(np.float64)  # (K, T, 3, 3)
    pos = (cam_rot @ answer.root_positions.astype(np.float64)[..., None])[..., 0] + cam_pos
    w = weights + 1e-6
    return chordal_mean(rot, w, axis=0), (pos * w[..., None]).sum(0) / w.sum(0)[:, None]


# ----------------------------------------------------------------------------------------------
# The entry point.


def refine(
    answer: NetworkAnswer,
    keypoints: np.ndarray,
    pixel_scale: np.ndarray,
    fps: float,
    focal: np.ndarray,
    reference: int,
    options: RefineOptions | None = None,
    device: torch.device | str = "cpu",
    progress: Callable[[int], None] | None = None,
    cameras: tuple[np.ndarray, np.ndarray] | None = None,
) -> Refinement:
    """Refine the network's answer against every view's 2D keypoints.

    Args:
        answer: the network's answer (:class:`NetworkAnswer`), ``K`` views, ``T`` frames.
        keypoints: ``(K, T, N, 3)`` input joints in image units ``(u, v)`` and confidence
            (``skeleton.INPUT_JOINT_NAMES`` order; missing joints have confidence 0).
        pixel_scale: ``(K,)`` the long side of each image in pixels (to report errors in pixels).
        fps: frame rate.
        focal: ``(K,)`` initial focal lengths in image units (held fixed with ``options.focal_fixed``).
        reference: the view whose initial camera frame is the refinement's world.
        options: see :class:`RefineOptions`.
        device: where the optimisation runs.
        progress: called with the number of frames finished after each window.
        cameras: one more start for the static calibration beside the network's cameras and the
            2D's, e.g. a rough calibration: ``((K, 3, 3) world-from-camera rotations, (K, 3) centres
            in metres)`` in the reference camera's frame (x right, y down, z forward); like the
            others it is kept only where it explains the 2D best.

    The result (the network's answer too, where the fit is rejected or fails) is scaled to
    ``options.body_height`` (:func:`scaled_to_height`; ``None`` keeps the network's size).

    While it runs, numpy's and scipy's BLAS are held to one thread, process-wide (``threadpoolctl``).
    """
    # numpy's and scipy's BLAS run one thread here: their small solves gain nothing from more, and
    # their idle threads spinning beside torch's made the moving-camera solves ~3x slower on 2 cores.
    start = time.perf_counter()
    with threadpool_limits(limits=1, user_api="blas"):
        try:
            result = _refine(answer, keypoints, pixel_scale, fps, focal, reference, options, device, progress, cameras)
            failure = None if _finite(result) else "it came out with non-finite values"
        except (np.linalg.LinAlgError, torch.linalg.LinAlgError) as error:
            failure = f"a solve failed ({str(error).splitlines()[0]})"
    options = options or RefineOptions()
    if failure is not None:
        # A degenerate rig (views that see the same thing from the same place) or a numerical
        # breakdown: the network's answer, never a broken one.
        views = answer.root_rotations.shape[0]
        focal = np.broadcast_to(np.asarray(focal, dtype=np.float64), (views,)).copy()
        raw_px = _raw_reprojection(answer, *_observations(keypoints), pixel_scale, focal)
        rigs = tuple("moving" if r == "moving" else "static" for r in options.rigs_for(views))
        result = _network_result(answer, reference, focal, rigs, raw_px, (), time.perf_counter() - start,
                                 (f"refinement failed: {failure}; the network's answer is used",))
    return result if options.body_height is None else scaled_to_height(result, options.body_height)


_Scalable = TypeVar("_Scalable", NetworkAnswer, Refinement)


def scaled(answer: _Scalable, scale: float) -> _Scalable:
    """``answer`` with every length times ``scale``: bone lengths, root positions and (a refinement's)
    camera positions; rotations and focal lengths unchanged, so every view's 2D projection is too."""
    changes = {"bone_lengths": answer.bone_lengths * scale, "root_positions": answer.root_positions * scale}
    if isinstance(answer, Refinement):
        changes["camera_positions"] = answer.camera_positions * scale
    return replace(answer, **changes)


def scaled_to_height(answer: _Scalable, height: float) -> _Scalable:
    """``answer`` :func:`scaled` so that its skeleton's T-pose is ``height`` metres tall (toes to head top)."""
    return scaled(answer, height / rest_height(Skeleton.from_bone_lengths(answer.bone_lengths.astype(np.float64))))


def _observations(keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``((K, T, N, 2) uv, (K, T, N) confidence in [0, 1])`` of ``(K, T, N, 3)`` keypoints, missing
    values as 0."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    return np.nan_to_num(keypoints[..., :2]), np.clip(np.nan_to_num(keypoints[..., 2]), 0.0, 1.0)


def _finite(result: Refinement) -> bool:
    """Whether every number of a refinement's answer and cameras is finite."""
    arrays = (result.local_rotations, result.bone_lengths, result.root_rotations, result.root_positions,
              result.camera_rotations, result.camera_positions, result.focal, result.principal, result.contacts)
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _network_result(network: NetworkAnswer, reference: int, focal: np.ndarray, rigs: tuple[str, ...], raw_px: np.ndarray,
                    flagged: tuple[int, ...], seconds: float, notes: tuple[str, ...]) -> Refinement:
    """The network's own answer as a :class:`Refinement` (``refined`` False), its cameras implied by
    the per-view root tracks."""
    rot_t, pos_t = implied_cameras(network, reference)
    views = len(focal)
    return Refinement(network.local_rotations, network.bone_lengths, network.root_rotations, network.root_positions, rot_t,
                      pos_t, focal, np.zeros((views, 2)), rigs, raw_px, raw_px, flagged, network.contacts, False, seconds,
                      notes)


def _refine(
    answer: NetworkAnswer, keypoints: np.ndarray, pixel_scale: np.ndarray, fps: float, focal: np.ndarray,
    reference: int, options: RefineOptions | None, device: torch.device | str,
    progress: Callable[[int], None] | None, cameras: tuple[np.ndarray, np.ndarray] | None,
) -> Refinement:
    """:func:`refine`'s work."""
    options = options or RefineOptions()
    start = time.perf_counter()
    deadline = None if options.time_budget is None else start + options.time_budget
    device = torch.device(device)
    views, frames = answer.root_rotations.shape[:2]
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.shape[:2] != (views, frames):
        raise ValueError(f"keypoints must be ({views}, {frames}, N, 3), got {keypoints.shape}")
    if cameras is not None and (np.shape(cameras[0]) != (views, 3, 3) or np.shape(cameras[1]) != (views, 3)):
        raise ValueError(f"cameras must be (({views}, 3, 3) rotations, ({views}, 3) centres), got "
                         f"{np.shape(cameras[0])}, {np.shape(cameras[1])}")
    uv, confidence = _observations(keypoints)
    focal = np.broadcast_to(np.asarray(focal, dtype=np.float64), (views,)).copy()
    start_focal = focal.copy()
    network = answer  # what a rejected fit falls back to (``answer`` takes the calibrated bone lengths)
    requested = options.rigs_for(views)
    raw_px = _raw_reprojection(answer, uv, confidence, pixel_scale, focal)
    notes: tuple[str, ...] = ()

    # Initial cameras in the reference camera's frame: each view's network answer aligned with the
    # reference view's over the frames both trust (one rigid fit over all their joints), on the
    # frames the calibration will use.
    stride = max(1, -(-frames // options.calibration_frames))
    sub = slice(0, frames, stride)
    good = (answer.reliable & answer.reliable[reference][None])[:, sub]
    per_view = _network_points(_slice_answer(answer, sub))
    cam_rot = np.empty((views, frames, 3, 3))
    cam_pos = np.empty((views, frames, 3))
    for k in range(views):
        use = good[k] if good[k].sum() >= 1 else np.ones(good.shape[1], dtype=bool)
        weight = (confidence[k, sub] * confidence[reference, sub])[use]
        cam_rot[k], cam_pos[k] = _rigid_fit(per_view[k, use], per_view[reference, use], weight)
    view_weight = np.ones(views)
    flagged: list[int] = []
    moving = np.array([r == "moving" for r in requested])
    with torch.enable_grad():
        # Every view not declared moving is first calibrated as static, on frames spread over the clip.
        sub_answer = _slice_answer(answer, sub)
        weights = confidence[:, sub]
        root_rot0, root_pos0 = _initial_world(sub_answer, cam_rot[:, sub], cam_pos[:, sub], weights.mean(-1) * sub_answer.reliable)
        problem = _problem(uv[:, sub], weights, pixel_scale, sub_answer, root_rot0, root_pos0, cam_rot[:, :1],
                           cam_pos[:, :1], focal, np.zeros(views, dtype=bool), fps / stride, device)
        problem = _calibrated(problem, options, deadline)
        # Further starts, each kept when it explains the 2D better: from the 2D alone (essential
        # matrices; the network's relative cameras can be far off: a view it reads back to front, wide
        # baselines), and from the cameras the caller gave. The 2D's start is skipped where the
        # network's already explains every one of three or more views within the expected noise
        # (another basin could fit no better; two views leave a wrong basin room to fit them both,
        # and their essential matrix is their whole relative pose).
        explained = views >= 3 and bool(np.all(_medians_px(_point_residuals(problem), weights, pixel_scale)
                                               <= options.noise_px * np.asarray(pixel_scale)))
        starts = [("the 2D alone (epipolar geometry)",
                   None if explained else _epipolar_cameras(uv[:, sub], weights, focal, reference, answer.bone_lengths,
                                                            options.noise_px)),
                  ("the cameras given", cameras)]
        sub_frames = len(sub_answer.reliable[0])
        candidates: list[tuple[str | None, _Problem]] = [(None, problem)]
        for label, start_cameras in starts:
            if start_cameras is None:
                continue
            rot_s = np.broadcast_to(np.asarray(start_cameras[0], dtype=np.float64)[:, None], (views, sub_frames, 3, 3))
            pos_s = np.broadcast_to(np.asarray(start_cameras[1], dtype=np.float64)[:, None], (views, sub_frames, 3))
            root_rot_s, root_pos_s = _initial_world(sub_answer, rot_s, pos_s, weights.mean(-1) * sub_answer.reliable)
            candidates.append((label, _calibrated(_problem(uv[:, sub], weights, pixel_scale, sub_answer, root_rot_s,
                                                           root_pos_s, rot_s[:, :1], pos_s[:, :1], focal,
                                                           np.zeros(views, dtype=bool), fps / stride, device),
                                                  options, deadline)))
        # The static fit ranks the starts; where views may move, the fit with them moving decides (a
        # static calibration of a moving rig can fit best from a start whose cameras are far off).
        candidates.sort(key=lambda candidate: _calibration_cost(candidate[1], options))
        probes = _probes(answer, uv, confidence, pixel_scale, [c[1] for c in candidates], requested, fps, options,
                         deadline, device)

        def adopt(index: int) -> tuple[str | None, _Problem, np.ndarray, NetworkAnswer]:
            """Start ``index``'s static cameras into ``cam_rot``, ``cam_pos``: its label, calibration,
            focal lengths and answer (with its bone lengths)."""
            return _adopted(candidates[index][1], cam_rot, cam_pos, network, candidates[index][0])

        chosen, problem, focal, answer = adopt(0)
        decided, why, probed = np.zeros(views, dtype=bool), (), None
        # The start whose moving fit explains the probe best, unless the views all come out static
        # from it: then the static fit's ranking holds (the moving fit can prefer a worse static basin).
        for probe in probes[:1] + [p for p in probes[1:] if p.start == 0]:
            chosen, problem, focal, answer = adopt(probe.start)
            decided, why, probed = _moving_views(probe, answer, uv, confidence, pixel_scale, cam_rot, cam_pos, focal,
                                                 requested, fps, options, deadline, device)
            if (decided | moving).any():
                break
        if chosen is not None:
            notes += (f"cameras: the start from {chosen} fitted better than the network's",)
        moving |= decided
        principal = np.zeros((views, 2))
        if not moving.any() and options.principal_sigma > 0 and views >= MIN_PRINCIPAL_VIEWS:
            # A static rig: its calibration again with the principal points, and the observations
            # centred on them from here on.
            problem = _calibrated(problem, options, deadline, recalibrate=True, principal=True)
            principal = tensor_to_numpy(problem.principal).astype(np.float64)
            uv = uv - principal[:, None, None]
            chosen, problem, focal, answer = _adopted(problem, cam_rot, cam_pos, network, chosen)
        notes += why
        rigs = tuple("moving" if m else "static" for m in moving)
        fixed = not moving.any()
        windows = _windows(frames, options.chunk_frames, options.overlap_frames)
        out = {key: None for key in ("local", "root_rot_cam", "root_pos_cam", "cam_rot", "cam_pos", "contacts")}
        bones = answer.bone_lengths.astype(np.float64)
        for window in windows:
            part = slice(window[0], window[1])
            # A calibration already done for this window: the first one (static, every frame), or the
            # rig decision's (its probe covered the clip); only where the window is the whole clip.
            reuse = None if len(windows) > 1 else (problem if stride == 1 else None) if fixed else probed
            result = _solve_window(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                   cam_rot[:, part], cam_pos[:, part], focal, moving, fps, options, deadline, device,
                                   view_weight, fixed=fixed, calibrated=reuse, free_bones=len(windows) == 1)
            if len(windows) == 1 and not flagged:
                squared = result["squared"]
                medians = _medians_px(squared, confidence, pixel_scale)
                bad = _bad_views(medians, options.bad_view_ratio, options.noise_px * np.asarray(pixel_scale))
                if bad:
                    flagged = bad
                    view_weight[bad] = 0.05
                    for k in bad:
                        notes += (f"view {k} fits much worse than the others (median {medians[k]:.0f} px): "
                                  "down-weighted (wrong person or not in sync?)",)
                    result = _solve_window(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                           cam_rot[:, part], cam_pos[:, part], focal, moving, fps, options, deadline,
                                           device, view_weight, fixed=fixed, free_bones=len(windows) == 1)
            _blend(out, result, window, frames, views)
            if len(windows) == 1:
                focal, bones = result["focal"], result["bones"]
            if progress is not None:
                progress(window[3] - window[2])
    root_cam_rot = out["root_rot_cam"]
    dropped = (network.contacts >= 0.5) & (out["contacts"] < 0.5)
    gained = (network.contacts < 0.5) & (out["contacts"] >= 0.5)
    for foot, side in enumerate(("left", "right")):
        if dropped[:, foot].any():
            notes += (f"contacts: the views show the {side} foot moving or off the floor in {int(dropped[:, foot].sum())} "
                      "frames the network had it planted: not in contact there",)
        if gained[:, foot].any():
            notes += (f"contacts: the views show the {side} foot resting on the floor in {int(gained[:, foot].sum())} "
                      "frames the network had it lifted: in contact there",)
    root_cam_pos = out["root_pos_cam"]
    squared = _squared_from_tracks(out["local"], bones, root_cam_rot, root_cam_pos, focal, uv)
    refined_px = _medians_px(squared, confidence * view_weight[:, None, None], pixel_scale)
    usable = [k for k in range(views) if k not in flagged and np.isfinite(raw_px[k]) and np.isfinite(refined_px[k])]
    fits, doubt = False, None
    if usable:
        # Better than the network by a margin, or within the expected noise: a fit that gains little
        # in 2D while estimating every camera has more ways to be wrong than to be right.
        refined_med, raw_med = float(np.median(refined_px[usable])), float(np.median(raw_px[usable]))
        noise = options.noise_px * float(np.median(np.asarray(pixel_scale)[usable]))
        fits = refined_med <= raw_med and (refined_med <= options.accept_ratio * raw_med or refined_med <= noise)
        if fits and views == 2 and moving.any() and refined_med > options.two_view_moving_fit * noise:
            doubt = (f"two views with one moving fit only to {refined_med:.1f} px, not well within the expected noise "
                     f"({noise:.0f} px): a camera posed per frame fits such 2D from a wrong pair of cameras as well")
    turned = _root_deviation_deg(root_cam_rot, network.root_rotations, network.reliable)
    turned[flagged] = np.nan
    doubt = doubt or _facing_doubt(turned, focal, start_focal, refined_px, raw_px, options)
    changed = _pose_change_mm(out["local"], bones, network)
    allowed = max(options.max_pose_change_mm,
                  options.pose_change_gain * _network_misfit_mm(network, raw_px, start_focal, pixel_scale))
    if doubt is None and moving.any():
        doubt = _pair_doubt(root_cam_rot, network, moving, flagged, options)
    if doubt is None and not changed <= allowed:
        doubt = (f"its pose differs from the network's by {changed:.0f} mm on average (each frame aligned), more "
                 "than the network's own errors explain (a wrong solution?)")
    seconds = time.perf_counter() - start
    if not fits or doubt is not None:
        why = "it fits the 2D not clearly better than the network's answer" if not fits else doubt
        notes += (f"refinement rejected: {why}; the network's answer is used",)
        return _network_result(network, reference, start_focal, rigs, raw_px, tuple(flagged), seconds, notes)
    return Refinement(
        out["local"].astype(np.float32), bones.astype(np.float32), root_cam_rot, root_cam_pos, out["cam_rot"],
        out["cam_pos"], focal, principal, rigs, refined_px, raw_px, tuple(flagged), out["contacts"].astype(np.float32),
        True, seconds, notes,
    )


def _adopted(calibration: _Problem, cam_rot: np.ndarray, cam_pos: np.ndarray, network: NetworkAnswer,
             label: str | None) -> tuple[str | None, _Problem, np.ndarray, NetworkAnswer]:
    """A static calibration's cameras written into ``(K, T, ...)`` ``cam_rot``, ``cam_pos``; returns
    ``(label, calibration, its focal lengths, the network's answer with its bone lengths)``."""
    cam_rot[:] = tensor_to_numpy(calibration.cam_rot0)
    cam_pos[:] = tensor_to_numpy(calibration.cam_pos0)
    return label, calibration, tensor_to_numpy(calibration.focal0), replace(network, bone_lengths=tensor_to_numpy(calibration.bones0))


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


def _root_deviation_deg(refined: np.ndarray, network: np.ndarray, reliable: np.ndarray) -> np.ndarray:
    """``(K,)`` per view, the median over reliable frames of the angle between ``(K, T, 3, 3)``
    refined and network root rotations in that camera, degrees (NaN where no frame is reliable)."""
    angle = rotation_angle_deg(refined.astype(np.float64), network.astype(np.float64))
    return np.array([np.median(angle[k][reliable[k]]) if reliable[k].any() else np.nan for k in range(len(angle))])


def _network_misfit_mm(network: NetworkAnswer, raw_px: np.ndarray, focal: np.ndarray, pixel_scale: np.ndarray) -> float:
    """The network's median 2D misfit (``(K,)`` pixels, each view through its own root) as a distance
    at the body, millimetres: pixels times the root's depth over the focal length in pixels, median
    over views (NaN views left out; 0 when none is left)."""
    depth = np.median(network.root_positions[..., 2], axis=1)
    metres = raw_px * depth / (np.asarray(focal, dtype=np.float64) * np.asarray(pixel_scale, dtype=np.float64))
    metres = metres[np.isfinite(metres) & (depth > 0)]
    return 1000.0 * float(np.median(metres)) if metres.size else 0.0


#: :func:`_pose_change_mm` compares at most this many frames.
POSE_CHANGE_FRAMES = 2000


def _pose_change_mm(local_rotations: np.ndarray, bone_lengths: np.ndarray, network: NetworkAnswer) -> float:
    """Mean over frames and input joints of the distance between a body (``(T, J, 3, 3)`` local
    rotations, bone lengths in metres) and the network's, each frame aligned by a rotation, a
    translation and a scale (Umeyama), millimetres; over at most :data:`POSE_CHANGE_FRAMES` frames
    spread over the clip (bounded memory on long clips)."""
    stride = max(1, -(-len(local_rotations) // POSE_CHANGE_FRAMES))
    local_rotations = local_rotations[::stride]
    network = _slice_answer(network, slice(0, None, stride))
    with torch.no_grad():
        def joints(local: np.ndarray, bones: np.ndarray) -> torch.Tensor:
            body = body_points(torch.as_tensor(local, dtype=torch.float64), torch.as_tensor(bones, dtype=torch.float64))
            return body[:, list(INPUT_INDICES)]

        body, reference = joints(local_rotations, bone_lengths).numpy(), joints(network.local_rotations, network.bone_lengths).numpy()
    return 1000.0 * float(np.linalg.norm(procrustes_align(body, reference) - reference, axis=-1).mean())


#: A view may face the cameras further than ``max_root_deviation_deg`` from the network's reading
#: only with its focal length within this many ``focal_prior_sigma`` of the start.
FACING_FOCAL_SIGMAS = 2.0
#: ... and more than this many degrees only where the fit explains its 2D clearly better than the
#: network's answer did (``accept_ratio``).
FACING_TURN_UNEXPLAINED_DEG = 90.0


def _facing_doubt(turned: np.ndarray, focal: np.ndarray, start_focal: np.ndarray, refined_px: np.ndarray,
                  raw_px: np.ndarray, options: RefineOptions) -> str | None:
    """Why a refined body's facing contradicts the network's reading of the views, or ``None``.

    A mirror-image or depth-reversed fit is turned away from that reading in every view: the median
    over views of ``turned`` (``(K,)`` degrees, :func:`_root_deviation_deg`; NaN: not judged) must be
    within ``options.max_root_deviation_deg`` (``two_view_root_deviation_deg`` with two views). One
    view may be turned further (the network misreads a hard view by 50-75 degrees where the views
    agree on the right fit), but not through a focal length (``(K,)`` image units) more than
    :data:`FACING_FOCAL_SIGMAS` prior spreads from its start: a view refitted as seen from far away
    (or close up) trades its perspective for depth, the way a wrong basin explains it. Nor by more
    than :data:`FACING_TURN_UNEXPLAINED_DEG` where its median reprojection error (``refined_px``,
    pixels) is not clearly below the network's own (``raw_px``):
    a network that read the view back to front misfits its 2D badly; one whose reading the 2D fits
    about as well was right, and the refined camera of that view is a wrong solution (seen on a
    synthetic moving rig: one view turned over 100 degrees, fitted no better than by the network).
    """
    limit = options.two_view_root_deviation_deg if len(turned) == 2 else options.max_root_deviation_deg
    judged = np.flatnonzero(np.isfinite(turned))
    if judged.size == 0:
        return "no frame of the network's answer is reliable enough to check it against"
    middle = float(np.median(turned[judged]))
    if middle > limit:
        return (f"its body faces the cameras {middle:.0f} degrees away from the network's reading of the views "
                "(a mirror-image or depth-reversed solution?)")
    for k in judged:
        shift = abs(float(np.log(focal[k] / start_focal[k]))) / options.focal_prior_sigma
        if turned[k] > limit and shift > FACING_FOCAL_SIGMAS:
            return (f"its body faces view {k} {turned[k]:.0f} degrees away from the network's reading of it, through "
                    f"a focal length of {focal[k]:.2f} against {start_focal[k]:.2f} at the start (a wrong solution?)")
        if turned[k] > FACING_TURN_UNEXPLAINED_DEG and not refined_px[k] <= options.accept_ratio * raw_px[k]:
            return (f"its body faces view {k} {turned[k]:.0f} degrees away from the network's reading of it, though "
                    f"that reading fits the view about as well ({raw_px[k]:.0f} px against {refined_px[k]:.0f}; a wrong "
                    "solution?)")
    return None


def _pair_doubt(root_rotations: np.ndarray, network: NetworkAnswer, moving: np.ndarray, flagged: Sequence[int],
                options: RefineOptions) -> str | None:
    """Why refined cameras, some moving, contradict the network's reading of the views, or ``None``:
    a pair of views (one moving, neither flagged) whose relative rotation (``Q_a Q_b^T`` of the
    ``(K, T, 3, 3)`` roots in the cameras) is more than ``options.max_pair_deviation_deg`` from the
    network's, median over the frames both read reliably, but no more than
    :data:`FACING_TURN_UNEXPLAINED_DEG` (the network's errors are 10-30 degrees, or a view read back to
    front, which :func:`_facing_doubt` judges)."""
    pairs = _moving_pairs(moving, flagged)
    if not pairs:
        return None
    index = torch.as_tensor(pairs)
    refined = _relative_rotations(torch.as_tensor(root_rotations, dtype=torch.float64), index).numpy()
    read = _relative_rotations(torch.as_tensor(network.root_rotations, dtype=torch.float64), index).numpy()
    angles = rotation_angle_deg(refined, read)  # (P, T)
    both = network.reliable[index[:, 0]] & network.reliable[index[:, 1]]
    medians = np.array([np.median(angle[use]) if use.any() else 0.0 for angle, use in zip(angles, both)])
    medians[medians > FACING_TURN_UNEXPLAINED_DEG] = 0.0
    worst = int(np.argmax(medians))
    if medians[worst] <= options.max_pair_deviation_deg:
        return None
    which = pairs[worst]
    return (f"view {which[1]}'s camera is turned {medians[worst]:.0f} degrees from where the network's reading puts it relative to view "
            f"{which[0]}'s (a camera posed per frame in a wrong solution?)")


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


#: Principal points are estimated only with at least this many views: two views' 2D fix their
#: relative geometry only up to 7 numbers (a fundamental matrix), so an offset trades with a turn
#: (2 noisy views, seed 0: 72.1 -> 72.9 mm static, 69.6 -> 71.0 moving with them estimated).
MIN_PRINCIPAL_VIEWS = 3


#: ``auto``: frames of the probe window on which each view is calibrated both static and moving.
PROBE_FRAMES = 120
#: ``auto``: a view moves when cameras posed per frame fit it at least this much better than a static
#: one (median reprojection error); a static view of a static rig gains 0-7 % from the extra freedom,
#: a moving one 20-70 %.
AUTO_GAIN = 1.2
#: The same once another view of the rig moves: a moving rig's slowly moving views gain 5-10 %, and a
#: camera held static when it turns a little biases every frame's body as it sees it.
AUTO_GAIN_MOVING_RIG = 1.05


@dataclass(frozen=True)
class _Probe:
    """The probe window's fit with every ``auto`` (and declared moving) view moving.

    Attributes:
        window: the probe's frames.
        start: index of the static calibration it started from.
        fit: its calibration.
        medians: ``(K,)`` its median reprojection errors, pixels.
    """

    window: slice
    start: int
    fit: _Problem
    medians: np.ndarray


def _probes(answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray,
            statics: Sequence[_Problem], rigs: Sequence[str], fps: float, options: RefineOptions,
            deadline: float | None, device: torch.device) -> list[_Probe]:
    """The middle :data:`PROBE_FRAMES` frames calibrated with the views that may move moving, from
    each static calibration of ``statics`` (cameras, focal and bone lengths; one that found the same
    cameras as an earlier one, up to the world frame, is skipped), best fit first
    (:func:`_calibration_cost`). Empty when no view may move or the clip is too short."""
    views, frames = uv.shape[:2]
    may_move = np.array([r != "static" for r in rigs])
    if not may_move.any() or frames < 3:
        return []
    begin = max(0, (frames - PROBE_FRAMES) // 2)
    window = slice(begin, begin + PROBE_FRAMES)
    found = []
    cameras = [_static_cameras(static) for static in statics]
    for index, static in enumerate(statics):
        if any(_same_cameras(cameras[index], cameras[earlier]) for earlier in range(index)):
            continue  # the same basin as a start already probed
        start = replace(answer, bone_lengths=tensor_to_numpy(static.bones0))
        fit = _calibrated(_window_problem(
            _slice_answer(start, window), uv[:, window], confidence[:, window], pixel_scale,
            _static_track(static.cam_rot0, frames)[:, window], _static_track(static.cam_pos0, frames)[:, window],
            tensor_to_numpy(static.focal0), may_move, fps, device, np.ones(views)),
            options, deadline, recalibrate=True)
        found.append(_Probe(window, index, fit, _medians_px(_point_residuals(fit), confidence[:, window], pixel_scale)))
    return sorted(found, key=lambda probe: _calibration_cost(probe.fit, options))


def _same_cameras(a: tuple[np.ndarray, np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray, np.ndarray],
                  degrees: float = 1.0, focal_ratio: float = 1.02, distance_ratio: float = 0.02) -> bool:
    """Whether two static calibrations ``(rotations (K, 3, 3) world-from-camera, centres (K, 3), focal
    lengths (K,))`` found the same cameras up to the choice of world frame (the gauge: one rigid motion
    of everything changes no reprojection): every view's rotation relative to view 0 within
    ``degrees``, its centre in view 0's frame within ``distance_ratio`` of the rig's size and its focal
    length within ``focal_ratio``."""
    def relative(rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.swapaxes(rot[:1], -1, -2) @ rot, world_to_camera(pos, rot[0], pos[0])

    (rot_a, pos_a), (rot_b, pos_b) = relative(*a[:2]), relative(*b[:2])
    size = max(float(np.linalg.norm(pos_a, axis=-1).max()), 1e-6)
    return bool(np.all(rotation_angle_deg(rot_a, rot_b) <= degrees)
                and np.all(np.linalg.norm(pos_a - pos_b, axis=-1) <= distance_ratio * size)
                and np.all(np.abs(np.log(a[2] / b[2])) <= np.log(focal_ratio)))


def _static_cameras(problem: _Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A static calibration's ``(rotations (K, 3, 3), centres (K, 3), focal lengths (K,))`` float64."""
    return tensor_to_numpy(problem.cam_rot0[:, 0]), tensor_to_numpy(problem.cam_pos0[:, 0]), tensor_to_numpy(problem.focal0)


def _static_track(values: torch.Tensor, frames: int) -> np.ndarray:
    """``(K, 1, ...)`` static camera values as ``(K, frames, ...)`` float64."""
    array = tensor_to_numpy(values)
    return np.broadcast_to(array, (array.shape[0], frames) + array.shape[2:]).copy()


def _moving_views(probe: _Probe, answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray,
                  pixel_scale: np.ndarray, cam_rot: np.ndarray, cam_pos: np.ndarray, focal: np.ndarray,
                  rigs: Sequence[str], fps: float, options: RefineOptions, deadline: float | None,
                  device: torch.device) -> tuple[np.ndarray, tuple[str, ...], _Problem | None]:
    """Decide the ``auto`` views by forward selection on the probe window.

    The probe window is calibrated with every auto view moving (``probe``), and with the views found
    so far moving and the rest static (from the static calibration ``cam_rot``, ``cam_pos``,
    ``focal``). The view whose static median reprojection error most exceeds its moving one is let
    move, if by more than :data:`AUTO_GAIN` times (:data:`AUTO_GAIN_MOVING_RIG` once a view moves)
    and a quarter of the expected noise (below that both fit about exactly), and the static fit is
    repeated without it: one moving view's misfit spreads over the others' in a joint fit.

    Returns:
        ``((K,) bool moving, one note per auto view, the probe's calibration with the views decided
        moving where the probe is the whole clip, else None)``.
    """
    views, frames = uv.shape[:2]
    auto = np.array([r == "auto" for r in rigs])
    declared = np.array([r == "moving" for r in rigs])
    part = probe.window
    fits: dict[tuple[bool, ...], _Problem] = {tuple(declared | auto): probe.fit}

    def medians(moving: np.ndarray) -> np.ndarray:
        problem = _window_problem(_slice_answer(answer, part), uv[:, part], confidence[:, part], pixel_scale,
                                  cam_rot[:, part], cam_pos[:, part], focal, moving, fps, device, np.ones(views))
        problem = fits[tuple(moving)] = _calibrated(problem, options, deadline, recalibrate=True)
        return _medians_px(_point_residuals(problem), confidence[:, part], pixel_scale)

    moving_px = probe.medians
    floor = 0.25 * options.noise_px * np.asarray(pixel_scale, dtype=np.float64)
    moving = declared.copy()
    static_px = medians(moving) if auto.any() else moving_px
    reported = static_px.copy()  # each view's static fit when it was decided
    while auto.any():
        gain = np.where(auto & ~moving & (static_px > floor), static_px / moving_px, 0.0)
        best = int(np.argmax(gain))
        if gain[best] <= (AUTO_GAIN_MOVING_RIG if moving.any() else AUTO_GAIN):
            break
        moving[best] = True
        reported[best] = static_px[best]
        if (auto & ~moving).any():
            static_px = medians(moving)
            reported[~moving] = static_px[~moving]
    decided = moving & auto
    notes = tuple(f"view {k}: {'moving' if decided[k] else 'static'} (a static camera fits it to {reported[k]:.1f} px, "
                  f"one posed per frame to {moving_px[k]:.1f} px)" for k in np.flatnonzero(auto))
    return decided, notes, fits[tuple(moving)] if frames <= PROBE_FRAMES else None


def _network_points(answer: NetworkAnswer) -> np.ndarray:
    """``(K, T, N, 3)`` the input joints as each view's network answer places them in that camera."""
    with torch.no_grad():
        body = body_points(torch.as_tensor(answer.local_rotations, dtype=torch.float64),
                           torch.as_tensor(answer.bone_lengths, dtype=torch.float64)).numpy()[:, list(INPUT_INDICES)]
    return np.einsum("ktij,tnj->ktni", answer.root_rotations.astype(np.float64), body) + answer.root_positions[:, :, None]


def _rigid_fit(source: np.ndarray, target: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation ``R`` and translation ``t`` minimising ``sum w |target - (R source + t)|^2`` over
    ``(..., 3)`` point sets with ``(...)`` weights (Kabsch)."""
    x, y, w = source.reshape(-1, 3), target.reshape(-1, 3), weight.reshape(-1) + 1e-9
    mx, my = (w[:, None] * x).sum(0) / w.sum(), (w[:, None] * y).sum(0) / w.sum()
    rotation = _orthonormalise(((y - my) * w[:, None]).T @ (x - mx))
    return rotation, my - rotation @ mx


def _bad_views(medians: np.ndarray, ratio: float, floor: np.ndarray) -> list[int]:
    """Views whose median residual is ``ratio`` times the median of the other views' (3+ views) and
    above ``ratio`` times the expected noise ``floor`` (``(K,)`` pixels)."""
    finite = np.flatnonzero(np.isfinite(medians))
    if len(finite) < 3:
        return []
    bad = []
    for k in finite:
        others = np.median(medians[[j for j in finite if j != k]])
        if medians[k] > ratio * max(others, floor[k]):
            bad.append(int(k))
    return bad if len(bad) < len(finite) - 1 else []


def _windows(frames: int, chunk: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """``(start, end, core_start, core_end)`` windows of at most ``chunk`` frames overlapping by ``overlap``."""
    if frames <= chunk:
        return [(0, frames, 0, frames)]
    step = chunk - overlap
    starts = list(range(0, frames - chunk, step)) + [frames - chunk]
    out = []
    for i, s in enumerate(starts):
        core_start = s if i == 0 else starts[i - 1] + chunk
        out.append((s, s + chunk, min(core_start, s + chunk), s + chunk))
    return out


def _blend(out: dict, result: dict, window: tuple[int, int, int, int], frames: int, views: int) -> None:
    """Write a window's result into ``out``; in the overlap with the previous window, cross-fade
    linearly (rotations re-orthonormalised)."""
    start, end, _, _ = window
    if out["local"] is None:
        out["local"] = np.zeros((frames,) + result["local"].shape[1:], dtype=np.float32)
        out["root_rot_cam"] = np.zeros((views, frames, 3, 3), dtype=np.float32)
        out["root_pos_cam"] = np.zeros((views, frames, 3), dtype=np.float64)
        out["cam_rot"] = np.zeros((views, frames, 3, 3), dtype=np.float64)
        out["cam_pos"] = np.zeros((views, frames, 3), dtype=np.float64)
        out["contacts"] = np.zeros((frames, 2), dtype=np.float64)
        out["_filled"] = 0
    filled = out["_filled"]
    overlap = max(0, filled - start)
    fade = np.ones(end - start)
    if overlap:
        fade[:overlap] = (np.arange(overlap) + 1.0) / (overlap + 1.0)
    pairs = (("local", 0), ("root_rot_cam", 1), ("root_pos_cam", 1), ("cam_rot", 1), ("cam_pos", 1), ("contacts", 0))
    for key, axis in pairs:
        new = np.asarray(result[key], dtype=np.float64)
        if key in ("cam_rot", "cam_pos") and new.shape[1] == 1:
            new = np.repeat(new, end - start, axis=1)
        target = np.moveaxis(out[key], axis, 0)
        new = np.moveaxis(new, axis, 0)
        shape = (-1,) + (1,) * (new.ndim - 1)
        old = target[start:end].astype(np.float64)
        mixed = np.where((np.arange(end - start) < overlap).reshape(shape), old * (1 - fade.reshape(shape)) + new * fade.reshape(shape), new)
        if key in ("local", "root_rot_cam", "cam_rot") and overlap:
            mixed[:overlap] = _orthonormalise(mixed[:overlap])
        target[start:end] = mixed
    out["_filled"] = end


def _orthonormalise(matrices: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(matrices)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, -1] *= d[..., None]
    return u @ vt


def _solve_window(
    answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray, cam_rot: np.ndarray,
    cam_pos: np.ndarray, focal: np.ndarray, moving: np.ndarray, fps: float, options: RefineOptions,
    deadline: float | None, device: torch.device, view_weight: np.ndarray, fixed: bool = False,
    calibrated: _Problem | None = None, free_bones: bool = True,
) -> dict[str, np.ndarray]:
    """Optimise one window; ``fixed``: static cameras, focal lengths and bones held (estimated before);
    ``calibrated``: the window's problem as the calibration stage left it (skips that stage)."""
    if calibrated is not None:
        return _fit_body(calibrated, options, deadline, moving, free_bones)
    problem = _window_problem(answer, uv, confidence, pixel_scale, cam_rot, cam_pos, focal, moving, fps, device, view_weight)
    problem = _calibrated(problem, options, deadline, free_cameras=not fixed, recalibrate=True)
    return _fit_body(problem, options, deadline, moving, free_bones)


def _window_problem(answer: NetworkAnswer, uv: np.ndarray, confidence: np.ndarray, pixel_scale: np.ndarray,
                    cam_rot: np.ndarray, cam_pos: np.ndarray, focal: np.ndarray, moving: np.ndarray, fps: float,
                    device: torch.device, view_weight: np.ndarray) -> _Problem:
    """One window's problem through ``(K, T, ...)`` cameras (one pose per static view; a frame axis
    of 1 when no view moves), the world root where the views' network roots put it on average."""
    frames = uv.shape[1]
    if not moving.any():
        cam_rot0, cam_pos0 = cam_rot[:, :1], cam_pos[:, :1]
    else:
        cam_rot0, cam_pos0 = cam_rot.copy(), cam_pos.copy()
    weights = confidence * view_weight[:, None, None]
    root_rot0, root_pos0 = _initial_world(answer, np.broadcast_to(cam_rot0, (len(moving), frames, 3, 3)),
                                          np.broadcast_to(cam_pos0, (len(moving), frames, 3)),
                                          weights.mean(-1) * answer.reliable)
    return _problem(uv, weights, pixel_scale, answer, root_rot0, root_pos0, cam_rot0, cam_pos0, focal, moving, fps, device)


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

"""The refinement's options (:class:`RefineOptions`), its input (:class:`NetworkAnswer`, the network's
answer) and its result (:class:`Refinement`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from flex2anim.errors import InputError
from flex2anim.skeleton import TYPICAL_BODY_HEIGHT
from flex2anim.refine.body import body_points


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

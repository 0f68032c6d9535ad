"""Clean-up of a reconstructed motion: contact labels, foot skate, lifting out of the floor, rotation smoothing.

Still no IK: joint rotations are never changed to meet a constraint.  Foot skate is removed by
correcting the *root translation* only (every point of the body moves by the same offset), and the
optional rotation smoothing is a plain temporal low-pass filter.

Conventions: world frame Y up, metres; time is the first axis; two feet ``(left, right)`` as in
:data:`flex2anim.skeleton.FOOT_JOINTS`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d

from flex2anim.floor import floor_lift, sole_heights
from flex2anim.kinematics import skeleton_points_chunked
from flex2anim.motion import Motion
from flex2anim.rotations import quat_make_continuous, quat_to_matrix
from flex2anim.skeleton import FOOT_JOINTS



@dataclass(frozen=True)
class CleanupOptions:
    """Which clean-up steps run, and their parameters.

    Attributes:
        contact_smoothing: turn contact probabilities into labels with hysteresis and minimum
            durations (off: a plain ``0.5`` threshold).
        foot_lock: remove foot skate during contacts by correcting the root translation.
        floor: fit the floor plane to the feet in contact (off: up is the camera's ``-y``), put the
            soles on it during contacts and lift the root where a foot would go through it.
        smooth_rotations: Gaussian sigma in frames for rotation smoothing, ``0`` = off.
        on_threshold, off_threshold: hysteresis thresholds on the contact probability.
        min_contact_frames: shorter contacts are dropped.
        min_gap_frames: shorter gaps between two contacts are filled.
        blend_frames: frames over which the foot lock fades in and out at each contact's ends.
        max_contact_speed: m/s; two feet in contact cannot move apart (smoothed over 50 ms) faster.
    """

    contact_smoothing: bool = True
    foot_lock: bool = True
    floor: bool = True
    smooth_rotations: float = 0.0
    on_threshold: float = 0.6
    off_threshold: float = 0.4
    min_contact_frames: int = 3
    min_gap_frames: int = 3
    blend_frames: int = 2
    max_contact_speed: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.off_threshold <= self.on_threshold <= 1.0:
            raise ValueError("thresholds must satisfy 0 <= off_threshold <= on_threshold <= 1")
        if self.smooth_rotations < 0 or self.min_contact_frames < 1 or self.min_gap_frames < 0 or self.blend_frames < 0:
            raise ValueError("smoothing sigma, minimum durations and blend frames must not be negative")


def motion_points(motion: Motion) -> np.ndarray:
    """``(T, J + E, 3)`` world points of ``motion`` (as :meth:`Motion.world_points`), in chunks."""
    return skeleton_points_chunked(motion.skeleton, motion.rotations, motion.root_positions)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of ``True`` in a 1D boolean array."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def hysteresis(probabilities: np.ndarray, on_threshold: float, off_threshold: float) -> np.ndarray:
    """Labels that switch on at ``p >= on_threshold`` and off at ``p <= off_threshold``.

    Args:
        probabilities: ``(T, F)`` contact probabilities in ``[0, 1]``.

    Returns:
        ``(T, F)`` bool; a frame between the thresholds keeps the previous label (off at the start).
    """
    p = np.asarray(probabilities, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"probabilities must be (T, F), got {p.shape}")
    decided = (p >= on_threshold) | (p <= off_threshold)
    frames = np.arange(p.shape[0])[:, None]
    last = np.maximum.accumulate(np.where(decided, frames, -1), axis=0)
    labels = np.take_along_axis(p >= on_threshold, np.maximum(last, 0), axis=0)
    return labels & (last >= 0)


def enforce_durations(labels: np.ndarray, min_contact_frames: int, min_gap_frames: int) -> np.ndarray:
    """Fill gaps shorter than ``min_gap_frames`` between contacts, then drop contacts shorter than
    ``min_contact_frames``.  ``(T, F)`` bool in and out."""
    out = np.array(labels, dtype=bool, copy=True)
    for foot in range(out.shape[1]):
        starts, ends = _runs(~out[:, foot])
        for start, end in zip(starts, ends):
            if start > 0 and end < out.shape[0] and end - start < min_gap_frames:
                out[start:end, foot] = True
        starts, ends = _runs(out[:, foot])
        for start, end in zip(starts, ends):
            if end - start < min_contact_frames:
                out[start:end, foot] = False
    return out


def foot_speeds(foot_positions: np.ndarray, fps: float, sigma_seconds: float = 0.05) -> np.ndarray:
    """``(T, F)`` speeds in m/s of ``(T, F, 3)`` positions (metres), after Gaussian smoothing in time
    (sigma ``sigma_seconds``) so that per-frame jitter does not count."""
    positions = np.asarray(foot_positions, dtype=np.float64)
    if positions.shape[0] < 2:
        return np.zeros(positions.shape[:2])
    smoothed = gaussian_filter1d(positions, sigma=max(sigma_seconds * fps, 1e-3), axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(smoothed, axis=0), axis=-1) * fps


def contact_labels(
    probabilities: np.ndarray,
    options: CleanupOptions,
    foot_positions: np.ndarray | None = None,
    foot_heights: np.ndarray | None = None,
    fps: float | None = None,
) -> np.ndarray:
    """``(T, 2)`` bool contact labels from ``(T, 2)`` probabilities, as ``options`` says.

    With contact smoothing: hysteresis; then, given the feet's ``(T, 2, 3)`` positions (metres,
    any fixed frame), their ``(T, 2)`` heights and ``fps``, where both feet are labelled in contact
    but move apart faster than ``options.max_contact_speed`` (one of them is swinging: locking both
    would drag the body) the higher foot's label is dropped; then the minimum durations.  The
    feet's relative speed does not depend on the root, so root jitter does not disturb this test.
    """
    if not options.contact_smoothing:
        return np.asarray(probabilities) >= 0.5
    labels = hysteresis(probabilities, options.on_threshold, options.off_threshold)
    if foot_positions is not None and foot_heights is not None and fps is not None:
        apart = foot_speeds(foot_positions[:, :1] - foot_positions[:, 1:], fps)[:, 0]
        swinging = labels.all(axis=1) & (apart > options.max_contact_speed)
        left_higher = foot_heights[:, 0] > foot_heights[:, 1]
        labels[swinging & left_higher, 0] = False
        labels[swinging & ~left_higher, 1] = False
    return enforce_durations(labels, options.min_contact_frames, options.min_gap_frames)


def contact_weights(labels: np.ndarray, blend_frames: int) -> np.ndarray:
    """``(T, F)`` soft weights in ``[0, 1]``: 1 inside each contact, ramping over ``blend_frames``
    frames at both of its ends, 0 outside."""
    weights = np.zeros(labels.shape, dtype=np.float64)
    for foot in range(labels.shape[1]):
        starts, ends = _runs(labels[:, foot])
        for start, end in zip(starts, ends):
            index = np.arange(start, end)
            edge = np.minimum(index - start, end - 1 - index)
            weights[start:end, foot] = np.minimum(1.0, (edge + 1) / (blend_frames + 1))
    return weights


def foot_lock_offsets(
    foot_positions: np.ndarray,
    labels: np.ndarray,
    blend_frames: int = 2,
    floor_height: float | None = 0.0,
    foot_heights: np.ndarray | None = None,
) -> np.ndarray:
    """Per-frame root offsets that stop the feet in contact from sliding.

    Horizontally (x, z) each frame's offset cancels the weighted mean velocity of the feet in
    contact, so a planted foot stays where it was when the contact began; the offset is held
    between contacts (continuous, no jump back).  Vertically (when ``floor_height`` is given) the
    offset puts the feet in contact at ``floor_height`` and is interpolated linearly between
    contacts.

    Args:
        foot_positions: ``(T, F, 3)`` world positions of the contact joints, metres, Y up.
        labels: ``(T, F)`` bool contact labels.
        blend_frames: fade-in/out length of each contact, frames.
        floor_height: floor level in metres, or ``None`` to leave heights alone.
        foot_heights: ``(T, F)`` heights of the feet's lowest points (:func:`sole_heights`) to put
            on the floor; default the ``y`` of ``foot_positions``.

    Returns:
        ``(T, 3)`` offsets to add to the root translation (and hence to every point).
    """
    foot_positions = np.asarray(foot_positions, dtype=np.float64)
    if foot_positions.ndim != 3 or foot_positions.shape[2] != 3 or labels.shape != foot_positions.shape[:2]:
        raise ValueError(f"foot_positions must be (T, F, 3) and labels (T, F), got {foot_positions.shape}, {labels.shape}")
    weights = contact_weights(labels, blend_frames)
    total = weights.sum(axis=1)
    velocity = np.diff(foot_positions, axis=0, prepend=foot_positions[:1])
    correction = -(weights[..., None] * velocity).sum(axis=1) / np.maximum(total, 1.0)[:, None]
    offsets = np.cumsum(correction, axis=0)
    offsets[:, 1] = 0.0
    if floor_height is not None:
        touching = total > 0
        if np.any(touching):
            low = foot_positions[..., 1] if foot_heights is None else np.asarray(foot_heights, dtype=np.float64)
            heights = (weights * low).sum(axis=1)[touching] / total[touching]
            frames = np.arange(len(total))
            offsets[:, 1] = np.interp(frames, frames[touching], floor_height - heights)
    return offsets


def smooth_quaternions(quaternions: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along time (axis 0) of ``(T, ..., 4)`` XYZW quaternions.

    Signs are first made continuous (never flipped by the filter), then each component is
    filtered (``sigma`` frames, edges repeated) and the result renormalised.  ``sigma = 0``
    returns a copy.
    """
    quaternions = np.asarray(quaternions, dtype=np.float64)
    if sigma <= 0 or quaternions.shape[0] < 2:
        return quaternions.copy()
    continuous = quat_make_continuous(quaternions, dim=0)
    smoothed = gaussian_filter1d(continuous, sigma=sigma, axis=0, mode="nearest")
    return smoothed / np.linalg.norm(smoothed, axis=-1, keepdims=True)


def translate_root(motion: Motion, offsets: np.ndarray) -> Motion:
    """The motion with ``(T, 3)`` world offsets added to the root translation.

    Per-camera root positions move by the same offset seen from each camera
    (``R_world_from_cam^T @ offset``) so that the implied camera poses do not change.
    """
    cameras = motion.cameras
    if cameras is not None:
        world_from_cam = quat_to_matrix(motion.rotations[:, 0])[None] @ np.swapaxes(
            quat_to_matrix(cameras.root_rotations), -1, -2
        )
        camera_offsets = np.einsum("ktji,tj->kti", world_from_cam, offsets)
        cameras = replace(cameras, root_positions=cameras.root_positions + camera_offsets)
    return replace(motion, root_positions=motion.root_positions + offsets, cameras=cameras)


def remove_foot_skate(motion: Motion, labels: np.ndarray, options: CleanupOptions) -> Motion:
    """Root-translation foot lock (see :func:`foot_lock_offsets`): the toe bases stop sliding and,
    when ``options.floor`` is on, the soles (:func:`sole_heights`) touch ``y = 0`` during contacts."""
    points = motion_points(motion)
    offsets = foot_lock_offsets(
        points[:, list(FOOT_JOINTS)], labels, options.blend_frames, 0.0 if options.floor else None,
        foot_heights=sole_heights(points, motion.skeleton),
    )
    return translate_root(motion, offsets)


def lift_above_floor(motion: Motion, frames: int = 3) -> Motion:
    """The motion with the root raised where a sole point (:func:`sole_heights`) is below ``y = 0``."""
    lowest = sole_heights(motion_points(motion), motion.skeleton).min(axis=1)
    offsets = np.zeros((motion.num_frames, 3))
    offsets[:, 1] = floor_lift(lowest, frames)
    return translate_root(motion, offsets)


def smooth_motion_rotations(motion: Motion, sigma: float) -> Motion:
    """All joint rotations (and the per-camera root rotations) smoothed with :func:`smooth_quaternions`."""
    if sigma <= 0:
        return motion
    cameras = motion.cameras
    if cameras is not None:
        rotations = np.swapaxes(smooth_quaternions(np.swapaxes(cameras.root_rotations, 0, 1), sigma), 0, 1)
        cameras = replace(cameras, root_rotations=rotations)
    return replace(motion, rotations=smooth_quaternions(motion.rotations, sigma), cameras=cameras)

"""Detector-like noise on projected 2D keypoints.

A real 2D detector (OpenPose, RTMPose, MediaPipe ...) makes errors that scale with the person's
size in the image, larger at the extremities, correlated over time; it sometimes jumps far
off, swaps left and right, misses joints (occlusion) or the whole person for some frames, and
its confidence drops when it is wrong; some detectors have no foot keypoints at all.  Joints
hidden behind the torso (:func:`self_occluded`) are worse on every count: more jitter, a
structured error (pulled towards the visible joint of the other side, as detectors do) and a
low confidence.  Confidence is tied to the error twice: a view's peak confidence falls with its
quality factor (worse views are less confident throughout) and each joint's confidence falls
with its own error from about the jitter's size on.  :func:`detector_keypoints` imitates all of these on
exact projections.  ``level`` scales every effect: ``0`` gives the exact projections with
confidence 1 (points behind the camera or outside the image are always missing).

Keypoints are ``(K, T, N, 3)``: pixel ``x, y`` (origin top-left, y down) and confidence ``c``;
missing joints have ``c = 0`` and ``x = y = 0``.  The body size of a view and frame is the
larger side of the bounding box of its projected input joints, in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from flex2anim.skeleton import INPUT_INDICES, INPUT_JOINT_NAMES, NUM_INPUT_JOINTS, POINT_MIRROR

#: Relative 2D error of each input joint (``INPUT_JOINT_NAMES`` order): extremities are harder.
JOINT_NOISE_SCALE: dict[str, float] = {
    "pelvis": 1.0, "right_hip": 1.1, "right_knee": 1.2, "right_ankle": 1.5, "left_hip": 1.1,
    "left_knee": 1.2, "left_ankle": 1.5, "spine": 1.2, "thorax": 1.0, "neck_nose": 1.1,
    "head_top": 1.8, "left_shoulder": 1.0, "left_elbow": 1.3, "left_wrist": 1.7,
    "right_shoulder": 1.0, "right_elbow": 1.3, "right_wrist": 1.7, "left_big_toe": 1.6,
    "right_big_toe": 1.6,
}
_SCALE = np.array([JOINT_NOISE_SCALE[n] for n in INPUT_JOINT_NAMES])
_TOES = np.array([n.endswith("big_toe") for n in INPUT_JOINT_NAMES])
_PELVIS, _THORAX = INPUT_JOINT_NAMES.index("pelvis"), INPUT_JOINT_NAMES.index("thorax")
_TORSO_PAIRS = tuple(
    (INPUT_JOINT_NAMES.index(f"left_{j}"), INPUT_JOINT_NAMES.index(f"right_{j}")) for j in ("shoulder", "hip")
)
_TORSO_CORNERS = tuple(i for pair in _TORSO_PAIRS for i in pair)
_LIMBS = np.array([n not in ("pelvis", "spine", "thorax", "neck_nose", "head_top") for n in INPUT_JOINT_NAMES])
#: Left/right swap of the input joints (indices into ``INPUT_JOINT_NAMES``).
INPUT_MIRROR: tuple[int, ...] = tuple(
    INPUT_INDICES.index(POINT_MIRROR[i]) for i in INPUT_INDICES
)


@dataclass(frozen=True)
class NoiseConfig:
    """Detector error model at ``level = 1``; rates are per frame (at any fps).

    Attributes:
        jitter: per-joint 2D error std as a fraction of the body size (times
            ``JOINT_NOISE_SCALE``); its variance is split between a constant offset per view
            and joint (``bias_share``: detectors place joints differently from the mocap),
            white noise (``white_share``) and AR(1) noise (the rest).
        bias_share, white_share: the variance fractions above.
        correlation: one-frame coefficient of the AR(1) part.
        view_quality: log-uniform range of a per-view error multiplier.
        outlier_rate: probability that a joint starts a jump in a frame (a constant offset for
            the jump's frames).
        outlier_scale: jump std as a fraction of the body size.
        swap_rate: probability that a view starts a left/right swap in a frame.
        drop_rate: probability that a joint starts a dropout (occlusion) in a frame,
            times ``JOINT_NOISE_SCALE``.
        view_drop_prob: probability that a view loses the whole person for a while.
        run_length: ``(low, high)`` frames of a jump, swap or joint dropout run.
        view_drop_length: ``(low, high)`` frames of a whole-view dropout.
        no_toes_prob: probability that a view comes from a detector without foot keypoints
            (COCO-17 and the like): its big toes are missing in every frame.
        occluded_jitter: error multiplier of a joint hidden behind the torso.
        occluded_pull: uniform range of the fraction of the way from a hidden joint to its
            other-side counterpart by which it is misplaced (one value per view and joint).
        occluded_drop_rate: extra dropout start probability per frame of a hidden joint.
        occluded_confidence: confidence multiplier of a hidden joint.
        torso_half_width: the torso's half width (and half depth) for :func:`self_occluded`, as a
            fraction of its length (pelvis to thorax; 0.13 m on the default skeleton's 0.48 m).
        confidence_range: a view's peak confidence runs from ``high`` (best quality factor)
            to ``low`` (worst), linearly in the log of the quality factor.
        confidence_peak_sigma: std of the view peak's own noise (then clipped to the range).
        confidence_floor: the fraction of the peak that a far-off joint keeps.
        confidence_error: the error (fraction of body size) at which the confidence's
            error-dependent part falls to ``exp(-1/2)``.
        confidence_sigma: std of the confidence's own noise.
    """

    jitter: float = 0.012
    bias_share: float = 0.5
    white_share: float = 0.2
    correlation: float = 0.7
    view_quality: tuple[float, float] = (0.6, 1.8)
    outlier_rate: float = 0.002
    outlier_scale: float = 0.15
    swap_rate: float = 0.004
    drop_rate: float = 0.004
    view_drop_prob: float = 0.08
    run_length: tuple[int, int] = (1, 8)
    view_drop_length: tuple[int, int] = (3, 24)
    no_toes_prob: float = 0.25
    occluded_jitter: float = 2.0
    occluded_pull: tuple[float, float] = (0.0, 0.6)
    occluded_drop_rate: float = 0.05
    occluded_confidence: float = 0.5
    torso_half_width: float = 0.27
    confidence_range: tuple[float, float] = (0.5, 0.98)
    confidence_peak_sigma: float = 0.04
    confidence_floor: float = 0.3
    confidence_error: float = 0.025
    confidence_sigma: float = 0.04


def body_size(pixels: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(K, T)`` larger bounding-box side in pixels of the ``valid`` ``(K, T, N)`` points
    ``(K, T, N, 2)`` (1 where fewer than two are valid)."""
    high = np.where(valid[..., None], pixels, -np.inf).max(axis=2)
    low = np.where(valid[..., None], pixels, np.inf).min(axis=2)
    size = np.where(valid.sum(axis=2) >= 2, (high - low).max(axis=-1), 0.0)
    return np.maximum(size, 1.0)


def _runs(rng: np.random.Generator, starts: np.ndarray, length: tuple[int, int]) -> np.ndarray:
    """Extend each True of ``starts`` ``(K, T, ...)`` forward in time (axis 1) by a random length."""
    mask = np.zeros_like(starts)
    for index in np.argwhere(starts):
        run = rng.integers(length[0], length[1] + 1)
        mask[(index[0], slice(index[1], index[1] + run)) + tuple(index[2:])] = True
    return mask


def self_occluded(points: np.ndarray, pixels: np.ndarray, focal_px: np.ndarray,
                  half_width: float = NoiseConfig.torso_half_width) -> np.ndarray:
    """``(K, T, N)`` bool: limb joints hidden behind the torso.

    The torso is the 2D segment from the pelvis to the thorax, widened to the larger of half
    the 2D shoulder (or hip) distance and its half width at its depth; a limb joint (not pelvis,
    spine, thorax, neck/nose or head top) is hidden when it lies inside that region in 2D and more
    than the half width behind the torso's centre. The half width is ``half_width`` times the
    torso's 3D length, so the mask does not change when the whole scene is scaled about the
    camera (the 2D does not): with a width in metres, how often a joint is hidden told the body's
    absolute size, which no real detection tells.

    Args:
        points: ``(K, T, N, 3)`` camera-frame input joints, metres (z forward).
        pixels: ``(K, T, N, 2)`` their exact projections.
        focal_px: ``(K, T)`` focal lengths in pixels.
        half_width: the torso's half width and half depth, a fraction of its length (pelvis to thorax).
    """
    pelvis, thorax = pixels[..., _PELVIS, :], pixels[..., _THORAX, :]
    depth = points[..., list(_TORSO_CORNERS), 2].mean(-1)
    half = half_width * np.linalg.norm(points[..., _THORAX, :] - points[..., _PELVIS, :], axis=-1)
    spans = [np.linalg.norm(pixels[..., a, :] - pixels[..., b, :], axis=-1) / 2.0 for a, b in _TORSO_PAIRS]
    width = np.maximum(np.maximum(*spans), half * focal_px / np.maximum(depth, 1e-3))
    axis = thorax - pelvis
    along = np.einsum("...nd,...d->...n", pixels - pelvis[..., None, :], axis) / np.maximum((axis**2).sum(-1), 1e-9)[..., None]
    nearest = pelvis[..., None, :] + np.clip(along, 0.0, 1.0)[..., None] * axis[..., None, :]
    inside = np.linalg.norm(pixels - nearest, axis=-1) < width[..., None]
    behind = points[..., 2] > (depth + half)[..., None]
    return inside & behind & _LIMBS


def detector_keypoints(
    rng: np.random.Generator,
    pixels: np.ndarray,
    visible: np.ndarray,
    image_size: np.ndarray,
    level: float = 1.0,
    config: NoiseConfig = NoiseConfig(),
    occluded: np.ndarray | None = None,
) -> np.ndarray:
    """Noisy detector output from exact projections.

    Args:
        rng: the random generator.
        pixels: ``(K, T, N, 2)`` exact pixel positions of the ``N = NUM_INPUT_JOINTS`` joints.
        visible: ``(K, T, N)`` bool, points in front of the camera.
        image_size: ``(K, 2)`` width and height in pixels.
        level: noise level (0 = exact, 1 = the config's detector).
        config: the error model.
        occluded: ``(K, T, N)`` bool, joints hidden behind the body (:func:`self_occluded`);
            none when omitted.

    Returns:
        ``(K, T, N, 3)`` float64 keypoints ``x, y, c``; ``c = 0`` (and ``x = y = 0``) for missing
        joints, including those outside the image.
    """
    if pixels.shape[2] != NUM_INPUT_JOINTS or pixels.shape[:3] != visible.shape:
        raise ValueError(f"expected (K, T, {NUM_INPUT_JOINTS}, 2) pixels and (K, T, N) visibility")
    if level < 0:
        raise ValueError(f"noise level must be >= 0, got {level}")
    views, frames, joints = visible.shape
    size = body_size(pixels, visible)
    if level == 0:
        noisy, confidence = pixels.copy(), np.ones(visible.shape)
    else:
        log_quality = rng.uniform(*np.log(config.view_quality), views)
        quality = np.exp(log_quality)[:, None, None]
        hidden = np.zeros(visible.shape, dtype=bool) if occluded is None else occluded
        sigma = level * config.jitter * quality * _SCALE * size[..., None]
        sigma = np.where(hidden, config.occluded_jitter * sigma, sigma)
        coefficient = config.correlation
        white = rng.standard_normal((views, frames, joints, 2))
        drive = rng.standard_normal((views, frames, joints, 2))
        drive[:, 0] /= np.sqrt(1.0 - coefficient**2)
        correlated = lfilter([np.sqrt(1.0 - coefficient**2)], [1.0, -coefficient], drive, axis=1)
        bias = rng.standard_normal((views, 1, joints, 2))
        shares = np.sqrt([config.bias_share, config.white_share, 1.0 - config.bias_share - config.white_share])
        error = sigma[..., None] * (shares[0] * bias + shares[1] * white + shares[2] * correlated)
        # A hidden joint is drawn towards its visible other-side joint (one pull per view and joint).
        pull = level * rng.uniform(*config.occluded_pull, (views, 1, joints, 1))
        error = np.where(hidden[..., None], error + pull * (pixels[:, :, list(INPUT_MIRROR)] - pixels), error)

        # A jump keeps the offset drawn at its start (a detector locked on a wrong place).
        starts = rng.random((views, frames, joints)) < level * config.outlier_rate
        jumps = _runs(rng, starts, config.run_length)
        jump = rng.standard_normal((views, frames, joints, 2)) * config.outlier_scale * size[..., None, None]
        latest = np.maximum.accumulate(np.where(starts, np.arange(frames)[:, None], 0), axis=1)
        jump = np.take_along_axis(jump, latest[..., None], axis=1)
        error = np.where(jumps[..., None], error + jump, error)

        low, high = config.confidence_range
        span = np.log(config.view_quality[1] / config.view_quality[0])
        worst = (log_quality - np.log(config.view_quality[0])) / span if span > 0 else np.zeros(views)
        peak = high - (high - low) * worst + rng.normal(0.0, config.confidence_peak_sigma, views)
        peak = np.clip(peak, low, high)[:, None, None]
        relative = np.linalg.norm(error, axis=-1) / (config.confidence_error * size[..., None])
        fall = config.confidence_floor + (1.0 - config.confidence_floor) * np.exp(-0.5 * relative**2)
        confidence = peak * fall + rng.normal(0.0, config.confidence_sigma, relative.shape)
        confidence = np.where(hidden, config.occluded_confidence * confidence, confidence)
        noisy = pixels + error

        drop_rate = np.minimum(level * (config.drop_rate * _SCALE + config.occluded_drop_rate * hidden), 1.0)
        dropped = _runs(rng, rng.random((views, frames, joints)) < drop_rate, config.run_length)
        view_drops = np.zeros((views, frames), dtype=bool)
        for view in np.flatnonzero(rng.random(views) < min(level * config.view_drop_prob, 1.0)):
            run = rng.integers(config.view_drop_length[0], config.view_drop_length[1] + 1)
            start = rng.integers(0, frames)
            view_drops[view, start:start + run] = True
        no_toes = rng.random(views) < min(level * config.no_toes_prob, 1.0)
        dropped |= no_toes[:, None, None] & _TOES
        confidence = np.where(dropped | view_drops[..., None], 0.0, np.clip(confidence, 0.02, 1.0))

    present = visible & (confidence > 0) & np.all((noisy >= 0) & (noisy < image_size[:, None, None, :]), axis=-1)
    out = np.where(present[..., None], np.concatenate([noisy, confidence[..., None]], axis=-1), 0.0)
    if level > 0:
        # A swap exchanges whole detections, confidences included (detectors swap confidently).
        swaps = _runs(rng, rng.random((views, frames)) < level * config.swap_rate, config.run_length)
        out = np.where(swaps[..., None, None], out[:, :, list(INPUT_MIRROR)], out)
    return out

"""Model input normalisation of 2D keypoints, shared by training-data synthesis and inference.

Pixels are first expressed in *image units*: ``u = (x - width / 2) / F0`` and
``v = (y - height / 2) / F0`` with ``F0 = max(width, height)``, so that a camera's focal length in
image units is ``f' = f_px / F0`` (about 1 for a normal lens).  Each view and frame is then
centred on the confidence-weighted pelvis (hip midpoint, falling back to the weighted mean) and
divided by the clip's median 2D body size, so the pose part is translation and scale invariant.
A view's frame with fewer than :data:`MIN_FRAME_JOINTS` detected joints is treated as empty (no
pose, no centre, no size of its own: one or two points have no body size).
Three per-frame context channels keep what the pose part removes: the centre ``(u, v)`` and the
log of the frame's body size in image units (which, with the bone lengths, tells the depth).

Layout of the last axis of :func:`model_inputs` (``INPUT_CHANNELS`` values)::

    [x_0, y_0, c_0, ..., x_{N-1}, y_{N-1}, c_{N-1}, u_centre, v_centre, log_size]

with ``N = NUM_INPUT_JOINTS`` in ``skeleton.INPUT_JOINT_NAMES`` order; missing joints
(``c = 0``) have ``x = y = 0``.

Root depth: without intrinsics only ``z / f'`` is observable (``z`` the root's depth in metres,
``f'`` the focal length in image units): with weak perspective ``log_size ~ log(f' * S / z)``
for a body of 3D size ``S``.  The model predicts ``z / f'``; camera-frame
root positions follow as ``(u, v, f') * z / f'`` with ``f'`` given or :data:`DEFAULT_FOCAL`.
"""

from __future__ import annotations

import numpy as np

from flex2anim.camera import DEFAULT_FOCAL as DEFAULT_FOCAL  # noqa: F401 (re-exported: the depth convention's default)
from flex2anim.skeleton import H36M_NAMES, NUM_INPUT_JOINTS

INPUT_CHANNELS = NUM_INPUT_JOINTS * 3 + 3
#: The channels of that layout: the normalised pose ``x, y, c`` per joint (and its confidences ``c``),
#: the centre ``(u, v)``, ``log_size``.
POSE_CHANNELS = slice(0, NUM_INPUT_JOINTS * 3)
CONFIDENCE_CHANNELS = slice(2, NUM_INPUT_JOINTS * 3, 3)
CENTRE_CHANNELS = slice(NUM_INPUT_JOINTS * 3, NUM_INPUT_JOINTS * 3 + 2)
LOG_SIZE_CHANNEL = NUM_INPUT_JOINTS * 3 + 2
#: A view's frame with fewer detected input joints than this counts as empty.
MIN_FRAME_JOINTS = 3
_HIPS = (H36M_NAMES.index("left_hip"), H36M_NAMES.index("right_hip"))
_EPS = 1e-6


def pixels_to_image_units(points: np.ndarray, width: np.ndarray | float, height: np.ndarray | float) -> np.ndarray:
    """``(..., 2)`` pixel coordinates (origin top-left, y down) to image units (origin centre).

    ``width``/``height`` broadcast against ``points[..., 0]``.
    """
    width = np.asarray(width, dtype=np.float64)
    height = np.asarray(height, dtype=np.float64)
    scale = np.maximum(width, height)[..., None]
    centre = np.stack(np.broadcast_arrays(width / 2.0, height / 2.0), axis=-1)
    return (points - centre) / scale


def model_inputs(keypoints: np.ndarray, width: np.ndarray | float, height: np.ndarray | float) -> np.ndarray:
    """Normalised network input from pixel keypoints.

    Args:
        keypoints: ``(..., T, N, 3)`` pixel ``x, y`` and confidence ``c`` in ``[0, 1]`` for the
            ``N = NUM_INPUT_JOINTS`` input joints of one view (leading axes: batch, views).
        width, height: image size in pixels, broadcast against the leading axes ``...``.

    Returns:
        ``(..., T, INPUT_CHANNELS)`` float32 (see the module docstring).
    """
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.ndim < 3 or keypoints.shape[-2:] != (NUM_INPUT_JOINTS, 3):
        raise ValueError(f"keypoints must be (..., T, {NUM_INPUT_JOINTS}, 3), got {keypoints.shape}")
    width = np.asarray(width, dtype=np.float64)[..., None, None]
    height = np.asarray(height, dtype=np.float64)[..., None, None]
    conf = np.clip(np.nan_to_num(keypoints[..., 2]), 0.0, 1.0)
    conf = np.where(((conf > 0).sum(-1) >= MIN_FRAME_JOINTS)[..., None], conf, 0.0)
    uv = pixels_to_image_units(np.nan_to_num(keypoints[..., :2]), width, height)

    weight_sum = conf.sum(-1, keepdims=True)
    mean = (uv * conf[..., None]).sum(-2) / np.maximum(weight_sum, _EPS)
    hip_c = conf[..., list(_HIPS)]
    hips = (uv[..., list(_HIPS), :] * hip_c[..., None]).sum(-2) / np.maximum(hip_c.sum(-1, keepdims=True), _EPS)
    centre = np.where(hip_c.sum(-1, keepdims=True) > _EPS, hips, mean)

    rel = uv - centre[..., None, :]
    spread = np.sqrt((conf * (rel**2).sum(-1)).sum(-1) / np.maximum(weight_sum[..., 0], _EPS))
    frame_valid = weight_sum[..., 0] > _EPS
    size = _clip_median(spread, frame_valid)
    pose = np.where(conf[..., None] > 0, rel / size[..., None, None, None], 0.0)
    log_size = np.log(np.maximum(np.where(frame_valid, spread, size[..., None]), _EPS))
    centre = np.where(frame_valid[..., None], centre, 0.0)

    flat = np.concatenate([pose, conf[..., None]], axis=-1).reshape(keypoints.shape[:-2] + (NUM_INPUT_JOINTS * 3,))
    return np.concatenate([flat, centre, log_size[..., None]], axis=-1).astype(np.float32)


def _clip_median(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Median over the time axis (last) of the valid entries; 1 where none is valid."""
    masked = np.where(valid, values, np.nan)
    with np.errstate(all="ignore"):
        out = np.nanmedian(np.where(np.any(valid, -1, keepdims=True), masked, 1.0), axis=-1)
    return np.where(np.isfinite(out) & (out > _EPS), out, 1.0)

"""Frame-rate conversion: keypoint clips to the network's training rate, its per-frame outputs back.

The network is trained at one frame rate (30 fps, +-20 %; stored as ``fps`` in the model file's
metadata); a clip at another rate has other joint speeds than it learnt.  :func:`to_model_rate`
resamples ``(K, T, N, 3)`` pixel keypoints to the model's rate and tells where the clip's own
frames fall among the resampled ones; :func:`resample_outputs` brings the per-frame outputs back
(rotations slerped, depths and contacts interpolated linearly).

Positions are fractional frame indices (frame ``i`` at time ``i / fps``).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from flex2anim.rotations import matrix_to_quat, quat_to_matrix

#: Relative frame-rate difference below which a clip runs at its own rate.
RATE_TOLERANCE = 0.01


class PerFrameOutputs(Protocol):
    """What :func:`resample_outputs` reads (``flex2anim.inference.RawPrediction``)."""

    local_rotations: np.ndarray
    root_rotations: np.ndarray
    root_depth: np.ndarray
    contacts: np.ndarray


def interpolate_linear(values: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``(N, ...)`` values at ``(T,)`` fractional frame indices."""
    low = np.floor(indices).astype(np.int64)
    high = np.minimum(low + 1, values.shape[0] - 1)
    alpha = (indices - low).reshape((-1,) + (1,) * (values.ndim - 1))
    return values[low] * (1.0 - alpha) + values[high] * alpha


def interpolate_quats(quats: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Slerp ``(N, ..., 4)`` unit XYZW quaternions at ``(T,)`` fractional frame indices ->
    ``(T, ..., 4)`` (shortest arc; numpy, as this runs for every training sample)."""
    low = np.floor(indices).astype(np.int64)
    high = np.minimum(low + 1, quats.shape[0] - 1)
    alpha = (indices - low).reshape((-1,) + (1,) * (quats.ndim - 1))
    q0, q1 = quats[low], quats[high]
    dot = (q0 * q1).sum(-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    angle = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    sin = np.sin(angle)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - alpha, np.sin((1.0 - alpha) * angle) / safe)
    w1 = np.where(near, alpha, np.sin(alpha * angle) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def interpolate_rotations(matrices: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Slerp ``(N, ..., 3, 3)`` rotation matrices at ``(T,)`` fractional frame indices."""
    quats = np.asarray(matrix_to_quat(np.asarray(matrices, dtype=np.float64)))
    return np.asarray(quat_to_matrix(interpolate_quats(quats, indices)))


def rate_positions(frames: int, fps: float, target_fps: float) -> np.ndarray:
    """``(T',)`` positions, in a clip of ``frames`` frames at ``fps``, of the frames at
    ``target_fps`` over the same time span (``0, fps / target_fps, ...``; at least one)."""
    if frames < 1 or fps <= 0 or target_fps <= 0:
        raise ValueError(f"need frames >= 1 and positive rates, got {frames}, {fps}, {target_fps}")
    step = fps / target_fps
    return np.arange(int(np.floor((frames - 1) / step + 1e-9)) + 1) * step


def resample_keypoints(keypoints: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``(K, T, N, 3)`` pixel keypoints (``x, y, c``; missing ``c = 0``) at ``(T',)`` fractional
    frame positions -> ``(K, T', N, 3)``: linear between two detections, else the nearer frame's
    value as it is (a missing joint stays missing)."""
    low = np.floor(positions).astype(np.int64)
    high = np.minimum(low + 1, keypoints.shape[1] - 1)
    alpha = (positions - low)[None, :, None, None]
    before, after = keypoints[:, low], keypoints[:, high]
    both = (np.nan_to_num(before[..., 2]) > 0) & (np.nan_to_num(after[..., 2]) > 0)
    nearest = np.where(alpha >= 0.5, after, before)
    return np.where(both[..., None], before * (1.0 - alpha) + after * alpha, nearest)


def resample_at_times(keypoints: np.ndarray, fps: float, times: np.ndarray) -> np.ndarray:
    """``(T, N, 3)`` pixel keypoints of one view at ``fps`` -> ``(len(times), N, 3)`` at ``times``
    (seconds of the view's own clock, frame ``i`` at ``i / fps``): :func:`resample_keypoints`
    between frames; a time before the first frame or after the last is missing (``0``)."""
    position = np.asarray(times, dtype=np.float64) * fps
    count = len(keypoints)
    inside = (position >= -1e-9) & (position <= count - 1 + 1e-9)
    if count == 0:
        return np.zeros((len(position),) + keypoints.shape[1:])
    out = resample_keypoints(np.asarray(keypoints, dtype=np.float64)[None], np.clip(position, 0.0, count - 1))[0]
    out[~inside] = 0.0
    return out


def to_model_rate(keypoints: np.ndarray, fps: float, model_fps: float) -> tuple[np.ndarray, np.ndarray | None]:
    """``(K, T, N, 3)`` keypoints at ``fps`` to the model's rate.

    Returns:
        ``(keypoints at model_fps (K, T', N, 3), positions (T,) of the clip's frames among the
        resampled ones)``; the keypoints themselves and ``None`` when the rates differ by less
        than :data:`RATE_TOLERANCE`.
    """
    if abs(fps / model_fps - 1.0) <= RATE_TOLERANCE:
        return keypoints, None
    frames = keypoints.shape[1]
    resampled = resample_keypoints(keypoints, rate_positions(frames, fps, model_fps))
    back = np.minimum(np.arange(frames) * (model_fps / fps), resampled.shape[1] - 1)
    return resampled, back


def resample_outputs(outputs: PerFrameOutputs, positions: np.ndarray) -> dict[str, np.ndarray]:
    """The per-frame outputs at ``(T,)`` positions among their ``T'`` frames, float32:
    ``local_rotations (T, J, 3, 3)``, ``root_rotations (K, T, 3, 3)``, ``root_depth (K, T)``,
    ``contacts (T, 2)`` (shared bone lengths need nothing)."""
    root = interpolate_rotations(np.swapaxes(outputs.root_rotations, 0, 1), positions)
    return {
        "local_rotations": interpolate_rotations(outputs.local_rotations, positions).astype(np.float32),
        "root_rotations": np.swapaxes(root, 0, 1).astype(np.float32),
        "root_depth": interpolate_linear(outputs.root_depth.T, positions).T.astype(np.float32),
        "contacts": interpolate_linear(outputs.contacts, positions).astype(np.float32),
    }

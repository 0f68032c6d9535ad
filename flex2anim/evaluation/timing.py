"""How far one detector's keypoints trail another's in time, on the same video.

A detector may report a frame's pose late (a filter over time, a region of interest carried from
the previous frame), by an amount that can differ between cameras. To the synchronisation a view
whose detections trail by ``d`` frames more looks exactly as if it had started ``d`` frames
earlier, so scoring recovered offsets against known cuts needs these delays.
"""

from __future__ import annotations

import numpy as np

from flex2anim.resample import resample_at_times

#: Shifts tried, frames (0.05-frame steps within +-3).
SHIFTS = np.linspace(-3, 3, 121)
#: Frames left out at each end (where a shifted track has no data).
MARGIN = 10


def detector_delay(ours: np.ndarray, theirs: np.ndarray, fps: float) -> tuple[float, float]:
    """``(delay, residual)``: the shift ``d`` (frames, :data:`SHIFTS`) for which ``ours[t]`` best
    matches ``theirs`` at ``t - d``, and the median remaining distance (pixels).

    Args:
        ours, theirs: ``(T, N, 3)`` pixel ``x, y`` and confidence (``c = 0`` missing) of the same
            ``N`` joints of one video at ``fps``; each joint's mean difference between the two is
            removed (detectors place joints differently).
    """
    if ours.shape != theirs.shape or ours.ndim != 3 or ours.shape[-1] != 3:
        raise ValueError(f"need two (T, N, 3) keypoint arrays of one shape, got {ours.shape} and {theirs.shape}")
    if len(ours) <= 2 * MARGIN:
        raise ValueError(f"need more than {2 * MARGIN} frames, got {len(ours)}")
    t = np.arange(MARGIN, len(ours) - MARGIN)
    best = (0.0, np.inf)
    for shift in SHIFTS:
        other = resample_at_times(theirs, fps, (t - shift) / fps)
        both = (ours[t, :, 2] > 0) & (other[..., 2] > 0)
        gap = np.where(both[..., None], ours[t, :, :2] - other[..., :2], np.nan)
        residual = float(np.nanmedian(np.linalg.norm(gap - np.nanmean(gap, axis=0), axis=-1)))
        if residual < best[1]:
            best = (float(shift), residual)
    return best

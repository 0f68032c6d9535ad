"""A human-readable summary of a keypoint clip (``flex2anim inspect``)."""

from __future__ import annotations

import numpy as np

from flex2anim.keypoints.clip import KeypointClip
from flex2anim.keypoints.layouts import layout_names

#: How many of the most often missing joints are listed per view.
WORST_JOINTS = 5


def describe_clip(clip: KeypointClip) -> str:
    """Several lines: source, layout, fps, frames, then per view its image size (and whether it
    was estimated), missing-joint rate, frames without any keypoint and its worst joints, then
    the clip's notes and warnings."""
    names = layout_names(clip.layout)
    lines = [
        f"source: {clip.source}",
        f"layout: {clip.layout} ({len(names)} keypoints)",
        f"fps: {clip.fps:g}",
        f"frames: {clip.num_frames} ({clip.num_frames / clip.fps:.2f} s)",
        f"views: {clip.num_views}",
    ]
    for view in clip.views:
        rate = view.missing_rate()
        empty = int(np.sum(~np.any(view.keypoints[..., 2] > 0, axis=1)))
        size = f"{view.width}x{view.height}" + (" (estimated)" if view.size_estimated else "")
        lines.append(
            f"  {view.name}: {size}, {100 * rate.mean():.1f}% joints missing, {empty} frames without keypoints"
        )
        worst = [j for j in np.argsort(-rate, kind="stable")[:WORST_JOINTS] if rate[j] > 0]
        if worst:
            lines.append("    most missing: " + ", ".join(f"{names[j]} {100 * rate[j]:.0f}%" for j in worst))
    lines.extend(f"note: {note}" for note in clip.notes)
    lines.extend(f"warning: {warning}" for warning in clip.warnings)
    return "\n".join(lines)

"""The multi-view 2D keypoint clip, the one data type every reader returns, and its validation."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.layouts import LAYOUTS, layout_names

#: Most views a clip may have.
MAX_VIEWS = 8
#: Largest image width or height in pixels.
MAX_IMAGE_SIDE = 65536
#: A keypoint further than this fraction of the image size beyond the border is off-screen.
OFFSCREEN_MARGIN = 0.05
#: A view with more than this fraction of its detected keypoints off-screen is refused.
MAX_OFFSCREEN = 0.5


@dataclass(frozen=True)
class View:
    """One camera's keypoint track.

    Attributes:
        name: camera name (unique within a clip).
        width, height: image size in pixels.
        keypoints: ``(T, N, 3)`` float64: pixel ``x, y`` (origin at the top-left image corner,
            x right, y down) and confidence ``c`` in ``[0, 1]`` for the ``N`` keypoints of the
            clip's layout. A missing keypoint has ``c = 0`` and ``x = y = 0``.
        size_estimated: True when the image size was guessed from the keypoint extent.
    """

    name: str
    width: int
    height: int
    keypoints: np.ndarray
    size_estimated: bool = False

    @property
    def num_frames(self) -> int:
        return int(self.keypoints.shape[0])

    def missing_rate(self) -> np.ndarray:
        """``(N,)`` fraction of frames in which each keypoint is missing (``c = 0``)."""
        return (self.keypoints[..., 2] <= 0).mean(axis=0)


@dataclass(frozen=True)
class KeypointClip:
    """Synchronised 2D keypoints of one person seen by 1 to 8 cameras.

    Attributes:
        fps: frame rate in frames per second, shared by all views.
        layout: keypoint layout name, a key of :data:`flex2anim.keypoints.layouts.LAYOUTS`.
        views: the cameras; all have the same frame count ``T``.
        source: where the clip was read from (for messages).
        notes: assumptions made while reading (e.g. an estimated image size), for the user.
        warnings: data changed or left out while reading (off-screen keypoints marked missing,
            views without any keypoint dropped), for the user.
    """

    fps: float
    layout: str
    views: tuple[View, ...]
    source: str = ""
    notes: tuple[str, ...] = field(default=())
    warnings: tuple[str, ...] = field(default=())

    @property
    def num_frames(self) -> int:
        return self.views[0].num_frames if self.views else 0

    @property
    def num_views(self) -> int:
        return len(self.views)


def finite_number(value: object) -> float | None:
    """``value`` as a float when it is a finite JSON number (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if np.isfinite(number) else None


def clean_keypoints(keypoints: np.ndarray) -> np.ndarray:
    """Mark keypoints with ``c <= 0`` missing (``x = y = c = 0``) in a copy of a ``(..., 3)`` array.

    Non-finite values are kept so that :func:`validate_clip` reports them.
    """
    out = np.array(keypoints, dtype=np.float64, copy=True)
    missing = out[..., 2] <= 0
    out[missing] = 0.0
    return out


def offscreen(keypoints: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(T, N)`` True where a detected keypoint lies more than :data:`OFFSCREEN_MARGIN` of the
    image size beyond the border of a ``width`` x ``height`` image."""
    x, y, valid = keypoints[..., 0], keypoints[..., 1], keypoints[..., 2] > 0
    margin_x, margin_y = OFFSCREEN_MARGIN * width, OFFSCREEN_MARGIN * height
    outside = (x < -margin_x) | (x > width + margin_x) | (y < -margin_y) | (y > height + margin_y)
    return valid & outside


def check_onscreen(view: View, where: str | Path | None) -> np.ndarray:
    """The :func:`offscreen` mask of ``view``; :class:`InputError` when most of it is off-screen."""
    mask = offscreen(view.keypoints, view.width, view.height)
    detected = int(np.sum(view.keypoints[..., 2] > 0))
    if detected and mask.sum() > MAX_OFFSCREEN * detected:
        x, y = view.keypoints[mask][0, :2]
        raise InputError(
            f"view {view.name!r}: {100 * mask.sum() / detected:.0f} % of the keypoints lie outside the "
            f"{view.width}x{view.height} image (e.g. {x:.1f}, {y:.1f}): the image size (--width/--height) or the "
            "units (normalised coordinates?) are wrong",
            where,
        )
    return mask


def validate_clip(clip: KeypointClip, path: str | Path | None = None) -> KeypointClip:
    """Check a clip; raise :class:`InputError` naming ``path`` (default ``clip.source``) on a problem.

    Checks: known layout, 1 to ``MAX_VIEWS`` uniquely named views, equal frame counts, the joint
    count of the layout, finite values, confidences in ``[0, 1]``, a positive fps and image size
    (at most :data:`MAX_IMAGE_SIDE`), at least one frame and one detected keypoint, and no view
    mostly off-screen (:func:`check_onscreen`). Returns the clip.
    """
    where = path if path is not None else (clip.source or None)
    if clip.layout not in LAYOUTS:
        raise InputError(f"unknown layout {clip.layout!r} (known: {', '.join(LAYOUTS)})", where)
    if not np.isfinite(clip.fps) or clip.fps <= 0:
        raise InputError(f"fps must be a positive number, got {clip.fps}", where)
    if not clip.views:
        raise InputError("no views", where)
    if len(clip.views) > MAX_VIEWS:
        raise InputError(f"{len(clip.views)} views, at most {MAX_VIEWS} are supported", where)
    names = [view.name for view in clip.views]
    if len(set(names)) != len(names):
        raise InputError(f"view names are not unique: {', '.join(names)} (rename them with --view-names)", where)
    count = len(layout_names(clip.layout))
    frames = clip.views[0].num_frames
    for view in clip.views:
        _validate_view(view, count, clip.layout, where)
        if view.num_frames != frames:
            raise InputError(
                f"view {view.name!r} has {view.num_frames} frames, view {names[0]!r} has {frames}", where
            )
    if frames == 0:
        raise InputError("the clip has no frames", where)
    if not any(np.any(view.keypoints[..., 2] > 0) for view in clip.views):
        raise InputError("every keypoint of every frame is missing (confidence 0)", where)
    return clip


def _validate_view(view: View, count: int, layout: str, where: str | Path | None) -> None:
    kp = view.keypoints
    label = f"view {view.name!r}"
    if kp.ndim != 3 or kp.shape[2] != 3:
        raise InputError(f"{label}: keypoints must be frames x joints x (x, y, c), got shape {kp.shape}", where)
    if kp.shape[1] != count:
        raise InputError(f"{label}: {kp.shape[1]} joints per frame, layout {layout} has {count}", where)
    if not np.all(np.isfinite(kp)):
        frame = int(np.argwhere(~np.isfinite(kp))[0][0])
        raise InputError(f"{label}: NaN or infinite value (first in frame {frame})", where)
    conf = kp[..., 2]
    if np.any(conf < 0) or np.any(conf > 1):
        raise InputError(f"{label}: confidence outside [0, 1] (got {conf.min():g} to {conf.max():g})", where)
    if not (0 < view.width <= MAX_IMAGE_SIDE and 0 < view.height <= MAX_IMAGE_SIDE):
        raise InputError(f"{label}: image size must be 1 to {MAX_IMAGE_SIDE} pixels, got {view.width}x{view.height}", where)
    check_onscreen(view, where)

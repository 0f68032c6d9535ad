"""Turning per-camera reader results into one validated :class:`KeypointClip`.

Readers return :class:`RawView` objects (one person per frame already chosen); this module
settles what the files leave open: the layout (from the keypoint count), the common timeline
(aligned on frame numbers where the format has them; views of different frame rates brought to
the highest), the frame rate and the image sizes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.clip import MAX_IMAGE_SIDE, KeypointClip, View, check_onscreen, clean_keypoints, validate_clip
from flex2anim.keypoints.layouts import LAYOUT_BY_COUNT, LAYOUTS, guess_body25_variant, is_prefix_layout
from flex2anim.resample import rate_positions, resample_keypoints

DEFAULT_FPS = 30.0
#: Longest clip in frames, and how far the views' frame numbers may spread beyond their frame
#: counts (``MAX_SPAN_FACTOR`` times the longest view, plus ``MAX_GAP``) when aligned.
MAX_FRAMES = 10**6
MAX_SPAN_FACTOR = 5
MAX_GAP = 1000
#: How far beyond ``[0, 1]`` normalised coordinates may reach (off-screen points).
NORMALISED_SLACK = 0.5
#: Common video frame sizes (landscape; portrait sizes are these transposed), smallest first.
STANDARD_SIZES: tuple[tuple[int, int], ...] = (
    (640, 360), (640, 480), (720, 480), (720, 576), (960, 540), (1280, 720),
    (1440, 1080), (1920, 1080), (1920, 1088), (2560, 1440), (3840, 2160), (4096, 2160),
)
#: Cost of doubling the guessed image area, and of a size that is not 16:9 (most video is), in
#: :func:`estimate_image_size`.
SIZE_PENALTY = 0.05
ASPECT_PENALTY = 0.1


@dataclass(frozen=True)
class RawView:
    """One camera as a reader found it.

    Attributes:
        name: camera name.
        keypoints: ``(T, N, 3)`` pixel ``x, y`` (top-left origin, y down) and confidence.
        path: the file or folder it came from (for messages).
        frames: ``(T,)`` frame numbers when the format has them (timeline alignment), else None.
        layout: the layout the file declares, None when only the keypoint count tells.
        width, height: image size in pixels when the input gives it.
        fps: frame rate when the input gives it.
        size_estimated: True when ``width``/``height`` were themselves guessed earlier.
        notes: where size or fps came from, for ``inspect``.
    """

    name: str
    keypoints: np.ndarray
    path: Path
    frames: np.ndarray | None = None
    layout: str | None = None
    width: int | None = None
    height: int | None = None
    fps: float | None = None
    size_estimated: bool = False
    notes: tuple[str, ...] = ()


def assemble_clip(
    raws: Sequence[RawView],
    layout: str | None = None,
    fps: float | None = None,
    width: int | None = None,
    height: int | None = None,
    view_names: Sequence[str] | None = None,
    source: str = "",
) -> KeypointClip:
    """One validated clip from the views of one or several inputs.

    ``layout``, ``fps``, ``width``/``height`` and ``view_names`` override what the inputs say
    (``layout`` may also name the first keypoints of the input's layout: ``coco17`` of
    ``wholebody133``). Views with frame numbers are padded (missing frames, ``c = 0``) to the
    union of their frame ranges; views without must have equal frame counts, unless their frame
    rates differ: then they start together and are brought to the highest rate
    (:func:`to_one_rate`). Then, per view:
    coordinates normalised to ``[0, 1]`` are scaled to the image size (an error when it is
    unknown); an unknown image size is estimated (:func:`estimate_image_size`); off-screen
    keypoints (:func:`flex2anim.keypoints.clip.offscreen`) are marked missing; a view without
    any keypoint is dropped. Unknown fps defaults to :data:`DEFAULT_FPS`. Assumptions go to
    ``clip.notes``; changes to the data and the assumed fps (it sets the playback speed) to
    ``clip.warnings`` (one line each).
    """
    if not raws:
        raise InputError("no keypoint views found", source or None)
    where = source or str(raws[0].path)
    if (width is None) != (height is None):
        raise InputError("give both --width and --height, or neither", where)
    if width is not None and not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise InputError(f"--width and --height must be 1 to {MAX_IMAGE_SIDE} pixels, got {width}x{height}", where)
    chosen_layout, raws = _resolve_layout(raws, layout)
    numbered = any(raw.frames is not None for raw in raws)
    raws = _align_frames(raws)
    notes: list[str] = []
    for raw in raws:
        notes.extend(raw.notes)
    warnings: list[str] = []
    clip_fps = _resolve_fps(raws, fps, notes, warnings, numbered)
    if fps is None:
        raws = to_one_rate(raws, clip_fps, warnings)
    if view_names is not None:
        if len(view_names) != len(raws):
            raise InputError(f"{len(view_names)} view names given for {len(raws)} views", where)
        raws = [replace(raw, name=name) for raw, name in zip(raws, view_names)]
    views: list[View] = []
    guessed: dict[tuple[int, int], list[str]] = {}
    offscreen_counts: dict[str, int] = {}
    for raw in raws:
        keypoints = clean_keypoints(raw.keypoints)
        size: tuple[int, int] | None = None
        estimated = False
        if width is not None:
            size = (int(width), int(height))
        elif raw.width is not None and raw.height is not None:
            size, estimated = (raw.width, raw.height), raw.size_estimated
        if looks_normalised(keypoints):
            if size is None:
                raise InputError(
                    f"view {raw.name!r}: the keypoints lie within [0, 1] (normalised coordinates): pass --width and "
                    "--height, the video's size in pixels, to scale them",
                    where,
                )
            keypoints[..., 0] *= size[0]
            keypoints[..., 1] *= size[1]
            notes.append(f"view {raw.name!r}: normalised [0, 1] coordinates scaled to the {size[0]}x{size[1]} image")
        if size is None:
            size, estimated = estimate_image_size(keypoints), True
            guessed.setdefault(size, []).append(raw.name)
        view = View(raw.name, size[0], size[1], keypoints, size_estimated=estimated)
        outside = check_onscreen(view, where)
        if outside.any():
            keypoints[outside] = 0.0
            offscreen_counts[raw.name] = int(outside.sum())
        views.append(view)
    if guessed:
        sizes = "; ".join(f"{w}x{h} for {', '.join(names)}" for (w, h), names in guessed.items())
        notes.append(f"image size unknown, guessed from the keypoints: {sizes} (if wrong, pass --width and --height)")
    if offscreen_counts:
        total = sum(offscreen_counts.values())
        detail = ", ".join(f"{name} {count}" for name, count in offscreen_counts.items())
        warnings.append(f"{total} keypoints outside the image marked missing ({detail})")
    empty = [view.name for view in views if not np.any(view.keypoints[..., 2] > 0)]
    if empty and len(empty) < len(views):
        warnings.append(f"dropped {len(empty)} view(s) without any detected keypoint (all confidences 0): {', '.join(empty)}")
        views = [view for view in views if view.name not in empty]
    clip = KeypointClip(
        fps=clip_fps, layout=chosen_layout, views=tuple(views), source=where, notes=tuple(dict.fromkeys(notes)),
        warnings=tuple(warnings),
    )
    return validate_clip(clip, where)


def looks_normalised(keypoints: np.ndarray) -> bool:
    """Whether the detected keypoints of ``(T, N, 3)`` pixel keypoints all lie within ``[0, 1]``
    (give or take :data:`NORMALISED_SLACK`, for off-screen points): normalised, not pixel, coordinates."""
    xy = keypoints[..., :2][keypoints[..., 2] > 0]
    if len(xy) < 2 or np.ptp(xy) == 0:
        return False
    return bool(xy.min() >= -NORMALISED_SLACK and xy.max() <= 1.0 + NORMALISED_SLACK)


def _resolve_layout(raws: Sequence[RawView], layout: str | None) -> tuple[str, list[RawView]]:
    """The clip's layout, and the views with their keypoints cut to it where ``layout`` names
    the first keypoints of a view's layout."""
    if layout is not None and layout not in LAYOUTS:
        raise InputError(f"unknown layout {layout!r} (known: {', '.join(LAYOUTS)})", raws[0].path)
    chosen = layout
    out = []
    for raw in raws:
        count = raw.keypoints.shape[1] if raw.keypoints.ndim == 3 else -1
        own = raw.layout
        if own is None and count in LAYOUT_BY_COUNT and (layout is None or count != len(LAYOUTS[layout])):
            own = LAYOUT_BY_COUNT[count]
            if count == 25:
                own = guess_body25_variant(np.concatenate([r.keypoints for r in raws if r.keypoints.shape[1] == 25]))
        if layout is not None and own is not None and own != layout:
            if not is_prefix_layout(layout, own):
                raise InputError(f"the input's layout is {own}, --layout says {layout}", raw.path)
            raw = replace(raw, keypoints=raw.keypoints[:, : len(LAYOUTS[layout])], layout=layout)
            own, count = layout, len(LAYOUTS[layout])
        name = layout if layout is not None else own
        if name is None:
            known = ", ".join(f"{n} ({c})" for c, n in sorted(LAYOUT_BY_COUNT.items()))
            raise InputError(f"{count} keypoints per person, no known layout has that many (known: {known})", raw.path)
        if count != len(LAYOUTS[name]):
            raise InputError(f"{count} keypoints per person, layout {name} has {len(LAYOUTS[name])}", raw.path)
        if chosen is not None and name != chosen:
            raise InputError(f"layout {name} differs from the other views' {chosen}", raw.path)
        chosen = name
        out.append(raw)
    assert chosen is not None
    return chosen, out


def _align_frames(raws: Sequence[RawView]) -> list[RawView]:
    numbered = [raw for raw in raws if raw.frames is not None]
    if not numbered:
        return list(raws)
    first = min(int(raw.frames.min()) for raw in numbered if raw.frames.size)
    last = max(int(raw.frames.max()) for raw in numbered if raw.frames.size)
    length = last - first + 1
    longest = max(len(raw.frames) for raw in numbered)
    if length > MAX_FRAMES or length > MAX_SPAN_FACTOR * longest + MAX_GAP:
        raise InputError(
            f"frame numbers run from {first} to {last} ({length} frames) for at most {longest} frames per view: "
            "the frame numbers do not belong to one recording", raws[0].path,
        )
    out = []
    for raw in raws:
        if raw.frames is None:
            out.append(raw)
            continue
        padded = np.zeros((length,) + raw.keypoints.shape[1:])
        padded[raw.frames - first] = raw.keypoints
        out.append(replace(raw, keypoints=padded, frames=None))
    return out


def _resolve_fps(raws: Sequence[RawView], fps: float | None, notes: list[str], warnings: list[str], numbered: bool) -> float:
    """``--fps``, else the highest of the views' rates (frame-numbered views must share one), else the default."""
    if fps is not None:
        if not np.isfinite(fps) or fps <= 0:
            raise InputError(f"--fps must be positive, got {fps}", raws[0].path)
        return float(fps)
    found = {raw.fps for raw in raws if raw.fps is not None}
    if len(found) > 1 and numbered:
        listing = ", ".join(f"{raw.path.name} {raw.name} {raw.fps:g}" for raw in raws if raw.fps is not None)
        raise InputError(f"views have different fps ({listing}): frame-numbered views must share one rate "
                         "(pass --fps if they do)", raws[0].path)
    if found:
        return float(max(found))
    warnings.append(
        f"fps unknown, assumed {DEFAULT_FPS:g}: the motion plays at the wrong speed unless the videos ran at "
        f"{DEFAULT_FPS:g} fps (pass --fps)"
    )
    return DEFAULT_FPS


def to_one_rate(raws: Sequence[RawView], fps: float, warnings: list[str]) -> list[RawView]:
    """Views whose own rate differs from ``fps`` resampled to it, linear in time
    (:func:`flex2anim.resample.resample_keypoints`; frame ``i`` of every view at ``i / rate``
    seconds: they start together), then every view cut to the frames all of them cover (one
    ``warnings`` line each). Views without a rate are taken to be at ``fps``. Unchanged when no
    rate differs."""
    slower = [raw for raw in raws if raw.fps is not None and raw.fps != fps and len(raw.keypoints)]
    if not slower:
        return list(raws)
    out = [replace(raw, keypoints=resample_keypoints(raw.keypoints[None], rate_positions(len(raw.keypoints), raw.fps, fps))[0],
                   fps=fps) if any(raw is other for other in slower) else raw for raw in raws]
    warnings.append(f"views brought to {fps:g} fps (linear in time): " + ", ".join(f"{raw.name} from {raw.fps:g} fps" for raw in slower))
    frames = min(len(raw.keypoints) for raw in out)
    cut = [(raw.name, len(raw.keypoints) - frames) for raw in out if len(raw.keypoints) > frames]
    if cut:
        warnings.append(f"views cut to the {frames} frames ({frames / fps:.2f} s) they all cover: "
                        + ", ".join(f"{name} lost {count}" for name, count in cut))
    return [replace(raw, keypoints=raw.keypoints[:frames]) for raw in out]


def estimate_image_size(keypoints: np.ndarray) -> tuple[int, int]:
    """Guess an image size ``(width, height)`` in pixels from ``(T, N, 3)`` pixel keypoints.

    Among the common video sizes of :data:`STANDARD_SIZES`, in both orientations, that contain
    every detected keypoint of every frame, the one whose centre lies closest to the centre of
    the keypoints' extent (size-relative; a camera frames its subject), with small penalties:
    :data:`SIZE_PENALTY` per doubling of the area over the smallest one that fits, and
    :data:`ASPECT_PENALTY` for a size that is not 16:9. Beyond every common size: the extent
    rounded up to a multiple of 16.
    """
    valid = keypoints[..., 2] > 0
    if not np.any(valid):
        return STANDARD_SIZES[0]
    x, y = keypoints[..., 0][valid], keypoints[..., 1][valid]
    max_x, max_y = float(x.max()), float(y.max())
    centre_x, centre_y = (float(x.min()) + max_x) / 2, (float(y.min()) + max_y) / 2
    sizes = {s for w, h in STANDARD_SIZES for s in ((w, h), (h, w))}
    fitting = [(w, h) for w, h in sizes if max_x <= w and max_y <= h]
    if not fitting:
        return int(np.ceil(max_x / 16) * 16), int(np.ceil(max_y / 16) * 16)
    smallest = min(w * h for w, h in fitting)

    def cost(size: tuple[int, int]) -> tuple[float, int]:
        w, h = size
        offset = abs(centre_x - w / 2) / w + abs(centre_y - h / 2) / h
        aspect = 0.0 if 9 * max(w, h) == 16 * min(w, h) else ASPECT_PENALTY
        return offset + SIZE_PENALTY * float(np.log2(w * h / smallest)) + aspect, w * h

    return min(fitting, key=cost)

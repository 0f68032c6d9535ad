"""The project's own keypoint file, JSON version 1 (read and atomic write).

::

    {"format": "flex2anim.keypoints", "version": 1, "fps": 30.0, "layout": "h36m17",
     "views": [{"name": "cam0", "width": 1920, "height": 1080,
                "keypoints": [[[x, y, c], ...one per joint...], ...one per frame...]}]}

Pixels, origin at the top-left corner, y down; ``c`` in ``[0, 1]``. A missing joint is ``null``,
``[null, null, 0]`` or any triple with ``c = 0`` (or ``c = null``). 1 to 8 views of equal length.
An optional view key ``"size_estimated": true`` records that the image size was guessed.

An optional view key ``"fps"`` gives that view its own frame rate (frames per second; the file's
``"fps"`` is the rate of the views without one). Views of different rates start together (frame
``i`` of a view at ``i / fps`` seconds) and are brought to the highest rate when read
(:func:`flex2anim.keypoints.assemble.assemble_clip`), before any synchronisation; their frame
counts may then differ.
"""

from __future__ import annotations

import json
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.keypoints.assemble import RawView, assemble_clip
from flex2anim.keypoints.clip import KeypointClip, clean_keypoints, finite_number, validate_clip
from flex2anim.keypoints.layouts import LAYOUTS

FORMAT = "flex2anim.keypoints"
VERSION = 1


def is_project_json(data: Any) -> bool:
    """Whether parsed JSON ``data`` is a project keypoint file."""
    return isinstance(data, dict) and data.get("format") == FORMAT


def read_project_json(path: str | Path, data: Any | None = None) -> KeypointClip:
    """Read a project keypoint file (``data``: its already parsed content, optional) into one
    validated clip at one frame rate (:func:`read_project_views`, then
    :func:`flex2anim.keypoints.assemble.assemble_clip`)."""
    path = Path(path)
    return assemble_clip(read_project_views(path, data), source=str(path))


def read_project_views(path: Path, data: Any | None = None) -> list[RawView]:
    """The views of a project keypoint file as they are, each with its frame rate (its own
    ``"fps"``, else the file's); :class:`InputError` naming the problem."""
    if data is None:
        data = load_json(path)
    if not is_project_json(data):
        raise InputError(f'not a project keypoint file (needs "format": "{FORMAT}")', path)
    if data.get("version") != VERSION:
        raise InputError(f"unsupported version {data.get('version')!r} (this reader knows version {VERSION})", path)
    layout = data.get("layout")
    if layout not in LAYOUTS:
        raise InputError(f"unknown layout {layout!r} (known: {', '.join(LAYOUTS)})", path)
    fps = _number(data.get("fps"), "fps", path)
    views_data = data.get("views")
    if not isinstance(views_data, list) or not views_data:
        raise InputError('"views" must be a non-empty list', path)
    return [_read_view(item, i, layout, fps, path) for i, item in enumerate(views_data)]


def _read_view(item: Any, index: int, layout: str, fps: float, path: Path) -> RawView:
    if not isinstance(item, dict):
        raise InputError(f"view {index} must be an object", path)
    count = len(LAYOUTS[layout])
    name = str(item.get("name", f"view{index}"))
    width = _number(item.get("width"), f"view {name!r} width", path)
    height = _number(item.get("height"), f"view {name!r} height", path)
    own_fps = _number(item["fps"], f"view {name!r} fps", path) if "fps" in item else fps
    frames = item.get("keypoints")
    if not isinstance(frames, list):
        raise InputError(f"view {name!r}: \"keypoints\" must be a list of frames", path)
    keypoints = _well_formed(frames, count)
    if keypoints is None:  # something to name: read joint by joint
        keypoints = np.zeros((len(frames), count, 3))
        for t, frame in enumerate(frames):
            if not isinstance(frame, list) or len(frame) != count:
                got = len(frame) if isinstance(frame, list) else type(frame).__name__
                raise InputError(f"view {name!r} frame {t}: {got} joints, the layout has {count}", path)
            for j, joint in enumerate(frame):
                keypoints[t, j] = _joint(joint, name, t, j, path)
    return RawView(
        name, clean_keypoints(keypoints), path, layout=layout, width=int(round(width)), height=int(round(height)),
        fps=own_fps, size_estimated=bool(item.get("size_estimated", False)),
    )


_MISSING = [0.0, 0.0, 0.0]


def _well_formed(frames: list, count: int) -> np.ndarray | None:
    """``(T, count, 3)`` keypoints of parsed ``frames`` read at once where every frame is a list of
    ``count`` joints, each ``null`` or ``[x, y, c]`` of finite numbers (what the project writes);
    ``None`` otherwise (:func:`_joint` then names what is wrong). The same values as reading joint
    by joint, about ten times faster (4 views x 1,000 frames: 0.04 s against 0.33 s)."""
    if set(map(type, frames)) - {list} or set(map(len, frames)) - {count}:
        return None
    joints = [_MISSING if joint is None else joint for joint in chain.from_iterable(frames)]
    if set(map(type, joints)) - {list} or set(map(len, joints)) - {3}:
        return None
    values = list(chain.from_iterable(joints))
    if set(map(type, values)) - {int, float}:
        return None  # strings, booleans, nulls inside a joint
    try:
        keypoints = np.array(values, dtype=np.float64).reshape(len(frames), count, 3)
    except OverflowError:
        return None
    missing = keypoints[..., 2] == 0  # c = 0 is missing whatever x and y say
    keypoints[missing] = 0.0
    return keypoints if np.isfinite(keypoints).all() else None


def _joint(value: Any, view: str, frame: int, joint: int, path: Path) -> tuple[float, float, float]:
    if value is None:
        return (0.0, 0.0, 0.0)
    if not isinstance(value, list) or len(value) != 3:
        raise InputError(f"view {view!r} frame {frame} joint {joint}: expected [x, y, c] or null", path)
    x, y, c = value
    if c is None or c == 0:
        return (0.0, 0.0, 0.0)
    values = tuple(finite_number(v) for v in (x, y, c))
    if any(v is None for v in values):
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (x, y, c)):
            raise InputError(f"view {view!r} frame {frame} joint {joint}: NaN, infinite or huge value", path)
        raise InputError(f"view {view!r} frame {frame} joint {joint}: x, y, c must be numbers", path)
    return values


def _number(value: Any, what: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what} must be a number, got {_short(value)}", path)
    number = finite_number(value)
    if number is None or number <= 0:
        raise InputError(f"{what} must be positive and finite, got {value!r}", path)
    return number


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def clip_to_json(clip: KeypointClip, decimals: int = 2) -> dict[str, Any]:
    """The project JSON object of ``clip``; coordinates rounded to ``decimals``, confidences to 3."""
    views = []
    for view in clip.views:
        frames = []
        for frame in view.keypoints:
            frames.append([
                [round(float(x), decimals), round(float(y), decimals), round(float(c), 3)] if c > 0 else None
                for x, y, c in frame
            ])
        entry: dict[str, Any] = {"name": view.name, "width": view.width, "height": view.height}
        if view.size_estimated:
            entry["size_estimated"] = True
        entry["keypoints"] = frames
        views.append(entry)
    return {"format": FORMAT, "version": VERSION, "fps": float(clip.fps), "layout": clip.layout, "views": views}


def write_project_json(clip: KeypointClip, path: str | Path, decimals: int = 2) -> None:
    """Validate ``clip`` and write it atomically as project JSON (one frame per line).

    Confidences that round to 0 are written as missing (``null``).
    """
    validate_clip(clip)
    data = clip_to_json(clip, decimals)
    for view in data["views"]:
        view["keypoints"] = [[j if j is None or j[2] > 0 else None for j in frame] for frame in view["keypoints"]]
    with atomic_write(path, "w") as handle:
        handle.write(_dumps(data))


def _dumps(data: dict[str, Any]) -> str:
    """Compact JSON with one frame per line (small and still diff-able)."""
    head = {k: v for k, v in data.items() if k != "views"}
    lines = [json.dumps(head)[:-1] + ', "views": [']
    for i, view in enumerate(data["views"]):
        meta = {k: v for k, v in view.items() if k != "keypoints"}
        lines.append(json.dumps(meta, separators=(",", ":"))[:-1] + ',"keypoints":[')
        frames = [json.dumps(frame, separators=(",", ":")) for frame in view["keypoints"]]
        lines.append(",\n".join(frames))
        lines.append("]}" + ("," if i + 1 < len(data["views"]) else ""))
    lines.append("]}")
    return "\n".join(lines) + "\n"


def load_json(path: Path) -> Any:
    """Parse a JSON file; :class:`InputError` on unreadable or malformed files."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read: {error.strerror if isinstance(error, OSError) else error}", path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise InputError(f"malformed JSON: {error.msg} at line {error.lineno} column {error.colno}", path) from None

"""MediaPipe Pose (BlazePose) 33 landmarks, as JSON or CSV.

MediaPipe has no file format of its own; these are the shapes its landmark lists are usually
saved in. Landmarks are *normalised*: ``x`` and ``y`` in ``[0, 1]`` of the image width and
height (``z`` is ignored); they become pixels with the image size from the file
(``width``/``height``) or from ``--width``/``--height``. Confidence is ``visibility``
(else ``presence``, else 1); a frame without a person is all missing.

JSON, one view:

* ``[frame, ...]`` or ``{"width": W, "height": H, "fps": F, "frames": [frame, ...]}``;
* a frame is ``[landmark x 33]``, ``null``/``[]`` (no person), or an object with
  ``"landmarks"`` / ``"pose_landmarks"`` (33 landmarks, or a list of people of 33 each: the
  person tracker chooses) and optionally ``"frame"`` (its frame number);
* a landmark is ``{"x": .., "y": .., "z": .., "visibility": .., "presence": ..}``.

CSV, one view, with a header row (column names in any case; other columns such as ``z`` or
``COM_x`` are ignored), in either of two forms:

* long: one row per landmark, a frame column (``frame``, ``frame_index``, ``frame_id``, ...), a
  landmark column (``landmark``, ``landmark_id``, ``LandmarkID``, ...: index 0-32 or a name
  such as ``left_wrist``), ``x``, ``y`` and optionally ``visibility`` (or ``presence``);
* wide: one row per frame, columns ``<landmark>_x``, ``<landmark>_y`` and optionally
  ``<landmark>_visibility``, the landmark written as its name, its index (``0_x``), ``L0_x`` or
  ``landmark_0_x``; optionally a frame column (else the row order).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.assemble import RawView
from flex2anim.keypoints.clip import MAX_IMAGE_SIDE, finite_number
from flex2anim.keypoints.frames import MAX_FRAME_NUMBER
from flex2anim.keypoints.layouts import LAYOUTS
from flex2anim.keypoints.tracker import select_person

NAMES = LAYOUTS["mediapipe33"]
COUNT = len(NAMES)
#: CSV column names (lower case) accepted for the frame number, the landmark and the confidence.
FRAME_COLUMNS = ("frame", "frame_index", "frame_id", "frame_idx", "frame_number", "frame_num", "frame_no")
LANDMARK_COLUMNS = ("landmark", "landmark_id", "landmarkid", "landmark_index", "landmark_idx", "landmark_name")
CONFIDENCE_COLUMNS = ("visibility", "vis", "presence")


def is_mediapipe_json(data: Any) -> bool:
    """Whether parsed JSON has one of the JSON shapes of the module docstring."""
    frames = data.get("frames") if isinstance(data, dict) else data
    if not isinstance(frames, list):
        return False
    for frame in frames:
        if isinstance(frame, dict):
            frame = frame.get("landmarks", frame.get("pose_landmarks"))
        if isinstance(frame, list) and frame:
            first = frame[0][0] if isinstance(frame[0], list) and frame[0] else frame[0]
            return isinstance(first, dict) and "x" in first and "y" in first
    return False


def read_mediapipe_json(path: Path, data: Any, width: int | None = None, height: int | None = None) -> RawView:
    """One view from MediaPipe landmark JSON (see the module docstring)."""
    meta = data if isinstance(data, dict) else {}
    width, height = _size(meta, width, height, path)
    frames = meta.get("frames") if isinstance(data, dict) else data
    numbers, candidates = [], []
    for t, frame in enumerate(frames):
        number = t
        if isinstance(frame, dict):
            number = frame.get("frame", frame.get("frame_index", t))
            if isinstance(number, bool) or not isinstance(number, int) or abs(number) > MAX_FRAME_NUMBER:
                raise InputError(f"frame {t}: frame number must be an integer from 0 to {MAX_FRAME_NUMBER}", path)
            frame = frame.get("landmarks", frame.get("pose_landmarks"))
        if frame is not None and not isinstance(frame, list):
            raise InputError(f"frame {number}: landmarks must be a list", path)
        people = [] if not frame else (frame if isinstance(frame[0], list) else [frame])
        candidates.append([_landmarks(person, f"frame {number}", path) for person in people if person])
        numbers.append(number)
    if len(set(numbers)) != len(numbers):
        raise InputError("two frames have the same frame number", path)
    if not any(candidates):
        raise InputError("no person in any frame", path)
    keypoints = _to_pixels(select_person(_nonempty(candidates)), width, height)
    fps = finite_number(meta.get("fps"))
    fps = fps if fps is not None and fps > 0 else None
    return RawView(
        path.stem, keypoints, path, frames=np.array(numbers), layout="mediapipe33", width=width, height=height, fps=fps
    )


def _nonempty(candidates: list[list[np.ndarray]]) -> list[list[np.ndarray]]:
    return [[p for p in people if np.any(p[:, 2] > 0)] for people in candidates]


def _landmarks(person: Any, what: str, path: Path) -> np.ndarray:
    if not isinstance(person, list) or len(person) != COUNT:
        got = len(person) if isinstance(person, list) else type(person).__name__
        raise InputError(f"{what}: {got} landmarks, MediaPipe Pose has {COUNT}", path)
    out = np.zeros((COUNT, 3))
    for j, mark in enumerate(person):
        if not isinstance(mark, dict):
            raise InputError(f"{what} landmark {j}: expected an object with x, y", path)
        conf = mark.get("visibility", mark.get("presence", 1.0))
        values = [finite_number(v) for v in (mark.get("x"), mark.get("y"), conf)]
        if any(v is None for v in values):
            raise InputError(f"{what} landmark {j}: x, y and visibility must be finite numbers", path)
        out[j] = values
    return _checked(out, what, path)


def read_mediapipe_csv(path: Path, width: int | None = None, height: int | None = None) -> RawView:
    """One view from a MediaPipe landmark CSV (see the module docstring)."""
    width, height = _size({}, width, height, path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            rows = [row for row in reader if any(cell.strip() for cell in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise InputError(f"cannot read CSV: {error}", path) from None
    if not header or not rows:
        raise InputError("CSV has no header or no rows", path)
    columns = {name.strip().lower(): i for i, name in reversed(list(enumerate(header)))}
    table = [{name: row[i] if i < len(row) else "" for name, i in columns.items()} for row in rows]
    frame = next((c for c in FRAME_COLUMNS if c in columns), None)
    landmark = next((c for c in LANDMARK_COLUMNS if c in columns), None)
    if landmark is not None and "x" in columns and "y" in columns:
        if frame is None:
            raise InputError(
                f"CSV has one row per landmark but no frame column (one of {', '.join(FRAME_COLUMNS)})", path
            )
        numbers, keypoints = _long_rows(table, frame, landmark, path)
    else:
        numbers, keypoints = _wide_rows(table, set(columns), frame, landmark, path)
    if len(set(numbers.tolist())) != len(numbers):
        raise InputError("two rows have the same frame number", path)
    return RawView(
        path.stem, _to_pixels(keypoints, width, height), path, frames=numbers, layout="mediapipe33",
        width=width, height=height,
    )


def _long_rows(rows: list[dict], frame_column: str, landmark_column: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    conf_column = next((c for c in CONFIDENCE_COLUMNS if c in rows[0]), None)
    frames: dict[int, np.ndarray] = {}
    for r, row in enumerate(rows, start=2):
        frame = _frame(row[frame_column], f"line {r} {frame_column}", path)
        joint = _landmark_index(row[landmark_column], f"line {r}", path)
        value = row.get(conf_column, "") if conf_column else ""
        conf = _float(value, f"line {r} {conf_column}", path) if value.strip() else 1.0
        point = (_float(row["x"], f"line {r} x", path), _float(row["y"], f"line {r} y", path), conf)
        frames.setdefault(frame, np.zeros((COUNT, 3)))[joint] = point
    numbers = np.array(sorted(frames))
    return numbers, np.stack([_checked(frames[n], f"frame {n}", path) for n in numbers])


def _wide_rows(
    rows: list[dict], columns: set[str], frame_column: str | None, landmark_column: str | None, path: Path
) -> tuple[np.ndarray, np.ndarray]:
    keys = [_wide_key(j, columns) for j in range(COUNT)]
    if all(key is None for key in keys):
        what = "x, y columns but no landmark column" if {"x", "y"} <= columns else "no landmark columns"
        raise InputError(
            f"CSV has {what}: expected one row per landmark ({FRAME_COLUMNS[0]}, {LANDMARK_COLUMNS[0]}, x, y[, visibility]) "
            "or one row per frame (<landmark>_x, <landmark>_y[, <landmark>_visibility] with the landmark as "
            "an index 0-32, L<i>, landmark_<i> or a name such as left_wrist)",
            path,
        )
    missing = [NAMES[j] for j, key in enumerate(keys) if key is None]
    if missing:
        raise InputError(
            f"CSV lacks columns for {len(missing)} of the {COUNT} landmarks (e.g. {missing[0]}_x, {missing[0]}_y)", path
        )
    numbers, out = [], np.zeros((len(rows), COUNT, 3))
    for r, row in enumerate(rows):
        line = r + 2
        numbers.append(_frame(row[frame_column], f"line {line} {frame_column}", path) if frame_column else r)
        for j, key in enumerate(keys):
            x, y = row[f"{key}_x"].strip(), row[f"{key}_y"].strip()
            if not x or not y:
                continue
            vis = next((row[f"{key}_{c}"] for c in CONFIDENCE_COLUMNS if f"{key}_{c}" in columns), "").strip()
            conf = _float(vis, f"line {line} {key} visibility", path) if vis else 1.0
            out[r, j] = (_float(x, f"line {line} {key}_x", path), _float(y, f"line {line} {key}_y", path), conf)
        _checked(out[r], f"line {line}", path)
    return np.array(numbers), out


def _wide_key(j: int, columns: set[str]) -> str | None:
    for key in (NAMES[j], str(j), f"l{j}", f"landmark_{j}", f"landmark{j}", f"lm{j}", f"lm_{j}", f"kp{j}", f"kp_{j}"):
        if f"{key}_x" in columns and f"{key}_y" in columns:
            return key
    return None


def _frame(value: str, what: str, path: Path) -> int:
    number = _float(value, what, path)
    if not (np.isfinite(number) and number.is_integer() and abs(number) <= MAX_FRAME_NUMBER):
        raise InputError(f"{what}: {value!r} is not a frame number", path)
    return int(number)


def _landmark_index(value: str, what: str, path: Path) -> int:
    value = value.strip()
    try:
        number = float(value)
    except ValueError:
        number = None
    if number is not None and number.is_integer() and 0 <= number < COUNT:
        return int(number)
    if value.lower() in NAMES:
        return NAMES.index(value.lower())
    raise InputError(f"{what}: unknown landmark {value!r} (0-{COUNT - 1} or a name such as left_wrist)", path)


def _float(value: Any, what: str, path: Path) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}: {value!r} is not a number", path) from None


def _checked(points: np.ndarray, what: str, path: Path) -> np.ndarray:
    if not np.all(np.isfinite(points)):
        raise InputError(f"{what}: NaN or infinite value", path)
    if np.any(points[:, 2] < 0) or np.any(points[:, 2] > 1):
        raise InputError(f"{what}: visibility outside [0, 1]", path)
    return points


def _size(meta: dict, width: int | None, height: int | None, path: Path) -> tuple[int, int]:
    width = width if width is not None else meta.get("width", meta.get("image_width"))
    height = height if height is not None else meta.get("height", meta.get("image_height"))
    width, height = finite_number(width), finite_number(height)
    if width is None or height is None:
        raise InputError("MediaPipe landmarks are normalised to [0, 1]: pass --width and --height", path)
    if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
        raise InputError(f"image size {width:g}x{height:g} is not a pixel size (1 to {MAX_IMAGE_SIDE})", path)
    return int(width), int(height)


def _to_pixels(keypoints: np.ndarray, width: int, height: int) -> np.ndarray:
    out = keypoints.copy()
    out[..., 0] *= width
    out[..., 1] *= height
    return out

"""OpenPose per-frame JSON folders (one folder per camera), including Pose2Sim trial folders.

A camera folder holds one file per frame, ``{"version": 1.3, "people": [{"person_id": [-1],
"pose_keypoints_2d": [x, y, c, ...], "face_keypoints_2d": [...], ...}]}`` (OpenPose 1.2 to 1.7;
before 1.2 the key was ``pose_keypoints``); only the body keypoints are read, confidences are
clipped to ``[0, 1]`` (OpenPose scores can slightly exceed 1). The frame number is the last group
of digits in the file name (``cam01.0042.json``, ``video_000000000042_keypoints.json``); frames
without a file are missing; a folder holding several videos' frames needs ``sequence``
(:mod:`flex2anim.keypoints.frames`). One frame file is a one-frame clip. Several people in a
frame: :func:`flex2anim.keypoints.tracker.select_person`.

Pose2Sim: a trial folder holds ``pose/camNN_json/`` (raw detections) and, after person
association, ``pose-associated/camNN_json/``. Passing the trial folder loads
``pose-associated`` when present (else ``pose``); passing ``pose`` (or any folder of camera
folders) loads every camera. The image size comes from a Pose2Sim calibration file
(``size = [w, h]`` per camera, in a ``*calib*`` folder beside the trial, participant or
session) and the fps from the nearest ``Config.toml`` with ``[project] frame_rate``, else from
the trial's videos (``videos/camNN.mp4``, :mod:`flex2anim.keypoints.video_rate`).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from flex2anim.errors import InputError
from flex2anim.keypoints.assemble import RawView
from flex2anim.keypoints.coco import flat_triples
from flex2anim.keypoints.clip import finite_number
from flex2anim.keypoints.frames import frame_numbers, split_name
from flex2anim.keypoints.project_json import load_json
from flex2anim.keypoints.tracker import select_person
from flex2anim.keypoints.video_rate import SUFFIXES as VIDEO_SUFFIXES
from flex2anim.keypoints.video_rate import video_frame_rate

#: How many folder levels above a camera folder are searched for Pose2Sim files.
SEARCH_LEVELS = 4
POSE2SIM_POSE_FOLDERS = ("pose-associated", "pose")


def is_openpose_frame(data: object) -> bool:
    """Whether parsed JSON is one OpenPose frame (``{"people": [...]}``)."""
    return isinstance(data, dict) and isinstance(data.get("people"), list)


def find_camera_folders(folder: Path) -> list[Path]:
    """The OpenPose camera folders ``folder`` stands for (see the module docstring), sorted.

    Empty list when there is none.
    """
    if _has_json(folder):
        return [folder]
    for name in POSE2SIM_POSE_FOLDERS:
        if (folder / name).is_dir():
            cameras = find_camera_folders(folder / name)
            if cameras:
                return cameras
    return sorted(child for child in folder.iterdir() if child.is_dir() and _has_json(child))


def _has_json(folder: Path) -> bool:
    return any(child.suffix.lower() == ".json" and child.is_file() for child in folder.iterdir())


def camera_name(folder: Path) -> str:
    """``cam01_json`` -> ``cam01``."""
    name = folder.name
    return name[: -len("_json")] if name.lower().endswith("_json") and len(name) > 5 else name


def read_camera_folder(
    folder: Path, width: int | None = None, height: int | None = None, sequence: str | None = None
) -> RawView:
    """One camera's frames; image size and fps from Pose2Sim files when they are found.

    ``sequence`` picks one video's frames when the folder holds several (:mod:`frames`).
    """
    files = sorted(f for f in folder.iterdir() if f.suffix.lower() == ".json" and f.is_file())
    if not files:
        raise InputError("empty folder: no OpenPose JSON files", folder)
    kept, numbers = frame_numbers([f.stem for f in files], folder, sequence)
    return _camera_view(camera_name(folder), folder, [files[i] for i in kept], numbers, width, height)


def read_frame_file(path: Path, width: int | None = None, height: int | None = None) -> RawView:
    """One OpenPose frame file as a one-frame clip (its folder is searched for Pose2Sim files)."""
    return _camera_view(path.stem, path.parent, [path], None, width, height)


def _camera_view(
    name: str, folder: Path, files: list[Path], numbers: np.ndarray | None, width: int | None, height: int | None
) -> RawView:
    candidates: list[list[np.ndarray]] = []
    count: int | None = None
    for path in files:
        people = _read_people(path)
        for person in people:
            if count is None:
                count = person.shape[0]
            elif person.shape[0] != count:
                raise InputError(f"{person.shape[0]} keypoints per person, earlier files have {count}", path)
        candidates.append(people)
    if count is None:
        raise InputError("no person detected in any frame", folder if len(files) > 1 else files[0])
    notes: list[str] = []
    if width is None:
        size = pose2sim_image_size(folder, notes)
        width, height = size if size else (None, None)
    fps = pose2sim_frame_rate(folder, notes)
    return RawView(
        name=name, keypoints=select_person(candidates), path=folder if len(files) > 1 else files[0],
        frames=numbers, width=width, height=height, fps=fps, notes=tuple(notes),
    )


def _read_people(path: Path) -> list[np.ndarray]:
    data = load_json(path)
    if not is_openpose_frame(data):
        raise InputError('not an OpenPose frame (needs {"people": [...]})', path)
    people = []
    for i, person in enumerate(data["people"]):
        if not isinstance(person, dict):
            raise InputError(f"person {i} must be an object", path)
        values = person.get("pose_keypoints_2d", person.get("pose_keypoints"))  # OpenPose < 1.2: pose_keypoints
        if values is None or values == []:  # Pose2Sim writes {} for a frame without its person
            continue
        array = flat_triples(values, f"person {i}: pose_keypoints_2d", path)
        array[:, 2] = np.clip(array[:, 2], 0.0, 1.0)  # OpenPose scores reach slightly above 1
        if np.any(array[:, 2] > 0):
            people.append(array)
    return people


def _ancestors(folder: Path) -> list[Path]:
    folder = folder.resolve()
    return [folder, *folder.parents][: SEARCH_LEVELS + 1]


def pose2sim_frame_rate(folder: Path, notes: list[str]) -> float | None:
    """``[project] frame_rate`` of the nearest ``Config.toml`` above ``folder`` that sets a number."""
    for directory in _ancestors(folder):
        config = directory / "Config.toml"
        if not config.is_file():
            continue
        project = _read_toml(config).get("project", {})
        rate = finite_number(project.get("frame_rate")) if isinstance(project, dict) else None
        if rate is not None and rate > 0:
            notes.append(f"fps {rate:g} from {config}")
            return rate
    return pose2sim_video_rate(folder, notes)


def pose2sim_video_rate(folder: Path, notes: list[str]) -> float | None:
    """The frame rate of the trial's video of this camera (``videos/cam01.mp4`` beside
    ``pose/``), or of all its videos when they agree; None when there is none to read."""
    number = split_name(camera_name(folder))[1]
    for directory in _ancestors(folder)[1:]:
        videos = directory / "videos"
        if not videos.is_dir():
            continue
        rates = {f: video_frame_rate(f) for f in sorted(videos.iterdir()) if f.suffix.lower() in VIDEO_SUFFIXES}
        rates = {f: rate for f, rate in rates.items() if rate}
        same = [f for f in rates if number is not None and split_name(f.stem)[1] == number]
        chosen = same[0] if same else next(iter(rates)) if len(set(rates.values())) == 1 else None
        if chosen is not None:
            rate = round(rates[chosen], 3)
            notes.append(f"fps {rate:g} from the video {chosen} (no frame_rate in Config.toml)")
            return rate
    return None


def pose2sim_image_size(folder: Path, notes: list[str]) -> tuple[int, int] | None:
    """Image size of the camera of ``folder`` from a Pose2Sim calibration file, if one is found.

    Calibration sections are matched to the camera by the number in their names
    (``cam_01`` <-> ``cam01_json``); when no section matches, a size shared by all cameras is used.
    """
    number = split_name(camera_name(folder))[1]
    for directory in _ancestors(folder)[1:]:
        for calib in _calibration_files(directory):
            sizes = _calibration_sizes(calib)
            if not sizes:
                continue
            size = sizes.get(number) if number is not None else None
            if size is None and len(set(sizes.values())) == 1:
                size = next(iter(sizes.values()))
            if size is not None:
                notes.append(f"image size {size[0]}x{size[1]} from {calib}")
                return size
    return None


def _calibration_files(directory: Path) -> list[Path]:
    found = [f for f in directory.glob("*.toml") if f.name.lower().startswith("calib")]
    for child in sorted(directory.iterdir()):
        if child.is_dir() and "calib" in child.name.lower():
            found.extend(sorted(child.glob("*.toml")))
    return found


def _calibration_sizes(path: Path) -> dict[int | None, tuple[int, int]]:
    sizes: dict[int | None, tuple[int, int]] = {}
    for key, section in _read_toml(path).items():
        size = section.get("size") if isinstance(section, dict) else None
        if isinstance(size, list) and len(size) == 2 and all(isinstance(v, (int, float)) for v in size):
            digits = re.findall(r"\d+", str(section.get("name", key)))
            sizes[int(digits[-1]) if digits else None] = (int(round(size[0])), int(round(size[1])))
    return sizes


def _read_toml(path: Path) -> dict:
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def write_camera_folder(folder: Path, keypoints: np.ndarray, prefix: str) -> None:
    """Write one camera's ``(T, N, 3)`` pixel keypoints (``x, y, c``; ``c = 0`` missing) as an
    OpenPose folder that :func:`read_camera_folder` reads back: ``<prefix>_<frame:012d>_keypoints.json``,
    one person per frame (all zeros when nothing was seen)."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.ndim != 3 or keypoints.shape[-1] != 3:
        raise ValueError(f"keypoints must be (T, N, 3), got {keypoints.shape}")
    folder.mkdir(parents=True, exist_ok=True)
    for frame, points in enumerate(keypoints):
        points = np.where(points[:, 2:] > 0, points, 0.0)
        person = {"person_id": [-1], "pose_keypoints_2d": [round(float(v), 3) for v in points.ravel()]}
        (folder / f"{prefix}_{frame:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": [person]}))

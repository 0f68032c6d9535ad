"""``load_keypoints``: read any supported keypoint input, recognised by its content.

Each path is a file or a folder and gives one or more views:

* a folder: OpenPose per-frame JSON (a camera folder, a folder of camera folders, or a
  Pose2Sim trial folder; :mod:`flex2anim.keypoints.openpose`), one view per camera;
* a ``.json`` file: project keypoint JSON (all its views), one OpenPose frame (a one-frame clip),
  COCO keypoint results or annotations, AlphaPose results, MMPose/RTMPose predictions, or
  MediaPipe Pose landmarks (one view each);
* a ``.csv`` file: MediaPipe Pose landmarks (one view).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from flex2anim.errors import InputError, files_label
from flex2anim.keypoints import alphapose, coco, mediapipe, mmpose
from flex2anim.keypoints.assemble import RawView, assemble_clip
from flex2anim.keypoints.clip import KeypointClip
from flex2anim.keypoints.openpose import find_camera_folders, is_openpose_frame, read_camera_folder, read_frame_file
from flex2anim.keypoints.project_json import is_project_json, load_json, read_project_views


def load_keypoints(
    paths: Sequence[str | Path] | str | Path,
    layout: str | None = None,
    fps: float | None = None,
    width: int | None = None,
    height: int | None = None,
    view_names: Sequence[str] | None = None,
    sequence: str | None = None,
) -> KeypointClip:
    """Read keypoint files/folders into one validated clip (the views of all paths, in order).

    Args:
        paths: files or folders (see the module docstring).
        layout: force the layout (default: the file's own, else from the keypoint count).
        fps: frame rate (default: the file's, a Pose2Sim ``Config.toml``'s, else 30 with a note).
        width, height: image size of every view in pixels (default: the file's, a Pose2Sim
            calibration's, else estimated from the keypoints with a note).
        view_names: new names for the views, one per view.
        sequence: which sequence to read where a folder or file holds the frames of several
            videos (text matching one file-name pattern, :mod:`flex2anim.keypoints.frames`).

    Raises:
        InputError: naming the file and the problem, for any bad input.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise InputError("no input given")
    raws: list[RawView] = []
    for path in map(Path, paths):
        raws.extend(read_views(path, width=width, height=height, sequence=sequence))
    source = files_label(paths)
    return assemble_clip(raws, layout=layout, fps=fps, width=width, height=height, view_names=view_names, source=source)


def read_views(
    path: Path, width: int | None = None, height: int | None = None, sequence: str | None = None
) -> list[RawView]:
    """The views of one file or folder, before the layout, timeline, fps and sizes are settled."""
    if not path.exists():
        raise InputError("no such file or folder", path)
    if path.is_dir():
        if not any(path.iterdir()):
            raise InputError("empty folder", path)
        cameras = find_camera_folders(path)
        if not cameras:
            raise InputError("no keypoint files found (expected OpenPose JSON files or camera folders of them)", path)
        return [read_camera_folder(folder, width, height, sequence) for folder in cameras]
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return [mediapipe.read_mediapipe_csv(path, width, height)]
    if suffix != ".json":
        raise InputError(f"unsupported file type {suffix or '(none)'!r} (expected .json, .csv or a folder)", path)
    return read_json_views(path, load_json(path), width, height, sequence)


def read_json_views(
    path: Path, data: Any, width: int | None = None, height: int | None = None, sequence: str | None = None
) -> list[RawView]:
    """Dispatch parsed JSON on its structure."""
    if is_project_json(data):
        return read_project_views(path, data)
    if is_openpose_frame(data):
        return [read_frame_file(path, width, height)]
    if coco.is_coco_annotations(data):
        return [coco.read_coco_annotations(path, data, sequence)]
    if alphapose.is_alphapose(data):
        return [alphapose.read_alphapose(path, data, sequence)]
    if coco.is_coco_results(data):
        return [coco.read_coco_results(path, data, sequence)]
    if mmpose.is_mmpose(data):
        return [mmpose.read_mmpose(path, data)]
    if mediapipe.is_mediapipe_json(data):
        return [mediapipe.read_mediapipe_json(path, data, width, height)]
    raise InputError(
        "unrecognised keypoint JSON (expected project keypoints, an OpenPose frame, COCO results or annotations, "
        "AlphaPose results, MMPose predictions or MediaPipe landmarks)",
        path,
    )

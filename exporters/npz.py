"""NPZ and JSON motion files: the same arrays under exactly the keys of :data:`MOTION_KEYS`.

Keys (``T`` frames, ``P`` skeleton points, ``K`` views; see ``docs/formats.md``):

* ``fps`` scalar; ``joint_names`` ``(P,)``; ``parents`` ``(P,)`` (``-1`` for the root);
  ``offsets`` ``(P, 3)`` rest offsets from the parent, metres (T-pose, Y up, facing +Z).
  The points are the skeleton's joints then its end sites (leaves that never rotate).
* ``rotations`` ``(T, P, 4)`` local rotations XYZW (the root's relative to the world; end sites
  identity); ``root_positions`` ``(T, 3)`` world, metres, Y up.
* ``contacts`` ``(T, 2)`` left/right foot contact in ``[0, 1]`` (zeros when not predicted).
* ``view_names`` ``(K,)``; ``joints_camera`` ``(K, T, 17, 3)`` the Human3.6M joints relative to
  the root in each camera frame (x right, y down, z forward), metres:
  ``R_cam_from_world @ (p_world - root_world)`` with ``R_cam_from_world = R_root_cam @ R_root_world^T``;
  ``root_camera`` ``(K, T, 3)`` the root in each camera frame, metres.  ``K = 0`` without camera tracks.
* ``joints_world`` ``(T, 17, 3)`` the Human3.6M joints in the world, metres.
* The cameras (:data:`CAMERA_KEYS`, ``K = 0`` without camera tracks): ``camera_rotations``
  ``(K, T, 3, 3)`` world-from-camera and ``camera_positions`` ``(K, T, 3)`` camera centres in the
  world, metres (implied by the world and per-camera roots, :func:`flex2anim.motion.camera_poses`);
  ``focal`` ``(K,)`` focal lengths in image units (``f_px / max(width, height)``; NaN when unknown);
  ``rig`` ``(K,)`` ``"static"``/``"moving"`` as the refinement modelled each camera (``""`` when not
  refined); ``reprojection_px`` ``(K,)`` median reprojection error of the result in pixels (NaN when
  not refined); ``principal_point`` ``(K, 2)`` principal points in image units from the image centre
  (x right, y down; NaN when not refined).  Files without these keys (written before they existed)
  still read.
* Optional (:data:`OPTIONAL_KEYS`, written by ``flex2anim run``): ``image_sizes`` ``(K, 2)`` each
  view's image width and height in pixels, ``image_size_estimated`` ``(K,)`` True where that size
  was guessed from the keypoints.

Reading a file back gives a :class:`MotionFile`: the `Motion` (the trailing leaf points become end
sites; camera root rotations are recovered from ``joints_camera`` and ``joints_world``) and the
Human3.6M arrays.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.motion import CameraTracks, Motion, camera_frame_points, camera_poses
from flex2anim.rotations import matrix_to_quat, nearest_rotation, quat_to_matrix
from flex2anim.skeleton import H36M_POINTS, Skeleton

MOTION_KEYS: tuple[str, ...] = (
    "fps", "joint_names", "parents", "offsets", "rotations", "root_positions", "contacts",
    "view_names", "joints_camera", "root_camera", "joints_world",
)
#: Optional keys describing the cameras.
CAMERA_KEYS: tuple[str, ...] = ("camera_rotations", "camera_positions", "focal", "rig", "reprojection_px", "principal_point")
#: Keys written only when given (see the module docstring); readers ignore them.
OPTIONAL_KEYS: tuple[str, ...] = ("image_sizes", "image_size_estimated")
_JSON_DECIMALS = 6
_NUM_H36M = len(H36M_POINTS)


@dataclass(frozen=True)
class MotionFile:
    """A motion read from an NPZ/JSON file, with the Human3.6M joint arrays stored beside it.

    Attributes:
        motion: the clip (camera tracks when the file has views, else ``None``).
        joints_world: ``(T, 17, 3)`` Human3.6M joints in the world, metres.
        joints_camera: ``(K, T, 17, 3)`` root-relative Human3.6M joints per camera frame, metres.
    """

    motion: Motion
    joints_world: np.ndarray
    joints_camera: np.ndarray


def _h36m_indices(skeleton: Skeleton) -> list[int]:
    names = skeleton.point_names
    missing = [name for name in H36M_POINTS if name not in names]
    if missing:
        raise ValueError(f"the skeleton lacks the Human3.6M points {missing}")
    return [names.index(name) for name in H36M_POINTS]


def motion_to_arrays(motion: Motion) -> dict[str, np.ndarray]:
    """The file arrays of ``motion`` under :data:`MOTION_KEYS` (float32 data, see the module docstring)."""
    skeleton = motion.skeleton
    frames = motion.num_frames
    num_ends = len(skeleton.end_site_names)
    identity = np.tile([0.0, 0.0, 0.0, 1.0], (frames, num_ends, 1))
    world = motion.world_points()[:, _h36m_indices(skeleton)]
    if motion.cameras is None:
        names: tuple[str, ...] = ()
        joints_camera = np.zeros((0, frames, _NUM_H36M, 3))
        root_camera = np.zeros((0, frames, 3))
    else:
        names = motion.cameras.names
        joints_camera = camera_frame_points(motion)[:, :, _h36m_indices(skeleton)]
        root_camera = motion.cameras.root_positions
    contacts = np.zeros((frames, 2)) if motion.contacts is None else motion.contacts
    arrays = {
        "fps": np.float64(motion.fps),
        "joint_names": np.array(skeleton.point_names, dtype=str),
        "parents": np.array(skeleton.point_parents, dtype=np.int64),
        "offsets": skeleton.point_offsets.astype(np.float32),
        "rotations": np.concatenate([motion.rotations, identity], axis=1).astype(np.float32),
        "root_positions": motion.root_positions.astype(np.float32),
        "contacts": np.asarray(contacts, dtype=np.float32),
        "view_names": np.array(names, dtype=str).reshape(len(names)),
        "joints_camera": joints_camera.astype(np.float32),
        "root_camera": np.asarray(root_camera, dtype=np.float32),
        "joints_world": world.astype(np.float32),
    }
    arrays.update(_camera_arrays(motion))
    return arrays


def _camera_arrays(motion: Motion) -> dict[str, np.ndarray]:
    """The :data:`CAMERA_KEYS` arrays of ``motion`` (``K = 0`` without camera tracks)."""
    frames = motion.num_frames
    cameras = motion.cameras
    if cameras is None:
        return {"camera_rotations": np.zeros((0, frames, 3, 3), np.float32), "camera_positions": np.zeros((0, frames, 3), np.float32),
                "focal": np.zeros(0, np.float32), "rig": np.array([], dtype=str), "reprojection_px": np.zeros(0, np.float32),
                "principal_point": np.zeros((0, 2), np.float32)}
    views = len(cameras.names)
    rotations, centres = camera_poses(motion)
    unknown = np.full(views, np.nan)
    return {
        "camera_rotations": rotations.astype(np.float32),
        "camera_positions": centres.astype(np.float32),
        "focal": np.asarray(unknown if cameras.focal is None else cameras.focal, dtype=np.float32),
        "rig": np.array(cameras.rig or ("",) * views, dtype=str).reshape(views),
        "reprojection_px": np.asarray(unknown if cameras.reprojection_px is None else cameras.reprojection_px, dtype=np.float32),
        "principal_point": np.asarray(np.full((views, 2), np.nan) if cameras.principal is None else cameras.principal,
                                      dtype=np.float32),
    }


def _rotation_between_point_sets(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotations ``R`` minimising ``|target - R @ source|`` over ``(..., N, 3)`` point sets (Kabsch)."""
    return nearest_rotation(np.einsum("...ni,...nj->...ij", target, source))


def _numbers(arrays: Mapping[str, Any], key: str, path: str | Path) -> np.ndarray:
    """``arrays[key]`` as a float64 array; :class:`InputError` when it is not a regular array of numbers."""
    try:
        return np.asarray(arrays[key], dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(f"'{key}' must be a regular array of numbers ({error})", path) from error


def arrays_to_motion(arrays: Mapping[str, Any], path: str | Path) -> MotionFile:
    """Check the file arrays (numpy arrays or nested lists; shapes of the module docstring) and rebuild the motion.

    Raises:
        InputError: naming ``path`` when a key is missing or an array has the wrong shape.
    """
    missing = [key for key in MOTION_KEYS if key not in arrays]
    if missing:
        raise InputError(f"not a flex2anim motion file: missing keys {missing}", path)
    names = [str(n) for n in np.asarray(arrays["joint_names"]).reshape(-1)]
    views = tuple(str(n) for n in np.asarray(arrays["view_names"]).reshape(-1))
    rotations = _numbers(arrays, "rotations", path)
    points, frames, num_views = len(names), (rotations.shape[0] if rotations.ndim else 0), len(views)
    expected = {
        "parents": (points,), "offsets": (points, 3), "rotations": (frames, points, 4),
        "root_positions": (frames, 3), "contacts": (frames, 2),
        "joints_camera": (num_views, frames, _NUM_H36M, 3), "root_camera": (num_views, frames, 3),
        "joints_world": (frames, _NUM_H36M, 3),
    }
    data: dict[str, np.ndarray] = {}
    for key, shape in expected.items():
        value = _numbers(arrays, key, path)
        if value.size == 0 and 0 in shape:
            value = value.reshape(shape)
        if value.shape != shape:
            raise InputError(f"'{key}' must have shape {shape}, got {value.shape}", path)
        data[key] = value
    parents = tuple(int(p) for p in data["parents"])
    has_children = np.zeros(points, dtype=bool)
    has_children[[p for p in parents if p >= 0]] = True
    num_joints = points
    while num_joints > 1 and not has_children[num_joints - 1]:
        num_joints -= 1
    try:
        skeleton = Skeleton(
            joint_names=tuple(names[:num_joints]), parents=parents[:num_joints], offsets=data["offsets"][:num_joints],
            end_site_names=tuple(names[num_joints:]), end_site_parents=parents[num_joints:],
            end_site_offsets=data["offsets"][num_joints:],
        )
        local = rotations[:, :num_joints]
        cameras = None
        if num_views:
            world_relative = data["joints_world"] - data["root_positions"][:, None]
            cam_from_world = _rotation_between_point_sets(world_relative[None], data["joints_camera"])
            root_cam = cam_from_world @ quat_to_matrix(local[:, 0] / np.linalg.norm(local[:, 0], axis=-1, keepdims=True))[None]
            cameras = CameraTracks(views, matrix_to_quat(root_cam), data["root_camera"], **_camera_fields(arrays, num_views, path))
        fps = _numbers(arrays, "fps", path)
        if fps.shape != ():
            raise ValueError(f"'fps' must be one number, got shape {fps.shape}")
        motion = Motion(skeleton, local, data["root_positions"], float(fps), data["contacts"], cameras)
    except ValueError as error:
        raise InputError(str(error), path) from error
    return MotionFile(motion, data["joints_world"], data["joints_camera"])


def _camera_fields(arrays: Mapping[str, Any], views: int, path: str | Path) -> dict[str, Any]:
    """``focal``, ``rig``, ``reprojection_px`` and ``principal`` of a file (``None`` where absent or unknown)."""
    fields: dict[str, Any] = {"focal": None, "rig": None, "reprojection_px": None, "principal": None}
    for key, field, shape in (("focal", "focal", (views,)), ("reprojection_px", "reprojection_px", (views,)),
                              ("principal_point", "principal", (views, 2))):
        if key in arrays:
            value = _numbers(arrays, key, path)
            if value.shape != shape:
                raise InputError(f"'{key}' must have shape {shape}, got {value.shape}", path)
            fields[field] = None if np.isnan(value).all() else value
    if "rig" in arrays:
        rig = tuple(str(r) for r in np.asarray(arrays["rig"]).reshape(-1))
        if len(rig) != views:
            raise InputError(f"'rig' must name {views} views, got {len(rig)}", path)
        fields["rig"] = rig if all(rig) else None
    return fields


def _file_arrays(
    motion: Motion, image_sizes: Any | None, image_size_estimated: Any | None
) -> dict[str, np.ndarray]:
    arrays = motion_to_arrays(motion)
    if image_sizes is not None:
        views = len(arrays["view_names"])
        sizes = np.asarray(image_sizes, dtype=np.int64).reshape(-1, 2)
        estimated = np.zeros(len(sizes), dtype=bool) if image_size_estimated is None else np.asarray(image_size_estimated, dtype=bool)
        if sizes.shape != (views, 2) or estimated.shape != (views,):
            raise ValueError(f"image_sizes must be ({views}, 2) and image_size_estimated ({views},)")
        arrays.update(image_sizes=sizes, image_size_estimated=estimated)
    return arrays


def write_npz(
    motion: Motion, path: str | Path, image_sizes: Any | None = None, image_size_estimated: Any | None = None,
    sync_offsets: Any | None = None, sync_confidence: Any | None = None,
) -> None:
    """Write ``motion`` as a compressed ``.npz`` of :func:`motion_to_arrays` (atomically), with the
    optional per-view ``image_sizes`` ``(K, 2)`` and ``image_size_estimated`` ``(K,)``, and with
    ``sync_offsets`` (``(K,)`` seconds per view, :mod:`flex2anim.sync`) and ``sync_confidence``
    (``(K,)`` in ``[0, 1]``) the keys ``sync_offsets`` and ``sync_confidence``."""
    arrays: dict[str, Any] = dict(_file_arrays(motion, image_sizes, image_size_estimated))
    if sync_offsets is not None:
        arrays["sync_offsets"] = np.asarray(sync_offsets, dtype=np.float64)
        arrays["sync_confidence"] = np.asarray(sync_confidence, dtype=np.float64)
    with atomic_write(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def write_json(
    motion: Motion, path: str | Path, image_sizes: Any | None = None, image_size_estimated: Any | None = None
) -> None:
    """Write ``motion`` as JSON: the arrays of :func:`write_npz` as nested lists (6 decimals)."""
    document = {}
    for key, value in _file_arrays(motion, image_sizes, image_size_estimated).items():
        document[key] = np.round(value.astype(np.float64), _JSON_DECIMALS).tolist() if value.dtype.kind == "f" else value.tolist()
    text = json.dumps(document, separators=(",", ":"))
    with atomic_write(path, "w") as handle:
        handle.write(text)


def read_motion_npz(path: str | Path) -> MotionFile:
    """Read a motion ``.npz`` written by :func:`write_npz`."""
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        raise InputError(f"cannot read the motion file: {error}", path) from error
    return arrays_to_motion(arrays, path)


def read_motion_json(path: str | Path) -> MotionFile:
    """Read a motion ``.json`` written by :func:`write_json`."""
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(f"cannot read the motion file: {error}", path) from error
    if not isinstance(document, dict):
        raise InputError("a motion JSON file must hold an object", path)
    return arrays_to_motion(document, path)


def read_motion_file(path: str | Path) -> MotionFile:
    """Read a ``.npz`` or ``.json`` motion file by its suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        return read_motion_npz(path)
    if suffix == ".json":
        return read_motion_json(path)
    raise InputError("a motion file must end in .npz or .json", path)

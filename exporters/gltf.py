"""glTF 2.0 export (``.glb`` binary, or ``.gltf`` JSON with a ``.bin`` buffer beside it).

File layout
-----------
* Nodes ``0 .. P-1`` are the skeleton's points, joints then end sites (node ``j`` is joint
  ``j``), each node's rest translation is its T-pose offset and its rest rotation the identity;
  the root's rest translation stands the T-pose on the floor.  ``skin.joints`` lists all ``P``
  nodes parent-first and ``skin.skeleton`` is the root node.
* Node ``P`` ("Body") carries the skinned body mesh (:mod:`exporters.mesh`); it is a scene root,
  not a child of the skeleton.  Each vertex follows one joint (``JOINTS_0``/``WEIGHTS_0`` with
  weight 1); ``inverseBindMatrices`` are the inverses of the rest-pose joint world matrices.
* World frame: Y up, metres, the character faces +Z (glTF's forward), its left is +X.
* Animation "world" (the first): one rotation channel per joint (unit quaternions XYZW), the
  root translation, and the camera nodes' translation and rotation when the cameras move; LINEAR
  samplers, one keyframe per motion frame at ``t = frame / fps`` seconds.
* With ``per_camera=True`` (and camera tracks in the motion), one more animation per view, named
  after it, in which the root is that camera's view of it expressed in a Y-up frame: the OpenCV
  camera frame (x right, y down, z forward) rotated by pi about X, i.e. ``x right, y up, z towards
  the viewer`` (``R = diag(1, -1, -1) @ R_root_cam``, ``p = diag(1, -1, -1) @ p_root_cam``, as
  :func:`flex2anim.motion.camera_view_motion`).  The camera sits at the origin of that frame looking
  down -Z, as glTF cameras do.  Other joints are as in "world".
* Camera nodes (one per view, named after it, perspective) are posed by the camera poses implied
  by the per-view roots (:func:`flex2anim.motion.camera_poses`).  A glTF camera looks down its
  -Z with +Y up, so ``R_node = R_world_from_cam @ diag(1, -1, -1)``.  ``yfov`` comes from the
  focal length in image units of the long side (``f' = f_px / max(w, h)``):
  ``yfov = 2 atan(h / (2 f' max(w, h)))``, and ``aspectRatio = w / h`` when the image size is known
  (without it the image is taken as square).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pygltflib as gl

from exporters.mesh import body_mesh
from flex2anim.atomic import atomic_write
from flex2anim.camera import CAMERA_TO_Y_UP, DEFAULT_FOCAL
from flex2anim.errors import InputError
from flex2anim.kinematics import rest_positions
from flex2anim.motion import Motion, camera_view_motion, camera_poses as implied_camera_poses
from flex2anim.rotations import matrix_to_quat, quat_make_continuous

_ZNEAR = 0.01
_MOVE_TOLERANCE = 1e-5
_BODY_COLOUR = [0.55, 0.62, 0.72, 1.0]
_ALIGNMENT = 4
_LINEAR = "LINEAR"


@dataclass
class _Buffer:
    """One growing binary buffer with its buffer views and accessors."""

    data: bytearray = field(default_factory=bytearray)
    views: list[gl.BufferView] = field(default_factory=list)
    accessors: list[gl.Accessor] = field(default_factory=list)

    def add(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        """Append ``array`` (rows = elements) in its own 4-byte-aligned view; return the accessor index."""
        components = {np.dtype(np.float32): gl.FLOAT, np.dtype(np.uint8): gl.UNSIGNED_BYTE,
                      np.dtype(np.uint16): gl.UNSIGNED_SHORT, np.dtype(np.uint32): gl.UNSIGNED_INT}
        array = np.ascontiguousarray(array)
        self.data.extend(b"\0" * (-len(self.data) % _ALIGNMENT))
        raw = array.tobytes()
        self.views.append(gl.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(raw), target=target))
        self.data.extend(raw)
        flat = array.reshape(len(array), -1)
        accessor = gl.Accessor(bufferView=len(self.views) - 1, componentType=components[array.dtype],
                               count=len(array), type=kind)
        if bounds:
            accessor.min = [v.item() for v in flat.min(axis=0)]
            accessor.max = [v.item() for v in flat.max(axis=0)]
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        return bytes(self.data) + b"\0" * (-len(self.data) % _ALIGNMENT)


def _unit_quats(quats: np.ndarray) -> np.ndarray:
    """``(T, ..., 4)`` XYZW made sign-continuous over time and unit length, as float32."""
    quats = quat_make_continuous(np.asarray(quats, dtype=np.float64), dim=0)
    quats = quats / np.linalg.norm(quats, axis=-1, keepdims=True)
    return (quats / np.linalg.norm(quats.astype(np.float32), axis=-1, keepdims=True)).astype(np.float32)


def _moves(rotations: np.ndarray, centres: np.ndarray) -> bool:
    """Whether a ``(T, 3, 3)``/``(T, 3)`` camera track departs from its first frame."""
    return bool(np.abs(rotations - rotations[:1]).max() > _MOVE_TOLERANCE
                or np.abs(centres - centres[:1]).max() > _MOVE_TOLERANCE)


def _perspective(focal: float, size: tuple[int, int] | None) -> gl.Perspective:
    """A glTF perspective camera from ``focal`` (image units of the long side) and ``(w, h)`` pixels."""
    if not focal > 0:
        raise ValueError(f"focal length must be positive, got {focal}")
    if size is None:
        return gl.Perspective(yfov=float(2.0 * np.arctan(0.5 / focal)), znear=_ZNEAR)
    width, height = float(size[0]), float(size[1])
    if not (width > 0 and height > 0):
        raise ValueError(f"image size must be positive, got {size}")
    yfov = 2.0 * np.arctan(height / (2.0 * focal * max(width, height)))
    return gl.Perspective(yfov=float(yfov), aspectRatio=width / height, znear=_ZNEAR)


def _skin_and_mesh(motion: Motion, buffer: _Buffer, rest_root: np.ndarray) -> tuple[gl.Skin, gl.Mesh]:
    """The skin (all skeleton nodes) and the body mesh bound to it."""
    num_points = motion.skeleton.num_joints + len(motion.skeleton.end_site_names)
    rest_world = rest_positions(motion.skeleton) + rest_root
    inverse_bind = np.broadcast_to(np.eye(4), (num_points, 4, 4)).copy()
    inverse_bind[:, :3, 3] = -rest_world
    ibm = buffer.add(np.swapaxes(inverse_bind, -1, -2).reshape(num_points, 16).astype(np.float32), gl.MAT4)

    body = body_mesh(motion.skeleton, rest_root)
    joint_type = np.uint8 if num_points <= 256 else np.uint16
    joints = np.zeros((len(body.joints), 4), dtype=joint_type)
    joints[:, 0] = body.joints
    weights = np.zeros((len(body.joints), 4), dtype=np.float32)
    weights[:, 0] = 1.0
    index_type = np.uint16 if len(body.positions) < 65535 else np.uint32
    attributes = gl.Attributes(
        POSITION=buffer.add(body.positions, gl.VEC3, gl.ARRAY_BUFFER, bounds=True),
        NORMAL=buffer.add(body.normals, gl.VEC3, gl.ARRAY_BUFFER),
        JOINTS_0=buffer.add(joints, gl.VEC4, gl.ARRAY_BUFFER),
        WEIGHTS_0=buffer.add(weights, gl.VEC4, gl.ARRAY_BUFFER),
    )
    indices = buffer.add(body.indices.reshape(-1).astype(index_type), gl.SCALAR, gl.ELEMENT_ARRAY_BUFFER)
    primitive = gl.Primitive(attributes=attributes, indices=indices, material=0, mode=gl.TRIANGLES)
    skin = gl.Skin(name="Skeleton", joints=list(range(num_points)), skeleton=0, inverseBindMatrices=ibm)
    return skin, gl.Mesh(name="Body", primitives=[primitive])


class _AnimationBuilder:
    """Channels and samplers of one animation sharing the clip's time accessor."""

    def __init__(self, name: str, time: int) -> None:
        self.animation = gl.Animation(name=name, channels=[], samplers=[])
        self.time = time

    def add(self, node: int, path: str, output: int) -> None:
        self.animation.samplers.append(gl.AnimationSampler(input=self.time, output=output, interpolation=_LINEAR))
        target = gl.AnimationChannelTarget(node=node, path=path)
        self.animation.channels.append(gl.AnimationChannel(sampler=len(self.animation.samplers) - 1, target=target))


def _add_camera(nodes: list[gl.Node], buffer: _Buffer, world: "_AnimationBuilder", name: str, index: int,
                world_from_cam: np.ndarray, centres: np.ndarray, perspective: gl.Perspective) -> gl.Camera:
    """Append camera ``index``'s node, posed by its ``(T, 3, 3)`` OpenCV world-from-camera rotations
    and ``(T, 3)`` centres (first frame as rest, animated in ``world`` when it moves); return the camera."""
    node_rotations = world_from_cam @ CAMERA_TO_Y_UP
    quats = _unit_quats(matrix_to_quat(node_rotations))
    centres32 = centres.astype(np.float32)
    nodes.append(gl.Node(name=name, camera=index, rotation=[v.item() for v in quats[0]],
                         translation=[v.item() for v in centres32[0]]))
    if _moves(node_rotations, centres):
        world.add(len(nodes) - 1, "translation", buffer.add(centres32, gl.VEC3))
        world.add(len(nodes) - 1, "rotation", buffer.add(quats, gl.VEC4))
    return gl.Camera(name=name, type=gl.PERSPECTIVE, perspective=perspective)


def build_gltf(
    motion: Motion,
    per_camera: bool = False,
    camera_poses: tuple[np.ndarray, np.ndarray] | None = None,
    focal: float | Sequence[float] = DEFAULT_FOCAL,
    image_sizes: Sequence[tuple[int, int]] | None = None,
) -> tuple[gl.GLTF2, bytes]:
    """The glTF document and its binary buffer for ``motion`` (see the module docstring).

    Args:
        motion: the clip.
        per_camera: add one animation per view with the root as that camera sees it (ignored
            when the motion has no camera tracks).
        camera_poses: ``(world-from-camera rotations (K, T, 3, 3), centres (K, T, 3) m)`` of the
            OpenCV-frame cameras; default: implied by the per-view roots when the motion has them.
            Cameras are exported only when poses are known.
        focal: focal length(s) in image units of the long side, one or ``K``.
        image_sizes: ``K`` ``(width, height)`` pixel sizes, or ``None`` (square images).

    Returns:
        ``(document, buffer bytes)``; the document's single buffer has no ``uri`` yet.
    """
    skeleton = motion.skeleton
    num_joints = skeleton.num_joints
    points = skeleton.point_names
    parents = skeleton.point_parents
    offsets = skeleton.point_offsets
    rest_root = np.array([0.0, -rest_positions(skeleton)[:, 1].min(), 0.0])
    names = motion.cameras.names if motion.cameras is not None else ()
    if camera_poses is None and motion.cameras is not None:
        camera_poses = implied_camera_poses(motion)
    if camera_poses is not None:
        cam_rot, cam_centre = (np.asarray(a, dtype=np.float64) for a in camera_poses)
        if cam_rot.shape[1:] != (motion.num_frames, 3, 3) or cam_centre.shape != cam_rot.shape[:2] + (3,):
            raise ValueError(f"camera_poses must be ((K, {motion.num_frames}, 3, 3), (K, {motion.num_frames}, 3))")
        names = names if len(names) == len(cam_rot) else tuple(f"camera{k}" for k in range(len(cam_rot)))
        if image_sizes is not None and len(image_sizes) != len(cam_rot):
            raise ValueError(f"image_sizes must give {len(cam_rot)} (width, height) pairs")
    num_cameras = 0 if camera_poses is None else len(names)
    focals = np.asarray(focal, dtype=np.float64).reshape(-1)
    if focals.size not in (1, num_cameras):
        raise ValueError(f"focal must be one value or one per camera ({num_cameras}), got {focals.size}")
    focals = np.broadcast_to(focals, (num_cameras,))

    buffer = _Buffer()
    nodes = [gl.Node(name=name, translation=[float(v) for v in offset], children=[])
             for name, offset in zip(points, offsets)]
    nodes[0].translation = [float(v) for v in rest_root]
    for point, parent in enumerate(parents[1:], start=1):
        nodes[parent].children.append(point)
    for node in nodes:
        node.children = node.children or None
    skin, mesh = _skin_and_mesh(motion, buffer, rest_root)
    body_node = len(nodes)
    nodes.append(gl.Node(name="Body", mesh=0, skin=0))

    time = buffer.add((np.arange(motion.num_frames) / motion.fps).astype(np.float32), gl.SCALAR, bounds=True)
    world = _AnimationBuilder("world", time)
    quats = _unit_quats(motion.rotations)
    rotation_outputs = [buffer.add(quats[:, j], gl.VEC4) for j in range(num_joints)]
    for j, output in enumerate(rotation_outputs):
        world.add(j, "rotation", output)
    world.add(0, "translation", buffer.add(motion.root_positions.astype(np.float32), gl.VEC3))

    cameras = [
        _add_camera(nodes, buffer, world, names[k], k, cam_rot[k], cam_centre[k],
                    _perspective(float(focals[k]), None if image_sizes is None else image_sizes[k]))
        for k in range(num_cameras)
    ]
    animations = [world.animation]

    if per_camera and motion.cameras is not None:
        for k, name in enumerate(motion.cameras.names):
            view = _AnimationBuilder(name, time)
            seen = camera_view_motion(motion, k)
            view.add(0, "rotation", buffer.add(_unit_quats(seen.rotations[:, 0]), gl.VEC4))
            for j in range(1, num_joints):
                view.add(j, "rotation", rotation_outputs[j])
            view.add(0, "translation", buffer.add(seen.root_positions.astype(np.float32), gl.VEC3))
            animations.append(view.animation)

    blob = buffer.blob()
    material = gl.Material(name="Body", pbrMetallicRoughness=gl.PbrMetallicRoughness(
        baseColorFactor=_BODY_COLOUR, metallicFactor=0.0, roughnessFactor=0.8))
    document = gl.GLTF2(
        asset=gl.Asset(generator="flex2anim", version="2.0"),
        scene=0,
        scenes=[gl.Scene(name="flex2anim", nodes=[0, body_node] + list(range(body_node + 1, len(nodes))))],
        nodes=nodes,
        meshes=[mesh],
        skins=[skin],
        materials=[material],
        cameras=cameras,
        animations=animations,
        accessors=buffer.accessors,
        bufferViews=buffer.views,
        buffers=[gl.Buffer(byteLength=len(blob))],
    )
    return document, blob


def write_gltf(
    motion: Motion,
    path: str | Path,
    per_camera: bool = False,
    camera_poses: tuple[np.ndarray, np.ndarray] | None = None,
    focal: float | Sequence[float] = DEFAULT_FOCAL,
    image_sizes: Sequence[tuple[int, int]] | None = None,
) -> None:
    """Write ``motion`` as ``.glb`` or as ``.gltf`` plus ``<stem>.bin`` (arguments: :func:`build_gltf`).

    Files are written atomically; on an error no new file is left behind.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        raise InputError("a glTF file name must end in .glb or .gltf", path)
    document, blob = build_gltf(motion, per_camera, camera_poses, focal, image_sizes)
    if suffix == ".glb":
        document.set_binary_blob(blob)
        payload = b"".join(document.save_to_bytes())
        with atomic_write(path, "wb") as handle:
            handle.write(payload)
        return
    bin_path = path.with_suffix(".bin")
    document.buffers[0].uri = bin_path.name
    text = document.gltf_to_json()
    with atomic_write(bin_path, "wb") as handle:
        handle.write(blob)
    try:
        with atomic_write(path, "w") as handle:
            handle.write(text)
    except BaseException:
        bin_path.unlink(missing_ok=True)
        raise

"""A simple rigidly skinned body mesh for a skeleton: one capsule per bone and a head sphere.

The mesh is built in the skeleton's rest pose (T-pose, Y up, facing +Z, metres) with the root
at ``root_position``.  Every vertex belongs to exactly one part and is bound, with weight 1,
to the joint that moves that part (the bone's parent joint).  Normals are smooth per part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from flex2anim.kinematics import rest_height, rest_positions
from flex2anim.skeleton import BONE_NAMES, POINT_BONES, POINT_NAMES, Skeleton

#: Capsule radius (metres, for a 1.75 m body) of each bone of the canonical skeleton.
_BONE_RADII: dict[str, float] = {
    "hip": 0.075, "thigh": 0.07, "shin": 0.05, "foot": 0.04, "toe": 0.03,
    "spine": 0.12, "chest": 0.13, "neck": 0.05, "head": 0.045, "head_top": 0.0,
    "collar_root": 0.05, "collar": 0.05, "upper_arm": 0.045, "forearm": 0.038, "hand": 0.035,
}
_REFERENCE_HEIGHT = 1.75
_MIN_BONE_LENGTH = 1e-3
_CAPSULE_COUNT = (12, 8)
_HEAD_SUBDIVISIONS = 2


@dataclass(frozen=True)
class BodyMesh:
    """A triangle mesh with one bound joint per vertex.

    Attributes:
        positions: ``(V, 3)`` float32 rest-pose vertex positions, metres, world frame.
        normals: ``(V, 3)`` float32 unit vertex normals.
        indices: ``(F, 3)`` vertex indices of the counter-clockwise (outward) triangles.
        joints: ``(V,)`` index of the joint (into ``skeleton.joint_names``) each vertex follows.
    """

    positions: np.ndarray
    normals: np.ndarray
    indices: np.ndarray
    joints: np.ndarray


def _bone_radius(skeleton: Skeleton, point: int, length: float, scale: float) -> float:
    """Radius of the capsule from ``point``'s parent to ``point``; 0 for no capsule."""
    canonical = skeleton.point_names == POINT_NAMES
    if canonical:
        return _BONE_RADII[BONE_NAMES[POINT_BONES[point]]] * scale
    return float(np.clip(0.25 * length, 0.02 * scale, 0.12 * scale))


def _capsule_between(start: np.ndarray, end: np.ndarray, radius: float) -> trimesh.Trimesh:
    """A capsule whose cap centres are ``start`` and ``end``."""
    axis = end - start
    capsule = trimesh.creation.capsule(height=float(np.linalg.norm(axis)), radius=radius, count=list(_CAPSULE_COUNT))
    transform = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], axis)
    transform[:3, 3] = (start + end) / 2.0
    capsule.apply_transform(transform)
    return capsule


def body_mesh(skeleton: Skeleton, root_position: np.ndarray | None = None) -> BodyMesh:
    """The rest-pose body mesh of ``skeleton``.

    Args:
        skeleton: the kinematic tree; for the canonical skeleton the head (``Head`` to
            ``HeadTop``) is a sphere and the other bones capsules of anatomical radii.
        root_position: ``(3,)`` rest position of the root, metres (default: the origin).

    Returns:
        the mesh, each vertex bound to the parent joint of its bone.
    """
    points = rest_positions(skeleton)
    if root_position is not None:
        points = points + np.asarray(root_position, dtype=np.float64)
    parents = skeleton.point_parents
    scale = rest_height(skeleton) / _REFERENCE_HEIGHT
    parts: list[trimesh.Trimesh] = []
    owners: list[int] = []
    for point in range(1, len(parents)):
        start, end = points[parents[point]], points[point]
        length = float(np.linalg.norm(end - start))
        radius = _bone_radius(skeleton, point, length, scale)
        if length < _MIN_BONE_LENGTH or radius <= 0.0:
            continue
        parts.append(_capsule_between(start, end, radius))
        owners.append(parents[point])
    if "HeadTop" in skeleton.end_site_names and "Head" in skeleton.joint_names:
        head = skeleton.joint_names.index("Head")
        top = points[skeleton.num_joints + skeleton.end_site_names.index("HeadTop")]
        sphere = trimesh.creation.icosphere(subdivisions=_HEAD_SUBDIVISIONS, radius=0.55 * float(np.linalg.norm(top - points[head])))
        sphere.apply_translation((points[head] + top) / 2.0)
        parts.append(sphere)
        owners.append(head)
    if not parts:
        raise ValueError("the skeleton has no bone long enough to draw")
    offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
    return BodyMesh(
        positions=np.concatenate([part.vertices for part in parts]).astype(np.float32),
        normals=np.concatenate([part.vertex_normals for part in parts]).astype(np.float32),
        indices=np.concatenate([part.faces + offset for part, offset in zip(parts, offsets)]),
        joints=np.concatenate([np.full(len(part.vertices), owner) for part, owner in zip(parts, owners)]),
    )

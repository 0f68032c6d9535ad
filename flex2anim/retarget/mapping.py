"""The retargeting itself: constant per-joint corrections that make canonical FK reproduce the source exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.retarget.presets import RetargetPreset, axes_to_matrix
from flex2anim.rotations import rotation_between
from flex2anim.skeleton import (
    DEFAULT_BONE_LENGTHS,
    END_SITE_PARENTS,
    JOINT_NAMES,
    MIN_BONE_LENGTH,
    NUM_JOINTS,
    PARENTS,
    POINT_BONES,
    POINT_DIRECTIONS,
    POINT_NAMES,
    Skeleton,
)

#: Junction joints: (up candidates, left-side candidates, right-side candidates).
_JUNCTIONS: dict[str, tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "Hips": (("Spine", "Spine1", "Neck", "Head"), ("LeftUpLeg", "LeftLeg"), ("RightUpLeg", "RightLeg")),
    "Spine1": (("Neck", "Head"), ("LeftArm", "LeftForeArm", "LeftShoulder"), ("RightArm", "RightForeArm", "RightShoulder")),
}

#: The canonical child whose direction a one-child joint is aligned with.
PRIMARY_CHILD: dict[str, str] = {
    "LeftUpLeg": "LeftLeg", "LeftLeg": "LeftFoot", "LeftFoot": "LeftToeBase",
    "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "RightFoot": "RightToeBase",
    "Spine": "Spine1", "Neck": "Head",
    "LeftShoulder": "LeftArm", "LeftArm": "LeftForeArm", "LeftForeArm": "LeftHand",
    "RightShoulder": "RightArm", "RightArm": "RightForeArm", "RightForeArm": "RightHand",
}


@dataclass(frozen=True)
class Retargeting:
    """A source-to-canonical mapping with its corrections and the derived canonical skeleton.

    Attributes:
        preset: the name mapping used.
        skeleton: canonical topology, offsets from the source geometry (metres).
        source_frames: ``(J,)`` source joint whose rotation drives each canonical joint
            (``-1``: virtual joint, identity local rotation).
        corrections: ``(J, 3, 3)`` the constant ``C_j`` (identity for virtual joints).
        world: ``(3, 3)`` source world to the Y-up world.
        mapped_points: canonical point index (``POINT_NAMES``) → source point index
            (the source ``Skeleton.point_names``) for every point FK must reproduce.
    """

    preset: RetargetPreset
    skeleton: Skeleton
    source_frames: np.ndarray
    corrections: np.ndarray
    world: np.ndarray
    mapped_points: dict[int, int]


def _world_rotation(up_axis: str) -> np.ndarray:
    if up_axis == "y":
        return np.eye(3)
    return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _frame_from_up_left(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """Rotation with columns (left, up, forward): Y = up, X = left made perpendicular."""
    y = up / np.linalg.norm(up)
    x = left - y * (left @ y)
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("cannot build a body frame: left-right direction parallel to up")
    x = x / norm
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _rest_positions(source: Skeleton) -> np.ndarray:
    """``(S, 3)`` joint positions of the source rest pose (zero rotations, root at its offset)."""
    eye = np.broadcast_to(np.eye(3), (source.num_joints, 3, 3))
    return forward_kinematics(eye, source.offsets, source.parents, source.offsets[0])[0]


def _source_point_frames(source: Skeleton) -> np.ndarray:
    """``(S + E,)`` source joint whose frame carries each source point."""
    return np.array(list(range(len(source.joint_names))) + list(source.end_site_parents), dtype=int)


def source_point_positions(source: Skeleton, global_rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``(..., S + E, 3)`` source joints and end sites from FK output ``(..., S, 3, 3)``, ``(..., S, 3)``."""
    if not source.end_site_names:
        return positions
    ends = end_site_positions(positions, global_rotations, source.end_site_parents, source.end_site_offsets)
    return np.concatenate([positions, ends], axis=-2)


def _reference_pose(source: Skeleton, preset: RetargetPreset, world: np.ndarray, vectors: np.ndarray,
                    point_parent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S, 3, 3)`` global frames and ``(S + E, 3)`` positions of the source's reference pose.

    Frames are the preset's reference axes (identity, i.e. the rest pose, for unlisted
    joints), turned to Y-up; positions chain the source vectors through those frames.
    """
    num_source = len(source.joint_names)
    index = {name: i for i, name in enumerate(source.joint_names)}
    ref_rot = np.broadcast_to(np.eye(3), (num_source, 3, 3)).copy()
    for joint, axes in preset.reference_axes.items():
        if joint in index:
            ref_rot[index[joint]] = axes_to_matrix(axes).T
    ref_rot = world @ ref_rot
    ref_pos = np.zeros((len(vectors), 3))
    for i in range(1, len(vectors)):
        if point_parent[i] >= 0:
            ref_pos[i] = ref_pos[point_parent[i]] + ref_rot[point_parent[i]] @ vectors[i]
    return ref_rot, ref_pos


def _canonical_reference_frames(ref_points: dict[str, np.ndarray]) -> np.ndarray:
    """``(J, 3, 3)`` canonical global frames in the source's reference pose (see module doc).

    Args:
        ref_points: reference-pose position of each mapped canonical joint.
    """

    def first_distinct(origin: np.ndarray, candidates: tuple[str, ...]) -> np.ndarray | None:
        for name in candidates:
            if name in ref_points and np.linalg.norm(ref_points[name] - origin) > MIN_BONE_LENGTH:
                return ref_points[name] - origin
        return None

    def first_mapped(candidates: tuple[str, ...]) -> np.ndarray | None:
        return next((ref_points[n] for n in candidates if n in ref_points), None)

    frames = np.zeros((NUM_JOINTS, 3, 3))
    for j, name in enumerate(JOINT_NAMES):
        parent_frame = frames[PARENTS[j]] if j > 0 else np.eye(3)
        frames[j] = parent_frame
        origin = ref_points.get(name)
        if origin is None:
            continue
        if name in _JUNCTIONS:
            ups, left_side, right_side = _JUNCTIONS[name]
            up = first_distinct(origin, ups)
            left, right = first_mapped(left_side), first_mapped(right_side)
            if up is not None and left is not None and right is not None:
                frames[j] = _frame_from_up_left(up, left - right)
        elif name in PRIMARY_CHILD:
            chain = [PRIMARY_CHILD[name]]
            while chain[-1] in PRIMARY_CHILD:
                chain.append(PRIMARY_CHILD[chain[-1]])
            target = first_distinct(origin, tuple(chain))
            if target is not None:
                rest_direction = parent_frame @ POINT_DIRECTIONS[JOINT_NAMES.index(chain[0])]
                frames[j] = rotation_between(rest_direction, target) @ parent_frame
    return frames


def build_retargeting(
    source: Skeleton,
    preset: RetargetPreset,
    sample_rotations: np.ndarray | None = None,
    sample_points: np.ndarray | None = None,
) -> Retargeting:
    """Corrections and canonical skeleton for a source skeleton.

    Args:
        source: the source skeleton (metres).
        preset: the name mapping.
        sample_rotations: optional ``(F, S, 3, 3)`` source global rotations of a clip and
        sample_points: ``(F, S + E, 3)`` its source point positions: each canonical offset
            is then the clip mean of the source vector in the parent's source frame (the
            least-squares constant, exact when the source bone is rigid).  Without them
            the rest pose (zero rotations) is used.

    Returns:
        :class:`Retargeting`.
    """
    point_names = source.point_names
    point_frame = _source_point_frames(source)
    num_source = len(source.joint_names)
    missing = sorted(set(preset.joints.values()) - set(point_names))
    if missing:
        raise ValueError(f"preset {preset.name!r}: source skeleton lacks {missing}")
    source_index = {name: i for i, name in enumerate(point_names)}
    world = _world_rotation(preset.up_axis)
    vectors = np.concatenate([source.offsets, source.end_site_offsets])
    point_parent = np.array(list(source.parents) + list(source.end_site_parents))
    if sample_rotations is None or sample_points is None:
        sample_rotations = np.broadcast_to(np.eye(3), (1, num_source, 3, 3))
        sample_points = source_point_positions(source, sample_rotations, _rest_positions(source)[None])

    ref_rot, ref_pos = _reference_pose(source, preset, world, vectors, point_parent)
    mapped = {name: source_index[src] for name, src in preset.joints.items()}
    mapped_ends = {name: source_index[src] for name, src in preset.end_sites.items() if src in source_index}
    frames = _canonical_reference_frames({name: ref_pos[i] for name, i in mapped.items()})

    source_frames = np.array([point_frame[mapped[n]] if n in mapped else -1 for n in JOINT_NAMES])
    corrections = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    for j in range(NUM_JOINTS):
        if source_frames[j] >= 0:
            corrections[j] = ref_rot[source_frames[j]].T @ frames[j]

    def source_vector(a: int, k: int) -> np.ndarray:
        """Mean vector from source point ``a`` to ``k`` in the frame of ``a``'s joint."""
        delta = sample_points[:, k] - sample_points[:, a]
        return np.einsum("fij,fi->j", sample_rotations[:, point_frame[a]], delta) / len(delta)

    offsets = _canonical_offsets(mapped, mapped_ends, corrections, source_vector)
    skeleton = Skeleton.from_point_offsets(offsets)
    mapped_points = {JOINT_NAMES.index(n): i for n, i in mapped.items()}
    mapped_points.update({POINT_NAMES.index(n): i for n, i in mapped_ends.items()})
    return Retargeting(preset, skeleton, source_frames, corrections, world, mapped_points)


def _canonical_offsets(mapped: dict[str, int], mapped_ends: dict[str, int], corrections: np.ndarray,
                       source_vector) -> np.ndarray:
    """``(J + E, 3)`` canonical offsets: source vectors in canonical frames, or defaults."""
    all_parents = list(PARENTS) + list(END_SITE_PARENTS)
    points = {**{JOINT_NAMES.index(n): i for n, i in mapped.items()},
              **{POINT_NAMES.index(n): i for n, i in mapped_ends.items()}}
    offsets = np.zeros((len(POINT_NAMES), 3))
    default = DEFAULT_BONE_LENGTHS[np.maximum(POINT_BONES, 0)] * (np.array(POINT_BONES) >= 0)
    placed = set()
    for k in sorted(points):
        if k == 0:
            continue
        # The nearest mapped canonical ancestor and the virtual joints in between.
        chain = [k]
        a = all_parents[k]
        while a not in points:
            chain.append(a)
            a = all_parents[a]
        vector = corrections[a].T @ source_vector(points[a], points[k])
        # Virtual joints placed for an earlier branch keep their offsets (they share a's frame).
        free = [c for c in chain if c not in placed]
        remainder = vector - sum((offsets[c] for c in chain if c in placed), np.zeros(3))
        weights = default[free] / default[free].sum()
        for c, w in zip(free, weights):
            offsets[c] = w * remainder
        placed.update(chain)
    scale = _size_ratio(points, all_parents, source_vector)
    for k in set(range(1, len(POINT_NAMES))) - placed:
        offsets[k] = POINT_DIRECTIONS[k] * default[k] * scale
    return offsets


def _size_ratio(points: dict[int, int], all_parents: list[int], source_vector) -> float:
    """Source size over the default skeleton's, from bones whose two ends are mapped."""
    source_total = default_total = 0.0
    for k, src in points.items():
        parent = all_parents[k]
        if parent in points and POINT_BONES[k] >= 0:
            source_total += float(np.linalg.norm(source_vector(points[parent], src)))
            default_total += float(DEFAULT_BONE_LENGTHS[POINT_BONES[k]])
    return source_total / default_total if default_total > 0 and source_total > 0 else 1.0


def retarget_rotations(retargeting: Retargeting, source_global_rotations: np.ndarray) -> np.ndarray:
    """Canonical local rotations from source global rotations.

    Args:
        retargeting: from :func:`build_retargeting`.
        source_global_rotations: ``(F, S, 3, 3)`` source global joint rotations (source world).

    Returns:
        ``(F, J, 3, 3)`` canonical local rotations; joint 0 (Hips) is relative to the Y-up world.
    """
    frames = source_global_rotations.shape[0]
    globals_ = np.zeros((frames, NUM_JOINTS, 3, 3))
    local = np.zeros_like(globals_)
    for j in range(NUM_JOINTS):
        s = retargeting.source_frames[j]
        if s >= 0:
            globals_[:, j] = retargeting.world @ source_global_rotations[:, s] @ retargeting.corrections[j]
        else:
            globals_[:, j] = globals_[:, PARENTS[j]]
        local[:, j] = globals_[:, j] if j == 0 else np.swapaxes(globals_[:, PARENTS[j]], -1, -2) @ globals_[:, j]
    return local

"""Bone lengths: symmetric canonical lengths fitted to a retargeted motion, and swapping them in."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from flex2anim.kinematics import forward_kinematics
from flex2anim.motion import Motion
from flex2anim.skeleton import (
    DEFAULT_BONE_LENGTHS,
    END_SITE_NAMES,
    END_SITE_PARENTS,
    JOINT_NAMES,
    MIN_BONE_LENGTH,
    PARENTS,
    POINT_BONES,
    POINT_DIRECTIONS,
    POINT_NAMES,
    Skeleton,
    offsets_to_bone_lengths,
)


def symmetric_source_lengths(skeleton: Skeleton) -> np.ndarray:
    """``(NUM_BONES,)`` left/right mean offset norms of a canonical-topology skeleton (>= 1 mm)."""
    if skeleton.joint_names != JOINT_NAMES or skeleton.end_site_names != END_SITE_NAMES:
        raise ValueError("needs a canonical-topology skeleton")
    offsets = skeleton.point_offsets
    return np.maximum(offsets_to_bone_lengths(offsets), MIN_BONE_LENGTH)


def fit_canonical_lengths(motion: Motion, max_frames: int = 400) -> np.ndarray:
    """Symmetric canonical bone lengths whose FK best reproduces the motion's own points.

    FK is linear in the bone lengths for fixed rotations, so this is a bounded linear
    least-squares fit (lengths >= 1 mm) of ``Skeleton.from_bone_lengths(l)`` driven by the
    motion's rotations and root to ``motion.world_points()``, over up to ``max_frames``
    evenly spaced frames.  At junctions whose source offsets are not along the canonical
    directions (e.g. shoulders above the chest joint) it moves the junction rather than
    spreading the error.

    Returns:
        ``(NUM_BONES,)`` lengths in metres.
    """
    from scipy.optimize import lsq_linear

    frames = np.unique(np.linspace(0, motion.num_frames - 1, min(max_frames, motion.num_frames)).astype(int))
    target = motion.world_points()[frames] - motion.root_positions[frames, None]
    local = motion.local_matrices()[frames]
    _, global_rot = forward_kinematics(local, motion.skeleton.offsets, motion.skeleton.parents)
    all_parents = list(PARENTS) + list(END_SITE_PARENTS)
    # design[f, k, :, b]: the displacement of point k per metre of bone b.
    design = np.zeros((len(frames), len(POINT_NAMES), 3, len(DEFAULT_BONE_LENGTHS)))
    for k in range(1, len(POINT_NAMES)):
        parent = all_parents[k]
        design[:, k] = design[:, parent] if parent > 0 else 0.0
        design[:, k, :, POINT_BONES[k]] += global_rot[:, parent] @ POINT_DIRECTIONS[k]
    result = lsq_linear(design.reshape(-1, design.shape[-1]), target.reshape(-1), bounds=(MIN_BONE_LENGTH, np.inf))
    return result.x


def to_canonical_lengths(motion: Motion, lengths: np.ndarray | None = None) -> Motion:
    """The motion on the canonical skeleton with symmetric bone lengths, rotations kept.

    Args:
        motion: a canonical-topology motion (e.g. from :func:`flex2anim.mocap.load_mocap_motion`).
        lengths: ``(NUM_BONES,)`` bone lengths in metres; default :func:`fit_canonical_lengths`
            (pass :func:`symmetric_source_lengths` for the plain left/right mean norms).

    Returns:
        A new :class:`Motion` with ``Skeleton.from_bone_lengths(lengths)``; the root track,
        rotations, fps, contacts and cameras are unchanged.  Positions differ from the
        source's wherever the source offsets are not along the canonical directions
        (junctions: hips, chest/shoulders) or not left/right symmetric.
    """
    if motion.skeleton.joint_names != JOINT_NAMES or motion.skeleton.end_site_names != END_SITE_NAMES:
        raise ValueError("to_canonical_lengths needs a canonical-topology motion")
    if lengths is None:
        lengths = fit_canonical_lengths(motion)
    return replace(motion, skeleton=Skeleton.from_bone_lengths(np.asarray(lengths, dtype=np.float64)))

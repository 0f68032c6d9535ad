"""Small pure pieces of the refinement: the body's points from its rotations and bone lengths, its
rotations in the root frame, and rotation averaging.
"""

from __future__ import annotations

import numpy as np
import torch

from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.rotations import nearest_rotation
from flex2anim.skeleton import END_SITE_PARENTS, NUM_JOINTS, PARENTS, bone_lengths_to_offsets


def body_points(local_rotations: torch.Tensor, bone_lengths: torch.Tensor) -> torch.Tensor:
    """``(T, J + E, 3)`` root-frame positions of the joints then end sites (root rotation ignored).

    Args:
        local_rotations: ``(T, J, 3, 3)``.
        bone_lengths: ``(NUM_BONES,)`` metres.
    """
    offsets = bone_lengths_to_offsets(bone_lengths)
    eye = torch.eye(3, dtype=local_rotations.dtype, device=local_rotations.device)
    rotations = torch.cat([eye.expand_as(local_rotations[:, :1]), local_rotations[:, 1:]], dim=1)
    joints, global_rot = forward_kinematics(rotations, offsets[:NUM_JOINTS], PARENTS)
    ends = end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[NUM_JOINTS:])
    return torch.cat([joints, ends], dim=-2)


def root_frame_rotations(local_rotations: np.ndarray) -> np.ndarray:
    """``(T, J, 3, 3)`` each joint's rotation relative to the root from ``(T, J, 3, 3)`` local rotations
    (the root's own is the identity)."""
    rotations = np.array(local_rotations, dtype=np.float64)
    rotations[:, 0] = np.eye(3)
    _, global_rot = forward_kinematics(rotations, np.zeros((NUM_JOINTS, 3)), PARENTS)
    return global_rot


def chordal_mean(rotations: np.ndarray, weights: np.ndarray | None = None, axis: int = 0) -> np.ndarray:
    """Rotation average (the rotation nearest to the weighted mean matrix) along ``axis``.

    Args:
        rotations: ``(..., 3, 3)`` with the averaged axis at ``axis``.
        weights: weights along that axis (broadcast), or ``None``.
    """
    rotations = np.moveaxis(np.asarray(rotations, dtype=np.float64), axis, 0)
    w = np.ones(rotations.shape[0]) if weights is None else np.moveaxis(np.asarray(weights, dtype=np.float64), axis, 0)
    w = w.reshape(w.shape + (1,) * (rotations.ndim - w.ndim))
    return nearest_rotation((rotations * w).sum(0))

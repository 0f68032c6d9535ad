"""Forward kinematics, batched: differentiable in torch, or plain numpy (torch not imported).

``global_rotation[j] = global_rotation[parent[j]] @ local_rotation[j]`` and
``position[j] = position[parent[j]] + global_rotation[parent[j]] @ offset[j]``;
the root's position is the given root translation and its rotation is ``local_rotation[0]``.
Units are those of the offsets and root translation (metres throughout the project).
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from flex2anim.arrays import is_tensor
from flex2anim.rotations import quat_to_matrix
from flex2anim.skeleton import Skeleton

if TYPE_CHECKING:
    import torch

#: Frames per forward-kinematics pass of :func:`skeleton_points_chunked` on long clips (bounds memory).
CHUNK_FRAMES = 8192


@lru_cache(maxsize=16)
def _levels(parents: tuple[int, ...]) -> tuple[list[tuple[list[int], list[int]]], list[int]]:
    """The joints below the root grouped by depth: per level ``(joints, their parents' slots in the
    level above)``, and each joint's slot in the levels concatenated in order."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    by_level = [[j for j in range(len(parents)) if depth[j] == d] for d in range(max(depth) + 1)]
    levels = [(joints, [by_level[d - 1].index(parents[j]) for j in joints]) for d, joints in enumerate(by_level) if d > 0]
    order = [j for joints in by_level for j in joints]
    return levels, [order.index(j) for j in range(len(parents))]


def _check_tree(num: int, rot_shape: tuple[int, ...], off_shape: tuple[int, ...], parents: tuple[int, ...] | list[int]) -> None:
    if rot_shape[-3:] != (num, 3, 3):
        raise ValueError(f"local_rotations must be (..., {num}, 3, 3), got {rot_shape}")
    if off_shape[-2:] != (num, 3):
        raise ValueError(f"offsets must be (..., {num}, 3), got {off_shape}")
    if any(p >= j for j, p in enumerate(parents)) or parents[0] != -1:
        raise ValueError("parents must be parent-first with the root at index 0")


def _matmul3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(..., 3, 3) @ (..., 3, 3)`` summed in index order (the same bits as torch's CPU kernel)."""
    return a[..., :, 0, None] * b[..., 0, None, :] + a[..., :, 1, None] * b[..., 1, None, :] + a[..., :, 2, None] * b[..., 2, None, :]


def _matvec3(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3) @ (..., 3)`` summed in index order."""
    return a[..., 0] * v[..., 0, None] + a[..., 1] * v[..., 1, None] + a[..., 2] * v[..., 2, None]


def _forward_kinematics_numpy(
    rot: np.ndarray, offsets: np.ndarray, parents: tuple[int, ...] | list[int], root_positions: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    off = np.asarray(offsets, dtype=rot.dtype)
    num = len(parents)
    _check_tree(num, rot.shape, off.shape, parents)
    batch = tuple(np.broadcast_shapes(rot.shape[:-3], off.shape[:-2]))
    rot = np.broadcast_to(rot, batch + (num, 3, 3))
    off = np.broadcast_to(off, batch + (num, 3))
    if root_positions is None:
        root = np.zeros(batch + (3,), dtype=rot.dtype)
    else:
        root = np.broadcast_to(np.asarray(root_positions, dtype=rot.dtype), batch + (3,))
    levels, slot = _levels(tuple(parents))
    level_rot = [rot[..., :1, :, :]]
    level_pos = [root[..., None, :]]
    for joints, parent_slots in levels:
        parent_rot = level_rot[-1][..., parent_slots, :, :]
        level_pos.append(level_pos[-1][..., parent_slots, :] + _matvec3(parent_rot, off[..., joints, :]))
        level_rot.append(_matmul3(parent_rot, rot[..., joints, :, :]))
    pos = np.concatenate(level_pos, axis=-2)[..., slot, :]
    grot = np.concatenate(level_rot, axis=-3)[..., slot, :, :]
    return pos, grot


def forward_kinematics(
    local_rotations: torch.Tensor | np.ndarray,
    offsets: torch.Tensor | np.ndarray,
    parents: tuple[int, ...] | list[int],
    root_positions: torch.Tensor | np.ndarray | None = None,
) -> tuple[torch.Tensor | np.ndarray, torch.Tensor | np.ndarray]:
    """Joint positions and global rotations from local rotations and rest offsets.

    Args:
        local_rotations: ``(..., J, 3, 3)`` rotation of each joint relative to its parent
            (the root's is relative to the world).
        offsets: ``(..., J, 3)`` or ``(J, 3)`` rest offset of each joint from its parent,
            broadcast against the batch of ``local_rotations``.
        parents: ``J`` parent indices, parent-first, ``-1`` for the root.
        root_positions: ``(..., 3)`` root translation; zero when omitted.

    Returns:
        ``(positions (..., J, 3), global_rotations (..., J, 3, 3))``, numpy if
        ``local_rotations`` is numpy, else torch.
    """
    if not is_tensor(local_rotations):
        return _forward_kinematics_numpy(np.asarray(local_rotations), np.asarray(offsets), parents, root_positions)
    import torch

    rot = local_rotations
    off = torch.as_tensor(offsets, dtype=rot.dtype, device=rot.device)
    num = len(parents)
    _check_tree(num, tuple(rot.shape), tuple(off.shape), parents)
    # numpy's broadcast_shapes: torch's imports sympy (half a second of start-up).
    batch = tuple(np.broadcast_shapes(tuple(rot.shape[:-3]), tuple(off.shape[:-2])))
    rot = rot.expand(batch + (num, 3, 3))
    off = off.expand(batch + (num, 3))
    if root_positions is None:
        root = torch.zeros(batch + (3,), dtype=rot.dtype, device=rot.device)
    else:
        root = torch.as_tensor(root_positions, dtype=rot.dtype, device=rot.device).expand(batch + (3,))

    # One batched step per tree level (a joint's parent is on the level above it).
    levels, slot = _levels(tuple(parents))
    level_rot = [rot[..., :1, :, :]]
    level_pos = [root[..., None, :]]
    for joints, parent_slots in levels:
        parent_rot = level_rot[-1][..., parent_slots, :, :]
        level_pos.append(level_pos[-1][..., parent_slots, :] + (parent_rot @ off[..., joints, :, None])[..., 0])
        level_rot.append(parent_rot @ rot[..., joints, :, :])
    pos = torch.cat(level_pos, dim=-2)[..., slot, :]
    grot = torch.cat(level_rot, dim=-3)[..., slot, :, :]
    return pos, grot


def global_rotations_to_positions(
    global_rotations: torch.Tensor,
    offsets: torch.Tensor,
    parents: tuple[int, ...] | list[int],
) -> torch.Tensor:
    """``(..., J, 3)`` joint positions relative to the root from each joint's global rotation:
    ``p_j = p_parent + G_parent o_j``, every bone rotated at once and summed along the tree by one
    product with the constant ancestor matrix (no chain of rotation products: the cheap FK for
    optimisers that parametrise the global rotations).

    Args:
        global_rotations: ``(..., J, 3, 3)`` torch tensor.
        offsets: ``(J, 3)`` rest offsets from the parents (the root's is ignored).
        parents: ``J`` parent indices, parent-first, ``-1`` for the root.
    """
    import torch

    num = len(parents)
    _check_tree(num, tuple(global_rotations.shape), tuple(offsets.shape), parents)
    off = torch.as_tensor(offsets, dtype=global_rotations.dtype, device=global_rotations.device)
    bones = (global_rotations[..., list(parents[1:]), :, :] @ off[1:, :, None])[..., 0]  # (..., J - 1, 3)
    return torch.einsum("ji,...ic->...jc", _ancestors(tuple(parents)).to(bones), bones)


@lru_cache(maxsize=None)
def _ancestors_numpy(parents: tuple[int, ...]) -> np.ndarray:
    """``(J, J - 1)``: 1 where joint ``i + 1`` lies on the path from the root to joint ``j``."""
    out = np.zeros((len(parents), len(parents) - 1))
    for j in range(1, len(parents)):
        k = j
        while k > 0:
            out[j, k - 1] = 1.0
            k = parents[k]
    return out


def _ancestors(parents: tuple[int, ...]) -> "torch.Tensor":
    import torch

    return torch.as_tensor(_ancestors_numpy(parents))


def end_site_positions(
    joint_positions: torch.Tensor | np.ndarray,
    global_rotations: torch.Tensor | np.ndarray,
    end_site_parents: tuple[int, ...],
    end_site_offsets: torch.Tensor | np.ndarray,
) -> torch.Tensor | np.ndarray:
    """``(..., E, 3)`` end-site positions from FK output and ``(..., E, 3)``/``(E, 3)`` offsets."""
    idx = list(end_site_parents)
    if is_tensor(joint_positions):
        import torch

        off = torch.as_tensor(end_site_offsets, dtype=joint_positions.dtype, device=joint_positions.device)
        return joint_positions[..., idx, :] + (global_rotations[..., idx, :, :] @ off[..., None])[..., 0]
    off = np.asarray(end_site_offsets)
    return joint_positions[..., idx, :] + np.einsum("...eij,...ej->...ei", global_rotations[..., idx, :, :], off)


def skeleton_points(
    skeleton: Skeleton,
    local_rotations: torch.Tensor | np.ndarray,
    root_positions: torch.Tensor | np.ndarray | None = None,
) -> torch.Tensor | np.ndarray:
    """``(..., J + E, 3)`` positions of all joints then all end sites of ``skeleton``."""
    pos, grot = forward_kinematics(local_rotations, skeleton.offsets, skeleton.parents, root_positions)
    ends = end_site_positions(pos, grot, skeleton.end_site_parents, skeleton.end_site_offsets)
    if is_tensor(pos):
        import torch

        return torch.cat([pos, ends], dim=-2)
    return np.concatenate([pos, ends], axis=-2)


def rest_positions(skeleton: Skeleton) -> np.ndarray:
    """``(J + E, 3)`` positions of the rest pose (identity rotations, root at the origin)."""
    eye = np.broadcast_to(np.eye(3), (skeleton.num_joints, 3, 3)).copy()
    return skeleton_points(skeleton, eye)


def rest_height(skeleton: Skeleton) -> float:
    """Height in metres of the T-pose, from the lowest to the highest point."""
    y = rest_positions(skeleton)[:, 1]
    return float(y.max() - y.min())


def skeleton_points_chunked(
    skeleton: Skeleton,
    local_rotations: np.ndarray,
    root_positions: np.ndarray,
    root_rotations: np.ndarray | None = None,
    chunk_frames: int = CHUNK_FRAMES,
) -> np.ndarray:
    """:func:`skeleton_points` over time in chunks, so long clips stay small.

    Args:
        skeleton: the skeleton.
        local_rotations: ``(T, J, 3, 3)`` matrices or ``(T, J, 4)`` XYZW quaternions (joint 0 = root).
        root_positions: ``(T, 3)`` metres.
        root_rotations: ``(T, 3, 3)`` root rotations to use instead of joint 0's, or ``None``.

    Returns:
        ``(T, J + E, 3)`` float64 positions of the joints then the end sites.
    """
    frames = local_rotations.shape[0]
    out = np.empty((frames, skeleton.num_joints + len(skeleton.end_site_names), 3))
    for start in range(0, frames, chunk_frames):
        part = slice(start, start + chunk_frames)
        rotations = np.array(local_rotations[part], dtype=np.float64)
        if rotations.shape[-1] == 4:
            rotations = quat_to_matrix(rotations)
        if root_rotations is not None:
            rotations[:, 0] = root_rotations[part]
        out[part] = skeleton_points(skeleton, rotations, np.asarray(root_positions[part], dtype=np.float64))
    return out

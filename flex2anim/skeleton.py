"""The canonical skeleton: joint order, rest pose and the symmetric bone table.

Conventions
-----------
* Joints are stored parent-first (``parents[j] < j``; the root ``Hips`` has parent ``-1``).
* Rest pose: T-pose, Y up, the character faces +Z, its left hand points to +X; metres.
* Every joint's rest local frame is aligned with the world axes, so a joint offset is
  ``length * direction`` with ``direction`` a fixed unit vector of the T-pose.
* End sites (head top, hand tips, toe tips) are leaves that carry no rotation.
* Bone lengths form a symmetric table: one length per bone *name*; the left and the right
  joint of a pair share the same entry.  ``NUM_BONES`` lengths describe a whole skeleton.

All 17 Human3.6M joints are joints or end sites of this skeleton (:data:`H36M_JOINTS`).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch is imported lazily so that light commands start fast
    import torch

# (name, parent name, bone name, rest direction); parent-first.
_JOINT_TABLE: tuple[tuple[str, str | None, str | None, tuple[float, float, float]], ...] = (
    ("Hips", None, None, (0.0, 0.0, 0.0)),
    ("LeftUpLeg", "Hips", "hip", (1.0, 0.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", "thigh", (0.0, -1.0, 0.0)),
    ("LeftFoot", "LeftLeg", "shin", (0.0, -1.0, 0.0)),
    ("LeftToeBase", "LeftFoot", "foot", (0.0, -0.5547, 0.8321)),
    ("RightUpLeg", "Hips", "hip", (-1.0, 0.0, 0.0)),
    ("RightLeg", "RightUpLeg", "thigh", (0.0, -1.0, 0.0)),
    ("RightFoot", "RightLeg", "shin", (0.0, -1.0, 0.0)),
    ("RightToeBase", "RightFoot", "foot", (0.0, -0.5547, 0.8321)),
    ("Spine", "Hips", "spine", (0.0, 1.0, 0.0)),
    ("Spine1", "Spine", "chest", (0.0, 1.0, 0.0)),
    ("Neck", "Spine1", "neck", (0.0, 1.0, 0.0)),
    ("Head", "Neck", "head", (0.0, 1.0, 0.0)),
    ("LeftShoulder", "Spine1", "collar_root", (1.0, 0.0, 0.0)),
    ("LeftArm", "LeftShoulder", "collar", (1.0, 0.0, 0.0)),
    ("LeftForeArm", "LeftArm", "upper_arm", (1.0, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", "forearm", (1.0, 0.0, 0.0)),
    ("RightShoulder", "Spine1", "collar_root", (-1.0, 0.0, 0.0)),
    ("RightArm", "RightShoulder", "collar", (-1.0, 0.0, 0.0)),
    ("RightForeArm", "RightArm", "upper_arm", (-1.0, 0.0, 0.0)),
    ("RightHand", "RightForeArm", "forearm", (-1.0, 0.0, 0.0)),
)

# (name, parent joint, bone name, rest direction).
_END_SITE_TABLE: tuple[tuple[str, str, str, tuple[float, float, float]], ...] = (
    ("LeftToeEnd", "LeftToeBase", "toe", (0.0, 0.0, 1.0)),
    ("RightToeEnd", "RightToeBase", "toe", (0.0, 0.0, 1.0)),
    ("HeadTop", "Head", "head_top", (0.0, 1.0, 0.0)),
    ("LeftHandEnd", "LeftHand", "hand", (1.0, 0.0, 0.0)),
    ("RightHandEnd", "RightHand", "hand", (-1.0, 0.0, 0.0)),
)

#: Bone names, the order of a bone-length vector.
BONE_NAMES: tuple[str, ...] = (
    "hip", "thigh", "shin", "foot", "toe",
    "spine", "chest", "neck", "head", "head_top",
    "collar_root", "collar", "upper_arm", "forearm", "hand",
)
NUM_BONES = len(BONE_NAMES)

#: Typical adult bone lengths in metres (about 1.75 m tall), in ``BONE_NAMES`` order.
DEFAULT_BONE_LENGTHS: np.ndarray = np.array(
    [0.10, 0.44, 0.42, 0.14, 0.06,
     0.23, 0.25, 0.10, 0.12, 0.12,
     0.03, 0.14, 0.28, 0.25, 0.08],
    dtype=np.float64,
)

#: The T-pose heights of the bodies the network is trained on (uniform, metres;
#: ``flex2anim.data.augment``), and their middle: the height the refinement gives a body when none
#: is given (views without calibration cannot measure a body's size).
TRAINING_HEIGHT_RANGE: tuple[float, float] = (1.45, 2.0)
TYPICAL_BODY_HEIGHT: float = sum(TRAINING_HEIGHT_RANGE) / 2.0

JOINT_NAMES: tuple[str, ...] = tuple(row[0] for row in _JOINT_TABLE)
NUM_JOINTS = len(JOINT_NAMES)
PARENTS: tuple[int, ...] = tuple(
    -1 if row[1] is None else JOINT_NAMES.index(row[1]) for row in _JOINT_TABLE
)
END_SITE_NAMES: tuple[str, ...] = tuple(row[0] for row in _END_SITE_TABLE)
END_SITE_PARENTS: tuple[int, ...] = tuple(JOINT_NAMES.index(row[1]) for row in _END_SITE_TABLE)

#: All points (joints then end sites) in one list; end sites follow the joints.
POINT_NAMES: tuple[str, ...] = JOINT_NAMES + END_SITE_NAMES
#: The parent joint of every point (-1 for the root).
POINT_PARENTS: tuple[int, ...] = PARENTS + END_SITE_PARENTS
#: Metres: the shortest bone a reconstructed or retargeted skeleton may have.
MIN_BONE_LENGTH = 1e-3

#: For every joint and end site, the index of its bone in ``BONE_NAMES`` (-1 for the root).
POINT_BONES: tuple[int, ...] = tuple(
    -1 if row[2] is None else BONE_NAMES.index(row[2]) for row in _JOINT_TABLE + _END_SITE_TABLE
)
#: Unit rest direction of each joint/end-site offset, ``(J + E) x 3``.
POINT_DIRECTIONS: np.ndarray = np.array(
    [row[3] for row in _JOINT_TABLE + _END_SITE_TABLE], dtype=np.float64
)
POINT_DIRECTIONS[1:] /= np.linalg.norm(POINT_DIRECTIONS[1:], axis=1, keepdims=True)

#: Human3.6M 17-joint order and the canonical point (joint or end site) each one is.
H36M_NAMES: tuple[str, ...] = (
    "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "spine", "thorax", "neck_nose", "head_top", "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)
H36M_POINTS: tuple[str, ...] = (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "Spine", "Spine1", "Head", "HeadTop", "LeftArm", "LeftForeArm", "LeftHand",
    "RightArm", "RightForeArm", "RightHand",
)
H36M_INDICES: tuple[int, ...] = tuple(POINT_NAMES.index(n) for n in H36M_POINTS)

#: The model's input joints: the 17 Human3.6M joints, then the big toes.
INPUT_JOINT_NAMES: tuple[str, ...] = H36M_NAMES + ("left_big_toe", "right_big_toe")
INPUT_POINTS: tuple[str, ...] = H36M_POINTS + ("LeftToeEnd", "RightToeEnd")
INPUT_INDICES: tuple[int, ...] = tuple(POINT_NAMES.index(n) for n in INPUT_POINTS)
NUM_INPUT_JOINTS = len(INPUT_JOINT_NAMES)

#: Joints whose contact with the floor is predicted, (left, right).
FOOT_JOINTS: tuple[int, int] = (JOINT_NAMES.index("LeftToeBase"), JOINT_NAMES.index("RightToeBase"))
ANKLE_JOINTS: tuple[int, int] = (JOINT_NAMES.index("LeftFoot"), JOINT_NAMES.index("RightFoot"))


def _mirror_name(name: str) -> str:
    if name.startswith("Left"):
        return "Right" + name[4:]
    if name.startswith("Right"):
        return "Left" + name[5:]
    return name


#: For every point, the index of its left/right mirror (itself for central points).
POINT_MIRROR: tuple[int, ...] = tuple(POINT_NAMES.index(_mirror_name(n)) for n in POINT_NAMES)
JOINT_MIRROR: tuple[int, ...] = POINT_MIRROR[:NUM_JOINTS]


def bone_lengths_to_offsets(lengths: "torch.Tensor | np.ndarray") -> "torch.Tensor | np.ndarray":
    """Rest offsets of all joints and end sites from a symmetric bone-length vector.

    Args:
        lengths: ``(..., NUM_BONES)`` bone lengths in metres, ``BONE_NAMES`` order.

    Returns:
        ``(..., J + E, 3)`` offsets from each point's parent in the T-pose (the root's is 0),
        of the same array type, dtype and device as ``lengths``. Differentiable in torch.
    """
    if lengths.shape[-1] != NUM_BONES:
        raise ValueError(f"expected (..., {NUM_BONES}) bone lengths, got shape {tuple(lengths.shape)}")
    bones = np.array([max(b, 0) for b in POINT_BONES])
    scale = np.array([0.0 if b < 0 else 1.0 for b in POINT_BONES])[:, None] * POINT_DIRECTIONS
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(lengths, torch.Tensor):
        index = torch.as_tensor(bones, device=lengths.device)
        direction = torch.as_tensor(scale, dtype=lengths.dtype, device=lengths.device)
        return lengths[..., index, None] * direction
    return lengths[..., bones, None] * scale


def offsets_to_bone_lengths(offsets: np.ndarray) -> np.ndarray:
    """Symmetric bone lengths from point offsets, averaging each left/right pair.

    Args:
        offsets: ``(..., J + E, 3)`` offsets in metres, ``POINT_NAMES`` order.

    Returns:
        ``(..., NUM_BONES)`` lengths: the mean norm of the offsets that share a bone.
    """
    if offsets.shape[-2:] != (len(POINT_NAMES), 3):
        raise ValueError(f"expected (..., {len(POINT_NAMES)}, 3) offsets, got {offsets.shape}")
    norms = np.linalg.norm(offsets, axis=-1)
    out = np.zeros(offsets.shape[:-2] + (NUM_BONES,), dtype=norms.dtype)
    for b in range(NUM_BONES):
        members = [i for i, pb in enumerate(POINT_BONES) if pb == b]
        out[..., b] = norms[..., members].mean(axis=-1)
    return out


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree with rest offsets (metres) in the canonical T-pose frame.

    Attributes:
        joint_names: ``J`` names, parent-first.
        parents: ``J`` parent indices, ``-1`` for the root.
        offsets: ``(J, 3)`` offset of each joint from its parent in the rest pose (the root's: its rest
            position; 0 on the canonical skeleton; FK places the root at the given root translation).
        end_site_names: ``E`` names of the leaf end sites.
        end_site_parents: ``E`` joint indices the end sites hang from.
        end_site_offsets: ``(E, 3)`` offsets of the end sites from their joints.
    """

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    end_site_names: tuple[str, ...] = ()
    end_site_parents: tuple[int, ...] = ()
    end_site_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        num = len(self.joint_names)
        if len(self.parents) != num or self.offsets.shape != (num, 3):
            raise ValueError(
                f"skeleton of {num} joints needs {num} parents and ({num}, 3) offsets, "
                f"got {len(self.parents)} and {self.offsets.shape}"
            )
        if any(p >= j for j, p in enumerate(self.parents)) or self.parents[0] != -1:
            raise ValueError("joints must be parent-first with the root at index 0")
        if self.end_site_offsets.shape != (len(self.end_site_names), 3):
            raise ValueError("end_site_offsets must be (E, 3) with E = len(end_site_names)")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def point_names(self) -> tuple[str, ...]:
        """``J + E`` names: the joints, then the end sites."""
        return self.joint_names + self.end_site_names

    @property
    def point_parents(self) -> tuple[int, ...]:
        """``J + E`` parent joints of the joints, then of the end sites (-1 for the root)."""
        return self.parents + self.end_site_parents

    @property
    def point_offsets(self) -> np.ndarray:
        """``(J + E, 3)`` rest offsets of the joints, then of the end sites."""
        return np.concatenate([self.offsets, self.end_site_offsets])

    @classmethod
    def from_bone_lengths(cls, lengths: np.ndarray | None = None) -> "Skeleton":
        """The canonical skeleton with the given ``(NUM_BONES,)`` lengths (default: adult)."""
        lengths = DEFAULT_BONE_LENGTHS if lengths is None else np.asarray(lengths, dtype=np.float64)
        if lengths.shape != (NUM_BONES,):
            raise ValueError(f"expected ({NUM_BONES},) bone lengths, got shape {lengths.shape}")
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise ValueError("bone lengths must be finite and positive")
        return cls.from_point_offsets(bone_lengths_to_offsets(lengths))

    @classmethod
    def from_point_offsets(cls, offsets: np.ndarray) -> "Skeleton":
        """The canonical topology with ``(J + E, 3)`` rest offsets of its joints then end sites (metres)."""
        return cls(
            joint_names=JOINT_NAMES,
            parents=PARENTS,
            offsets=offsets[:NUM_JOINTS],
            end_site_names=END_SITE_NAMES,
            end_site_parents=END_SITE_PARENTS,
            end_site_offsets=offsets[NUM_JOINTS:],
        )

    def bone_lengths(self) -> np.ndarray:
        """Symmetric ``(NUM_BONES,)`` lengths of a canonical-topology skeleton."""
        if self.joint_names != JOINT_NAMES or self.end_site_names != END_SITE_NAMES:
            raise ValueError("bone_lengths() needs the canonical joint and end-site names")
        return offsets_to_bone_lengths(np.concatenate([self.offsets, self.end_site_offsets]))

"""Retargeting a source skeleton's motion onto the canonical skeleton (no IK).

A source skeleton (e.g. from a BVH file) is mapped onto the canonical joints by name (a
:class:`RetargetPreset` or :func:`match_joint_names`).  Every mapped canonical joint ``j``
follows one source joint ``s(j)`` with a constant correction ``C_j``::

    G_can_j(t) = W @ G_src_s(j)(t) @ C_j          (global rotations, W: source world to Y-up)
    L_can_j(t) = G_can_parent(t)^T @ G_can_j(t)   (canonical local rotations)

and the canonical rest offsets are the source bone vectors re-expressed in the canonical
frames, ``o_j = C_parent^T @ v_j`` (``v_j``: vector from the parent's source point to ``j``'s,
in the parent's source frame).  Then FK of the canonical skeleton reproduces the mapped
source positions exactly, whatever ``C`` is; ``C`` only decides what the canonical local
rotations *mean*.  It is chosen from a reference pose of the source (its rest pose, or for
rigs whose rest pose is no T-pose, per-joint axis conventions of the preset) so that there
the canonical skeleton stands in its T-pose frames, with each bone turned by the smallest
rotation onto the source bone:

* ``Hips`` and ``Spine1`` (junctions): up = towards the spine/neck, left = left-minus-right
  hip/arm; the canonical character faces ``left x up`` (+Z).
* one-child joints: the parent's frame swung by the minimal rotation taking the canonical
  bone direction onto the source bone direction (twist kept from the parent);
* end joints (head, hands, toes): the parent's frame.

Canonical joints the source lacks are *virtual*: identity local rotation, offsets that split
the source vector to the next mapped joint by the default proportions, or default offsets
scaled to the source's size where nothing follows (toes, hands, head top).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace

import numpy as np

from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.motion import Motion
from flex2anim.rotations import rotation_between
from flex2anim.skeleton import (
    DEFAULT_BONE_LENGTHS,
    END_SITE_NAMES,
    END_SITE_PARENTS,
    JOINT_NAMES,
    MIN_BONE_LENGTH,
    NUM_JOINTS,
    PARENTS,
    POINT_BONES,
    POINT_DIRECTIONS,
    POINT_NAMES,
    Skeleton,
    offsets_to_bone_lengths,
)

_EPS_LENGTH = 1e-3  # metres: shorter source bones are treated as degenerate for directions.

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
class RetargetPreset:
    """A joint-name mapping onto the canonical skeleton.

    Attributes:
        name: preset name.
        joints: canonical joint name → source joint or end-site name.  Unlisted canonical
            joints are virtual.
        end_sites: canonical end-site name → source joint or end-site name (optional).
        reference_axes: for rigs whose rest pose is not a T-pose: source joint → the
            source local axes that point along canonical +X (left), +Y (up), +Z (forward)
            when the character stands in the T-pose, e.g. ``"+Y-X+Z"``.  Joints not listed
            use the rest pose (identity).
        up_axis: the source world's up axis, ``"y"`` or ``"z"`` (Z-up sources are turned
            to Y-up, keeping the source's +Y as the new -Z).
    """

    name: str
    joints: dict[str, str]
    end_sites: dict[str, str] = field(default_factory=dict)
    reference_axes: dict[str, str] = field(default_factory=dict)
    up_axis: str = "y"

    def __post_init__(self) -> None:
        unknown = (set(self.joints) - set(JOINT_NAMES)) | (set(self.end_sites) - set(END_SITE_NAMES))
        if unknown:
            raise ValueError(f"preset {self.name!r} maps unknown canonical names {sorted(unknown)}")
        if len(set(self.joints.values())) != len(self.joints):
            raise ValueError(f"preset {self.name!r} maps two canonical joints to one source joint")
        if "Hips" not in self.joints:
            raise ValueError(f"preset {self.name!r} must map Hips")
        if self.up_axis not in ("y", "z"):
            raise ValueError(f"up_axis must be 'y' or 'z', got {self.up_axis!r}")
        for axes in self.reference_axes.values():
            axes_to_matrix(axes)


def axes_to_matrix(axes: str) -> np.ndarray:
    """``"+Y-X+Z"`` → ``(3, 3)`` matrix whose columns are those signed source axes.

    The columns are the canonical X, Y, Z axes in source local coordinates; the result
    must be a proper rotation (right-handed).
    """
    match = re.fullmatch(r"([+-][XYZ])([+-][XYZ])([+-][XYZ])", axes)
    if match is None:
        raise ValueError(f"reference axes must look like '+Y-X+Z', got {axes!r}")
    matrix = np.zeros((3, 3))
    for column, token in enumerate(match.groups()):
        matrix["XYZ".index(token[1]), column] = 1.0 if token[0] == "+" else -1.0
    if not np.isclose(np.linalg.det(matrix), 1.0):
        raise ValueError(f"reference axes {axes!r} are not a right-handed frame")
    return matrix


def _sided(left: dict[str, str]) -> dict[str, str]:
    """Add the right-side entries of a left-side mapping by swapping the side tokens."""
    out = dict(left)
    for canonical, source in left.items():
        if canonical.startswith("Left"):
            out["Right" + canonical[4:]] = _swap_side(source)
    return out


def _swap_side(name: str) -> str:
    for a, b in (("Left", "Right"), ("_L", "_R"), (".L", ".R"), ("LHip", "RHip"), ("LThumb", "RThumb")):
        if a in name:
            return name.replace(a, b)
    if re.match(r"l[A-Z]", name):  # Daz/Poser: lThigh, lShldr
        return "r" + name[1:]
    raise ValueError(f"no side token in {name!r}")


_BANDAI_TRUNK = "+Z+X+Y"
PRESETS: dict[str, RetargetPreset] = {
    "bandai": RetargetPreset(
        name="bandai",
        joints=_sided({
            "Hips": "Hips", "Spine": "Spine", "Spine1": "Chest", "Neck": "Neck", "Head": "Head",
            "LeftUpLeg": "UpperLeg_L", "LeftLeg": "LowerLeg_L", "LeftFoot": "Foot_L", "LeftToeBase": "Toes_L",
            "LeftShoulder": "Shoulder_L", "LeftArm": "UpperArm_L", "LeftForeArm": "LowerArm_L", "LeftHand": "Hand_L",
        }),
        # Measured on a standing frame: bones lie along local +X (left side, trunk) or -X
        # (right side); see docs/mocap.md.
        reference_axes={
            "Hips": "-Y+X+Z", "Spine": _BANDAI_TRUNK, "Chest": _BANDAI_TRUNK, "Neck": _BANDAI_TRUNK,
            "Head": _BANDAI_TRUNK,
            "Shoulder_L": "+X+Y+Z", "UpperArm_L": "+X+Y+Z", "LowerArm_L": "+X+Y+Z", "Hand_L": "+X+Y+Z",
            "Shoulder_R": "+X-Y-Z", "UpperArm_R": "+X-Y-Z", "LowerArm_R": "+X-Y-Z", "Hand_R": "+X-Y-Z",
            "UpperLeg_L": "+Y-X+Z", "LowerLeg_L": "+Y-X+Z", "Foot_L": "+Y+Z+X", "Toes_L": "+Y+Z+X",
            "UpperLeg_R": "+Y+X-Z", "LowerLeg_R": "+Y+X-Z", "Foot_R": "+Y-Z-X", "Toes_R": "+Y-Z-X",
        },
    ),
    "reactidle": RetargetPreset(
        name="reactidle",
        joints=_sided({
            "Hips": "pelvis.L", "Spine": "spine", "Spine1": "spine.001", "Neck": "neck", "Head": "face",
            "LeftUpLeg": "thigh.L", "LeftLeg": "shin.L", "LeftFoot": "foot.L", "LeftToeBase": "foot.L_End",
            "LeftShoulder": "shoulder.L", "LeftArm": "upper_arm.L", "LeftForeArm": "forearm.L",
            "LeftHand": "forearm.L_End",
        }),
    ),
    "cmu": RetargetPreset(
        name="cmu",
        joints=_sided({
            "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine1", "Neck": "Neck", "Head": "Head",
            "LeftUpLeg": "LeftUpLeg", "LeftLeg": "LeftLeg", "LeftFoot": "LeftFoot", "LeftToeBase": "LeftToeBase",
            "LeftShoulder": "LeftShoulder", "LeftArm": "LeftArm", "LeftForeArm": "LeftForeArm",
            "LeftHand": "LeftHand",
        }),
        end_sites=_sided({"HeadTop": "Head_End", "LeftToeEnd": "LeftToeBase_End", "LeftHandEnd": "LeftHandIndex1"}),
    ),
    # cgspeed's "Daz-friendly" CMU conversion (Daz/Poser names, rest pose a T-pose facing +Z,
    # Y up).  lButtock/rButtock (hip to thigh), the collars and the fingers' first joints carry
    # no rotation in the data; the foot's End Site is the ball of the foot; the head has no
    # End Site (only eye joints), so HeadTop and the toe ends are virtual.
    "cmu_daz": RetargetPreset(
        name="cmu_daz",
        joints=_sided({
            "Hips": "hip", "Spine": "abdomen", "Spine1": "chest", "Neck": "neck", "Head": "head",
            "LeftUpLeg": "lThigh", "LeftLeg": "lShin", "LeftFoot": "lFoot", "LeftToeBase": "lFoot_End",
            "LeftShoulder": "lCollar", "LeftArm": "lShldr", "LeftForeArm": "lForeArm", "LeftHand": "lHand",
        }),
        end_sites=_sided({"LeftHandEnd": "lMid1"}),
    ),
    "mixamo": RetargetPreset(
        name="mixamo",
        joints={k: "mixamorig:" + v for k, v in _sided({
            "Hips": "Hips", "Spine": "Spine", "Spine1": "Spine2", "Neck": "Neck", "Head": "Head",
            "LeftUpLeg": "LeftUpLeg", "LeftLeg": "LeftLeg", "LeftFoot": "LeftFoot", "LeftToeBase": "LeftToeBase",
            "LeftShoulder": "LeftShoulder", "LeftArm": "LeftArm", "LeftForeArm": "LeftForeArm",
            "LeftHand": "LeftHand",
        }).items()},
        end_sites={k: "mixamorig:" + v for k, v in _sided({
            "HeadTop": "HeadTop_End", "LeftToeEnd": "LeftToe_End", "LeftHandEnd": "LeftHandMiddle1",
        }).items()},
    ),
}


# --------------------------------------------------------------------------------- name matching

_SIDE_TOKENS = {"l": "left", "left": "left", "r": "right", "right": "right"}
_NOISE_TOKENS = {"mixamorig", "bip", "bip01", "joint", "jnt", "bone", "def", "org", "mch", "ctrl", "character",
                 "char", "skel", "j", "b", "end"}
#: Normalised body word (side and separators removed) → role.
_ROLES: dict[str, str] = {
    "hips": "hips", "pelvis": "hips", "hip": "hips", "root": "root",
    "spine": "spine", "lowerback": "lowerback", "chest": "chest", "upperchest": "chest", "torso": "spine",
    "neck": "neck", "head": "head", "face": "head",
    "thigh": "thigh", "upleg": "thigh", "upperleg": "thigh", "femur": "thigh", "leg": "shin",
    "shin": "shin", "calf": "shin", "lowerleg": "shin", "knee": "shin", "tibia": "shin",
    "foot": "foot", "ankle": "foot", "toe": "toe", "toes": "toe", "toebase": "toe", "ball": "toe",
    "collar": "clavicle", "clavicle": "clavicle", "shoulder": "shoulder", "shldr": "shoulder",
    "upperarm": "upperarm", "arm": "upperarm", "humerus": "upperarm",
    "forearm": "forearm", "lowerarm": "forearm", "elbow": "forearm",
    "hand": "hand", "wrist": "hand",
}
_LIMB_ROLES = {
    "thigh": "UpLeg", "shin": "Leg", "foot": "Foot", "toe": "ToeBase",
    "clavicle": "Shoulder", "upperarm": "Arm", "forearm": "ForeArm", "hand": "Hand",
}


def normalise_joint_name(name: str) -> tuple[str | None, str | None, int]:
    """``(side, role, index)`` of a joint name: side ``"left"``/``"right"``/``None``, a body
    role of :data:`_ROLES` (or ``None``) and a trailing number (``spine.001`` → 1, else 0).

    Case, separators (``_ . : - space``), camel case, prefixes like ``mixamorig:`` and side
    marks (``L``/``R``/``Left``/``Right`` as a prefix or suffix, ``.L``, ``_l``) are handled.
    """
    spaced = re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", " ", name)
    tokens = [t for t in re.split(r"[\s_.:\-|/]+", spaced.lower()) if t]
    index = 0
    if tokens and tokens[-1].isdigit():
        index = int(tokens.pop())
    elif tokens and re.fullmatch(r"[a-z]+\d+", tokens[-1]):
        index = int(re.search(r"\d+$", tokens[-1]).group())
        tokens[-1] = re.sub(r"\d+$", "", tokens[-1])
    tokens = [t for t in tokens if t not in _NOISE_TOKENS]
    side = None
    for position in (0, -1):
        if tokens and tokens[position] in _SIDE_TOKENS:
            side = _SIDE_TOKENS[tokens.pop(position)]
            break
    body = "".join(tokens)
    if side is None and len(body) > 1 and body[0] in "lr" and body[1:] in _ROLES and body not in _ROLES:
        side, body = _SIDE_TOKENS[body[0]], body[1:]
    return side, _ROLES.get(body), index


def _end_sites_of(source: Skeleton, joint: int) -> list[str]:
    """Names of a joint's End Sites that are not degenerate (at least 1 mm from it)."""
    return [n for n, p, o in zip(source.end_site_names, source.end_site_parents, source.end_site_offsets)
            if p == joint and np.linalg.norm(o) > _EPS_LENGTH]


def match_joint_names(source: Skeleton) -> dict[str, str]:
    """Generic canonical point (joint or end site) → source point mapping from names and tree.

    Limbs are matched by role and side (synonyms in :data:`_ROLES`); ``Spine1`` is the
    source joint where the two arms branch off, ``Spine`` the spine joint between ``Hips``
    and it; a missing hand or toe joint maps to the End Site of the forearm or foot, and
    the End Site of a mapped head, hand or toe joint becomes the head top, hand or toe end.
    """
    names = source.joint_names
    parents = source.parents
    parsed = [normalise_joint_name(n) for n in names]
    mapping: dict[str, str] = {}

    def first(pred) -> int | None:
        return next((j for j, p in enumerate(parsed) if pred(p)), None)

    hips = first(lambda p: p[1] == "hips" and p[0] is None)
    if hips is None:
        branching = [j for j in range(len(names)) if sum(1 for q in parents if q == j) >= 3]
        hips = branching[0] if branching else 0
    mapping["Hips"] = names[hips]

    roles_present = {(p[0], p[1]) for p in parsed}
    for side_word, prefix in (("left", "Left"), ("right", "Right")):
        for role, suffix in _LIMB_ROLES.items():
            wanted = role
            if role == "upperarm" and (side_word, "upperarm") not in roles_present:
                wanted = "shoulder"
            if role == "clavicle" and (side_word, "clavicle") not in roles_present:
                wanted = "shoulder" if (side_word, "upperarm") in roles_present else None
            if wanted is None:
                continue
            j = first(lambda p, w=wanted, s=side_word: p[0] == s and p[1] == w)
            if j is not None:
                mapping[prefix + suffix] = names[j]
        for joint_suffix, parent_suffix in (("Hand", "ForeArm"), ("ToeBase", "Foot")):
            if prefix + joint_suffix not in mapping and prefix + parent_suffix in mapping:
                ends = _end_sites_of(source, names.index(mapping[prefix + parent_suffix]))
                if ends:
                    mapping[prefix + joint_suffix] = ends[0]

    def ancestors(j: int) -> list[int]:
        chain = []
        while j >= 0:
            chain.append(j)
            j = parents[j]
        return chain

    left = [names.index(mapping[k]) for k in ("LeftShoulder", "LeftArm") if k in mapping]
    right = [names.index(mapping[k]) for k in ("RightShoulder", "RightArm") if k in mapping]
    if left and right:
        common = [a for a in ancestors(parents[left[0]]) if a in ancestors(right[0])]
        chest = common[0]
        if chest != hips and hips in ancestors(chest):
            mapping["Spine1"] = names[chest]
            between = ancestors(parents[chest])
            between = between[: between.index(hips)]
            if between:
                named = [j for j in reversed(between) if parsed[j][1] == "spine"]
                mapping["Spine"] = names[named[0] if named else between[len(between) // 2]]
        for shoulder_key, arm_key in (("LeftShoulder", "LeftArm"), ("RightShoulder", "RightArm")):
            if shoulder_key not in mapping and arm_key in mapping:
                arm = names.index(mapping[arm_key])
                if parents[arm] != chest and parents[arm] >= 0:
                    mapping[shoulder_key] = names[parents[arm]]
    # The neck below the head, both above the chest (when known).
    chest_index = names.index(mapping["Spine1"]) if "Spine1" in mapping else hips
    above = [j for j in range(len(names)) if j != chest_index and chest_index in ancestors(j)]
    neck = next((j for j in above if parsed[j][1] == "neck"), None)
    if neck is not None:
        mapping["Neck"] = names[neck]
    head = next((j for j in above if parsed[j][1] == "head" and (neck is None or neck in ancestors(j))), None)
    if head is not None and head != neck:
        mapping["Head"] = names[head]
    for end, joint in (("HeadTop", "Head"), ("LeftHandEnd", "LeftHand"), ("RightHandEnd", "RightHand"),
                       ("LeftToeEnd", "LeftToeBase"), ("RightToeEnd", "RightToeBase")):
        if mapping.get(joint) in names:
            ends = _end_sites_of(source, names.index(mapping[joint]))
            if ends:
                mapping[end] = ends[0]
    return mapping


def select_preset(source: Skeleton, preset: str | RetargetPreset | None = None) -> RetargetPreset:
    """The named preset, the first built-in preset whose names all exist, or a generic match."""
    if isinstance(preset, RetargetPreset):
        return preset
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"unknown retarget preset {preset!r}; known: {sorted(PRESETS)}")
        return PRESETS[preset]
    points = set(source.point_names)
    for candidate in PRESETS.values():
        if set(candidate.joints.values()) <= points:
            return candidate
    matched = match_joint_names(source)
    return RetargetPreset(
        name="generic",
        joints={k: v for k, v in matched.items() if k in JOINT_NAMES},
        end_sites={k: v for k, v in matched.items() if k in END_SITE_NAMES},
    )


# ------------------------------------------------------------------------------------ retargeting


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
            if name in ref_points and np.linalg.norm(ref_points[name] - origin) > _EPS_LENGTH:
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
    skeleton = Skeleton(
        joint_names=JOINT_NAMES,
        parents=PARENTS,
        offsets=offsets[:NUM_JOINTS],
        end_site_names=END_SITE_NAMES,
        end_site_parents=END_SITE_PARENTS,
        end_site_offsets=offsets[NUM_JOINTS:],
    )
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


def symmetric_source_lengths(skeleton: Skeleton) -> np.ndarray:
    """``(NUM_BONES,)`` left/right mean offset norms of a canonical-topology skeleton (>= 1 mm)."""
    if skeleton.joint_names != JOINT_NAMES or skeleton.end_site_names != END_SITE_NAMES:
        raise ValueError("needs a canonical-topology skeleton")
    offsets = np.concatenate([skeleton.offsets, skeleton.end_site_offsets])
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

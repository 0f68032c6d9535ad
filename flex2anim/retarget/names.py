"""Matching a source skeleton's joint names onto the canonical joints, and choosing a preset."""

from __future__ import annotations

import re

import numpy as np

from flex2anim.retarget.presets import PRESETS, RetargetPreset
from flex2anim.skeleton import END_SITE_NAMES, JOINT_NAMES, MIN_BONE_LENGTH, Skeleton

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
            if p == joint and np.linalg.norm(o) > MIN_BONE_LENGTH]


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

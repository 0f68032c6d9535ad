"""Retargeting presets: a joint-name mapping onto the canonical skeleton per known mocap source."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from flex2anim.skeleton import END_SITE_NAMES, JOINT_NAMES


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

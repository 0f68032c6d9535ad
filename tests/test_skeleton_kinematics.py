import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from flex2anim import skeleton as S
from flex2anim.kinematics import forward_kinematics, rest_height, rest_positions, skeleton_points
from flex2anim.motion import Motion


def test_parent_first_and_names():
    assert S.JOINT_NAMES[0] == "Hips" and S.PARENTS[0] == -1
    assert all(p < j for j, p in enumerate(S.PARENTS))
    assert len(S.H36M_INDICES) == 17
    for name in ("LeftToeEnd", "RightToeEnd", "HeadTop", "LeftHandEnd", "RightHandEnd"):
        assert name in S.END_SITE_NAMES


def test_rest_pose_is_t_pose_y_up_facing_z():
    skel = S.Skeleton.from_bone_lengths()
    p = dict(zip(S.POINT_NAMES, rest_positions(skel)))
    assert p["LeftHand"][0] > 0.5 and p["RightHand"][0] < -0.5
    assert abs(p["LeftHand"][1] - p["RightHand"][1]) < 1e-12  # arms horizontal
    assert p["HeadTop"][1] > p["Spine1"][1] > p["Hips"][1] > p["LeftFoot"][1]
    assert p["LeftToeEnd"][2] > p["LeftFoot"][2]  # toes point to +Z
    assert 1.6 < rest_height(skel) < 1.9


def test_symmetry_and_lengths_round_trip():
    lengths = S.DEFAULT_BONE_LENGTHS * np.linspace(0.9, 1.1, S.NUM_BONES)
    skel = S.Skeleton.from_bone_lengths(lengths)
    pts = rest_positions(skel)
    mirrored = pts[list(S.POINT_MIRROR)] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mirrored, pts, atol=1e-12)
    np.testing.assert_allclose(skel.bone_lengths(), lengths, atol=1e-12)


def test_fk_hand_computed_elbow_bend():
    skel = S.Skeleton.from_bone_lengths()
    rot = np.broadcast_to(np.eye(3), (S.NUM_JOINTS, 3, 3)).copy()
    elbow = S.JOINT_NAMES.index("LeftForeArm")
    rot[elbow] = Rotation.from_euler("z", 90, degrees=True).as_matrix()  # forearm up (+Y)
    pts = skeleton_points(skel, rot, np.array([0.0, 1.0, 0.0]))
    names = dict(zip(S.POINT_NAMES, pts))
    forearm = S.DEFAULT_BONE_LENGTHS[S.BONE_NAMES.index("forearm")]
    np.testing.assert_allclose(names["LeftHand"] - names["LeftForeArm"], [0.0, forearm, 0.0], atol=1e-12)
    assert names["Hips"][1] == 1.0


def test_fk_against_scipy_composition_and_torch():
    skel = S.Skeleton.from_bone_lengths()
    rots = Rotation.random(5 * S.NUM_JOINTS, random_state=3)
    local = rots.as_matrix().reshape(5, S.NUM_JOINTS, 3, 3)
    pos, grot = forward_kinematics(local, skel.offsets, skel.parents)
    # Reference: recursive composition with scipy.
    for t in range(5):
        g = [Rotation.from_matrix(local[t, 0])]
        ref = [np.zeros(3)]
        for j in range(1, S.NUM_JOINTS):
            p = S.PARENTS[j]
            ref.append(ref[p] + g[p].apply(skel.offsets[j]))
            g.append(g[p] * Rotation.from_matrix(local[t, j]))
        np.testing.assert_allclose(pos[t], np.array(ref), atol=1e-6)
        np.testing.assert_allclose(grot[t, -1], g[-1].as_matrix(), atol=1e-6)
    for dtype in (torch.float32, torch.float64):
        tl = torch.tensor(local, dtype=dtype, requires_grad=True)
        tpos, _ = forward_kinematics(tl, torch.tensor(skel.offsets, dtype=dtype), skel.parents)
        np.testing.assert_allclose(tpos.detach().numpy(), pos, atol=1e-5 if dtype == torch.float32 else 1e-12)
        tpos.sum().backward()
        assert tl.grad is not None


def test_offsets_from_lengths_differentiable():
    lengths = torch.tensor(S.DEFAULT_BONE_LENGTHS, requires_grad=True)
    off = S.bone_lengths_to_offsets(lengths)
    assert off.shape == (len(S.POINT_NAMES), 3)
    off.norm(dim=-1).sum().backward()
    assert torch.all(lengths.grad > 0)


def test_bad_inputs():
    with pytest.raises(ValueError):
        S.Skeleton.from_bone_lengths(np.ones(3))
    with pytest.raises(ValueError):
        S.Skeleton.from_bone_lengths(-S.DEFAULT_BONE_LENGTHS)
    skel = S.Skeleton.from_bone_lengths()
    with pytest.raises(ValueError):
        Motion(skel, np.zeros((0, S.NUM_JOINTS, 4)), np.zeros((0, 3)), 30.0)
    with pytest.raises(ValueError):
        Motion(skel, np.zeros((2, 3, 4)), np.zeros((2, 3)), 30.0)


def test_positions_from_global_rotations_match_forward_kinematics() -> None:
    from flex2anim.kinematics import global_rotations_to_positions

    skeleton = S.Skeleton.from_bone_lengths()
    local = torch.as_tensor(Rotation.random(6 * len(skeleton.parents), random_state=3).as_matrix()).reshape(6, -1, 3, 3)
    positions, global_rot = forward_kinematics(local, skeleton.offsets, skeleton.parents)
    direct = global_rotations_to_positions(global_rot, torch.as_tensor(skeleton.offsets), skeleton.parents)
    torch.testing.assert_close(direct, positions - positions[:, :1], rtol=0, atol=1e-12)

"""Retargeting BVH mocap onto the canonical skeleton: presets, name matching, exactness."""

from __future__ import annotations

import gzip
import hashlib
import re
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from exporters.bvh import read_bvh, write_bvh
from flex2anim.errors import InputError
from flex2anim import mocap
from flex2anim.mocap import (
    FRAME_RATE_OVERRIDES,
    bvh_sha256,
    clip_frame_rate,
    find_mocap_files,
    load_mocap_motion,
    retarget_bvh,
    source_mapped_positions,
    source_skeleton,
)
from flex2anim.motion import Motion
from flex2anim.retarget import (
    PRESETS,
    RetargetPreset,
    axes_to_matrix,
    fit_canonical_lengths,
    match_joint_names,
    normalise_joint_name,
    select_preset,
    symmetric_source_lengths,
    to_canonical_lengths,
)
from flex2anim.rotations import euler_to_quat, matrix_to_quat, quat_to_matrix
from flex2anim.skeleton import END_SITE_NAMES, JOINT_NAMES, NUM_JOINTS, POINT_NAMES, Skeleton

FIXTURES = Path(__file__).parent / "fixtures" / "bvh"


@pytest.fixture(scope="module")
def mocap_folder(shared_data: Callable[[str], Path]) -> Path:
    """The shared mocap folder (the test is skipped without it)."""
    return shared_data("mocap")


@pytest.fixture(scope="module")
def cmu_daz(shared_data: Callable[[str], Path]) -> Path:
    """The shared cmu_daz folder (the test is skipped without it)."""
    return shared_data("cmu_daz")


def sample_clips(mocap_folder: Path) -> list[Path]:
    clips = find_mocap_files(mocap_folder)
    return [c for c in clips if c.parent.name == "bandai"][::150] + [c for c in clips if c.parent.name == "reactidle"][:3]


def fk_error(path: Path, preset: str | None = None) -> float:
    """Max distance (m) between canonical FK and the source's mapped points over a clip.

    With ``preset``, also checks that the automatic choice picked that preset.
    """
    motion, retargeting, points = retarget_bvh(read_bvh(path))
    assert preset is None or retargeting.preset.name == preset, path
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])
    return float(np.linalg.norm(motion.world_points()[:, mapped] - source[:, mapped], axis=-1).max())


def _source(names: list[str], parents: list[int]) -> Skeleton:
    return Skeleton(tuple(names), tuple(parents), np.zeros((len(names), 3)))


# ---------------------------------------------------------------------------------- name matching


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("LeftUpLeg", ("left", "thigh", 0)),
        ("thigh.L", ("left", "thigh", 0)),
        ("mixamorig:RightForeArm", ("right", "forearm", 0)),
        ("Shoulder_R", ("right", "shoulder", 0)),
        ("upper_arm.L", ("left", "upperarm", 0)),
        ("spine.001", (None, "spine", 1)),
        ("Spine2", (None, "spine", 2)),
        ("LHipJoint", ("left", "hips", 0)),
        ("r_knee", ("right", "shin", 0)),
        ("Bip01 L Calf", ("left", "shin", 0)),
        ("Lshoulder", ("left", "shoulder", 0)),
        ("joint_Root", (None, "root", 0)),
        ("LeftHandIndex1", ("left", None, 1)),
        ("leg", (None, "shin", 0)),
    ],
)
def test_normalise_joint_name(name: str, expected: tuple) -> None:
    assert normalise_joint_name(name) == expected


CMU_TREE = [
    ("Hips", -1), ("LHipJoint", 0), ("LeftUpLeg", 1), ("LeftLeg", 2), ("LeftFoot", 3), ("LeftToeBase", 4),
    ("RHipJoint", 0), ("RightUpLeg", 6), ("RightLeg", 7), ("RightFoot", 8), ("RightToeBase", 9),
    ("LowerBack", 0), ("Spine", 11), ("Spine1", 12), ("Neck", 13), ("Neck1", 14), ("Head", 15),
    ("LeftShoulder", 13), ("LeftArm", 17), ("LeftForeArm", 18), ("LeftHand", 19), ("LeftFingerBase", 20),
    ("LeftHandIndex1", 21), ("LThumb", 20),
    ("RightShoulder", 13), ("RightArm", 24), ("RightForeArm", 25), ("RightHand", 26), ("RightFingerBase", 27),
    ("RightHandIndex1", 28), ("RThumb", 27),
]


def test_generic_matcher_reproduces_cmu_and_mixamo_presets() -> None:
    names, parents = [n for n, _ in CMU_TREE], [p for _, p in CMU_TREE]
    cmu = _source(names, parents)
    assert {k: v for k, v in match_joint_names(cmu).items() if k in JOINT_NAMES} == PRESETS["cmu"].joints
    assert select_preset(cmu).name == "cmu"
    mixamo_names = ["Hips", "Spine", "Spine1", "Spine2", "Neck", "Head", "LeftShoulder", "LeftArm", "LeftForeArm",
                    "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg",
                    "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"]
    mixamo_parents = [-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 0, 14, 15, 16, 0, 18, 19, 20]
    mixamo = _source(["mixamorig:" + n for n in mixamo_names], mixamo_parents)
    assert match_joint_names(mixamo) == PRESETS["mixamo"].joints
    assert select_preset(mixamo).name == "mixamo"


def test_presets_are_detected_and_the_generic_matcher_agrees(mocap_folder: Path) -> None:
    bandai = read_bvh(sorted((mocap_folder / "bandai").glob("*.bvh.gz"))[0])
    reactidle = read_bvh(sorted((mocap_folder / "reactidle").glob("*.bvh.gz"))[0])
    for bvh, name in ((bandai, "bandai"), (reactidle, "reactidle")):
        _, retargeting, _ = retarget_bvh(bvh)
        assert retargeting.preset.name == name
    assert match_joint_names(source_skeleton(bandai)) == PRESETS["bandai"].joints
    generic = match_joint_names(source_skeleton(reactidle))
    expected = dict(PRESETS["reactidle"].joints, Hips="pelvis")  # the preset follows pelvis.L (pelvic roll)
    assert {k: v for k, v in generic.items() if k in JOINT_NAMES} == expected


def test_preset_and_axes_validation() -> None:
    np.testing.assert_array_equal(axes_to_matrix("+Y-X+Z"), [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="right-handed"):
        axes_to_matrix("+X+Y-Z")
    with pytest.raises(ValueError, match="unknown canonical"):
        RetargetPreset("bad", {"Hips": "a", "Tail": "b"})
    with pytest.raises(ValueError, match="two canonical joints"):
        RetargetPreset("bad", {"Hips": "a", "Spine": "a"})
    with pytest.raises(ValueError, match="unknown retarget preset"):
        select_preset(_source(["Hips"], [-1]), "nope")


# ----------------------------------------------------------------------------- exact retargeting


def test_generic_skeleton_with_missing_joints() -> None:
    bvh = read_bvh(FIXTURES / "generic_minimal.bvh")
    motion, retargeting, points = retarget_bvh(bvh)
    assert retargeting.preset.name == "generic"
    assert retargeting.preset.joints["Spine1"] == "Spine"  # where the arms branch
    assert retargeting.preset.joints["LeftToeBase"] == "L_Foot_End"
    assert retargeting.preset.end_sites["LeftHandEnd"] == "L_Hand_End"
    virtual = [j for j, n in enumerate(JOINT_NAMES) if n not in retargeting.preset.joints]
    assert [JOINT_NAMES[j] for j in virtual] == ["Spine", "Neck", "LeftShoulder", "RightShoulder"]
    np.testing.assert_allclose(motion.local_matrices()[:, virtual], np.broadcast_to(np.eye(3), (3, 4, 3, 3)),
                               atol=1e-12)
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])
    np.testing.assert_allclose(motion.world_points()[:, mapped], source[:, mapped], atol=1e-9)
    # The missing Spine splits the hips-to-chest vector by the default spine:chest proportion.
    spine, chest = motion.skeleton.offsets[JOINT_NAMES.index("Spine")], motion.skeleton.offsets[JOINT_NAMES.index("Spine1")]
    assert np.linalg.norm(spine) / np.linalg.norm(chest) == pytest.approx(0.23 / 0.25)
    np.testing.assert_allclose(np.cross(spine, chest), 0.0, atol=1e-12)


def test_canonical_bvh_round_trips_through_retargeting(tmp_path: Path) -> None:
    """A BVH of the canonical skeleton retargets to itself, also from a Z-up world."""
    rng = np.random.default_rng(3)
    angles = np.cumsum(rng.normal(0.0, 0.2, (20, NUM_JOINTS, 3)), axis=0)
    root = np.cumsum(rng.normal(0.0, 0.02, (20, 3)), axis=0) + [0.0, 0.95, 0.0]
    motion = Motion(Skeleton.from_bone_lengths(), euler_to_quat(angles, "XYZ"), root, fps=25.0)
    path = tmp_path / "canonical.bvh"
    write_bvh(motion, path)
    loaded = load_mocap_motion(path, units="m")
    np.testing.assert_allclose(loaded.world_points()[:, :NUM_JOINTS], motion.world_points()[:, :NUM_JOINTS], atol=1e-5)
    np.testing.assert_allclose(loaded.skeleton.offsets, motion.skeleton.offsets, atol=1e-5)
    np.testing.assert_allclose(loaded.local_matrices(), motion.local_matrices(), atol=1e-4)

    # The same clip in a Z-up world (x, y, z) -> (x, -z, y), read with a Z-up preset.
    to_z_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    rotations = motion.rotations.copy()
    rotations[:, 0] = matrix_to_quat(to_z_up @ quat_to_matrix(motion.rotations[:, 0]))
    z_up = Motion(motion.skeleton, rotations, root @ to_z_up.T, fps=25.0)
    write_bvh(z_up, tmp_path / "z_up.bvh")
    preset = select_preset(Skeleton(JOINT_NAMES, motion.skeleton.parents, motion.skeleton.offsets))
    z_preset = RetargetPreset("z_up", preset.joints, preset.end_sites, up_axis="z")
    loaded = load_mocap_motion(tmp_path / "z_up.bvh", units="m", preset=z_preset)
    np.testing.assert_allclose(loaded.world_points()[:, :NUM_JOINTS], motion.world_points()[:, :NUM_JOINTS], atol=1e-5)


def test_fk_reproduces_sample_of_shared_clips_within_1mm(mocap_folder: Path) -> None:
    clips = sample_clips(mocap_folder)
    assert {c.parent.name for c in clips} == {"bandai", "reactidle"}
    for clip in clips:
        assert fk_error(clip) < 1e-3, clip


@pytest.mark.slow
def test_fk_reproduces_every_shared_clip_within_1mm(mocap_folder: Path) -> None:
    clips = find_mocap_files(mocap_folder)
    assert len(clips) >= 1175
    worst = max(fk_error(clip) for clip in clips)
    assert worst < 1e-3


def test_fk_reproduces_sample_of_cmu_daz_clips_within_1mm(cmu_daz: Path) -> None:
    clips = find_mocap_files(cmu_daz)[::20]
    assert {c.parent.name for c in clips} >= {"cmu_daz", "salsa"}
    for clip in clips:
        assert fk_error(clip, "cmu_daz") < 1e-3, clip


@pytest.mark.slow
def test_fk_reproduces_every_cmu_daz_clip_within_1mm(cmu_daz: Path) -> None:
    clips = find_mocap_files(cmu_daz)
    assert len(clips) >= 124
    worst = max(fk_error(clip, "cmu_daz") for clip in clips)
    assert worst < 1e-3


def test_cmu_daz_preset_meaning_and_generic_agreement(cmu_daz: Path) -> None:
    """Walks face the root's +Z and knees flex about +X; the generic matcher finds the same joints."""
    for clip in ("08_01", "08_04", "12_01"):
        motion = load_mocap_motion(cmu_daz / f"{clip}.bvh.gz")
        forward = quat_to_matrix(motion.rotations[1:, 0])[:, :, 2] * [1.0, 0.0, 1.0]
        velocity = np.diff(motion.root_positions, axis=0) * [1.0, 0.0, 1.0]
        cosine = (forward * velocity).sum(-1) / np.linalg.norm(forward, axis=-1) / np.maximum(
            np.linalg.norm(velocity, axis=-1), 1e-9)
        assert cosine.mean() > 0.9, clip
        knee = quat_to_matrix(motion.rotations[:, JOINT_NAMES.index("LeftLeg")])
        assert np.median(knee[:, 2, 1]) > 0.2 and np.abs(knee[:, 0, 1]).max() < 0.2, clip
    generic = match_joint_names(source_skeleton(read_bvh(cmu_daz / "08_01.bvh.gz")))
    assert {k: v for k, v in generic.items() if k in JOINT_NAMES} == PRESETS["cmu_daz"].joints


def test_frame_rate_override_by_content_hash(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A listed file gets its table rate, plain or gzipped; an explicit fps wins; others keep Frame Time."""
    text = (FIXTURES / "generic_minimal.bvh").read_bytes()
    plain, packed = tmp_path / "clip.bvh", tmp_path / "clip.bvh.gz"
    plain.write_bytes(text)
    packed.write_bytes(gzip.compress(text))
    digest = hashlib.sha256(text).hexdigest()
    assert bvh_sha256(plain) == bvh_sha256(packed) == digest
    header = read_bvh(plain).fps
    frames = read_bvh(plain).num_frames
    assert load_mocap_motion(plain).fps == pytest.approx(header)
    monkeypatch.setattr(mocap, "FRAME_RATE_OVERRIDES", {(frames, digest): header / 2})
    for path in (plain, packed):
        assert clip_frame_rate(read_bvh(path)) == pytest.approx(header / 2)
        assert load_mocap_motion(path).fps == pytest.approx(header / 2)
    assert load_mocap_motion(plain, fps=50.0).fps == 50.0
    monkeypatch.setattr(mocap, "FRAME_RATE_OVERRIDES", {(frames + 1, digest): header / 2})
    assert load_mocap_motion(plain).fps == pytest.approx(header)
    with pytest.raises(ValueError, match="fps must be positive"):
        load_mocap_motion(plain, fps=0.0)


def test_cmu_daz_salsa_clips_are_read_at_60_fps(cmu_daz: Path) -> None:
    """The override table names exactly the 28 salsa files; Indian and CMU clips keep 120 fps."""
    salsa = find_mocap_files(cmu_daz / "acrnn" / "salsa")
    assert len(salsa) == len(FRAME_RATE_OVERRIDES) == 28
    declared = [int(re.search(r"Frames:\s*(\d+)", gzip.decompress(p.read_bytes()).decode()).group(1)) for p in salsa]
    assert set(zip(declared, map(bvh_sha256, salsa))) == set(FRAME_RATE_OVERRIDES)
    assert load_mocap_motion(salsa[0]).fps == 60.0
    for other in (cmu_daz / "08_01.bvh.gz", cmu_daz / "acrnn" / "indian" / "04.bvh.gz"):
        assert load_mocap_motion(other).fps == pytest.approx(120.0, rel=1e-4)


def test_bandai_walks_face_forward_and_knees_bend_about_x(mocap_folder: Path) -> None:
    for pattern, sign in (("dataset-1_walk_normal_*", 1.0), ("dataset-1_walk-back_normal_*", -1.0)):
        motion = load_mocap_motion(sorted((mocap_folder / "bandai").glob(pattern + ".bvh.gz"))[0])
        forward = quat_to_matrix(motion.rotations[1:, 0])[:, :, 2] * [1.0, 0.0, 1.0]
        velocity = np.diff(motion.root_positions, axis=0) * [1.0, 0.0, 1.0]
        cosine = (forward * velocity).sum(-1) / np.linalg.norm(forward, axis=-1) / np.maximum(
            np.linalg.norm(velocity, axis=-1), 1e-9)
        assert sign * cosine.mean() > 0.9
        knee = quat_to_matrix(motion.rotations[:, JOINT_NAMES.index("LeftLeg")])
        # Flexion about +X moves the ankle backwards: R[2, 1] = sin(angle) > 0 for a bent knee.
        assert np.median(knee[:, 2, 1]) > 0.2 and np.abs(knee[:, 0, 1]).max() < 0.2


def test_to_canonical_lengths_keeps_rotations_and_stays_close(mocap_folder: Path) -> None:
    clip = sorted((mocap_folder / "bandai").glob("dataset-1_walk_normal_*.bvh.gz"))[0]
    motion, retargeting, points = retarget_bvh(read_bvh(clip))
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])
    fitted = to_canonical_lengths(motion)
    plain = to_canonical_lengths(motion, symmetric_source_lengths(motion.skeleton))
    np.testing.assert_array_equal(fitted.rotations, motion.rotations)
    assert fitted.skeleton.joint_names == JOINT_NAMES and fitted.skeleton.end_site_names == END_SITE_NAMES
    np.testing.assert_allclose(fitted.skeleton.bone_lengths(), fit_canonical_lengths(motion))

    def mpjpe(m: Motion) -> float:
        return float(np.linalg.norm(m.world_points()[:, mapped] - source[:, mapped], axis=-1).mean())

    assert mpjpe(fitted) < 0.03 and mpjpe(fitted) < mpjpe(plain)
    assert len(POINT_NAMES) == mapped.size


def test_find_mocap_files(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    for name in ("a/one.bvh", "a/two.BVH.gz", "three.bvh.gz", "notes.txt", "four.bvh.zip"):
        (tmp_path / name).write_text("x")
    assert [p.name for p in find_mocap_files(tmp_path)] == ["one.bvh", "two.BVH.gz", "three.bvh.gz"]
    assert find_mocap_files([tmp_path / "three.bvh.gz"]) == [tmp_path / "three.bvh.gz"]
    with pytest.raises(InputError, match="no such"):
        find_mocap_files(tmp_path / "missing")


def test_shared_virtual_junction_keeps_every_branch_exact() -> None:
    """Spine1, Neck and the shoulders virtual: Spine1 is shared by the head and both arms."""
    bvh = read_bvh(FIXTURES / "generic_minimal.bvh")
    generic = select_preset(source_skeleton(bvh))
    joints = {k: v for k, v in generic.joints.items() if k != "Spine1"}
    joints["Spine"] = "Spine"
    motion, retargeting, points = retarget_bvh(bvh, RetargetPreset("no_chest", joints, generic.end_sites))
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])
    np.testing.assert_allclose(motion.world_points()[:, mapped], source[:, mapped], atol=1e-9)
    virtual = [JOINT_NAMES.index(n) for n in ("Spine1", "Neck", "LeftShoulder", "RightShoulder")]
    np.testing.assert_allclose(motion.local_matrices()[:, virtual], np.broadcast_to(np.eye(3), (3, 4, 3, 3)),
                               atol=1e-12)


def test_matcher_maps_no_source_joint_twice(tmp_path: Path) -> None:
    """The arms branching at a joint named 'Neck': it is the chest, and the neck stays virtual."""
    path = tmp_path / "neck_branch.bvh"
    path.write_text((FIXTURES / "generic_minimal.bvh").read_text().replace("JOINT Spine\n", "JOINT Neck\n"))
    motion, retargeting, points = retarget_bvh(read_bvh(path))
    joints = retargeting.preset.joints
    assert joints["Spine1"] == "Neck" and "Neck" not in joints and joints["Head"] == "Head"
    assert len(set(joints.values())) == len(joints)
    source = source_mapped_positions(retargeting, points)
    mapped = ~np.isnan(source[0, :, 0])
    np.testing.assert_allclose(motion.world_points()[:, mapped], source[:, mapped], atol=1e-9)

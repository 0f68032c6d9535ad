"""Synthetic-clip tests of the training-data pipeline (no mocap files needed)."""

import numpy as np
import pytest
import torch

from flex2anim.camera import look_at, world_to_camera
from flex2anim.data.augment import leg_height, mirror_motion, random_bone_lengths, rest_height
from flex2anim.data.cameras import roll_views, sample_camera
from flex2anim.data.clips import clip_split, split_clips, synthetic_clip
from flex2anim.data.dataset import FlexDataset, collate, make_validation_batches
from flex2anim.data.projection import camera_to_pixels
from flex2anim.data.sample import SampleConfig, make_sample
from flex2anim.kinematics import rest_height as kinematics_rest_height
from flex2anim.kinematics import skeleton_points
from flex2anim.normalize import model_inputs
from flex2anim.resample import interpolate_quats
from flex2anim.rotations import quat_to_matrix
from flex2anim.skeleton import BONE_NAMES, POINT_MIRROR, Skeleton


@pytest.fixture(scope="module")
def clips():
    return [synthetic_clip(np.random.default_rng(i), frames=90, name=f"clip_{i:03d}.bvh") for i in range(12)]


def test_projection_of_known_points():
    rotation = look_at(np.array([[0.0, 1.0, -5.0]]), np.array([[0.0, 1.0, 0.0]]))
    centres = np.array([[[0.0, 1.0, -5.0]]])
    points = np.array([[[0.0, 1.0, 0.0], [0.5, 1.0, 0.0], [0.0, 2.0, 0.0]]])
    camera = world_to_camera(points[None], rotation[None], centres)
    # Looking along +Z with Y up: camera x = world -X, camera y = world -Y.
    np.testing.assert_allclose(camera[0, 0], [[0, 0, 5], [-0.5, 0, 5], [0, -1, 5]], atol=1e-12)
    pixels = camera_to_pixels(camera, np.array([[1000.0]]), np.array([[960.0, 540.0]]))
    np.testing.assert_allclose(pixels[0, 0], [[960, 540], [860, 540], [960, 340]], atol=1e-9)


def test_look_at_is_a_rotation_with_horizontal_x():
    rng = np.random.default_rng(0)
    rot = look_at(rng.normal(size=(50, 3)) * 5, rng.normal(size=(50, 3)))
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot[:, 1, 0], 0.0, atol=1e-12)  # camera x has no world-Y part
    assert np.all(rot[:, 1, 1] <= 0)  # camera y points down-ish


def test_bone_lengths_symmetric_and_in_height_range():
    rng = np.random.default_rng(1)
    heights = []
    for _ in range(200):
        lengths = random_bone_lengths(rng)
        skeleton = Skeleton.from_bone_lengths(lengths)
        heights.append(kinematics_rest_height(skeleton))
        assert abs(rest_height(lengths) - heights[-1]) < 1e-12
        assert lengths.shape == (len(BONE_NAMES),)
    assert 1.44 < min(heights) and max(heights) < 2.01
    assert np.ptp(heights) > 0.4


def test_mirrored_fk_is_reflected_fk(clips):
    clip = clips[0]
    skeleton = Skeleton.from_bone_lengths(random_bone_lengths(np.random.default_rng(2)))
    rot = clip.rotations.astype(np.float64)
    points = skeleton_points(skeleton, quat_to_matrix(rot), clip.root_positions.astype(np.float64))
    mrot, mroot = mirror_motion(rot, clip.root_positions.astype(np.float64))
    mirrored = skeleton_points(skeleton, quat_to_matrix(mrot), mroot)
    reflected = points[:, list(POINT_MIRROR)] * np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(mirrored, reflected, atol=1e-9)


def test_slerp_hits_keys_and_halfway():
    rng = np.random.default_rng(3)
    quats = rng.normal(size=(5, 2, 4))
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    out = interpolate_quats(quats, np.array([0.0, 2.0, 4.0, 1.5]))
    dots = np.abs((out[:3] * quats[[0, 2, 4]]).sum(-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    a, b, mid = quat_to_matrix(quats[1]), quat_to_matrix(quats[2]), quat_to_matrix(out[3])
    # The halfway rotation is equally far (in angle) from both keys.
    def angle(r: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.arccos(np.clip((np.trace(np.swapaxes(r, -1, -2) @ s, axis1=-2, axis2=-1) - 1) / 2, -1, 1))

    np.testing.assert_allclose(angle(a, mid), angle(mid, b), atol=1e-7)


def test_sample_targets_are_consistent(clips):
    sample = make_sample(clips[1], np.random.default_rng(4), SampleConfig(views=3, noise=0.0))
    skeleton = Skeleton.from_bone_lengths(sample["bone_lengths"].astype(np.float64))
    for k in range(3):
        local = sample["local_rotations"].astype(np.float64).copy()
        local[:, 0] = sample["root_rotations"][k]
        # FK with the camera-frame root rotation gives the root-relative camera-frame points.
        points = skeleton_points(skeleton, local)
        np.testing.assert_allclose(points, sample["points_camera"][k], atol=2e-5)
        f_img = sample["focal_px"][k] / sample["image_size"][k].max()
        np.testing.assert_allclose(sample["root_depth"][k] * f_img, sample["root_camera"][k, :, 2], rtol=1e-5)
        # World FK through the camera pose equals the camera-frame points.
        world = skeleton_points(skeleton, sample["local_rotations"].astype(np.float64), sample["root_world"])
        cam = world_to_camera(world[None], sample["camera_rotations"][k:k + 1].astype(np.float64),
                              sample["camera_centres"][k:k + 1].astype(np.float64))[0]
        np.testing.assert_allclose(cam[:, 0], sample["root_camera"][k], atol=2e-4)


def test_noise_free_keypoints_are_exact_projections(clips):
    sample = make_sample(clips[2], np.random.default_rng(5), SampleConfig(views=2, noise=0.0))
    from flex2anim.skeleton import INPUT_INDICES

    points = sample["points_camera"] + sample["root_camera"][:, :, None]
    pixels = camera_to_pixels(points[:, :, list(INPUT_INDICES)].astype(np.float64),
                              sample["focal_px"].astype(np.float64), sample["principal_px"].astype(np.float64))
    keypoints = sample["keypoints_px"]
    seen = keypoints[..., 2] > 0
    assert seen.mean() > 0.5
    np.testing.assert_array_equal(keypoints[..., 2][seen], 1.0)
    np.testing.assert_allclose(keypoints[..., :2][seen], pixels[seen], rtol=1e-5, atol=1e-2)
    width, height = sample["image_size"][:, 0], sample["image_size"][:, 1]
    np.testing.assert_array_equal(sample["inputs"], model_inputs(keypoints, width, height))


def test_split_is_deterministic_by_name(clips):
    names = [f"dataset-1_walk_{i:03d}.bvh.gz" for i in range(2000)]
    splits = [clip_split(n) for n in names]
    assert splits == [clip_split(n) for n in names]
    assert clip_split("some/folder/x.bvh") == clip_split("other/x.bvh")
    assert 0.03 < splits.count("val") / len(names) < 0.07
    train, val = split_clips(clips, "train"), split_clips(clips, "val")
    assert {c.name for c in train}.isdisjoint({c.name for c in val})
    assert len(train) + len(val) == len(clips)


def test_dataset_is_deterministic_and_collates(clips):
    a = FlexDataset(clips, split="all", seed=7, epoch_length=6)
    b = FlexDataset(clips, split="all", seed=7, epoch_length=6)
    for key, value in a[3].items():
        np.testing.assert_array_equal(value, b[3][key])
    a.set_epoch(1)
    assert not np.array_equal(a[3]["bone_lengths"], b[3]["bone_lengths"])
    batch = collate([b[i] for i in range(6)])
    views = batch["view_mask"].sum(1)
    assert batch["inputs"].shape[:2] == (6, views.max())
    assert batch["inputs"].dtype == torch.float32
    for i in range(6):
        padded = ~batch["view_mask"][i]
        assert torch.all(batch["inputs"][i][padded] == 0)
        assert torch.all(batch["camera_rotations"][i][padded] == torch.eye(3))


def test_validation_batches_fixed(clips):
    first = make_validation_batches(clips, views=2, noise=0.0, moving=False, batch_size=4, num_samples=6, split="all")
    again = make_validation_batches(clips, views=2, noise=0.0, moving=False, batch_size=4, num_samples=6, split="all")
    assert [b["inputs"].shape[0] for b in first] == [4, 2]
    for x, y in zip(first, again):
        assert torch.equal(x["keypoints_px"], y["keypoints_px"])
    # Static cameras do not move.
    centres = first[0]["camera_centres"]
    assert torch.allclose(centres, centres[:, :, :1].expand_as(centres))


def test_moving_camera_moves_and_keeps_subject_in_view(clips):
    rng = np.random.default_rng(8)
    root = clips[3].root_positions.astype(np.float64)[:64]
    kinds = set()
    for _ in range(60):
        track = sample_camera(rng, root, 1.75, 30.0, moving=True)
        kinds.add(track.kind.split("+")[0])
        cam = world_to_camera(root[None, :, None], track.rotations[None], track.centres[None])[0, :, 0]
        assert np.all(cam[:, 2] > 1.0)
        assert 1.95 <= np.linalg.norm((track.centres[0] - root.mean(0))[[0, 2]]) <= 10.05  # shake: +-cm
    assert kinds == {"orbit", "track", "dolly", "zoom", "handheld"}


@pytest.mark.parametrize("fps", [24.0, 60.0])
def test_resampling_keeps_real_time_speed(fps):
    clip = synthetic_clip(np.random.default_rng(9), frames=200, fps=24.0)
    speed = np.linalg.norm(np.diff(clip.root_positions[:, [0, 2]], axis=0), axis=-1).mean() * clip.fps
    sample = make_sample(clip, np.random.default_rng(10), SampleConfig(window=32, fps=fps, views=1))
    assert sample["fps"] == fps
    scale = leg_height(sample["bone_lengths"]) / leg_height(clip.bone_lengths)
    moved = np.linalg.norm(np.diff(sample["root_world"][:, [0, 2]], axis=0), axis=-1).mean() * fps
    np.testing.assert_allclose(moved, speed * scale, rtol=1e-3)


def test_roll_augmentation_is_exact():
    rng = np.random.default_rng(11)
    views, frames = 3, 4
    world = rng.normal(size=(frames, 26, 3)) * 0.5 + [0.0, 1.0, 0.0]
    centres = np.broadcast_to(np.array([[0.0, 1.5, -4.0], [4.0, 0.3, 0.0], [-2.0, 4.5, 2.0]])[:, None], (views, frames, 3))
    rotations = look_at(centres, np.broadcast_to([0.0, 1.0, 0.0], centres.shape))
    focal = np.full((views, frames), 900.0)
    principal = np.array([[960.0, 540.0], [500.0, 700.0], [640.0, 360.0]])
    points = world_to_camera(world, rotations, centres)
    pixels = camera_to_pixels(points, focal, principal)
    angles = np.radians([45.0, -30.0, 13.4])
    rolled_px, rolled_points, rolled_rot = roll_views(angles, pixels, principal, points, rotations)
    # Projecting the rotated 3D gives the rotated 2D, and the rotated cameras see the rotated 3D.
    np.testing.assert_allclose(camera_to_pixels(rolled_points, focal, principal), rolled_px, atol=1e-9)
    np.testing.assert_allclose(world_to_camera(world, rolled_rot, centres), rolled_points, atol=1e-12)
    # The 2D turned about the principal point by the angle (distances to it kept).
    before = np.linalg.norm(pixels - principal[:, None, None], axis=-1)
    np.testing.assert_allclose(np.linalg.norm(rolled_px - principal[:, None, None], axis=-1), before, atol=1e-9)
    turn = np.angle((rolled_px - principal[:, None, None]) @ [1, 1j]) - np.angle((pixels - principal[:, None, None]) @ [1, 1j])
    np.testing.assert_allclose(np.angle(np.exp(1j * turn)), np.broadcast_to(angles[:, None, None], turn.shape), atol=1e-9)


def test_samples_cover_wide_rolls_focals_heights_and_rigs(clips):
    rolls, focals, heights = [], [], []
    config = SampleConfig(window=8, views=4, rig_prob=0.5)
    rig_spreads = []
    for seed in range(60):
        sample = make_sample(clips[seed % len(clips)], np.random.default_rng(seed), config)
        rot = sample["camera_rotations"][:, 0]
        # Roll: the camera x axis's angle above the horizontal plane.
        rolls.extend(np.degrees(np.arcsin(np.clip(rot[:, 1, 0], -1, 1))))
        focals.extend(sample["focal_px"][:, 0] / sample["image_size"].max(axis=1))
        heights.extend(sample["camera_centres"][:, 0, 1])
        centres = sample["camera_centres"]
        if np.allclose(centres, centres[:, :1]):  # all static: maybe a rig
            azimuth = np.sort(np.arctan2(centres[:, 0, 0], centres[:, 0, 2]))
            gaps = np.diff(np.concatenate([azimuth, azimuth[:1] + 2 * np.pi]))
            rig_spreads.append(gaps.min())
    rolls = np.abs(rolls)
    assert rolls.max() < 46.0 and np.mean(rolls > 20.0) > 0.15
    assert 0.45 - 1e-6 <= min(focals) and max(focals) <= 1.3 + 1e-6 and np.ptp(focals) > 0.5
    assert min(heights) < 0.5 and max(heights) > 3.0
    # Rigs spread their cameras around the subject (gaps of at least 0.3 x 90 degrees).
    assert rig_spreads and max(rig_spreads) > 0.3 * np.pi / 2


def test_source_balanced_sampling(clips):
    labels = ["big"] * 10 + ["small"] * 2
    dataset = FlexDataset(clips, split="all", window=8, views=1, epoch_length=400, sources=labels)
    names = {id(c): label for c, label in zip(clips, labels)}
    # Sample i draws its clip from the dataset's own distribution: count by source.
    drawn = [names[id(dataset.clips[int(np.searchsorted(dataset._cumulative, np.random.default_rng([0, 0, i]).random()))])]
             for i in range(400)]
    assert 0.4 < drawn.count("small") / 400 < 0.6
    with pytest.raises(ValueError):
        FlexDataset(clips, split="all", sources=labels[:3])

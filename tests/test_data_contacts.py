"""Foot-contact labels: synthetic feet and a real Bandai walking clip."""

import numpy as np

from flex2anim.data.contacts import foot_contacts, remove_short_runs
from flex2anim.kinematics import skeleton_points
from flex2anim.rotations import quat_to_matrix
from flex2anim.skeleton import ANKLE_JOINTS, FOOT_JOINTS, POINT_NAMES, Skeleton



def _feet(toe_heights: np.ndarray, toe_speed_x: np.ndarray, fps: float) -> np.ndarray:
    """``(T, P, 3)`` points: the left toe base at the given heights and x speeds, the right one
    on the floor in frame 0 and then lifted 30 cm and moving at 2 m/s; ankles 8 cm above."""
    frames = len(toe_heights)
    points = np.zeros((frames, len(POINT_NAMES), 3))
    points[:, FOOT_JOINTS[0], 0] = np.concatenate([[0.0], np.cumsum(toe_speed_x[1:] / fps)])
    points[:, FOOT_JOINTS[0], 1] = toe_heights
    points[:, FOOT_JOINTS[1], 0] = np.arange(frames) * 2.0 / fps
    points[1:, FOOT_JOINTS[1], 1] = 0.3
    for side in range(2):
        points[:, ANKLE_JOINTS[side]] = points[:, FOOT_JOINTS[side]] + [0.0, 0.08, 0.0]
    return points


def test_contact_needs_low_and_still_foot():
    fps = 30.0
    heights = np.r_[np.zeros(20), np.full(20, 0.2), np.zeros(20)]
    speeds = np.r_[np.zeros(20), np.full(20, 2.0), np.full(20, 2.0)]  # the last part slides fast
    contacts = foot_contacts(_feet(heights, speeds, fps), fps)
    assert contacts.dtype == np.float32 and contacts.shape == (60, 2)
    np.testing.assert_array_equal(contacts[:19, 0], 1.0)
    np.testing.assert_array_equal(contacts[22:, 0], 0.0)
    np.testing.assert_array_equal(contacts[2:, 1], 0.0)


def test_short_runs_removed_but_not_at_the_ends():
    flags = np.array([1, 0, 1, 1, 1, 0, 0, 0, 1, 0, 0], dtype=bool)
    cleaned = remove_short_runs(flags, True, 2)
    np.testing.assert_array_equal(cleaned, [1, 0, 1, 1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(remove_short_runs(flags, False, 2), [1, 1, 1, 1, 1, 0, 0, 0, 1, 0, 0])


def test_real_walk_contacts_alternate(shared_data):
    from flex2anim.data.clips import load_clip

    clip = load_clip(shared_data("mocap/bandai/dataset-1_walk_normal_001.bvh.gz"))
    skeleton = Skeleton.from_bone_lengths(clip.bone_lengths)
    points = skeleton_points(skeleton, quat_to_matrix(clip.rotations.astype(np.float64)), clip.root_positions)
    np.testing.assert_array_equal(foot_contacts(points, clip.fps), clip.contacts)
    contacts = clip.contacts.astype(bool)
    fraction = contacts.mean(axis=0)
    assert np.all((0.35 < fraction) & (fraction < 0.8)), fraction
    assert np.mean(contacts.any(axis=1)) > 0.9  # walking: almost always a foot on the floor
    # Single-support phases alternate left, right, left ...
    single = [("L" if left else "R") for left, right in contacts if left != right]
    phases = [s for i, s in enumerate(single) if i == 0 or s != single[i - 1]]
    assert len(phases) >= 6
    speed = np.linalg.norm(np.gradient(points, axis=0) * clip.fps, axis=-1)
    for side in range(2):
        foot = np.minimum(speed[:, FOOT_JOINTS[side]], speed[:, ANKLE_JOINTS[side]])
        assert np.median(foot[contacts[:, side]]) < 0.15
        assert np.median(speed[~contacts[:, side], FOOT_JOINTS[side]]) > 1.0

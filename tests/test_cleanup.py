"""Clean-up: contact hysteresis, root-translation foot lock, floor fit, rotation smoothing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _synthetic_motion import synthetic_motion

from flex2anim.cleanup import (
    CleanupOptions,
    contact_labels,
    enforce_durations,
    foot_lock_offsets,
    hysteresis,
    lift_above_floor,
    remove_foot_skate,
    smooth_quaternions,
)
from flex2anim.floor import fit_floor_plane, floor_lift, heights_above_floor, sole_heights
from flex2anim.motion import CameraTracks, Motion, camera_poses
from flex2anim.skeleton import FOOT_JOINTS


def _standing_motion(frames: int, drift_per_frame: np.ndarray, cameras: bool = False) -> Motion:
    """T-pose with the root drifting linearly; feet 0.9 m below the root."""
    root = np.array([0.0, 0.93, 0.0]) + np.arange(frames)[:, None] * drift_per_frame
    tracks = None
    if cameras:
        cam_rot = Rotation.from_euler("x", 170, degrees=True).as_quat()
        tracks = CameraTracks(
            names=("a",),
            root_rotations=np.broadcast_to(cam_rot, (1, frames, 4)).copy(),
            root_positions=np.broadcast_to([0.1, 0.2, 3.0], (1, frames, 3)).copy(),
        )
    return synthetic_motion(frames, views=0, amplitude=0.0, root=root, cameras=tracks)


def test_hysteresis_keeps_state_between_thresholds() -> None:
    p = np.array([0.1, 0.7, 0.5, 0.5, 0.3, 0.5, 0.65])[:, None]
    assert hysteresis(p, 0.6, 0.4)[:, 0].tolist() == [False, True, True, True, False, False, True]


def test_contact_labels_remove_one_frame_flickers() -> None:
    rng = np.random.default_rng(0)
    truth = np.zeros(60, dtype=bool)
    truth[10:30] = True
    truth[45:60] = True
    p = np.where(truth, 0.9, 0.1) + rng.normal(0, 0.03, 60)
    p[20] = 0.05  # one-frame drop-out inside a contact
    p[38] = 0.95  # one-frame spike in a gap
    labels = contact_labels(np.stack([p, p], axis=1), CleanupOptions())
    np.testing.assert_array_equal(labels[:, 0], truth)
    np.testing.assert_array_equal(labels[:, 1], truth)
    # The plain threshold keeps both flickers.
    raw = contact_labels(np.stack([p, p], axis=1), CleanupOptions(contact_smoothing=False))
    assert raw[38, 0] and not raw[20, 0]


def test_enforce_durations_keeps_edges() -> None:
    labels = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 0, 1], dtype=bool)[:, None]
    out = enforce_durations(labels, min_contact_frames=3, min_gap_frames=2)[:, 0]
    assert out.tolist() == [True] * 6 + [False] * 5


def test_foot_lock_plants_the_foot_while_root_drifts() -> None:
    frames = 60
    motion = _standing_motion(frames, np.array([0.01, 0.002, 0.005]))
    labels = np.zeros((frames, 2), dtype=bool)
    labels[10:40, 0] = True
    labels[30:55, 1] = True
    options = CleanupOptions(blend_frames=2)
    cleaned = remove_foot_skate(motion, labels, options)
    feet = cleaned.world_points()[:, list(FOOT_JOINTS)]
    left_speed = np.linalg.norm(np.diff(feet[12:28, 0], axis=0), axis=1)
    right_speed = np.linalg.norm(np.diff(feet[42:53, 1], axis=0), axis=1)
    assert left_speed.max() < 1e-3
    assert right_speed.max() < 1e-3
    # On the floor during contact, rotations untouched, and the root does not jump back after it.
    assert np.abs(feet[12:28, 0, 1]).max() < 1e-3
    np.testing.assert_array_equal(cleaned.rotations, motion.rotations)
    assert np.linalg.norm(np.diff(cleaned.root_positions, axis=0), axis=1).max() < 0.02


def test_foot_lock_keeps_camera_poses() -> None:
    motion = _standing_motion(30, np.array([0.01, 0.0, 0.0]), cameras=True)
    labels = np.zeros((30, 2), dtype=bool)
    labels[5:25] = True
    cleaned = remove_foot_skate(motion, labels, CleanupOptions())
    for before, after in zip(camera_poses(motion), camera_poses(cleaned)):
        np.testing.assert_allclose(after, before, atol=1e-9)


def test_foot_lock_without_contacts_is_identity() -> None:
    feet = np.random.default_rng(1).normal(size=(20, 2, 3))
    np.testing.assert_array_equal(foot_lock_offsets(feet, np.zeros((20, 2), dtype=bool)), np.zeros((20, 3)))


def test_floor_fit_recovers_a_tilted_plane_with_outliers() -> None:
    rng = np.random.default_rng(2)
    tilt = Rotation.from_euler("xz", [12.0, -7.0], degrees=True).as_matrix()
    flat = np.column_stack([rng.uniform(-1.5, 1.5, 200), np.zeros(200), rng.uniform(-1.5, 1.5, 200)])
    flat[:, 1] += rng.normal(0, 0.005, 200)
    flat[:20, 1] += rng.uniform(0.1, 0.3, 20)  # feet wrongly labelled as in contact
    points = flat @ tilt.T + np.array([0.2, -0.9, 3.0])
    plane = fit_floor_plane(points, up_hint=np.array([0.0, 1.0, 0.0]))
    true_normal = tilt @ np.array([0.0, 1.0, 0.0])
    angle = np.degrees(np.arccos(np.clip(plane.normal @ true_normal, -1, 1)))
    assert angle < 1.0
    assert plane.constrained_axes == 2
    assert abs(plane.height - true_normal @ np.array([0.2, -0.9, 3.0])) < 0.005


def test_floor_fit_falls_back_to_the_hint_along_a_line() -> None:
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-2, 2, 50), rng.normal(0, 0.002, 50), rng.normal(0, 0.01, 50)])
    hint = np.array([0.0, 1.0, 0.3]) / np.linalg.norm([0.0, 1.0, 0.3])
    plane = fit_floor_plane(points, up_hint=hint)
    assert plane.constrained_axes == 1
    assert abs(plane.normal[0]) < 0.01  # perpendicular to the line
    assert plane.normal @ hint > 0.99
    assert fit_floor_plane(points[:2], up_hint=hint) is None
    # Points spread along a steep line (depth jitter along a camera ray) are not a floor.
    ray = np.outer(rng.uniform(-1, 1, 50), [0.0, 0.7, 0.7])
    assert fit_floor_plane(ray, up_hint=np.array([0.0, 1.0, 0.0])).constrained_axes == 0


def test_smooth_quaternions_never_flips_signs() -> None:
    rng = np.random.default_rng(4)
    angles = np.linspace(0, 4 * np.pi, 200) + rng.normal(0, 0.05, 200)
    quats = Rotation.from_rotvec(angles[:, None] * np.array([0.0, 1.0, 0.0])).as_quat()
    quats[rng.random(200) < 0.5] *= -1  # random sign flips, same rotations
    smoothed = smooth_quaternions(quats, sigma=2.0)
    np.testing.assert_allclose(np.linalg.norm(smoothed, axis=-1), 1.0)
    error = (Rotation.from_quat(smoothed) * Rotation.from_quat(quats).inv()).magnitude()
    assert error.max() < 0.15
    assert np.all(np.sum(smoothed[1:] * smoothed[:-1], axis=-1) > 0.99)
    np.testing.assert_array_equal(smooth_quaternions(quats, 0.0), quats)


def test_options_are_checked() -> None:
    with pytest.raises(ValueError):
        CleanupOptions(on_threshold=0.3, off_threshold=0.5)


def test_floor_lift_removes_penetration_smoothly() -> None:
    lowest = np.zeros(40)
    lowest[18:22] = -0.03  # a foot 3 cm through the floor for 4 frames
    lift = floor_lift(lowest, frames=3)
    assert np.all(lowest + lift >= -0.002)
    assert np.abs(np.diff(lift)).max() < 0.012  # fades in and out
    assert lift[:8].max() == 0.0 and lift[-8:].max() == 0.0


def test_lift_above_floor_and_sole_heights() -> None:
    motion = _standing_motion(10, np.array([0.0, -0.01, 0.0]))  # sinking 1 cm per frame
    soles = sole_heights(motion.world_points(), motion.skeleton)
    np.testing.assert_allclose(soles[:, 0], soles[:, 1])
    lifted = lift_above_floor(motion, frames=0)
    assert sole_heights(lifted.world_points(), lifted.skeleton).min() >= -1e-9


def test_a_swinging_foot_labelled_in_contact_is_dropped() -> None:
    frames, fps = 40, 30.0
    feet = np.zeros((frames, 2, 3))
    feet[:, 1, 0] = 0.3
    feet[15:25, 0, 2] = np.linspace(0.0, 0.6, 10)  # the left foot swings forward 0.6 m in 1/3 s
    feet[25:, 0, 2] = 0.6
    heights = np.zeros((frames, 2))
    heights[15:25, 0] = 0.1
    probabilities = np.full((frames, 2), 0.9)
    labels = contact_labels(probabilities, CleanupOptions(), feet, heights, fps)
    assert labels[:, 1].all()
    assert not labels[17:23, 0].any()
    assert labels[:12, 0].all() and labels[28:, 0].all()


def test_heights_above_floor_come_from_the_resting_points() -> None:
    """A floor tilted 10 degrees, toes resting on it with one foot lifted 30 cm and held still from
    frame 20: heights along the floor's normal (the lifted foot is not taken for the floor)."""
    rng = np.random.default_rng(0)
    tilt = Rotation.from_rotvec([np.radians(10.0), 0.0, 0.0]).as_matrix()
    ground = np.c_[rng.uniform(-0.5, 0.5, (40, 1)), np.zeros((40, 1)), rng.uniform(-0.5, 0.5, (40, 1))]
    toes = np.repeat(ground[:, None], 2, axis=1)
    toes[20:, 1] += [0.0, 0.3, 0.0]
    toes = toes @ tilt.T
    still = np.ones((40, 2), dtype=bool)
    heights = heights_above_floor(toes, still, np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(heights[:, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(heights[:20, 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(heights[20:, 1], 0.3, atol=1e-9)
    assert heights_above_floor(toes, np.zeros_like(still), np.array([0.0, 1.0, 0.0])) is None
    with pytest.raises(ValueError, match="points must be"):
        heights_above_floor(toes, still[:, 0], np.array([0.0, 1.0, 0.0]))

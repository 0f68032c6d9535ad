"""Frame-rate conversion of keypoints and per-frame outputs (flex2anim.resample), and its use in
reconstruct_joints."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _standin_flex import StandInFlex
from flex2anim.inference import RawPrediction, reconstruct_joints
from flex2anim.resample import (
    interpolate_rotations,
    rate_positions,
    resample_at_times,
    resample_keypoints,
    resample_outputs,
    to_model_rate,
)


def _smooth_rotations(frames: int, fps: float, shape: tuple[int, ...]) -> np.ndarray:
    """``(frames, *shape, 3, 3)`` rotations turning at under 2 rad/s."""
    rng = np.random.default_rng(0)
    times = np.arange(frames) / fps
    rates = rng.uniform(-1.0, 1.0, shape + (3,))
    rotvec = times.reshape((-1,) + (1,) * (len(shape) + 1)) * rates + rng.normal(size=shape + (3,))
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape((frames,) + shape + (3, 3))


def test_rate_positions() -> None:
    np.testing.assert_allclose(rate_positions(100, 60.0, 30.0), np.arange(50) * 2.0)
    assert len(rate_positions(10, 24.0, 30.0)) == 12 and rate_positions(10, 24.0, 30.0)[-1] <= 9
    assert len(rate_positions(1, 60.0, 30.0)) == 1
    with pytest.raises(ValueError):
        rate_positions(0, 60.0, 30.0)


def test_keypoints_interpolate_between_detections_and_keep_missing_ones() -> None:
    keypoints = np.zeros((1, 3, 2, 3))
    keypoints[0, :, 0] = [[0.0, 0.0, 1.0], [10.0, 20.0, 0.5], [20.0, 40.0, 1.0]]
    keypoints[0, :, 1] = [[5.0, 5.0, 1.0], [0.0, 0.0, 0.0], [7.0, 7.0, 1.0]]  # missing in frame 1
    out = resample_keypoints(keypoints, np.array([0.5, 0.25, 1.75, 2.0]))
    np.testing.assert_allclose(out[0, :, 0], [[5.0, 10.0, 0.75], [2.5, 5.0, 0.875], [17.5, 35.0, 0.875], [20, 40, 1]])
    np.testing.assert_allclose(out[0, :, 1], [[0.0, 0.0, 0.0], [5.0, 5.0, 1.0], [7.0, 7.0, 1.0], [7, 7, 1]])


def test_resampling_at_times_marks_times_outside_the_view_missing() -> None:
    """One view at 10 fps: between its frames as :func:`resample_keypoints`, before its first frame
    and after its last nothing."""
    keypoints = np.zeros((3, 1, 3))
    keypoints[:, 0] = [[0.0, 0.0, 1.0], [10.0, 20.0, 0.5], [20.0, 40.0, 1.0]]
    out = resample_at_times(keypoints, 10.0, np.array([-0.05, 0.0, 0.05, 0.2, 0.2 + 1e-12, 0.21]))
    np.testing.assert_allclose(out[:, 0], [[0, 0, 0], [0, 0, 1], [5, 10, 0.75], [20, 40, 1], [20, 40, 1], [0, 0, 0]])
    assert resample_at_times(np.zeros((0, 1, 3)), 10.0, np.array([0.0])).shape == (1, 1, 3)


def test_downsampling_by_two_picks_frames_and_the_round_trip_is_close() -> None:
    frames, fps, rate = 121, 60.0, 30.0
    keypoints = np.random.default_rng(1).uniform(1.0, 100.0, (2, frames, 19, 3))
    net, back = to_model_rate(keypoints, fps, rate)
    np.testing.assert_array_equal(net, keypoints[:, ::2])
    assert back.shape == (frames,) and back[-1] == 60.0
    # Outputs at the model's rate, brought back: exact on the kept frames, slerped between.
    local, root = _smooth_rotations(frames, fps, (21,)), np.swapaxes(_smooth_rotations(frames, fps, (2,)), 0, 1)
    depth = np.stack([np.linspace(3.0, 5.0, frames), np.linspace(2.0, 1.0, frames)])
    contacts = 0.5 + 0.5 * np.sin(np.arange(frames) / 20.0)[:, None] * [1.0, -1.0]
    at_rate = RawPrediction(local[::2], root[:, ::2], depth[:, ::2], np.ones(15), contacts[::2])
    restored = resample_outputs(at_rate, back)
    angle = Rotation.from_matrix((np.swapaxes(restored["local_rotations"], -1, -2) @ local).reshape(-1, 3, 3)).magnitude()
    assert angle.max() < 1e-3 and angle.reshape(frames, -1)[::2].max() < 1e-5
    root_angle = Rotation.from_matrix((np.swapaxes(restored["root_rotations"], -1, -2) @ root).reshape(-1, 3, 3)).magnitude()
    assert root_angle.max() < 1e-3
    np.testing.assert_allclose(restored["root_depth"], depth, atol=1e-5)
    np.testing.assert_allclose(restored["contacts"], contacts, atol=1e-3)


def test_the_same_rate_is_left_alone() -> None:
    keypoints = np.ones((1, 5, 19, 3))
    same, back = to_model_rate(keypoints, 30.0, 30.0)
    assert same is keypoints and back is None


def test_interpolated_rotations_hit_the_keys() -> None:
    keys = _smooth_rotations(5, 10.0, (3,))
    np.testing.assert_allclose(interpolate_rotations(keys, np.array([0.0, 2.0, 4.0])), keys[[0, 2, 4]], atol=1e-9)


def test_reconstruct_runs_the_network_at_its_rate() -> None:
    """A 60 fps clip reaches a 30 fps network as 30 fps; the motion comes back at 60 fps."""
    frames = 40
    rng = np.random.default_rng(2)
    joints = np.concatenate([rng.uniform(300.0, 700.0, (2, frames, 19, 2)), np.full((2, frames, 19, 1), 0.9)], axis=-1)
    model = StandInFlex()
    model.fps = 30.0
    result = reconstruct_joints(model, joints, np.full(2, 1000.0), np.full(2, 1000.0), ("a", "b"), 60.0)
    assert model.calls == [(1, 2, frames // 2, 60)]
    assert result.motion.num_frames == frames and result.motion.fps == 60.0

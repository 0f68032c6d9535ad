"""Model input normalisation: degenerate frames."""

from __future__ import annotations

import numpy as np

from flex2anim.normalize import MIN_FRAME_JOINTS, model_inputs


def test_frames_with_one_or_two_joints_are_empty() -> None:
    rng = np.random.default_rng(0)
    keypoints = np.concatenate([rng.uniform(200.0, 800.0, (12, 19, 2)), rng.uniform(0.3, 1.0, (12, 19, 1))], axis=-1)
    empty = keypoints.copy()
    empty[3:6] = 0.0
    degenerate = empty.copy()
    degenerate[3, 0] = keypoints[3, 0]  # one joint
    degenerate[4, [1, 4]] = keypoints[4, [1, 4]]  # the two hips
    expected = model_inputs(empty, 1000.0, 1000.0)
    # The whole clip's input is that of the empty frames (the clip's median size included).
    np.testing.assert_array_equal(model_inputs(degenerate, 1000.0, 1000.0), expected)
    assert np.all(expected[3:6, :57] == 0)
    degenerate[5, :MIN_FRAME_JOINTS] = keypoints[5, :MIN_FRAME_JOINTS]  # enough: a frame of its own
    assert model_inputs(degenerate, 1000.0, 1000.0)[5, 2] > 0

"""Statistics of the detector-like 2D noise."""

from dataclasses import replace

import numpy as np

from flex2anim.data.noise import INPUT_MIRROR, NoiseConfig, body_size, detector_keypoints, self_occluded
from flex2anim.skeleton import INPUT_JOINT_NAMES, NUM_INPUT_JOINTS

_CLEAN = NoiseConfig(view_quality=(1.0, 1.0), outlier_rate=0.0, swap_rate=0.0, drop_rate=0.0, view_drop_prob=0.0,
                     no_toes_prob=0.0)
_IMAGE = np.array([[4000.0, 4000.0]])


def _body(size: float, views: int = 1, frames: int = 400) -> np.ndarray:
    """``(K, T, N, 2)`` a fixed 2D body of the given bounding-box size, centred in the image."""
    rng = np.random.default_rng(0)
    shape = rng.uniform(-0.5, 0.5, (NUM_INPUT_JOINTS, 2))
    shape[0], shape[1] = [-0.5, -0.5], [0.5, 0.5]  # make the box exactly 1 x 1
    return np.broadcast_to(2000.0 + size * shape, (views, frames, NUM_INPUT_JOINTS, 2)).copy()


def _errors(pixels, keypoints):
    present = keypoints[..., 2] > 0
    return np.where(present[..., None], keypoints[..., :2] - pixels, np.nan), present


def test_body_size_is_bounding_box_side():
    pixels = _body(300.0, views=2, frames=3)
    valid = np.ones(pixels.shape[:3], dtype=bool)
    np.testing.assert_allclose(body_size(pixels, valid), 300.0)
    valid[1] = False
    assert np.all(body_size(pixels, valid)[1] == 1.0)


def test_jitter_std_scales_with_body_size():
    stds = []
    for size in (200.0, 800.0):
        pixels = _body(size, views=64, frames=100)
        keypoints = detector_keypoints(np.random.default_rng(1), pixels, np.ones(pixels.shape[:3], bool),
                                       _IMAGE.repeat(64, 0), 1.0, _CLEAN)
        error, present = _errors(pixels, keypoints)
        assert present.all()
        stds.append(np.nanstd(error, axis=(0, 1, 3)))
    small, large = stds
    np.testing.assert_allclose(large / small, 4.0, rtol=0.12)
    pelvis, wrist = INPUT_JOINT_NAMES.index("pelvis"), INPUT_JOINT_NAMES.index("left_wrist")
    np.testing.assert_allclose(small[pelvis], _CLEAN.jitter * 200.0, rtol=0.15)
    assert small[wrist] > 1.4 * small[pelvis]


def test_noise_has_a_constant_bias_and_a_correlated_part():
    pixels = _body(500.0, views=64, frames=200)
    keypoints = detector_keypoints(np.random.default_rng(2), pixels, np.ones(pixels.shape[:3], bool),
                                   _IMAGE.repeat(64, 0), 1.0, _CLEAN)
    error, _ = _errors(pixels, keypoints)
    bias = error.mean(axis=1, keepdims=True)
    assert 0.4 < np.mean(bias**2) / np.mean(error**2) < 0.6  # bias_share 0.5
    varying = error - bias
    lag1 = np.mean(varying[:, 1:] * varying[:, :-1]) / np.mean(varying**2)
    # White 0.2, AR(1) 0.3 with coefficient 0.7: expected lag-1 correlation 0.42.
    assert 0.35 < lag1 < 0.5


def test_confidence_falls_with_error():
    pixels = _body(400.0, views=8)
    keypoints = detector_keypoints(np.random.default_rng(3), pixels, np.ones(pixels.shape[:3], bool), _IMAGE.repeat(8, 0),
                                   2.0, replace(NoiseConfig(), swap_rate=0.0))
    error, present = _errors(pixels, keypoints)
    relative = np.linalg.norm(error, axis=-1)[present] / 400.0
    confidence = keypoints[..., 2][present]
    assert np.corrcoef(relative, confidence)[0, 1] < -0.4
    assert confidence[relative > 0.1].mean() < 0.5 * confidence[relative < 0.02].mean()


def test_drops_swaps_and_dropped_views():
    pixels = _body(400.0, views=6, frames=200)
    config = replace(NoiseConfig(), view_drop_prob=1.0, swap_rate=0.05, jitter=1e-4, outlier_rate=0.0)
    keypoints = detector_keypoints(np.random.default_rng(4), pixels, np.ones(pixels.shape[:3], bool), _IMAGE.repeat(6, 0),
                                   1.0, config)
    whole_view_missing = np.all(keypoints[..., 2] == 0, axis=-1)
    assert np.all(whole_view_missing.any(axis=1))  # every view loses the person for a while
    assert 0 < np.mean(keypoints[..., 2] == 0) < 0.5
    present = keypoints[..., 2] > 0
    mirrored = np.all(np.abs(keypoints[..., :2] - pixels[:, :, list(INPUT_MIRROR)]) < 1.0, axis=-1)
    swapped = np.all(mirrored | ~present, axis=-1) & present.any(-1)  # missing joints say nothing
    assert 0.05 < swapped.mean() < 0.8
    assert np.all(keypoints[keypoints[..., 2] == 0][:, :2] == 0)


def test_some_views_have_no_toes():
    pixels = _body(400.0, views=200, frames=4)
    keypoints = detector_keypoints(np.random.default_rng(6), pixels, np.ones(pixels.shape[:3], bool),
                                   _IMAGE.repeat(200, 0), 1.0, replace(_CLEAN, no_toes_prob=0.25))
    toes = [INPUT_JOINT_NAMES.index("left_big_toe"), INPUT_JOINT_NAMES.index("right_big_toe")]
    no_toes = np.all(keypoints[:, :, toes, 2] == 0, axis=(1, 2))
    assert 0.15 < no_toes.mean() < 0.35
    assert np.all(keypoints[no_toes][..., :17, 2] > 0)


def test_noise_free_is_exact_and_outside_is_missing():
    pixels = _body(400.0, views=2, frames=5)
    pixels[0, :, 3] = [-10.0, 50.0]  # left of the image
    visible = np.ones(pixels.shape[:3], bool)
    visible[1, 2, 5] = False  # behind the camera
    keypoints = detector_keypoints(np.random.default_rng(5), pixels, visible, _IMAGE.repeat(2, 0), 0.0)
    expected = np.ones(visible.shape)
    expected[0, :, 3] = 0.0
    expected[1, 2, 5] = 0.0
    np.testing.assert_array_equal(keypoints[..., 2], expected)
    seen = expected > 0
    np.testing.assert_array_equal(keypoints[..., :2][seen], pixels[seen])


def _side_view():
    """Camera-frame input joints of a person seen from their right side, 3 m away, and pixels."""
    points = np.broadcast_to([1.0, 0.0, 2.5], (1, 1, NUM_INPUT_JOINTS, 3)).copy()  # others: in front, aside
    place = {
        "pelvis": (0.0, 0.0, 3.0), "thorax": (0.0, -0.5, 3.0), "spine": (0.0, -0.25, 3.0),
        "neck_nose": (0.0, -0.7, 3.0), "head_top": (0.0, -0.85, 3.0),
        "left_shoulder": (0.02, -0.5, 3.18), "right_shoulder": (-0.02, -0.5, 2.82),
        "left_hip": (0.0, 0.0, 3.1), "right_hip": (0.0, 0.0, 2.9),
        "left_wrist": (0.0, -0.2, 3.25), "right_wrist": (0.0, -0.2, 2.75),
        "left_knee": (0.5, 0.3, 3.3), "right_knee": (0.1, 0.4, 2.9),
    }
    for name, xyz in place.items():
        points[0, 0, INPUT_JOINT_NAMES.index(name)] = xyz
    pixels = 1000.0 * points[..., :2] / points[..., 2:] + 500.0
    return points, pixels


def test_self_occlusion_of_a_side_view():
    points, pixels = _side_view()
    hidden = self_occluded(points, pixels, np.array([[1000.0]]))[0, 0]
    names = {n for n, h in zip(INPUT_JOINT_NAMES, hidden) if h}
    assert "left_wrist" in names  # behind the torso, inside its outline
    assert not names & {"right_wrist", "left_knee", "right_knee", "pelvis", "thorax", "head_top"}


def test_self_occlusion_does_not_tell_the_body_size():
    # The scene scaled about the camera projects to the same pixels: a person half or twice as
    # large, as far again, has the same joints hidden (a torso width in metres made it differ).
    points, pixels = _side_view()
    hidden = self_occluded(points, pixels, np.array([[1000.0]]))
    for scale in (0.5, 2.0):
        assert np.array_equal(self_occluded(scale * points, pixels, np.array([[1000.0]])), hidden)


def test_hidden_joints_are_worse():
    pixels = _body(400.0, views=8)
    hidden = np.zeros(pixels.shape[:3], dtype=bool)
    hidden[..., INPUT_JOINT_NAMES.index("left_wrist")] = True
    keypoints = detector_keypoints(np.random.default_rng(7), pixels, np.ones(pixels.shape[:3], bool),
                                   _IMAGE.repeat(8, 0), 1.0, NoiseConfig(), hidden)
    error, present = _errors(pixels, keypoints)
    wrist, other = INPUT_JOINT_NAMES.index("left_wrist"), INPUT_JOINT_NAMES.index("right_wrist")
    assert np.nanmedian(np.abs(error[:, :, wrist])) > 1.5 * np.nanmedian(np.abs(error[:, :, other]))
    assert keypoints[..., wrist, 2][present[..., wrist]].mean() < 0.8 * keypoints[..., other, 2][present[..., other]].mean()
    assert (~present[..., wrist]).mean() > (~present[..., other]).mean() + 0.1


def test_confidence_tracks_the_error_per_joint_and_per_view():
    """Without swaps (confident by design), confidence and error correlate strongly, per joint
    and per view; the noise model before issue 16 gave -0.41 and -0.18 on this very test."""
    pixels = _body(400.0, views=200, frames=40)
    keypoints = detector_keypoints(np.random.default_rng(7), pixels, np.ones(pixels.shape[:3], bool),
                                   _IMAGE.repeat(200, 0), 1.0, replace(NoiseConfig(), swap_rate=0.0))
    present = keypoints[..., 2] > 0
    error = np.linalg.norm(keypoints[..., :2] - pixels, axis=-1) / 400.0
    confidence, error = np.where(present, keypoints[..., 2], np.nan), np.where(present, error, np.nan)
    assert np.corrcoef(confidence[present], error[present])[0, 1] < -0.5
    per_view = np.corrcoef(np.nanmean(confidence, axis=(1, 2)), np.nanmean(error, axis=(1, 2)))[0, 1]
    assert per_view < -0.6


def test_hidden_joints_are_pulled_towards_their_other_side():
    pixels = _body(400.0, views=64, frames=10)
    hidden = np.zeros(pixels.shape[:3], dtype=bool)
    wrist = INPUT_JOINT_NAMES.index("left_wrist")
    hidden[:, :, wrist] = True
    config = replace(_CLEAN, jitter=1e-4, occluded_drop_rate=0.0)
    keypoints = detector_keypoints(np.random.default_rng(8), pixels, np.ones(pixels.shape[:3], bool),
                                   _IMAGE.repeat(64, 0), 1.0, config, hidden)
    other = pixels[:, :, INPUT_MIRROR[wrist]]
    towards = np.einsum("ktd,ktd->kt", keypoints[:, :, wrist, :2] - pixels[:, :, wrist], other - pixels[:, :, wrist])
    fraction = towards / np.sum((other - pixels[:, :, wrist]) ** 2, axis=-1)
    assert np.all(fraction > -0.01) and np.all(fraction < 0.61) and fraction.mean() > 0.2
    # Structured and low-confidence: well below the visible joints' confidence.
    assert keypoints[:, :, wrist, 2].mean() < 0.6 * np.delete(keypoints[..., 2], wrist, axis=2).mean()

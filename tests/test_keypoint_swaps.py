"""Left/right swap correction (flex2anim.keypoints.swaps) on synthetic tracks with known swaps."""

from __future__ import annotations

import numpy as np
import pytest

from flex2anim.keypoints.layouts import LAYOUTS, mirror_indices, mirror_name
from flex2anim.keypoints.swaps import best_states, fix_left_right_swaps

LAYOUT = "coco17"
NAMES = LAYOUTS[LAYOUT]
#: A standing figure facing the camera, pixels relative to the hips' midpoint: (lateral, height)
#: for the left side (the right side mirrors it), the face's points near the top.
_SIDE = {"eye": (12, -560), "ear": (30, -550), "shoulder": (80, -420), "elbow": (100, -270), "wrist": (110, -130),
         "hip": (50, 0), "knee": (55, 230), "ankle": (60, 450)}


def figure(frames: int = 120, turn: float = 0.0, seed: int = 0) -> np.ndarray:
    """``(T, 17, 3)`` coco17 pixels of a figure walking sideways and swaying, turned about the
    vertical by ``turn`` radians over the clip (its sides cross in the image at a quarter turn),
    with 1.5 px detector noise; confidence 0.9."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)
    centre = np.stack([500 + 2.0 * t + 20 * np.sin(t / 9), 900 + 8 * np.sin(t / 13)], axis=1)
    facing = np.cos(turn * t / max(frames - 1, 1))
    out = np.zeros((frames, len(NAMES), 3))
    for j, name in enumerate(NAMES):
        side, _, part = name.partition("_")
        lateral, height = _SIDE.get(part, (0, -540))
        sign = {"left": 1.0, "right": -1.0}.get(side, 0.0)
        swing = 15 * np.sin(t / 7) * (sign if part in ("wrist", "ankle") else 0.0)
        out[:, j, 0] = centre[:, 0] + sign * lateral * facing + swing
        out[:, j, 1] = centre[:, 1] + height
    out[..., :2] += rng.normal(0, 1.5, out[..., :2].shape)
    out[..., 2] = 0.9
    return out


def swap(keypoints: np.ndarray, frames: slice | np.ndarray) -> np.ndarray:
    out = keypoints.copy()
    out[frames] = keypoints[frames][:, mirror_indices(LAYOUT)]
    return out


def test_mirror_names_and_indices() -> None:
    assert mirror_name("left_shoulder") == "right_shoulder" and mirror_name("mouth_left") == "mouth_right"
    assert mirror_name("nose") == "nose" and mirror_name("left_hand_3") == "right_hand_3"
    for layout, names in LAYOUTS.items():
        mirror = mirror_indices(layout)
        assert np.array_equal(mirror[mirror], np.arange(len(names))), layout
        assert all(mirror_name(names[i]) == names[m] or m == i for i, m in enumerate(mirror)), layout
    mediapipe = LAYOUTS["mediapipe33"]
    assert mediapipe[mirror_indices("mediapipe33")[mediapipe.index("mouth_left")]] == "mouth_right"
    assert mirror_indices("wholebody133")[LAYOUTS["wholebody133"].index("face_3")] == LAYOUTS["wholebody133"].index("face_3")


def test_swapped_stretch_is_found_and_undone() -> None:
    clean = figure()
    fixed = fix_left_right_swaps(swap(clean, slice(40, 73)), LAYOUT)
    assert np.array_equal(np.nonzero(fixed.swapped)[0], np.arange(40, 73))
    np.testing.assert_array_equal(fixed.keypoints, clean)


def test_single_frame_flickers_are_undone() -> None:
    clean = figure()
    frames = np.array([5, 6, 50, 119])
    fixed = fix_left_right_swaps(swap(clean, frames), LAYOUT)
    assert np.array_equal(np.nonzero(fixed.swapped)[0], frames)


def test_clean_track_and_a_real_turn_are_left_alone() -> None:
    """A figure turning half round: its left and right cross in the image, continuously."""
    for clean in (figure(), figure(turn=np.pi)):
        fixed = fix_left_right_swaps(clean, LAYOUT)
        assert not fixed.swapped.any()
        np.testing.assert_array_equal(fixed.keypoints, clean)


def test_swaps_across_missing_frames_and_joints() -> None:
    """Frames without a person and joints missing on one side only: the swap is still found, missing
    frames stay untouched, and a missing joint moves with its side."""
    clean = figure()
    clean[55:60] = 0.0
    clean[30:90:3, NAMES.index("left_wrist")] = 0.0
    fixed = fix_left_right_swaps(swap(clean, slice(45, 80)), LAYOUT)
    expected = np.zeros(len(clean), dtype=bool)
    expected[45:80] = True
    expected[55:60] = False
    assert np.array_equal(fixed.swapped, expected)
    np.testing.assert_array_equal(fixed.keypoints, clean)


def test_most_frames_keep_the_detector_labels() -> None:
    """Continuity cannot tell a track from its mirror image: the labelling most frames have wins."""
    clean = figure()
    fixed = fix_left_right_swaps(swap(clean, slice(0, 70)), LAYOUT)
    assert np.array_equal(np.nonzero(fixed.swapped)[0], np.arange(70, 120))
    np.testing.assert_array_equal(fixed.keypoints, swap(clean, slice(None)))


@pytest.mark.parametrize("frames", [0, 1])
def test_too_short_or_empty(frames: int) -> None:
    clean = figure()[:frames]
    fixed = fix_left_right_swaps(clean, LAYOUT)
    assert fixed.keypoints.shape == clean.shape and not fixed.swapped.any()


def test_best_states_is_the_least_cost_sequence() -> None:
    """Against brute force over every state sequence of random costs."""
    rng = np.random.default_rng(3)
    costs = rng.uniform(0, 1, (7, 2, 2))
    best = min(range(2 ** 8), key=lambda code: sum(costs[f, (code >> f) & 1, (code >> (f + 1)) & 1] for f in range(7)))
    assert list(best_states(costs)) == [(best >> f) & 1 for f in range(8)]


def test_a_view_labelled_mirrored_throughout_is_found_and_undone(shared_data) -> None:
    """On the demo's real OpenPose keypoints, one camera's left and right exchanged for the whole clip
    (what a monocular detector does with a person seen from behind) is found from the other views
    and put back; the keypoints as they are have no mirrored view."""
    from dataclasses import replace

    from flex2anim.keypoints import load_keypoints
    from flex2anim.sync import mirrored_views, unmirror

    trial = shared_data("pose2sim_demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial")
    clip = load_keypoints([trial / "pose-associated"])
    assert mirrored_views(clip) == []
    mirror = mirror_indices(clip.layout)
    for k in (1, 3):
        views = tuple(replace(v, keypoints=v.keypoints[:, mirror]) if i == k else v for i, v in enumerate(clip.views))
        mirrored = replace(clip, views=views)
        assert mirrored_views(mirrored) == [k]
        fixed = unmirror(mirrored, [k])
        np.testing.assert_array_equal(fixed.views[k].keypoints, clip.views[k].keypoints)
        assert any(f"left and right exchanged in {clip.views[k].name}" in w for w in fixed.warnings)

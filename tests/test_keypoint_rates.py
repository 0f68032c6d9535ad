"""Views of different frame rates (a per-view ``"fps"`` in the project keypoint JSON): brought to
the highest rate when read, then synchronised at that one rate."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from flex2anim.cli import main
from flex2anim.keypoints import load_keypoints, read_project_json
from flex2anim.keypoints.layouts import LAYOUTS, face_indices
from flex2anim.sync import estimate_offsets, synchronise, tracks_of_clip

JOINTS = len(LAYOUTS["h36m17"])


def _moving(frames: int, fps: float) -> list:
    """h36m17 frames of a body moving right at 120 px/s and down at 30 px/s (linear in time), joint
    ``j`` at ``(100 + 10 j, 200 + 5 j)`` at time 0."""
    t = np.arange(frames) / fps
    return [[[100.0 + 10 * j + 120 * s, 200.0 + 5 * j + 30 * s, 0.9] for j in range(JOINTS)] for s in t]


def _file(path: Path, views: list[tuple[str, int, float | None]], fps: float = 60.0) -> Path:
    """A project keypoint file; each view ``(name, frames, own fps or None for the file's)``."""
    data = {"format": "flex2anim.keypoints", "version": 1, "fps": fps, "layout": "h36m17", "views": []}
    for name, frames, own in views:
        view = {"name": name, "width": 640, "height": 480}
        if own is not None:
            view["fps"] = own
        view["keypoints"] = _moving(frames, own or fps)
        data["views"].append(view)
    path.write_text(json.dumps(data))
    return path


def test_views_of_different_rates_are_brought_to_the_highest(tmp_path) -> None:
    path = _file(tmp_path / "clip.json", [("fast", 100, None), ("slow", 50, 30.0), ("slower", 25, 15.0)])
    clip = load_keypoints([path])
    assert clip.fps == 60.0 and clip.num_frames == 97  # the 15 fps view's 25 frames end at 96 / 60 s
    expected = np.array(_moving(97, 60.0))
    for view in clip.views:
        np.testing.assert_allclose(view.keypoints, expected, atol=1e-9)
    assert clip.warnings == ("views brought to 60 fps (linear in time): slow from 30 fps, slower from 15 fps",
                             "views cut to the 97 frames (1.62 s) they all cover: fast lost 3, slow lost 2")
    assert read_project_json(path).num_frames == 97


def test_own_rate_equal_to_the_files_changes_nothing(tmp_path) -> None:
    clip = load_keypoints([_file(tmp_path / "clip.json", [("a", 40, 60.0), ("b", 40, None)])])
    assert clip.fps == 60.0 and clip.num_frames == 40 and not clip.warnings


def test_fps_option_overrides_every_rate(tmp_path) -> None:
    """``--fps`` says every view runs at that rate: no resampling, so the frame counts must agree."""
    path = _file(tmp_path / "clip.json", [("a", 40, None), ("b", 40, 30.0)])
    clip = load_keypoints([path], fps=25.0)
    assert clip.fps == 25.0 and clip.num_frames == 40 and not clip.warnings


@pytest.mark.parametrize("value, words", [("fast", "view 'b' fps must be a number"), (-30, "view 'b' fps must be positive"),
                                          (0, "view 'b' fps must be positive")])
def test_bad_view_rate_is_one_line_exit_2(tmp_path, capsys, value, words) -> None:
    path = _file(tmp_path / "clip.json", [("a", 40, None), ("b", 20, 30.0)])
    data = json.loads(path.read_text())
    data["views"][1]["fps"] = value
    path.write_text(json.dumps(data))
    out = tmp_path / "out.json"
    with pytest.raises(SystemExit) as exit_:
        main(["convert", str(path), "-o", str(out)])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and words in err and "clip.json" in err and not out.exists()


def test_unequal_counts_at_one_rate_are_still_refused(tmp_path, capsys) -> None:
    path = _file(tmp_path / "clip.json", [("a", 40, 30.0), ("b", 39, 30.0)])
    with pytest.raises(SystemExit) as exit_:
        main(["inspect", str(path)])
    assert exit_.value.code == 2 and "view 'b' has 39 frames" in capsys.readouterr().err


def test_cut_demo_keypoints_with_a_30_fps_view_synchronise(shared_data, tmp_path) -> None:
    """The demo's OpenPose keypoints cut at 0/7/13/22 frames, cam03 stored at 30 fps with its own
    ``"fps"``: read (cam03 resampled to 60 fps), then ``--sync auto`` finds every offset within 1 frame."""
    trial = shared_data("pose2sim_demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial")
    associated = load_keypoints([trial / "pose-associated"])
    cuts, length = (0, 7, 13, 22), 78
    views = []
    for k, view in enumerate(associated.views):
        keypoints = view.keypoints[cuts[k]::2][: length // 2] if k == 2 else view.keypoints[cuts[k]:cuts[k] + length]
        entry = {"name": view.name, "width": view.width, "height": view.height,
                 "keypoints": [[[float(x), float(y), float(c)] for x, y, c in frame] for frame in keypoints]}
        if k == 2:
            entry["fps"] = 30.0
        views.append(entry)
    path = tmp_path / "cut.json"
    path.write_text(json.dumps({"format": "flex2anim.keypoints", "version": 1, "fps": 60.0, "layout": "body25b",
                                "views": views}))
    clip = load_keypoints([path])
    assert clip.fps == 60.0 and clip.num_frames == 77
    result = synchronise(tracks_of_clip(clip), clip.layout, "auto")
    found = np.array(result.offsets) * 60.0
    assert np.all(np.abs(found - np.array(cuts)) <= 1.0), found


def test_face_keypoints_do_not_steer_the_sync(shared_data) -> None:
    """The offsets come from the body alone: scrambling every view's face keypoints (nose, eyes, ears)
    leaves them exactly as they were."""
    assert [LAYOUTS["body25b"][i] for i in face_indices("body25b")] == ["nose", "left_eye", "right_eye", "left_ear", "right_ear"]
    assert "mouth_left" in [LAYOUTS["mediapipe33"][i] for i in face_indices("mediapipe33")] and face_indices("h36m17").size == 0
    trial = shared_data("pose2sim_demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial")
    clip = load_keypoints([trial / "pose-associated"])
    tracks = tracks_of_clip(clip)
    cut = [replace(t, keypoints=t.keypoints[c:c + 80]) for t, c in zip(tracks, (0, 5, 11, 17))]
    rng = np.random.default_rng(3)
    face = face_indices(clip.layout)
    scrambled = []
    for track in cut:
        keypoints = track.keypoints.copy()
        keypoints[:, face, :2] = rng.uniform(0, 1000, keypoints[:, face, :2].shape)
        scrambled.append(replace(track, keypoints=keypoints))
    offsets, _, _ = estimate_offsets(cut, clip.layout)
    again, _, _ = estimate_offsets(scrambled, clip.layout)
    np.testing.assert_array_equal(offsets, again)
    assert np.all(np.abs(offsets * 60.0 - [0, 5, 11, 17]) <= 1.0), offsets * 60.0

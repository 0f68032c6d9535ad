"""Keypoint readers on real files: the Pose2Sim demo (OpenPose BODY_25B) and format fixtures."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from flex2anim.keypoints import load_keypoints, read_project_json, write_project_json
from flex2anim.keypoints.layouts import LAYOUTS

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures" / "keypoints"


@pytest.fixture(scope="module")
def trial(shared_data) -> Path:
    """The Pose2Sim demo's balancing trial (skipped without the shared data)."""
    return shared_data("pose2sim_demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial")


def _openpose_people(path: Path) -> list[np.ndarray]:
    people = json.loads(path.read_text())["people"]
    return [np.array(p["pose_keypoints_2d"]).reshape(-1, 3) for p in people if p.get("pose_keypoints_2d")]


def test_pose2sim_trial_folder_loads_associated_cameras_with_calibration_size(trial):
    clip = load_keypoints([trial])
    assert clip.layout == "body25b"  # detected from where the neck lies, not assumed
    assert [v.name for v in clip.views] == ["cam01", "cam02", "cam03", "cam04"]
    assert all((v.width, v.height, v.size_estimated) == (1088, 1920, False) for v in clip.views)
    # the demo's Config.toml leaves frame_rate commented out: the rate comes from the trial's videos
    assert clip.num_frames == 100 and clip.fps == 60.0 and not clip.warnings
    assert f"fps 60 from the video {trial.resolve() / 'videos' / 'cam01.mp4'} (no frame_rate in Config.toml)" in clip.notes
    # frame 10 of cam02 equals the file's only person
    expected = _openpose_people(trial / "pose-associated" / "cam02_json" / "cam02.0010.json")[0]
    np.testing.assert_allclose(clip.views[1].keypoints[10], np.where(expected[:, 2:] > 0, expected, 0))


def test_pose2sim_frame_without_person_is_missing(trial):
    clip = load_keypoints([trial / "pose-associated" / "cam03_json"], fps=60)
    assert clip.fps == 60.0 and clip.views[0].name == "cam03"
    assert np.all(clip.views[0].keypoints[52] == 0)  # Pose2Sim wrote {"people": [{}]} there


def _agreement(raw_clip, associated_clip) -> list[float]:
    rates = []
    for raw, assoc in zip(raw_clip.views, associated_clip.views):
        seen = assoc.keypoints[..., 2] > 0
        same = np.all(np.isclose(raw.keypoints, assoc.keypoints), axis=-1)
        rates.append(float(same[seen].mean()))
    return rates


def test_person_selection_on_raw_detections_agrees_with_pose2sim_association(trial, tmp_path):
    associated = load_keypoints([trial / "pose-associated"], fps=60)
    raw = load_keypoints([trial / "pose"], fps=60)
    assert min(_agreement(raw, associated)) > 0.995
    # The same with the people of every frame in reverse order: the choice must not rely on order.
    for camera in ("cam01_json", "cam02_json"):
        (tmp_path / "pose" / camera).mkdir(parents=True)
        for path in sorted((trial / "pose" / camera).glob("*.json")):
            data = json.loads(path.read_text())
            data["people"] = data["people"][::-1]
            (tmp_path / "pose" / camera / path.name).write_text(json.dumps(data))
    reversed_clip = load_keypoints([tmp_path / "pose" / "cam01_json", tmp_path / "pose" / "cam02_json"], fps=60)
    assert min(_agreement(reversed_clip, associated)) > 0.995


def test_missing_frame_files_are_missing_frames(trial, tmp_path):
    camera = tmp_path / "cam01_json"
    camera.mkdir()
    for path in sorted((trial / "pose-associated" / "cam01_json").glob("*.json"))[:10]:
        if path.name != "cam01.0004.json":
            shutil.copy(path, camera / path.name)
    clip = load_keypoints([camera], width=1088, height=1920, fps=60)
    assert clip.num_frames == 10
    assert np.all(clip.views[0].keypoints[4] == 0) and np.all(clip.views[0].keypoints[5, :, 2] >= 0)
    assert np.any(clip.views[0].keypoints[5, :, 2] > 0)


def test_size_estimated_without_calibration(trial, tmp_path):
    shutil.copytree(trial / "pose-associated" / "cam02_json", tmp_path / "cam02_json")
    clip = load_keypoints([tmp_path / "cam02_json"])
    assert clip.fps == 30.0 and clip.warnings == (
        "fps unknown, assumed 30: the motion plays at the wrong speed unless the videos ran at 30 fps (pass --fps)",
    )
    view = clip.views[0]
    # the real size is 1088x1920 (portrait phone video); the guess is the closest common video size
    assert view.size_estimated and (view.width, view.height) == (1080, 1920)
    assert [n for n in clip.notes if "guessed" in n] == [
        "image size unknown, guessed from the keypoints: 1080x1920 for cam02 (if wrong, pass --width and --height)"
    ]


def test_coco_results_track_ignores_a_brief_more_confident_false_detection():
    clip = load_keypoints([FIXTURES / "coco_results.json"], width=640, height=480, fps=25)
    assert clip.layout == "coco17" and clip.num_frames == 3
    nose_x = clip.views[0].keypoints[:, 0, 0]
    np.testing.assert_allclose(nose_x, [322.0, 324.0, 326.0])  # image_id 1..3, real person, not the dx=-250 one


def test_alphapose_halpe26_clips_scores():
    clip = load_keypoints([FIXTURES / "alphapose_halpe26.json"], width=640, height=480)
    assert clip.layout == "halpe26" and clip.num_frames == 3
    conf = clip.views[0].keypoints[..., 2]
    assert conf.max() == 1.0 and np.allclose(conf[0], 0.8)


def test_mmpose_predictions_pick_the_tracked_person():
    clip = load_keypoints([FIXTURES / "mmpose_predictions.json"], width=640, height=480)
    assert clip.layout == "coco17" and clip.num_frames == 3
    np.testing.assert_allclose(clip.views[0].keypoints[:, 0, :2], [[320, 110], [322, 110], [324, 110]])


def test_mediapipe_json_and_csv_give_the_same_pixels():
    from_json = load_keypoints([FIXTURES / "mediapipe_pose.json"])
    assert from_json.fps == 25 and from_json.layout == "mediapipe33" and from_json.num_frames == 4
    assert np.all(from_json.views[0].keypoints[3] == 0)  # the empty frame
    from_csv = load_keypoints([FIXTURES / "mediapipe_pose.csv"], width=640, height=480)
    np.testing.assert_allclose(from_csv.views[0].keypoints, from_json.views[0].keypoints[:3], atol=1e-3)
    nose = from_json.views[0].keypoints[0, LAYOUTS["mediapipe33"].index("nose")]
    np.testing.assert_allclose(nose, [320.0, 110.0, 0.95], atol=0.01)  # 5-decimal normalised input


def test_mediapipe_wide_csv(tmp_path):
    names = LAYOUTS["mediapipe33"]
    header = ["frame"] + [f"{n}_{axis}" for n in names for axis in ("x", "y", "visibility")]
    row = ["7"] + [v for j in range(33) for v in (str(j / 40), "0.5", "0.9")]
    (tmp_path / "wide.csv").write_text(",".join(header) + "\n" + ",".join(row) + "\n")
    clip = load_keypoints([tmp_path / "wide.csv"], width=400, height=200)
    np.testing.assert_allclose(clip.views[0].keypoints[0, 2], [2 / 40 * 400, 100, 0.9])


def test_several_files_are_several_views_and_project_json_round_trips(tmp_path):
    clip = load_keypoints(
        [FIXTURES / "coco_results.json", FIXTURES / "mmpose_predictions.json"], width=640, height=480, fps=25,
        view_names=["left", "right"],
    )
    assert [v.name for v in clip.views] == ["left", "right"]
    # coco image ids are 1..3, mmpose frame ids 0..2: aligned on frame numbers, 4 frames
    assert clip.num_frames == 4 and np.all(clip.views[0].keypoints[0] == 0) and np.all(clip.views[1].keypoints[3] == 0)
    path = tmp_path / "clip.json"
    write_project_json(clip, path)
    back = read_project_json(path)
    assert (back.fps, back.layout, [v.name for v in back.views]) == (25.0, "coco17", ["left", "right"])
    for a, b in zip(clip.views, back.views):
        assert (a.width, a.height) == (b.width, b.height)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=0.005)
    data = json.loads(path.read_text())
    assert data["format"] == "flex2anim.keypoints" and data["version"] == 1
    assert data["views"][0]["keypoints"][0][0] is None  # missing joints are written as null


def test_shipped_example_loads():
    clip = load_keypoints([REPO / "examples" / "pose2sim_balancing.json"])
    assert (clip.layout, clip.fps, clip.num_views, clip.num_frames) == ("body25b", 60.0, 4, 100)
    assert all((v.width, v.height) == (1088, 1920) for v in clip.views)


def test_body25_and_body25b_told_apart_by_the_neck(trial, tmp_path):
    """The demo's BODY_25B detections rewritten in BODY_25 order must be read as body25."""
    b25b, b25 = LAYOUTS["body25b"], LAYOUTS["body25"]
    camera = tmp_path / "cam02_json"
    camera.mkdir()
    for path in sorted((trial / "pose-associated" / "cam02_json").glob("*.json"))[:20]:
        person = _openpose_people(path)[0]
        hips = person[[b25b.index("left_hip"), b25b.index("right_hip")]]
        mid_hip = [*(hips[:, :2].mean(axis=0)), hips[:, 2].min()]
        reordered = np.array([mid_hip if n == "mid_hip" else person[b25b.index(n)] for n in b25])
        (camera / path.name).write_text(json.dumps({"people": [{"pose_keypoints_2d": reordered.ravel().tolist()}]}))
    clip = load_keypoints([camera], fps=60)
    assert clip.layout == "body25"
    assert load_keypoints([trial / "pose-associated" / "cam02_json"], fps=60).layout == "body25b"

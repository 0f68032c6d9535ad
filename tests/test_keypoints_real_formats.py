"""Readers on files in each tool's documented output format (tests/fixtures/keypoints), checked
down to the model's input joints; and the real-world cases: sequences, photos, off-screen points,
empty views, normalised coordinates, unknown image sizes, MediaPipe CSV header variants."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from flex2anim.cli import main
from flex2anim.errors import InputError
from flex2anim.keypoints import load_keypoints, to_input_joints
from flex2anim.keypoints.layouts import LAYOUTS
from flex2anim.skeleton import INPUT_JOINT_NAMES

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures" / "keypoints"
J = {name: i for i, name in enumerate(INPUT_JOINT_NAMES)}


def _joint(clip, name: str, frame: int = 0, view: int = 0) -> np.ndarray:
    return to_input_joints(clip)[view, frame, J[name]]


def test_openpose_1_3_scores_above_one_are_clipped_and_body25_mapped():
    clip = load_keypoints([FIXTURES / "openpose_v1.3"], width=640, height=480)
    assert (clip.layout, clip.num_frames, clip.views[0].name) == ("body25", 3, "openpose_v1.3")
    nose = clip.views[0].keypoints[:, LAYOUTS["body25"].index("nose")]
    np.testing.assert_allclose(nose, [[320, 110, 1.0], [322, 110, 1.0], [324, 110, 1.0]])  # 1.03 in the files
    for t in range(3):
        np.testing.assert_allclose(_joint(clip, "pelvis", t), [320 + 2 * t, 250, 0.9])
        np.testing.assert_allclose(_joint(clip, "right_big_toe", t), [290 + 2 * t, 402, 0.9])
        np.testing.assert_allclose(_joint(clip, "left_ankle", t), [342 + 2 * t, 390, 0.9])
        np.testing.assert_allclose(_joint(clip, "thorax", t), [320 + 2 * t, 150, 0.9])


def test_openpose_1_7_with_part_candidates_keeps_the_tracked_person():
    clip = load_keypoints([FIXTURES / "openpose_v1.7"], width=640, height=480)
    assert clip.layout == "body25" and clip.num_frames == 3
    np.testing.assert_allclose(_joint(clip, "right_wrist", 1), [278, 246, 0.9])  # not the passer-by at x - 250


def test_one_openpose_frame_file_is_a_one_frame_clip():
    clip = load_keypoints([FIXTURES / "openpose_v1.3" / "walk_000000000001_keypoints.json"], width=640, height=480)
    assert clip.num_frames == 1 and clip.views[0].name == "walk_000000000001_keypoints"
    np.testing.assert_allclose(_joint(clip, "pelvis"), [322, 250, 0.9])
    old = load_keypoints([FIXTURES / "openpose_v1.0_frame_keypoints.json"], width=640, height=480)
    assert (old.layout, old.num_frames) == ("coco18", 1)  # OpenPose 1.0 wrote "pose_keypoints"
    np.testing.assert_allclose(_joint(old, "pelvis"), [320, 250, 0.9])
    np.testing.assert_allclose(_joint(old, "left_big_toe"), [0, 0, 0])  # coco18 has no toes


def test_several_sequences_in_one_folder_are_listed_and_one_can_be_chosen(tmp_path, capsys):
    for folder in ("openpose_v1.3", "openpose_v1.7"):
        for path in (FIXTURES / folder).iterdir():
            shutil.copy(path, tmp_path / path.name)
    with pytest.raises(InputError) as error:
        load_keypoints([tmp_path], width=640, height=480)
    message = str(error.value)
    assert "2 sequences" in message and "'clip_*_keypoints' (3 files)" in message
    assert "'walk_*_keypoints' (3 files)" in message and "--sequence" in message
    chosen = load_keypoints([tmp_path], width=640, height=480, sequence="walk")
    expected = load_keypoints([FIXTURES / "openpose_v1.3"], width=640, height=480)
    np.testing.assert_allclose(chosen.views[0].keypoints, expected.views[0].keypoints)
    with pytest.raises(SystemExit):
        main(["inspect", str(tmp_path), "--width", "640", "--height", "480", "--sequence", "nothing"])
    assert "matches no sequence" in capsys.readouterr().err
    main(["inspect", str(tmp_path), "--width", "640", "--height", "480", "--sequence", "clip_"])
    assert "frames: 3" in capsys.readouterr().out


def test_coco_annotation_file_visibility_flags_and_image_size():
    clip = load_keypoints([FIXTURES / "coco_annotations.json"])
    view = clip.views[0]
    assert (clip.layout, clip.num_frames, view.width, view.height, view.size_estimated) == ("coco17", 3, 640, 480, False)
    names = LAYOUTS["coco17"]
    np.testing.assert_allclose(view.keypoints[0, names.index("left_ear")], [334, 108, 0.5])  # flag 1
    np.testing.assert_allclose(view.keypoints[0, names.index("right_ear")], [0, 0, 0])  # flag 0
    np.testing.assert_allclose(view.keypoints[2, names.index("nose")], [324, 110, 1.0])  # flag 2
    # one ear: the head point is that ear (c * 0.75), reached 1.2 times from the thorax
    np.testing.assert_allclose(_joint(clip, "neck_nose"), [320 + 1.2 * 14, 150 - 1.2 * 42, 0.375])


def test_coco_results_with_visibility_flags_are_not_refused():
    clip = load_keypoints([FIXTURES / "coco_results_flags.json"], width=640, height=480)
    assert clip.num_frames == 3
    np.testing.assert_allclose(_joint(clip, "left_ankle", 2), [346, 390, 0.5])
    np.testing.assert_allclose(_joint(clip, "right_ankle", 2), [0, 0, 0])
    np.testing.assert_allclose(_joint(clip, "right_knee", 2), [304, 320, 1.0])


def test_alphapose_without_idx_and_box():
    clip = load_keypoints([FIXTURES / "alphapose_coco17_plain.json"], width=640, height=480)
    assert clip.layout == "coco17" and clip.num_frames == 3
    assert clip.views[0].keypoints[:, 0, 2].tolist() == [1.0, 1.0, 1.0]  # 1.6 clipped
    np.testing.assert_allclose(_joint(clip, "pelvis", 1), [322, 250, 0.8])


@pytest.mark.parametrize("name", ["mmpose_wholebody_inferencer.json", "mmpose_wholebody_demo.json"])
def test_coco_wholebody_133_points_give_the_feet(name):
    clip = load_keypoints([FIXTURES / name], width=640, height=480)
    assert clip.layout == "wholebody133" and clip.num_frames == 2
    for t in range(2):
        np.testing.assert_allclose(_joint(clip, "left_big_toe", t), [350 + 2 * t, 402, 0.9])
        np.testing.assert_allclose(_joint(clip, "right_big_toe", t), [290 + 2 * t, 402, 0.9])
        np.testing.assert_allclose(_joint(clip, "right_wrist", t), [276 + 2 * t, 246, 0.9])  # not the dx=200 person
    body = load_keypoints([FIXTURES / name], width=640, height=480, layout="coco17")
    assert body.layout == "coco17" and body.views[0].keypoints.shape == (2, 17, 3)
    np.testing.assert_allclose(body.views[0].keypoints, clip.views[0].keypoints[:, :17])
    np.testing.assert_allclose(_joint(body, "left_big_toe"), [0, 0, 0])


def test_mmpose_3d_lifter_output_is_refused(capsys):
    with pytest.raises(InputError, match=r"\[x, y, z\]: this is MMPose 3-D output \(dataset h36m\)"):
        load_keypoints([FIXTURES / "mmpose_3d_lifter.json"])
    with pytest.raises(SystemExit) as exit_info:
        main(["inspect", str(FIXTURES / "mmpose_3d_lifter.json")])
    assert exit_info.value.code == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_folder_of_photos_is_not_a_video(tmp_path):
    base = json.loads((FIXTURES / "alphapose_coco17_plain.json").read_text())[0]
    stamps = [f"2021-09-{day} {hour}{minute:02d}{second:02d}" for day in (27, 28, 29) for hour in (9, 16)
              for minute, second in ((11, 6), (15, 44))]
    photos = [dict(base, image_id=f"Annotation {stamp}.png") for stamp in stamps]
    (tmp_path / "alphapose-results.json").write_text(json.dumps(photos))
    with pytest.raises(InputError, match="look like separate photos, not the frames of one video"):
        load_keypoints([tmp_path / "alphapose-results.json"], width=640, height=480)
    sparse = [dict(base, image_id=f"IMG_{i * 37:04d}.JPG") for i in range(12)]
    (tmp_path / "sparse.json").write_text(json.dumps(sparse))
    with pytest.raises(InputError, match=r"12 image ids numbered 0 to 407 \(2.9 % of that range"):
        load_keypoints([tmp_path / "sparse.json"], width=640, height=480)


def _mediapipe(frames: list[list[dict]]) -> dict:
    return {"width": 640, "height": 480, "fps": 30, "frames": [{"frame": t, "landmarks": f} for t, f in enumerate(frames)]}


def _landmarks(dy: float = 0.0) -> list[dict]:
    return [{"x": 0.4 + 0.005 * j, "y": 0.2 + 0.02 * j + dy, "z": 0.0, "visibility": 0.9} for j in range(33)]


def test_off_screen_points_are_marked_missing_with_one_warning(tmp_path, capsys):
    frames = [_landmarks() for _ in range(4)]
    for t in (1, 2):
        for j in (29, 31):  # left heel and foot index below the frame, low visibility, as MediaPipe reports them
            frames[t][j].update(y=1.3, visibility=0.2)
    path = tmp_path / "mediapipe.json"
    path.write_text(json.dumps(_mediapipe(frames)))
    clip = load_keypoints([path])
    keypoints = clip.views[0].keypoints
    assert np.all(keypoints[1:3, [29, 31]] == 0) and np.all(keypoints[[0, 3], 29, 2] == 0.9)
    assert clip.warnings == ("4 keypoints outside the image marked missing (mediapipe 4)",)
    np.testing.assert_allclose(_joint(clip, "left_big_toe", 1), [0, 0, 0])
    main(["convert", str(path), "-o", str(tmp_path / "out.json")])
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if "warning" in line] == [
        "flex2anim: warning: 4 keypoints outside the image marked missing (mediapipe 4)"
    ]
    mostly = [_landmarks(dy=1.0) for _ in range(3)]  # a wrong image size: every point far below
    path.write_text(json.dumps(_mediapipe(mostly)))
    with pytest.raises(InputError, match="image size .* or the units .* are wrong"):
        load_keypoints([path])


def _project(views: dict[str, list], width=640, height=480) -> dict:
    return {"format": "flex2anim.keypoints", "version": 1, "fps": 30.0, "layout": "coco17",
            "views": [{"name": n, "width": width, "height": height, "keypoints": k} for n, k in views.items()]}


def _coco_frames(scale: float = 1.0, conf: float = 0.9, frames: int = 3) -> list:
    base = json.loads((FIXTURES / "alphapose_coco17_plain.json").read_text())[0]["keypoints"]
    points = np.array(base).reshape(17, 3)
    return [[[x * scale, y * scale, conf] for x, y, _ in points] for _ in range(frames)]


def test_a_view_without_any_keypoint_is_dropped_with_a_warning(tmp_path):
    path = tmp_path / "clip.json"
    path.write_text(json.dumps(_project({"a": _coco_frames(), "dark": _coco_frames(conf=0), "b": _coco_frames()})))
    clip = load_keypoints([path])
    assert [v.name for v in clip.views] == ["a", "b"]
    assert clip.warnings == ("dropped 1 view(s) without any detected keypoint (all confidences 0): dark",)
    path.write_text(json.dumps(_project({"dark": _coco_frames(conf=0)})))
    with pytest.raises(InputError, match="every keypoint of every frame is missing"):
        load_keypoints([path])


def test_normalised_coordinates_are_scaled_or_refused(tmp_path):
    results = json.loads((FIXTURES / "alphapose_coco17_plain.json").read_text())
    for item in results:
        item["keypoints"] = [v / 640 if i % 3 == 0 else v / 480 if i % 3 == 1 else v for i, v in enumerate(item["keypoints"])]
    path = tmp_path / "normalised.json"
    path.write_text(json.dumps(results))
    with pytest.raises(InputError, match=r"lie within \[0, 1\] \(normalised coordinates\): pass --width and --height"):
        load_keypoints([path])
    clip = load_keypoints([path], width=640, height=480)
    pixels = load_keypoints([FIXTURES / "alphapose_coco17_plain.json"], width=640, height=480)
    np.testing.assert_allclose(clip.views[0].keypoints, pixels.views[0].keypoints, atol=1e-9)
    assert any("normalised [0, 1] coordinates scaled to the 640x480 image" in n for n in clip.notes)


def test_image_size_guess_prefers_common_video_sizes():
    from flex2anim.keypoints.assemble import estimate_image_size

    example = load_keypoints([REPO / "examples" / "pose2sim_balancing.json"])  # really 1088x1920 (portrait)
    assert {estimate_image_size(view.keypoints) for view in example.views} == {(1080, 1920)}
    landscape = np.array(_coco_frames(scale=2.0))  # a person centred in a 1920x1080 frame
    landscape[..., 0] += 960 - landscape[..., 0].mean()
    assert estimate_image_size(landscape) == (1920, 1080)


def test_unknown_image_size_is_one_note_and_is_kept_in_the_converted_file(tmp_path, capsys):
    out = tmp_path / "clip.json"
    main(["convert", str(FIXTURES / "openpose_v1.3"), str(FIXTURES / "openpose_v1.7"), "-o", str(out), "--fps", "30"])
    err = capsys.readouterr().err.splitlines()
    assert err == ["flex2anim: note: image size unknown, guessed from the keypoints: 640x480 for openpose_v1.3, "
                   "openpose_v1.7 (if wrong, pass --width and --height)"]
    views = json.loads(out.read_text())["views"]
    assert [(v["width"], v["height"], v.get("size_estimated")) for v in views] == [(640, 480, True)] * 2


MEDIAPIPE_X = [0.4 + 0.005 * j for j in range(33)]
MEDIAPIPE_Y = [0.2 + 0.02 * j for j in range(33)]


@pytest.mark.parametrize("variant", ["Frame,LandmarkID,X,Y", "frame,L0_x,L0_y,L0_z,L0_visibility",
                                     "landmark_0_x,...,frame_index,COM_x", "names,FRAME_ID"])
def test_mediapipe_csv_header_variants(tmp_path, variant):
    rows: list[list] = []
    if variant == "Frame,LandmarkID,X,Y":
        header = ["Frame", "LandmarkID", "X", "Y"]
        rows = [[t + 5, j, MEDIAPIPE_X[j], MEDIAPIPE_Y[j]] for t in range(2) for j in range(33)]
    else:
        if variant.startswith("frame,L0"):
            keys = [f"L{j}" for j in range(33)]
            header = ["frame"] + [f"{k}_{a}" for k in keys for a in ("x", "y", "z", "visibility")]
            cells = lambda j: [MEDIAPIPE_X[j], MEDIAPIPE_Y[j], -0.1, 0.9]  # noqa: E731
        elif variant.startswith("landmark_0"):
            keys = [f"landmark_{j}" for j in range(33)]
            header = [f"{k}_{a}" for k in keys for a in ("x", "y", "z", "visibility")]
            cells = lambda j: [MEDIAPIPE_X[j], MEDIAPIPE_Y[j], -0.1, 0.9]  # noqa: E731
        else:
            header = ["FRAME_ID"] + [f"{n.upper()}_{a}" for n in LAYOUTS["mediapipe33"] for a in ("X", "Y", "Visibility")]
            cells = lambda j: [MEDIAPIPE_X[j], MEDIAPIPE_Y[j], 0.9]  # noqa: E731
        for t in range(2):
            row = [c for j in range(33) for c in cells(j)]
            if variant.startswith("landmark_0"):
                row += [t + 5, 0.5]
            else:
                row = [t + 5] + row
            rows.append(row)
        if variant.startswith("landmark_0"):
            header += ["frame_index", "COM_x"]
    path = tmp_path / "pose.csv"
    path.write_text("\n".join(",".join(map(str, r)) for r in [header, *rows]) + "\n")
    clip = load_keypoints([path], width=1000, height=500)
    assert clip.num_frames == 2 and clip.layout == "mediapipe33"
    conf = 1.0 if variant.startswith("Frame,") else 0.9
    names = LAYOUTS["mediapipe33"]
    np.testing.assert_allclose(clip.views[0].keypoints[1, names.index("left_wrist")],
                               [1000 * MEDIAPIPE_X[15], 500 * MEDIAPIPE_Y[15], conf])
    np.testing.assert_allclose(_joint(clip, "right_big_toe", 0), [1000 * MEDIAPIPE_X[32], 500 * MEDIAPIPE_Y[32], conf])


@pytest.mark.parametrize("header, words", [
    ("LandmarkID,X,Y", "no frame column"),
    ("Frame,X,Y", "x, y columns but no landmark column"),
    ("frame,a,b", "no landmark columns"),
])
def test_mediapipe_csv_without_frame_or_landmark_index(tmp_path, header, words):
    path = tmp_path / "pose.csv"
    path.write_text(header + "\n" + "\n".join(",".join(["1", "0.5", "0.5"]) for _ in range(3)) + "\n")
    with pytest.raises(InputError, match=words):
        load_keypoints([path], width=640, height=480)


def test_huge_numbers_in_messages_are_compact(tmp_path):
    data = _project({"a": _coco_frames()})
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(data).replace('"fps": 30.0', '"fps": -' + "9" * 300))
    with pytest.raises(InputError) as error:
        load_keypoints([path])
    assert str(error.value).endswith("fps must be positive and finite, got -1.000e+300") and len(str(error.value)) < 200

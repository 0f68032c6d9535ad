"""Videos in (issue 13): decoding, MediaPipe detection on the real demo videos, the main subject
against Pose2Sim's associated person, synchronisation of cut real keypoints, bad inputs.

Needs the ``video`` extra; without it these tests skip, except under ``CI=true`` where they fail.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from flex2anim.cli import main
from flex2anim.errors import InputError
from flex2anim.evaluation.pose2sim import demo_folder
from flex2anim.keypoints import load_keypoints
from flex2anim.keypoints.openpose import _read_people
from flex2anim.sync import Track, synchronise
from flex2anim.video.subject import torso

TRIAL = demo_folder() / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"
VIDEOS = TRIAL / "videos"
CAMERAS = ("cam01", "cam02", "cam03", "cam04")

if os.environ.get("CI") != "true":
    pytest.importorskip("mediapipe")
    pytest.importorskip("cv2")
    if not VIDEOS.is_dir():
        pytest.skip("the Pose2Sim demo videos are not in the shared folder", allow_module_level=True)


@pytest.fixture(scope="session")
def detections() -> dict[str, np.ndarray]:
    """MediaPipe keypoints of the four demo videos (all 100 frames each), detected once."""
    from flex2anim.video.tracks import detect_videos

    tracks, _ = detect_videos([VIDEOS / f"{c}.mp4" for c in CAMERAS], progress=False)
    return {t.name: t.keypoints for t in tracks}


@pytest.fixture(scope="session")
def associated():
    return load_keypoints([TRIAL / "pose-associated"])


def _run(args: list[str], capsys) -> tuple[int, str, str]:
    try:
        main(args)
        code = 0
    except SystemExit as exit_:
        code = int(exit_.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_probe_demo_video() -> None:
    from flex2anim.video.decode import probe_video, read_frames

    info = probe_video(VIDEOS / "cam03.mp4")
    assert (info.width, info.height, info.fps, info.frame_count, info.rotation) == (1088, 1920, 60.0, 100, 0)
    frame = next(read_frames(info))
    assert frame.shape == (1920, 1088, 3) and frame.dtype == np.uint8


def test_read_ahead_keeps_order_raises_where_decoding_failed_and_stops_when_closed() -> None:
    import threading

    from flex2anim.video.decode import read_ahead

    assert [int(f[0]) for f in read_ahead(iter([np.full(2, i) for i in range(10)]), depth=2)] == list(range(10))

    def failing():
        yield np.zeros(1)
        raise InputError("frame 1 is 3x3, expected 2x2", "clip.mp4")

    frames = read_ahead(failing())
    assert next(frames).shape == (1,)
    with pytest.raises(InputError, match="frame 1"):
        next(frames)

    closed = threading.Event()

    def endless():
        try:
            while True:
                yield np.zeros(1)
        finally:
            closed.set()

    frames = read_ahead(endless(), depth=1)
    next(frames)
    frames.close()
    assert closed.is_set() and not any(t.name == "flex2anim-decode" for t in threading.enumerate())


def _scale_to_openpose(keypoints: np.ndarray, width: int) -> np.ndarray:
    """cam01/cam02 (1080 wide) are the 1088-wide frames scaled by 1080/1088 with 7-pixel black bars
    above and below (see docs/benchmarks.md): back to OpenPose's pixels."""
    if width == 1088:
        return keypoints
    out = keypoints.copy()
    out[..., 0] *= 1088 / width
    out[..., 1] = (out[..., 1] - 7) * 1088 / width
    return out


def test_subject_is_the_associated_person_in_every_frame(detections, associated) -> None:
    """The tracked person is the one Pose2Sim associated, and never a bystander OpenPose saw."""
    for k, name in enumerate(CAMERAS):
        view = associated.views[k]
        ours = _scale_to_openpose(detections[name], 1088 if name in ("cam03", "cam04") else 1080)
        for t in range(len(ours)):
            mine, theirs = torso(ours[t], "mediapipe33"), torso(view.keypoints[t], "body25b")
            assert mine is not None, f"{name} frame {t}: no subject"
            if theirs is None:
                continue
            gap = np.linalg.norm(mine[0] - theirs[0])
            assert gap < 0.5 * theirs[1], f"{name} frame {t}: {gap:.0f} px from the associated person"
            for person in _read_people(TRIAL / "pose" / f"{name}_json" / f"{name}.{t:04d}.json"):
                other = torso(person, "body25b")
                if other is not None and np.linalg.norm(other[0] - theirs[0]) > theirs[1]:
                    assert gap < np.linalg.norm(mine[0] - other[0]), f"{name} frame {t}: nearer a bystander"


def _left_right_disagreements(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    """Frames in which MediaPipe ``(T, 33, 3)`` and OpenPose BODY_25B ``(T, 25, 3)`` keypoints (the
    same pixels) disagree on left and right: the median distance over the joints both have more
    than halves with MediaPipe's sides exchanged."""
    from flex2anim.keypoints.layouts import LAYOUTS, mirror_indices

    common = [n for n in LAYOUTS["body25b"] if n in LAYOUTS["mediapipe33"]]
    mine = [LAYOUTS["mediapipe33"].index(n) for n in common]
    other = theirs[:, [LAYOUTS["body25b"].index(n) for n in common]]
    both = (ours[:, mine, 2] > 0) & (other[..., 2] > 0)
    flips = []
    for t in range(len(ours)):
        kept = np.linalg.norm(ours[t, mine, :2] - other[t, :, :2], axis=-1)[both[t]]
        swapped = np.linalg.norm(ours[t, mirror_indices("mediapipe33")[mine], :2] - other[t, :, :2], axis=-1)[both[t]]
        flips.append(bool(both[t].any()) and np.median(swapped) < 0.5 * np.median(kept))
    return np.nonzero(flips)[0]


def test_left_right_swaps_are_undone_on_the_demo(detections, associated) -> None:
    """MediaPipe swaps left and right on cam02 (frames 41-73 without the correction); the
    detections as ``detect`` gives them agree with OpenPose's sides in every frame of every camera."""
    from flex2anim.keypoints.swaps import fix_left_right_swaps

    for k, name in enumerate(CAMERAS):
        ours = _scale_to_openpose(detections[name], 1088 if name in ("cam03", "cam04") else 1080)
        flips = _left_right_disagreements(ours, associated.views[k].keypoints)
        assert len(flips) == 0, f"{name}: left and right disagree with OpenPose in frames {list(flips)}"
        assert not fix_left_right_swaps(detections[name], "mediapipe33").swapped.any(), name


def _cut_tracks(views: list[tuple[str, np.ndarray, int, int]], cuts: tuple[int, ...], length: int) -> list[Track]:
    """The views cut at ``cuts`` frames to ``length`` frames of 60 fps, view 2 resampled to 30 fps."""
    tracks = []
    for k, (name, kp, width, height) in enumerate(views):
        if k == 2:
            tracks.append(Track(name, kp[cuts[k]::2][: length // 2], 30.0, width, height))
        else:
            tracks.append(Track(name, kp[cuts[k]:cuts[k] + length], 60.0, width, height))
    return tracks


def test_sync_recovers_cut_offsets_on_real_keypoints(associated) -> None:
    """OpenPose keypoints of the demo cut at 0/7/13/22 frames, cam03 also resampled 60 -> 30 fps."""
    cuts, length = (0, 7, 13, 22), 78
    views = [(v.name, v.keypoints, v.width, v.height) for v in associated.views]
    result = synchronise(_cut_tracks(views, cuts, length), associated.layout, "auto")
    found = np.array(result.offsets) * 60.0
    assert np.all(np.abs(found - np.array(cuts)) <= 1.0), found
    assert result.fps == 60.0 and result.clip.num_views == 4
    assert result.clip.num_frames < length


@pytest.mark.parametrize("mirrored", [1, 2])
def test_sync_with_a_view_labelled_mirrored_throughout(associated, mirrored) -> None:
    """The same cuts with one view's left and right exchanged for the whole clip (a detector's guess
    for a person seen from behind; as labelled no lag fits, and the offsets were 8-49 frames off):
    every offset still comes back within a frame."""
    from flex2anim.keypoints.layouts import mirror_indices

    cuts, length = (0, 7, 13, 22), 78
    mirror = mirror_indices(associated.layout)
    views = [(v.name, v.keypoints[:, mirror] if k == mirrored else v.keypoints, v.width, v.height)
             for k, v in enumerate(associated.views)]
    result = synchronise(_cut_tracks(views, cuts, length), associated.layout, "auto")
    assert np.all(np.abs(np.array(result.offsets) * 60.0 - np.array(cuts)) <= 1.0), result.offsets


@pytest.fixture(scope="session")
def mediapipe_delays(detections, associated) -> np.ndarray:
    """``(4,)`` how many frames MediaPipe's detections trail OpenPose's in each camera, less cam01's."""
    from flex2anim.evaluation.timing import detector_delay
    from flex2anim.keypoints.mapping import keypoints_to_input_joints

    widths = {"cam01": 1080, "cam02": 1080, "cam03": 1088, "cam04": 1088}
    delays = np.array([detector_delay(keypoints_to_input_joints(_scale_to_openpose(detections[c], widths[c]), "mediapipe33"),
                                      keypoints_to_input_joints(v.keypoints, associated.layout), 60.0)[0]
                       for c, v in zip(CAMERAS, associated.views)])
    return delays - delays[0]


@pytest.mark.parametrize("cuts", [(0, 7, 13, 22), (0, 21, 15, 12), (0, 2, 7, 12)])
def test_sync_on_mediapipe_detections(detections, mediapipe_delays, cuts) -> None:
    """MediaPipe's detections (swaps undone) of the four demo videos cut at known offsets, cam03
    resampled 60 -> 30 fps: every offset comes back within a frame of the cut less the camera's
    detector delay (relative to cam01's: a view whose detections trail more looks as if it had
    started earlier; docs/video.md#synchronisation), give or take the delay's own measurement error
    (a quarter of a frame: cam02's came out -0.1 and +0.1 frame in two runs of CI), and within 1.5
    frames of the cut itself."""
    views = [(name, detections[name], 1080 if name in ("cam01", "cam02") else 1088, 1920) for name in CAMERAS]
    result = synchronise(_cut_tracks(views, cuts, 100 - max(cuts)), "mediapipe33", "auto")
    found = np.array(result.offsets) * 60.0
    assert np.all(np.abs(found - (np.array(cuts) - mediapipe_delays)) <= 1.25), (found, mediapipe_delays)
    assert np.all(np.abs(found - np.array(cuts)) <= 1.5), found


def test_sync_given_offsets_and_frames_suffix(associated) -> None:
    tracks = [Track(v.name, v.keypoints, 60.0, v.width, v.height) for v in associated.views]
    result = synchronise(tracks, associated.layout, "0,10f,0.5,0")
    assert result.offsets == pytest.approx((0.0, 10 / 60, 0.5, 0.0))
    assert result.clip.num_frames == 100 - 30


def test_wildly_different_lengths_are_refused(associated) -> None:
    view = associated.views[0]
    long = Track("long", np.concatenate([view.keypoints] * 5), 60.0, view.width, view.height)
    short = Track("short", view.keypoints, 60.0, view.width, view.height)
    with pytest.raises(InputError, match="wildly different lengths"):
        synchronise([short, long], associated.layout, "none")


def test_detect_command_writes_project_json(tmp_path, capsys) -> None:
    """Two short videos cut from the demo (first 12 frames) -> project JSON named after the files."""
    clips = [_cut_video(VIDEOS / f"{name}.mp4", tmp_path / f"{name}.mp4", 12) for name in ("cam01", "cam03")]
    out = tmp_path / "clip.json"
    code, stdout, err = _run(["detect", *map(str, clips), "-o", str(out)], capsys)
    assert code == 0, err
    clip = load_keypoints([out])
    assert [v.name for v in clip.views] == ["cam01", "cam03"]
    assert clip.layout == "mediapipe33" and clip.num_frames == 12
    assert (clip.views[0].width, clip.views[1].width) == (1080, 1088)


def test_detection_keeps_mediapipe_start_up_notes_off_the_terminal(tmp_path, capfd) -> None:
    clip = _cut_video(VIDEOS / "cam03.mp4", tmp_path / "cam03.mp4", 4)
    code, _, err = _run(["detect", str(clip), "-o", str(tmp_path / "clip.json")], capfd)
    assert code == 0, err
    assert "inference_feedback_manager" not in err and "absl::InitializeLog" not in err and "XNNPACK" not in err


def _cut_video(source, target, frames: int, blank: bool = False):
    import cv2

    from flex2anim.video.decode import probe_video, read_frames

    info = probe_video(source)
    writer = cv2.VideoWriter(str(target), cv2.VideoWriter_fourcc(*"mp4v"), info.fps, (info.width, info.height))
    for frame in read_frames(info, frames):
        writer.write(np.full_like(frame, 90) if blank else cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return target


def test_not_a_video_is_one_line_exit_2(tmp_path, capsys) -> None:
    fake = tmp_path / "notes.mp4"
    fake.write_text("not a video")
    out = tmp_path / "clip.bvh"
    code, stdout, err = _run(["run", str(fake), "-o", str(out)], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("flex2anim: error: ")
    assert "notes.mp4" in err and not out.exists()


def test_video_without_a_person_is_refused(tmp_path, capsys) -> None:
    empty = _cut_video(VIDEOS / "cam01.mp4", tmp_path / "empty.mp4", 8, blank=True)
    out = tmp_path / "clip.json"
    code, _, err = _run(["detect", str(empty), "-o", str(out)], capsys)
    assert code == 2 and "no person detected" in err and err.count("\n") == 1
    assert not out.exists()


def test_missing_extra_names_the_pip_install(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "cv2", None)
    out = tmp_path / "clip.json"
    code, _, err = _run(["detect", str(VIDEOS / "cam01.mp4"), "-o", str(out)], capsys)
    assert code == 2 and "pip install 'flex2anim[video]'" in err and err.count("\n") == 1
    assert not out.exists()


def test_container_rotation_is_honoured(tmp_path) -> None:
    """A phone-style 90 degree display matrix in the MP4 track header: frames come out upright,
    as OpenCV's own auto-rotation shows them, and the size is the upright one."""
    import struct

    import cv2

    from flex2anim.video.decode import probe_video, read_frames

    path = tmp_path / "phone.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    for _ in range(4):
        frame = np.zeros((48, 64, 3), np.uint8)
        frame[:12, :16] = (0, 0, 255)  # red block in the stored top-left corner (BGR)
        writer.write(frame)
    writer.release()
    data = bytearray(path.read_bytes())
    matrix = data.find(b"tkhd") + 4 + 40  # version/flags, times, track id, duration, layer... then the matrix
    assert struct.unpack(">9i", bytes(data[matrix:matrix + 36]))[:5] == (0x10000, 0, 0, 0, 0x10000)
    data[matrix:matrix + 36] = struct.pack(">9i", 0, 0x10000, 0, -0x10000, 0, 0, 48 << 16, 0, 0x40000000)
    path.write_bytes(bytes(data))

    info = probe_video(path)
    assert (info.width, info.height, info.rotation, info.frame_count, info.fps) == (48, 64, 90, 4, 30.0)
    upright = next(read_frames(info))
    assert upright.shape == (64, 48, 3)
    assert upright[:16, -12:, 0].mean() > 200 and upright[:16, :12, 0].mean() < 50  # turned clockwise: top-right
    capture = cv2.VideoCapture(str(path))
    capture.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    ok, auto = capture.read()
    capture.release()
    assert ok and np.array_equal(cv2.cvtColor(auto, cv2.COLOR_BGR2RGB), upright)


def test_run_on_videos_with_given_offsets(tmp_path, capsys) -> None:
    """Videos -> BVH + NPZ (offsets kept) + previews on the frames + the keypoints, one command."""
    clips = [_cut_video(VIDEOS / f"{name}.mp4", tmp_path / f"{name}.mp4", 16) for name in ("cam02", "cam04")]
    outs = [tmp_path / f"clip.{ext}" for ext in ("bvh", "npz", "gif")]
    keypoints = tmp_path / "keypoints.json"
    args = ["run", *map(str, clips), *[a for o in outs for a in ("-o", str(o))], "--preview", str(tmp_path / "clip.png"),
            "--keypoints-out", str(keypoints), "--sync", "0,2f"]
    code, stdout, err = _run(args, capsys)
    assert code == 0, err
    assert "cam04: +0.033 s" in err
    with np.load(outs[1]) as archive:
        assert archive["sync_offsets"] == pytest.approx([0.0, 2 / 60])
        assert archive["rotations"].shape[0] == 14
    clip = load_keypoints([keypoints])
    assert clip.num_frames == 14 and [v.name for v in clip.views] == ["cam02", "cam04"]
    from PIL import Image

    with Image.open(outs[2]) as gif:
        assert gif.n_frames == 14 and gif.size[1] == 360
    assert (tmp_path / "clip.png").stat().st_size > 0

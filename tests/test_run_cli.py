"""`flex2anim run`: outputs by extension, per-camera files, many clips, bad inputs -> exit 2 and no files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pygltflib
import pytest

import flex2anim.inference
import flex2anim.model.checkpoint
from _standin_flex import StandInFlex
from flex2anim.cli import main
from flex2anim.skeleton import H36M_INDICES, TYPICAL_BODY_HEIGHT, Skeleton
from flex2anim.kinematics import rest_positions

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "pose2sim_balancing.json"
WIDTH, HEIGHT = 1080, 1920
VIEWS = ("front", "side left")


def _clip_json(frames: int = 40, views: tuple[str, ...] = VIEWS) -> dict:
    """A project keypoint JSON of a T-pose walking in front of ``views`` cameras (h36m17 layout)."""
    points = rest_positions(Skeleton.from_bone_lengths())[list(H36M_INDICES)]
    points = points - points[0]
    data_views = []
    for k, name in enumerate(views):
        frames_data = []
        for t in range(frames):
            cam = points * [1.0, -1.0, -1.0] + [0.5 * t / frames - 0.25 + 0.1 * k, 0.3, 4.0 + 0.5 * k]
            pix = 1500.0 * cam[:, :2] / cam[:, 2:] + [WIDTH / 2, HEIGHT / 2]
            frames_data.append([[round(x, 2), round(y, 2), 0.9] for x, y in pix])
        data_views.append({"name": name, "width": WIDTH, "height": HEIGHT, "keypoints": frames_data})
    return {"format": "flex2anim.keypoints", "version": 1, "fps": 30.0, "layout": "h36m17", "views": data_views}


def _write(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data))
    return path


@pytest.fixture()
def standin(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(flex2anim.model.checkpoint, "load_flex_model", lambda path, device: StandInFlex())


def _run(args: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str, str]:
    try:
        main(["run", *args])
        code = 0
    except SystemExit as exit_:
        code = int(exit_.code or 0)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def test_several_outputs_at_once(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "walk.json", _clip_json())
    out = tmp_path / "out"
    args = [str(clip)] + [arg for ext in ("bvh", "glb", "gltf", "npz", "json") for arg in ("-o", str(out / f"walk.{ext}"))]
    code, stdout, stderr = _run(args, capsys)
    assert code == 0, stderr
    assert _files(out) == {"walk.bvh", "walk.glb", "walk.gltf", "walk.bin", "walk.npz", "walk.json"}
    assert len(stdout.splitlines()) == 6
    from exporters.npz import read_motion_file

    motion = read_motion_file(out / "walk.npz")
    assert motion is not None


def test_the_body_height_is_reported_given_or_estimated(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "walk.json", _clip_json(20))
    for extra, expected in (([], "m tall, the middle of the heights the network was trained on"),
                            (["--no-refine"], "the network's estimate"), (["--body-height", "1.7"], "body 1.70 m tall, as given")):
        code, _, stderr = _run([str(clip), "-o", str(tmp_path / "walk.bvh"), *extra], capsys)
        assert code == 0, stderr
        lines = [line for line in stderr.splitlines() if ": body " in line and expected in line]
        assert len(lines) == 1, stderr
        if not extra:  # 1.725 m, printed 1.72 or 1.73 as the last bit falls
            assert abs(float(lines[0].split(": body ")[1].split(" m tall")[0]) - TYPICAL_BODY_HEIGHT) <= 0.0051, lines


def test_per_camera_outputs(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "walk.json", _clip_json())
    code, _, stderr = _run([str(clip), "-o", str(tmp_path / "walk.bvh"), "-o", str(tmp_path / "walk.glb"), "--per-camera",
                           "--focal", "0.8,1.1"], capsys)
    assert code == 0, stderr
    assert {"walk.bvh", "walk.front.bvh", "walk.side_left.bvh", "walk.glb"} <= _files(tmp_path)
    world = (tmp_path / "walk.bvh").read_text()
    front = (tmp_path / "walk.front.bvh").read_text()
    assert world.split("MOTION")[0] == front.split("MOTION")[0]  # same skeleton, other root track
    assert world != front
    gltf = pygltflib.GLTF2().load(str(tmp_path / "walk.glb"))
    assert len(gltf.animations) == 1 + len(VIEWS)
    assert sum(node.camera is not None for node in gltf.nodes) == len(VIEWS)


def test_many_clips_into_a_folder(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    a = _write(tmp_path / "a.json", _clip_json(30))
    b = _write(tmp_path / "b.json", _clip_json(50, ("cam0", "cam1", "cam2")))
    out = tmp_path / "out"
    code, _, stderr = _run([str(a), str(b), "--out-dir", str(out), "--format", "bvh,npz", "--root-motion", "in-place",
                            "--smooth-rotations", "1.5", "--no-foot-lock"], capsys)
    assert code == 0, stderr
    assert _files(out) == {"a.bvh", "a.npz", "b.bvh", "b.npz"}
    frames = np.load(out / "b.npz")
    assert any(array.shape[0] == 50 for array in frames.values() if array.ndim >= 1)


@pytest.mark.parametrize(
    "problem",
    ["malformed", "nan", "mismatched", "empty_folder", "output_extension", "reference_view", "too_many_views", "focal",
     "swap_fix", "body_height"],
)
def test_bad_inputs_exit_2_and_write_nothing(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture, problem: str) -> None:
    good = _write(tmp_path / "good.json", _clip_json(20))
    bad = tmp_path / "bad.json"
    data = _clip_json(20)
    extra: list[str] = []
    if problem == "malformed":
        bad.write_text('{"format": "flex2anim.keypoints", "views": [')
    elif problem == "nan":
        data["views"][1]["keypoints"][5][3][0] = float("nan")
        _write(bad, data)
    elif problem == "mismatched":
        data["views"][1]["keypoints"] = data["views"][1]["keypoints"][:15]
        _write(bad, data)
    elif problem == "empty_folder":
        bad = tmp_path / "empty"
        bad.mkdir()
    elif problem == "too_many_views":
        _write(bad, _clip_json(5, tuple(f"c{i}" for i in range(9))))
    else:
        bad = good
        extra = {"reference_view": ["--reference-view", "top"], "focal": ["--focal", "1,2,3"],
                 "swap_fix": ["--no-swap-fix"], "body_height": ["--body-height", "178"]}.get(problem, [])
    out = tmp_path / "out"
    if problem == "output_extension":
        args = [str(good), "-o", str(out / "x.bvh"), "-o", str(out / "x.fbx")]
    else:
        inputs = [str(good)] if bad == good else [str(good), str(bad)]
        args = [*inputs, "--out-dir", str(out), "--format", "bvh,glb", *extra]
    code, stdout, stderr = _run(args, capsys)
    assert code == 2
    assert stderr.startswith("flex2anim: error: ") and len(stderr.strip().splitlines()) == 1
    expected = {"reference_view": "reference view", "focal": "focal", "output_extension": ".fbx", "too_many_views": "9 views",
                "swap_fix": "--no-swap-fix is for videos", "body_height": "body height must be between 0.5 and 2.8 metres"}
    assert expected.get(problem, "") in stderr
    assert not out.exists()
    assert stdout == ""


def test_usage_errors(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "a.json", _clip_json(10))
    for args in ([str(clip)], [str(clip), "-o", "x.bvh", "--out-dir", "o"], [str(clip), str(clip), "--out-dir", "o"]):
        code, _, stderr = _run(args, capsys)
        assert code == 2 and "error" in stderr
    assert _files(tmp_path) == {"a.json"}


def test_missing_model_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "a.json", _clip_json(10))
    code, _, stderr = _run([str(clip), "-o", str(tmp_path / "a.bvh"), "--model", str(tmp_path / "none.pt")], capsys)
    assert code == 2 and "model file not found" in stderr
    assert _files(tmp_path) == {"a.json"}


@pytest.mark.skipif(not (REPO / "flex2anim" / "models" / "flex_default.pt").is_file(), reason="shipped model not trained yet")
@pytest.mark.slow
def test_shipped_example_end_to_end(tmp_path: Path) -> None:
    outputs = [tmp_path / "balancing.bvh", tmp_path / "balancing.glb", tmp_path / "balancing.npz"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    result = subprocess.run(
        [sys.executable, "-m", "flex2anim", "run", str(EXAMPLE), *[a for p in outputs for a in ("-o", str(p))], "--per-camera"],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    for path in outputs:
        assert path.stat().st_size > 1000
    assert len(sorted(tmp_path.glob("balancing.*.bvh"))) == 4
    from exporters.bvh import read_bvh
    from exporters.npz import read_motion_file

    frames = len(json.loads(EXAMPLE.read_text())["views"][0]["keypoints"])
    assert read_bvh(outputs[0]).frames.shape[0] == frames
    motion = read_motion_file(outputs[2]).motion
    points = motion.world_points()
    # A person about 1.4 to 2.1 m tall, standing on the floor, starting at the origin.
    height = points[:, :, 1].max(axis=1) - points[:, :, 1].min(axis=1)
    assert 1.2 < np.median(height) < 2.2
    assert abs(np.percentile(points[:, :, 1].min(axis=1), 5)) < 0.05
    np.testing.assert_allclose(motion.root_positions[0, [0, 2]], 0.0, atol=1e-6)


def _assert_refused(code: int, stdout: str, stderr: str, words: str) -> None:
    lines = stderr.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("flex2anim: error: ") and words in lines[0], stderr
    assert stdout == "" and "Traceback" not in stderr


@pytest.mark.parametrize("how", ["out_dir", "same_path", "dot_dot", "symlink"])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(
    tmp_path: Path, standin: None, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch, how: str
) -> None:
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    before = clip.read_bytes()
    (tmp_path / "sub").mkdir()
    monkeypatch.chdir(tmp_path)
    args = {
        "out_dir": ["walk.json", "--out-dir", ".", "--format", "bvh,json"],
        "same_path": ["walk.json", "-o", "walk.json"],
        "dot_dot": ["walk.json", "-o", "sub/../walk.json"],
        "symlink": ["walk.json", "-o", "link.json"],
    }[how]
    if how == "symlink":
        (tmp_path / "link.json").symlink_to(clip)
    code, stdout, stderr = _run(args, capsys)
    _assert_refused(code, stdout, stderr, "it would be overwritten")
    assert clip.read_bytes() == before
    assert not list(tmp_path.glob(".flex2anim-*")) and not (tmp_path / "walk.bvh").exists()


def test_outputs_inside_an_input_folder_or_onto_a_folder_are_refused(
    tmp_path: Path, standin: None, capsys: pytest.CaptureFixture
) -> None:
    camera = tmp_path / "cam01_json"
    camera.mkdir()
    frame = {"people": [{"pose_keypoints_2d": [v for j in range(25) for v in (100.0 + j, 200.0 + 10 * j, 0.9)]}]}
    _write(camera / "cam01.0000.json", frame)
    code, stdout, stderr = _run([str(camera), "-o", str(camera / "out.json")], capsys)
    _assert_refused(code, stdout, stderr, "inside the input folder")
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    (tmp_path / "walk.bvh").mkdir()
    code, stdout, stderr = _run([str(clip), "-o", str(tmp_path / "walk.bvh")], capsys)
    _assert_refused(code, stdout, stderr, "the output is a folder")
    code, stdout, stderr = _run([str(clip), "--out-dir", str(clip)], capsys)
    assert code == 2 and "is a file" in stderr  # click's usage error
    code, stdout, stderr = _run([str(clip), "-o", str(clip / "x.bvh")], capsys)
    _assert_refused(code, stdout, stderr, "is a file, not a folder")
    assert _files(tmp_path) == {"cam01_json", "cam01_json/cam01.0000.json", "walk.json", "walk.bvh"}


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root may write into read-only folders")
def test_a_read_only_output_folder_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_model(path, device):
        raise AssertionError("the model was loaded before the output folder was checked")

    monkeypatch.setattr(flex2anim.model.checkpoint, "load_flex_model", no_model)
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        code, stdout, stderr = _run([str(clip), "-o", str(locked / "walk.bvh")], capsys)
    finally:
        locked.chmod(0o755)
    _assert_refused(code, stdout, stderr, "cannot write to the folder")
    assert not any(locked.iterdir())


def test_view_names_let_one_file_be_two_views(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    clip = _write(tmp_path / "one.json", _clip_json(10, ("front",)))
    code, _, stderr = _run([str(clip), str(clip), "-o", str(tmp_path / "twice.bvh")], capsys)
    _assert_refused(code, "", stderr, "--view-names")
    code, _, stderr = _run([str(clip), str(clip), "--view-names", "a,b", "-o", str(tmp_path / "twice.bvh"),
                            "--per-camera"], capsys)
    assert code == 0, stderr
    assert {"twice.bvh", "twice.a.bvh", "twice.b.bvh"} <= _files(tmp_path)


def test_sigterm_during_reconstruction_leaves_no_staging_folder(
    tmp_path: Path, standin: None, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    import signal

    def terminated(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the run")

    monkeypatch.setattr(flex2anim.inference, "reconstruct", terminated)
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    out = tmp_path / "out"
    before = signal.getsignal(signal.SIGTERM)
    code, stdout, stderr = _run([str(clip), "-o", str(out / "walk.bvh"), "-o", str(tmp_path / "walk.glb")], capsys)
    assert code == 143 and stderr.strip() == "flex2anim: terminated (SIGTERM)" and stdout == ""
    assert _files(tmp_path) == {"walk.json"}  # no hidden .flex2anim-* folder, no created out/
    assert signal.getsignal(signal.SIGTERM) == before


def test_an_unwritable_output_folder_is_refused_before_any_work_even_as_root(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same refusal as above where permissions cannot stop root: the staging folder cannot be made."""
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    def no_model(path, device):
        raise AssertionError("the model was loaded before the output folder was checked")

    monkeypatch.setattr(tempfile, "mkdtemp", denied)
    monkeypatch.setattr(flex2anim.model.checkpoint, "load_flex_model", no_model)
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    code, stdout, stderr = _run([str(clip), "-o", str(tmp_path / "new" / "walk.bvh")], capsys)
    _assert_refused(code, stdout, stderr, "cannot write to the folder")
    assert "Permission denied" in stderr and _files(tmp_path) == {"walk.json"}


def test_image_sizes_are_stored_in_npz_and_json_outputs(tmp_path: Path, standin: None, capsys: pytest.CaptureFixture) -> None:
    data = _clip_json(10)
    data["views"][1]["size_estimated"] = True
    clip = _write(tmp_path / "walk.json", data)
    code, _, stderr = _run([str(clip), "-o", str(tmp_path / "walk.npz"), "-o", str(tmp_path / "motion.json")], capsys)
    assert code == 0, stderr
    arrays = np.load(tmp_path / "walk.npz")
    assert arrays["image_sizes"].tolist() == [[WIDTH, HEIGHT]] * 2
    assert arrays["image_size_estimated"].tolist() == [False, True]
    document = json.loads((tmp_path / "motion.json").read_text())
    assert document["image_sizes"] == [[WIDTH, HEIGHT]] * 2 and document["image_size_estimated"] == [False, True]


def test_refinement_options_and_summary(tmp_path, capsys, standin):
    clip = _write(tmp_path / "clip.json", _clip_json(frames=20))
    code, _, err = _run([str(clip), "-o", str(tmp_path / "a.npz"), "--rig", "static", "--refine-iterations", "20"], capsys)
    assert code == 0, err
    lines = [line for line in err.splitlines() if "median reprojection" in line]
    assert len(lines) == 2 and all("static, focal" in line for line in lines)  # one line per view
    refined = np.load(tmp_path / "a.npz")
    assert list(refined["rig"]) == ["static", "static"] and np.all(np.isfinite(refined["reprojection_px"]))
    code, _, err = _run([str(clip), "-o", str(tmp_path / "b.npz"), "--no-refine"], capsys)
    assert code == 0 and "median reprojection" not in err
    raw = np.load(tmp_path / "b.npz")
    assert list(raw["rig"]) == ["", ""] and np.isnan(raw["reprojection_px"]).all()
    code, _, err = _run([str(clip), "-o", str(tmp_path / "c.npz"), "--rig", "static,wobbly"], capsys)
    assert code == 2 and "rig must be one of" in err and not (tmp_path / "c.npz").exists()


def test_keypoints_out_and_detect_outputs_are_checked_like_the_others(
    tmp_path: Path, standin: None, capsys: pytest.CaptureFixture
) -> None:
    """``--keypoints-out`` and ``detect -o`` go through the same output checks as ``-o``
    (commands/output_paths): never an input, a folder, or a path under a file; nor one named twice."""
    clip = _write(tmp_path / "walk.json", _clip_json(10))
    for extra, words in (
        (["--keypoints-out", str(clip)], "it would be overwritten"),
        (["--keypoints-out", str(tmp_path / "walk.json.d" / ".." / "walk.json")], "it would be overwritten"),
        (["--keypoints-out", str(tmp_path / "motion.json")], "named twice"),
        (["--keypoints-out", str(clip / "k.json")], "is a file, not a folder"),
    ):
        code, stdout, stderr = _run([str(clip), "-o", str(tmp_path / "motion.json"), *extra], capsys)
        _assert_refused(code, stdout, stderr, words)
    (tmp_path / "folder.json").mkdir()
    video = tmp_path / "cam01.mp4"
    video.write_bytes(b"not looked at: the output is checked first")
    for output, words in ((tmp_path / "folder.json", "the output is a folder"), (clip / "k.json", "is a file, not a folder")):
        try:
            main(["detect", str(video), "-o", str(output)])
            code = 0
        except SystemExit as exit_:
            code = int(exit_.code or 0)
        captured = capsys.readouterr()
        _assert_refused(code, captured.out, captured.err, words)
    assert _files(tmp_path) == {"walk.json", "folder.json", "cam01.mp4"}

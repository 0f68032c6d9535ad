"""`flex2anim convert` / `inspect` through the CLI entry point, and every kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flex2anim.cli import main

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "keypoints"


def _run(args: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exit_info:
        main(args)
        raise SystemExit(0)
    captured = capsys.readouterr()
    return exit_info.value.code, captured.out, captured.err


def _frame(count: int = 17, x: float = 100.0) -> list:
    return [[x + j, 200.0 + 5 * j, 0.9] for j in range(count)]


def _clip(views: int = 1, frames: int = 3, **overrides) -> dict:
    data = {
        "format": "flex2anim.keypoints", "version": 1, "fps": 30.0, "layout": "h36m17",
        "views": [
            {"name": f"cam{k}", "width": 640, "height": 480, "keypoints": [_frame() for _ in range(frames)]}
            for k in range(views)
        ],
    }
    data.update(overrides)
    return data


def test_convert_and_inspect(tmp_path, capsys):
    out = tmp_path / "clip.json"
    code, stdout, _ = _run(
        ["convert", str(FIXTURES / "coco_results.json"), "-o", str(out), "--width", "640", "--height", "480",
         "--fps", "25", "--view-names", "front"], capsys,
    )
    assert code == 0 and out.is_file() and "1 views, 3 frames, 25 fps, coco17" in stdout
    code, stdout, _ = _run(["inspect", str(out)], capsys)
    assert code == 0
    assert "layout: coco17" in stdout and "fps: 25" in stdout and "front: 640x480" in stdout
    code, stdout, _ = _run(["inspect", str(FIXTURES / "coco_results.json")], capsys)
    assert code == 0 and "(estimated)" in stdout and "warning: fps unknown, assumed 30" in stdout


def _write(path: Path, data) -> Path:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def _bad_inputs(tmp: Path) -> dict[str, tuple[list[str], str, str]]:
    """case -> (inputs and options, file name the message must name, words it must contain)."""
    nine = _clip(views=9)
    uneven = _clip(views=2)
    uneven["views"][1]["keypoints"].pop()
    far = _clip()  # every keypoint of view 0 beyond the right border: not a few off-screen points
    far["views"][0]["keypoints"] = [[[2000.0 + j, 100.0, 0.8] for j in range(17)] for _ in far["views"][0]["keypoints"]]
    missing = _clip()
    for view in missing["views"]:
        view["keypoints"] = [[None] * 17 for _ in range(3)]
    (tmp / "empty_dir").mkdir()
    openpose = tmp / "cam01_json"
    openpose.mkdir()
    _write(openpose / "cam01.0000.json", {"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.5] * 25}]})
    landmarks = json.loads((FIXTURES / "mediapipe_pose.json").read_text())
    _write(tmp / "mediapipe25.json", landmarks)
    _write(tmp / "mediapipe50.json", {**landmarks, "fps": 50})
    return {
        "malformed": ([str(_write(tmp / "broken.json", '{"format": "flex2anim.keypoints", '))], "broken.json", "malformed JSON"),
        "unknown layout": ([str(_write(tmp / "layout.json", _clip(layout="coco99")))], "layout.json", "unknown layout"),
        "unknown --layout": ([str(openpose), "--layout", "nope"], "cam01_json", "unknown layout"),
        "joint count": ([str(_write(tmp / "joints.json", _clip(layout="coco18")))], "joints.json", "joints"),
        "joint count --layout": ([str(openpose), "--layout", "coco18"], "cam01_json", "--layout says coco18"),
        "nan": ([str(_write(tmp / "nan.json", json.dumps(_clip()).replace("100.0", "NaN", 1)))], "nan.json", "NaN"),
        "inf": ([str(_write(tmp / "inf.json", json.dumps(_clip()).replace("101.0", "Infinity", 1)))], "inf.json", "infinite"),
        "no frames": ([str(_write(tmp / "zero.json", _clip(frames=0)))], "zero.json", "no frames"),
        "all missing": ([str(_write(tmp / "missing.json", missing))], "missing.json", "missing"),
        "frame counts": ([str(_write(tmp / "uneven.json", uneven))], "uneven.json", "frames"),
        "fps differ, frame-numbered": ([str(tmp / "mediapipe25.json"), str(tmp / "mediapipe50.json")], "mediapipe25.json",
                                       "different fps"),
        "nine views": ([str(_write(tmp / "nine.json", nine))], "nine.json", "at most 8"),
        "far outside": ([str(_write(tmp / "far.json", far))], "far.json", "100 % of the keypoints lie outside"),
        "empty folder": ([str(tmp / "empty_dir")], "empty_dir", "empty folder"),
        "no such path": ([str(tmp / "nothing_here.json")], "nothing_here.json", "no such file"),
        "mediapipe without size": ([str(FIXTURES / "mediapipe_pose.csv")], "mediapipe_pose.csv", "--width"),
    }


@pytest.mark.parametrize("command", ["convert", "inspect"])
def test_bad_inputs_are_one_line_errors_with_exit_2_and_no_output(tmp_path, capsys, command):
    failures = []
    for case, (inputs, name, words) in _bad_inputs(tmp_path).items():
        out = tmp_path / f"out_{case.replace(' ', '_')}.json"
        args = [command, *inputs] + (["-o", str(out)] if command == "convert" else [])
        code, stdout, stderr = _run(args, capsys)
        lines = stderr.strip().splitlines()
        ok = (
            code == 2 and len(lines) == 1 and lines[0].startswith("flex2anim: error: ") and name in lines[0]
            and words in lines[0] and "Traceback" not in stderr and not out.exists() and stdout == ""
        )
        if not ok:
            failures.append(f"{case}: exit {code}, stderr {stderr!r}")
    assert not failures, "\n".join(failures)
    assert not list(tmp_path.glob(".out_*"))  # no temporary files left behind


def test_view_names_count_must_match(tmp_path, capsys):
    code, _, stderr = _run(["inspect", str(FIXTURES / "coco_results.json"), "--view-names", "a,b"], capsys)
    assert code == 2 and "2 view names given for 1 views" in stderr


def test_written_example_values_survive_conversion(tmp_path, capsys):
    src = _write(tmp_path / "src.json", _clip(views=2))
    out = tmp_path / "copy.json"
    code, _, _ = _run(["convert", str(src), "-o", str(out)], capsys)
    assert code == 0
    data = json.loads(out.read_text())
    np.testing.assert_allclose(np.array(data["views"][1]["keypoints"]), np.array(_clip(views=2)["views"][1]["keypoints"]))


def test_convert_never_overwrites_its_input(tmp_path, capsys):
    clip = _write(tmp_path / "clip.json", _clip())
    before = clip.read_bytes()
    code, stdout, stderr = _run(["convert", str(clip), "-o", str(tmp_path / "sub" / ".." / "clip.json")], capsys)
    assert code == 2 and "it would be overwritten" in stderr and len(stderr.strip().splitlines()) == 1
    assert clip.read_bytes() == before and not (tmp_path / "sub").exists()

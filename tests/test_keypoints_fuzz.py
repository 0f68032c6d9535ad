"""Fuzzing every keypoint reader: random mutations of valid files (values replaced by other
types, huge or non-finite numbers, elements deleted or duplicated, CSV cells and lines changed)
must give a clip or an :class:`InputError`, never another exception."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flex2anim.errors import InputError
from flex2anim.keypoints import load_keypoints
from flex2anim.keypoints.project_json import _joint, _well_formed

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures" / "keypoints"
JSON_FILES = sorted(p.name for p in FIXTURES.glob("*.json"))
FOLDERS = sorted(p.name for p in FIXTURES.iterdir() if p.is_dir())
#: Examples per reader (a few seconds in all); FUZZ_EXAMPLES=400 for a deeper search.
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", 30))

VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
    st.just([]), st.just({}), st.lists(st.floats(allow_nan=True), max_size=4), st.sampled_from([0, 1, 2, -1, 0.5, 1e9]),
)


def _slots(node: Any, out: list) -> list:
    """Every (container, key) in a parsed JSON tree."""
    if isinstance(node, dict):
        for key, value in node.items():
            out.append((node, key))
            _slots(value, out)
    elif isinstance(node, list):
        for index, value in enumerate(node):
            out.append((node, index))
            _slots(value, out)
    return out


def _mutate(data: Any, draw) -> Any:
    for _ in range(draw(st.integers(1, 3))):
        slots = _slots(data, [])
        if not slots:
            return draw(VALUES)
        container, key = draw(st.sampled_from(slots))
        action = draw(st.sampled_from(["replace", "delete", "duplicate"]))
        if action == "replace":
            container[key] = draw(VALUES)
        elif action == "delete":
            del container[key]
        elif isinstance(container, list):
            container.insert(key, json.loads(json.dumps(container[key])))
        else:
            container[key + "_"] = container[key]
    return data


def _load(paths: list[Path], draw) -> None:
    size = draw(st.sampled_from([None, (640, 480), (1, 1)]))
    width, height = size if size else (None, None)
    layout = draw(st.sampled_from([None, None, "coco17", "body25"]))
    try:
        load_keypoints(paths, layout=layout, width=width, height=height)
    except InputError:
        pass


@pytest.mark.parametrize("name", JSON_FILES)
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_json_files_give_a_clip_or_an_input_error(name: str, data: st.DataObject) -> None:
    parsed = _mutate(json.loads((FIXTURES / name).read_text()), data.draw)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_text(json.dumps(parsed))
        _load([path], data.draw)


@pytest.mark.parametrize("name", FOLDERS)
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_openpose_folders_give_a_clip_or_an_input_error(name: str, data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / name
        shutil.copytree(FIXTURES / name, folder)
        files = sorted(folder.iterdir())
        target = data.draw(st.sampled_from(files))
        if data.draw(st.booleans()):
            target.rename(folder / data.draw(st.sampled_from(["frame.json", "other_0001.json", "x9.json", "a.JSON"])))
            target = next(iter(sorted(folder.iterdir())))
        target.write_text(json.dumps(_mutate(json.loads(target.read_text()), data.draw)))
        _load([folder], data.draw)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_mediapipe_csv_gives_a_clip_or_an_input_error(data: st.DataObject) -> None:
    lines = (FIXTURES / "mediapipe_pose.csv").read_text().splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        row = data.draw(st.integers(0, len(lines) - 1))
        cells = lines[row].split(",")
        action = data.draw(st.sampled_from(["cell", "drop_line", "drop_cell", "header"]))
        if action == "cell":
            cells[data.draw(st.integers(0, len(cells) - 1))] = data.draw(
                st.one_of(st.text(max_size=8).map(lambda t: t.replace(",", "").replace("\n", "")),
                          st.sampled_from(["nan", "inf", "-1", "1e400", "", "33", "2.5", "left_wrist"]))
            )
            lines[row] = ",".join(cells)
        elif action == "drop_line" and len(lines) > 1:
            del lines[row]
        elif action == "drop_cell" and len(cells) > 1:
            del cells[data.draw(st.integers(0, len(cells) - 1))]
            lines[row] = ",".join(cells)
        else:
            lines[0] = data.draw(st.sampled_from(["Frame,LandmarkID,X,Y", "frame,landmark,x", "x,y", "FRAME,LANDMARK,X,Y,VISIBILITY"]))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pose.csv"
        path.write_text("\n".join(lines) + "\n")
        _load([path], data.draw)


@settings(max_examples=4 * EXAMPLES, deadline=None)
@given(data=st.data())
def test_project_json_read_at_once_gives_what_joint_by_joint_gives(data: st.DataObject) -> None:
    """The project reader's fast path (the whole view in one array) either declines a mutated view
    or reads exactly the values the careful joint-by-joint path reads."""
    frames: Any = [[[10.0 * j, 20.5, 0.9], None, [3, 4, 0]] for j in range(3)]
    assert np.array_equal(_well_formed(frames, 3), [[[10.0 * j, 20.5, 0.9], [0, 0, 0], [0, 0, 0]] for j in range(3)])
    frames = _mutate(frames, data.draw)
    fast = _well_formed(frames, 3) if isinstance(frames, list) else None
    if fast is not None:
        careful = [[_joint(joint, "v", t, j, Path("v.json")) for j, joint in enumerate(frame)] for t, frame in enumerate(frames)]
        assert np.array_equal(fast, np.array(careful, dtype=np.float64).reshape(len(frames), 3, 3))

"""NPZ/JSON motion files: exact keys and shapes, values, round trip and atomic writes."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from _synthetic_motion import camera_rigs, synthetic_motion
import exporters.npz as npz_module
from exporters import write_motion
from exporters.npz import CAMERA_KEYS, MOTION_KEYS, read_motion_file, write_json, write_npz
from flex2anim.errors import InputError
from flex2anim.motion import Motion
from flex2anim.skeleton import H36M_INDICES, POINT_NAMES

FRAMES, VIEWS = 9, 3


@pytest.fixture(scope="module")
def motion() -> Motion:
    return synthetic_motion(frames=FRAMES, views=VIEWS, moving=True, seed=3)


def _shapes(points: int, views: int) -> dict[str, tuple[int, ...]]:
    return {
        "fps": (), "joint_names": (points,), "parents": (points,), "offsets": (points, 3),
        "rotations": (FRAMES, points, 4), "root_positions": (FRAMES, 3), "contacts": (FRAMES, 2),
        "view_names": (views,), "joints_camera": (views, FRAMES, 17, 3), "root_camera": (views, FRAMES, 3),
        "joints_world": (FRAMES, 17, 3), "camera_rotations": (views, FRAMES, 3, 3),
        "camera_positions": (views, FRAMES, 3), "focal": (views,), "rig": (views,), "reprojection_px": (views,),
        "principal_point": (views, 2),
    }


def test_npz_keys_shapes_and_values(motion, tmp_path):
    path = tmp_path / "clip.npz"
    write_npz(motion, path)
    with np.load(path, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    assert tuple(sorted(arrays)) == tuple(sorted(MOTION_KEYS + CAMERA_KEYS))
    assert {key: value.shape for key, value in arrays.items()} == _shapes(len(POINT_NAMES), VIEWS)
    assert list(arrays["joint_names"]) == list(POINT_NAMES)
    assert list(arrays["view_names"]) == ["cam0", "cam1", "cam2"]
    world = motion.world_points()
    np.testing.assert_allclose(arrays["joints_world"], world[:, list(H36M_INDICES)], atol=1e-5)
    # camera points by the world-from-camera poses the test rig was built with
    world_from_cam, _ = camera_rigs(FRAMES, VIEWS, moving=True)
    relative = world[:, list(H36M_INDICES)] - motion.root_positions[:, None]
    for k in range(VIEWS):
        expected = np.einsum("tji,tpj->tpi", world_from_cam[k], relative)
        np.testing.assert_allclose(arrays["joints_camera"][k], expected, atol=1e-5)
    np.testing.assert_allclose(arrays["joints_camera"][:, :, 0], 0.0, atol=1e-6)  # root-relative
    np.testing.assert_allclose(arrays["root_camera"], motion.cameras.root_positions, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(arrays["rotations"], axis=-1), 1.0, atol=1e-6)
    assert np.all(arrays["rotations"][:, motion.skeleton.num_joints:] == [0, 0, 0, 1])  # end sites
    world_from_cam_file = arrays["camera_rotations"]
    for k in range(VIEWS):  # the stored cameras see the world root where the camera tracks say
        root_in_cam = np.einsum("tji,tj->ti", world_from_cam_file[k], motion.root_positions - arrays["camera_positions"][k])
        np.testing.assert_allclose(root_in_cam, motion.cameras.root_positions[k], atol=1e-4)
    assert np.isnan(arrays["focal"]).all() and list(arrays["rig"]) == ["", "", ""]  # not estimated
    assert np.isnan(arrays["principal_point"]).all()


def test_refined_camera_fields_round_trip(motion, tmp_path):
    from dataclasses import replace

    cameras = replace(motion.cameras, focal=np.array([0.9, 1.0, 1.1]), rig=("static", "moving", "static"),
                      reprojection_px=np.array([4.0, 5.5, 6.0]), principal=np.array([[0.01, -0.004], [0.0, 0.0], [-0.02, 0.007]]))
    path = tmp_path / "clip.npz"
    write_npz(replace(motion, cameras=cameras), path)
    back = read_motion_file(path).motion.cameras
    np.testing.assert_allclose(back.focal, cameras.focal, rtol=1e-6)
    np.testing.assert_allclose(back.reprojection_px, cameras.reprojection_px, rtol=1e-6)
    np.testing.assert_allclose(back.principal, cameras.principal, rtol=1e-6)
    assert back.rig == cameras.rig


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_round_trip(motion, tmp_path, suffix):
    path = tmp_path / f"clip{suffix}"
    write_motion(motion, path)
    loaded = read_motion_file(path)
    back = loaded.motion
    assert back.skeleton.joint_names == motion.skeleton.joint_names
    assert back.skeleton.end_site_names == motion.skeleton.end_site_names
    assert back.fps == motion.fps
    np.testing.assert_allclose(back.world_points(), motion.world_points(), atol=1e-5)
    np.testing.assert_allclose(back.contacts, motion.contacts, atol=1e-6)
    assert back.cameras.names == motion.cameras.names
    same_rotation = np.abs(np.sum(back.cameras.root_rotations * motion.cameras.root_rotations, axis=-1))
    np.testing.assert_allclose(same_rotation, 1.0, atol=1e-5)
    assert loaded.joints_camera.shape == (VIEWS, FRAMES, 17, 3)


def test_json_holds_exactly_the_keys(motion, tmp_path):
    path = tmp_path / "clip.json"
    write_json(motion, path)
    text = path.read_text()
    document = json.loads(text)
    assert sorted(document) == sorted(MOTION_KEYS + CAMERA_KEYS)
    assert re.search(r"\.\d{7,}", text) is None  # numbers rounded to 6 decimals
    shapes = {key: np.asarray(value).shape for key, value in document.items()}
    assert shapes == _shapes(len(POINT_NAMES), VIEWS)


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_no_cameras_no_contacts(tmp_path, suffix):
    full = synthetic_motion(frames=FRAMES, views=1)
    motion = Motion(full.skeleton, full.rotations, full.root_positions, full.fps)
    path = tmp_path / f"bare{suffix}"
    write_motion(motion, path)
    loaded = read_motion_file(path)
    assert loaded.motion.cameras is None and loaded.joints_camera.shape == (0, FRAMES, 17, 3)
    np.testing.assert_array_equal(loaded.motion.contacts, np.zeros((FRAMES, 2)))


def test_bad_files_and_no_partial_files(motion, tmp_path, monkeypatch):
    broken = tmp_path / "broken.npz"
    np.savez(broken, fps=30.0)
    with pytest.raises(InputError, match="missing keys"):
        read_motion_file(broken)
    with pytest.raises(InputError, match="shape"):
        write_json(motion, tmp_path / "ok.json")
        document = json.loads((tmp_path / "ok.json").read_text())
        document["root_positions"] = document["root_positions"][:-1]
        (tmp_path / "bad.json").write_text(json.dumps(document))
        read_motion_file(tmp_path / "bad.json")
    (tmp_path / "ragged.json").write_text(json.dumps({**document, "offsets": [[0.0], [1.0, 2.0]]}))
    with pytest.raises(InputError, match="offsets"):
        read_motion_file(tmp_path / "ragged.json")
    with pytest.raises(InputError):
        write_motion(motion, tmp_path / "clip.fbx")
    before = sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.setattr(npz_module.np, "savez_compressed", lambda handle, **arrays: (handle.write(b"partial"), 1 / 0))
    with pytest.raises(ZeroDivisionError):
        write_npz(motion, tmp_path / "clip.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == before

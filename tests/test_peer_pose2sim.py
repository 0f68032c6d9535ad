"""The files the Pose2Sim peer benchmark (benchmarks/peer_pose2sim.py) hands to Pose2Sim and reads back."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from flex2anim.evaluation.pose2sim import CALIBRATION_FROM_TRC, Calibration, read_calibration, read_trc, write_calibration
from flex2anim.triangulation import intrinsics_matrix, projection_matrices
from flex2anim.keypoints import load_keypoints
from flex2anim.keypoints.openpose import write_camera_folder
from flex2anim.skeleton import H36M_NAMES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import peer_pose2sim  # noqa: E402


def _cameras(rng: np.random.Generator, views: int = 3) -> tuple[np.ndarray, np.ndarray, Calibration]:
    rotations = Rotation.random(views, random_state=rng.integers(1 << 30)).as_matrix()
    centres = rng.normal(size=(views, 3)) * 4.0
    matrices = intrinsics_matrix(rng.uniform(900, 1500, views), rng.uniform(500, 900, (views, 2)))
    return rotations, centres, Calibration.from_poses([f"cam_{k}" for k in range(views)], matrices, rotations, centres)


def test_camera_poses_written_as_pose2sim_toml_and_read_back(tmp_path):
    # (no "calib" in the name: the OpenPose reader looks for calibration folders beside its ancestors)
    rng = np.random.default_rng(0)
    rotations, centres, calibration = _cameras(rng)
    focal, principal = calibration.matrices[:, 0, 0], calibration.matrices[:, :2, 2]
    np.testing.assert_allclose(calibration.projections(), projection_matrices(rotations, centres, focal, principal), atol=1e-9)
    path = tmp_path / "cameras.toml"
    write_calibration(path, calibration, np.array([[1920, 1080]] * 3))
    back = read_calibration(path)
    assert back.names == calibration.names
    np.testing.assert_allclose(back.projections(), calibration.projections(), atol=1e-9)
    assert "size = [ 1920.0, 1080.0]" in path.read_text()


def test_openpose_folders_written_and_read_back(tmp_path):
    rng = np.random.default_rng(1)
    keypoints = np.concatenate([rng.uniform(0, 1000, (2, 6, 17, 2)), rng.uniform(0.2, 1, (2, 6, 17, 1))], -1)
    keypoints[0, 2, 5] = 0.0  # a missing joint
    keypoints[1, 4] = 0.0  # a frame where camera 2 saw nothing
    for k, view in enumerate(keypoints):
        write_camera_folder(tmp_path / f"cam{k + 1:02d}_json", view, f"cam{k + 1:02d}")
    clip = load_keypoints([tmp_path], layout="h36m17", fps=30, width=1920, height=1080)
    assert [v.name for v in clip.views] == ["cam01", "cam02"]
    back = np.stack([v.keypoints for v in clip.views])
    np.testing.assert_allclose(np.nan_to_num(back), keypoints, atol=1e-3)


def test_pose2sim_trc_is_brought_back_to_the_camera_frames(tmp_path):
    """A TRC as Pose2Sim 0.10 writes it (Y up, 0-based Frame#, frames left out) gives the points
    in the camera frames on their frames, NaN on the others."""
    rng = np.random.default_rng(2)
    _, _, calibration = _cameras(rng, views=2)
    world = rng.normal(size=(5, 17, 3))  # calibration world (Z up for Pose2Sim)
    written = [0, 1, 3]
    trc_world = world @ np.linalg.inv(CALIBRATION_FROM_TRC).T
    names = peer_pose2sim.H36M_MARKERS
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tt.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"30\t30\t{len(written)}\t17\tm\t30\t0\t{len(written)}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t\t",
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(17)),
    ]
    lines += [f"{f}\t{f / 30}\t" + "\t".join(map(repr, trc_world[f].ravel().tolist())) for f in written]
    path = tmp_path / "t_0-3_filt_butterworth.trc"
    path.write_text("\n".join(lines) + "\n")
    assert read_trc(path).frames.tolist() == written
    points = peer_pose2sim.pose2sim_points(path, calibration, 5)
    np.testing.assert_allclose(points[:, written], calibration.to_camera(world[written]), atol=1e-9)
    assert np.isnan(points[:, [2, 4]]).all()


def test_h36m_skeleton_for_pose2sim():
    """One node per Human3.6M joint with its keypoint index as id; left and right names mirror
    each other under Pose2Sim's swap rule (first letter L <-> R)."""
    tree = peer_pose2sim.h36m_tree()
    nodes, stack = [], [tree]
    while stack:
        node = stack.pop()
        nodes.append(node)
        stack.extend(node["children"])
    assert sorted(n["id"] for n in nodes) == list(range(len(H36M_NAMES)))
    names = {n["name"] for n in nodes}
    for name in names:
        swapped = {"L": "R", "R": "L"}.get(name[0], name[0]) + name[1:]
        assert swapped in names
    for n in nodes:
        side = H36M_NAMES[n["id"]].split("_")[0]
        assert n["name"][0] == {"left": "L", "right": "R"}.get(side, n["name"][0])

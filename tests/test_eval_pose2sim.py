"""The real-recording check on the Pose2Sim demo session (skipped without the shared data)."""

import numpy as np
import pytest
import torch

from flex2anim.errors import InputError
from flex2anim.evaluation import pose2sim


@pytest.fixture(scope="module")
def demo(shared_data):
    """The Pose2Sim demo session (skipped without the shared data)."""
    return shared_data("pose2sim_demo/S00_P00_SingleParticipant/S00_P00_T01_BalancingTrial").parents[1]


@pytest.fixture(scope="module")
def trial(demo):
    return demo / "S00_P00_SingleParticipant" / "S00_P00_T01_BalancingTrial"


def test_read_trc_of_the_demo(trial):
    trc = pose2sim.read_trc(trial / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc")
    assert trc.positions.shape == (100, 21, 3)
    assert trc.rate == 60.0
    assert trc.names[:3] == ("RHip", "RKnee", "RAnkle") and trc.names[-1] == "LWrist"
    head = trc.positions[:, trc.names.index("Head"), 1]
    assert 1.5 < np.median(head) < 2.0  # Y up, metres


def test_reference_contacts_follow_the_balancing_feet(trial):
    """The balancing trial: the right foot is lifted (up to 30 cm, frames ~15-75) while the left one
    stands, then the left one is lifted (frames ~85-95) while the right one stands."""
    trc = pose2sim.read_trc(trial / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100_filt_butterworth.trc")
    planted = pose2sim.reference_contacts(trc)
    assert planted.shape == (100, 2)
    assert planted[15:75, 0].all() and not planted[20:70, 1].any()
    assert planted[85:, 1].all() and not planted[86:96, 0].any()


@pytest.mark.slow
def test_a_trial_without_a_filtered_trc_is_scored_without_contacts(demo, trial, tmp_path):
    copy = tmp_path / trial.name
    (copy / "pose-3d").mkdir(parents=True)
    for name in ("pose", "pose-associated"):
        (copy / name).symlink_to(trial / name)
    unfiltered = "S00_P00_T01_BalancingTrial_0-100.trc"
    (copy / "pose-3d" / unfiltered).symlink_to(trial / "pose-3d" / unfiltered)
    calibration = pose2sim.read_calibration(demo / "S00_Calibration" / "Calib_qualisys.toml")
    rows = pose2sim.evaluate_trial(copy, calibration, None, view_counts=(2,))
    assert rows and all(np.isnan(r.contact_f1) and np.isfinite(r.pa_mpjpe) for r in rows)
    # The calibrated methods on every camera pair too: their means lie within their ranges.
    pairs = [r for r in rows if r.method.startswith("DLT") and r.views == 2]
    assert len(pairs) == 4 and all(r.subsets == 6 and r.pa_range[0] <= r.pa_mpjpe <= r.pa_range[1] for r in pairs)


def test_read_trc_rejects_other_files(tmp_path):
    bad = tmp_path / "x.trc"
    bad.write_text("hello\n")
    with pytest.raises(InputError):
        pose2sim.read_trc(bad)


def test_trc_axes_reproject_onto_the_detections(demo, trial):
    """CALIBRATION_FROM_TRC is right: the reference reprojects onto the 2D detections."""
    from flex2anim.keypoints import load_keypoints, to_input_joints

    calibration = pose2sim.read_calibration(demo / "S00_Calibration" / "Calib_qualisys.toml")
    trc = pose2sim.read_trc(trial / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc")
    joints = to_input_joints(load_keypoints([trial / "pose-associated"]))[:, :, pose2sim.LIMB_INPUT]
    camera = calibration.to_camera(pose2sim.limb_reference(trc))
    pixels = np.einsum("kij,ktpj->ktpi", calibration.matrices, camera)
    pixels = pixels[..., :2] / pixels[..., 2:]
    seen = joints[..., 2] > 0
    error = np.linalg.norm(pixels - joints[..., :2], axis=-1)[seen]
    assert np.median(error) < 25.0  # pixels, on 1088 x 1920 images


@pytest.mark.slow
def test_dlt_with_the_real_calibration_matches_the_reference_and_flex_runs(demo, trial):
    torch.manual_seed(0)
    from flex2anim.model import FlexNet, ModelConfig

    model = FlexNet(ModelConfig(channels=16, skeleton_channels=8, heads=2, encoder_blocks=1)).eval()
    calibration = pose2sim.read_calibration(demo / "S00_Calibration" / "Calib_qualisys.toml")
    rows = pose2sim.evaluate_trial(trial, calibration, model, view_counts=(1, 4), refine=False)
    dlt = [r for r in rows if r.method == "DLT, real calibration"]
    assert {r.detections for r in dlt} == {"pose", "pose-associated"}
    assert all(r.pa_mpjpe < 40.0 and r.mpjpe < 50.0 for r in dlt)
    # The skeleton fitted to those points: a few mm off them (its bones cannot stretch), no better.
    ik = {r.detections: r for r in rows if r.method == "DLT + IK, real calibration"}
    assert all(0.0 <= ik[r.detections].pa_mpjpe - r.pa_mpjpe < 5.0 for r in dlt)
    # Fitted to the reference itself it comes much closer: constant bones are not what limits those points.
    floor = {r.detections: r for r in rows if r.method == "IK on the reference"}
    assert all(floor[r.detections].pa_mpjpe < 0.6 * ik[r.detections].pa_mpjpe for r in dlt)
    flex = [r for r in rows if r.method == "FLEX"]
    assert sorted({r.views for r in flex}) == [1, 4]
    assert {r.views: r.subsets for r in flex} == {1: 4, 4: 1}  # every camera alone, then all four
    assert all(r.pa_range[0] <= r.pa_mpjpe <= r.pa_range[1] for r in flex if r.subsets > 1)
    assert all(np.isfinite(r.pa_mpjpe) and np.isfinite(r.mpjpe) and 0.0 <= r.contact_f1 <= 1.0 for r in flex)
    assert all(np.isnan(r.contact_f1) for r in dlt)
    assert "Contact F1" in pose2sim.real_rows_markdown(rows)


def test_triangulate_calibrated_uses_the_cameras_of_the_subset_given():
    """Three cameras looking at the origin from 3 m; points seen by cameras 0 and 2 come back from
    those two only, and keypoints for another number of cameras are refused."""
    angles = np.radians([0.0, 90.0, 180.0])
    centres = np.stack([3.0 * np.sin(angles), np.zeros(3), -3.0 * np.cos(angles)], axis=1)
    forward = -centres / np.linalg.norm(centres, axis=1, keepdims=True)
    down = np.array([0.0, 1.0, 0.0])
    rotations = np.stack([np.stack([np.cross(down, f), down, f], axis=1) for f in forward])  # columns x, y, z
    matrices = np.broadcast_to(np.array([[1000.0, 0.0, 500.0], [0.0, 1000.0, 500.0], [0.0, 0.0, 1.0]]), (3, 3, 3))
    calibration = pose2sim.Calibration.from_poses(["a", "b", "c"], matrices, rotations, centres)
    points = np.random.default_rng(0).uniform(-0.5, 0.5, (4, 19, 3))  # (T, N, 3)
    camera = calibration.to_camera(points)  # (K, T, N, 3)
    pixels = np.einsum("kij,ktnj->ktni", calibration.matrices, camera)
    keypoints = np.concatenate([pixels[..., :2] / pixels[..., 2:], np.ones(pixels.shape[:-1] + (1,))], axis=-1)
    found = pose2sim.triangulate_calibrated(keypoints[[0, 2]], calibration, [0, 2])
    assert np.abs(found - points).max() < 1e-6
    with pytest.raises(ValueError, match="2 views of keypoints for 3 cameras"):
        pose2sim.triangulate_calibrated(keypoints[[0, 2]], calibration)

"""`flex2anim run` options, each checked to have its effect: every option's run is compared with a
run without it on the same clip (a noisy T-pose walking past a pitched camera, stand-in network)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import flex2anim.model.checkpoint
from _standin_flex import StandInFlex, StandInOutput
from exporters.bvh import read_bvh
from exporters.npz import read_motion_file
from flex2anim.camera import look_at, world_to_camera
from flex2anim.cli import main
from flex2anim.kinematics import rest_height, rest_positions
from flex2anim.motion import Motion, camera_poses
from flex2anim.rotations import quat_to_matrix
from flex2anim.skeleton import FOOT_JOINTS, H36M_INDICES, Skeleton

WIDTH, HEIGHT, FOCAL_PX, FRAMES = 1080, 1920, 1500.0, 60
CENTRE = np.array([0.0, 1.6, -4.0])
#: World-from-camera: 4 m in front of the walker, looking 15 degrees down at it.
CAMERA = look_at(CENTRE, [0.0, 1.6 - 4.0 * np.tan(np.radians(15.0)), 0.0])
#: The walker faces the camera (-Z), upright in the world.
ROOT_IN_CAMERA = CAMERA.T @ np.diag([-1.0, 1.0, -1.0])


class JitteryFlex(StandInFlex):
    """:class:`StandInFlex` with joint rotations and contact probabilities that follow the (noisy) input
    (something for rotation smoothing and contact hysteresis to act on), and the root upright in the world."""

    def forward(self, inputs: torch.Tensor, view_mask: torch.Tensor) -> StandInOutput:
        out = super().forward(inputs, view_mask)
        angle = 8.0 * inputs[:, 0, :, 0]  # (B, T): follows the nose's noisy x
        cos, sin, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
        about_x = torch.stack([one, zero, zero, zero, cos, -sin, zero, sin, cos], -1).reshape(angle.shape + (3, 3))
        local = out.local_rotations.clone()
        local[:, :, 1:] = about_x[:, :, None]
        flicker = 0.5 + 0.3 * torch.tanh(40.0 * inputs[:, 0, :, 1:2])
        root = torch.as_tensor(ROOT_IN_CAMERA, dtype=inputs.dtype).expand_as(out.root_rotations)
        return StandInOutput(local, root, out.root_depth, out.bone_lengths,
                             torch.cat([flicker, 1.0 - flicker], dim=-1))


def _clip_json() -> dict:
    """A T-pose walking 2 m across in front of :data:`CAMERA`; pixels with 2 px noise."""
    rng = np.random.default_rng(0)
    points = rest_positions(Skeleton.from_bone_lengths())[list(H36M_INDICES)] @ np.diag([-1.0, 1.0, -1.0])
    points = points - points[0] + [0.0, 0.95, 0.0]
    frames = []
    for t in range(FRAMES):
        world = points + [2.0 * t / FRAMES - 1.0, 0.0, 0.0]
        cam = world_to_camera(world, CAMERA, CENTRE)
        pix = FOCAL_PX * cam[:, :2] / cam[:, 2:] + [WIDTH / 2, HEIGHT / 2] + rng.normal(0.0, 2.0, (len(points), 2))
        frames.append([[round(x, 2), round(y, 2), 0.9] for x, y in pix])
    return {"format": "flex2anim.keypoints", "version": 1, "fps": 30.0, "layout": "h36m17",
            "views": [{"name": "front", "width": WIDTH, "height": HEIGHT, "keypoints": frames}]}


@pytest.fixture()
def run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """``run(*options, suffix=".npz")``: the output file of ``flex2anim run`` on the clip with ``options``."""
    monkeypatch.setattr(flex2anim.model.checkpoint, "load_flex_model", lambda path, device: JitteryFlex())
    clip = tmp_path / "walk.json"
    clip.write_text(json.dumps(_clip_json()))
    runs = iter(range(1000))

    def _run(*options: str, suffix: str = ".npz") -> Path:
        out = tmp_path / f"run{next(runs)}{suffix}"
        try:
            main(["run", str(clip), "-o", str(out), "--focal", str(FOCAL_PX / HEIGHT), *options])
        except SystemExit as exit_:
            assert not exit_.code
        return out

    return _run


def _motion(path: Path) -> Motion:
    return read_motion_file(path).motion


def _angular_jerk(motion: Motion) -> float:
    """Mean size (radians) of the second difference of the non-root joint rotation matrices."""
    local = quat_to_matrix(motion.rotations[:, 1:])
    return float(np.abs(np.diff(local, n=2, axis=0)).mean())


def _stance_foot_skate(motion: Motion) -> float:
    """Mean horizontal speed (m/frame) of the feet while labelled in contact."""
    feet = motion.world_points()[:, list(FOOT_JOINTS)][..., [0, 2]]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    contact = motion.contacts[1:] > 0.5
    return float(speed[contact].mean())


def _switches(contacts: np.ndarray) -> int:
    """How often a foot's contact (probability above 0.5) turns on or off."""
    return int(np.abs(np.diff(contacts > 0.5, axis=0)).sum())


def test_units_cm_scales_lengths_not_angles(run) -> None:
    metres_path, centimetres_path = run(suffix=".bvh"), run("--units", "cm", suffix=".bvh")
    offsets = [[float(v) for line in path.read_text().splitlines() if line.strip().startswith("OFFSET")
                for v in line.split()[1:]] for path in (metres_path, centimetres_path)]
    np.testing.assert_allclose(offsets[1], 100.0 * np.array(offsets[0]), rtol=1e-4, atol=1e-4)
    metres, centimetres = read_bvh(metres_path), read_bvh(centimetres_path)
    assert (metres.units, centimetres.units) == ("m", "cm")
    np.testing.assert_allclose(centimetres.global_positions(), metres.global_positions(), atol=1e-5)
    np.testing.assert_allclose(centimetres.local_rotations(), metres.local_rotations(), atol=1e-5)


def test_body_height_sets_the_skeletons_height(run) -> None:
    own, given = _motion(run()), _motion(run("--body-height", "1.62"))
    assert abs(rest_height(own.skeleton) - 1.62) > 0.05
    assert rest_height(given.skeleton) == pytest.approx(1.62)
    np.testing.assert_allclose(given.rotations, own.rotations, atol=1e-6)


def test_root_motion_in_place_keeps_only_the_height(run) -> None:
    world, in_place = _motion(run("--no-foot-lock")), _motion(run("--no-foot-lock", "--root-motion", "in-place"))
    assert np.ptp(world.root_positions[:, 0]) > 1.0  # the walk crosses 2 m
    np.testing.assert_array_equal(in_place.root_positions[:, [0, 2]], 0.0)
    np.testing.assert_allclose(in_place.root_positions[:, 1], world.root_positions[:, 1])
    np.testing.assert_allclose(in_place.rotations, world.rotations)


def test_smooth_rotations_smooths(run) -> None:
    plain, smooth = _motion(run()), _motion(run("--smooth-rotations", "2"))
    assert _angular_jerk(plain) > 0.01
    assert _angular_jerk(smooth) < 0.3 * _angular_jerk(plain)
    np.testing.assert_array_equal(smooth.root_positions[:, 1] > 0.0, True)


def test_no_contact_smoothing_keeps_the_probabilities(run) -> None:
    labels, raw = _motion(run()).contacts, _motion(run("--no-contact-smoothing")).contacts
    assert set(np.unique(labels)) <= {0.0, 1.0}
    assert np.any((raw > 0.05) & (raw < 0.95))
    assert _switches(raw) > _switches(labels) > 0  # hysteresis and minimum durations remove flicker


def test_no_foot_lock_leaves_the_skate(run) -> None:
    locked, free = _motion(run()), _motion(run("--no-foot-lock"))
    np.testing.assert_array_equal(locked.contacts, free.contacts)
    assert _stance_foot_skate(free) > 0.01  # the walker slides 3 cm per frame: feet in contact skate
    assert _stance_foot_skate(locked) < 0.3 * _stance_foot_skate(free)


def test_no_floor_keeps_the_camera_up(run) -> None:
    floor, no_floor = _motion(run()), _motion(run("--no-floor"))
    up_of_camera = -camera_poses(no_floor)[0][0, :, :, 1]  # camera -y in the world, every frame
    np.testing.assert_allclose(up_of_camera, np.broadcast_to([0.0, 1.0, 0.0], up_of_camera.shape), atol=1e-6)
    tilt = -camera_poses(floor)[0][0, :, :, 1] @ [0.0, 1.0, 0.0]
    np.testing.assert_allclose(np.degrees(np.arccos(np.clip(tilt, -1, 1))), 15.0, atol=1.0)  # the floor fit finds the pitch

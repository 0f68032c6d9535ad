"""Previews: contact sheet and animation rendered headless, checked on their pixels; the CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from _synthetic_motion import camera_rigs, synthetic_motion
from exporters.npz import write_npz
import flex2anim.preview as preview_module
from flex2anim.cli import main
from flex2anim.errors import InputError
from flex2anim.keypoints.clip import KeypointClip, View
from flex2anim.keypoints.project_json import write_project_json
from flex2anim.model.checkpoint import default_model_path
from flex2anim.motion import camera_frame_points
from flex2anim.preview import (
    KEYPOINT_COLOUR, SKELETON_COLOUR, render_animation, render_contact_sheet, weak_perspective_projection,
)
from flex2anim.skeleton import H36M_INDICES, INPUT_INDICES

FRAMES, VIEWS, WIDTH, HEIGHT = 8, 2, 640, 480
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "pose2sim_balancing.json"


def _projected_clip(motion) -> KeypointClip:
    """Pinhole projections (focal = image long side) of the motion's H36M points by the test rig's cameras."""
    world_from_cam, centres = camera_rigs(FRAMES, VIEWS, moving=True)
    points = motion.world_points()[:, list(H36M_INDICES)]
    views = []
    for k in range(VIEWS):
        in_camera = np.einsum("tji,tpj->tpi", world_from_cam[k], points - centres[k][:, None])
        pixels = WIDTH * in_camera[..., :2] / in_camera[..., 2:] + [WIDTH / 2, HEIGHT / 2]
        confidence = np.full(pixels.shape[:2] + (1,), 0.9)
        confidence[:, 13] = 0.0  # one missing wrist
        keypoints = np.concatenate([pixels * (confidence > 0), confidence], axis=-1)
        views.append(View(name=f"cam{k}", width=WIDTH, height=HEIGHT, keypoints=keypoints))
    return KeypointClip(fps=motion.fps, layout="h36m17", views=tuple(views))


def _count_colour(pixels: np.ndarray, colour: str, tolerance: float = 0.08) -> int:
    return int((np.abs(pixels - np.array(to_rgb(colour))).max(axis=-1) < tolerance).sum())


@pytest.fixture(scope="module")
def motion():
    return synthetic_motion(frames=FRAMES, views=VIEWS, moving=True)


def test_weak_perspective_fit_is_exact_for_scaled_orthographic_points():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(3, 19, 3))
    keypoints = np.concatenate([2.5 * points[..., :2] + [100.0, 50.0], rng.uniform(0.2, 1.0, (3, 19, 1))], axis=-1)
    np.testing.assert_allclose(weak_perspective_projection(points, keypoints), keypoints[..., :2], atol=1e-9)
    keypoints[..., 2] = 0.0
    assert np.isnan(weak_perspective_projection(points, keypoints)).all()


def test_reprojection_lands_on_the_keypoints(motion):
    clip = _projected_clip(motion)
    in_camera = camera_frame_points(motion)[:, :, list(INPUT_INDICES[:17])]
    for k, view in enumerate(clip.views):
        projected = weak_perspective_projection(in_camera[k], view.keypoints)
        error = np.linalg.norm(projected - view.keypoints[..., :2], axis=-1)[view.keypoints[..., 2] > 0]
        assert np.median(error) < 6.0  # pixels, for a body about 250 px tall under perspective


def test_contact_sheet_draws_every_panel(motion, tmp_path):
    sheet = render_contact_sheet(motion, _projected_clip(motion), tmp_path / "sheet.png", frames=4)
    pixels = np.asarray(Image.open(sheet.path).convert("RGB"), dtype=np.float64) / 255.0
    assert pixels.shape[:2] == (sheet.size[1], sheet.size[0])
    view_panels = [name for name in sheet.panels if "/" in name]
    assert len(view_panels) == VIEWS * 4 and {"3d", "timeline"} <= set(sheet.panels)
    for name, (left, top, right, bottom) in sheet.panels.items():
        region = pixels[top:bottom, left:right]
        drawn = (np.abs(region - 1.0).max(axis=-1) > 0.1).mean()
        assert drawn > 0.01, name
        if name in view_panels:
            assert _count_colour(region, SKELETON_COLOUR) > 30, name
            assert _count_colour(region, KEYPOINT_COLOUR) > 30, name
    assert not list(tmp_path.glob(".*tmp"))


def test_contact_sheet_without_keypoints(motion, tmp_path):
    sheet = render_contact_sheet(motion, None, tmp_path / "bare.png")
    assert set(sheet.panels) == {"3d", "timeline"}
    with pytest.raises(InputError):
        render_contact_sheet(motion, None, tmp_path / "bare.jpg")


def test_gif_animation(motion, tmp_path, monkeypatch):
    path = tmp_path / "clip.gif"
    render_animation(motion, path, step=2)
    with Image.open(path) as gif:
        assert gif.n_frames == FRAMES // 2
        first = np.asarray(gif.convert("RGB"))
    assert (first.min(axis=-1) < 200).mean() > 0.01
    monkeypatch.setattr(preview_module, "MAX_ANIMATION_FRAMES", 3)
    render_animation(motion, path)
    with Image.open(path) as gif:
        assert gif.n_frames == 3  # frames 0, 3, 6 of 8


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_mp4_animation(motion, tmp_path):
    render_animation(motion, tmp_path / "clip.mp4")
    assert (tmp_path / "clip.mp4").read_bytes()[4:8] == b"ftyp"
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]


@pytest.mark.skipif(shutil.which("ffmpeg") is not None, reason="ffmpeg is installed")
def test_mp4_without_ffmpeg_is_a_clear_error(motion, tmp_path):
    with pytest.raises(InputError, match="ffmpeg"):
        render_animation(motion, tmp_path / "clip.mp4")
    assert not list(tmp_path.iterdir())


def test_preview_command(motion, tmp_path, capsys):
    write_npz(motion, tmp_path / "clip.npz")
    write_project_json(_projected_clip(motion), tmp_path / "keypoints.json")
    main(["preview", str(tmp_path / "clip.npz"), str(tmp_path / "keypoints.json"), "-o", str(tmp_path / "sheet.png"), "--frames", "3"])
    assert Image.open(tmp_path / "sheet.png").size[0] > 500
    with pytest.raises(SystemExit) as exit_:
        main(["preview", str(tmp_path / "missing.npz"), "-o", str(tmp_path / "x.png")])
    assert exit_.value.code == 2 and "missing.npz" in capsys.readouterr().err



@pytest.mark.skipif(not default_model_path().is_file(), reason="the shipped model is not in this checkout")
@pytest.mark.slow
def test_shipped_example_contact_sheet(tmp_path):
    import torch

    from flex2anim.inference import reconstruct
    from flex2anim.model.checkpoint import load_flex_model
    from flex2anim.keypoints.load import load_keypoints

    clip = load_keypoints(EXAMPLE)
    motion = reconstruct(clip, load_flex_model(None, torch.device("cpu"))).motion
    sheet = render_contact_sheet(motion, clip, tmp_path / "example.png", frames=3)
    pixels = np.asarray(Image.open(sheet.path).convert("RGB"), dtype=np.float64) / 255.0
    for name, (left, top, right, bottom) in sheet.panels.items():
        region = pixels[top:bottom, left:right]
        assert (np.abs(region - 1.0).max(axis=-1) > 0.1).mean() > 0.01, name
        if "/" in name:
            assert _count_colour(region, SKELETON_COLOUR) > 30 and _count_colour(region, KEYPOINT_COLOUR) > 30, name

"""FlexNet: shapes, masking, view-order invariance, any T, model files."""

from __future__ import annotations

import pytest
import torch

from flex2anim.errors import InputError
from flex2anim.model import FlexNet, ModelConfig, default_model_path, load_model, model_metadata, save_model
from flex2anim.model.checkpoint import read_model_file
from flex2anim.normalize import CONFIDENCE_CHANNELS, INPUT_CHANNELS
from flex2anim.skeleton import NUM_BONES, NUM_INPUT_JOINTS, NUM_JOINTS, POINT_NAMES

TINY = ModelConfig(channels=32, encoder_channels=32, skeleton_channels=16, heads=2, fusion_blocks=1, encoder_blocks=2, view_blocks=1)


def _model(fusion: str = "attention") -> FlexNet:
    torch.manual_seed(0)
    model = FlexNet(ModelConfig(**{**TINY.to_dict(), "fusion": fusion})).eval()
    # Untrained heads start near constant outputs; randomise them so the tests see real signal.
    with torch.no_grad():
        for module in (model.rotation_encoder.rotations, model.root_encoder.rotation, model.root_encoder.depth):
            module.weight.normal_(0.0, 0.1)
        model.skeleton_encoder.out.weight.normal_(0.0, 0.1)
    return model


def _inputs(batch: int = 2, views: int = 3, frames: int = 9) -> torch.Tensor:
    return torch.randn(batch, views, frames, INPUT_CHANNELS, generator=torch.Generator().manual_seed(1))


def test_output_shapes_and_ranges() -> None:
    out = _model()(_inputs(), torch.ones(2, 3, dtype=torch.bool))
    assert out.local_rotations.shape == (2, 9, NUM_JOINTS, 3, 3)
    assert torch.allclose(out.local_rotations[:, :, 0], torch.eye(3).expand(2, 9, 3, 3))
    assert out.root_rotations.shape == (2, 3, 9, 3, 3)
    assert out.root_depth.shape == (2, 3, 9) and bool((out.root_depth > 0).all())
    assert out.bone_lengths.shape == (2, NUM_BONES) and bool((out.bone_lengths > 0).all())
    assert out.contacts.shape == (2, 9, 2) and bool(((out.contacts >= 0) & (out.contacts <= 1)).all())
    det = torch.linalg.det(out.local_rotations)
    assert torch.allclose(det, torch.ones_like(det), atol=1e-5)
    assert out.points_camera().shape == (2, 3, 9, len(POINT_NAMES), 3)
    assert torch.allclose(out.points_camera()[..., 0, :], torch.zeros(2, 3, 9, 3))
    assert out.root_positions(_inputs()).shape == (2, 3, 9, 3)


@pytest.mark.parametrize("fusion", ["attention", "conv", "mono"])
def test_masked_view_does_not_change_outputs(fusion: str) -> None:
    model = _model(fusion)
    inputs = _inputs()
    mask = torch.tensor([[True, False, True], [True, True, False]])
    changed = inputs.clone()
    changed[0, 1] = 100.0 * torch.randn_like(changed[0, 1])
    changed[1, 2] = float("nan")
    a, b = model(inputs, mask), model(changed, mask)
    for name in ("local_rotations", "bone_lengths", "contacts"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-5), name
    for name in ("root_rotations", "root_depth"):
        assert torch.allclose(getattr(a, name)[mask], getattr(b, name)[mask], atol=1e-5), name


@pytest.mark.parametrize("fusion", ["attention", "conv", "mono"])
def test_view_order_invariance(fusion: str) -> None:
    model = _model(fusion)
    inputs = _inputs(views=4)
    mask = torch.tensor([[True, True, False, True], [True, True, True, True]])
    order = torch.tensor([2, 0, 3, 1])
    a, b = model(inputs, mask), model(inputs[:, order], mask[:, order])
    for name in ("local_rotations", "bone_lengths", "contacts"):
        assert torch.allclose(getattr(a, name), getattr(b, name), atol=1e-5), name
    assert torch.allclose(a.root_rotations[:, order], b.root_rotations, atol=1e-5)
    assert torch.allclose(a.root_depth[:, order], b.root_depth, atol=1e-5)


def test_views_exchange_information() -> None:
    model = _model("attention")
    inputs = _inputs()
    mask = torch.ones(2, 3, dtype=torch.bool)
    changed = inputs.clone()
    changed[:, 2] += 1.0
    a, b = model(inputs, mask), model(changed, mask)
    assert not torch.allclose(a.root_rotations[:, 0], b.root_rotations[:, 0], atol=1e-4)


@pytest.mark.parametrize("frames", [1, 7, 64])
@pytest.mark.parametrize("views", [1, 8])
def test_any_number_of_frames_and_views(frames: int, views: int) -> None:
    out = _model()(_inputs(batch=1, views=views, frames=frames), torch.ones(1, views, dtype=torch.bool))
    assert out.local_rotations.shape == (1, frames, NUM_JOINTS, 3, 3)
    assert out.root_depth.shape == (1, views, frames)
    assert bool(torch.isfinite(out.points_camera()).all())


def test_bad_arguments_raise() -> None:
    model = _model()
    with pytest.raises(ValueError):
        model(torch.zeros(1, 2, 5, 10), torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError):
        model(_inputs(), torch.ones(2, 3))
    with pytest.raises(ValueError):
        model(_inputs(), torch.zeros(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError):
        ModelConfig(fusion="bogus")


def test_model_file_round_trip_is_weights_only(tmp_path) -> None:
    model = _model()
    path = tmp_path / "m.pt"
    save_model(path, model, metadata={"steps": 3})
    payload = torch.load(path, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in payload["state_dict"].values())
    assert isinstance(payload["config"], str)
    loaded = load_model(path)
    assert loaded.config == model.config and not loaded.training
    inputs, mask = _inputs(), torch.ones(2, 3, dtype=torch.bool)
    assert torch.equal(model(inputs, mask).local_rotations, loaded(inputs, mask).local_rotations)
    assert read_model_file(path)[2] == {"steps": 3}


def test_bad_model_files_raise_input_error(tmp_path) -> None:
    with pytest.raises(InputError):
        load_model(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model")
    with pytest.raises(InputError):
        load_model(junk)
    other = tmp_path / "other.pt"
    torch.save({"format": "something-else"}, other)
    with pytest.raises(InputError):
        load_model(other)


def test_shipped_model_loads_and_runs() -> None:
    model = load_model()
    out = model(_inputs(batch=1, views=2, frames=5), torch.ones(1, 2, dtype=torch.bool))
    assert out.local_rotations.shape == (1, 5, NUM_JOINTS, 3, 3)
    assert model_metadata()["step"] > 0
    assert default_model_path().stat().st_size < 40 * 2**20


def _frame_mask_model(fusion: str) -> FlexNet:
    torch.manual_seed(0)
    model = FlexNet(ModelConfig(**{**TINY.to_dict(), "fusion": fusion, "frame_mask": True})).eval()
    with torch.no_grad():
        for module in (model.rotation_encoder.rotations, model.root_encoder.rotation, model.root_encoder.depth):
            module.weight.normal_(0.0, 0.1)
    return model


@pytest.mark.parametrize("fusion", ["attention", "conv", "mono"])
def test_a_view_that_saw_nothing_does_not_affect_those_frames(fusion: str) -> None:
    model = _frame_mask_model(fusion)
    reach = model.receptive_field
    frames, t = 4 * reach + 8, 2 * reach + 4
    inputs = torch.randn(1, 3, frames, INPUT_CHANNELS, generator=torch.Generator().manual_seed(2))
    inputs[..., CONFIDENCE_CHANNELS] = torch.rand(1, 3, frames, NUM_INPUT_JOINTS, generator=torch.Generator().manual_seed(3))
    inputs[0, 1, t - reach:t + reach + 1, :INPUT_CHANNELS - 3] = 0.0  # view 1: no detection near t
    with_view = model(inputs, torch.ones(1, 3, dtype=torch.bool))
    without = model(inputs[:, [0, 2]], torch.ones(1, 2, dtype=torch.bool))
    for name in ("local_rotations", "contacts"):
        assert torch.allclose(getattr(with_view, name)[:, t], getattr(without, name)[:, t], atol=1e-5), name
    assert torch.allclose(with_view.root_depth[:, [0, 2], t], without.root_depth[:, :, t], atol=1e-5)
    # Elsewhere view 1 still counts, and without the option it counts at t as well.
    assert not torch.allclose(with_view.local_rotations[:, 1], without.local_rotations[:, 1], atol=1e-4)
    old = FlexNet(ModelConfig(**{**TINY.to_dict(), "fusion": fusion})).eval()
    old.load_state_dict(model.state_dict())
    old_with, old_without = old(inputs, torch.ones(1, 3, dtype=torch.bool)), old(inputs[:, [0, 2]], torch.ones(1, 2, dtype=torch.bool))
    assert not torch.allclose(old_with.local_rotations[:, t], old_without.local_rotations[:, t], atol=1e-4)


def test_frames_no_view_saw_keep_the_clip_mask() -> None:
    model = _frame_mask_model("attention")
    inputs = _inputs(batch=1, views=2, frames=9)
    inputs[0, :, 4, :INPUT_CHANNELS - 3] = 0.0  # nobody sees frame 4
    out = model(inputs, torch.ones(1, 2, dtype=torch.bool))
    assert torch.isfinite(out.local_rotations).all() and torch.isfinite(out.root_depth).all()


def test_old_model_files_keep_their_outputs() -> None:
    """Outputs of the first shipped model (``fixtures/flex_v1.pt``, shipped until model v2) saved by
    the code before issue 16 (commit 9cee518) on fixed inputs (one view sees nothing for 4 frames):
    old model files keep their behaviour."""
    from pathlib import Path

    import numpy as np

    fixtures = Path(__file__).parent / "fixtures"
    saved = np.load(fixtures / "flex_v1_outputs.npz")
    model = load_model(fixtures / "flex_v1.pt")
    assert model.config.frame_mask is False and model.fps == 30.0
    with torch.no_grad():
        out = model(torch.as_tensor(saved["inputs"]), torch.ones(saved["inputs"].shape[:2], dtype=torch.bool))
    for name in ("local_rotations", "root_rotations", "root_depth", "bone_lengths", "contacts"):
        np.testing.assert_allclose(getattr(out, name).numpy(), saved[name], atol=1e-5, err_msg=name)


def test_model_files_carry_the_training_rate(tmp_path) -> None:
    model = _model()
    save_model(tmp_path / "m.pt", model, {"fps": 25.0})
    assert load_model(tmp_path / "m.pt").fps == 25.0
    save_model(tmp_path / "old.pt", model, {})
    assert load_model(tmp_path / "old.pt").fps == 30.0

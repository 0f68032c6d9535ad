"""FLEX losses: FK matches the data, masking, adversarial gradient, a fixed batch is learnt."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flex2anim.data.clips import synthetic_clip
from flex2anim.data.dataset import FlexDataset, collate
from flex2anim.model import FlexNet, ModelConfig, rotations_to_points
from flex2anim.model.discriminator import RotationDiscriminator, joint_deltas
from flex2anim.model.losses import (
    LossWeights,
    discriminator_loss,
    generator_adversarial_loss,
    generator_losses,
    mpjpe_sums,
    root_rotation_loss,
    rotation_loss,
)
from flex2anim.skeleton import NUM_JOINTS
from flex2anim.training.synthetic import synthetic_batch

TINY = ModelConfig(channels=32, encoder_channels=32, skeleton_channels=16, heads=2, fusion_blocks=1, encoder_blocks=2, view_blocks=1)


def test_fk_of_true_rotations_gives_the_training_data_points() -> None:
    clips = [synthetic_clip(np.random.default_rng(i), frames=60, name=f"clip{i}") for i in range(2)]
    dataset = FlexDataset(clips, split="all", window=8, views=(0.0, 0.5, 0.5), epoch_length=4)
    batch = collate([dataset[i] for i in range(4)])
    points = rotations_to_points(batch["local_rotations"], batch["root_rotations"], batch["bone_lengths"])
    error, count = mpjpe_sums(points, batch["points_camera"], batch["view_mask"])
    assert error / count < 1e-3  # mm


def test_losses_ignore_masked_views() -> None:
    torch.manual_seed(0)
    model = FlexNet(TINY)
    batch = synthetic_batch(2, 3, 8, seed=1)
    batch["view_mask"] = torch.tensor([[True, True, False], [True, True, True]])
    output = model(batch["inputs"], batch["view_mask"])
    base = generator_losses(output, batch, LossWeights(), RotationDiscriminator(8))
    spoiled = dict(batch)
    for key in ("points_camera", "root_depth", "root_rotations"):
        spoiled[key] = batch[key].clone()
        spoiled[key][0, 2] = 7.0
    again = generator_losses(output, spoiled, LossWeights(), RotationDiscriminator(8))
    for name in ("position", "root_depth", "contact_velocity"):
        assert torch.allclose(base[name], again[name]), name


def test_discriminator_sees_root_per_view_and_shared_joints() -> None:
    batch = synthetic_batch(2, 3, 6, seed=2)
    deltas = joint_deltas(batch["local_rotations"], batch["root_rotations"])
    assert deltas.shape == (2, 3, NUM_JOINTS, 6, 5)
    assert torch.equal(deltas[:, 0, 1:], deltas[:, 2, 1:])
    assert not torch.allclose(deltas[:, 0, 0], deltas[:, 2, 0])
    assert RotationDiscriminator(8)(deltas).shape == (2, 3, NUM_JOINTS, 5)


def test_adversarial_term_alone_gives_the_generator_gradient() -> None:
    torch.manual_seed(0)
    model = FlexNet(TINY)
    discriminator = RotationDiscriminator(8)
    batch = synthetic_batch(2, 2, 8, seed=4)
    output = model(batch["inputs"], batch["view_mask"])
    discriminator.requires_grad_(False)
    generator_adversarial_loss(discriminator, output, batch["view_mask"]).backward()
    rotation_head = model.rotation_encoder.rotations.weight.grad
    root_head = model.root_encoder.rotation.weight.grad
    assert rotation_head is not None and float(rotation_head.abs().sum()) > 0
    assert root_head is not None and float(root_head.abs().sum()) > 0
    assert all(p.grad is None for p in discriminator.parameters())


def test_discriminator_loss_does_not_reach_the_generator() -> None:
    torch.manual_seed(0)
    model = FlexNet(TINY)
    discriminator = RotationDiscriminator(8)
    batch = synthetic_batch(2, 2, 8, seed=5)
    discriminator_loss(discriminator, model(batch["inputs"], batch["view_mask"]), batch).backward()
    assert all(p.grad is None for p in model.parameters())
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in discriminator.parameters())


@pytest.mark.slow
def test_a_few_steps_lower_the_loss_on_a_fixed_batch() -> None:
    torch.manual_seed(0)
    model = FlexNet(TINY)
    batch = synthetic_batch(4, 2, 16, seed=6)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    weights = LossWeights(adversarial=0.0)
    losses = []
    for _ in range(30):
        terms = generator_losses(model(batch["inputs"], batch["view_mask"]), batch, weights)
        optimiser.zero_grad()
        terms["total"].backward()
        optimiser.step()
        losses.append(float(terms["total"].detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_one_frame_clips_have_finite_losses() -> None:
    model = FlexNet(TINY)
    batch = synthetic_batch(2, 2, 1, seed=7)
    output = model(batch["inputs"], batch["view_mask"])
    terms = generator_losses(output, batch, LossWeights(), RotationDiscriminator(8))
    assert all(bool(torch.isfinite(v)) for v in terms.values())
    assert float(discriminator_loss(RotationDiscriminator(8), output, batch).detach()) == 0.0


def test_rotation_terms_are_zero_for_true_rotations_and_off_by_default() -> None:
    batch = synthetic_batch(2, 2, 4, seed=8)
    assert float(rotation_loss(batch["local_rotations"], batch["local_rotations"])) == 0.0
    assert float(root_rotation_loss(batch["root_rotations"], batch["root_rotations"], batch["view_mask"])) == 0.0
    output = FlexNet(TINY)(batch["inputs"], batch["view_mask"])
    assert "rotation" not in generator_losses(output, batch, LossWeights())
    terms = generator_losses(output, batch, LossWeights(rotation=1.0, root_rotation=1.0))
    assert float(terms["rotation"].detach()) > 0 and float(terms["root_rotation"].detach()) > 0

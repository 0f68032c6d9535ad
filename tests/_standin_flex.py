"""A tiny stand-in with the FLEX network's interface, for pipeline tests that must not depend on
trained weights.  Its outputs are simple functions of the inputs with a known temporal reach."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from flex2anim.normalize import LOG_SIZE_CHANNEL, POSE_CHANNELS
from flex2anim.skeleton import DEFAULT_BONE_LENGTHS, NUM_JOINTS

#: The stand-in's pretend body size over depth: depth = BODY_SPREAD / exp(log_size) (z / f').
BODY_SPREAD = 0.35


@dataclass
class StandInOutput:
    local_rotations: torch.Tensor
    root_rotations: torch.Tensor
    root_depth: torch.Tensor
    bone_lengths: torch.Tensor
    contacts: torch.Tensor


class StandInFlex(torch.nn.Module):
    """Upright root facing each camera, identity joints, depth from the 2D body size, contacts from
    a box filter of width ``2 * receptive_field + 1`` over the mean pose channels."""

    receptive_field = 5

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, ...]] = []

    def forward(self, inputs: torch.Tensor, view_mask: torch.Tensor) -> StandInOutput:
        self.calls.append(tuple(inputs.shape))
        batch, views, frames, _ = inputs.shape
        mask = view_mask[:, :, None].to(inputs.dtype)
        signal = (inputs[..., POSE_CHANNELS].mean(-1) * mask).sum(1) / mask.sum(1).clamp_min(1.0)
        width = 2 * self.receptive_field + 1
        smoothed = torch.nn.functional.avg_pool1d(signal[:, None], width, stride=1, padding=self.receptive_field,
                                                  count_include_pad=True)[:, 0]
        contacts = torch.sigmoid(40.0 * torch.stack([smoothed, -smoothed], dim=-1))
        eye = torch.eye(3, dtype=inputs.dtype, device=inputs.device)
        flip = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=inputs.dtype, device=inputs.device))
        lengths = torch.as_tensor(DEFAULT_BONE_LENGTHS, dtype=inputs.dtype, device=inputs.device)
        return StandInOutput(
            local_rotations=eye.expand(batch, frames, NUM_JOINTS, 3, 3),
            root_rotations=flip.expand(batch, views, frames, 3, 3),
            root_depth=BODY_SPREAD / torch.exp(inputs[..., LOG_SIZE_CHANNEL]),
            bone_lengths=lengths * (1.0 + 0.1 * torch.tanh(signal.mean(-1, keepdim=True))),
            contacts=contacts,
        )

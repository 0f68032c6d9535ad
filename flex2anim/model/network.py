"""The FLEX network: fusion layers, encoders and the forward-kinematics layer.

Camera frame: x right, y down, z forward (OpenCV), metres.  Root-relative points put the root
(``Hips``) at the origin but keep the root's rotation relative to the camera (paper eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch
from torch import nn

from flex2anim.kinematics import end_site_positions, forward_kinematics
from flex2anim.model.config import ModelConfig
from flex2anim.model.encoders import RootEncoder, RotationEncoder, SkeletonEncoder
from flex2anim.model.fusion import FusionLayer, frame_view_mask, masked_view_mean
from flex2anim.normalize import CENTRE_CHANNELS, CONFIDENCE_CHANNELS, DEFAULT_FOCAL, INPUT_CHANNELS, LOG_SIZE_CHANNEL
from flex2anim.rotations import sixd_to_matrix
from flex2anim.skeleton import END_SITE_PARENTS, NUM_JOINTS, PARENTS, bone_lengths_to_offsets


def rotations_to_points(
    local_rotations: torch.Tensor, root_rotations: torch.Tensor, bone_lengths: torch.Tensor
) -> torch.Tensor:
    """FK layer: root-relative camera-frame points of every view, differentiable.

    Args:
        local_rotations: ``(B, T, J, 3, 3)`` local joint rotations (joint 0 is ignored).
        root_rotations: ``(B, K, T, 3, 3)`` root rotation relative to each camera.
        bone_lengths: ``(B, NUM_BONES)`` symmetric bone lengths, metres.

    Returns:
        ``(B, K, T, J + E, 3)`` joints then end sites (``skeleton.POINT_NAMES``), metres, camera
        axes, root at the origin.
    """
    offsets = bone_lengths_to_offsets(bone_lengths)[:, None]
    eye = torch.eye(3, dtype=local_rotations.dtype, device=local_rotations.device)
    body = torch.cat([eye.expand_as(local_rotations[:, :, :1]), local_rotations[:, :, 1:]], dim=2)
    joints, global_rot = forward_kinematics(body, offsets[..., :NUM_JOINTS, :], PARENTS)
    ends = end_site_positions(joints, global_rot, END_SITE_PARENTS, offsets[..., NUM_JOINTS:, :])
    body_points = torch.cat([joints, ends], dim=-2)
    return torch.einsum("bktij,btpj->bktpi", root_rotations, body_points)


@dataclass
class FlexOutput:
    """Outputs of :meth:`FlexNet.forward` for ``B`` clips of ``K`` views and ``T`` frames.

    Attributes:
        local_rotations: ``(B, T, J, 3, 3)`` local rotations of the ``J = 21`` joints
            (``skeleton.JOINT_NAMES``), shared by all views; joint 0 (root) is the identity.
        root_rotations: ``(B, K, T, 3, 3)`` root rotation relative to each camera (x right,
            y down, z forward): ``v_camera = R @ v_root``.
        root_depth: ``(B, K, T)`` root depth over focal length, ``z / f'`` (metres per image unit).
        bone_lengths: ``(B, NUM_BONES)`` one symmetric skeleton per clip, metres.
        contacts: ``(B, T, 2)`` probability that the (left, right) foot touches the floor.
    """

    local_rotations: torch.Tensor
    root_rotations: torch.Tensor
    root_depth: torch.Tensor
    bone_lengths: torch.Tensor
    contacts: torch.Tensor

    def points_camera(self) -> torch.Tensor:
        """``(B, K, T, 26, 3)`` root-relative camera-frame points (see :func:`rotations_to_points`)."""
        return rotations_to_points(self.local_rotations, self.root_rotations, self.bone_lengths)

    def root_positions(self, inputs: torch.Tensor, focal: float | torch.Tensor = DEFAULT_FOCAL) -> torch.Tensor:
        """``(B, K, T, 3)`` camera-frame root positions, metres: ``(u, v, f') * z / f'``.

        ``inputs`` are the ``(B, K, T, INPUT_CHANNELS)`` network inputs (their context channels
        hold the root's 2D centre ``(u, v)`` in image units); ``focal`` is ``f'`` in image units,
        a number or a tensor broadcast against ``(B, K, T)``.
        """
        focal = torch.as_tensor(focal, dtype=self.root_depth.dtype, device=self.root_depth.device)
        focal = focal.expand_as(self.root_depth)
        uvf = torch.cat([inputs[..., CENTRE_CHANNELS].to(self.root_depth.dtype), focal[..., None]], dim=-1)
        return uvf * self.root_depth[..., None]

    def detach(self) -> "FlexOutput":
        """A copy whose tensors are detached from the autograd graph."""
        return FlexOutput(**{f.name: getattr(self, f.name).detach() for f in fields(self)})


class FlexNet(nn.Module):
    """FLEX: multi-view 2D keypoint sequences to one motion (rotations + skeleton) and per-view roots.

    ``forward(inputs (B, K, T, 60), view_mask (B, K) bool) -> FlexOutput`` for any ``K >= 1`` and
    ``T >= 1``.  The shared outputs do not depend on the order of views and per-view outputs follow
    it; masked views (``False``) do not influence any output (their own per-view outputs are
    meaningless).  With ``config.frame_mask`` the views are also weighed per frame: a view with
    no detected joint in a frame is left out of that frame's cross-view attention and pooling.  The discriminators of the adversarial loss live in
    :class:`flex2anim.model.discriminator.RotationDiscriminator`, outside this module.
    """

    #: The frame rate the network was trained at (set from the model file by ``load_model``).
    fps: float = 30.0

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        c = self.config
        self.fuse_q = FusionLayer(INPUT_CHANNELS, c.channels, c.fusion_blocks, c.heads, c.kernel_size, c.fusion, c.dropout)
        self.fuse_s = FusionLayer(INPUT_CHANNELS, c.skeleton_channels, 1, c.heads, c.kernel_size, c.fusion, c.dropout)
        self.rotation_encoder = RotationEncoder(c.channels, c.encoder_channels, c.encoder_blocks, c.kernel_size, c.dropout)
        self.root_encoder = RootEncoder(c.channels, c.view_blocks, c.kernel_size, c.dropout)
        self.skeleton_encoder = SkeletonEncoder(c.skeleton_channels, 2, c.kernel_size, c.dropout)

    def forward(self, inputs: torch.Tensor, view_mask: torch.Tensor) -> FlexOutput:
        if inputs.dim() != 4 or inputs.shape[-1] != INPUT_CHANNELS:
            raise ValueError(f"inputs must be (B, K, T, {INPUT_CHANNELS}), got {tuple(inputs.shape)}")
        batch, views, frames, _ = inputs.shape
        if view_mask.shape != (batch, views) or view_mask.dtype != torch.bool:
            raise ValueError(f"view_mask must be a ({batch}, {views}) bool tensor, got {view_mask.dtype} {tuple(view_mask.shape)}")
        if not bool(view_mask.any(1).all()):
            raise ValueError("every clip needs at least one view with view_mask True")
        x = inputs.masked_fill(~view_mask[:, :, None, None], 0.0).transpose(2, 3)
        mask = view_mask
        if self.config.frame_mask:
            mask = frame_view_mask(view_mask, (x[:, :, CONFIDENCE_CHANNELS] > 0).any(2))
        q_view, q_pooled = self.fuse_q(x, mask)
        s_view, s_pooled = self.fuse_s(x, mask)

        if q_pooled is None:  # "mono": encode every view alone and average the shared outputs
            sixd, logits = self.rotation_encoder(q_view.flatten(0, 1))
            sixd = masked_view_mean(sixd.reshape(batch, views, frames, -1, 6), mask)
            logits = masked_view_mean(logits.reshape(batch, views, frames, 2), mask)
            clip = self.skeleton_encoder.clip_features(s_view.flatten(0, 1)).reshape(batch, views, -1)
            lengths = self.skeleton_encoder.lengths_from_features(masked_view_mean(clip, view_mask))
            shared = q_view
        else:
            sixd, logits = self.rotation_encoder(q_pooled)
            lengths = self.skeleton_encoder(s_pooled)
            shared = q_pooled[:, None].expand_as(q_view)

        root_sixd, log_depth = self.root_encoder(
            q_view.flatten(0, 1), shared.flatten(0, 1), x[:, :, LOG_SIZE_CHANNEL].flatten(0, 1)
        )
        body = sixd_to_matrix(sixd.float())
        eye = torch.eye(3, dtype=body.dtype, device=body.device).expand(batch, frames, 1, 3, 3)
        return FlexOutput(
            local_rotations=torch.cat([eye, body], dim=2),
            root_rotations=sixd_to_matrix(root_sixd.float()).reshape(batch, views, frames, 3, 3),
            root_depth=torch.exp(log_depth.float()).reshape(batch, views, frames),
            bone_lengths=lengths.float(),
            contacts=torch.sigmoid(logits.float()),
        )

    @property
    def receptive_field(self) -> int:
        """Frames of context on each side that a per-frame output depends on (bone lengths: all)."""
        c = self.config
        half = c.kernel_size // 2
        fusion = half * (2**c.fusion_blocks - 1)
        return fusion + half * max(2**c.encoder_blocks - 1, 2**c.view_blocks - 1)

    def num_parameters(self) -> int:
        """Number of trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

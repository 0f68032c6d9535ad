"""Hyper-parameters of the FLEX network, a JSON-able dataclass stored in every checkpoint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

FUSION_TYPES = ("attention", "conv", "mono")


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of :class:`flex2anim.model.FlexNet`.

    Attributes:
        channels: per-view feature width of the rotation branch (F_Q and the root head).
        encoder_channels: width of the shared, view-agnostic encoder E_Q.
        skeleton_channels: feature width of the skeleton branch (F_S and E_S).
        heads: attention heads of the cross-view attention (must divide both widths).
        fusion_blocks: multi-view conv + cross-view attention blocks in F_Q (F_S uses one).
        encoder_blocks: residual dilated temporal conv blocks in E_Q (dilations 1, 2, 4, ...).
        view_blocks: residual temporal conv blocks of the per-view root head.
        kernel_size: temporal kernel size of every convolution (odd, 'same' padding).
        fusion: ``"attention"`` (multi-view conv + cross-view attention, the paper's F_Q/F_S),
            ``"conv"`` (multi-view conv with mean pooling, no attention) or ``"mono"``
            (no fusion: every view is encoded alone and the shared outputs are averaged over views).
        discriminator_channels: width of each per-joint discriminator D_j.
        dropout: dropout probability inside the temporal blocks.
        frame_mask: weigh views per frame: a view that detected nothing in a frame (all input
            confidences 0) is neither attended to nor pooled in that frame.  ``False`` (the
            value of model files written before this option) masks whole views only.
    """

    channels: int = 128
    encoder_channels: int = 256
    skeleton_channels: int = 64
    heads: int = 4
    fusion_blocks: int = 2
    encoder_blocks: int = 4
    view_blocks: int = 1
    kernel_size: int = 3
    fusion: str = "attention"
    discriminator_channels: int = 16
    dropout: float = 0.0
    frame_mask: bool = False

    def __post_init__(self) -> None:
        if self.fusion not in FUSION_TYPES:
            raise ValueError(f"fusion must be one of {FUSION_TYPES}, got {self.fusion!r}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd and positive, got {self.kernel_size}")
        for name in ("channels", "skeleton_channels"):
            if getattr(self, name) % self.heads:
                raise ValueError(f"{name} ({getattr(self, name)}) must be divisible by heads ({self.heads})")
        sizes = (self.channels, self.encoder_channels, self.skeleton_channels, self.fusion_blocks, self.encoder_blocks)
        if min(sizes) < 1:
            raise ValueError("channels, encoder_channels, skeleton_channels, fusion_blocks, encoder_blocks must be >= 1")
        if self.view_blocks < 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError("view_blocks must be >= 0 and dropout in [0, 1)")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict of every field."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "ModelConfig":
        """Build from a dict; unknown keys raise ``ValueError``."""
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {sorted(unknown)}")
        return cls(**values)

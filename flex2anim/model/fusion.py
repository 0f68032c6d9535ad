"""Fusion layers F_Q and F_S: multi-view temporal convolution and attention across views.

Feature tensors are ``(B, K, C, T)``: batch, views, channels, frames.  Every operation is either
per view with weights shared across views (temporal convolutions) or a masked, symmetric
function over the views (attention without positional encoding, masked pooling), so the
fused features do not depend on the order of the views, and a view whose ``view_mask`` entry
is ``False`` has no influence on any other view or on the pooled features.

A mask is ``(B, K)`` (per clip) or ``(B, K, T)`` (per frame, :func:`frame_view_mask`): a view
masked at frame ``t`` is neither attended to nor pooled at ``t`` (it still attends to the others).
Every frame needs at least one True view.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def channel_layer_norm(x: torch.Tensor, norm: nn.LayerNorm) -> torch.Tensor:
    """Apply ``norm`` over the channel axis (-2) of ``(..., C, T)`` features, per frame."""
    return norm(x.transpose(-1, -2)).transpose(-1, -2)


class TemporalBlock(nn.Module):
    """Residual pre-norm block: dilated 'same' temporal conv, GELU, 1x1 conv.

    Input and output ``(N, C, T)`` for any ``T >= 1``.
    """

    def __init__(self, channels: int, kernel_size: int = 3, dilation: int = 1, dropout: float = 0.0) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.conv = nn.Conv1d(channels, channels, kernel_size, dilation=dilation, padding=dilation * (kernel_size // 2))
        self.mix = nn.Conv1d(channels, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.conv(channel_layer_norm(x, self.norm))
        return x + self.dropout(self.mix(F.gelu(h)))


class CrossViewAttention(nn.Module):
    """Pre-norm residual multi-head attention whose tokens are the views of one frame.

    No positional encoding over views (permutation-equivariant); masked views are never attended.
    """

    def __init__(self, channels: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.attention = nn.MultiheadAttention(channels, heads, batch_first=True)

    def forward(self, x: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
        """``x (B, K, C, T)``, ``view_mask (B, K)`` or ``(B, K, T)`` bool -> ``(B, K, C, T)``."""
        batch, views, channels, frames = x.shape
        tokens = x.permute(0, 3, 1, 2).reshape(batch * frames, views, channels)
        if view_mask.dim() == 3:
            ignore = (~view_mask).permute(0, 2, 1).reshape(batch * frames, views)
        else:
            ignore = (~view_mask).repeat_interleave(frames, dim=0)
        normed = self.norm(tokens)
        attended, _ = self.attention(normed, normed, normed, key_padding_mask=ignore, need_weights=False)
        attended = attended.reshape(batch, frames, views, channels).permute(0, 2, 3, 1)
        return x + attended


def frame_view_mask(view_mask: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
    """``(B, K, T)`` per-frame view mask: ``view_mask (B, K)`` and ``seen (B, K, T)``, except in
    frames that no view of the clip saw, which keep ``view_mask`` (nothing better to weigh)."""
    frames = view_mask[:, :, None] & seen
    return torch.where(frames.any(1, keepdim=True), frames, view_mask[:, :, None].expand_as(frames))


def _frame_mask(view_mask: torch.Tensor, frames: int) -> torch.Tensor:
    """A ``(B, K)`` or ``(B, K, T)`` mask as ``(B, K, T)``."""
    return view_mask if view_mask.dim() == 3 else view_mask[:, :, None].expand(-1, -1, frames)


def masked_view_mean(x: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``(B, K, ...)`` over the views where ``view_mask`` is True -> ``(B, ...)``.

    ``view_mask`` is ``(B, K)``, or ``(B, K, T)`` for ``x (B, K, T, ...)`` (per frame)."""
    weight = view_mask.to(x.dtype).reshape(view_mask.shape + (1,) * (x.dim() - view_mask.dim()))
    return (x * weight).sum(1) / weight.sum(1).clamp_min(1.0)


class ViewPooling(nn.Module):
    """Masked pooling over views: softmax attention weights per frame, or the plain mean."""

    def __init__(self, channels: int, attention: bool) -> None:
        super().__init__()
        self.score = nn.Conv1d(channels, 1, 1) if attention else None

    def forward(self, x: torch.Tensor, view_mask: torch.Tensor) -> torch.Tensor:
        """``x (B, K, C, T)``, ``view_mask (B, K)`` or ``(B, K, T)`` -> view-agnostic ``(B, C, T)``."""
        batch, views, channels, frames = x.shape
        mask = _frame_mask(view_mask, frames)
        if self.score is None:
            return masked_view_mean(x.transpose(2, 3), mask).transpose(1, 2)
        logits = self.score(x.reshape(batch * views, channels, frames)).reshape(batch, views, 1, frames)
        logits = logits.masked_fill(~mask[:, :, None], float("-inf"))
        return (torch.softmax(logits, dim=1) * x).sum(1)


class FusionLayer(nn.Module):
    """F_Q / F_S: per-view input projection, then blocks of multi-view conv (+ cross-view attention).

    ``fusion``: ``"attention"`` (the paper's layer), ``"conv"`` (no attention, mean pooling) or
    ``"mono"`` (no cross-view exchange at all; pooling is left to the caller).
    """

    def __init__(
        self,
        in_channels: int,
        channels: int,
        blocks: int,
        heads: int,
        kernel_size: int,
        fusion: str,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        self.project = nn.Conv1d(in_channels, channels, 1)
        self.convs = nn.ModuleList(
            TemporalBlock(channels, kernel_size, dilation=2**i, dropout=dropout) for i in range(blocks)
        )
        self.attentions = nn.ModuleList(
            CrossViewAttention(channels, heads) for _ in range(blocks if fusion == "attention" else 0)
        )
        self.pool = None if fusion == "mono" else ViewPooling(channels, attention=fusion == "attention")

    def forward(self, inputs: torch.Tensor, view_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Fuse views.

        Args:
            inputs: ``(B, K, C_in, T)`` per-view features.
            view_mask: ``(B, K)`` or per frame ``(B, K, T)`` bool, at least one True per clip
                (and frame).

        Returns:
            ``(per_view (B, K, C, T), pooled (B, C, T) or None for "mono")``.
        """
        batch, views, _, frames = inputs.shape
        x = self.project(inputs.reshape(batch * views, -1, frames))
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if self.attentions:
                x = self.attentions[i](x.reshape(batch, views, -1, frames), view_mask).reshape(batch * views, -1, frames)
        per_view = x.reshape(batch, views, -1, frames)
        pooled = None if self.pool is None else self.pool(per_view, view_mask)
        return per_view, pooled

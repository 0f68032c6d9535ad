"""numpy/torch dispatch without importing torch: light commands start without it (about 2.5 s)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch
    from typing_extensions import TypeIs


def is_tensor(x: Any) -> TypeIs[torch.Tensor]:
    """True when ``x`` is a torch tensor; never imports torch (a tensor implies it is imported)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def tensor_to_numpy(x: torch.Tensor) -> np.ndarray:
    """A float64 numpy copy of a tensor, detached and on the CPU."""
    return x.detach().double().cpu().numpy()

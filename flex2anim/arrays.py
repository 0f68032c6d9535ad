"""numpy/torch dispatch without importing torch: light commands start without it (about 2.5 s)."""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch
    from typing_extensions import TypeIs


def is_tensor(x: Any) -> TypeIs[torch.Tensor]:
    """True when ``x`` is a torch tensor; never imports torch (a tensor implies it is imported)."""
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)

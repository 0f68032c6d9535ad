"""Weights-only model files: a dict of tensors plus a JSON config, never pickled code.

A model file is ``torch.save({"format", "version", "config", "metadata", "state_dict"})`` where
``config`` and ``metadata`` are JSON strings and ``state_dict`` maps names to tensors; it is read
with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.model.config import ModelConfig
from flex2anim.model.network import FlexNet

MODEL_FORMAT = "flex2anim-model"
MODEL_VERSION = 1
#: The model shipped inside the package (``flex2anim/models/``).
DEFAULT_MODEL_NAME = "flex_default.pt"


def default_model_path() -> Path:
    """Path of the shipped model file (it may be missing in a source checkout without weights)."""
    return Path(str(resources.files("flex2anim") / "models" / DEFAULT_MODEL_NAME))


def save_model(path: str | Path, model: FlexNet, metadata: dict[str, Any] | None = None) -> None:
    """Write ``model``'s weights and config (plus JSON-able ``metadata``) atomically to ``path``."""
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in model.state_dict().items()}
    payload = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "config": json.dumps(model.config.to_dict()),
        "metadata": json.dumps(metadata or {}),
        "state_dict": state,
    }
    with atomic_write(path, "wb") as handle:
        torch.save(payload, handle)


def read_model_file(path: str | Path) -> tuple[ModelConfig, dict[str, torch.Tensor], dict[str, Any]]:
    """``(config, state_dict, metadata)`` of a model file, loaded weights-only.

    Raises:
        InputError: the file is missing or not a flex2anim model file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("model file not found", path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for corrupt or unsafe files
        raise InputError(f"not a readable weights-only model file ({type(error).__name__})", path) from error
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise InputError(f"not a {MODEL_FORMAT} file", path)
    if payload.get("version") != MODEL_VERSION:
        raise InputError(f"unsupported model file version {payload.get('version')!r}", path)
    try:
        config = ModelConfig.from_dict(json.loads(payload["config"]))
    except (ValueError, TypeError) as error:
        raise InputError(f"bad model config: {error}", path) from error
    return config, payload["state_dict"], json.loads(payload.get("metadata", "{}"))


def load_model(path: str | Path | None = None, device: str | torch.device = "cpu") -> FlexNet:
    """A :class:`FlexNet` in eval mode from a model file (``None``: the shipped default model), its
    ``fps`` attribute set to the training frame rate from the metadata (``FlexNet.fps``, 30, when absent: the shipped model)."""
    config, state, metadata = read_model_file(default_model_path() if path is None else path)
    model = FlexNet(config)
    model.fps = float(metadata.get("fps", FlexNet.fps))
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        raise InputError(f"weights do not match the model config: {error}", path or default_model_path()) from error
    return model.to(device).eval()


def load_flex_model(path: str | Path | None, device: torch.device) -> torch.nn.Module:
    """The trained network in eval mode on ``device``; ``path=None`` = the shipped default model."""
    if path is not None and not Path(path).is_file():
        raise InputError("model file not found", path)
    return load_model(None if path is None else str(path), device=str(device)).eval()


def model_metadata(path: str | Path | None = None) -> dict[str, Any]:
    """The JSON metadata stored in a model file (``None``: the shipped model)."""
    return read_model_file(default_model_path() if path is None else path)[2]

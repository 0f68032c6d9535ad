"""Training configuration: one dataclass, read from TOML/JSON and overridden from the command line.

A config file holds the top-level fields and the tables ``[model]`` (:class:`ModelConfig`) and
``[loss]`` (:class:`LossWeights`).  Overrides are ``key=value`` strings with dotted keys for the
tables (``model.channels=128``, ``loss.adversarial=0.5``, ``lr=3e-4``); values are parsed as JSON
when possible (numbers, booleans, lists), else kept as strings.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from flex2anim.errors import InputError
from flex2anim.model.config import ModelConfig
from flex2anim.model.losses import LossWeights

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

DEVICES = ("auto", "cpu", "cuda")
#: Held-out subjects: CMU subject 14 (cmu_daz), ReActIdle subject 003; Bandai by name hash.
DEFAULT_VAL_HOLDOUT: dict[str, list[str]] = {"cmu_daz": ["^14_"], "reactidle": ["^003_"]}


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run.

    Attributes:
        model: network sizes.
        loss: loss weights (paper eq. 9).
        window: frames per training sample.
        views: probabilities of K = 1, 2, ... virtual views per sample (normalised).
        noise: detector-noise level of the training samples (0 = exact 2D).
        moving: probability that a virtual camera moves.
        fps_jitter: relative random change of the sample frame rate.
        fps: the frame rate the network is trained at (stored in the model files; inference
            resamples clips to it).
        val_fraction: fraction of clips held out for validation (by name hash) in sources
            without ``val_holdout`` patterns.
        val_holdout: per data source (the ``--data`` folder's name), regular expressions of
            the clip file names held out for validation (whole subjects: ``"^14_"`` is CMU
            subject 14).
        val_samples: validation samples per validation set (per source: 4 views clean and
            noisy, 1 view noisy).
        init_from: a model file whose weights start the run (fine-tuning); empty = random.
        epochs: number of epochs (each ``steps_per_epoch`` optimiser steps; validation and a
            checkpoint at each epoch end).
        steps_per_epoch: optimiser steps per epoch.
        steps: stop after this many steps in total, whatever ``epochs`` says (0 = ``epochs *
            steps_per_epoch``); also the horizon of the learning-rate schedule.
        max_time: stop after this many seconds of wall time in this process (0 = no limit).
        batch_size: samples per step and process.
        lr: peak learning rate of the generator (AdamW).
        discriminator_lr: learning rate of the discriminators (AdamW).
        weight_decay: AdamW weight decay.
        warmup_steps: linear learning-rate warm-up, then cosine decay to ``min_lr_factor * lr``.
        min_lr_factor: final learning rate as a fraction of ``lr``.
        grad_clip: gradient-norm clip of both networks (0 = off).
        seed: seed of the weights, the samples and the data order.
        device: ``auto`` (CUDA when available), ``cpu`` or ``cuda``.
        workers: data-loader worker processes (0 = in the training process).
        threads: torch CPU threads (0 = torch's default).
        amp: mixed precision (bf16, or fp16 with a gradient scaler) on CUDA; ignored on CPU.
        checkpoint_every: steps between checkpoints (also written at each epoch end).
        checkpoint_minutes: minutes between checkpoints (whichever of the two comes first).
        log_every: steps between training-metric lines in ``metrics.jsonl``.
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossWeights = field(default_factory=LossWeights)
    window: int = 64
    views: tuple[float, ...] = (0.05, 0.10, 0.15, 0.70)
    noise: float = 1.0
    moving: float = 0.5
    fps_jitter: float = 0.2
    fps: float = 30.0
    val_fraction: float = 0.05
    val_holdout: dict[str, list[str]] = field(default_factory=lambda: dict(DEFAULT_VAL_HOLDOUT))
    val_samples: int = 64
    init_from: str = ""
    epochs: int = 10
    steps_per_epoch: int = 250
    steps: int = 0
    max_time: float = 0.0
    batch_size: int = 8
    lr: float = 1e-3
    discriminator_lr: float = 1e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    min_lr_factor: float = 0.05
    grad_clip: float = 1.0
    seed: int = 0
    device: str = "auto"
    workers: int = 0
    threads: int = 0
    amp: bool = True
    checkpoint_every: int = 500
    checkpoint_minutes: float = 5.0
    log_every: int = 10

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {self.device!r}")
        if self.window < 2 or self.batch_size < 1 or self.epochs < 1 or self.steps_per_epoch < 1:
            raise ValueError("window must be >= 2 and batch_size, epochs, steps_per_epoch >= 1")
        if self.steps < 0 or self.max_time < 0 or self.workers < 0 or self.threads < 0:
            raise ValueError("steps, max_time, workers and threads must be >= 0")
        if not self.views or min(self.views) < 0 or sum(self.views) <= 0:
            raise ValueError(f"views must be non-negative probabilities with a positive sum, got {self.views}")
        if self.lr <= 0 or self.discriminator_lr <= 0 or self.val_samples < 1 or self.fps <= 0:
            raise ValueError("learning rates, fps and val_samples must be positive")
        if not isinstance(self.val_holdout, dict) or not all(
            isinstance(v, list) and all(isinstance(x, str) for x in v) for v in self.val_holdout.values()
        ):
            raise ValueError(f"val_holdout must map source names to lists of patterns, got {self.val_holdout!r}")

    @property
    def total_steps(self) -> int:
        """The number of optimiser steps of the whole run."""
        return self.steps or self.epochs * self.steps_per_epoch

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able nested dict."""
        out = dataclasses.asdict(self)
        out["views"] = list(self.views)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "TrainConfig":
        """Build from a nested dict (unknown keys raise ``ValueError``)."""
        values = dict(values)
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown config keys: {sorted(unknown)}")
        if "model" in values:
            values["model"] = ModelConfig.from_dict(dict(values["model"]))
        if "loss" in values:
            loss_keys = {f.name for f in fields(LossWeights)}
            bad = set(values["loss"]) - loss_keys
            if bad:
                raise ValueError(f"unknown loss keys: {sorted(bad)}")
            values["loss"] = LossWeights(**values["loss"])
        if "views" in values:
            views = values["views"]
            values["views"] = tuple(float(v) for v in (views if isinstance(views, (list, tuple)) else [views]))
        return cls(**values)


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def apply_overrides(values: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """A copy of the nested config dict with ``key=value`` overrides applied (dotted keys)."""
    out = json.loads(json.dumps(values))
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override must be key=value, got {item!r}")
        *tables, name = key.strip().split(".")
        target = out
        for table in tables:
            target = target.setdefault(table, {})
            if not isinstance(target, dict):
                raise ValueError(f"{key!r}: {table!r} is not a table")
        target[name] = _parse_value(text.strip())
    return out


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The nested dict of a ``.toml`` or ``.json`` config file.

    Raises:
        InputError: missing, unreadable or malformed file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("config file not found", path)
    try:
        if path.suffix.lower() == ".toml":
            with path.open("rb") as handle:
                return tomllib.load(handle)
        if path.suffix.lower() == ".json":
            values = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(values, dict):
                raise ValueError("the top level must be an object")
            return values
    except (tomllib.TOMLDecodeError, ValueError, UnicodeDecodeError) as error:
        raise InputError(f"bad config file: {error}", path) from error
    raise InputError("config file must end in .toml or .json", path)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """Defaults, then the file at ``path`` (if any), then ``overrides``.

    Raises:
        InputError: a bad file, key or value.
    """
    values = TrainConfig().to_dict()
    if path is not None:
        values = _merge(values, read_config_file(path))
    try:
        return TrainConfig.from_dict(apply_overrides(values, overrides or []))
    except (TypeError, ValueError) as error:
        raise InputError(f"bad training config: {error}", str(path or "--set")) from error


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out

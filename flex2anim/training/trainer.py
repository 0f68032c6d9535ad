"""The FLEX training loop: generator and discriminator steps, validation, checkpoints, resume.

Run folder layout (written by rank 0 only, every file atomically):

* ``config.json`` - the :class:`TrainConfig` of the run;
* ``metrics.jsonl`` - one JSON record per line: ``split: "train"`` (losses, lr, samples/s) every
  ``log_every`` steps and ``split: "val"`` (MPJPE in mm) at every epoch end;
* ``checkpoint.pt`` - the full training state (weights, optimisers, step, RNG), weights-only;
* ``model_last.pt`` / ``model_best.pt`` - model files (:func:`flex2anim.model.save_model`), the
  best by validation MPJPE on noisy 2D (4 views; the mean over the sources when there are
  several), with the training frame rate ``fps`` and that validation record in the metadata;
  a run started from ``init_from`` validates those weights first (step 0), so ``model_best.pt``
  only changes when training beats them;
* ``learning_curve.png``.

Learning rate: linear warm-up over ``warmup_steps``, then cosine decay to ``min_lr_factor * lr``;
the schedule's progress is the larger of ``step / total_steps`` and the fraction of ``max_time``
used, so a time-limited run still ends on a low learning rate.
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from flex2anim.atomic import atomic_write
from flex2anim.errors import InputError
from flex2anim.model.checkpoint import read_model_file, save_model
from flex2anim.model.discriminator import RotationDiscriminator
from flex2anim.model.losses import (
    acceleration_error_sums,
    discriminator_loss,
    generator_losses,
    mpjpe_sums,
)
from flex2anim.model.network import FlexNet
from flex2anim.training.config import TrainConfig
from flex2anim.training.curves import plot_learning_curve
from flex2anim.training.distributed import DistributedContext, any_rank, barrier

CHECKPOINT_FORMAT = "flex2anim-train-state"
_MODEL_KEYS = ("inputs", "view_mask", "bone_lengths", "local_rotations", "root_rotations", "root_depth",
               "points_camera", "contacts")

Batch = dict[str, torch.Tensor]


@dataclass
class TrainState:
    """Progress counters saved in a checkpoint."""

    step: int = 0
    epoch: int = 0
    step_in_epoch: int = 0
    elapsed: float = 0.0
    best_mpjpe: float = math.inf


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`fit`.

    Attributes:
        step: optimiser steps done in total.
        epoch: epochs completed.
        elapsed: training wall time in seconds, all sessions of the run together.
        best_mpjpe: best validation MPJPE (mm, noisy 2D, 4 views), ``inf`` if never validated.
        last_metrics: the last validation record (empty if none).
        rank: the process's data-parallel rank (0 in a single process).
    """

    step: int
    epoch: int
    elapsed: float
    best_mpjpe: float
    last_metrics: dict
    rank: int = 0


def learning_rate_factor(step: int, time_fraction: float, config: TrainConfig) -> float:
    """Multiplier of the base learning rate at ``step`` (see the module doc)."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    span = max(config.total_steps - config.warmup_steps, 1)
    progress = min(max((step - config.warmup_steps) / span, time_fraction, 0.0), 1.0)
    low = config.min_lr_factor
    return low + (1.0 - low) * 0.5 * (1.0 + math.cos(math.pi * progress))


def _to_device(batch: Batch, device: torch.device) -> Batch:
    return {key: batch[key].to(device, non_blocking=True) for key in _MODEL_KEYS}


def _unwrap(module: nn.Module) -> nn.Module:
    return module.module if isinstance(module, DistributedDataParallel) else module


def _autocast_dtype(device: torch.device, config: TrainConfig) -> torch.dtype | None:
    if not config.amp or device.type != "cuda":
        return None
    return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16


class Trainer:
    """Owns the networks, optimisers and counters of one run; see :func:`fit`."""

    def __init__(self, config: TrainConfig, run_dir: str | Path, context: DistributedContext) -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.context = context
        device = context.device
        torch.manual_seed(config.seed)
        self.generator = FlexNet(config.model).to(device)
        self.discriminator = RotationDiscriminator(config.model.discriminator_channels).to(device)
        if context.distributed:
            ids = [device.index] if device.type == "cuda" else None
            self.generator = DistributedDataParallel(self.generator, device_ids=ids)
            self.discriminator = DistributedDataParallel(self.discriminator, device_ids=ids)
        self.opt_g = torch.optim.AdamW(self.generator.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.opt_d = torch.optim.AdamW(
            self.discriminator.parameters(), lr=config.discriminator_lr, betas=(0.5, 0.999)
        )
        self.amp_dtype = _autocast_dtype(device, config)
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)
        self.state = TrainState()
        self.records: list[dict] = []
        self.best_record: dict = {}

    def initialise_from(self, path: str | Path) -> None:
        """Load the generator's weights from a model file (the architecture must match).

        Raises:
            InputError: an unreadable file or weights of another architecture.
        """
        _, weights, _ = read_model_file(path)
        try:
            _unwrap(self.generator).load_state_dict(weights)
        except RuntimeError as error:
            raise InputError(f"weights do not fit this run's model config: {error}", path) from error

    # ----------------------------------------------------------------- steps
    def set_learning_rates(self, time_fraction: float) -> float:
        """Set both optimisers' learning rates for the current step; returns the generator's."""
        factor = learning_rate_factor(self.state.step, time_fraction, self.config)
        for group in self.opt_g.param_groups:
            group["lr"] = self.config.lr * factor
        for group in self.opt_d.param_groups:
            group["lr"] = self.config.discriminator_lr * factor
        return self.config.lr * factor

    def train_step(self, batch: Batch) -> dict[str, float]:
        """One generator step (adversarial gradient through frozen D) then one discriminator step."""
        config = self.config
        self.generator.train()
        self.discriminator.train()
        with torch.autocast(self.context.device.type, dtype=self.amp_dtype or torch.float32, enabled=self.amp_dtype is not None):
            output = self.generator(batch["inputs"], batch["view_mask"])
        discriminator = _unwrap(self.discriminator)
        discriminator.requires_grad_(False)
        terms = generator_losses(output, batch, config.loss, discriminator)
        discriminator.requires_grad_(True)
        self.opt_g.zero_grad(set_to_none=True)
        self.scaler.scale(terms["total"]).backward()
        self.scaler.unscale_(self.opt_g)
        if config.grad_clip > 0:
            nn.utils.clip_grad_norm_(self.generator.parameters(), config.grad_clip)
        self.scaler.step(self.opt_g)
        self.scaler.update()

        values = {name: float(value.detach()) for name, value in terms.items()}
        if config.loss.adversarial > 0:
            d_loss = discriminator_loss(self.discriminator, output, batch)
            self.opt_d.zero_grad(set_to_none=True)
            d_loss.backward()
            if config.grad_clip > 0:
                nn.utils.clip_grad_norm_(self.discriminator.parameters(), config.grad_clip)
            self.opt_d.step()
            values["discriminator"] = float(d_loss.detach())
        return values

    # ------------------------------------------------------------ validation
    @torch.no_grad()
    def evaluate(self, batches: Sequence[Batch]) -> dict[str, float]:
        """MPJPE and acceleration error (mm, mm/frame^2) of the generator on ``batches``."""
        model = _unwrap(self.generator)
        model.eval()
        sums = np.zeros(4)
        for batch in batches:
            batch = _to_device(batch, self.context.device)
            with torch.autocast(self.context.device.type, dtype=self.amp_dtype or torch.float32, enabled=self.amp_dtype is not None):
                output = model(batch["inputs"], batch["view_mask"])
            points = output.points_camera()
            error, count = mpjpe_sums(points, batch["points_camera"], batch["view_mask"])
            acc, acc_count = acceleration_error_sums(points, batch["points_camera"], batch["view_mask"])
            sums += (error, count, acc, acc_count)
        return {"mpjpe": sums[0] / max(sums[1], 1), "accel": sums[2] / max(sums[3], 1)}

    def validate(self, val_sets: dict[str, Sequence[Batch]]) -> dict:
        """A validation record ``{"split": "val", "mpjpe_<name>": mm, "accel_<name>": mm/frame^2}``;
        with per-source sets (``<source>_clean``, ``<source>_noisy``) also ``mpjpe_clean`` and
        ``mpjpe_noisy``, their means over the sources."""
        record: dict = {"split": "val", "step": self.state.step, "epoch": self.state.epoch}
        for name, batches in val_sets.items():
            metrics = self.evaluate(batches)
            record[f"mpjpe_{name}"] = round(float(metrics["mpjpe"]), 3)
            record[f"accel_{name}"] = round(float(metrics["accel"]), 4)
        for kind in ("clean", "noisy"):
            values = [v for k, v in record.items() if k.startswith("mpjpe_") and k.endswith(f"_{kind}")]
            if f"mpjpe_{kind}" not in record and values:
                record[f"mpjpe_{kind}"] = round(float(np.mean(values)), 3)
        return record

    # ----------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """The full training state (tensors, numbers and JSON strings only)."""
        cuda_states = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else []
        return {
            "format": CHECKPOINT_FORMAT,
            "config": json.dumps(self.config.to_dict()),
            "generator": _unwrap(self.generator).state_dict(),
            "discriminator": _unwrap(self.discriminator).state_dict(),
            "opt_g": self.opt_g.state_dict(),
            "opt_d": self.opt_d.state_dict(),
            "scaler": self.scaler.state_dict(),
            "counters": json.dumps({**self.state.__dict__, "best_mpjpe": _json_float(self.state.best_mpjpe)}),
            "rng_torch": torch.get_rng_state(),
            "rng_cuda": cuda_states,
            "rng_numpy": json.dumps(np.random.get_state(legacy=False), default=_json_default),
            "rng_python": json.dumps(random.getstate()),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output (the model config must match)."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a flex2anim training checkpoint")
        saved = TrainConfig.from_dict(json.loads(state["config"]))
        if saved.model != self.config.model:
            raise ValueError("the checkpoint's model config differs from this run's")
        _unwrap(self.generator).load_state_dict(state["generator"])
        _unwrap(self.discriminator).load_state_dict(state["discriminator"])
        self.opt_g.load_state_dict(state["opt_g"])
        self.opt_d.load_state_dict(state["opt_d"])
        self.scaler.load_state_dict(state["scaler"])
        counters = json.loads(state["counters"])
        counters["best_mpjpe"] = float(counters["best_mpjpe"])
        self.state = TrainState(**counters)
        torch.set_rng_state(state["rng_torch"])
        if state["rng_cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["rng_cuda"])
        numpy_state = json.loads(state["rng_numpy"])
        numpy_state["state"]["key"] = np.asarray(numpy_state["state"]["key"], dtype=np.uint32)
        np.random.set_state(numpy_state)
        version, internal, gauss = json.loads(state["rng_python"])
        random.setstate((version, tuple(internal), gauss))

    def save_checkpoint(self) -> None:
        """Write ``checkpoint.pt``, ``model_last.pt`` and ``metrics.jsonl`` (rank 0 only)."""
        if not self.context.is_main:
            return
        with atomic_write(self.run_dir / "checkpoint.pt", "wb") as handle:
            torch.save(self.state_dict(), handle)
        save_model(self.run_dir / "model_last.pt", _unwrap(self.generator), self.model_metadata())
        self.write_metrics()

    def model_metadata(self) -> dict:
        """JSON metadata stored in the model files written by this run."""
        return {
            "step": self.state.step,
            "epoch": self.state.epoch,
            "train_seconds": round(self.state.elapsed, 1),
            "fps": self.config.fps,
            "best_val_mpjpe_noisy_mm": _json_float(self.state.best_mpjpe),
            "best_validation": self.best_record,
            "train_config": self.config.to_dict(),
        }

    def write_metrics(self) -> None:
        with atomic_write(self.run_dir / "metrics.jsonl", "w") as handle:
            handle.writelines(json.dumps(record) + "\n" for record in self.records)


def _json_float(value: float) -> float | str:
    return value if math.isfinite(value) else "inf"


def _json_default(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.integer):
        return int(value)
    raise TypeError(type(value).__name__)


def load_training_state(path: str | Path) -> dict:
    """A ``checkpoint.pt`` loaded weights-only (no code is unpickled)."""
    return torch.load(path, map_location="cpu", weights_only=True)


class _OffsetSampler(torch.utils.data.Sampler[int]):
    """Indices ``start, ..., length - 1`` in order (samples are random per index already)."""

    def __init__(self, start: int, length: int) -> None:
        self.start, self.length = start, length

    def __iter__(self):
        return iter(range(self.start, self.length))

    def __len__(self) -> int:
        return max(self.length - self.start, 0)


def fit(
    config: TrainConfig,
    run_dir: str | Path,
    train_dataset: Dataset,
    val_sets: dict[str, Sequence[Batch]],
    collate_fn: Callable[[list], Batch],
    context: DistributedContext,
    resume: bool = False,
    worker_init_fn: Callable[[int], None] | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train a FLEX model.

    Args:
        config: the run's configuration.
        run_dir: the run folder (created).
        train_dataset: map-style dataset of samples with ``set_epoch(epoch)``; its length must be
            ``steps_per_epoch * batch_size`` and its samples distinct per rank (per-rank seed).
        val_sets: named fixed validation batch lists (``"clean"`` and ``"noisy"``: 4 views);
            only rank 0 evaluates.
        collate_fn: batches samples (pads the view axis).
        context: the process's rank, world size and device.
        resume: continue from ``run_dir/checkpoint.pt`` (error if missing).
        worker_init_fn: data-loader worker initialiser.
        progress: show a tqdm bar on rank 0.
    """
    run_dir = Path(run_dir)
    trainer = Trainer(config, run_dir, context)
    checkpoint_path = run_dir / "checkpoint.pt"
    if resume:
        if not checkpoint_path.is_file():
            raise InputError("no checkpoint.pt to resume from", run_dir)
        trainer.load_state_dict(load_training_state(checkpoint_path))
        metrics_path = run_dir / "metrics.jsonl"
        if metrics_path.is_file():
            from flex2anim.training.curves import read_metrics

            trainer.records = [r for r in read_metrics(metrics_path) if r.get("step", 0) <= trainer.state.step]
            trainer.best_record = next((r for r in trainer.records if r.get("split") == "val"
                                        and r.get("mpjpe_noisy") == trainer.state.best_mpjpe), {})
    elif checkpoint_path.exists():
        raise InputError("the run folder already has a checkpoint; pass --resume or choose another --out", run_dir)
    elif config.init_from:
        trainer.initialise_from(config.init_from)
    if context.is_main:
        with atomic_write(run_dir / "config.json", "w") as handle:
            json.dump(config.to_dict(), handle, indent=2)

    state = trainer.state
    if config.init_from and not resume:
        _keep_if_best(trainer, val_sets)  # the starting weights' figures, step 0
    start_time = time.monotonic()
    elapsed_before = state.elapsed
    last_checkpoint = start_time
    bar = tqdm(total=config.total_steps, initial=state.step, unit="step", disable=not (progress and context.is_main),
               dynamic_ncols=True)
    window_start, window_samples = time.monotonic(), 0
    stop = state.step >= config.total_steps
    while not stop and (config.steps or state.epoch < config.epochs):
        if hasattr(train_dataset, "set_epoch"):
            train_dataset.set_epoch(state.epoch)
        loader = DataLoader(
            train_dataset, batch_size=config.batch_size, sampler=_OffsetSampler(state.step_in_epoch * config.batch_size, len(train_dataset)),
            num_workers=config.workers, collate_fn=collate_fn, worker_init_fn=worker_init_fn, drop_last=True,
            pin_memory=context.device.type == "cuda", prefetch_factor=4 if config.workers else None,
        )
        for batch in loader:
            used = time.monotonic() - start_time
            time_fraction = (elapsed_before + used) / (elapsed_before + config.max_time) if config.max_time else 0.0
            lr = trainer.set_learning_rates(time_fraction)
            values = trainer.train_step(_to_device(batch, context.device))
            state.step += 1
            state.step_in_epoch += 1
            window_samples += len(batch["inputs"]) * context.world_size
            state.elapsed = elapsed_before + time.monotonic() - start_time
            if state.step % config.log_every == 0 or state.step == 1:
                rate = window_samples / max(time.monotonic() - window_start, 1e-9)
                record = {"split": "train", "step": state.step, "epoch": state.epoch, "time": round(state.elapsed, 1),
                          "lr": lr, "samples_per_s": round(rate, 2), **{k: round(v, 5) for k, v in values.items()}}
                trainer.records.append(record)
                bar.set_postfix(loss=f"{values['total']:.3f}", pos=f"{values['position']:.3f}", sps=f"{rate:.1f}")
                window_start, window_samples = time.monotonic(), 0
            bar.update()
            out_of_time = bool(config.max_time) and time.monotonic() - start_time >= config.max_time
            stop = any_rank(out_of_time or state.step >= config.total_steps, context)
            due = state.step % config.checkpoint_every == 0 or time.monotonic() - last_checkpoint >= 60 * config.checkpoint_minutes
            if stop or state.step_in_epoch * config.batch_size >= len(train_dataset):
                break
            if due:
                trainer.save_checkpoint()
                last_checkpoint = time.monotonic()
        if state.step_in_epoch * config.batch_size >= len(train_dataset):
            state.epoch += 1
            state.step_in_epoch = 0
        _end_of_epoch(trainer, val_sets)
        last_checkpoint = time.monotonic()
        stop = stop or state.step >= config.total_steps
    bar.close()
    barrier(context)
    last = next((r for r in reversed(trainer.records) if r.get("split") == "val"), {})
    return TrainResult(state.step, state.epoch, state.elapsed, state.best_mpjpe, last, context.rank)


def _keep_if_best(trainer: Trainer, val_sets: dict[str, Sequence[Batch]]) -> None:
    """Validate and write ``model_best.pt`` when the score improves (rank 0 only)."""
    if not trainer.context.is_main or not val_sets:
        return
    record = trainer.validate(val_sets)
    record["time"] = round(trainer.state.elapsed, 1)
    trainer.records.append(record)
    score = record.get("mpjpe_noisy", next((v for k, v in record.items() if k.startswith("mpjpe_")), math.inf))
    if score < trainer.state.best_mpjpe:
        trainer.state.best_mpjpe = score
        trainer.best_record = record
        save_model(trainer.run_dir / "model_best.pt", _unwrap(trainer.generator), trainer.model_metadata())


def _end_of_epoch(trainer: Trainer, val_sets: dict[str, Sequence[Batch]]) -> None:
    """Validate, keep the best model, checkpoint and plot (rank 0), then wait for all ranks."""
    if trainer.context.is_main:
        _keep_if_best(trainer, val_sets)
        trainer.save_checkpoint()
        plot_learning_curve(trainer.run_dir / "metrics.jsonl", trainer.run_dir / "learning_curve.png")
    barrier(trainer.context)

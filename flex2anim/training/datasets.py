"""Training and validation data of a run, from mocap folders (see :mod:`flex2anim.data`)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from flex2anim.data.clips import Clip, build_clip_cache, load_clip_file, split_clips
from flex2anim.data.dataset import FlexDataset, make_validation_batches
from flex2anim.errors import InputError
from flex2anim.training.config import TrainConfig

#: Validation sets: 4 moving virtual cameras, exact and detector-like noisy 2D.
VALIDATION_SETS: dict[str, float] = {"clean": 0.0, "noisy": 1.0}
VALIDATION_VIEWS = 4
#: Seed offset between the sample streams of data-parallel ranks.
_RANK_SEED_STRIDE = 7919


def check_split(clips: Sequence[Clip], val_fraction: float, source: str) -> None:
    """:class:`InputError` unless both the training and the validation split hold a clip."""
    counts = {split: len(split_clips(clips, split, val_fraction)) for split in ("train", "val")}
    if not counts["train"] or not counts["val"]:
        advice = f"about {int(np.ceil(2 / val_fraction))} or more clips" if 0 < val_fraction < 1 else "more clips"
        raise InputError(
            f"{len(clips)} clips give {counts['train']} training and {counts['val']} validation clips "
            f"(validation fraction {val_fraction:g}, chosen by file name): give {advice}, or set the fraction "
            "with --set val_fraction=0.3",
            source,
        )


def training_dataset(clips: Sequence[Clip], config: TrainConfig, rank: int = 0) -> FlexDataset:
    """The training split as a :class:`FlexDataset` of one epoch's samples, seeded per rank."""
    return FlexDataset(
        clips, split="train", window=config.window, views=tuple(config.views), noise=config.noise,
        seed=config.seed + _RANK_SEED_STRIDE * rank, epoch_length=config.steps_per_epoch * config.batch_size,
        fps_jitter=config.fps_jitter, moving=config.moving, val_fraction=config.val_fraction,
    )


def validation_sets(
    clips: Sequence[Clip], config: TrainConfig, views: int = VALIDATION_VIEWS
) -> dict[str, list[dict[str, torch.Tensor]]]:
    """Fixed held-out batches: ``{"clean": ..., "noisy": ...}`` with ``views`` moving cameras."""
    return {
        name: make_validation_batches(
            clips, views=views, noise=noise, moving=True, num_samples=config.val_samples,
            window=config.window, val_fraction=config.val_fraction,
        )
        for name, noise in VALIDATION_SETS.items()
    }


def load_clips(sources: Sequence[str | Path], workers: int | None = None, progress: bool = True) -> list[Clip]:
    """All clips of ``sources``: mocap folders or files (through the clip cache) and clip files.

    A ``.npz`` source is a clip file written by :func:`flex2anim.data.clips.save_clip_file`.

    Raises:
        InputError: a missing source, or no clip at all.
    """
    clip_files = [Path(s) for s in sources if str(s).lower().endswith(".npz")]
    mocap = [Path(s) for s in sources if not str(s).lower().endswith(".npz")]
    clips: list[Clip] = []
    for path in clip_files:
        if not path.is_file():
            raise InputError("clip file not found", path)
        try:
            clips.extend(load_clip_file(path))
        except (OSError, KeyError, ValueError) as error:
            raise InputError(f"not a clip file ({error})", path) from error
    if mocap:
        clips.extend(build_clip_cache(mocap, workers=workers, progress=progress))
    if not clips:
        raise InputError("no clips found", ", ".join(map(str, sources)))
    return clips

"""Training and validation data of a run, from mocap folders (see :mod:`flex2anim.data`).

Each ``--data`` folder or file is a *source*, named after it (``bandai``, ``reactidle``,
``cmu_daz``).  Within each source the clips matching its ``val_holdout`` patterns (whole
subjects) are held out for validation, else a ``val_fraction`` by name hash; training samples
are balanced over the sources and validation is reported per source.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch

from flex2anim.data.clips import Clip, build_clip_cache, load_clip_file, split_clips
from flex2anim.data.dataset import FlexDataset, make_validation_batches
from flex2anim.errors import InputError, files_label
from flex2anim.training.config import TrainConfig

#: Validation sets ``name: (noise level, views)``: moving virtual cameras, exact and
#: detector-like noisy 2D.
VALIDATION_SETS: dict[str, tuple[float, int]] = {"clean": (0.0, 4), "noisy": (1.0, 4), "noisy_1view": (1.0, 1)}
#: Clips of one source, by source name.
Sources = Mapping[str, Sequence[Clip]]
#: Seed offset between the sample streams of data-parallel ranks.
_RANK_SEED_STRIDE = 7919


def _as_sources(clips: Sources | Sequence[Clip]) -> dict[str, list[Clip]]:
    """Named sources; a plain clip list is one source ``"all"``."""
    return {name: list(c) for name, c in clips.items()} if isinstance(clips, Mapping) else {"all": list(clips)}


def split_source(name: str, clips: Sequence[Clip], config: TrainConfig) -> tuple[list[Clip], list[Clip]]:
    """``(train, validation)`` clips of one source: names matching its ``val_holdout`` patterns
    are held out, or (no patterns) the ``val_fraction`` by name hash."""
    patterns = config.val_holdout.get(name)
    if patterns:
        held = [c for c in clips if any(re.search(pattern, c.name) for pattern in patterns)]
    else:
        held = split_clips(clips, "val", config.val_fraction)
    held_ids = {id(c) for c in held}
    return [c for c in clips if id(c) not in held_ids], held


def check_split(clips: Sources | Sequence[Clip], config: TrainConfig, source: str) -> None:
    """:class:`InputError` unless the training and the validation split (all sources together,
    :func:`split_source`) both hold a clip."""
    splits = [split_source(name, group, config) for name, group in _as_sources(clips).items()]
    counts = {"train": sum(len(t) for t, _ in splits), "val": sum(len(v) for _, v in splits)}
    if not counts["train"] or not counts["val"]:
        fraction = config.val_fraction
        advice = f"about {int(np.ceil(2 / fraction))} or more clips" if 0 < fraction < 1 else "more clips"
        raise InputError(
            f"{sum(counts.values())} clips give {counts['train']} training and {counts['val']} validation clips "
            f"(validation fraction {fraction:g}, chosen by file name, or the val_holdout patterns): give {advice}, "
            "or set the fraction with --set val_fraction=0.3",
            source,
        )


def training_dataset(clips: Sources | Sequence[Clip], config: TrainConfig, rank: int = 0) -> FlexDataset:
    """The training clips of every source as a source-balanced :class:`FlexDataset` of one
    epoch's samples, seeded per rank."""
    train = {name: split_source(name, c, config)[0] for name, c in _as_sources(clips).items()}
    train = {name: c for name, c in train.items() if c}
    if not train:
        raise InputError("no training clips left after the validation hold-out", ", ".join(_as_sources(clips)))
    return FlexDataset(
        [c for group in train.values() for c in group], split="all", window=config.window, views=tuple(config.views),
        noise=config.noise, seed=config.seed + _RANK_SEED_STRIDE * rank,
        epoch_length=config.steps_per_epoch * config.batch_size, fps=config.fps, fps_jitter=config.fps_jitter,
        moving=config.moving, sources=[name for name, group in train.items() for _ in group],
    )


def validation_sets(clips: Sources | Sequence[Clip], config: TrainConfig) -> dict[str, list[dict[str, torch.Tensor]]]:
    """Fixed held-out batches of every source with validation clips (:data:`VALIDATION_SETS`),
    named ``<source>_<set>`` (just ``<set>`` for a plain clip list)."""
    sets = {}
    for source, group in _as_sources(clips).items():
        held = split_source(source, group, config)[1]
        if not held:
            continue
        for name, (noise, views) in VALIDATION_SETS.items():
            sets[name if source == "all" else f"{source}_{name}"] = make_validation_batches(
                held, views=views, noise=noise, moving=True, num_samples=config.val_samples,
                window=config.window, fps=config.fps, split="all",
            )
    return sets


def load_sources(sources: Sequence[str | Path], workers: int | None = None, progress: bool = True) -> dict[str, list[Clip]]:
    """:func:`load_clips` of each source, by source name (the folder or file name without
    ``.npz``; a repeated name gets ``_2``, ``_3`` ...)."""
    out: dict[str, list[Clip]] = {}
    for source in sources:
        base = Path(source).name.removesuffix(".npz") or str(source)
        name, count = base, 1
        while name in out:
            count += 1
            name = f"{base}_{count}"
        out[name] = load_clips([source], workers=workers, progress=progress)
    return out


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
        raise InputError("no clips found", files_label(sources))
    return clips

"""A whole training run from mocap folders: processes, data, :func:`trainer.fit`."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch

from flex2anim.data.dataset import collate, worker_init_fn
from flex2anim.errors import files_label
from flex2anim.training.config import TrainConfig
from flex2anim.training.datasets import check_split, load_sources, training_dataset, validation_sets
from flex2anim.training.distributed import barrier, init_distributed, shutdown_distributed
from flex2anim.training.trainer import TrainResult, fit


def run_training(
    config: TrainConfig,
    data_folders: Sequence[str | Path],
    run_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
) -> TrainResult:
    """Train on the clips of ``data_folders`` into ``run_dir`` (one process or one torchrun rank)."""
    context = init_distributed(config.device)
    try:
        if config.threads:
            torch.set_num_threads(config.threads)
        if not context.is_main:
            barrier(context)  # rank 0 fills the clip cache first
        clips = load_sources(data_folders, workers=1, progress=progress and context.is_main)
        if context.is_main:
            barrier(context)
        check_split(clips, config, files_label(data_folders))
        dataset = training_dataset(clips, config, rank=context.rank)
        val_sets = validation_sets(clips, config) if context.is_main else {}
        return fit(
            config, run_dir, dataset, val_sets, collate, context, resume=resume,
            worker_init_fn=worker_init_fn, progress=progress,
        )
    finally:
        shutdown_distributed()

"""``flex2anim train``: train a FLEX model on mocap (BVH) folders.

Single process: ``flex2anim train --data DIR --out RUN``.  Data parallel:
``torchrun --nproc_per_node N -m flex2anim train --data DIR --out RUN`` (gloo on CPU, NCCL on GPU).
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from flex2anim.errors import InputError

# command-line option -> config key
_SHORTCUTS = {
    "epochs": "epochs", "steps": "steps", "batch_size": "batch_size", "lr": "lr", "window": "window",
    "seed": "seed", "device": "device", "workers": "workers", "max_time": "max_time", "threads": "threads",
    "init_from": "init_from",
}


@click.command()
@click.option("--data", "data", multiple=True, required=True, type=click.Path(path_type=Path),
              help="Mocap folder or BVH file, or a .npz clip file (repeatable).")
@click.option("--out", "out", required=True, type=click.Path(path_type=Path), help="Run folder.")
@click.option("--config", "config_file", type=click.Path(path_type=Path), help="TOML or JSON config file.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Config override, dotted keys for tables (model.channels=128); repeatable.")
@click.option("--epochs", type=int, help="Epochs (validation + checkpoint after each).")
@click.option("--steps", type=int, help="Total optimiser steps (overrides --epochs).")
@click.option("--batch-size", type=int, help="Samples per step and process.")
@click.option("--lr", type=float, help="Peak learning rate.")
@click.option("--window", type=int, help="Frames per training sample.")
@click.option("--seed", type=int, help="Random seed.")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), help="auto = CUDA when available.")
@click.option("--workers", type=int, help="Data-loader worker processes.")
@click.option("--threads", type=int, help="torch CPU threads (0 = default).")
@click.option("--max-time", type=float, help="Stop after this many seconds of wall time.")
@click.option("--init-from", type=str, metavar="MODEL",
              help="Start from this model file's weights (fine-tuning), e.g. the shipped model.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last checkpoint.")
@click.option("--no-progress", is_flag=True, help="No progress bar.")
def train(data, out, config_file, overrides, resume, no_progress, **shortcuts) -> None:
    """Train a FLEX model on mocap (BVH) folders."""
    from flex2anim.training.config import load_config
    from flex2anim.training.run import run_training

    items = list(overrides) + [f"{_SHORTCUTS[k]}={json.dumps(v)}" for k, v in shortcuts.items() if v is not None]
    if resume and config_file is None:
        config_file = out / "config.json"
        if not config_file.is_file():
            raise InputError("no config.json to resume from", out)
    config = load_config(config_file, items)
    for source in data:
        if not source.exists():
            raise InputError("training data not found", source)
    result = run_training(config, data, out, resume=resume, progress=not no_progress)
    if result.rank == 0:
        click.echo(
            f"trained {result.step} steps ({result.epoch} epochs, {result.elapsed / 60:.1f} min); "
            f"best validation MPJPE (4 views, noisy 2D): {result.best_mpjpe:.1f} mm; run folder: {out}"
        )

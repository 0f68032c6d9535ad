"""``flex2anim eval``: the model against the camera-based baselines on synthetic views of BVH clips."""

from __future__ import annotations

from pathlib import Path

import click

from flex2anim.errors import InputError

#: ``--quick``: small enough for a couple of CPU minutes.
QUICK = {"clips": 2, "views": (1, 2, 4), "frames": 48}


def _parse_views(text: str) -> tuple[int, ...]:
    try:
        views = tuple(sorted({int(v) for v in text.split(",") if v.strip()}))
    except ValueError as error:
        raise InputError(f"--views must be comma-separated integers, got {text!r}") from error
    if not views or views[0] < 1:
        raise InputError(f"--views must list positive view counts, got {text!r}")
    return views


@click.command()
@click.option("--data", "data", multiple=True, required=True, type=click.Path(path_type=Path),
              help="Mocap folder or BVH file (repeatable); validation-split clips are used.")
@click.option("--model", "model_path", type=click.Path(path_type=Path), help="Model file (default: the shipped model).")
@click.option("--clips", type=int, help="Clips to evaluate (default 4; --quick 2).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the samples and of the baselines.")
@click.option("--out-dir", type=click.Path(path_type=Path), default=Path("eval"), show_default=True,
              help="Folder for eval.json and eval.md.")
@click.option("--views", "views_text", help="View counts, comma-separated (default 1,2,3,4,8; --quick 1,2,4).")
@click.option("--frames", type=int, help="Frames per sample (default 64; --quick 48).")
@click.option("--no-ik", is_flag=True, help="Leave out the (slow) triangulate-then-IK baseline.")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--pose2sim", "pose2sim_dir", type=click.Path(path_type=Path),
              help="Also evaluate on this Pose2Sim session (real detections vs its triangulation).")
@click.option("--quick", is_flag=True, help="A small run (2 clips, K = 1, 2, 4, 48 frames).")
def eval_command(data, model_path, clips, seed, out_dir, views_text, frames, no_ik, device, pose2sim_dir, quick) -> None:
    """Evaluate a model against baselines on synthetic views of BVH clips."""
    from flex2anim.evaluation.mocap_eval import EvalConfig, load_clips, run_mocap_evaluation, select_clip_files
    from flex2anim.evaluation.report import rows_to_markdown, summary_markdown, write_report
    from flex2anim.evaluation.suite import default_methods
    from flex2anim.inference import resolve_device
    from flex2anim.model.checkpoint import load_flex_model
    from flex2anim.model import default_model_path

    views = _parse_views(views_text) if views_text else (QUICK["views"] if quick else (1, 2, 3, 4, 8))
    config = EvalConfig(views=views, frames=frames or (QUICK["frames"] if quick else 64), seed=seed)
    torch_device = resolve_device(device)
    if model_path is None and not default_model_path().is_file():
        click.echo("flex2anim: no shipped model found; evaluating the baselines only", err=True)
        model = None
    else:
        model = load_flex_model(model_path, torch_device)
    files = select_clip_files(data, clips or (QUICK["clips"] if quick else 4), seed)
    clip_list = load_clips(files)
    methods = default_methods(model, torch_device, ik=not no_ik)
    rows = run_mocap_evaluation(clip_list, methods, config, progress=lambda text: click.echo(f"evaluating {text}", err=True))
    metadata = {
        "clips": [f.name for f in files],
        "frames": config.frames,
        "fps": config.fps,
        "views": list(config.views),
        "seed": seed,
        "model": str(model_path or default_model_path()) if model is not None else None,
    }
    extra = {}
    if pose2sim_dir is not None:
        from dataclasses import asdict

        from flex2anim.evaluation.pose2sim import evaluate_demo, real_rows_markdown

        if not pose2sim_dir.is_dir():
            raise InputError("Pose2Sim session folder not found", pose2sim_dir)
        click.echo("evaluating the Pose2Sim recording", err=True)
        real = evaluate_demo(model, pose2sim_dir)
        extra["Real recording (Pose2Sim demo)"] = ([asdict(r) for r in real], real_rows_markdown(real))
    json_path, md_path = write_report(out_dir / "eval", rows, metadata, "flex2anim eval", extra)
    click.echo(summary_markdown(rows) + "\n\n" + rows_to_markdown(rows))
    for name, (_, text) in extra.items():
        click.echo(f"\n{name}\n\n{text}")
    click.echo(f"\nwrote {json_path} and {md_path}")

"""`flex2anim convert` and `flex2anim inspect`: keypoint input to project JSON, and a summary."""

from __future__ import annotations

from pathlib import Path

import click

from flex2anim.commands.output_paths import check_output_paths
from flex2anim.errors import InputError
from flex2anim.keypoints import load_keypoints, write_project_json
from flex2anim.keypoints.summary import describe_clip


def _input_options(command):
    options = [
        click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path)),
        click.option("--layout", help="Keypoint layout (default: the file's, else from the keypoint count)."),
        click.option("--fps", type=float, help="Frame rate (default: the file's or Pose2Sim Config.toml, else 30)."),
        click.option("--width", type=int, help="Image width in pixels of every view (overrides the input's)."),
        click.option("--height", type=int, help="Image height in pixels of every view (overrides the input's)."),
        click.option("--view-names", help="Comma-separated new view names, one per view."),
        click.option("--sequence", help="Which video's frames to read where a folder or file holds several."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def parse_view_names(text: str | None) -> list[str] | None:
    """``"front, side"`` -> ``["front", "side"]``; None for no ``--view-names``."""
    if text is None:
        return None
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise InputError(f"--view-names has an empty name: {text!r}")
    return names


def _load(inputs, layout, fps, width, height, view_names, sequence):
    return load_keypoints(
        list(inputs), layout=layout, fps=fps, width=width, height=height, view_names=parse_view_names(view_names),
        sequence=sequence,
    )


@click.command()
@_input_options
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="Project keypoint JSON to write.")
@click.option("--decimals", default=2, show_default=True, type=click.IntRange(0, 6), help="Decimals kept of pixel coordinates.")
def convert(inputs, layout, fps, width, height, view_names, sequence, output, decimals):
    """Convert INPUT... (files or folders, one or more views) to the project's keypoint JSON.

    Reads OpenPose/Pose2Sim folders, COCO, AlphaPose, MMPose/RTMPose and MediaPipe files and
    project JSON; keeps the source layout.
    """
    check_output_paths([output], inputs)
    clip = _load(inputs, layout, fps, width, height, view_names, sequence)
    for note in clip.notes:
        click.echo(f"flex2anim: note: {note}", err=True)
    for warning in clip.warnings:
        click.echo(f"flex2anim: warning: {warning}", err=True)
    write_project_json(clip, output, decimals=decimals)
    click.echo(f"wrote {output}: {clip.num_views} views, {clip.num_frames} frames, {clip.fps:g} fps, {clip.layout}")


@click.command()
@_input_options
def inspect(inputs, layout, fps, width, height, view_names, sequence):
    """Print the views, frames, fps, layout, image sizes and missing-joint rates of INPUT..."""
    click.echo(describe_clip(_load(inputs, layout, fps, width, height, view_names, sequence)))

"""``flex2anim detect``: videos to the project's keypoint JSON (one view per video)."""

from __future__ import annotations

from pathlib import Path

import click

from flex2anim.errors import InputError, files_label


def sync_option(default_help: str):
    """The ``--sync`` option shared by ``detect`` and ``run``."""
    return click.option("--sync", "sync_mode", default=None, metavar="auto|none|OFFSETS",
                        help="Time offsets of the views: auto (estimated from the keypoints), none (they start "
                             "together), or one per view, seconds or frames, e.g. 0,0.12,7f,22f. " + default_help)


def swap_fix_option():
    """The ``--no-swap-fix`` flag shared by ``detect`` and ``run`` (videos only)."""
    return click.option("--no-swap-fix", is_flag=True,
                        help="Videos: keep the detector's left/right labels as they are (by default its left/right "
                             "swaps are undone, see docs/video.md).")


@click.command()
@click.argument("videos", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="Project keypoint JSON to write.")
@click.option("--detector", default="mediapipe", show_default=True, help="2D detector.")
@sync_option("Default: none.")
@swap_fix_option()
def detect(videos: tuple[Path, ...], output: Path, detector: str, sync_mode: str | None, no_swap_fix: bool) -> None:
    """Detect one person per frame in VIDEO... and write the project keypoint JSON.

    One view per video, named after the file. The main subject is followed in each view and its
    left/right swaps are undone (see docs/video.md). Views of different frame rates are brought
    to the highest; views of different lengths are cut to the span they share.

    \b
      flex2anim detect cam01.mp4 cam02.mp4 -o clip.json
    """
    from flex2anim.commands.output_paths import check_output_paths
    from flex2anim.keypoints import write_project_json
    from flex2anim.sync import describe, synchronise
    from flex2anim.video.tracks import detect_videos

    if output.suffix.lower() != ".json":
        raise InputError("the keypoint output must be a .json file", output)
    check_output_paths([output], videos)
    tracks, _ = detect_videos(list(videos), detector, fix_swaps=not no_swap_fix)
    result = synchronise(tracks, "mediapipe33", sync_mode or "none", source=files_label(videos))
    if sync_mode not in (None, "none"):
        for line in describe(result, [t.name for t in tracks]):
            click.echo(f"flex2anim: sync: {line}", err=True)
    write_project_json(result.clip, output)
    clip = result.clip
    click.echo(f"wrote {output}: {clip.num_views} views, {clip.num_frames} frames, {clip.fps:g} fps, {clip.layout}")

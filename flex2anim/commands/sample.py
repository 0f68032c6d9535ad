"""``flex2anim sample``: render one synthetic training sample as a PNG."""

from __future__ import annotations

from pathlib import Path

import click

from flex2anim.errors import InputError, files_label


@click.command()
@click.option("--data", "data", multiple=True, required=True, type=click.Path(path_type=Path),
              help="Mocap folder or file (repeatable).")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path), help="Output PNG.")
@click.option("--seed", type=int, default=0, show_default=True, help="Sample seed.")
@click.option("--views", type=click.IntRange(1, 8), default=None,
              help="Number of views K (default: drawn, mostly 2 to 4).")
@click.option("--noise", type=click.FloatRange(0.0), default=1.0, show_default=True,
              help="Detector noise level (0 = exact projections).")
@click.option("--moving", type=click.FloatRange(0.0, 1.0), default=0.5, show_default=True,
              help="Probability that a camera moves.")
@click.option("--window", type=click.IntRange(2), default=64, show_default=True, help="Frames per sample.")
@click.option("--frame", type=int, default=None, help="Frame to draw (default: the middle one).")
@click.option("--clip", "clip_name", default=None, help="Use the clip with this file name (default: a random one).")
def sample(data, output, seed, views, noise, moving, window, frame, clip_name) -> None:
    """Render one synthetic training sample as a PNG."""
    from flex2anim.data.clips import build_clip_cache
    from flex2anim.data.dataset import FlexDataset
    from flex2anim.data.render import render_sample
    from flex2anim.data.sample import VIEW_PROBABILITIES

    if output.suffix.lower() != ".png":
        raise InputError("the output must be a .png file", output)
    if frame is not None and not 0 <= frame < window:
        raise InputError(f"--frame must be in 0..{window - 1}", output)
    clips = build_clip_cache(data)
    if clip_name is not None:
        clips = [c for c in clips if c.name == clip_name]
        if not clips:
            raise InputError(f"no clip named {clip_name!r}", files_label(data))
    dataset = FlexDataset(clips, split="all", window=window, views=views or VIEW_PROBABILITIES, noise=noise,
                          seed=seed, epoch_length=1, moving=moving)
    drawn = dataset[0]
    render_sample(drawn, output, frame=frame)
    click.echo(f"wrote {output}: {len(drawn['view_mask'])} view(s), {window} frames")

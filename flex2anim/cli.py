"""The `flex2anim` command line.  Sub-commands live in `flex2anim.commands` and are imported
only when invoked, so that `flex2anim --help` and light commands start fast."""

from __future__ import annotations

import importlib
import sys

import click

from flex2anim import __version__
from flex2anim.commands.output_paths import SIGTERM_EXIT, Terminated
from flex2anim.errors import InputError

#: command name -> (module in flex2anim.commands, function, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("run", "run", "Reconstruct animation files (BVH, GLB, NPZ, JSON) from multi-view 2D keypoints or videos."),
    "detect": ("detect", "detect", "Detect 2D keypoints in videos (MediaPipe Pose) and write the project keypoint JSON."),
    "convert": ("keypoints", "convert", "Convert any supported keypoint input to the project's keypoint JSON."),
    "inspect": ("keypoints", "inspect", "Print views, frames, fps, layout and missing-joint rates of an input."),
    "train": ("train", "train", "Train a FLEX model on mocap (BVH) folders."),
    "eval": ("eval", "eval_command", "Evaluate a model against baselines on synthetic views of BVH clips."),
    "preview": ("preview", "preview", "Render a contact sheet or animation of a reconstructed motion."),
    "sample": ("sample", "sample", "Render one synthetic training sample as a PNG."),
}


class LazyGroup(click.Group):
    """A click group whose commands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[name]
        return getattr(importlib.import_module(f"flex2anim.commands.{module}"), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup)
@click.version_option(__version__, prog_name="flex2anim")
def cli() -> None:
    """flex2anim: multi-view 2D keypoints from uncalibrated cameras to BVH / glTF animation."""


def main(argv: list[str] | None = None) -> None:
    """Console entry point: bad input is one line on stderr and exit code 2, never a traceback."""
    try:
        cli.main(args=argv, prog_name="flex2anim", standalone_mode=False)
    except InputError as error:
        click.echo(f"flex2anim: error: {error}", err=True)
        sys.exit(2)
    except Terminated:
        click.echo("flex2anim: terminated (SIGTERM)", err=True)
        sys.exit(SIGTERM_EXIT)
    except click.exceptions.Abort:
        click.echo("flex2anim: aborted", err=True)
        sys.exit(130)
    except click.ClickException as error:
        error.show()
        sys.exit(error.exit_code)
    except click.exceptions.Exit as exit_:
        sys.exit(exit_.exit_code)


if __name__ == "__main__":
    main()

"""``flex2anim run``: multi-view 2D keypoints to animation files.

Two ways to name outputs:

* ``-o OUT`` (repeatable): all INPUTs together are *one* clip (e.g. one file per camera), written to
  every ``OUT``; the format comes from each extension.
* ``--out-dir DIR`` with ``--format bvh,glb``: each INPUT is a clip of its own, written to
  ``DIR/<input name>.<format>`` (the input's file name without its extension, or its folder name).

Every output path is checked before any work (:mod:`flex2anim.commands.output_paths`: never an
input, never a folder, a writable folder). Everything is read, checked and computed before any
file appears: outputs are written into a hidden staging folder beside each target and moved into
place only when all of them succeeded; an error, Ctrl-C or SIGTERM removes the staging folders.
"""

from __future__ import annotations

import re
import shutil
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import click

from flex2anim.commands.output_paths import check_output_paths, sigterm_as_exit
from flex2anim.commands.detect import swap_fix_option, sync_option
from flex2anim.errors import InputError, files_label

if TYPE_CHECKING:
    from typing import Callable

    import numpy as np

    from flex2anim.inference import Reconstruction
    from flex2anim.keypoints import KeypointClip
    from flex2anim.refine import RefineOptions
    from flex2anim.sync import SyncResult

#: Extension (lower case, no dot) -> what it is.
FORMATS: dict[str, str] = {
    "bvh": "BVH motion",
    "glb": "binary glTF with skinned mesh",
    "gltf": "glTF JSON + .bin",
    "npz": "NumPy archive of the motion",
    "json": "JSON motion",
    "png": "preview contact sheet",
    "gif": "preview animation",
    "mp4": "preview animation",
}
_PREVIEWS = ("png", "gif", "mp4")


@dataclass(frozen=True)
class ClipJob:
    """One clip to reconstruct: its input paths and its output files."""

    inputs: tuple[Path, ...]
    outputs: tuple[Path, ...]


def _format_of(path: Path) -> str:
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in FORMATS:
        raise InputError(f"unknown output format {path.suffix or '(no extension)'!r} (use {', '.join('.' + f for f in FORMATS)})", path)
    return fmt


def _view_file_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_") or "view"


def per_camera_bvh_path(path: Path, view_name: str) -> Path:
    """``clip.bvh`` -> ``clip.<view>.bvh`` (the view name made file-safe)."""
    return path.with_name(f"{path.stem}.{_view_file_name(view_name)}{path.suffix}")


def plan_jobs(
    inputs: tuple[Path, ...], outputs: tuple[Path, ...], out_dir: Path | None, formats: str | None, preview: Path | None
) -> list[ClipJob]:
    """The clips and their outputs, checked (formats known, no file written twice, no output
    that is an input, a folder or inside an input folder: :func:`check_output_paths`)."""
    if not inputs:
        raise InputError("no input given")
    if bool(outputs) == (out_dir is not None):
        raise InputError("give either -o/--output (one clip from all inputs) or --out-dir (one clip per input)")
    if out_dir is not None:
        if preview is not None:
            raise InputError("--preview names one file; with --out-dir add png, gif or mp4 to --format")
        names = [f.strip().lower().lstrip(".") for f in (formats or "bvh,glb").split(",") if f.strip()]
        if not names:
            raise InputError("--format lists no format")
        for name in names:
            _format_of(Path(f"x.{name}"))
        stems = [Path(p).stem if Path(p).is_file() else Path(p).resolve().name for p in inputs]
        duplicates = sorted({s for s in stems if stems.count(s) > 1})
        if duplicates:
            raise InputError(f"several inputs would write the same outputs ({', '.join(duplicates)}); use -o per clip")
        jobs = [ClipJob((path,), tuple(out_dir / f"{stem}.{name}" for name in names)) for path, stem in zip(inputs, stems)]
    else:
        if formats is not None:
            raise InputError("--format goes with --out-dir; with -o the extension tells the format")
        files = outputs + ((preview,) if preview is not None else ())
        for path in files:
            _format_of(path)
        jobs = [ClipJob(tuple(inputs), files)]
    every = [p.resolve() for job in jobs for p in job.outputs]
    if len(set(every)) != len(every):
        raise InputError("the same output file is named twice")
    check_output_paths([p for job in jobs for p in job.outputs], inputs)
    return jobs


def load_clips(jobs: list[ClipJob], layout: str | None, fps: float | None, width: int | None, height: int | None,
               view_names: list[str] | None, sequence: str | None, sync_mode: str | None, keypoints_out: Path | None,
               fix_swaps: bool = True) -> tuple[list["KeypointClip"], list["SyncResult | None"], "Callable[[int, int], np.ndarray] | None"]:
    """The clips of the jobs, synchronised by ``sync_mode``, with their sync results (``None``
    where not synchronised) and, for videos, the frame lookup for previews.

    Videos (all INPUTs, one clip) are detected (:mod:`flex2anim.video`; ``fix_swaps``: their
    left/right swaps undone); views are synchronised only when ``--sync`` asks (``none``: videos
    start together and are cut to the shortest).
    """
    from flex2anim.keypoints import load_keypoints
    from flex2anim.sync import mirrored_views, synchronise, tracks_of_clip, unmirror
    from flex2anim.video import is_video_path

    inputs = [path for job in jobs for path in job.inputs]
    videos = [path for path in inputs if is_video_path(path)]
    if keypoints_out is not None:
        if len(jobs) != 1:
            raise InputError("--keypoints-out goes with -o (one clip)", keypoints_out)
        if keypoints_out.suffix.lower() != ".json":
            raise InputError("--keypoints-out must name a .json file", keypoints_out)
        if keypoints_out.resolve() in {p.resolve() for p in jobs[0].outputs}:
            raise InputError("the same output file is named twice", keypoints_out)
        check_output_paths([keypoints_out], inputs)
    if videos:
        if len(videos) != len(inputs) or len(jobs) != 1:
            raise InputError("videos form one clip: give only videos, with -o (not --out-dir)")
        if layout is not None or width is not None or height is not None or fps is not None:
            raise InputError("--layout, --width, --height and --fps are for keypoint files; videos tell their own")
        from flex2anim.video.frames import VideoFrames
        from flex2anim.video.tracks import detect_videos

        tracks, infos = detect_videos(videos, fix_swaps=fix_swaps)
        result = synchronise(tracks, "mediapipe33", sync_mode or "none", source=files_label(videos))
        if fix_swaps:  # a view labelled mirrored throughout (seen from behind) has no swaps to undo in time
            result = replace(result, clip=unmirror(result.clip, mirrored_views(result.clip)))
        return [result.clip], [result if sync_mode not in (None, "none") else None], VideoFrames(infos, result)
    if not fix_swaps:
        raise InputError("--no-swap-fix is for videos (keypoint files are read as they are)")
    clips, syncs = [], []
    for job in jobs:
        clip = load_keypoints(job.inputs, layout=layout, fps=fps, width=width, height=height, view_names=view_names,
                              sequence=sequence)
        if sync_mode not in (None, "none"):
            result = synchronise(tracks_of_clip(clip), clip.layout, sync_mode, source=clip.source)
            clip = replace(result.clip, notes=clip.notes)
            syncs.append(result)
        else:
            syncs.append(None)
        clips.append(clip)
    return clips, syncs, None


def parse_focal(text: str) -> float | tuple[float, ...]:
    """``"1.2"`` -> 1.2, ``"1.2,0.9"`` -> (1.2, 0.9) (one per view)."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise InputError(f"--focal must be a number or comma-separated numbers, got {text!r}") from None
    return values[0] if len(values) == 1 else values


def refine_options_from_cli(rig: str, iterations: int | None, seconds: float | None, focal_given: bool) -> "RefineOptions":
    """The refinement settings of ``run``'s options (``--rig``, ``--refine-iterations``, ``--refine-time``,
    and ``--focal``, which holds the focal lengths fixed)."""
    from flex2anim.refine import RefineOptions

    rigs = tuple(part.strip().lower() for part in rig.split(","))
    settings: dict = {"rig": rigs[0] if len(rigs) == 1 else rigs, "focal_fixed": focal_given, "time_budget": seconds}
    if iterations is not None:
        settings["iterations"] = iterations
    return RefineOptions(**settings)


def refinement_summary(reconstruction: "Reconstruction", clip: "KeypointClip") -> list[str]:
    """One line per view: rig, focal length, median reprojection error; and the refinement's notes."""
    result = reconstruction.refinement
    if result is None:
        return []
    lines = list(result.notes)
    state = "refined" if result.refined else "not refined (network's answer kept)"
    lines.append(f"{state} in {result.seconds:.1f} s")
    for k, view in enumerate(clip.views):
        flag = ", down-weighted" if k in result.flagged else ""
        lines.append(f"view {view.name}: {result.rig[k]}, focal {result.focal[k]:.2f}, median reprojection "
                     f"{result.reprojection_px[k]:.1f} px (network alone {result.raw_reprojection_px[k]:.1f} px){flag}")
    return lines


def body_summary(reconstruction: "Reconstruction", given: bool) -> str:
    """The skeleton's height, and where it comes from: given, a typical height (the refinement's),
    or the network's guess (its raw answer)."""
    from flex2anim.kinematics import rest_height

    height = rest_height(reconstruction.motion.skeleton)
    if given:
        return f"body {height:.2f} m tall, as given"
    guess = ("the middle of the heights the network was trained on" if reconstruction.refinement is not None
             else "the network's estimate")
    return f"body {height:.2f} m tall, {guess} (cameras without calibration cannot measure size: give --body-height when it is known)"


class _Staging:
    """Hidden folders beside the targets; :meth:`commit` moves the files into place."""

    def __init__(self) -> None:
        self._folders: dict[Path, tuple[Path, Path]] = {}  # resolved folder -> (folder as given, staging)
        self._created: list[Path] = []

    def path_for(self, target: Path) -> Path:
        """Where to write ``target`` now; it appears at ``target`` on :meth:`commit`.

        Raises :class:`InputError` when the folder cannot be created or written to.
        """
        folder = target.parent.resolve()
        if folder not in self._folders:
            missing = [p for p in [folder, *folder.parents] if not p.exists()]
            try:
                folder.mkdir(parents=True, exist_ok=True)
                self._created.extend(missing)
                self._folders[folder] = (target.parent, Path(tempfile.mkdtemp(prefix=".flex2anim-", dir=folder)))
            except OSError as error:
                self._created.extend(p for p in missing if p.exists())
                raise InputError(f"cannot write to the folder {folder}: {error.strerror or error}", target) from None
        return self._folders[folder][1] / target.name

    def prepare(self, targets: Iterable[Path]) -> None:
        """Create the staging folders of ``targets`` now (finding unwritable folders before any work)."""
        for target in targets:
            self.path_for(target)

    def commit(self) -> list[Path]:
        """Move every staged file (with companions such as a glTF ``.bin``) into place."""
        written = []
        for given, staging in self._folders.values():
            for staged in sorted(staging.iterdir()):
                staged.replace(given / staged.name)
                written.append(given / staged.name)
        self._created.clear()
        self.discard()
        return written

    def discard(self) -> None:
        """Remove the staging folders and any output folder this run created."""
        for _, staging in self._folders.values():
            shutil.rmtree(staging, ignore_errors=True)
        for folder in self._created:
            try:
                folder.rmdir()
            except OSError:
                pass
        self._folders.clear()
        self._created.clear()


def write_outputs(
    reconstruction: "Reconstruction",
    clip: "KeypointClip",
    outputs: tuple[Path, ...],
    staging: _Staging,
    units: str,
    per_camera: bool,
    sync: "SyncResult | None" = None,
    background: "Callable[[int, int], np.ndarray] | None" = None,
) -> None:
    """Write one reconstruction to each output (staged), with per-camera variants when asked.

    BVH with ``per_camera``: also ``<stem>.<view>.bvh`` per view (:func:`flex2anim.motion.camera_view_motion`);
    glTF with ``per_camera``: one animation per view and the camera nodes in the same file.
    NPZ with ``sync``: also the view offsets and their confidence. PNG, GIF and MP4 with
    ``background`` (``(view, frame) -> RGB image``): drawn on the video frames.
    """
    from exporters import write_motion
    from flex2anim.motion import camera_poses, camera_view_motion

    motion = reconstruction.motion
    for path in outputs:
        fmt = _format_of(path)
        target = staging.path_for(path)
        if fmt == "bvh":
            write_motion(motion, target, units=units)
            if per_camera:
                for index, name in enumerate(motion.cameras.names):
                    view_path = staging.path_for(per_camera_bvh_path(path, name))
                    write_motion(camera_view_motion(motion, index), view_path, units=units)
        elif fmt in ("glb", "gltf"):
            write_motion(motion, target, per_camera=per_camera, camera_poses=camera_poses(motion), focal=motion.cameras.focal,
                         image_sizes=[(view.width, view.height) for view in clip.views])
        elif fmt in ("npz", "json"):
            extra = {"sync_offsets": sync.offsets, "sync_confidence": sync.confidence} if fmt == "npz" and sync else {}
            write_motion(motion, target, image_sizes=[(view.width, view.height) for view in clip.views],
                         image_size_estimated=[view.size_estimated for view in clip.views], **extra)
        elif fmt == "png":
            from flex2anim.preview import render_contact_sheet

            render_contact_sheet(motion, clip, target, background=background)
        elif background is not None:
            from flex2anim.video.overlay import render_video_preview

            render_video_preview(motion, clip, background, target)
        else:
            from flex2anim.preview import render_animation

            render_animation(motion, target)


@click.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("-o", "--output", "outputs", multiple=True, type=click.Path(path_type=Path),
              help="Output file (repeatable); format from the extension: .bvh .glb .gltf .npz .json .png .gif .mp4. All INPUTs form one clip.")
@click.option("--out-dir", type=click.Path(path_type=Path, file_okay=False),
              help="Write each INPUT as its own clip to DIR/<input name>.<format>.")
@click.option("--format", "formats", help="Comma-separated formats for --out-dir (default bvh,glb).")
@click.option("--model", "model_path", type=click.Path(path_type=Path), help="Model file (default: the shipped model).")
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option("--units", type=click.Choice(["m", "cm"]), default="m", show_default=True,
              help="BVH length units (m imports at human size in Blender with default settings).")
@click.option("--fps", type=float, help="Frame rate override.")
@click.option("--layout", help="Keypoint layout override (see `flex2anim inspect`).")
@click.option("--width", type=int, help="Image width in pixels of every view (overrides the input's).")
@click.option("--height", type=int, help="Image height in pixels of every view (overrides the input's).")
@click.option("--view-names", help="Comma-separated new view names, one per view (e.g. the same file given twice).")
@click.option("--sequence", help="Which video's frames to read where a folder or file holds several (see the error listing them).")
@click.option("--focal", help="Focal length in image units (f_px / max(w, h)), one or one per view comma-separated; default 1.0.")
@click.option("--body-height", type=float, metavar="METRES",
              help="The person's standing height: scales the whole result to it (cameras cannot measure absolute size); "
                   "default: 1.725 m, the middle of the training heights (the network's estimate with --no-refine).")
@click.option("--reference-view", help="View (name or index) that defines the world frame; default: the most confident.")
@click.option("--root-motion", type=click.Choice(["world", "in-place"]), default="world", show_default=True,
              help="in-place removes the horizontal root translation.")
@click.option("--per-camera", is_flag=True, help="Also write the root as each camera sees it (BVH: one file per view; glTF: one animation per view + cameras).")
@click.option("--no-contact-smoothing", is_flag=True, help="Threshold contact probabilities at 0.5, no hysteresis.")
@click.option("--no-foot-lock", is_flag=True, help="Keep foot skate (no root-translation correction).")
@click.option("--no-floor", is_flag=True, help="No floor-plane fit and no floor clamping: up is the reference camera's up.")
@click.option("--smooth-rotations", type=float, default=0.0, show_default=True, metavar="SIGMA",
              help="Gaussian smoothing of rotations, sigma in frames (0 = off).")
@click.option("--no-refine", is_flag=True, help="The network's raw answer: no multi-view refinement (see docs/run.md).")
@click.option("--rig", default="auto", show_default=True,
              help="Refinement camera model: auto, static or moving; one for all views or one per view comma-separated.")
@click.option("--refine-iterations", type=int, default=None, metavar="N",
              help="Refinement optimisation steps of the body fit (default 120).")
@click.option("--refine-time", type=float, default=None, metavar="SECONDS", help="Refinement time budget per clip.")
@click.option("--preview", type=click.Path(path_type=Path), help="Also render a preview (.png contact sheet, .gif/.mp4 animation).")
@sync_option("Default: none.")
@swap_fix_option()
@click.option("--keypoints-out", type=click.Path(path_type=Path), help="Also write the (synchronised) 2D keypoints as project JSON.")
def run(inputs: tuple[Path, ...], outputs: tuple[Path, ...], out_dir: Path | None, formats: str | None,
        model_path: Path | None, device: str, units: str, fps: float | None, layout: str | None, width: int | None,
        height: int | None, view_names: str | None, sequence: str | None, focal: str | None,
        body_height: float | None, reference_view: str | None, root_motion: str, per_camera: bool,
        no_contact_smoothing: bool, no_foot_lock: bool, no_floor: bool, smooth_rotations: float,
        no_refine: bool, rig: str, refine_iterations: int | None, refine_time: float | None,
        preview: Path | None, sync_mode: str | None, no_swap_fix: bool, keypoints_out: Path | None) -> None:
    """Reconstruct animation files from multi-view 2D keypoints or videos.

    INPUTS are keypoint files or folders, or videos (one view each: detected first, see
    docs/video.md). With -o, all INPUTS together are one clip (their views
    in order), written to every -o file. With --out-dir, each INPUT is a clip of its own. Nothing
    is written unless every clip and every file succeeds. See docs/run.md.

    \b
      flex2anim run clip.json -o clip.bvh -o clip.glb --per-camera
      flex2anim run a.json b/ --out-dir out/ --format bvh,glb,png
      flex2anim run cam01.mp4 cam02.mp4 cam03.mp4 -o clip.bvh --preview clip.png
    """
    from tqdm import tqdm

    from flex2anim.cleanup import CleanupOptions
    from flex2anim.commands.keypoints import parse_view_names
    from flex2anim.inference import RunOptions, reconstruct, resolve_device
    from flex2anim.keypoints import write_project_json
    from flex2anim.model.checkpoint import load_flex_model
    from flex2anim.normalize import DEFAULT_FOCAL
    from flex2anim.sync import describe

    jobs = plan_jobs(inputs, outputs, out_dir, formats, preview)
    names = parse_view_names(view_names)
    if smooth_rotations < 0:
        raise InputError(f"--smooth-rotations must not be negative, got {smooth_rotations}")
    refine_options = None if no_refine else refine_options_from_cli(rig, refine_iterations, refine_time, focal is not None)
    options = RunOptions(
        refine=refine_options,
        focal=DEFAULT_FOCAL if focal is None else parse_focal(focal),
        reference_view=reference_view,
        body_height=body_height,
        root_motion=root_motion,
        cleanup=CleanupOptions(
            contact_smoothing=not no_contact_smoothing, foot_lock=not no_foot_lock, floor=not no_floor,
            smooth_rotations=smooth_rotations,
        ),
    )
    staging = _Staging()
    with sigterm_as_exit():
        try:
            staging.prepare(p for job in jobs for p in job.outputs)
            clips, syncs, background = load_clips(jobs, layout, fps, width, height, names, sequence, sync_mode,
                                                  keypoints_out, fix_swaps=not no_swap_fix)
            if per_camera:
                extra = [per_camera_bvh_path(p, view.name) for job, clip in zip(jobs, clips) for p in job.outputs
                         if p.suffix.lower() == ".bvh" for view in clip.views]
                check_output_paths(extra, inputs)
            for clip in clips:
                for note in clip.notes:
                    click.echo(f"flex2anim: note: {clip.source}: {note}", err=True)
                for warning in clip.warnings:
                    click.echo(f"flex2anim: warning: {clip.source}: {warning}", err=True)
            for clip, result in zip(clips, syncs):
                if result is not None:
                    for line in describe(result, [view.name for view in clip.views]):
                        click.echo(f"flex2anim: sync: {line}", err=True)
            torch_device = resolve_device(device)
            model = load_flex_model(model_path, torch_device)
            show = sys.stderr.isatty() or len(jobs) > 1
            total = sum(clip.num_frames for clip in clips)
            with tqdm(total=total, desc="flex2anim run", unit="frame", disable=not show, file=sys.stderr) as bar:
                for job, clip, result in zip(jobs, clips, syncs):
                    reconstruction = reconstruct(clip, model, options, device=torch_device, progress=bar.update)
                    for line in [*refinement_summary(reconstruction, clip), body_summary(reconstruction, body_height is not None)]:
                        click.echo(f"flex2anim: {clip.source}: {line}", err=True)
                    write_outputs(reconstruction, clip, job.outputs, staging, units, per_camera, sync=result,
                                  background=background)
                if keypoints_out is not None:
                    write_project_json(clips[0], staging.path_for(keypoints_out))
            written = staging.commit()
        except BaseException:
            staging.discard()
            raise
    for path in written:
        click.echo(str(path))

"""The refinement of `flex2anim eval` with some of its options changed: the "FLEX + refinement" row
of one setting (views, exact or noisy 2D, static or moving cameras) on the benchmark's seeded
samples, scored as `flex2anim eval` scores it, for tuning :class:`flex2anim.refine.RefineOptions`.

Without ``--set`` it reproduces the page's row (the last digit can differ with the number of torch
threads: ``--threads 1`` gives 35.04 mm where the page's noisy static 4-view row has 35.0); ``--per-sample`` adds
one line per sample (the clip, MPJPE, PA-MPJPE, N-MPJPE, acceleration, foot skate, contact F1, camera rotation
and focal errors, the toes' mean error (``toes``, mm: MPJPE has no toes), and its worst joint error in
any frame); the ``all`` line has the toes' mean too, and the next the MPJPE with each sample's true body
height given, as ``flex2anim run --body-height`` scales the result (the eval's "height given" row; with
``--set body_height=none``, the network's size kept, also how the result's heights follow the true ones), then the
network alone's MPJPE on the same samples (the eval's "FLEX" row) and in how many samples the refinement is
worse than the network by more than 1 mm (the issue asks that it never be).
``--frames`` makes longer samples than the page's 64 frames (2 s at 30 fps). As in `flex2anim eval`, the
samples are drawn in turn from the chosen clips long enough for one, as many as there are chosen clips (a
clip may give two, under other cameras); ``--distinct-clips`` gives one per clip long enough instead.
``--no-zoom`` and ``--centred-principal-points`` change the samples instead (exactly,
through their 2D): cameras that keep their first frame's focal length, and principal points at the
image centre, what the refinement assumes (``flex2anim.evaluation.mocap_eval.without_zoom``,
``with_centred_principal_points``): what the refinement would gain if it modelled zoom or the
principal point perfectly.

    python benchmarks/refine_options.py --data ../shared/data/mocap/bandai --data ../shared/data/mocap/reactidle \\
        --clips 8 --views 4 --noisy --moving --set point_acceleration_sigma=4
"""

from __future__ import annotations

import argparse
import time
from dataclasses import fields

import numpy as np
import torch

from flex2anim.data.dataset import clips_with_window
from flex2anim.evaluation import metrics, suite
from flex2anim.evaluation.mocap_eval import (
    EvalConfig, load_clips, select_clip_files, setting_samples, with_centred_principal_points, without_zoom,
)
from flex2anim.model import load_model
from flex2anim.refine import RefineOptions
from flex2anim.skeleton import POINT_NAMES

COLUMNS = ("mpjpe", "pa_mpjpe", "n_mpjpe", "accel", "skate", "contact_f1", "cam_rot", "focal")


def parse_settings(items: list[str]) -> dict[str, float | int | bool | str | None]:
    """``["name=value", ...]`` as :class:`RefineOptions` keyword arguments, each value of the field's type
    (``none`` for a field that may be ``None``, e.g. ``body_height=none``: the network's size kept)."""
    types = {f.name: type(f.default) for f in fields(RefineOptions)}
    optional = {f.name for f in fields(RefineOptions) if "None" in str(f.type)}
    out: dict[str, float | int | bool | str | None] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in types:
            raise SystemExit(f"--set {item!r}: expected name=value with name one of {', '.join(types)}")
        kind = types[name]
        if name in optional and value.lower() == "none":
            out[name] = None
        else:
            out[name] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value) if kind in (int, float, str) else float(value)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", action="append", required=True, help="mocap folder (repeatable)")
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--views", type=int, default=4)
    parser.add_argument("--noisy", action="store_true", help="detector-like 2D noise (default: exact 2D)")
    parser.add_argument("--moving", action="store_true", help="moving cameras (default: static)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=EvalConfig.frames, help="frames per sample (30 fps)")
    parser.add_argument("--distinct-clips", action="store_true",
                        help="one sample per chosen clip long enough (default: as many samples as clips, as the eval draws them)")
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="NAME=VALUE",
                        help="a RefineOptions field to change (repeatable)")
    parser.add_argument("--per-sample", action="store_true")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's; 1 to run several at once)")
    parser.add_argument("--no-zoom", action="store_true", help="samples whose cameras keep their first focal length")
    parser.add_argument("--centred-principal-points", action="store_true", help="samples with principal points at the image centre")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    options = RefineOptions(**parse_settings(args.settings))
    config = EvalConfig(views=(args.views,), seed=args.seed, frames=args.frames)
    files = select_clip_files(args.data, args.clips, args.seed)
    clips = load_clips(files)
    file_of = {id(clip): file for file, clip in zip(files, clips)}
    # The samples are drawn in turn from the clips long enough for one (as `flex2anim eval` draws them).
    drawn = clips_with_window(clips, config.frames, config.fps)
    samples = setting_samples(drawn if args.distinct_clips else clips, args.views, args.noisy, args.moving, config)
    names = [file_of[id(drawn[i % len(drawn)])].name for i in range(len(samples))]
    if args.no_zoom:
        samples = [without_zoom(sample) for sample in samples]
    if args.centred_principal_points:
        samples = [with_centred_principal_points(sample) for sample in samples]
    model = load_model()
    method = suite.flex_refined_method(model, options=options)
    start = time.perf_counter()
    outputs = [method(sample, np.random.default_rng([args.seed, i])) for i, sample in enumerate(samples)]
    network = [suite.flex_method(model)(sample, np.random.default_rng([args.seed, i])) for i, sample in enumerate(samples)]
    setting = f"{args.views} views, {'noisy' if args.noisy else 'exact'} 2D, {'moving' if args.moving else 'static'} cameras"
    changed = [flag for flag, on in (("no zoom", args.no_zoom), ("principal points centred", args.centred_principal_points)) if on]
    setting += "".join(f", {flag}" for flag in changed)
    print(f"{setting}, {' '.join(args.settings) or 'default options'} ({time.perf_counter() - start:.0f} s):")
    values = suite.score(outputs, samples)
    toes = [toe_error_mm(output, sample) for output, sample in zip(outputs, samples)]
    print("  all: " + ", ".join(f"{key} {values[key]:.2f}" for key in COLUMNS) + f", toes {np.mean(toes):.1f}")
    given = suite.score([suite.with_true_height(output, sample) for output, sample in zip(outputs, samples)], samples)
    heights = np.array([output.body_height for output in outputs])
    true = np.array([suite.true_body_height(sample) for sample in samples])
    follows = f", the result's heights against the true ones r {np.corrcoef(heights, true)[0, 1]:.2f}" if heights.std() > 1e-4 else ""
    print(f"  the true body height given (--body-height): mpjpe {given['mpjpe']:.2f}, accel {given['accel']:.2f}{follows}")
    worse = suite.made_worse(suite.sample_mpjpe(network, samples), suite.sample_mpjpe(outputs, samples))
    print(f"  the network alone: mpjpe {suite.score(network, samples)['mpjpe']:.2f}; the refinement worse than it by more "
          f"than {suite.WORSE_MM:g} mm in {worse} of {len(samples)} samples")
    if args.per_sample:
        for name, output, sample, toe in zip(names, outputs, samples, toes):
            one = suite.score([output], [sample])
            print(f"  {name}: " + ", ".join(f"{key} {one[key]:.2f}" for key in COLUMNS) + f", toes {toe:.1f}, "
                  + worst_joint(output, sample))


#: The toe points' columns among the evaluated points (MPJPE leaves them out: H3.6M has no toes).
TOES = [list(metrics.EVAL_POINTS).index(POINT_NAMES.index(name)) for name in ("LeftToeEnd", "RightToeEnd")]


def point_errors(output: suite.MethodOutput, sample: suite.Sample) -> np.ndarray:
    """``(K, T, P)`` root-relative error of every evaluated point in every view's camera frame, metres."""
    return np.linalg.norm(metrics.root_relative(output.points) - metrics.root_relative(suite.gt_points(sample)), axis=-1)


def toe_error_mm(output: suite.MethodOutput, sample: suite.Sample) -> float:
    """Mean root-relative error of the two toe points over views and frames, millimetres."""
    return float(1000.0 * point_errors(output, sample)[..., TOES].mean())


def worst_joint(output: suite.MethodOutput, sample: suite.Sample) -> str:
    """The largest root-relative joint error of one sample (view 0's camera frame, over frames and
    the evaluated joints): a glitch of one joint in a few frames shows here, not in the means."""
    error = point_errors(output, sample)[0]
    frame, joint = np.unravel_index(int(np.argmax(error)), error.shape)
    return f"worst {1000.0 * error[frame, joint]:.0f} mm ({POINT_NAMES[metrics.EVAL_POINTS[joint]]}, frame {frame})"


if __name__ == "__main__":
    main()
